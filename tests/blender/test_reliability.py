"""Reliability of the capture side in real Blender (issue 9): nothing a sender sends, no
damaged file and no change of the rig ends a recording badly or loses what was recorded.

- a source whose reader fails mid-take (a parser bug one datagram triggers) restarts with
  its back-off, the recording goes on, the raw take keeps every good sample, and the
  failure is reported once, with the source and the reason;
- non-finite and absurd packets from another socket during a recording over real
  loopback VMC: refused and reported once per channel, the take finite and complete;
- a take with 1e308 / NaN positions through `demoblend.stream(take=...)`: only finite keys;
- performer files through `demoblend.calibration_load`: FIFOs, directories, devices, huge
  files, wrong field types, non-finite or out-of-range values are refused naming the file
  and the field, never as an internal error, and nothing on the armature changes; fuzzed
  by hypothesis (random truncation points and byte flips);
- a calibration measured from an absurd T-pose is refused naming the field;
- a non-finite pose is never written onto the bones (the write names bone and frame);
- a bone added or removed while streaming stops the stream once, the take kept; renaming
  the armature keeps it streaming.
"""

import json
import math
import os
import pathlib
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

import bpy

import synthetic_take

NS = 1_000_000_000
PARTS = ("spine", "head", "hand.L", "hand.R")


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        anim = ext("demoblend_addon.anim")
        rig = ext("demoblend_addon.rig")
        takefile = ext("demoblend_addon.devices.takefile")
        replay = ext("demoblend_addon.devices.replay")
        sample = ext("demoblend_addon.devices.sample")
        source = ext("demoblend_addon.devices.source")
        vmc = ext("demoblend_addon.devices.vmc")
        osc = ext("demoblend_addon.devices.osc")
    return Modules


@pytest.fixture(autouse=True)
def nothing_left_running(ext):
    """No session and no reader thread survives a test (a restarted reader included)."""
    readers = lambda: {t for t in threading.enumerate() if t.name.startswith("demoblend-")}  # noqa: E731
    before = readers()
    yield
    ext("demoblend_addon.capture").stop_all("test teardown", write=False)
    deadline = time.monotonic() + 3.0
    while readers() - before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not readers() - before, f"reader threads left running: {readers() - before}"


@pytest.fixture
def rig(sample_rig):
    bpy.context.scene.render.fps = 30
    bpy.context.view_layer.objects.active = sample_rig
    bpy.context.scene.demoblend.armature = sample_rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return sample_rig


@pytest.fixture
def short_take(tmp_path):
    """A synthetic take (T-pose, Home, two demonstrations) and its demonstrations."""
    path = tmp_path / "short.dbtake"
    demos = synthetic_take.write(path, 2)
    return path, demos


