"""The live mapper's one-pose form, `skeleton.FloatPose`, against the skeleton's own FK, and
the quaternion tuple helpers it and the live stages use against their array versions."""

import numpy as np
import pytest

from demoblend_addon import humanoid
from solver import quat, skeleton_from_bone_table
from solver.skeleton import FloatPose

HUMANOID = skeleton_from_bone_table(*humanoid.bone_table())


def _random_pose(rng, skeleton):
    axes = rng.normal(size=(skeleton.n_joints, 3))
    rotations = quat.from_axis_angle(axes / np.linalg.norm(axes, axis=1, keepdims=True),
                                     rng.uniform(-1.0, 1.0, skeleton.n_joints))
    # not unit: FK normalises each local rotation, and so must the float pose
    rotations *= rng.uniform(0.5, 2.0, (skeleton.n_joints, 1))
    translations = np.zeros((skeleton.n_joints, 3))
    translations[0] = rng.normal(scale=0.3, size=3)
    translations[5] = rng.normal(scale=0.05, size=3)
    return rotations, translations


def _assert_same_transform(got, position, rotation):
    assert np.allclose(got[0], position, atol=1e-12)
    assert abs(abs(float(np.dot(got[1], rotation))) - 1.0) < 1e-12


def test_every_joint_transform_equals_skeleton_fk():
    rng = np.random.default_rng(3)
    rotations, translations = _random_pose(rng, HUMANOID)
    positions, world = HUMANOID.fk(rotations, translations)
    pose = FloatPose.from_arrays(HUMANOID, rotations, translations)
    for j in reversed(range(HUMANOID.n_joints)):   # children first: each computes its ancestors
        _assert_same_transform(pose.world(j), positions[j], world[j])


def test_a_moved_joint_recomputes_what_hangs_from_it_and_nothing_else():
    rng = np.random.default_rng(4)
    rotations, translations = _random_pose(rng, HUMANOID)
    pose = FloatPose.from_arrays(HUMANOID, rotations, translations)
    hand, thigh = HUMANOID.index("hand.L"), HUMANOID.index("thigh.R")
    upper_arm = HUMANOID.index("upper_arm.L")
    before_thigh = pose.world(thigh)
    pose.world(hand)
    turned = quat.from_axis_angle([0.0, 0.0, 1.0], 0.7)
    rotations[upper_arm] = turned
    pose.rotations[upper_arm] = tuple(turned.tolist())
    pose.moved(upper_arm)
    positions, world = HUMANOID.fk(rotations, translations)
    _assert_same_transform(pose.world(hand), positions[hand], world[hand])
    assert pose.world(thigh) is before_thigh   # another limb: kept, not recomputed


def test_reading_only_some_joints_serves_their_chains():
    rng = np.random.default_rng(5)
    rotations, translations = _random_pose(rng, HUMANOID)
    chain = HUMANOID.chain("forearm.R")
    pose = FloatPose.from_arrays(HUMANOID, rotations, translations, chain.tolist())
    positions, world = HUMANOID.fk(rotations, translations)
    j = int(chain[-1])
    _assert_same_transform(pose.world(j), positions[j], world[j])
    assert pose.rotations[HUMANOID.index("hand.L")] is None


@pytest.mark.parametrize("seed", range(5))
def test_fused_tuple_helpers_equal_their_parts(seed):
    rng = np.random.default_rng(seed)
    a, b = (tuple(rng.normal(size=4).tolist()) for _ in range(2))
    q = tuple(quat.normalize(rng.normal(size=4)).tolist())
    p, v = (tuple(rng.normal(size=3).tolist()) for _ in range(2))
    assert quat.conjugate_multiply_tuple(a, b) == quat.multiply_tuple(quat.conjugate_tuple(a), b)
    rotated = quat.rotate_tuple(q, v)
    assert quat.transform_point_tuple(p, q, v) == tuple(p[i] + rotated[i] for i in range(3))
    assert np.allclose(quat.conjugate_multiply_tuple(a, b), quat.multiply(quat.conjugate(np.array(a)), np.array(b)))
