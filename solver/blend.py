"""Weighted blending of example motions: one pose at the parameterization frame, or a whole
time-aligned motion for baking.

Quaternions are blended as the normalised weighted sum, which needs every example's
quaternion for a joint on one hemisphere. We align each example ONCE to a per-cluster
reference (the chordal mean of the examples' param-frame rotations), never to a running
sum: a running sum makes the result depend on the order of the examples and jump when a
weight crosses a value, while a fixed reference keeps the blend a smooth function of the
weights. For whole motions, each example's track is already sign-continuous in time
(`MotionClip`), so one sign per example and joint -- chosen at its param frame -- aligns the
whole track, and the blended param frame equals the param-frame blend exactly.

Common start (`Cluster(..., common_start=)`): examples recorded at different spots or
facings can first be brought to one start, as motion-graph and SmartBody blending do --
each example moved on the floor (and turned about the up axis) so that its root, at the
first frame of its trim, stands where (and faces as) example 0's root does at the first
frame of its trim. Example 0 is unchanged, so blended results, constraint targets and baked
motions all live in the armature space example 0 was recorded in.
"""

import numpy as np

from . import quat
from .align import aligned_timeline
from .clip import MotionClip, check_same_skeleton
from .errors import SolverError
from .pose import WorldPose

COMMON_STARTS = ("none", "floor", "floor_heading")
_UP = np.array([0.0, 0.0, 1.0])


def normalize_weights(weights):
    """Weights (..., k) scaled to sum to one; SolverError when a row is all zero or negative."""
    weights = np.asarray(weights, dtype=float)
    total = weights.sum(axis=-1, keepdims=True)
    if not np.all(np.isfinite(weights)) or np.any(weights < 0.0) or np.any(total <= 0.0):
        raise SolverError("blend weights must be finite, non-negative and not all zero")
    return weights / total


def blend_quaternions(quats, weights):
    """Normalised weighted sum of hemisphere-aligned quaternions.

    quats: (..., k, 4) or (..., k, J, 4) already on one hemisphere per joint;
    weights: (..., k), normalised or not. Returns (..., 4) or (..., J, 4).
    """
    quats = np.asarray(quats, dtype=float)
    weights = np.asarray(weights, dtype=float)
    extra = quats.ndim - weights.ndim - 1  # joint axes after the example axis
    w = weights.reshape(weights.shape + (1,) * (extra + 1))
    return quat.normalize(np.sum(w * quats, axis=weights.ndim - 1))