def _pump_until(session, done, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "timed out"
        session.pump()
        time.sleep(0.001)


def _actions(prefix):
    return sorted((a for a in bpy.data.actions if a.name.startswith(prefix)), key=lambda a: a.name)


def _all_keys_finite(m, action):
    bag = m.anim.channelbag(action, action.slots[0])
    values = np.empty(0)
    for fc in bag.fcurves:
        co = np.empty(len(fc.keyframe_points) * 2)
        fc.keyframe_points.foreach_get("co", co)
        values = np.concatenate([values, co])
    assert values.size > 0
    return bool(np.all(np.isfinite(values)))


def _calibration_state(obj):
    store = obj.data.demoblend_calibration
    return (store.data, store.kind, store.origin, store.performer, store.filepath, store.tpose, store.glove)


# ---------------------------------------------------------------------------------------
# Live VMC over loopback: a reader failure, hostile packets
# ---------------------------------------------------------------------------------------


def _blender_to_unity(p, q):
    (bx, by, bz), (bw, qx, qy, qz) = p, q
    return (-bx, bz, -by), (qx, -qz, qy, bw)


def _vmc_packets(m, poses):
    """One VMC bundle per frame of the tracker samples (/VMC/Ext/T + one Tra/Pos each)."""
    frames = {}
    for s in poses:
        frames.setdefault(s.t_host_ns, []).append(s)
    t_first = min(frames)
    packets = []
    for t_ns in sorted(frames):
        messages = [m.osc.encode_message("/VMC/Ext/T", (t_ns - t_first) / NS)]
        for s in frames[t_ns]:
            (ux, uy, uz), (qx, qy, qz, qw) = _blender_to_unity(s.data[:3], s.data[3:7])
            messages.append(m.osc.encode_message("/VMC/Ext/Tra/Pos", s.channel, ux, uy, uz, qx, qy, qz, qw))
        packets.append(m.osc.encode_bundle(messages))
    return packets


def _live_setup(m, rig, path):
    """(calibration from the take's T-pose, its tracker samples as VMC packets, their count)."""
    take = m.capture.load_take(path)
    calibration, _tpose, _how = m.capture.calibrate_from_take(m.capture.mapping_for_take(rig, take), take)
    poses = [s for s in take.samples if s.kind == m.sample.Kind.POSE]
    return calibration, _vmc_packets(m, poses), len(poses)


class _Sender:
    """Datagrams to the source, never more in flight than the socket holds."""

    def __init__(self, session, source):
        self.session, self.source = session, source
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.address = ("127.0.0.1", source.bound_port)
        self.counted = 0  # datagrams the source should have counted in stats.packets

    def send(self, packets, counted=True):
        for k in range(0, len(packets), 32):
            chunk = packets[k:k + 32]
            for packet in chunk:
                self.socket.sendto(packet, self.address)
            if counted:
                self.counted += len(chunk)
                _pump_until(self.session, lambda: self.source.stats.packets >= self.counted, 10.0)

    def close(self):
        self.socket.close()


def _parser_bug_vmc(m):
    class ParserBugVMC(m.vmc.VMCSource):
        """A VMC source whose parser has a bug that one datagram triggers (fault injected:
        the parsers catch every bad input they know of; this is one they do not)."""

        def _decode(self, data, sender=None):
            if data.startswith(b"#crash"):
                raise RuntimeError("parser bug on a hostile datagram")
            return super()._decode(data, sender)

    return ParserBugVMC


def test_a_reader_failure_mid_take_restarts_the_source_and_the_recording_goes_on(rig, short_take, m, tmp_path):
    calibration, packets, n_poses = _live_setup(m, rig, short_take[0])
    source = _parser_bug_vmc(m)(port=0, mapping={p: p for p in PARTS})
    source.backoff_initial_s = 0.05  # the restart's back-off, short for the test
    raw = tmp_path / "restarted.dbtake"
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        calibration=calibration, take_prefix="Restart", push_undo=False, raw_take_path=raw))
    session.start()
    sender = None
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        sender = _Sender(session, source)
        assert session.start_recording(by="test")
        half = len(packets) // 2
        sender.send(packets[:half])
        sender.send([b"#crash"], counted=False)
        # the reader fails, backs off, binds the same port again: the recording is still open
        _pump_until(session, lambda: source.stats.reader_failures == 1
                    and source.state in (m.source.SourceState.STALE, m.source.SourceState.STREAMING), 10.0)
        assert session.is_recording
        sender.send(packets[half:])
        _pump_until(session, lambda: session.recorder.tallies["vmc"].samples >= n_poses, 10.0)
        assert session.stop_recording(reason="test")
        _pump_until(session, lambda: session.idle, 10.0)
        messages = session.pop_messages()
    finally:
        if sender is not None:
            sender.close()
        session.stop("done")
    assert session.takes == ["Restart 001"], messages
    failure = source.last_error
    assert (failure.source, failure.phase, failure.retrying) == ("vmc", "reader", True)
    reported = [text for level, text in messages if level == "WARNING" and "parser bug on a hostile datagram" in text]
    assert len(reported) == 1 and reported[0].startswith("vmc:") and "recording goes on" in reported[0]
    # the take spans both halves: frames from before and after the restart
    action = bpy.data.actions["Restart 001"]
    assert action["demoblend_stop_reason"] == "test"
    assert _all_keys_finite(m, action)
    # every good sample that came in is in the raw take, once
    kept = m.takefile.read_take(raw)
    fresh = [s for s in kept.samples if s.kind == m.sample.Kind.POSE
             and not s.flags & (m.sample.FLAG_STALE | m.sample.FLAG_UNTRACKED)]
    assert kept.complete and not kept.damaged and len(fresh) == n_poses


