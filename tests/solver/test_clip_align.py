"""Motion clips (validation, sampling) and time alignment of examples at their param frames."""

import numpy as np
import pytest

import solver
from sample_rigs import humanoid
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
    return MotionClip(SKELETON, rot, root, fps, param_frame, trim, name)


def test_clip_validates_its_input():
    rng = np.random.default_rng(0)
    good = smooth_clip(rng, 20, 10)
    with pytest.raises(solver.SolverError, match="no parameterization frame"):
        MotionClip(SKELETON, good.rotations, None, 30.0, None)
    with pytest.raises(solver.SolverError, match="outside its trim range"):
        MotionClip(SKELETON, good.rotations, None, 30.0, 15, trim=(2, 12))
    with pytest.raises(solver.SolverError, match="trim range"):
        MotionClip(SKELETON, good.rotations, None, 30.0, 5, trim=(2, 40))
    with pytest.raises(solver.SolverError, match="shape"):
        MotionClip(SKELETON, good.rotations[:, :3], None, 30.0, 5)
    bad = good.rotations.copy()
    bad[3, 2, 0] = np.nan
    with pytest.raises(solver.SolverError, match="NaN"):
        MotionClip(SKELETON, bad, None, 30.0, 5)
    with pytest.raises(solver.SolverError, match="fps"):
        MotionClip(SKELETON, good.rotations, None, 0.0, 5)
    with pytest.raises(solver.SolverError, match="root_translation"):
        MotionClip(SKELETON, good.rotations, np.zeros((3, 3)), 30.0, 5)


def test_clip_stores_continuous_unit_quaternions_and_samples_between_frames():
    rng = np.random.default_rng(1)
    clip = smooth_clip(rng, 12, 6)
    flipped = clip.rotations * np.where(np.arange(12) % 2, -1.0, 1.0)[:, None, None] * 3.0
    again = MotionClip(SKELETON, flipped, clip.root_translation, 30.0, 6)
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
    p = timeline.param_frame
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
    double = MotionClip(SKELETON, np.repeat(fast.rotations, 2, axis=0)[:-1], None, 60.0, 40)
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
    p = timeline.param_frame
    for clip, rot in zip(clips, rotations):
        assert quat.angle_between(rot[p], clip.param_pose()[0]).max() < 1e-7
