"""Live capture end to end in real Blender: shipped takes -> calibrated Actions on three rigs,
the same take through a real UDP socket (VMC) and a real pseudo-terminal (MDV1 vest), an
unplug mid-take, undo and file loads while streaming, and bad input."""

import json
import os
import pathlib
import select
import socket
import threading
import time
import tty
import types

import numpy as np
import pytest

import addon_utils
import bpy

from conftest_paths import PACKAGE

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "sample_rigs" / "takes"
CLUSTER_TAKES = ("pointing", "pouring", "reaching")
NS = 1_000_000_000


# ---------------------------------------------------------------------------------------
# Fixtures
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def takes(tmp_path_factory):
    """The shipped demonstration takes (regenerated, byte-identical, if not shipped yet)."""
    if all((SHIPPED / f"{n}.dbtake").exists() for n in CLUSTER_TAKES + ("pointing_vest",)):
        return SHIPPED
    from sample_rigs import performer

    out = tmp_path_factory.mktemp("takes")
    performer.write_takes(out)
    return out


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        registry = ext("demoblend_addon.capture.registry")
        commands = ext("demoblend_addon.commands")
        runner = ext("demoblend_addon.modal_runner")
        recording = ext("demoblend_addon.recording")
        anim = ext("demoblend_addon.anim")
        takefile = ext("demoblend_addon.devices.takefile")
        replay = ext("demoblend_addon.devices.replay")
        sample = ext("demoblend_addon.devices.sample")
        source = ext("demoblend_addon.devices.source")
        vmc = ext("demoblend_addon.devices.vmc")
        osc = ext("demoblend_addon.devices.osc")
        mdv1 = ext("demoblend_addon.devices.mdv1")
        serial_sources = ext("demoblend_addon.devices.serial_sources")
        wiimote = ext("demoblend_addon.devices.wiimote")
        wiimote_source = ext("demoblend_addon.devices.wiimote_source")
        ops = ext("operators.capture")
    return Modules


def _threads():
    return {t for t in threading.enumerate() if t.name.startswith("demoblend-")}


def _fds():
    out = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            continue
        if target.startswith(("socket:", "/dev/pts", "/dev/ptmx")):
            out.add(f"{name}->{target}")
    return out


@pytest.fixture(autouse=True)
def nothing_left_behind(ext):
    """No session, reader thread, socket or pty survives a test."""
    capture = ext("demoblend_addon.capture")
    threads, fds = _threads(), _fds()
    yield
    capture.stop_all("test teardown", write=False)
    deadline = time.monotonic() + 3.0
    while (_threads() - threads or _fds() - fds) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not (_threads() - threads), f"threads left running: {_threads() - threads}"
    assert not (_fds() - fds), f"sockets/ptys left open: {_fds() - fds}"


def _detect(obj):
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.demoblend.armature = obj
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}


@pytest.fixture
def rig(sample_rig):
    bpy.context.scene.render.fps = 30
    _detect(sample_rig)
    return sample_rig


MIXAMO = {"hips": "Hips", "spine_01": "Spine", "spine_02": "Spine1", "spine_03": "Spine2", "neck": "Neck",
          "head": "Head"}
for _s, _side in (("L", "Left"), ("R", "Right")):
    MIXAMO.update({f"clavicle.{_s}": f"{_side}Shoulder", f"upper_arm.{_s}": f"{_side}Arm",
                   f"forearm.{_s}": f"{_side}ForeArm", f"hand.{_s}": f"{_side}Hand",
                   f"thigh.{_s}": f"{_side}UpLeg", f"shin.{_s}": f"{_side}Leg", f"foot.{_s}": f"{_side}Foot",
                   f"toe.{_s}": f"{_side}ToeBase"})
    for _f in ("thumb", "index", "middle", "ring", "pinky"):
        for _k in (1, 2, 3):
            MIXAMO[f"{_f}_{_k:02d}.{_s}"] = f"{_side}Hand{_f.capitalize()}{_k}"


def mixamo_rig():
    """The sample humanoid renamed the way a Mixamo FBX import names its bones."""
    assert bpy.ops.demoblend.sample_rig_add(name="MixamoRig") == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    for old, new in MIXAMO.items():
        obj.data.bones[old].name = f"mixamorig:{new}"
    return obj


def _actions(prefix):
    return sorted((a for a in bpy.data.actions if a.name.startswith(prefix)), key=lambda a: a.name)


def _demonstrations(take_path, m):
    return m.takefile.read_take(take_path).header["metadata"]["demonstrations"]


def _check_take_actions(obj, actions, demos, fps, m):
    assert len(actions) == len(demos) >= 4
    root = obj.data.demoblend_bone_map
    for action, demo in zip(actions, demos):
        assert action.use_fake_user and action.use_frame_range
        slot = action.slots[0]
        bag = m.anim.channelbag(action, slot)
        paths = {fc.data_path for fc in bag.fcurves}
        rotations = [p for p in paths if p.endswith(".rotation_quaternion")]
        assert len(rotations) >= 20
        for path in paths - set(rotations):  # a bone the rig keeps in Euler is keyed in its own mode
            bone = obj.pose.bones[path.split('"')[1]]
            assert path.endswith(".location") or (path.endswith(".rotation_euler") and bone.rotation_mode != "QUATERNION")
        assert any(p.endswith(".location") for p in paths), "the root's location is keyed"
        for fc in bag.fcurves:  # grouped per bone
            bone = fc.data_path.split('"')[1]
            assert fc.group is not None and fc.group.name == bone
        counts = {}
        for fc in bag.fcurves:
            counts.setdefault(fc.data_path, set()).add(fc.array_index)
        assert all(counts[p] == {0, 1, 2, 3} for p in rotations)
        # the param marker sits where B was pressed, inside the take's frame range
        markers = [(mk.name, mk.frame) for mk in action.pose_markers]
        assert len(markers) == 1 and markers[0][0] == "param"
        expected = 1 + (demo["t_stroke_button_ns"] - demo["t_record_start_ns"]) * fps / NS
        assert abs(markers[0][1] - expected) <= 1.5
        length = (demo["t_record_stop_ns"] - demo["t_record_start_ns"]) * fps / NS
        assert abs(action.frame_range[1] - (1 + length)) <= 1.5 and action.frame_range[0] == 1
        # hemisphere continuity on every bone
        for path in rotations:
            _, q = m.anim.read_channel(bag, path, 4)
            assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.0), path
        # metadata
        sources = json.loads(action["demoblend_sources"])
        assert {s["name"] for s in sources} >= {"wiimote", "glove"}
        assert action["demoblend_effective_hz"] > 90.0
        assert action["demoblend_drops"] == 0
        assert action["demoblend_max_gap_ms"] < 15.0
        assert json.loads(action["demoblend_calibration"])["bones"]
        assert action["demoblend_take_file"].endswith(".dbtake")
        t0, t1 = action["demoblend_take_range_s"]
        assert 0.0 < t0 < t1
    assert root.profile