def _hostile_packets(m):
    """What a hostile (or broken) sender on another socket sends: NaN and infinite times,
    positions and rotations, a zero quaternion, positions 50 km out, and garbage."""
    nan, inf = float("nan"), float("inf")
    tra = lambda name, *v: m.osc.encode_message("/VMC/Ext/Tra/Pos", name, *v)  # noqa: E731

    def frame(t, name, *values):  # one bundle: the sender's time, one tracker
        return m.osc.encode_bundle([m.osc.encode_message("/VMC/Ext/T", t), tra(name, *values)])

    return [
        frame(nan, "hand.R", 0.1, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0),
        frame(inf, "head", 0.0, 1.7, 0.0, 0.0, 0.0, 0.0, 1.0),
        frame(1.0, "hand.L", inf, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        frame(1.1, "hand.R", 0.1, nan, 0.2, 0.0, 0.0, 0.0, 1.0),
        frame(1.2, "head", 0.0, 1.7, 0.0, 0.0, 0.0, 0.0, 0.0),  # a zero quaternion
        frame(1.3, "spine", 0.0, 1.0, 0.0, nan, 0.0, 0.0, 1.0),
        frame(1.4, "hand.L", 5e4, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),  # 50 km out
        tra("hand.R", -inf, -inf, -inf, inf, inf, inf, inf),
        b"#bundle\x00" + b"\xff" * 40,
        b"\x00garbage\x00\x00\x00",
        m.osc.encode_message("/VMC/Ext/Tra/Pos", "hand.R", 1.0)[:-2],
    ]


def test_hostile_packets_from_another_socket_during_a_recording_are_refused_and_the_take_is_kept(
        rig, short_take, m, tmp_path):
    calibration, packets, n_poses = _live_setup(m, rig, short_take[0])
    source = m.vmc.VMCSource(port=0, mapping={p: p for p in PARTS})
    raw = tmp_path / "hostile.dbtake"
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        calibration=calibration, take_prefix="Hostile", push_undo=False, raw_take_path=raw))
    session.start()
    sender = hostile = None
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        sender = _Sender(session, source)
        hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        assert session.start_recording(by="test")
        bad = _hostile_packets(m)
        step = max(1, len(packets) // 8)
        rounds = 0
        for k in range(0, len(packets), step):
            rounds += 1
            sender.send(packets[k:k + step])
            for packet in bad:  # the other socket, between the good frames, several times
                hostile.sendto(packet, sender.address)
            sender.counted += len(bad)
            _pump_until(session, lambda: source.stats.packets >= sender.counted, 10.0)
        _pump_until(session, lambda: session.recorder.tallies["vmc"].samples >= n_poses, 10.0)
        assert session.is_recording  # nothing the other socket sent closed it
        assert session.stop_recording(reason="test")
        _pump_until(session, lambda: session.idle, 10.0)
        messages = session.pop_messages()
    finally:
        for s in (sender, hostile):
            if s is not None:
                s.close()
        session.stop("done")
    assert session.takes == ["Hostile 001"], messages
    assert source.stats.reader_failures == 0 and source.last_error is None
    assert source.stats.rejected_values > 0 and source.stats.malformed > source.stats.rejected_values
    flagged = source.flagged_channels
    assert set(flagged) >= {"hand.L", "hand.R", "head", "spine"}
    # each refused channel is reported once, however many bad packets it got
    refused = [text for _level, text in messages if text.startswith("vmc: refused samples of")]
    assert sorted(refused) == sorted(set(refused)) and len(refused) == len(flagged)
    assert _all_keys_finite(m, bpy.data.actions["Hostile 001"])
    kept = m.takefile.read_take(raw)
    assert kept.complete and all(all(math.isfinite(v) for v in s.data) for s in kept.samples)
    good = [s for s in kept.samples if s.kind == m.sample.Kind.POSE
            and not s.flags & (m.sample.FLAG_STALE | m.sample.FLAG_UNTRACKED)]
    # every good sample of the performer's sender; the other's two poses with a broken
    # clock (NaN, inf /VMC/Ext/T) may be kept on the host's clock: their values are fine
    assert n_poses <= len(good) <= n_poses + 2 * rounds


# ---------------------------------------------------------------------------------------
# Non-finite values in a take, a T-pose, a pose write
# ---------------------------------------------------------------------------------------


def _write_take(path, samples):
    from demoblend_addon.devices.takefile import TakeWriter

    with TakeWriter(path, synthetic_take.SOURCES, metadata={"performer": "synthetic"}, fsync=False) as writer:
        writer.extend(samples)


def test_a_take_with_1e308_and_nan_positions_writes_only_finite_keys(rig, m, tmp_path):
    from dataclasses import replace

    samples, demos = synthetic_take.samples(2)
    poisoned = 0
    out = []
    for s in samples:
        if s.kind.value == "pose" and s.seq % 7 == 3:  # in the T-pose and in both demonstrations
            value = (1e308, float("nan"), float("inf"))[s.seq % 3]
            s = replace(s, data=(value, s.data[1], value) + tuple(s.data[3:]))
            poisoned += 1
        out.append(s)
    path = tmp_path / "poisoned.dbtake"
    _write_take(path, out)
    session = m.capture.run_take(bpy.context, rig, str(path))
    refused = [text for level, text in session.pop_messages() if "refused samples of" in text]
    assert sorted(refused) == sorted(set(refused)) and {t.split(" of ")[1].split(" ")[0] for t in refused} == set(PARTS)
    assert all(_all_keys_finite(m, bpy.data.actions[name]) for name in session.takes)
    for action in _actions("poisoned_"):
        bpy.data.actions.remove(action)
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}  # as a user runs it
    actions = _actions("poisoned_")
    assert len(actions) == len(demos) and poisoned > 100
    assert all(_all_keys_finite(m, a) for a in actions)
    calibration = json.loads(rig.data.demoblend_calibration.data)
    assert all(math.isfinite(v) for v in calibration["alignment_translation"])