def blend_translations(translations, weights):
    """Linear blend (..., 3) of translations (..., k, 3) with weights (..., k) (normalised here)."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum(axis=-1, keepdims=True)
    return np.einsum("...k,...kc->...c", w, np.asarray(translations, dtype=float))


def cluster_reference(rotations):
    """Per-joint reference (J, 4) of example rotations (N, J, 4): their chordal mean.

    The examples are first put on the hemisphere of example 0; the mean of those is more
    central than any single example, so no example sits near the hemisphere boundary.
    """
    rotations = np.asarray(rotations, dtype=float)
    aligned = quat.hemisphere_align(rotations, rotations[:1])
    mean = aligned.sum(axis=0)
    norm = np.linalg.norm(mean, axis=-1, keepdims=True)
    # A joint whose examples cancel out (opposite rotations) keeps example 0 as reference.
    return np.where(norm > 1e-9, mean / np.where(norm > 1e-9, norm, 1.0), rotations[0])


def root_start(clip):
    """Where `clip`'s root starts: armature-space position (3,) and heading (rad) at trim start.

    The heading is the root's turn about the up axis (Z) away from its rest orientation
    (the twist of world rotation x rest^-1), so it needs no idea of where a rig's "front" is.
    """
    sk = clip.skeleton
    rotations, root = clip.sample(clip.trim[0])
    position = sk.rest_translations[0] + quat.rotate(sk.rest_rotations[0], root)
    turn = quat.multiply(quat.multiply(sk.rest_rotations[0], rotations[0]), quat.conjugate(sk.rest_rotations[0]))
    # The twist about Z of a half turn about a horizontal axis is undefined: heading 0.
    heading = 2.0 * np.arctan2(turn[3], turn[0]) if np.hypot(turn[3], turn[0]) > 1e-9 else 0.0
    return position, float(np.arctan2(np.sin(heading), np.cos(heading)))


def moved_to_start(clip, position, heading, reference_position, reference_heading, turn):
    """`clip` moved on the floor so its start `position` goes to `reference_position` (XY),
    and with `turn` also turned about Z by reference_heading - heading about that point.

    Returns (the moved clip, the floor offset (3,), the turn (rad)) applied to it.
    """
    sk = clip.skeleton
    yaw = float(reference_heading - heading) if turn else 0.0
    yaw = float(np.arctan2(np.sin(yaw), np.cos(yaw)))
    q_yaw = quat.from_axis_angle(_UP, yaw)
    start = np.array([position[0], position[1], 0.0])
    goal = np.array([reference_position[0], reference_position[1], 0.0])
    rest_t, rest_r = sk.rest_translations[0], sk.rest_rotations[0]
    world = rest_t + quat.rotate(rest_r, clip.root_translation)              # (F, 3)
    world = quat.rotate(q_yaw, world - start) + goal
    # Root rotation: rest_r q0' = yaw rest_r q0, so q0' = rest_r^-1 yaw rest_r q0.
    lift = quat.multiply(quat.multiply(quat.conjugate(rest_r), q_yaw), rest_r)
    rotations = clip.rotations.copy()
    rotations[:, 0] = quat.multiply(lift, clip.rotations[:, 0])
    root = quat.rotate(quat.conjugate(rest_r), world - rest_t)
    moved = MotionClip(sk, rotations, root, clip.fps, clip.param_frame, clip.trim, clip.name,
                       frame_start=clip.frame_start)
    return moved, goal - quat.rotate(q_yaw, start), yaw


class Cluster:
    """The examples of one parameterized motion, prepared once for blending.

    clips: MotionClips on one skeleton. name: for messages. common_start: "none" (blend
    the examples as recorded), "floor" (move each on the floor so that its root at the first
    frame of its trim is over example 0's) or "floor_heading" (that, and turned about the up
    axis to example 0's heading there). The moved examples are `clips`; the recorded ones
    `source_clips`; `start_offsets` (N, 3) and `start_turns` (N,) (rad) what was applied:
    recorded point p becomes R_z(turn) p + offset. Example 0 is never moved, so every
    result -- blends, solves, baked motions -- is in example 0's armature space: a target
    is meant relative to a character that starts where example 0 starts (`start_position`,
    `start_heading`). Imported mocap usually wants "floor_heading".

    Building it samples every clip at its parameterization frame, computes the per-joint
    reference, and fixes each example's hemisphere sign per joint; nothing of that is
    recomputed per blend or per solve.
    """

    def __init__(self, clips, name="", common_start="none"):
        clips = tuple(clips)
        self.name = name
        label = f"cluster '{name}'" if name else "cluster"
        if len(clips) == 0:
            raise SolverError(f"{label} is empty: record at least one example motion")
        for i, clip in enumerate(clips):
            if not isinstance(clip, MotionClip):
                raise SolverError(f"{label}: example {i} is not a MotionClip")
        check_same_skeleton(clips)
        if common_start not in COMMON_STARTS:
            raise SolverError(
                f"{label}: common_start must be one of {', '.join(COMMON_STARTS)}, got {common_start!r}")
        self.common_start = common_start
        self.source_clips = clips
        self.skeleton = clips[0].skeleton
        starts = [root_start(c) for c in clips]
        self.start_position, self.start_heading = starts[0]
        n = len(clips)
        self.start_offsets = np.zeros((n, 3))
        self.start_turns = np.zeros(n)
        if common_start != "none":
            extra_roots = [self.skeleton.names[j] for j in np.flatnonzero(self.skeleton.parents < 0)[1:]]
            if extra_roots:
                raise SolverError(
                    f"{label}: a common start moves the root '{self.skeleton.names[0]}', but the rig "
                    f"has other root bones ({', '.join(extra_roots)}) it would leave behind; parent "
                    f"them under one root or use common_start='none'")
            moved = [clips[0]]
            for i in range(1, n):
                clip, self.start_offsets[i], self.start_turns[i] = moved_to_start(
                    clips[i], *starts[i], self.start_position, self.start_heading,
                    common_start == "floor_heading")
                moved.append(clip)
            clips = tuple(moved)
        self.clips = clips
        poses = [c.param_pose() for c in clips]
        raw = np.stack([p[0] for p in poses])
        self.reference = cluster_reference(raw)
        # +1/-1 per example and joint: applied to the whole (time-continuous) track.
        self.signs = np.where(np.sum(raw * self.reference, axis=-1) < 0.0, -1.0, 1.0)
        self.param_rotations = raw * self.signs[..., None]
        self.param_root_translation = np.stack([p[1] for p in poses])

    @property
    def n_examples(self):
        return len(self.clips)

    def subset(self, indices, name=None):
        """A Cluster of some of these examples (in the order given), sharing what was prepared.

        Nothing is resampled: the examples keep their hemisphere signs and, with a common
        start, the start they were moved to (example 0's of this cluster, even when the
        subset leaves it out). For leave-one-out sweeps and cluster variants.
        """
        indices = self._indices(indices)
        if len(set(indices.tolist())) != len(indices):
            raise SolverError(f"subset indices repeat an example: {indices.tolist()}")
        out = object.__new__(Cluster)
        out.name = self.name if name is None else name
        out.common_start = self.common_start
        out.skeleton = self.skeleton
        out.start_position, out.start_heading = self.start_position, self.start_heading
        out.clips = tuple(self.clips[i] for i in indices)
        out.source_clips = tuple(self.source_clips[i] for i in indices)
        out.start_offsets = self.start_offsets[indices]
        out.start_turns = self.start_turns[indices]
        out.reference = self.reference
        out.signs = self.signs[indices]
        out.param_rotations = self.param_rotations[indices]
        out.param_root_translation = self.param_root_translation[indices]
        return out

    def _indices(self, indices):
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        if indices.ndim != 1 or np.any(indices < 0) or np.any(indices >= self.n_examples):
            raise SolverError(
                f"example indices must lie in 0..{self.n_examples - 1}, got {indices.tolist()}")
        return indices

    def example_poses(self):
        """Every example at its parameterization frame, in armature space: a WorldPose (N, J, ...)."""
        return WorldPose.of(self.skeleton, self.param_rotations, self.param_root_translation)

    def blend_world(self, indices, weights):
        """The blended pose at the param frame in armature space: a WorldPose (J, ...)."""
        return WorldPose.of(self.skeleton, *self.blend_param_pose(indices, weights))

    def _check(self, indices, weights):
        indices = self._indices(indices)
        weights = normalize_weights(np.atleast_1d(weights))
        if weights.shape != indices.shape:
            raise SolverError(f"{len(indices)} example indices but {weights.shape[-1]} weights")
        return indices, weights

    def blend_param_pose(self, indices, weights):
        """Blended local rotations (J, 4) and root translation (3,) at the param frame."""
        indices, weights = self._check(indices, weights)
        rotations = blend_quaternions(self.param_rotations[indices], weights)
        root = weights @ self.param_root_translation[indices]
        return rotations, root

    def blend_motion(self, indices, weights, fps=None, name="blend", frame_start=1):
        """The whole time-aligned blend as a MotionClip (for baking).

        Its duration follows the weights (see `align`), its param frame is where every
        example is at its own, and at that frame it equals `blend_param_pose`. Its first
        sample is Blender frame `frame_start` (where the baked Action starts), so its
        `param_frame` is the frame number to mark; `param_index` is that row of its arrays.
        """
        indices, weights = self._check(indices, weights)
        clips = [self.clips[i] for i in indices]
        timeline = aligned_timeline(clips, weights, fps)
        rotations = np.empty((len(clips), timeline.n_frames, self.skeleton.n_joints, 4))
        roots = np.empty((len(clips), timeline.n_frames, 3))
        for row, (i, clip, frames) in enumerate(zip(indices, clips, timeline.sample_frames)):
            rot, root = clip.sample(frames)
            rotations[row] = rot * self.signs[i][:, None]
            roots[row] = root
        blended = quat.normalize(np.einsum("k,kfjc->fjc", weights, rotations))
        root = np.einsum("k,kfc->fc", weights, roots)
        return MotionClip(self.skeleton, blended, root, timeline.fps, frame_start + timeline.param_index, None,
                          name, frame_start=frame_start)
