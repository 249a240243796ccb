"""Capture onto the rigs animators bring, in real Blender with Blender's own importers.

A Perception Neuron BVH imported with the BVH importer ('Hips' under 'reference'), an
Unreal-style rig ('pelvis' under 'root', twist helpers, facing +X), the sample rig renamed
to Mixamo names, exported with the FBX exporter and imported back (object turned +90° about
X and scaled 0.01, both bone-orientation settings), and a generated Rigify rig (through its
controls): each streams a shipped take with `demoblend.stream`, and the hands at each
parameterization frame are checked against the solver and against the sample rig.
"""

import json
import time
import math
import pathlib
import sys

import numpy as np
import pytest

import bpy
import mathutils

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "rig_profiles"))
import rig_variants  # noqa: E402

TAKES = ROOT / "sample_rigs" / "takes"
POINTING = TAKES / "pointing.dbtake"
VEST = TAKES / "pointing_vest.dbtake"
PN_BVH = ROOT / "tests" / "data" / "pn-gestures" / "pointcenter2.bvh"
NS = 1_000_000_000
FPS = 30


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        recording = ext("demoblend_addon.recording")
        anim = ext("demoblend_addon.anim")
        takefile = ext("demoblend_addon.devices.takefile")
        sample = ext("demoblend_addon.devices.sample")
        rig_targets = ext("demoblend_addon.rig_targets")
        bone_map = ext("demoblend_addon.bone_map")
        store = ext("demoblend_addon.capture.calibration_store")
        adapter = ext("demoblend_addon.mapping_adapter")
    return Modules


def _detect(obj):
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.demoblend.armature = obj
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return obj.data.demoblend_bone_map


def _stream(obj, take=POINTING):
    bpy.context.scene.render.fps = FPS
    _detect(obj) if not obj.data.demoblend_bone_map.roles else None
    assert bpy.ops.demoblend.stream(take=str(take)) == {"FINISHED"}
    prefix = f"{take.stem}_"
    return sorted((a for a in bpy.data.actions if a.name.startswith(prefix)), key=lambda a: a.name)


def _scale_factor(obj, part="hand.R"):
    """The calibration's scale for `part` (a vest calibration has one scale: part None)."""
    data = json.loads(obj.data.demoblend_calibration.data)
    return data["scale"] if part is None else data["scale_factors"][part]


def _param_hands(m, obj, actions, bones):
    """[(param frame, {bone: world head})] of each take's Action at its param frame."""
    out = []
    for action in actions:
        m.anim.assign(obj, action, action.slots[0])
        frame = next(mk.frame for mk in action.pose_markers if mk.name == "param")
        bpy.context.scene.frame_set(frame)
        out.append((frame, {b: np.array(obj.matrix_world @ obj.pose.bones[b].head) for b in bones}))
    return out


def _solver_frames(m, obj, take_path, action):
    """The solver's poses ((n, Js, 4), (n, Js, 3)) and MappedPose for every frame of a
    recorded take, mapped again from the take file on the rig's role tree with the
    calibration stored on the armature (`map_frames` on the same resampled grid)."""
    rec = m.recording
    take = m.capture.load_take(take_path)
    recorder = rec.Recorder(rec.Timebase(), preroll_s=1e9)
    for sample in take.samples:
        recorder.sink(sample, "take")
    t0 = recorder.first_ns("take") + round(action["demoblend_take_range_s"][0] * NS)
    n = int(action["demoblend_frames"])
    mapping = m.capture.mapping_for_take(obj, take)
    mapping.calibration = m.store.stored_or_none(obj, mapping.kind)
    kinds, scalars = (m.sample.Kind.POSE, m.sample.Kind.ORIENTATION), m.sample.Kind.SCALARS

    def keep(_source, channel, kind):
        return ((kind in kinds and (channel in mapping.parts or channel == mapping.position_part))
                or (kind is scalars and channel in m.adapter.FINGER_CHANNELS))

    segment = recorder.segment(rec.frame_time_ns(t0, FPS, 0), rec.frame_time_ns(t0, FPS, n - 1), keep=keep)
    frames = rec.resample_frames(segment, t0, FPS, 0, n)
    return mapping.map_frames(frames)


def _solver_wrists(m, obj, take_path, action):
    """The solver's wrist positions (world) and 'reached' flags for every frame of a take."""
    _rot, _trans, mapped = _solver_frames(m, obj, take_path, action)
    # the role tree stands as the rig does in the world, less the object's location
    location = np.array(obj.matrix_world.translation)
    return {side: mapped.wrist_positions[side] + location for side in "LR"}, mapped.reached


