"""The take recorder: device-time timebase, flat chunked buffers, resampling, one bulk Action."""

import json
import math

import numpy as np
import pytest

import bpy

NS = 1_000_000_000


@pytest.fixture
def mods(ext):
    class M:
        rec = ext("demoblend_addon.recording")
        actions = ext("demoblend_addon.actions")
        sample = ext("demoblend_addon.devices.sample")
        anim = ext("demoblend_addon.anim")
        rig = ext("demoblend_addon.rig")
    return M


def _pose(mods, source, channel, t_ns, p, q=(1.0, 0.0, 0.0, 0.0), t_device=None, flags=0):
    S = mods.sample
    return S.Sample(source, channel, t_ns, t_device, None, S.Kind.POSE, tuple(p) + tuple(q), flags)


def test_timebase_follows_the_device_clock_and_reanchors_on_a_jump(mods):
    tb = mods.rec.Timebase()
    # host stamps jitter by milliseconds; the device clock is exact
    host = [10 * NS, 10 * NS + 11_000_000, 10 * NS + 17_000_000, 10 * NS + 30_000_000]
    device = [100.0, 100.010, 100.020, 100.030]
    times = [tb.time_ns(_pose(mods, "vest", "spine", h, (0, 0, 0), t_device=d), via="vest")
             for h, d in zip(host, device)]
    assert np.allclose(np.diff(times), 10_000_000, atol=2)
    assert times[0] == host[0]
    # a device reboot (clock back to 0) re-anchors on the host clock instead of jumping back
    t = tb.time_ns(_pose(mods, "vest", "spine", 10 * NS + 40_000_000, (0, 0, 0), t_device=0.0), via="vest")
    assert t == 10 * NS + 40_000_000 and tb.reanchors == 1
    # no device clock, or a replay: the host stamps as they are
    assert tb.time_ns(_pose(mods, "wiimote", "x", 123, (0, 0, 0)), via="wiimote") == 123
    tb.use_host_clock("replay")
    assert tb.time_ns(_pose(mods, "vest", "spine", 456, (0, 0, 0), t_device=5.0), via="replay") == 456