def test_an_absurd_t_pose_is_refused_naming_the_field_and_changes_nothing(rig, m, tmp_path):
    from dataclasses import replace

    samples, _demos = synthetic_take.samples(1)
    far = []
    for s in samples:  # the left hand's tracker reads 9 km away (finite, under the devices' bound)
        if s.kind.value == "pose" and s.channel == "hand.L":
            s = replace(s, data=(9000.0, 0.0, 1.46) + tuple(s.data[3:]))
        far.append(s)
    path = tmp_path / "far.dbtake"
    _write_take(path, far)
    before = _calibration_state(rig)
    actions = sorted(bpy.data.actions.keys())
    refused = r"far.dbtake's T-pose.*field 'scale_factors\.hand\.L' is out of range"
    with pytest.raises(RuntimeError, match=refused):
        bpy.ops.demoblend.calibrate(take=str(path))
    with pytest.raises(RuntimeError, match=refused):  # processing the take calibrates from it first
        bpy.ops.demoblend.stream(take=str(path))
    assert _calibration_state(rig) == before and sorted(bpy.data.actions.keys()) == actions


def test_a_stored_calibration_with_a_1e308_translation_is_never_used(rig, short_take, m):
    assert bpy.ops.demoblend.calibrate(take=str(short_take[0])) == {"FINISHED"}
    store = rig.data.demoblend_calibration
    data = json.loads(store.data)
    data["alignment_translation"] = [1e308, 0.0, 0.0]
    store.data = json.dumps(data)
    with pytest.raises(RuntimeError, match=r"the calibration stored on 'DemoBlend Humanoid': "
                                           r"field 'alignment_translation\[0\]' is out of range: 1e\+308"):
        bpy.ops.demoblend.stream(take=str(short_take[0]), calibration="STORED")
    assert not _actions("short_")


def test_a_non_finite_pose_is_not_written_and_names_bone_and_frame(rig, m):
    bridge = m.rig.RigBridge(rig)
    rotations, locations = bridge.read_pose(rig)
    before = bridge.read_pose(rig)
    bpy.context.scene.frame_set(17)
    bad = rotations.copy()
    k = bridge.skeleton.names.index("hand.R")
    bad[k] = (float("nan"), 0.0, 0.0, 0.0)
    with pytest.raises(m.rig.RigError, match=r"rotation of bone 'hand\.R' at frame 17 is not finite"):
        bridge.write_pose(rig, bad, locations)
    far = locations.copy()
    far[0, 2] = float("inf")
    with pytest.raises(m.rig.RigError, match=rf"location of bone '{bridge.skeleton.names[0]}' at frame 17"):
        bridge.write_pose(rig, rotations, far)
    huge = locations.copy()
    huge[1, 0] = 1e39  # finite here, infinite as the float32 Blender stores
    with pytest.raises(m.rig.RigError, match=rf"location of bone '{bridge.skeleton.names[1]}' at frame 17"):
        bridge.write_pose(rig, rotations, huge)
    after = bridge.read_pose(rig)
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])