def _check_against_solver(m, obj, actions, take=POINTING, tolerance_m=1e-3):
    """The evaluated hands at every 5th frame of each take equal the solver's wrists (where reached)."""
    bone_map = m.bone_map.read(obj)
    checked = 0
    for action in actions[:3]:
        wrists, reached = _solver_wrists(m, obj, take, action)
        m.anim.assign(obj, action, action.slots[0])
        for frame in range(1, int(action["demoblend_frames"]) + 1, 5):
            bpy.context.scene.frame_set(frame)
            for side in "LR":
                if not reached[side][frame - 1]:
                    continue
                hand = np.array(obj.matrix_world @ obj.pose.bones[bone_map[f"hand.{side}"]].head)
                error = np.linalg.norm(hand - wrists[side][frame - 1])
                assert error <= tolerance_m, f"{obj.name} {action.name} frame {frame} hand.{side}: {error * 1000:.2f} mm"
                checked += 1
    assert checked > 20


def _sample_rig_hands(extension, take, scale_part):
    """A take on the sample rig: param-frame hands (world) and the calibration's scale."""
    import importlib

    anim = importlib.import_module(f"{extension.__name__}.demoblend_addon.anim")
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    actions = _stream(rig, take)
    hands = _param_hands(type("M", (), {"anim": anim}), rig, actions, ["hand.L", "hand.R"])
    return [(f, {"L": h["hand.L"], "R": h["hand.R"]}) for f, h in hands], _scale_factor(rig, scale_part)


@pytest.fixture(scope="module")
def sample_reference(extension):
    """The pointing take on the sample rig."""
    return _sample_rig_hands(extension, POINTING, "hand.R")


@pytest.fixture(scope="module")
def sample_vest_reference(extension):
    """The vest take on the sample rig."""
    return _sample_rig_hands(extension, VEST, None)


def _check_against_sample(m, obj, actions, reference, turn=np.eye(3), tolerance_m=2e-3, part="hand.R"):
    """Each param-frame hand is the sample rig's, turned as the rig faces and scaled by the
    calibration (the ratio of the scale factors), within `tolerance_m` after scale."""
    sample_hands, sample_scale = reference
    ratio = _scale_factor(obj, part) / sample_scale
    bone_map = m.bone_map.read(obj)
    hands = _param_hands(m, obj, actions, [bone_map["hand.L"], bone_map["hand.R"]])
    assert len(hands) == len(sample_hands) >= 4
    worst = 0.0
    for (frame, here), (sample_frame, there) in zip(hands, sample_hands):
        assert frame == sample_frame
        for side in "LR":
            expected = turn @ (ratio * there[side])
            worst = max(worst, np.linalg.norm(here[bone_map[f"hand.{side}"]] - expected) / ratio)
    assert worst <= tolerance_m, f"{obj.name}: a hand is {worst * 1000:.2f} mm (after scale) from the sample rig's"
    return ratio


# ---------------------------------------------------------------------------------------
# Rigs built from tables (Unreal style) and imported with Blender's importers (BVH, FBX)
# ---------------------------------------------------------------------------------------


def _build(name, bones):
    armature = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, armature)
    bpy.context.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for bone_name, parent, head, tail, roll in bones:
        bone = armature.edit_bones.new(bone_name)
        bone.head, bone.tail, bone.roll = head, tail, roll
        if parent is not None:
            bone.parent = armature.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = "QUATERNION"
    return obj


def test_an_unreal_style_rig_with_a_root_bone_and_twist_helpers_facing_x_streams_like_the_sample(
        m, sample_reference):
    bones, expected_map = rig_variants.unreal_style(scale=1.1)
    obj = _build("UE_Character", bones)
    turn = mathutils.Matrix.Rotation(math.radians(90.0), 4, "Z")  # faces +X
    obj.data.transform(turn)
    stored = _detect(obj)
    assert stored.profile == "unreal_ue4"
    assert m.bone_map.read(obj)["root"] == "pelvis" and obj.data.bones["pelvis"].parent.name == "root"
    actions = _stream(obj)
    assert len(actions) >= 4
    bag = m.anim.channelbag(actions[0], actions[0].slots[0])
    keyed = {fc.data_path.split('"')[1] for fc in bag.fcurves}
    assert "lowerarm_twist_01_r" in keyed and "root" not in keyed, "the twist helper is driven, the root is not"
    assert obj.pose.bones["root"].matrix_basis == mathutils.Matrix.Identity(4)
    _check_against_solver(m, obj, actions)
    ratio = _check_against_sample(m, obj, actions, sample_reference, turn=np.array(turn.to_3x3()))
    assert ratio == pytest.approx(1.1, rel=2e-3)


