"""Motion clips (validation, sampling) and time alignment of examples at their param frames."""

import numpy as np
import pytest

import solver
from demoblend_addon import humanoid
from solver import quat
from solver.align import aligned_timeline, align_clips, warp_frames
from solver.clip import MotionClip

SKELETON = solver.skeleton_from_bone_table(*humanoid.bone_table())


def smooth_clip(rng, n_frames, param_frame, trim=None, fps=30.0, name="clip"):
    j = SKELETON.n_joints
    t = np.linspace(0.0, 1.0, n_frames)[:, None]
    axes = rng.normal(size=(j, 3))
    angles = rng.uniform(-1.0, 1.0, size=j) * t
    rot = quat.from_axis_angle(np.broadcast_to(axes, (n_frames, j, 3)), angles)
    root = np.stack((0.1 * t[:, 0], 0.0 * t[:, 0], 0.05 * np.sin(3 * t[:, 0])), axis=-1)
    return MotionClip(SKELETON, rot, root, fps, param_frame, trim, name, frame_start=0)


def test_clip_validates_its_input():
    rng = np.random.default_rng(0)
    good = smooth_clip(rng, 20, 10)
    with pytest.raises(solver.SolverError, match="no parameterization frame"):
        MotionClip(SKELETON, good.rotations, None, 30.0, None, frame_start=0)
    with pytest.raises(solver.SolverError, match="give frame_start="):
        MotionClip(SKELETON, good.rotations, None, 30.0, 5)
    with pytest.raises(solver.SolverError, match="frame_start must be finite"):
        MotionClip(SKELETON, good.rotations, None, 30.0, 5, frame_start=float("nan"))
    with pytest.raises(solver.SolverError, match="outside its trim range"):
        MotionClip(SKELETON, good.rotations, None, 30.0, 15, trim=(2, 12), frame_start=0)
    with pytest.raises(solver.SolverError, match="trim range"):
        MotionClip(SKELETON, good.rotations, None, 30.0, 5, trim=(2, 40), frame_start=0)
    with pytest.raises(solver.SolverError, match="shape"):
        MotionClip(SKELETON, good.rotations[:, :3], None, 30.0, 5, frame_start=0)
    bad = good.rotations.copy()
    bad[3, 2, 0] = np.nan
    with pytest.raises(solver.SolverError, match="NaN"):
        MotionClip(SKELETON, bad, None, 30.0, 5, frame_start=0)
    with pytest.raises(solver.SolverError, match="fps"):
        MotionClip(SKELETON, good.rotations, None, 0.0, 5, frame_start=0)
    with pytest.raises(solver.SolverError, match="root_translation"):
        MotionClip(SKELETON, good.rotations, np.zeros((3, 3)), 30.0, 5, frame_start=0)


def test_clip_stores_continuous_unit_quaternions_and_samples_between_frames():
    rng = np.random.default_rng(1)
    clip = smooth_clip(rng, 12, 6)
    flipped = clip.rotations * np.where(np.arange(12) % 2, -1.0, 1.0)[:, None, None] * 3.0
    again = MotionClip(SKELETON, flipped, clip.root_translation, 30.0, 6, frame_start=0)
    assert np.allclose(np.linalg.norm(again.rotations, axis=-1), 1.0)
    assert np.all(np.sum(again.rotations[1:] * again.rotations[:-1], axis=-1) > 0.0)
    rot, root = again.sample([3.0, 3.5])
    assert quat.angle_between(rot[0], clip.rotations[3]).max() < 1e-7
    mid = quat.slerp(clip.rotations[3], clip.rotations[4], 0.5)
    assert quat.angle_between(rot[1], mid).max() < 1e-7
    assert np.allclose(root[1], 0.5 * (clip.root_translation[3] + clip.root_translation[4]))
    pose, root_p = again.param_pose()
    assert quat.angle_between(pose, clip.rotations[6]).max() < 1e-7


def test_warp_maps_trim_and_param_frames_onto_phases():
    rng = np.random.default_rng(2)
    clip = smooth_clip(rng, 50, 30, trim=(5, 45))
    assert np.allclose(warp_frames(clip, [0.0, 0.5, 1.0, 1.5, 2.0]), [5.0, 17.5, 30.0, 37.5, 45.0])


def test_alignment_puts_param_frames_together_for_examples_of_different_timing():
    rng = np.random.default_rng(3)
    clips = [smooth_clip(rng, 40, 10, name="early"), smooth_clip(rng, 60, 45, trim=(5, 55), name="late"),
             smooth_clip(rng, 25, 24, name="at_end")]
    weights = np.array([0.2, 0.5, 0.3])
    timeline = aligned_timeline(clips, weights)
    p = timeline.param_index
    assert np.allclose(timeline.sample_frames[:, p], [10.0, 45.0, 24.0])
    assert np.allclose(timeline.sample_frames[:, 0], [0.0, 5.0, 0.0])
    assert np.allclose(timeline.sample_frames[:, -1], [39.0, 55.0, 24.0])
    assert np.all(np.diff(timeline.sample_frames, axis=1) >= 0.0)
    # The blend's lead-in and follow-through follow the weights (in frames at 30 fps).
    lead = weights @ [10.0, 40.0, 24.0]
    follow = weights @ [29.0, 10.0, 0.0]
    assert p == round(lead)
    assert timeline.n_frames - 1 - p == round(follow)