# ---------------------------------------------------------------------------------------
# Performer files through demoblend.calibration_load
# ---------------------------------------------------------------------------------------


@pytest.fixture
def performer_file(rig, short_take, m, tmp_path):
    """A good performer file measured from the synthetic take, and the payload in it."""
    path = tmp_path / "performers" / "Ada.json"
    m.capture.calibrate_take_file(rig, short_take[0], performer_path=path, performer="Ada")
    bpy.ops.demoblend.calibration_load(filepath=str(path))  # the armature holds it as loaded
    return path, json.loads(path.read_text())


def _variant(payload, edit):
    data = json.loads(json.dumps(payload))
    edit(data)
    return data


def _set(path, value):
    def edit(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


WRONG_FIELDS = [
    (("version",), "abc", r"field 'version' must be a whole number, not text"),
    (("calibration", "bones"), 5, r"field 'calibration\.bones' must be an object, not a number"),
    (("tpose",), [1, 2, 3], r"field 'tpose' must be an object, not a list"),
    (("metadata",), ["a", "list"], r"field 'metadata' must be an object, not a list"),
    (("tpose", "hand.L"), [0.0, 1.0], r"field 'tpose\.hand\.L' must be an object, not a list"),
    (("tpose", "hand.L", "rotation"), [0.0, 0.0, 0.0, 0.0], r"field 'tpose\.hand\.L\.rotation' is a zero vector"),
    (("glove",), "open", r"field 'glove' must be an object, not text"),
    (("kind",), 7, r"field 'kind' must be text, not a number"),
    (("calibration", "alignment_translation"), [1e308, 0.0, 0.0],
     r"field 'calibration\.alignment_translation\[0\]' is out of range: 1e\+308"),
    (("calibration", "scale_factors", "hand.L"), float("inf"),
     r"field 'calibration\.scale_factors\.hand\.L' is not finite"),
    (("calibration", "scale_factors", "hand.R"), 1e6, r"field 'calibration\.scale_factors\.hand\.R' is out of range"),
    (("calibration", "performer_shoulder_height"), float("nan"),
     r"field 'calibration\.performer_shoulder_height' is not finite"),
    (("calibration", "performer_shoulder_height"), 1e308,
     r"field 'calibration\.performer_shoulder_height' is out of range"),
    (("calibration", "root_scale"), "1.0", r"field 'calibration\.root_scale' must be a number, not text"),
    (("calibration", "spine_point_offset"), [0.0, 0.0, -1e5],
     r"field 'calibration\.spine_point_offset\[2\]' is out of range"),
    (("calibration", "mounting_offsets", "head"), [1.0, 0.0], r"field 'calibration\.mounting_offsets\.head' must be "
                                                                 r"a list of 4 numbers, not a list of 2"),
    (("calibration", "rig_root_position"), None, r"field 'calibration\.rig_root_position' must be a list of 3 numbers, "
                                                  r"not null"),
    (("calibration", "head_shoulder_offset"), [0.0, 1e5, 0.0],
     r"field 'calibration\.head_shoulder_offset\[1\]' is out of range"),
    (("calibration", "tpose_checks"), {"field": "arm.L"}, r"field 'calibration\.tpose_checks' must be a list"),
    (("calibration", "tpose_checks"), [{"field": "arm.L", "measured": "low", "limit": 5.0, "unit": "deg", "ok": False,
                                        "severity": "warning", "message": "left arm 10 deg low"}],
     r"field 'calibration\.tpose_checks\[0\]\.measured' must be a number, not text"),
]


@pytest.mark.parametrize("path, value, message", WRONG_FIELDS, ids=[".".join(p) for p, _v, _m in WRONG_FIELDS])
def test_a_performer_file_field_of_the_wrong_type_or_range_is_refused_naming_file_and_field(
        rig, performer_file, tmp_path, path, value, message):
    _good, payload = performer_file
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_variant(payload, _set(path, value))))  # NaN / Infinity as JSON allows them
    before = _calibration_state(rig)
    with pytest.raises(RuntimeError, match=rf"calibration file {bad}: {message}") as info:
        bpy.ops.demoblend.calibration_load(filepath=str(bad))
    assert "internal error" not in str(info.value)
    assert _calibration_state(rig) == before