# ---------------------------------------------------------------------------------------
# Shipped takes, processed headless
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CLUSTER_TAKES)
def test_shipped_take_yields_calibrated_actions_on_the_sample_rig(name, rig, takes, m):
    path = takes / f"{name}.dbtake"
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    actions = _actions(f"{name}_")
    assert len(actions) >= 12
    _check_take_actions(rig, actions, _demonstrations(path, m), 30, m)
    # calibrated from the take's T-pose, stored on the armature
    store = rig.data.demoblend_calibration
    assert store.kind == "TRACKERS" and "Home" in store.origin and json.loads(store.data)["scale_factors"]
    # the last take is the rig's active action, on its own slot
    action, slot = m.anim.assigned_slot(rig)
    assert action == actions[-1] and slot is not None
    assert not m.capture.active_session()


def test_pointing_take_on_a_rigify_metarig_and_a_mixamo_named_rig(rigify_metarig, takes, m):
    path = takes / "pointing.dbtake"
    bpy.context.scene.render.fps = 30
    rigify_metarig.name = "metarig"
    _detect(rigify_metarig)
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    demos = _demonstrations(path, m)
    _check_take_actions(rigify_metarig, _actions("pointing_"), demos, 30, m)
    assert rigify_metarig.data.demoblend_bone_map.profile == "rigify_metarig"

    for action in _actions("pointing_"):
        bpy.data.actions.remove(action)
    mixamo = mixamo_rig()
    _detect(mixamo)
    assert mixamo.data.demoblend_bone_map.profile == "mixamo"
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    actions = _actions("pointing_")
    _check_take_actions(mixamo, actions, demos, 30, m)
    bag = m.anim.channelbag(actions[0], actions[0].slots[0])
    assert any("mixamorig:RightForeArm" in fc.data_path for fc in bag.fcurves)


def test_an_a_posed_rig_is_calibrated_against_its_arms_lifted_to_a_t_pose(rigify_metarig, rig, m):
    # the lifting itself is pure math (tests/solver/test_mapping.py); here: a real A-posed
    # metarig is detected as such and its mapping calibrates against the lifted arms
    _detect(rigify_metarig)
    assert rigify_metarig.data.demoblend_bone_map.rest_pose == "A_POSE"
    skeleton = m.capture.RigBridge(rigify_metarig).skeleton
    bone_map = m.capture.armature_bone_map(rigify_metarig)
    mapping = m.capture.Mapping(skeleton, bone_map, "trackers", rest_pose_kind="A_POSE")
    assert mapping.live.rig_tpose is not None
    rest_positions, _ = skeleton.fk(skeleton.rest_pose())
    positions, _ = skeleton.fk(mapping.live.rig_tpose)
    for side in "LR":
        shoulder, wrist = skeleton.index(bone_map[f"upper_arm.{side}"]), skeleton.index(bone_map[f"hand.{side}"])
        arm, rest_arm = positions[wrist] - positions[shoulder], rest_positions[wrist] - rest_positions[shoulder]
        assert abs(arm[2]) < 1e-6 < 0.05 < abs(rest_arm[2])  # level now, lowered at rest
        assert np.isclose(np.linalg.norm(arm), np.linalg.norm(rest_arm))
    # the T-posed sample rig is calibrated against its rest pose as it stands
    assert rig.data.demoblend_bone_map.rest_pose == "T_POSE"
    t_mapping = m.capture.Mapping(m.capture.RigBridge(rig).skeleton, m.capture.armature_bone_map(rig), "trackers",
                                  rest_pose_kind="T_POSE")
    assert t_mapping.live.rig_tpose is None


def test_vest_take_yields_actions_through_the_vest_mapping(rig, takes, m):
    path = takes / "pointing_vest.dbtake"
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    actions = _actions("pointing_vest_")
    demos = _demonstrations(path, m)
    assert len(actions) == len(demos) == 4
    for action in actions:
        assert action["demoblend_mapping"] == "vest" and action.pose_markers[0].name == "param"
        assert action["demoblend_effective_hz"] > 90.0
    assert rig.data.demoblend_calibration.kind == "VEST"


def test_takes_survive_save_and_reload(rig, takes, m, tmp_path):
    assert bpy.ops.demoblend.stream(take=str(takes / "reaching.dbtake")) == {"FINISHED"}
    before = {a.name: ([(mk.name, mk.frame) for mk in a.pose_markers], a["demoblend_calibration"],
                       tuple(a.frame_range)) for a in _actions("reaching_")}
    path = str(tmp_path / "takes.blend")
    gloves = {"glove.R": {"open": [0.1, 0.2, 0.1, 0.1, 0.0], "fist": [0.9, 0.8, 0.9, 0.9, 1.0]}}
    m.capture.store_glove_calibration(rig, gloves)
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert not bpy.data.actions
    bpy.ops.wm.open_mainfile(filepath=path)
    after = {a.name: ([(mk.name, mk.frame) for mk in a.pose_markers], a["demoblend_calibration"],
                      tuple(a.frame_range)) for a in _actions("reaching_")}
    assert after == before and len(after) >= 12
    obj = bpy.data.objects["DemoBlend Humanoid"]
    assert obj.data.demoblend_calibration.data  # the calibration too: the file re-solves takes later
    assert m.capture.stored_glove_calibration(obj) == gloves  # and the glove's, for the next stream


