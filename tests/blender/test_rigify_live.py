"""The live path onto a generated Rigify rig: each streamed frame poses its controls in bulk
(`RigifyControlRig.write_pose`, no depsgraph evaluation of ours), and Blender's evaluation of
Rigify's constraints then puts the DEF bones on the solved pose; the channels it writes are
the ones a recorded take keys (`control_channels`, the batch form of the same placement).
"""

import math
import pathlib
import sys

import numpy as np
import pytest

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "benchmarks"))
from bench_rigs import tracker_frames  # noqa: E402

POINTING = ROOT / "sample_rigs" / "takes" / "pointing.dbtake"


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        rig_targets = ext("demoblend_addon.rig_targets")
        rig = ext("demoblend_addon.rig")
        bone_map = ext("demoblend_addon.bone_map")
        takefile = ext("demoblend_addon.devices.takefile")
        sample = ext("demoblend_addon.devices.sample")
    return Modules


def _channels(rig, controls):
    """(rotation_quaternion, location, rotation_euler) of `controls` as Blender holds them."""
    bones = [rig.pose.bones[c] for c in controls]
    return (np.array([b.rotation_quaternion for b in bones]), np.array([b.location for b in bones]),
            np.array([b.rotation_euler for b in bones]))


def _angle_deg(a, b):
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(a, b))))))


def test_live_frames_pose_the_controls_so_the_evaluated_def_bones_are_the_solved_pose(m, rigify_generated_file):
    bpy.ops.wm.open_mainfile(filepath=str(rigify_generated_file))
    bpy.context.scene.render.fps = 30
    rig = bpy.data.objects["rig"]
    bpy.context.view_layer.objects.active = rig
    bpy.context.scene.demoblend.armature = rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    # a control the animator left posed, in an Euler mode: the stream places it anyway
    tweak = rig.pose.bones["tweak_spine.001"]
    assert tweak.rotation_mode != "QUATERNION"
    tweak.rotation_euler = (0.3, -0.2, 0.1)
    rig.pose.bones["torso"].location = (0.0, 0.2, 0.1)
    take = m.takefile.read_take(POINTING)
    mapping = m.capture.mapping_for_take(rig, take)
    mapping.calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    target = m.rig_targets.capture_rig(rig, m.capture.armature_bone_map(rig))
    assert type(target).__name__ == "RigifyControlRig"
    switch = rig.pose.bones["upper_arm_parent.L"]
    switch["IK_FK"] = 0.0
    target.begin(rig)
    assert switch["IK_FK"] == 1.0, "the arms stream in FK"

    controls = [rig.pose.bones[k].name for k in range(len(rig.pose.bones))
                if rig.pose.bones[k].name in set(target.controls)]
    euler_controls = [c for c in controls if rig.pose.bones[c].rotation_mode not in ("QUATERNION", "AXIS_ANGLE")]
    assert "tweak_spine.001" in euler_controls
    hands = [target.bone_map[f"hand.{s}"] for s in "LR"]
    solved, written = [], []
    worst_hand = worst_angle = 0.0
    worst_bone = ""
    for poses, curls in tracker_frames(m, take)[:400:40]:
        pose = mapping.map_live(poses, {}, {"glove.R": curls})
        target.write_pose(rig, pose.rotations, pose.translations)
        solved.append((np.array(pose.rotations), np.array(pose.translations)))
        written.append(_channels(rig, controls))
        bpy.context.view_layer.update()
        positions, _rot = target.skeleton.fk(pose.rotations, pose.translations)
        for bone, rotation in target.roles.wanted_rotations(pose.rotations, pose.translations).items():
            angle = _angle_deg(np.array(rig.pose.bones[bone].matrix.to_quaternion()), rotation)
            if angle > worst_angle:
                worst_angle, worst_bone = angle, bone
        for bone in hands:
            head = np.array(rig.pose.bones[bone].head)
            worst_hand = max(worst_hand, float(np.linalg.norm(head - positions[target.skeleton.index(bone)])))
    # a frame that is not finite is refused whole: the controls keep the last good frame
    bad = np.array(pose.rotations)
    bad[3] = np.nan
    with pytest.raises(m.rig.RigError):
        target.write_pose(rig, bad, pose.translations)
    for held, last in zip(_channels(rig, controls), written[-1]):
        assert np.array_equal(held, last)
    target.end(rig)
    assert switch["IK_FK"] == 0.0, "the switch is back as it was before the stream"
    assert worst_hand <= 1e-3, f"a DEF hand is {worst_hand * 1000:.2f} mm from the solved pose"
    assert worst_angle <= 1.0, f"'{worst_bone}' is {worst_angle:.2f}° from the solved pose"

    # the batch placement (what a take keys) gives the channels the live frames wrote
    rotations = np.array([r for r, _t in solved])
    translations = np.array([t for _r, t in solved])
    batch_rot, batch_loc = target.control_channels(rotations, translations)
    rows = [target.rig.skeleton.index(c) for c in controls]
    quaternion_mode = [k for k, c in enumerate(controls) if c not in euler_controls]
    for frame, (rot, loc, _euler) in enumerate(written):
        assert np.allclose(rot[quaternion_mode], batch_rot[frame, rows][quaternion_mode], atol=1e-6)
        assert np.allclose(loc, batch_loc[frame, rows], atol=1e-6)
    # the Euler controls hold the batch rotation, in their own mode
    from mathutils import Euler

    last_rot, _loc, last_euler = written[-1]
    for k, control in enumerate(controls):
        if control in euler_controls:
            held = np.array(Euler(last_euler[k], rig.pose.bones[control].rotation_mode).to_quaternion())
            wanted = batch_rot[-1, rows[k]]
            assert min(np.abs(held - wanted).max(), np.abs(held + wanted).max()) <= 1e-5, control