@pytest.mark.parametrize("facing_deg", [0.0, 90.0, 180.0])
def test_a_vest_take_on_an_unreal_style_rig_is_the_sample_rigs_turned_as_it_faces_and_scaled(
        m, sample_vest_reference, facing_deg):
    bones, _expected_map = rig_variants.unreal_style(scale=1.1)
    obj = _build("UE_Character", bones)
    turn = mathutils.Matrix.Rotation(math.radians(facing_deg), 4, "Z")  # +X, +Y: found, not assumed
    obj.data.transform(turn)
    _detect(obj)
    actions = _stream(obj, VEST)
    ratio = _check_against_sample(m, obj, actions, sample_vest_reference, turn=np.array(turn.to_3x3()), part=None)
    assert ratio == pytest.approx(1.1, rel=2e-3)


def test_a_perception_neuron_bvh_import_streams_through_its_reference_bone(m, sample_reference):
    assert bpy.ops.import_anim.bvh(filepath=str(PN_BVH), global_scale=0.01) == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    assert obj.data.bones["Hips"].parent.name == "reference"
    stored = _detect(obj)
    assert stored.profile == "perception_neuron"
    reference_before = obj.pose.bones["reference"].matrix_basis.copy()
    actions = _stream(obj)
    assert len(actions) >= 4
    # the imported bones keep their Euler mode: the take is keyed in it
    bag = m.anim.channelbag(actions[0], actions[0].slots[0])
    paths = {fc.data_path for fc in bag.fcurves}
    assert 'pose.bones["RightForeArm"].rotation_euler' in paths
    assert 'pose.bones["Hips"].location' in paths
    assert not any('"reference"' in p for p in paths), "the bone above the root keeps its own pose"
    assert obj.pose.bones["reference"].matrix_basis == reference_before
    _check_against_solver(m, obj, actions)


def _mixamo_fbx(tmp_path, m):
    """The sample rig with Mixamo names, in the Mixamo state (cm bones, object turned +90°
    about X and scaled 0.01), exported with Blender's FBX exporter."""
    assert bpy.ops.demoblend.sample_rig_add(name="Character") == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    cm = mathutils.Matrix.Rotation(math.radians(-90.0), 4, "X") @ mathutils.Matrix.Scale(100.0, 4)
    obj.data.transform(cm)
    obj.matrix_world = cm.inverted()
    for old, new in rig_variants.MIXAMO_NAMES.items():
        obj.data.bones[old].name = f"mixamorig:{new}"
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    path = tmp_path / "character.fbx"
    assert bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, object_types={"ARMATURE"},
                                    add_leaf_bones=False) == {"FINISHED"}
    return path


@pytest.mark.parametrize("automatic_bone_orientation", [False, True])
def test_a_mixamo_named_fbx_character_exported_and_imported_streams_like_the_sample(
        m, sample_reference, tmp_path, automatic_bone_orientation):
    path = _mixamo_fbx(tmp_path, m)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(path), automatic_bone_orientation=automatic_bone_orientation) \
        == {"FINISHED"}
    obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    assert obj.scale[0] == pytest.approx(0.01) and math.degrees(obj.rotation_euler[0]) == pytest.approx(90.0)
    stored = _detect(obj)
    assert stored.profile == "mixamo" and stored.rest_pose == "T_POSE"
    actions = _stream(obj)
    _check_against_solver(m, obj, actions)
    ratio = _check_against_sample(m, obj, actions, sample_reference)
    assert ratio == pytest.approx(1.0, rel=1e-3)


# ---------------------------------------------------------------------------------------
# A generated Rigify rig, through its controls
# ---------------------------------------------------------------------------------------


def _angle_deg(a, b):
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(a, b))))))