def test_the_main_panel_counts_the_recorded_takes_and_follows_their_changes(rig, takes, tmp_path):
    import ui_layout

    def shown():
        labels = ui_layout.labels(ui_layout.draw(bpy.types.DEMOBLEND_PT_main))
        return [text for text in labels if "recorded" in text]

    assert shown() == ["No takes recorded yet"]
    assert bpy.ops.demoblend.stream(take=str(takes / "pouring.dbtake")) == {"FINISHED"}
    recorded = _actions("pouring_")
    assert shown() == [f"{len(recorded)} recorded takes"]
    bpy.data.actions.remove(recorded[0])
    bpy.data.actions.new("Not a take")
    bpy.context.view_layer.update()  # what the window manager runs before it redraws
    assert shown() == [f"{len(recorded) - 1} recorded takes"]
    path = str(tmp_path / "fewer.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.data.actions.remove(bpy.data.actions["Not a take"])  # the file on disk still has it
    for action in _actions("pouring_")[:2]:
        bpy.data.actions.remove(action)
    bpy.data.actions.new("Another")
    bpy.data.actions.new("And another")  # as many Actions as before: the update recounts, not the number
    bpy.context.view_layer.update()
    assert shown() == [f"{len(recorded) - 3} recorded takes"]
    bpy.ops.wm.open_mainfile(filepath=path)
    assert shown() == [f"{len(recorded) - 1} recorded takes"]


# ---------------------------------------------------------------------------------------
# The same take through real transports
# ---------------------------------------------------------------------------------------


def _pump_until(session, done, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "timed out"
        session.pump()
        time.sleep(0.001)


def _record_replay(m, obj, take, calibration, prefix, kind="trackers"):
    """The reference: `take` replayed (as fast as it drains) into one recording."""
    source = m.replay.ReplaySource(take, speed=None)
    config = m.capture.SessionConfig(calibration=calibration, kind=kind, take_prefix=prefix, push_undo=False)
    session = m.capture.LiveSession(obj, [source], config)
    session.start()
    try:
        assert session.start_recording(t_ns=0, by="test")
        _pump_until(session, lambda: session.idle)
    finally:
        session.stop("done")
    assert session.takes == [f"{prefix} 001"], session.pop_messages()
    return bpy.data.actions[session.takes[0]]


def _channels(m, action):
    bag = m.anim.channelbag(action, action.slots[0])
    out = {}
    for path in sorted({fc.data_path for fc in bag.fcurves}):
        n = 4 if path.endswith("quaternion") else 3
        out[path] = m.anim.read_channel(bag, path, n)
    return out


def _assert_same_poses(m, a, b, atol):
    ca, cb = _channels(m, a), _channels(m, b)
    assert ca.keys() == cb.keys()
    worst = 0.0
    for path in ca:
        (fa, va), (fb, vb) = ca[path], cb[path]
        assert np.array_equal(fa, fb), path
        worst = max(worst, float(np.max(np.abs(va - vb))))
    assert worst <= atol, f"largest channel difference {worst}"
    return worst


def _blender_to_unity(p, q):
    """The inverse of vmc.unity_to_blender_*: what a Unity-side VMC sender would send."""
    (bx, by, bz), (bw, qx, qy, qz) = p, q
    return (-bx, bz, -by), (qx, -qz, qy, bw)


def test_vmc_over_udp_gives_the_poses_of_the_replay(rig, takes, m, tmp_path):
    take = m.takefile.read_take(takes / "pointing.dbtake")
    mapping = m.capture.mapping_for_take(rig, take)
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    poses = [s for s in take.samples if s.kind == m.sample.Kind.POSE]
    trackers_only = m.takefile.Take(take.path, take.header, poses)
    reference = _record_replay(m, rig, trackers_only, calibration, "replay")

    frames = {}
    for s in poses:
        frames.setdefault(s.t_device, []).append(s)
    t_first = min(frames)
    packets = []
    for t_device in sorted(frames):
        messages = [m.osc.encode_message("/VMC/Ext/T", float(t_device - t_first))]
        for s in frames[t_device]:
            (ux, uy, uz), (qx, qy, qz, qw) = _blender_to_unity(s.data[:3], s.data[3:7])
            messages.append(m.osc.encode_message("/VMC/Ext/Tra/Pos", s.channel, ux, uy, uz, qx, qy, qz, qw))
        packets.append(m.osc.encode_bundle(messages))

    source = m.vmc.VMCSource(port=0, mapping={p: p for p in ("spine", "head", "hand.L", "hand.R")})
    raw = tmp_path / "vmc.dbtake"
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        calibration=calibration, take_prefix="vmc", push_undo=False, raw_take_path=raw))
    session.start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        address = ("127.0.0.1", source.bound_port)
        assert session.start_recording(by="test")
        for k in range(0, len(packets), 32):  # flow control: never more in flight than the socket holds
            for packet in packets[k:k + 32]:
                sender.sendto(packet, address)
            _pump_until(session, lambda: source.stats.packets >= min(k + 32, len(packets)), 10.0)
        # the packets are counted before their samples reach the recorder: wait for those
        _pump_until(session, lambda: session.recorder.tallies["vmc"].samples >= len(poses), 10.0)
        assert session.stop_recording(reason="test")
        _pump_until(session, lambda: session.idle, 10.0)
    finally:
        sender.close()
        session.stop("done")
    assert source.stats.malformed == 0 and source.stats.packets == len(packets)
    action = bpy.data.actions[session.takes[0]]
    worst = _assert_same_poses(m, reference, action, atol=2e-5)  # OSC carries float32
    assert action["demoblend_effective_hz"] > 100.0
    # the raw take beside it holds every sample that came in
    kept = m.takefile.read_take(raw)
    fresh = [s for s in kept.samples if not s.flags & m.sample.FLAG_STALE]  # not the held re-sends
    assert kept.complete and len(fresh) == len(poses)
    assert action["demoblend_take_file"] == str(raw)
    print(f"VMC vs replay: largest channel difference {worst:.2e}")


class Pty:
    """A pseudo-terminal: the test is the vest on the master side, VestSource reads the slave."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.closed = False

    def write_all(self, data, timeout_s=10.0):
        view = memoryview(data)
        deadline = time.monotonic() + timeout_s
        while view:
            assert time.monotonic() < deadline, "pty write timed out"
            _, ready, _ = select.select([], [self.master], [], 0.05)
            if ready:
                view = view[os.write(self.master, view[:4096]):]

    def unplug(self):
        if not self.closed:
            self.closed = True
            os.close(self.master)
            os.close(self.slave)


@pytest.fixture
def pty():
    made = Pty()
    yield made
    made.unplug()


def _vest_frames(m, take):
    """The vest take's orientation samples as MDV1 wire frames, one bundle per device time."""
    ids = {v: k for k, v in m.mdv1.DEFAULT_BODY_PARTS.items()}
    bundles = {}
    for s in take.samples:
        if s.source == "vest" and s.kind == m.sample.Kind.ORIENTATION:
            bundles.setdefault((s.t_device, s.seq), []).append(s)
    wires = []
    for (t_device, seq), samples in sorted(bundles.items(), key=lambda kv: kv[0][0]):
        readings = tuple(m.mdv1.SensorReading(ids[s.channel], tuple(s.data), 0) for s in samples)
        frame = m.mdv1.ImuBundle(int(seq) & 0xFFFF, int(round(t_device * 1e6)), readings)
        wires.append(m.mdv1.encode(frame))
    return wires


def _vest_only(m, take):
    keep = [s for s in take.samples if (s.source == "vest" and s.kind == m.sample.Kind.ORIENTATION)
            or s.channel == "buttons"]
    return m.takefile.Take(take.path, take.header, keep)


def test_vest_frames_through_a_pty_give_the_poses_of_the_replay(rig, takes, m, pty):
    take = _vest_only(m, m.takefile.read_take(takes / "pointing_vest.dbtake"))
    mapping = m.capture.Mapping(m.capture.RigBridge(rig).skeleton, m.capture.armature_bone_map(rig), "vest")
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    orientations = m.takefile.Take(take.path, take.header, [s for s in take.samples if s.channel != "buttons"])
    reference = _record_replay(m, rig, orientations, calibration, "replay", kind="vest")

    wires = _vest_frames(m, take)
    source = m.serial_sources.VestSource(port=pty.path)
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        calibration=calibration, kind="vest", take_prefix="pty", push_undo=False))
    session.start()
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        assert session.start_recording(by="test")
        for k in range(0, len(wires), 50):
            pty.write_all(b"".join(wires[k:k + 50]))
            session.pump()
        _pump_until(session, lambda: session.recorder.tallies.get("vest") is not None
                    and session.recorder.tallies["vest"].samples >= 5 * len(wires), 20.0)
        assert session.stop_recording(reason="test")
        _pump_until(session, lambda: session.idle, 10.0)
    finally:
        session.stop("done")
    assert source.parser.stats.malformed == 0
    worst = _assert_same_poses(m, reference, bpy.data.actions[session.takes[0]], atol=1e-4)  # MDV1 carries Q14 quaternions
    print(f"pty vs replay: largest channel difference {worst:.2e}")


