"""Time alignment of example motions so that their parameterization frames coincide.

Each example's trimmed part is split at its parameterization frame into a lead-in
[trim start, param frame] and a follow-through [param frame, trim end]. A blended motion
has a lead-in and a follow-through whose durations are the weighted means of the
examples' (so its timing follows the weights), and every output frame maps piecewise
linearly into each example: the same fraction of the lead-in (or of the follow-through)
in every example. The output's parameterization frame therefore lands exactly on an
integer frame, where every example is at its own parameterization frame.

Frame numbers are Blender's, on each clip's own timeline (see `clip`); the output timeline
is counted in 0-based samples until `Cluster.blend_motion` gives it a frame_start.
"""

from dataclasses import dataclass

import numpy as np

from .errors import SolverError


@dataclass(frozen=True)
class Timeline:
    """The time warp of a blend: where each output frame samples each example.

    sample_frames: (k, F) fractional source frames, one row per example, each in that
        example's own Blender frame numbers (what `MotionClip.sample` takes).
    param_index: the 0-based output sample at which every example is at its param frame
        (the blended clip's param frame is its frame_start + param_index).
    fps: output frame rate.
    """

    sample_frames: np.ndarray
    param_index: int
    fps: float

    @property
    def n_frames(self):
        return self.sample_frames.shape[1]


def warp_frames(clip, phase):
    """Source frames (Blender frame numbers) of `clip` at alignment phases (...), phase in [0, 2].

    Phase 0 is the trim start, 1 the parameterization frame, 2 the trim end; in between
    the map is linear, so equal phases mean corresponding moments of different examples.
    """
    phase = np.clip(np.asarray(phase, dtype=float), 0.0, 2.0)
    start, end = clip.trim
    p = clip.param_frame
    return np.where(phase <= 1.0, start + phase * (p - start), p + (phase - 1.0) * (end - p))


def aligned_timeline(clips, weights, fps=None):
    """The Timeline of blending `clips` with `weights` (normalised here).

    The output lead-in and follow-through last the weighted mean of the examples' own, in
    seconds, sampled at `fps` (default: the first clip's).
    """
    if len(clips) == 0:
        raise SolverError("cannot align an empty set of examples")
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (len(clips),):
        raise SolverError(f"expected {len(clips)} weights, got shape {weights.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0.0) or weights.sum() <= 0.0:
        raise SolverError("blend weights must be finite, non-negative and not all zero")
    weights = weights / weights.sum()
    fps = float(clips[0].fps if fps is None else fps)
    lead_in = float(np.dot(weights, [c.lead_in for c in clips]))
    follow = float(np.dot(weights, [c.follow_through for c in clips]))
    n_lead = int(round(lead_in * fps))
    n_follow = int(round(follow * fps))
    out = np.arange(n_lead + n_follow + 1, dtype=float)
    # Phases 0..1 over the lead-in, 1..2 over the follow-through; a zero-length part keeps
    # the parameterization frame itself.
    phase = np.where(
        out <= n_lead,
        out / n_lead if n_lead > 0 else 1.0,
        1.0 + (out - n_lead) / max(n_follow, 1))
    frames = np.stack([warp_frames(c, phase) for c in clips])
    return Timeline(frames, n_lead, fps)


def align_clips(clips, fps=None):
    """Equal-weight alignment: all clips resampled onto one common timeline.

    Returns (Timeline, rotations (k, F, J, 4), root translations (k, F, 3)); useful to
    inspect or compare examples frame by frame.
    """
    timeline = aligned_timeline(clips, np.ones(len(clips)), fps)
    rots, roots = zip(*(c.sample(f) for c, f in zip(clips, timeline.sample_frames)))
    return timeline, np.stack(rots), np.stack(roots)