def test_duration_follows_the_weights_and_fps_is_respected():
    rng = np.random.default_rng(4)
    slow = smooth_clip(rng, 61, 40, fps=30.0)
    fast = smooth_clip(rng, 31, 20, fps=30.0)
    assert aligned_timeline([slow, fast], [1.0, 0.0]).n_frames == 61
    assert aligned_timeline([slow, fast], [0.0, 1.0]).n_frames == 31
    assert aligned_timeline([slow, fast], [0.5, 0.5]).n_frames == 46
    # The same motion at 60 fps lasts as long: alignment works in seconds.
    double = MotionClip(SKELETON, np.repeat(fast.rotations, 2, axis=0)[:-1], None, 60.0, 40, frame_start=0)
    assert aligned_timeline([double, fast], [0.5, 0.5], fps=30.0).n_frames == 31
    with pytest.raises(solver.SolverError, match="weights"):
        aligned_timeline([slow, fast], [0.0, 0.0])
    with pytest.raises(solver.SolverError, match="empty"):
        aligned_timeline([], [])


def test_align_clips_resamples_every_example_onto_one_timeline():
    rng = np.random.default_rng(5)
    clips = [smooth_clip(rng, 30, 12), smooth_clip(rng, 50, 20)]
    timeline, rotations, roots = align_clips(clips)
    assert rotations.shape == (2, timeline.n_frames, SKELETON.n_joints, 4)
    p = timeline.param_index
    for clip, rot in zip(clips, rotations):
        assert quat.angle_between(rot[p], clip.param_pose()[0]).max() < 1e-7


def test_frames_are_blender_frame_numbers_from_frame_start():
    rng = np.random.default_rng(6)
    base = smooth_clip(rng, 30, 10)   # frame_start 0
    # The same samples keyed from Blender frame 1: frame n there is row n - 1.
    clip = MotionClip(SKELETON, base.rotations, base.root_translation, 30.0, 11, None, "take", frame_start=1)
    assert clip.trim == (1.0, 30.0) and clip.frame_end == 30.0
    assert clip.param_index == 10.0 and np.allclose(clip.index_of([1, 11, 30]), [0, 10, 29])
    rot, root = clip.sample(11)
    assert quat.angle_between(rot, base.rotations[10]).max() < 1e-12
    assert np.allclose(root, base.root_translation[10])
    assert quat.angle_between(clip.param_pose()[0], base.param_pose()[0]).max() < 1e-12
    # An Action keyed from frame 101: the same motion, the same param pose.
    late = MotionClip(SKELETON, base.rotations, base.root_translation, 30.0, 110.5, (102, 125), "late", frame_start=101)
    assert late.lead_in == pytest.approx(8.5 / 30.0)
    assert quat.angle_between(late.param_pose()[0], base.sample(9.5)[0]).max() < 1e-12
    # Seconds: frame_at counts from the first sample.
    assert clip.frame_at(1.0) == pytest.approx(31.0) and late.frame_at(0.5) == pytest.approx(116.0)
    # A 0-based index given as a frame number is refused, and the message says why.
    with pytest.raises(solver.SolverError, match="0-based index is one lower"):
        MotionClip(SKELETON, base.rotations, None, 30.0, 0, None, "take", frame_start=1)
    assert clip.with_markers(param_frame=20).frame_start == 1.0


def test_blended_motion_marks_its_param_frame_in_blender_numbers():
    rng = np.random.default_rng(7)
    clips = [MotionClip(SKELETON, smooth_clip(rng, 40, 10).rotations, None, 30.0, 21, None, "a", frame_start=1),
             MotionClip(SKELETON, smooth_clip(rng, 50, 10).rotations, None, 30.0, 131, (105, 150), "b",
                        frame_start=101)]
    cluster = solver.Cluster(clips)
    for frame_start in (1, 0, 250):
        motion = cluster.blend_motion([0, 1], [0.5, 0.5], frame_start=frame_start)
        assert motion.frame_start == frame_start
        assert motion.param_frame == frame_start + motion.param_index
        pose, _ = cluster.blend_param_pose([0, 1], [0.5, 0.5])
        # At its param frame number (what the baked Action's marker says) it is the param blend.
        assert quat.angle_between(motion.sample(motion.param_frame)[0], pose).max() < 1e-7
    timeline = aligned_timeline(clips, [0.5, 0.5])
    assert np.allclose(timeline.sample_frames[:, timeline.param_index], [21.0, 131.0])
    assert np.allclose(timeline.sample_frames[:, 0], [1.0, 105.0])