def test_an_unplug_while_recording_keeps_the_frames_recorded(rig, takes, m, pty, tmp_path):
    take = _vest_only(m, m.takefile.read_take(takes / "pointing_vest.dbtake"))
    mapping = m.capture.Mapping(m.capture.RigBridge(rig).skeleton, m.capture.armature_bone_map(rig), "vest")
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    wires = _vest_frames(m, take)
    half = len(wires) // 2
    source = m.serial_sources.VestSource(port=pty.path)
    raw = tmp_path / "unplugged.dbtake"
    session = m.capture.LiveSession(rig, [source], calibration=calibration, kind="vest", take_prefix="Unplug",
                                    push_undo=False, raw_take_path=raw)
    session.start()
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        assert session.start_recording(by="test")
        pty.write_all(b"".join(wires[:half]))
        _pump_until(session, lambda: source.parser.stats.frames >= half, 20.0)
        pty.unplug()  # the USB cable comes out mid-take
        _pump_until(session, lambda: session.idle, 10.0)
        messages = session.pop_messages()
    finally:
        session.stop("done")
    assert session.takes == ["Unplug 001"], messages
    action = bpy.data.actions["Unplug 001"]
    seconds = (half - 1) / 100.0  # the vest streams at 100 Hz
    assert abs(action["demoblend_frames"] - (1 + seconds * 30)) <= 2
    assert "vest" in action["demoblend_stop_reason"] and "error" in action["demoblend_stop_reason"]
    assert any("everything recorded so far is kept" in text for _level, text in messages)
    kept = m.takefile.read_take(raw)
    # every frame sent is in the raw take once; held re-sends (FLAG_STALE: the vest fell silent
    # before the unplug, for however long the machine took) are not frames and are not counted
    sent = [s for s in kept.samples if s.kind == m.sample.Kind.ORIENTATION and not s.flags & m.sample.FLAG_STALE]
    assert len(sent) == half * 5
    assert not kept.damaged


# ---------------------------------------------------------------------------------------
# While streaming: record from the panel, hide meshes, undo, file loads, disable
# ---------------------------------------------------------------------------------------


def _replay_session(m, obj, path, speed=None, loop=False, **options):
    take = m.capture.load_take(path)
    mapping = m.capture.mapping_for_take(obj, take)
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    types, offsets = m.capture.take_setup(take)
    source = m.replay.ReplaySource(take, speed=speed, loop=loop)
    config = m.capture.SessionConfig(calibration=calibration, source_types=types, tracker_point_offsets=offsets,
                                     **options)
    session = m.capture.LiveSession(obj, [source], config)
    return session, source


def test_record_operator_and_hidden_meshes_while_streaming(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 2)
    body = bpy.data.objects.new("Body", bpy.data.meshes.new("Body"))
    bpy.context.collection.objects.link(body)
    body.parent = rig
    body.modifiers.new("Armature", "ARMATURE").object = rig
    with pytest.raises(RuntimeError, match="Start the stream first"):
        bpy.ops.demoblend.record()
    session, source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, hide_meshes=True,
                                      take_prefix="Panel", push_undo=False)
    session.start()
    try:
        assert body.hide_viewport, "deforming meshes are hidden while streaming"
        _pump_until(session, lambda: session.poses_written > 0, 10.0)
        started = time.monotonic()
        assert bpy.ops.demoblend.record() == {"FINISHED"}  # start: from the panel or Shift+Alt+R
        assert session.recording is not None
        _pump_until(session, lambda: time.monotonic() - started > 1.0, 10.0)
        assert bpy.ops.demoblend.record() == {"FINISHED"}  # stop: one Action
        status = {line.name: line for line in session.status}
        assert status and all(line.state == "streaming" for line in status.values())
        assert all(line.rate_hz > 0.0 for line in status.values())  # the status line shows each rate
    finally:
        session.stop("done")
    assert not body.hide_viewport, "and shown again after"
    assert session.takes == ["Panel 001"]
    action = bpy.data.actions["Panel 001"]
    assert action["demoblend_started_by"] == "the user" and not action.pose_markers
    first_s, last_s = action["demoblend_take_range_s"]
    assert last_s > first_s  # the span between the two presses
    # one frame per 1/30 s of the recorded span: the device timestamps are the timebase
    assert abs(action["demoblend_frames"] - (1 + round(30 * (last_s - first_s)))) <= 1
    assert session.poses_written > 0


def test_a_key_runs_a_command_of_the_table_through_command_run(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    with pytest.raises(RuntimeError, match="Start the stream first"):
        bpy.ops.demoblend.command_run(name="record_toggle")
    session, _source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False,
                                       take_prefix="Key")
    session.start()
    try:
        _pump_until(session, lambda: session.poses_written > 0, 10.0)
        assert bpy.ops.demoblend.command_run(name="record_toggle") == {"FINISHED"}
        assert session.is_recording
        started = time.monotonic()
        _pump_until(session, lambda: time.monotonic() - started > 0.5, 10.0)
        assert bpy.ops.demoblend.command_run(name="param_mark") == {"FINISHED"}
        _pump_until(session, lambda: time.monotonic() - started > 1.0, 10.0)
        assert bpy.ops.demoblend.command_run(name="record_toggle") == {"FINISHED"}
        _pump_until(session, lambda: session.idle, 10.0)
        with pytest.raises(RuntimeError, match="No controller command 'nope'"):
            bpy.ops.demoblend.command_run(name="nope")
    finally:
        session.stop("done")
    assert session.takes == ["Key 001"]
    action = bpy.data.actions["Key 001"]
    assert action["demoblend_started_by"] == "a key" and action.pose_markers[0].name == "param"


