"""Weighted blending of examples: per-cluster hemisphere reference, param pose, whole motions."""

import numpy as np
import pytest

import solver
from sample_rigs import humanoid
from solver import quat
from solver.blend import Cluster, blend_quaternions, cluster_reference
from solver.clip import MotionClip

SKELETON = solver.skeleton_from_bone_table(*humanoid.bone_table())


def smooth_clip(rng, n_frames, param_frame, amplitude=1.0, name="clip"):
    j = SKELETON.n_joints
    t = np.linspace(0.0, 1.0, n_frames)[:, None]
    axes = rng.normal(size=(j, 3))
    angles = amplitude * rng.uniform(-1.0, 1.0, size=j) * t + rng.uniform(-0.3, 0.3, size=j)
    rot = quat.from_axis_angle(np.broadcast_to(axes, (n_frames, j, 3)), angles)
    root = np.stack((0.1 * t[:, 0], -0.05 * t[:, 0], 0.02 * np.sin(3 * t[:, 0])), axis=-1)
    return MotionClip(SKELETON, rot, root, 30.0, param_frame, None, name)


def same_rotation(a, b, tol=1e-7):
    return quat.angle_between(a, b).max() < tol


def test_identical_clips_blend_to_the_clip():
    rng = np.random.default_rng(0)
    clip = smooth_clip(rng, 40, 25)
    # The same motion stored with opposite quaternion signs is the same motion.
    flipped = MotionClip(SKELETON, -clip.rotations, clip.root_translation, 30.0, 25)
    cluster = Cluster([clip, flipped, clip])
    for weights in ([1.0, 0.0, 0.0], [0.2, 0.5, 0.3], [0.0, 1.0, 0.0]):
        motion = cluster.blend_motion([0, 1, 2], weights)
        assert motion.n_frames == clip.n_frames
        assert motion.param_frame == 25
        assert same_rotation(motion.rotations, clip.rotations)
        assert np.allclose(motion.root_translation, clip.root_translation)
        pose, root = cluster.blend_param_pose([0, 1, 2], weights)
        assert same_rotation(pose, clip.rotations[25])
        assert np.allclose(root, clip.root_translation[25])


def test_a_single_example_with_all_the_weight_is_that_example():
    rng = np.random.default_rng(1)
    clips = [smooth_clip(rng, 30 + 5 * i, 20 + i) for i in range(4)]
    cluster = Cluster(clips)
    motion = cluster.blend_motion([2, 0, 3], [0.0, 0.0, 1.0])
    assert motion.n_frames == clips[3].n_frames
    assert same_rotation(motion.rotations, clips[3].rotations)


def test_whole_motion_at_its_param_frame_equals_the_param_pose_blend():
    rng = np.random.default_rng(2)
    clips = [smooth_clip(rng, 30 + 7 * i, 10 + 4 * i) for i in range(5)]
    cluster = Cluster(clips)
    idx, w = [4, 1, 2, 0], [0.1, 0.4, 0.3, 0.2]
    motion = cluster.blend_motion(idx, w)
    pose, root = cluster.blend_param_pose(idx, w)
    assert same_rotation(motion.rotations[int(motion.param_frame)], pose)
    assert np.allclose(motion.root_translation[int(motion.param_frame)], root)


def test_blend_is_smooth_in_the_weights_and_independent_of_example_order():
    rng = np.random.default_rng(3)
    clips = [smooth_clip(rng, 20, 10, amplitude=2.5) for _ in range(6)]
    # Put some examples on the other hemisphere: the result must not care.
    clips[2] = MotionClip(SKELETON, -clips[2].rotations, clips[2].root_translation, 30.0, 10)
    cluster = Cluster(clips)
    idx = np.arange(6)
    w = rng.dirichlet(np.ones(6))
    base, _ = cluster.blend_param_pose(idx, w)
    for _ in range(20):
        dw = rng.normal(size=6) * 1e-4
        moved, _ = cluster.blend_param_pose(idx, np.abs(w + dw))
        assert quat.angle_between(base, moved).max() < 1e-2
    order = rng.permutation(6)
    permuted, _ = cluster.blend_param_pose(idx[order], w[order])
    assert same_rotation(base, permuted)
    # Weights are normalised: scaling them changes nothing.
    scaled, _ = cluster.blend_param_pose(idx, 7.0 * w)
    assert same_rotation(base, scaled)


def test_blend_path_between_two_examples_has_no_jumps():
    rng = np.random.default_rng(4)
    a, b = smooth_clip(rng, 10, 5, amplitude=3.0), smooth_clip(rng, 10, 5, amplitude=3.0)
    cluster = Cluster([a, b])
    poses = np.array([cluster.blend_param_pose([0, 1], [1.0 - s, s])[0] for s in np.linspace(0, 1, 101)])
    steps = quat.angle_between(poses[1:], poses[:-1])
    total = quat.angle_between(poses[0], poses[-1])
    # Each 1 % step of weight moves each joint by a small share of its total change.
    assert np.all(steps.max(axis=0) < 0.1 * np.maximum(total, 1e-3) + 1e-6)


def test_reference_and_quaternion_blend_helpers():
    q = quat.from_axis_angle(np.array([[0.0, 0.0, 1.0]] * 3), np.array([0.1, 0.2, 0.3]))
    ref = cluster_reference(np.stack([q[:, None][0], -q[:, None][1], q[:, None][2]]))
    assert same_rotation(ref, q[1:2])
    blended = blend_quaternions(q, [1.0, 1.0, 1.0])
    assert same_rotation(blended, q[1])


def test_cluster_rejects_bad_input():
    rng = np.random.default_rng(5)
    with pytest.raises(solver.SolverError, match="empty"):
        Cluster([])
    other_names, parents, heads, tails, rolls = humanoid.bone_table()
    heads = [(h[0] * 1.1, h[1], h[2]) for h in heads]
    tails = [(t[0] * 1.1, t[1], t[2]) for t in tails]
    other = solver.skeleton_from_bone_table(other_names, parents, heads, tails, rolls)
    clip = smooth_clip(rng, 10, 5, name="ours")
    foreign = MotionClip(other, clip.rotations, None, 30.0, 5, name="theirs")
    with pytest.raises(solver.SolverError, match="different skeletons"):
        Cluster([clip, foreign])
    cluster = Cluster([clip])
    with pytest.raises(solver.SolverError, match="indices"):
        cluster.blend_param_pose([3], [1.0])
    with pytest.raises(solver.SolverError, match="weights"):
        cluster.blend_param_pose([0], [0.0])