def test_buffers_are_chunked_pinned_while_recording_and_trimmed_after(mods):
    rec = mods.rec
    recorder = rec.Recorder(preroll_s=1.0)
    sink = recorder.sink_for("trackers")
    n = 3 * rec.CHUNK_ROWS + 100
    for k in range(n):  # 120 Hz for ~100 s
        sink(_pose(mods, "trackers", "hand.R", k * NS // 120, (k, 0, 0)))
        if k == 2 * rec.CHUNK_ROWS:
            recorder.open(k * NS // 120)
    segment = recorder.segment(2 * rec.CHUNK_ROWS * NS // 120, n * NS)
    kind, times, values = segment.streams[("trackers", "hand.R")]
    # one sample before the span is kept for interpolation; everything up to the newest
    assert values[0, 0] == 2 * rec.CHUNK_ROWS - 1 and values[-1, 0] == n - 1
    assert np.all(np.diff(times) > 0)
    recorder.close()
    kept = recorder.segment(0, n * NS).streams[("trackers", "hand.R")][1]
    assert len(kept) < rec.CHUNK_ROWS + 200  # back to the pre-roll: whole old chunks dropped


def test_windowed_segments_copy_only_the_chunks_they_need_and_match_the_whole(mods):
    rec = mods.rec
    recorder = rec.Recorder()
    sink = recorder.sink_for("t")
    n = 3 * rec.CHUNK_ROWS + 500
    recorder.open(0)
    for k in range(n):
        sink(_pose(mods, "t", "hand.R", 1000 * k, (k, 0, 0)))
    everything = np.arange(n) * 1000
    for t0, t1 in [(0, 10), (1000 * rec.CHUNK_ROWS, 1000 * rec.CHUNK_ROWS), (999 * rec.CHUNK_ROWS + 500, 1001 * rec.CHUNK_ROWS),
                   (1000 * (2 * rec.CHUNK_ROWS - 1), 1000 * (2 * rec.CHUNK_ROWS + 1)), (0, 10 * n * 1000)]:
        _kind, times, values = recorder.segment(t0, t1).streams[("t", "hand.R")]
        lo = max(int(np.searchsorted(everything, t0)) - 1, 0)
        hi = min(int(np.searchsorted(everything, t1, side="right")) + 1, n)
        assert np.array_equal(times, everything[lo:hi]) and np.array_equal(values[:, 0], everything[lo:hi] / 1000)
    assert recorder.segment(0, 5000, times_only=True).streams[("t", "hand.R")][2] is None
    assert recorder.first_at_or_after(1500) == 2000 and recorder.last_at_or_before(1500) == 1000
    assert recorder.first_at_or_after(10 * n * 1000) is None
    assert recorder.stream_bounds() == {("t", "hand.R"): (0, 1000 * (n - 1))}


def test_stale_and_untracked_samples_are_counted_not_buffered(mods):
    S = mods.sample
    recorder = mods.rec.Recorder()
    sink = recorder.sink_for("src")
    sink(_pose(mods, "src", "head", 1, (0, 0, 1)))
    sink(_pose(mods, "src", "head", 2, (0, 0, 9), flags=S.FLAG_STALE))
    sink(_pose(mods, "src", "head", 3, (0, 0, 9), flags=S.FLAG_UNTRACKED))
    # raw glove counts are kept in the raw take only; curls from a calibrated glove are buffered
    glove = recorder.sink_for("glove")
    glove(S.Sample("glove", "glove.R", 4, None, None, S.Kind.SCALARS, (512.0,) * 5, S.FLAG_UNCALIBRATED))
    glove(S.Sample("glove", "glove.R", 5, None, None, S.Kind.SCALARS, (0.25,) * 5, 0))
    segment = recorder.segment(0, 10)
    assert len(segment.streams[("src", "head")][1]) == 1
    tally = recorder.tallies["src"]
    assert (tally.samples, tally.stale, tally.untracked) == (3, 1, 1)
    assert recorder.tallies["glove"].uncalibrated == 1
    _kind, times, values = segment.streams[("glove", "glove.R")]
    assert list(times) == [5] and np.allclose(values[0, :5], 0.25)


def test_resample_lerps_positions_slerps_rotations_on_the_device_timeline(mods):
    rec = mods.rec
    recorder = rec.Recorder()
    sink = recorder.sink_for("t")
    half = math.pi / 4
    for k in range(0, 121):  # 1 s at 120 Hz: x goes 0 -> 1.2 m, a 90 degree turn about Z
        t = k / 120
        angle = half * t
        sink(_pose(mods, "t", "hand.R", int(round(t * NS)) + 7 * NS, (1.2 * t, 0, 0),
                   (math.cos(angle), 0.0, 0.0, math.sin(angle))))
    segment = recorder.segment(0, 100 * NS)
    frames = rec.resample(segment, 24.0)
    assert frames.n_frames == 25 and frames.t0_ns == 7 * NS
    positions, rotations = frames.poses["hand.R"]
    grid = np.arange(25) / 24.0
    assert np.allclose(positions[:, 0], 1.2 * grid, atol=1e-9)
    assert np.allclose(rotations[:, 0], np.cos(half * grid), atol=1e-9)
    assert np.allclose(rotations[:, 3], np.sin(half * grid), atol=1e-9)
    assert frames.frame_of(7 * NS + NS // 2) == 13


def test_one_bulk_action_grouped_continuous_with_marker_range_and_metadata(mods, sample_rig, tmp_path):
    rec = mods.rec
    bridge = mods.rig.RigBridge(sample_rig)
    names = bridge.skeleton.names
    n = 50
    rotations = np.tile(bridge.skeleton.rest_pose(), (n, 1, 1))
    translations = np.zeros((n, len(names), 3))
    j = names.index("forearm.R")
    angles = np.linspace(0, 3.0, n)
    q = np.stack([np.cos(angles / 2), np.sin(angles / 2), np.zeros(n), np.zeros(n)], axis=1)
    q[1::2] *= -1.0  # sign flips a careless mapper might produce
    rotations[:, j] = q
    translations[:, names.index("hips")] = np.linspace(0, 0.5, n)[:, None] * [0, 1, 0]
    sample_rig.pose.bones["hand.R"].rotation_mode = "XYZ"  # a bone kept in Euler: keyed in its own mode
    metadata = {"sources": [{"name": "vest", "effective_hz": 120.0}], "effective_hz": 120.0, "drops": 2,
                "take_file": "/tmp/x.dbtake", "take_range_s": [1.5, 3.0]}
    action = mods.actions.write_pose_action(sample_rig, bridge, rotations, translations, np.arange(1, n + 1),
                                         name="Take 001", root_bone="hips",
                                         driven_bones=["forearm.R", "hand.R", "hips"],
                                         param_frame=20, metadata=metadata)
    anim = mods.anim
    got_action, slot = anim.assigned_slot(sample_rig)
    assert got_action == action and slot is not None
    bag = anim.channelbag(action, slot)
    paths = sorted({fc.data_path for fc in bag.fcurves})
    assert paths == ['pose.bones["forearm.R"].rotation_quaternion', 'pose.bones["hand.R"].rotation_euler',
                     'pose.bones["hips"].location', 'pose.bones["hips"].rotation_quaternion']
    assert {fc.group.name for fc in bag.fcurves} == {"forearm.R", "hand.R", "hips"}
    assert all(fc.group.name in fc.data_path for fc in bag.fcurves)
    _, keyed = anim.read_channel(bag, 'pose.bones["forearm.R"].rotation_quaternion', 4)
    assert np.all(np.sum(keyed[1:] * keyed[:-1], axis=1) > 0), "hemisphere continuity"
    assert action.use_fake_user and action.use_frame_range
    assert tuple(action.frame_range) == (1.0, float(n))
    assert [(m.name, m.frame) for m in action.pose_markers] == [("param", 20)]
    assert json.loads(action["demoblend_sources"])[0]["name"] == "vest"
    assert action["demoblend_drops"] == 2 and list(action["demoblend_take_range_s"]) == [1.5, 3.0]

    path = str(tmp_path / "take.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    action = bpy.data.actions["Take 001"]
    assert [(m.name, m.frame) for m in action.pose_markers] == [("param", 20)]
    assert action["demoblend_take_file"] == "/tmp/x.dbtake" and action.use_fake_user
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    bag = anim.channelbag(action, anim.assigned_slot(rig)[1])
    _, again = anim.read_channel(bag, 'pose.bones["forearm.R"].rotation_quaternion', 4)
    assert np.allclose(again, keyed)
