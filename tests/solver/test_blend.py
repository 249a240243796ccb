"""Weighted blending of examples: per-cluster hemisphere reference, param pose, whole motions."""

import numpy as np
import pytest

import solver
from demoblend_addon import humanoid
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
    return MotionClip(SKELETON, rot, root, 30.0, param_frame, None, name, frame_start=0)


def same_rotation(a, b, tol=1e-7):
    return quat.angle_between(a, b).max() < tol


def test_identical_clips_blend_to_the_clip():
    rng = np.random.default_rng(0)
    clip = smooth_clip(rng, 40, 25)
    # The same motion stored with opposite quaternion signs is the same motion.
    flipped = MotionClip(SKELETON, -clip.rotations, clip.root_translation, 30.0, 25, frame_start=0)
    cluster = Cluster([clip, flipped, clip])
    for weights in ([1.0, 0.0, 0.0], [0.2, 0.5, 0.3], [0.0, 1.0, 0.0]):
        motion = cluster.blend_motion([0, 1, 2], weights)
        assert motion.n_frames == clip.n_frames
        assert motion.param_index == 25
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
    assert same_rotation(motion.rotations[int(motion.param_index)], pose)
    assert np.allclose(motion.root_translation[int(motion.param_index)], root)


def test_blend_is_smooth_in_the_weights_and_independent_of_example_order():
    rng = np.random.default_rng(3)
    clips = [smooth_clip(rng, 20, 10, amplitude=2.5) for _ in range(6)]
    # Put some examples on the other hemisphere: the result must not care.
    clips[2] = MotionClip(SKELETON, -clips[2].rotations, clips[2].root_translation, 30.0, 10, frame_start=0)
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
    foreign = MotionClip(other, clip.rotations, None, 30.0, 5, name="theirs", frame_start=0)
    with pytest.raises(solver.SolverError, match="different skeletons"):
        Cluster([clip, foreign])
    cluster = Cluster([clip])
    with pytest.raises(solver.SolverError, match="indices"):
        cluster.blend_param_pose([3], [1.0])
    with pytest.raises(solver.SolverError, match="weights"):
        cluster.blend_param_pose([0], [0.0])


def moved_on_the_floor(clip, yaw, offset, name):
    """`clip` recorded elsewhere: its root turned by `yaw` about world Z, then moved by `offset`."""
    sk = clip.skeleton
    turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    rest_t, rest_r = sk.rest_translations[0], sk.rest_rotations[0]
    world = quat.rotate(turn, rest_t + quat.rotate(rest_r, clip.root_translation)) + offset
    rotations = clip.rotations.copy()
    rotations[:, 0] = quat.multiply(quat.multiply(quat.conjugate(rest_r), quat.multiply(turn, rest_r)),
                                    clip.rotations[:, 0])
    root = quat.rotate(quat.conjugate(rest_r), world - rest_t)
    return MotionClip(SKELETON, rotations, root, clip.fps, clip.param_frame, clip.trim, name,
                      frame_start=clip.frame_start)


def test_common_start_brings_examples_recorded_elsewhere_to_example_0s_start():
    rng = np.random.default_rng(6)
    first = smooth_clip(rng, 30, 20, name="here")
    elsewhere = moved_on_the_floor(first, 1.2, np.array([1.5, -2.0, 0.0]), "there")
    as_recorded = Cluster([first, elsewhere], common_start="none")
    assert as_recorded.clips[1] is elsewhere
    assert np.linalg.norm(as_recorded.clips[1].world().positions - first.world().positions, axis=-1).max() > 1.0
    # Floor and heading: the moved example is the first one again, at every frame and joint.
    cluster = Cluster([first, elsewhere], "moved", common_start="floor_heading")
    assert cluster.clips[0] is first and cluster.source_clips[1] is elsewhere
    assert np.allclose(cluster.clips[1].world().positions, first.world().positions, atol=1e-9)
    poses = cluster.example_poses()
    assert np.allclose(poses.positions[1], poses.positions[0], atol=1e-9)
    assert cluster.start_turns[1] == pytest.approx(-1.2) and cluster.start_turns[0] == 0.0
    # The applied transform maps recorded points onto the moved ones: R_z(turn) p + offset.
    turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), cluster.start_turns[1])
    recorded = elsewhere.world().positions
    assert np.allclose(quat.rotate(turn, recorded) + cluster.start_offsets[1], cluster.clips[1].world().positions,
                       atol=1e-9)
    # Floor only: the root starts over example 0's root (same height as recorded), still turned.
    floor = Cluster([first, elsewhere], common_start="floor")
    start_0 = first.world(first.trim[0]).position(0)
    start_1 = floor.clips[1].world(floor.clips[1].trim[0]).position(0)
    assert np.allclose(start_1[:2], start_0[:2], atol=1e-12) and start_1[2] == pytest.approx(start_0[2])
    assert np.allclose(floor.start_position, start_0)
    assert floor.start_turns[1] == 0.0
    assert not np.allclose(floor.clips[1].world().positions, first.world().positions, atol=1e-3)


def test_common_start_input_is_checked():
    rng = np.random.default_rng(7)
    clip = smooth_clip(rng, 10, 5)
    with pytest.raises(solver.SolverError, match="common_start must be one of none, floor, floor_heading"):
        Cluster([clip], common_start="origin")
    names, parents, heads, tails, rolls = humanoid.bone_table()
    # A second root bone (an IK target, say) would stay behind when the root moves.
    names, parents = list(names) + ["ik_target"], list(parents) + [-1]
    heads, tails, rolls = list(heads) + [(0.3, 0.0, 0.0)], list(tails) + [(0.3, 0.1, 0.0)], list(rolls) + [0.0]
    two_roots = solver.skeleton_from_bone_table(names, parents, heads, tails, rolls)
    rot = np.tile(quat.IDENTITY, (4, two_roots.n_joints, 1))
    take = MotionClip(two_roots, rot, None, 30.0, 2, frame_start=1)
    with pytest.raises(solver.SolverError, match="other root bones \\(ik_target\\)"):
        Cluster([take, take], common_start="floor")
    assert Cluster([take, take]).n_examples == 2


def test_subset_shares_the_preparation_and_blends_as_a_rebuild():
    rng = np.random.default_rng(8)
    clips = [smooth_clip(rng, 20 + i, 10 + i) for i in range(5)]
    cluster = Cluster(clips)
    sub = cluster.subset([4, 1, 3])
    rebuilt = Cluster([clips[4], clips[1], clips[3]])
    assert sub.n_examples == 3 and sub.clips[0] is clips[4]
    w = [0.2, 0.5, 0.3]
    assert same_rotation(sub.blend_param_pose([0, 1, 2], w)[0], rebuilt.blend_param_pose([0, 1, 2], w)[0])
    assert same_rotation(sub.blend_motion([0, 2], [0.4, 0.6]).rotations, rebuilt.blend_motion([0, 2], [0.4, 0.6]).rotations)
    with pytest.raises(solver.SolverError, match="repeat"):
        cluster.subset([1, 1])
    with pytest.raises(solver.SolverError, match="indices must lie in 0..4"):
        cluster.subset([5])