def test_the_controller_calibrates_records_and_marks_the_stroke_live(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "controller.dbtake"
    demos = synthetic_take.write(path, 2)
    source = m.replay.ReplaySource(m.capture.load_take(path), speed=None)
    pulses = []
    source.pulse = lambda: pulses.append(time.monotonic())  # what WiiMoteSource.pulse does: a rumble
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        performer="Cy", performer_path=tmp_path / "Cy.json", take_prefix="Live", push_undo=False))
    assert not session.is_calibrated
    # the WiiMote is known by its type, from the take's header ("hid.wiimote"), not by its name
    assert m.commands.controller_kind(session.source_types["wiimote"]) == "wiimote"
    session.start()
    try:
        _pump_until(session, lambda: session.finished, 20.0)
    finally:
        session.stop("done")
    messages = session.pop_messages()
    assert session.takes == ["Live 001", "Live 002"], messages
    assert len(pulses) == 1 + 3 * len(demos)  # Home, then A, B, A per demonstration
    store = rig.data.demoblend_calibration
    assert store.origin == "wiimote Home" and store.performer == "Cy"
    assert json.loads((tmp_path / "Cy.json").read_text())["calibration"] == json.loads(store.data)
    for name, (start, stroke, end) in zip(session.takes, demos):
        action = bpy.data.actions[name]
        assert action.pose_markers[0].frame == 1 + round((stroke - start) * 30)
        assert abs(action.frame_range[1] - (1 + (end - start) * 30)) <= 1
        assert action["demoblend_calibration_origin"] == "wiimote Home"


def test_stream_without_a_take_runs_the_configured_devices_blocking_in_background(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "devices.dbtake"
    demos = synthetic_take.write(path, 2)
    settings = bpy.context.scene.demoblend_capture
    settings.use_replay, settings.replay_path, settings.replay_speed = True, str(path), 0.0
    settings.save_performer_file = False
    # background mode: the modal runner runs the stream's steps blocking, until the replay ends
    assert bpy.ops.demoblend.stream(duration=60.0) == {"FINISHED"}
    assert m.capture.active_session() is None
    takes = _actions("Take_")
    assert [a.name for a in takes] == ["Take_01", "Take_02"]  # WiiMote Home, then A ... A per demonstration
    for action, (start, stroke, _end) in zip(takes, demos):
        assert action.pose_markers[0].frame == 1 + round((stroke - start) * 30)
    assert rig.data.demoblend_calibration.origin == "wiimote Home"


def test_a_controller_command_is_a_row_of_the_table_and_the_controller_is_known_by_its_type(m):
    commands, Sample, Kind = m.commands, m.sample.Sample, m.sample.Kind
    bits = m.wiimote.BUTTON_BITS
    minus_and_a = bits["minus"] | bits["a"]
    sample = Sample("remote", "buttons", 0, None, None, Kind.BUTTONS, (minus_and_a, minus_and_a, 0))
    # by type: a WiiMote named "remote" is a controller, a device named "wiimote" of another type is not
    assert commands.presses_in(sample, {"remote": m.wiimote_source.WiiMoteSource.source_type}) == [
        ("wiimote", "a", "record_toggle")]
    named_wiimote = Sample("wiimote", "buttons", 0, None, None, Kind.BUTTONS, sample.data)
    assert commands.presses_in(named_wiimote, {"wiimote": "serial.5dt"}) == []
    taken = []
    commands.add_command("example_next", lambda press: taken.append(press.label) or True, "the next example",
                         label="next")
    commands.bind("wiimote", "minus", "example_next")  # a button no every-phase row has
    try:
        presses = commands.presses_in(sample, {"remote": "hid.wiimote"})
        assert presses == [("wiimote", "a", "record_toggle"), ("wiimote", "minus", "example_next")]  # in bit order
        press = commands.Press(None, "example_next", "wiimote", "minus", "remote", 0, None)
        assert commands.run_press(press) and taken == ["remote Minus"]
        assert "Minus: next" in commands.button_legend("wiimote")
        with pytest.raises(ValueError, match="exists already"):
            commands.add_command("example_next", lambda press: True, "again")
    finally:
        commands.remove_command("example_next")
    assert ("wiimote", "minus") not in commands.BINDINGS and "example_next" not in commands.COMMANDS
    legend = commands.button_legend("wiimote")  # the capture's rows first; other tools may add theirs
    assert legend.startswith("A: record  B: stroke  Home: calibrate") and "Minus" not in legend


def _event(kind, value="PRESS", ctrl=False, shift=False):
    """An event as the window manager hands it to a modal (background mode makes none)."""
    return types.SimpleNamespace(type=kind, value=value, ctrl=ctrl, oskey=False, shift=shift)


def _modal_operator(m, cls, job):
    """An operator class's own modal() and cancel() on a stand-in instance (an Operator cannot
    be instantiated outside bpy.ops), its job started on the modal runner with a real
    window-manager timer, as invoke() does through `modal_runner.start_modal` (which adds the
    modal handler of a window background mode does not have); only report() is recorded."""
    operator = type(cls.__name__, (), {"modal": cls.modal, "cancel": cls.cancel})()
    operator.reports = []
    operator.report = lambda level, text: operator.reports.append((level, text))
    job.start(bpy.context)
    runner = m.runner.ModalRunner(job)
    runner.add_timer(bpy.context.window_manager, None)
    operator._modal_runner = runner
    return operator


def _stream_operator(m, session):
    """The streaming operator's modal on `session` (see `_modal_operator`)."""
    return _modal_operator(m, m.ops.DEMOBLEND_OT_stream, m.capture.StreamJob(session))


def _esc_until_over(operator, timeout_s=10.0):
    """Esc only asks the stream to stop: the timer ticks after it end it, its take written."""
    result = operator.modal(bpy.context, _event("ESC"))
    deadline = time.monotonic() + timeout_s
    while result == {"RUNNING_MODAL"}:
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.002)
        result = operator.modal(bpy.context, _event("TIMER"))
    return result


def _tick_until(operator, done, timeout_s=10.0):
    """Timer events into the modal until `done()`; each must keep it running."""
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, "timed out"
        assert operator.modal(bpy.context, _event("TIMER")) == {"RUNNING_MODAL"}
        time.sleep(0.002)


def test_the_modal_refuses_undo_streams_on_timer_ticks_and_esc_keeps_the_take(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    classify = m.runner.classify_event
    assert classify(_event("Z", ctrl=True)) == classify(_event("Z", ctrl=True, shift=True)) == "UNDO"
    assert classify(_event("Z", value="RELEASE", ctrl=True)) == "PASS"
    assert classify(_event("Z")) == "PASS"  # a plain Z is the user's
    assert classify(_event("ESC")) == "STOP" and classify(_event("ESC", value="RELEASE")) == "PASS"
    assert classify(_event("TIMER")) == "TIMER" and classify(_event("MOUSEMOVE")) == "PASS"

    session, source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False)
    operator = _stream_operator(m, session)  # starts the session
    try:
        # the timer ticks pump the session: the rig moves
        _tick_until(operator, lambda: session.poses_written > 0)
        # Ctrl+Z is swallowed with a message; the stream runs on
        assert operator.modal(bpy.context, _event("Z", ctrl=True)) == {"RUNNING_MODAL"}
        assert operator.reports == [({"WARNING"}, m.capture.StreamJob.undo_refused)]
        assert operator.modal(bpy.context, _event("MOUSEMOVE")) == {"PASS_THROUGH"}
        # Edit > Undo from the menu cannot be refused: the stream survives it and keeps posing the rig
        bpy.ops.ed.undo_push(message="before")
        bpy.ops.ed.undo_push(message="after")
        bpy.ops.ed.undo()
        assert session.running and m.capture.active_session() is session
        assert any("undo while streaming" in text for _l, text in session.pop_messages())
        written = session.poses_written
        _tick_until(operator, lambda: session.poses_written > written)
        # Esc during a recording stops the stream, keeps the take and removes the timer
        assert session.start_recording(by="test")
        _tick_until(operator, lambda: session.poses_written > written + 30)
        assert _esc_until_over(operator) == {"FINISHED"}
        assert not session.running and not source.running and operator._modal_runner.timer is None
        assert session.takes == ["Take 001"]
        action = bpy.data.actions["Take 001"]
        assert action["demoblend_stop_reason"] == "Esc" and action["demoblend_frames"] >= 5
        assert any("recorded 'Take 001'" in text for _level, text in operator.reports)
    finally:
        session.stop("done")