def test_a_performer_path_that_is_not_a_small_regular_file_is_refused_at_once(rig, performer_file, tmp_path):
    before = _calibration_state(rig)
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)  # opening it for reading would block forever
    cases = [
        (fifo, r"pipe.json is a named pipe \(FIFO\), not a calibration file"),
        (tmp_path, r"is a directory, not a calibration file"),
        (pathlib.Path("/dev/zero"), r"/dev/zero is a device, not a calibration file"),
        (tmp_path / "missing.json", r"calibration file .*missing.json does not exist"),
    ]
    huge = tmp_path / "huge.json"
    with open(huge, "wb") as f:  # sparse: 5 GB on paper, refused by its size without reading it all
        f.truncate(5 * 1024 ** 3)
    cases.append((huge, r"huge.json is larger than 4 MiB"))
    latin = tmp_path / "latin.json"
    latin.write_bytes(b'{"format": "demoblend-performer", "performer": "J\xf6rg"}')
    cases.append((latin, r"latin.json is not UTF-8 text \(byte 49\)"))
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 200_000 + "]" * 200_000)
    cases.append((deep, r"deep.json is not valid JSON"))
    for path, message in cases:
        started = time.monotonic()
        with pytest.raises(RuntimeError, match=message) as info:
            bpy.ops.demoblend.calibration_load(filepath=str(path))
        assert "internal error" not in str(info.value), path
        assert time.monotonic() - started < 30.0, f"{path} was not refused at once"
    assert _calibration_state(rig) == before


@settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_truncated_or_flipped_performer_file_is_loaded_or_refused_cleanly(rig, performer_file, m, tmp_path, data):
    good_path, _payload = performer_file
    original = good_path.read_bytes()
    damage = data.draw(st.sampled_from(["cut", "flip", "both"]))
    damaged = bytearray(original)
    if damage in ("flip", "both"):
        for _ in range(data.draw(st.integers(1, 4))):
            at = data.draw(st.integers(0, len(damaged) - 1))
            damaged[at] ^= 1 << data.draw(st.integers(0, 7))
    if damage in ("cut", "both"):
        damaged = damaged[:data.draw(st.integers(0, len(damaged) - 1))]
    path = tmp_path / "fuzzed.json"
    path.write_bytes(bytes(damaged))
    before = _calibration_state(rig)
    try:
        result = bpy.ops.demoblend.calibration_load(filepath=str(path))
    except RuntimeError as exc:
        assert "internal error" not in str(exc), str(exc)
        assert str(path) in str(exc) or path.name in str(exc), str(exc)
        assert _calibration_state(rig) == before
    else:  # a flip that kept the file valid (a digit, a letter of a name): a usable calibration
        assert result == {"FINISHED"}
        store = rig.data.demoblend_calibration
        m.capture.calibration_store.check_calibration_fields(
            "vest" if store.kind == "VEST" else "trackers", json.loads(store.data), "fuzzed")


# ---------------------------------------------------------------------------------------
# Damaged takes through demoblend.stream(take=...), fuzzed
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_take(tmp_path_factory):
    """The bytes of a synthetic take with three demonstrations, and those demonstrations."""
    path = tmp_path_factory.mktemp("fuzz") / "source.dbtake"
    demos = synthetic_take.write(path, 3)
    return path.read_bytes(), demos


