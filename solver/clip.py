"""Motion clips: an example motion as the solver sees it (local rotations, root path, timing).

A clip is what one cluster example becomes once it is sampled out of its Action: local
pose rotations per frame and joint (Blender `rotation_quaternion`, w-first), the root
joint's location per frame, the frame rate, the trim range and the parameterization frame.

Frames: every frame in the solver's API (`param_frame`, `trim`, `sample`, `world`, the
blended motion's `param_frame`) is a Blender frame number on the clip's own timeline: the
clip's first sample is frame `frame_start` (1 for a take at Blender's default start, and
the BVH importer's first frame), so the number Blender shows for a marker is the number to
pass. `frame_start` has no default -- a number meant as a 0-based index cannot silently
shift an example by a frame. Sample rows (0-based, into `rotations`) appear only as
`index_of(frame)` and `param_index`; seconds convert with `frame_at(seconds)` (seconds
after the first sample). Frames may be fractional: a clip is sampled between its frames by
slerp (rotations) and linear interpolation (root translation).
"""

from dataclasses import dataclass, field

import numpy as np

from . import quat
from .errors import SolverError
from .pose import WorldPose
from .skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class MotionClip:
    """One example motion on one skeleton.

    rotations: (F, J, 4) local pose rotations, w-first; stored normalised and sign-continuous
        along time so interpolation between frames never takes the long way round.
    root_translation: (F, 3) location of joint 0 (the skeleton's root) in its rest frame,
        Blender's `location` channel; None means the root stays on its rest position.
    fps: frames per second of the samples.
    param_frame: the parameterization frame (stroke / final frame), a Blender frame number
        (see the module docstring), inside the trim range.
    trim: (first, last) Blender frame numbers of the example's useful part, inclusive;
        None = the whole clip, frame_start .. frame_start + n_frames - 1.
    frame_start: keyword, required: the Blender frame number of the first sample (row 0),
        e.g. the Action's first keyed frame; 1 for a take imported at Blender's default start.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    root_translation: np.ndarray = None
    fps: float = 30.0
    param_frame: float = None
    trim: tuple = None
    name: str = ""
    frame_start: float = field(default=None, kw_only=True)
    _cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        label = f"clip '{self.name}'" if self.name else "clip"
        if not isinstance(self.skeleton, Skeleton):
            raise SolverError(f"{label}: skeleton must be a solver Skeleton")
        rotations = np.array(self.rotations, dtype=float)
        n_joints = self.skeleton.n_joints
        if rotations.ndim != 3 or rotations.shape[1:] != (n_joints, 4) or rotations.shape[0] < 1:
            raise SolverError(
                f"{label}: rotations must have shape (frames, {n_joints}, 4) for this "
                f"skeleton, got {rotations.shape}")
        if not np.all(np.isfinite(rotations)):
            raise SolverError(f"{label}: rotations contain NaN or infinite values")
        norms = np.linalg.norm(rotations, axis=-1)
        if np.any(norms < 1e-9):
            raise SolverError(f"{label}: rotations contain zero-length quaternions")
        rotations = quat.make_continuous(rotations / norms[..., None], axis=0)
        n_frames = rotations.shape[0]
        if self.root_translation is None:
            root = np.zeros((n_frames, 3))
        else:
            root = np.array(self.root_translation, dtype=float)
            if root.shape != (n_frames, 3):
                raise SolverError(
                    f"{label}: root_translation must have shape ({n_frames}, 3), got {root.shape}")
            if not np.all(np.isfinite(root)):
                raise SolverError(f"{label}: root_translation contains NaN or infinite values")
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0.0:
            raise SolverError(f"{label}: fps must be positive, got {self.fps}")
        if self.frame_start is None:
            raise SolverError(
                f"{label}: give frame_start=, the Blender frame number of its first sample (1 for "
                f"a take that starts at Blender's default frame 1); param_frame and trim are "
                f"frame numbers on that timeline")
        try:
            frame_start = float(self.frame_start)
        except (TypeError, ValueError):
            raise SolverError(f"{label}: frame_start must be a number, got {self.frame_start!r}") from None
        if not np.isfinite(frame_start):
            raise SolverError(f"{label}: frame_start must be finite, got {self.frame_start!r}")
        last = frame_start + n_frames - 1
        if self.trim is None:
            trim = (frame_start, last)
        else:
            trim = (float(self.trim[0]), float(self.trim[1]))
            if not (frame_start <= trim[0] <= trim[1] <= last):
                raise SolverError(
                    f"{label}: trim range {trim[0]:g}..{trim[1]:g} must lie inside frames "
                    f"{frame_start:g}..{last:g} with first <= last")
        if self.param_frame is None:
            raise SolverError(
                f"{label} has no parameterization frame: mark the stroke (or final) frame first")
        param_frame = float(self.param_frame)
        if not (trim[0] <= param_frame <= trim[1]):
            # A 0-based sample index passed as a frame number lands one frame early: say so.
            hint = (f" (frames are Blender frame numbers from frame_start={frame_start:g}; a "
                    f"0-based index is one lower)" if param_frame == trim[0] - 1 else "")
            raise SolverError(
                f"{label}: parameterization frame {param_frame:g} lies outside its trim range "
                f"{trim[0]:g}..{trim[1]:g}{hint}")
        object.__setattr__(self, "rotations", rotations)
        object.__setattr__(self, "root_translation", root)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "trim", trim)
        object.__setattr__(self, "param_frame", param_frame)
        object.__setattr__(self, "frame_start", frame_start)
        object.__setattr__(self, "_cache", {})

    # -- shape -----------------------------------------------------------------------

    @property
    def n_frames(self):
        return self.rotations.shape[0]

    @property
    def n_joints(self):
        return self.rotations.shape[1]

    @property
    def frame_end(self):
        """Blender frame number of the last sample."""
        return self.frame_start + self.n_frames - 1

    @property
    def param_index(self):
        """The parameterization frame as a (fractional) 0-based row of `rotations`."""
        return self.param_frame - self.frame_start

    def index_of(self, frames):
        """0-based (fractional) sample rows of Blender frame numbers `frames`."""
        return np.asarray(frames, dtype=float) - self.frame_start

    def frame_at(self, seconds):
        """Blender frame number `seconds` after the first sample."""
        return self.frame_start + np.asarray(seconds, dtype=float) * self.fps

    @property
    def lead_in(self):
        """Seconds from the trim start to the parameterization frame."""
        return (self.param_frame - self.trim[0]) / self.fps

    @property
    def follow_through(self):
        """Seconds from the parameterization frame to the trim end."""
        return (self.trim[1] - self.param_frame) / self.fps

    # -- sampling --------------------------------------------------------------------

    def sample(self, frames):
        """Rotations (..., J, 4) and root translation (..., 3) at (fractional) Blender frames (...).

        Frames outside the clip hold its first / last sample.
        """
        frames = np.clip(self.index_of(frames), 0.0, self.n_frames - 1)
        lo = np.floor(frames).astype(np.int64)
        hi = np.minimum(lo + 1, self.n_frames - 1)
        t = frames - lo
        rot = quat.slerp(self.rotations[lo], self.rotations[hi], t[..., None])
        root = self.root_translation[lo] + t[..., None] * (self.root_translation[hi] - self.root_translation[lo])
        return rot, root

    def param_pose(self):
        """Rotations (J, 4) and root translation (3,) at the parameterization frame."""
        pose = self._cache.get("param_pose")
        if pose is None:
            pose = self.sample(self.param_frame)
            self._cache["param_pose"] = pose
        return pose

    def with_markers(self, param_frame=None, trim=None):
        """A copy with another parameterization frame and/or trim range (Blender frame numbers)."""
        return MotionClip(
            self.skeleton, self.rotations, self.root_translation, self.fps,
            self.param_frame if param_frame is None else param_frame,
            self.trim if trim is None else trim, self.name, frame_start=self.frame_start)

    def world(self, frames=None):
        """Armature-space joint transforms at Blender frames (default: every sample).

        A `WorldPose` (positions (..., J, 3), rotations (..., J, 4)); for one frame number the
        leading axis is dropped. Same convention as Blender's `PoseBone.matrix`.
        """
        if frames is None:
            rotations, root = self.rotations, self.root_translation
        else:
            rotations, root = self.sample(frames)
        return WorldPose.of(self.skeleton, rotations, root)


def check_same_skeleton(clips):
    """SolverError unless every clip is on the same skeleton (joints, hierarchy, rest pose)."""
    first = clips[0]
    for clip in clips[1:]:
        if clip.skeleton is not first.skeleton and not first.skeleton.same_structure(clip.skeleton):
            a = first.name or "example 0"
            b = clip.name or f"example {clips.index(clip)}"
            raise SolverError(
                f"examples '{a}' and '{b}' use different skeletons; every example of a "
                f"cluster must be recorded on the same rig")
