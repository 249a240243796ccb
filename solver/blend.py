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
"""

import numpy as np

from . import quat
from .align import aligned_timeline
from .clip import MotionClip, check_same_skeleton
from .errors import SolverError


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


class Cluster:
    """The examples of one parameterized motion, prepared once for blending.

    Building it samples every clip at its parameterization frame, computes the per-joint
    reference, and fixes each example's hemisphere sign per joint; nothing of that is
    recomputed per blend or per solve.
    """

    def __init__(self, clips, name=""):
        clips = tuple(clips)
        self.name = name
        label = f"cluster '{name}'" if name else "cluster"
        if len(clips) == 0:
            raise SolverError(f"{label} is empty: record at least one example motion")
        for i, clip in enumerate(clips):
            if not isinstance(clip, MotionClip):
                raise SolverError(f"{label}: example {i} is not a MotionClip")
        check_same_skeleton(clips)
        self.clips = clips
        self.skeleton = clips[0].skeleton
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

    def _check(self, indices, weights):
        indices = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        if indices.ndim != 1 or np.any(indices < 0) or np.any(indices >= self.n_examples):
            raise SolverError(
                f"example indices must lie in 0..{self.n_examples - 1}, got {indices.tolist()}")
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

    def blend_motion(self, indices, weights, fps=None, name="blend"):
        """The whole time-aligned blend as a MotionClip (for baking).

        Its duration follows the weights (see `align`), its param frame is where every
        example is at its own, and at that frame it equals `blend_param_pose`.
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
        return MotionClip(self.skeleton, blended, root, timeline.fps, timeline.param_frame, None, name)