def _def_errors(m, rig, capture_rig, rotations, translations, frames):
    """(worst hand distance m, worst driven-bone angle °, its name) of the evaluated DEF bones
    against the solved pose at `frames` (1-based), through the depsgraph."""
    worst_hand, worst_angle, worst_bone = 0.0, 0.0, ""
    roles = capture_rig.roles
    hands = {capture_rig.bone_map[f"hand.{s}"] for s in "LR"}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = rig.evaluated_get(depsgraph)
        k = frame - 1
        positions, _rot = capture_rig.skeleton.fk(rotations[k], translations[k])
        wanted = roles.wanted_rotations(rotations[k], translations[k])
        for bone, rotation in wanted.items():
            pose_bone = evaluated.pose.bones[bone]
            angle = _angle_deg(np.array(pose_bone.matrix.to_quaternion()), rotation)
            if angle > worst_angle:
                worst_angle, worst_bone = angle, bone
        for bone in hands:
            j = capture_rig.skeleton.index(bone)
            worst_hand = max(worst_hand, float(np.linalg.norm(np.array(evaluated.pose.bones[bone].head) - positions[j])))
    return worst_hand, worst_angle, worst_bone


def test_a_generated_rigify_rig_streams_through_its_controls_and_keeps_the_fk_take_when_switched_to_ik(
        m, rigify_generated_file):
    bpy.ops.wm.open_mainfile(filepath=str(rigify_generated_file))
    rig = bpy.data.objects["rig"]
    stored = _detect(rig)
    assert stored.profile == "rigify_deform"
    bone_map = m.bone_map.read(rig)
    capture_rig = m.rig_targets.capture_rig(rig, bone_map)
    assert type(capture_rig).__name__ == "RigifyControlRig"
    actions = _stream(rig)
    assert len(actions) >= 4
    action = actions[0]
    bag = m.anim.channelbag(action, action.slots[0])
    keyed = {fc.data_path.split('"')[1] for fc in bag.fcurves}
    assert {"torso", "neck", "head", "upper_arm_fk.L", "forearm_fk.R", "hand_fk.R", "f_index.02.R", "hips",
            "chest", "tweak_spine.002"} <= keyed
    assert not any(bone.startswith(("DEF-", "ORG-", "MCH-")) for bone in keyed), "only controls are keyed"
    switch = bag.fcurves.find('pose.bones["upper_arm_parent.L"]["IK_FK"]')
    assert switch is not None and all(k.co[1] == 1.0 for k in switch.keyframe_points), "the take is keyed in FK"

    rotations, translations, _mapped = _solver_frames(m, rig, POINTING, action)
    m.anim.assign(rig, action, action.slots[0])
    param = next(mk.frame for mk in action.pose_markers if mk.name == "param")
    frames = sorted({1, param, len(rotations)} | set(range(1, len(rotations) + 1, 15)))
    hand, angle, bone = _def_errors(m, rig, capture_rig, rotations, translations, frames)
    assert hand <= 1e-3, f"a DEF hand is {hand * 1000:.2f} mm from the solved pose"
    assert angle <= 1.0, f"'{bone}' is {angle:.2f}° from the solved pose"

    # Switching the arm back to IK (its channel in the take) leaves the FK keys as they were
    fk_path = 'pose.bones["upper_arm_fk.L"].rotation_quaternion'
    before = m.anim.read_channel(bag, fk_path, 4)[1].copy()
    for key in switch.keyframe_points:
        key.co[1] = 0.0
    switch.update()
    bpy.context.scene.frame_set(param)
    ik_hand = np.array(rig.pose.bones["DEF-hand.L"].head)
    assert np.array_equal(m.anim.read_channel(bag, fk_path, 4)[1], before), "the FK take is intact"
    for key in switch.keyframe_points:
        key.co[1] = 1.0
    switch.update()
    bpy.context.scene.frame_set(param)
    fk_hand = np.array(rig.pose.bones["DEF-hand.L"].head)
    assert np.linalg.norm(ik_hand - fk_hand) > 0.05, "in IK the arm follows the IK controls, not the take"
    positions, _r = capture_rig.skeleton.fk(rotations[param - 1], translations[param - 1])
    assert np.linalg.norm(fk_hand - positions[capture_rig.skeleton.index("DEF-hand.L")]) <= 1e-3


# ---------------------------------------------------------------------------------------
# The vest's untracked arms
# ---------------------------------------------------------------------------------------