@settings(max_examples=30, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_cut_or_flipped_take_gives_back_every_demonstration_that_ends_before_the_damage(
        rig, fuzz_take, m, tmp_path, data):
    original, demos = fuzz_take
    damaged = bytearray(original)
    if data.draw(st.booleans(), label="flip"):
        at = data.draw(st.integers(0, len(damaged) - 1), label="flipped byte")
        damaged[at] ^= 1 << data.draw(st.integers(0, 7), label="bit")
    else:
        damaged = damaged[:data.draw(st.integers(0, len(damaged) - 1), label="cut at")]
    path = tmp_path / "fuzz.dbtake"
    path.write_bytes(bytes(damaged))
    # what the reader keeps before the first damage; a demonstration whose end (its A press,
    # the trackers' samples just after it) lies in there must come back as its Action
    read = m.takefile.parse_take(bytes(damaged), str(path)) if damaged[:8] == original[:8] else None
    intact = len(read.samples) if read is not None and not read.damage else (
        read.damage[0].samples_before if read is not None else 0)
    last_ns = read.samples[intact - 1].t_host_ns if read is not None and intact else 0
    ends_before = [d for d in demos if synthetic_take.T0_NS + int((d[2] + 0.1) * NS) <= last_ns]
    event(f"{len(ends_before)} of {len(demos)} demonstrations end before the damage")
    for action in _actions("fuzz_"):
        bpy.data.actions.remove(action)
    try:
        result = bpy.ops.demoblend.stream(take=str(path))
    except RuntimeError as exc:
        assert "internal error" not in str(exc), str(exc)
        assert not ends_before, f"{len(ends_before)} intact demonstrations lost: {exc}"
        return
    assert result == {"FINISHED"}
    actions = _actions("fuzz_")
    assert len(actions) >= len(ends_before)
    for action, (start, _stroke, end) in zip(actions, ends_before):
        assert abs(action.frame_range[1] - (1 + (end - start) * 30)) <= 1.5, action.name


# ---------------------------------------------------------------------------------------
# The rig changes while streaming
# ---------------------------------------------------------------------------------------


def _streaming_replay(m, rig, path, prefix):
    take = m.capture.load_take(path)
    calibration, _tpose, _how = m.capture.calibrate_from_take(m.capture.mapping_for_take(rig, take), take)
    types, offsets = m.capture.take_setup(take)
    source = m.replay.ReplaySource(take, speed=1.0, loop=True)
    config = m.capture.SessionConfig(calibration=calibration, source_types=types, tracker_point_offsets=offsets,
                                     controller=False, take_prefix=prefix, push_undo=False)
    return m.capture.LiveSession(rig, [source], config)


def _edit_bones(obj, change):
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    change(obj.data.edit_bones)
    bpy.ops.object.mode_set(mode="OBJECT")


def _add_bone(bones):
    bone = bones.new("Prop")
    bone.head, bone.tail = (0.0, 0.3, 1.0), (0.0, 0.3, 1.2)
    bone.parent = bones["hand.R"]


def _remove_bone(bones):
    bones.remove(bones["toe.L"])


@pytest.mark.parametrize("change", [_add_bone, _remove_bone], ids=["added", "removed"])
def test_a_bone_added_or_removed_while_recording_stops_the_stream_once_and_keeps_the_take(
        rig, short_take, m, change):
    session = _streaming_replay(m, rig, short_take[0], "Edited")
    session.start()
    try:
        _pump_until(session, lambda: session.poses_written > 0, 10.0)
        assert session.start_recording(by="test")
        started = time.monotonic()
        _pump_until(session, lambda: time.monotonic() - started > 0.6, 10.0)
        session.pop_messages()
        _edit_bones(rig, change)
        for _ in range(20):  # the next tick stops it; the ones after have nothing to say
            session.pump()
        messages = session.pop_messages()
    finally:
        session.stop("done")
    assert not session.running and session.stop_reason == "the character's bones changed"
    assert session.takes == ["Edited 001"], messages
    frames = bpy.data.actions["Edited 001"]["demoblend_frames"]
    errors = [text for level, text in messages if level == "ERROR"]
    assert errors == [f"the character's bones changed: stream stopped, {frames} frames recorded and kept"]
    assert frames > 10


def test_renaming_the_armature_while_recording_keeps_the_stream_going(rig, short_take, m):
    session = _streaming_replay(m, rig, short_take[0], "Renamed")
    session.start()
    try:
        _pump_until(session, lambda: session.poses_written > 0, 10.0)
        assert session.start_recording(by="test")
        session.pop_messages()
        rig.name = "Performer Double"
        written = session.poses_written
        started = time.monotonic()
        _pump_until(session, lambda: time.monotonic() - started > 0.6, 10.0)
        assert session.running and session.poses_written > written
        assert session.object_name == "Performer Double"
        assert session.stop_recording(reason="test")
        _pump_until(session, lambda: session.idle, 10.0)
        messages = session.pop_messages()
    finally:
        session.stop("done")
    assert [level for level, _text in messages if level != "INFO"] == []
    renamed = [text for _level, text in messages if "renamed" in text]
    assert len(renamed) == 1 and "'Performer Double'" in renamed[0]
    assert session.takes == ["Renamed 001"]
    action = bpy.data.actions["Renamed 001"]
    assert rig.animation_data.action == action and action["demoblend_frames"] > 10