def test_a_cancelled_modal_writes_its_take_and_a_failing_tick_releases_the_devices(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    # Blender cancels a modal it ends itself (its window closes): the take recorded is kept
    session, source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False,
                                      take_prefix="Cancelled")
    operator = _stream_operator(m, session)
    try:
        assert session.start_recording(by="test")
        _tick_until(operator, lambda: session.poses_written > 10)
        operator.cancel(bpy.context)
        assert not session.running and not source.running and operator._modal_runner.timer is None
        assert session.takes == ["Cancelled 001"]
    finally:
        session.stop("done")

    # a bug inside one tick: reported with the generic prefix, the stream stopped, every device closed
    session, source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False)
    operator = _stream_operator(m, session)

    def broken(*_args):
        raise ZeroDivisionError("a bug in the mapping")

    try:
        _tick_until(operator, lambda: session.poses_written > 0)
        session.mapping.map_live = broken
        deadline = time.monotonic() + 10.0
        result = {"RUNNING_MODAL"}
        while result == {"RUNNING_MODAL"} and time.monotonic() < deadline:  # until a tick has new data
            result = operator.modal(bpy.context, _event("TIMER"))
            time.sleep(0.002)
        assert result == {"CANCELLED"}
        assert not session.running and not source.running and m.capture.active_session() is None
        assert operator._modal_runner.timer is None
        level, text = operator.reports[-1]
        assert level == {"ERROR"} and text.startswith("DemoBlend internal error (ZeroDivisionError)")
    finally:
        session.stop("done")


