"""Solver forward kinematics equals Blender's evaluated PoseBone.matrix on real rigs."""

import numpy as np
import pytest

import bpy

TOLERANCE = 1e-5


def _random_pose(bridge, obj, rng, max_angle=1.2, move_unconnected=True):
    skeleton = bridge.skeleton
    n = skeleton.n_joints
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-max_angle, max_angle, size=n)
    rotations = np.concatenate((np.cos(angles / 2)[:, None], np.sin(angles / 2)[:, None] * axes), axis=1)
    locations = np.zeros((n, 3))
    if move_unconnected:
        for i, name in enumerate(skeleton.names):
            if not obj.data.bones[name].use_connect:
                locations[i] = rng.uniform(-0.1, 0.1, size=3)
    return rotations, locations


def _parity_error(bridge, obj, rotations, locations):
    bridge.write_pose(obj, rotations, locations)
    bpy.context.view_layer.update()
    blender = bridge.pose_matrices(obj)
    ours = bridge.skeleton.fk_matrices(rotations, locations)
    position_error = np.abs(blender[:, :3, 3] - ours[:, :3, 3]).max()
    # For small angles |R1 - R2|_F = sqrt(2) * angle; arccos of the trace would drown the
    # angle in float32 rounding of Blender's matrices.
    angle_error = (np.linalg.norm(blender[:, :3, :3] - ours[:, :3, :3], axis=(1, 2)) / np.sqrt(2.0)).max()
    return position_error, angle_error


def _check_rig(ext, obj, seeds=range(5)):
    bridge = ext("demoblend_addon.rig").RigBridge(obj)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        rotations, locations = _random_pose(bridge, obj, rng)
        pos_err, rot_err = _parity_error(bridge, obj, rotations, locations)
        assert pos_err <= TOLERANCE, f"seed {seed}: position error {pos_err:.2e} m"
        assert rot_err <= TOLERANCE, f"seed {seed}: rotation error {rot_err:.2e} rad"
    return bridge


def test_sample_rig_parity(ext, sample_rig):
    bridge = _check_rig(ext, sample_rig)
    assert bridge.warnings == []


def test_rigify_metarig_parity(ext, rigify_metarig):
    bones = rigify_metarig.data.bones
    # The metarig is what makes this test worth having: rolled and unconnected bones.
    assert len(bones) > 100
    assert any(not b.use_connect and b.parent is not None for b in bones)
    assert any(abs(b.matrix_local.to_3x3().to_euler().y) > 0.1 for b in bones)
    for pb in rigify_metarig.pose.bones:
        pb.rotation_mode = "QUATERNION"
    _check_rig(ext, rigify_metarig)


def test_rest_matrices_match_blender(ext, sample_rig, rigify_metarig):
    for obj in (sample_rig, rigify_metarig):
        bridge = ext("demoblend_addon.rig").RigBridge(obj)
        blender_rest = np.array([np.array(obj.data.bones[n].matrix_local) for n in bridge.skeleton.names])
        assert np.abs(blender_rest - bridge.skeleton.rest_matrices).max() < TOLERANCE


def test_pose_order_differs_from_bone_order_is_handled(ext, rigify_metarig):
    bridge = ext("demoblend_addon.rig").RigBridge(rigify_metarig)
    names = bridge.skeleton.names
    parents = bridge.skeleton.parents
    assert all(parents[i] < i for i in range(len(names)))
    rotations, locations = bridge.read_pose(rigify_metarig)
    assert rotations.shape == (len(names), 4)
    assert np.allclose(rotations, [1, 0, 0, 0], atol=1e-6)


def test_euler_bones_are_written_in_their_own_mode(ext, sample_rig):
    rig = ext("demoblend_addon.rig")
    sample_rig.pose.bones["forearm.L"].rotation_mode = "XZY"
    bridge = rig.RigBridge(sample_rig)
    assert any("forearm.L" in w for w in bridge.warnings)
    rng = np.random.default_rng(7)
    rotations, locations = _random_pose(bridge, sample_rig, rng)
    pos_err, _ = _parity_error(bridge, sample_rig, rotations, locations)
    assert pos_err <= TOLERANCE
    assert sample_rig.pose.bones["forearm.L"].rotation_mode == "XZY"  # the rig's setting is kept
    read_back, _ = bridge.read_pose(sample_rig)
    dots = np.abs(np.sum(read_back * rotations / np.linalg.norm(rotations, axis=1, keepdims=True), axis=1))
    assert np.allclose(dots, 1.0, atol=1e-5)


def test_sample_rig_skeleton_equals_pure_table(ext, sample_rig):
    """The bpy-free skeleton of demoblend_addon/humanoid.py is the rig Blender builds."""
    solver = ext("solver")
    humanoid = ext("demoblend_addon.humanoid")
    pure = solver.skeleton_from_bone_table(*humanoid.bone_table())
    bridge = ext("demoblend_addon.rig").RigBridge(sample_rig)
    assert sorted(pure.names) == sorted(bridge.skeleton.names)
    order = [pure.index(n) for n in bridge.skeleton.names]
    parents_by_name = lambda sk: {n: (sk.names[p] if p >= 0 else None) for n, p in zip(sk.names, sk.parents)}
    assert parents_by_name(pure) == parents_by_name(bridge.skeleton)
    # Blender stores bone heads/tails as float32: 2.5 cm phalanges carry ~1e-5 of that.
    assert np.abs(pure.rest_matrices[order] - bridge.skeleton.rest_matrices).max() < 2e-5


def test_not_an_armature_is_refused(ext, empty_scene):
    mesh = bpy.data.objects.new("Empty", None)
    with pytest.raises(ext("demoblend_addon.rig").RigError, match="'Empty' is not an armature"):
        ext("demoblend_addon.rig").RigBridge(mesh)