def _hands_below_shoulders(positions, skeleton, bone_map, sides):
    for side in sides:
        hand = positions[..., skeleton.index(bone_map[f"hand.{side}"]), 2]
        shoulder = positions[..., skeleton.index(bone_map[f"upper_arm.{side}"]), 2]
        assert np.all(hand < shoulder - 0.3), f"the untracked {side} arm is not hanging: hand {hand.max():.3f} m"


def test_with_a_vest_the_arms_without_a_sensor_hang_beside_the_body_at_every_frame(m):
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    actions = _stream(rig, VEST)
    assert len(actions) >= 4
    bone_map = m.bone_map.read(rig)
    for action in actions[:2]:  # the shipped vest has the right arm's sensors: the left one hangs
        m.anim.assign(rig, action, action.slots[0])
        for frame in range(1, int(action["demoblend_frames"]) + 1):
            bpy.context.scene.frame_set(frame)
            hand, shoulder = rig.pose.bones["hand.L"].head, rig.pose.bones["upper_arm.L"].head
            assert hand.z < shoulder.z - 0.3, f"{action.name} frame {frame}: the left hand is at {hand.z:.3f} m"
            assert abs(hand.x - shoulder.x) < 0.15, "beside the body, not out in a T-pose"
    # a vest with no arm sensor at all: both arms hang
    rotations, translations, _mapped = _solver_frames(m, rig, VEST, actions[0])
    take = m.capture.load_take(VEST)
    mapping = m.capture.mapping_for_take(rig, take)
    calibration, tpose, _how = m.capture.calibrate_from_take(mapping, take)
    without_arms = {p: v for p, v in tpose.items() if not p.startswith(("upper_arm", "forearm", "hand"))}
    mapping.calibrate(without_arms)
    positions, _r = mapping.skeleton.fk(rotations, translations)
    _hands_below_shoulders(positions, mapping.skeleton, bone_map, "L")
    frames = _vest_frames_without_arms(m, rig, actions[0], mapping)
    rot, trans, _out = mapping.map_frames(frames)
    positions, _r = mapping.skeleton.fk(rot, trans)
    _hands_below_shoulders(positions, mapping.skeleton, bone_map, "LR")
    # the rest pose, when asked for: the T-pose of the sample rig, arms level
    rest = m.adapter.Mapping(mapping.skeleton, bone_map, "vest", mapping.calibration,
                             position_part=mapping.position_part, untracked_arms="REST")
    rot, trans, _out = rest.map_frames(frames)
    positions, _r = rest.skeleton.fk(rot, trans)
    hand = positions[:, rest.skeleton.index("hand.L"), 2]
    shoulder = positions[:, rest.skeleton.index("upper_arm.L"), 2]
    assert np.all(np.abs(hand - shoulder) < 0.15)


def test_the_untracked_arm_mode_is_a_scene_setting_and_hold_keeps_the_pose_at_start(m):
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    _detect(rig)
    assert bpy.ops.demoblend.calibrate(take=str(VEST)) == {"FINISHED"}
    settings = bpy.context.scene.demoblend_capture
    settings.use_replay, settings.replay_path, settings.replay_speed = True, str(VEST), 0.0
    settings.vest_untracked_arms = "HOLD"
    held = mathutils.Quaternion((0.9, 0.3, 0.2, -0.1)).normalized()
    arm = rig.pose.bones["upper_arm.L"]
    arm.rotation_mode = "QUATERNION"
    arm.rotation_quaternion = held
    session = m.capture.session_from_settings(bpy.context, rig, push_undo=False)
    assert session.mapping.kind == "vest" and session.mapping.untracked_arms == "HOLD"
    session.start()
    try:
        deadline = time.monotonic() + 30.0
        while not (session.status and session.status[0].received > 200):
            assert time.monotonic() < deadline, "the replay did not stream"
            session.pump()
            time.sleep(0.001)
        spine_moved = rig.pose.bones["spine_01"].rotation_quaternion.angle > 1e-4
        assert spine_moved and arm.rotation_quaternion.rotation_difference(held).angle < 1e-4
    finally:
        session.stop("done")
    settings.vest_untracked_arms = "RELAXED"
    assert m.capture.session_from_settings(bpy.context, rig).mapping.untracked_arms == "RELAXED"