def test_the_calibrate_countdown_captures_the_t_pose_after_it_and_esc_cancels_it(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    take = m.capture.load_take(path)
    source_types, offsets = m.capture.take_setup(take)
    source = m.replay.ReplaySource(take, speed=1.0, loop=True)
    session = m.capture.LiveSession(rig, [source], controller=False, push_undo=False, source_types=source_types,
                                    tracker_point_offsets=offsets)

    def countdown(seconds):
        """The calibrate operator's own modal on a stand-in instance, its countdown job on the runner."""
        return _modal_operator(m, m.ops.DEMOBLEND_OT_calibrate, m.capture.CountdownJob(seconds))

    session.start()
    try:
        _pump_until(session, lambda: session.status and session.status[0].state == "streaming", 5.0)
        cancelled = countdown(3.0)
        assert cancelled.modal(bpy.context, _event("TIMER")) == {"RUNNING_MODAL"}
        assert cancelled.modal(bpy.context, _event("MOUSEMOVE")) == {"PASS_THROUGH"}
        assert cancelled.modal(bpy.context, _event("ESC")) == {"CANCELLED"}
        assert cancelled._modal_runner.timer is None and session.calibrating is None
        assert ({"INFO"}, "Calibration cancelled") in cancelled.reports
        operator = countdown(0.3)
        # the stream's 120 Hz timer events reach this modal too: they do not shorten the count
        results = [operator.modal(bpy.context, _event("TIMER")) for _ in range(40)]
        assert results == [{"RUNNING_MODAL"}] * 40 and "T-pose in 1 s" in operator._modal_runner.job.header_text
        time.sleep(0.35)
        assert operator.modal(bpy.context, _event("TIMER")) == {"FINISHED"}
        assert operator._modal_runner.timer is None
        assert session.calibrating is not None  # the half second after the countdown is still to come
        _pump_until(session, lambda: session.is_calibrated, 10.0)
        assert rig.data.demoblend_calibration.origin == "the Calibrate countdown"
        assert json.loads(rig.data.demoblend_calibration.data)["scale_factors"]
        # Blender ending the countdown itself (a file load) removes its timer too
        ended = countdown(3.0)
        ended.cancel(bpy.context)
        assert ended._modal_runner.timer is None
    finally:
        session.stop("done")


def test_the_stream_stops_when_a_file_is_loaded(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    session, source = _replay_session(m, rig, path, speed=1.0, controller=False, push_undo=False, raw_take_path=tmp_path / "raw.dbtake")
    session.start()
    assert source.running and m.capture.active_session() is session
    bpy.ops.wm.read_homefile(use_empty=True)
    assert not session.running and not source.running and m.capture.active_session() is None
    assert m.takefile.read_take(tmp_path / "raw.dbtake").complete  # the raw take is closed cleanly


def test_the_stream_stops_when_blender_quits(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    session, source = _replay_session(m, rig, path, speed=1.0, controller=False, push_undo=False)
    session.start()
    # Blender 5.x runs exit_pre handlers; 4.5 has none, so Python's atexit does it there
    hooks = [fn for fn in getattr(bpy.app.handlers, "exit_pre", []) if fn.__module__.startswith(PACKAGE)]
    assert hooks or bpy.app.version < (5, 0, 0)
    for fn in hooks or [m.registry._at_exit]:
        fn()
    assert not session.running and not source.running


def test_disabling_the_extension_stops_the_stream(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    session, source = _replay_session(m, rig, path, speed=1.0, controller=False, push_undo=False)
    session.start()
    try:
        # a running modal (the countdown) is freed by Blender without cancel(): its timer must go too
        countdown = _modal_operator(m, m.ops.DEMOBLEND_OT_calibrate, m.capture.CountdownJob(3.0))
        assert countdown.modal(bpy.context, _event("TIMER")) == {"RUNNING_MODAL"}
        addon_utils.disable(PACKAGE, default_set=True)
        assert not session.running and not source.running
        assert countdown._modal_runner.timer is None and not countdown._modal_runner.job.succeeded
    finally:
        addon_utils.enable(PACKAGE, default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    assert "demoblend.record" in {kmi.idname for km in bpy.context.window_manager.keyconfigs.addon.keymaps
                                  for kmi in km.keymap_items}


def test_the_capture_panels_draw_idle_and_while_streaming(rig, m, tmp_path):
    import synthetic_take
    import ui_layout

    panels = [bpy.types.DEMOBLEND_PT_capture_devices, bpy.types.DEMOBLEND_PT_capture_calibrate,
              bpy.types.DEMOBLEND_PT_capture_stream]
    assert all(p.bl_parent_id == "DEMOBLEND_PT_main" and p.bl_category == "DemoBlend" for p in panels)
    settings = bpy.context.scene.demoblend_capture
    for name in ("use_replay", "use_vmc", "use_vrpn", "use_vest", "use_glove", "use_imu", "use_wiimote"):
        setattr(settings, name, True)
    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    settings.replay_path = str(path)

    def draw_all():
        return [text for panel in panels for text in ui_layout.labels(ui_layout.draw(panel))]

    idle = draw_all()
    assert "'DemoBlend Humanoid' is not calibrated" in idle
    assert {"A: record", "B: stroke", "Home: calibrate"} <= set(idle)  # the WiiMote's rows of the command table
    assert not any(text.startswith("glove.") for text in idle)
    m.capture.store_glove_calibration(rig, {"glove.R": {"open": [0.1] * 5, "fist": [0.9] * 5},
                                            "glove.L": {"open": [0.1] * 5, "fist": []}})
    idle = draw_all()
    assert "glove.R: open hand and fist captured" in idle and "glove.L: half captured" in idle
    session, _source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False)
    session.start()
    try:
        _pump_until(session, lambda: session.status and session.status[0].state == "streaming", 5.0)
        streaming = draw_all()
    finally:
        session.stop("done")
    assert any(text.startswith("replay:short.dbtake: streaming") for text in streaming)
    assert "0 takes recorded" in streaming


# ---------------------------------------------------------------------------------------
# Calibration operators
# ---------------------------------------------------------------------------------------


def test_calibrate_from_a_take_writes_the_armature_and_a_performer_file_loadable_on_another_rig(
        rig, takes, m, tmp_path):
    settings = bpy.context.scene.demoblend_capture
    settings.performer = "Ada"
    settings.calibration_directory = str(tmp_path)
    assert bpy.ops.demoblend.calibrate(take=str(takes / "pointing.dbtake")) == {"FINISHED"}
    store = rig.data.demoblend_calibration
    assert store.performer == "Ada" and store.filepath == str(tmp_path / "Ada.json")
    payload = json.loads((tmp_path / "Ada.json").read_text())
    assert payload["format"] == "demoblend-performer" and set(payload["tpose"]) >= {"spine", "head", "hand.L", "hand.R"}
    assert payload["calibration"] == json.loads(store.data)

    # the same performer on a rig of other bone names: re-measured from the saved T-pose
    other = mixamo_rig()
    _detect(other)
    assert bpy.ops.demoblend.calibration_load(filepath=str(tmp_path / "Ada.json")) == {"FINISHED"}
    loaded = json.loads(other.data.demoblend_calibration.data)
    assert loaded["bones"]["hand.R"] == "mixamorig:RightHand"
    # and a stored calibration maps a take without calibrating again
    assert bpy.ops.demoblend.stream(take=str(takes / "pointing.dbtake"), calibration="STORED") == {"FINISHED"}
    assert len(_actions("pointing_")) >= 12
    assert "Ada.json" in _actions("pointing_")[0]["demoblend_calibration_origin"]
    # without a chosen folder, performer files go to the extension's user folder
    settings.calibration_directory = ""
    settings.performer = "Bo"
    assert bpy.ops.demoblend.calibrate(take=str(takes / "pouring.dbtake")) == {"FINISHED"}
    users = pathlib.Path(bpy.utils.extension_path_user(PACKAGE, path="performers"))
    assert pathlib.Path(other.data.demoblend_calibration.filepath) == users / "Bo.json"
    assert (users / "Bo.json").exists()


def test_a_session_from_the_devices_panel_keeps_its_raw_take_in_the_user_folder(rig, m):
    settings = bpy.context.scene.demoblend_capture
    settings.use_wiimote = False
    settings.use_vmc = True
    settings.vmc_port = 0  # any free port, on 127.0.0.1 (the default address)
    settings.vmc_mapping = "tracker:hand.R=hand.R"
    session = m.capture.session_from_settings(bpy.context, rig)
    (source,) = session.sources
    assert (source.address, source.decoder.mapping) == ("127.0.0.1", {"tracker:hand.R": "hand.R"})
    users = pathlib.Path(bpy.utils.extension_path_user(PACKAGE, path="takes"))
    assert session.raw_take_path.parent == users and session.raw_take_path.suffix == ".dbtake"
    session.start()
    try:
        assert source.wait_state([m.source.SourceState.STALE], 5.0)
        session.pump()
    finally:
        session.stop("done")
    assert m.takefile.read_take(session.raw_take_path).complete
    settings.vmc_mapping = "hand.R"
    with pytest.raises(m.capture.CaptureError, match="must read name=body_part"):
        m.capture.session_from_settings(bpy.context, rig)
    settings.use_vmc = False
    with pytest.raises(m.capture.CaptureError, match="no device source is enabled"):
        m.capture.session_from_settings(bpy.context, rig)


def _glove_line(values):
    return ",".join(f"{v:g}" for v in values) + "\n"


def test_the_glove_is_calibrated_live_through_a_pty_and_the_fingers_follow_it(rig, m, ext, pty, tmp_path):
    import synthetic_take

    fingers = ext("solver.fingers")
    path = tmp_path / "trackers.dbtake"
    synthetic_take.write(path, 1, glove=False)
    take = m.capture.load_take(path)
    calibration, tpose, _how = m.capture.calibrate_from_take(m.capture.mapping_for_take(rig, take), take)
    performer_file = m.capture.write_performer_file(tmp_path / "Gil.json", calibration, tpose, performer="Gil")
    trackers = m.replay.ReplaySource(take, speed=1.0, loop=True)
    glove = m.serial_sources.CsvGloveSource(port=pty.path, channel="glove.R")
    session = m.capture.LiveSession(rig, [trackers, glove], m.capture.SessionConfig(
        calibration=calibration, performer_path=performer_file, controller=False, push_undo=False))
    with pytest.raises(RuntimeError, match="Start the stream"):
        bpy.ops.demoblend.glove_calibrate(pose="OPEN")
    open_hand, fist = (100, 120, 110, 105, 90), (900, 880, 910, 870, 860)
    half = tuple((a + b) / 2 for a, b in zip(open_hand, fist))
    chains = session.mapping.live.fingers["R"]

    def hold(values, readings=m.capture.GLOVE_CAPTURE_READINGS + 5):
        """The performer holds a hand pose: the glove prints that many lines."""
        before = glove.parser.stats.frames
        pty.write_all(("\n" + _glove_line(values) * readings).encode())  # "\n": the first line read is skipped
        _pump_until(session, lambda: glove.parser.stats.frames >= before + readings, 10.0)
        written = session.poses_written
        _pump_until(session, lambda: session.poses_written > written + 2 and not glove.pending_count(), 10.0)

    def finger_pose():
        rotations, _locations = session.bridge.read_pose(rig)
        return rotations[chains.index]

    session.start()
    try:
        assert glove.wait_state([m.source.SourceState.STREAMING, m.source.SourceState.STALE], 5.0)
        with pytest.raises(RuntimeError, match=r"glove \(glove.R\) sends no readings"):
            bpy.ops.demoblend.glove_calibrate(pose="OPEN")
        hold(open_hand)
        # raw readings: the fingers stay as they are, and the user is told why
        assert any("raw readings" in text for _level, text in session.pop_messages())
        assert np.allclose(finger_pose(), [1.0, 0.0, 0.0, 0.0])
        assert bpy.ops.demoblend.glove_calibrate(pose="OPEN") == {"FINISHED"}
        assert glove.calibration.open_values == pytest.approx(open_hand) and not glove.calibration.complete
        hold(fist)
        assert np.allclose(finger_pose(), [1.0, 0.0, 0.0, 0.0])  # half a calibration normalises nothing yet
        assert bpy.ops.demoblend.glove_calibrate(pose="FIST") == {"FINISHED"}
        assert glove.calibration.complete
        # stored with the performer calibration: on the armature and in the performer file
        stored = json.loads(rig.data.demoblend_calibration.glove)
        assert stored == {"glove.R": {"open": list(map(float, open_hand)), "fist": list(map(float, fist))}}
        assert json.loads(performer_file.read_text())["glove"] == stored
        # now the glove sends normalised curls, and the live pose curls every finger by them
        hold(half)
        expected = fingers.finger_curl_rotations(chains, np.full(5, 0.5))
        assert np.allclose(np.abs(np.sum(finger_pose() * expected, axis=-1)), 1.0, atol=1e-6)
        assert np.min(np.abs(finger_pose()[:, 0])) < 0.99  # really bent, not at rest
        hold(fist)
        expected = fingers.finger_curl_rotations(chains, np.ones(5))
        assert np.allclose(np.abs(np.sum(finger_pose() * expected, axis=-1)), 1.0, atol=1e-6)
    finally:
        session.stop("done")
    # the next stream on this armature starts with the glove calibrated
    again = m.serial_sources.CsvGloveSource(port=pty.path, channel="glove.R")
    assert not again.calibration.complete
    m.capture.LiveSession(rig, [again], m.capture.SessionConfig(calibration=calibration, push_undo=False))
    assert again.calibration.complete and again.calibration.to_dict() == stored["glove.R"]
    # and the performer file carries it onto another armature
    other = mixamo_rig()
    _detect(other)
    assert "glove.R calibrated" in m.capture.load_calibration(other, performer_file)
    assert json.loads(other.data.demoblend_calibration.glove) == stored


def test_a_take_with_raw_glove_readings_re_solves_with_the_stored_glove_calibration(rig, m, tmp_path):
    import synthetic_take

    curls, counts = tmp_path / "curls.dbtake", tmp_path / "counts.dbtake"
    synthetic_take.write(curls, 1)                         # a calibrated glove: curls 0..1
    synthetic_take.write(counts, 1, glove_raw_scale=800.0)  # the same hand before calibration: raw counts
    finger = 'pose.bones["index_02.R"].rotation_quaternion'

    def finger_keys(path):
        assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
        (action,) = _actions(f"{path.stem}_")
        keys = _channels(m, action)[finger]
        bpy.data.actions.remove(action)
        return keys

    frames, reference = finger_keys(curls)
    assert np.ptp(reference, axis=0).max() > 0.05  # the finger curls and opens
    raw_frames, raw = finger_keys(counts)
    assert np.array_equal(raw_frames, frames) and np.ptp(raw, axis=0).max() < 1e-9  # raw: left alone
    m.capture.store_glove_calibration(rig, {"glove.R": {"open": [0.0] * 5, "fist": [800.0] * 5}})
    again_frames, again = finger_keys(counts)
    assert np.array_equal(again_frames, frames) and np.allclose(again, reference, atol=1e-6)


def test_a_glove_on_a_hand_without_finger_bones_is_reported(rig, m, ext, tmp_path):
    import synthetic_take

    bone_map = ext("demoblend_addon.bone_map")
    for finger in ("thumb", "index", "middle", "ring", "pinky"):
        for k in (1, 2, 3):
            bone_map.set_role(rig, f"{finger}_{k:02d}.R", "")
    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)  # a right glove at 60 Hz
    session, _source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False)
    session.start()
    try:
        _pump_until(session, lambda: session.poses_written > 5, 10.0)
    finally:
        session.stop("done")
    warnings = [text for level, text in session.pop_messages() if level == "WARNING"]
    assert any("no finger bones of the right hand: glove.R moves nothing" in text for text in warnings), warnings
    assert not any("left hand" in text for text in warnings)


def test_a_stream_without_a_glove_cannot_calibrate_one(rig, m, tmp_path):
    import synthetic_take

    path = tmp_path / "short.dbtake"
    synthetic_take.write(path, 1)
    session, _source = _replay_session(m, rig, path, speed=1.0, loop=True, controller=False, push_undo=False)
    session.start()
    try:
        with pytest.raises(RuntimeError, match="has no data glove to calibrate"):
            bpy.ops.demoblend.glove_calibrate(pose="FIST")
        with pytest.raises(m.capture.CaptureError, match="no data glove to calibrate in this stream"):
            session.calibrate_glove("FIST")
    finally:
        session.stop("done")
    assert not rig.data.demoblend_calibration.glove


def test_calibrate_without_a_stream_or_take_says_what_to_do(rig):
    with pytest.raises(RuntimeError, match="Start the stream"):
        bpy.ops.demoblend.calibrate()


# ---------------------------------------------------------------------------------------
# Bad input: a clear report, the scene untouched
# ---------------------------------------------------------------------------------------


def _scene_state(obj):
    pose = [tuple(pb.rotation_quaternion) + tuple(pb.location) for pb in obj.pose.bones]
    return (sorted(a.name for a in bpy.data.actions), pose, obj.data.demoblend_calibration.data,
            obj.animation_data.action if obj.animation_data else None)


def test_bad_input_is_reported_and_leaves_the_scene_untouched(rig, takes, tmp_path):
    before = _scene_state(rig)
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.demoblend.stream(take=str(tmp_path / "missing.dbtake"))
    not_a_take = tmp_path / "notes.dbtake"
    not_a_take.write_bytes(b"hello, this is not a take")
    with pytest.raises(RuntimeError, match="not a DemoBlend take file"):
        bpy.ops.demoblend.stream(take=str(not_a_take))
    # a damaged take is no longer refused: tests/blender/test_take_damage.py (issue 9)
    assert _scene_state(rig) == before

    bare = bpy.data.objects.new("Bare", bpy.data.armatures.new("Bare"))
    bpy.context.collection.objects.link(bare)
    bpy.context.scene.demoblend.armature = bare
    with pytest.raises(RuntimeError, match="'Bare' has no bone map: detect it"):
        bpy.ops.demoblend.stream(take=str(takes / "pointing.dbtake"))
    assert sorted(a.name for a in bpy.data.actions) == before[0] and not bare.data.demoblend_calibration.data