def _vest_frames_without_arms(m, rig, action, mapping):
    rec = m.recording
    take = m.capture.load_take(VEST)
    recorder = rec.Recorder(rec.Timebase(), preroll_s=1e9)
    for sample in take.samples:
        if not sample.channel.startswith(("upper_arm", "forearm", "hand")):
            recorder.sink(sample, "take")
    t0 = recorder.first_ns("take") + round(action["demoblend_take_range_s"][0] * NS)
    n = int(action["demoblend_frames"])
    kinds = (m.sample.Kind.POSE, m.sample.Kind.ORIENTATION)

    def keep(_source, channel, kind):
        return kind in kinds and (channel in mapping.parts or channel == mapping.position_part)

    segment = recorder.segment(rec.frame_time_ns(t0, FPS, 0), rec.frame_time_ns(t0, FPS, n - 1), keep=keep)
    return rec.resample_frames(segment, t0, FPS, 0, n)


# ---------------------------------------------------------------------------------------
# The sample rig's body while streaming
# ---------------------------------------------------------------------------------------


def test_a_file_saved_while_streaming_keeps_the_body_shown(m, ext, tmp_path):
    replay = ext("demoblend_addon.devices.replay")
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    _detect(rig)
    body = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent == rig)
    session = m.capture.LiveSession(rig, [replay.ReplaySource(m.capture.load_take(POINTING), speed=1.0)],
                                    hide_meshes=True, controller=False, push_undo=False)
    session.start()
    try:
        assert body.hide_viewport, "hidden while streaming: the pose updates stay cheap"
        path = tmp_path / "saved while streaming.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
        assert body.hide_viewport, "still hidden in the running scene after the save"
    finally:
        session.stop("test over", write=False)
    assert not body.hide_viewport
    bpy.ops.wm.open_mainfile(filepath=str(path))
    saved = next(o for o in bpy.data.objects if o.type == "MESH")
    assert not saved.hide_viewport, "the file was saved with the body shown"


# ---------------------------------------------------------------------------------------
# The glove that comes through the vest
# ---------------------------------------------------------------------------------------


def test_the_glove_that_comes_through_the_vest_gets_its_open_hand_and_fist_captured(m, ext, tmp_path):
    import os
    import select
    import tty

    mdv1 = ext("demoblend_addon.devices.mdv1")
    serial_sources = ext("demoblend_addon.devices.serial_sources")
    source_states = ext("demoblend_addon.devices.source").SourceState
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    _detect(rig)
    master, slave = os.openpty()
    tty.setraw(slave)
    source = serial_sources.VestSource(port=os.ttyname(slave))
    session = m.capture.LiveSession(rig, [source], kind="vest", push_undo=False, controller=False)
    seq = [0]

    def hold(values, count=25):
        """The performer holds a hand pose: the vest sends that many right-glove frames."""
        wires = []
        for _ in range(count):
            seq[0] += 1
            wires.append(mdv1.encode(mdv1.GloveFrame(1, seq[0] & 0xFFFF, seq[0] * 16_000, tuple(values))))
        data = memoryview(b"".join(wires))
        while data:
            _r, ready, _x = select.select([], [master], [], 1.0)
            assert ready
            data = data[os.write(master, data[:4096]):]
        deadline = time.monotonic() + 10.0
        while source.parser.stats.frames < seq[0] and time.monotonic() < deadline:
            time.sleep(0.01)
        session.pump()

    open_hand, fist = (100, 120, 110, 105, 90), (900, 880, 910, 870, 860)
    session.start()
    try:
        assert source.wait_state([source_states.STREAMING, source_states.STALE], 5.0)
        assert session.glove_inputs() == [], "no glove seen through the vest yet"
        hold(open_hand)
        assert session.glove_inputs() == [(source, "glove.R")]
        session.calibrate_glove("OPEN")
        hold(fist)
        done = session.calibrate_glove("FIST")
        assert done == {"glove.R": True}
        stored = json.loads(rig.data.demoblend_calibration.glove)["glove.R"]
        assert stored["open"] == pytest.approx(open_hand) and stored["fist"] == pytest.approx(fist)
        # from now the vest sends the glove's curls: half way between the two is 0.5
        hold(tuple((a + b) // 2 for a, b in zip(open_hand, fist)))
        segment = session.recorder.segment(0, session.now_ns(), keep=lambda s, ch, k: ch == "glove.R")
        _kind, _times, values = segment.streams[(source.name, "glove.R")]
        assert np.allclose(values[-1], 0.5, atol=0.01)
        with pytest.raises(m.capture.CaptureError, match="calibrated already"):
            session.calibrate_glove("OPEN")
    finally:
        session.stop("test over", write=False)
        os.close(master)
        os.close(slave)
