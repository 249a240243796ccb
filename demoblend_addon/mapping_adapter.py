"""One adapter over the solver's tracker and vest mappers: the `Mapping` a live session uses.

A `Mapping` is the solver mapper of one rig, in the tracker flavour ('trackers': spine,
head and hand poses, the paper's set) or the vest flavour ('vest': segment orientations,
optionally a head or spine position tracker), with the calibration in use. It maps the
newest samples live (`map_live`) and a take's resampled frames in batches (`map_frames`).
Also here: which flavour a set of channels needs, whether a calibration fits a bone map
(without building a mapper), and the calibration of each flavour from its JSON.

No bpy here (the layering test imports this module in a process without Blender).
"""

from __future__ import annotations

from ..solver.body import GLOVE_CHANNELS, TRACKED_PARTS, TRACKER_SUIT, VEST_PARTS, VEST_SUIT
from ..solver.calibration import Calibration, arms_to_tpose
from ..solver.errors import SolverError
from ..solver.mapping import TrackerMapper
from ..solver.vest import VestCalibration, VestMapper
from . import rig_profiles
from .devices.sample import Kind

#: the two flavours (suits) of a mapping and of a calibration
TRACKERS, VEST = TRACKER_SUIT, VEST_SUIT

#: the glove channels that carry finger curls -> the hand's side
FINGER_CHANNELS = {channel: side for side, channel in GLOVE_CHANNELS.items()}

#: rest poses whose arms are not level: such a rig is calibrated against its arms lifted
LIFTED_REST_POSES = (rig_profiles.A_POSE, rig_profiles.OTHER_POSE)


class MappingError(SolverError):
    """A T-pose or a recording the mapping cannot use (the message says what is missing)."""


def rig_tpose(skeleton, bone_map, rest_pose_kind):
    """The rig's T-pose as local rotations (J, 4) when its rest pose is not one, else None
    (a T-posed or unmeasured rig is calibrated against its rest pose as it is)."""
    return arms_to_tpose(skeleton, bone_map) if rest_pose_kind in LIFTED_REST_POSES else None


def calibration_kind(calibration):
    """'vest' for a VestCalibration, else 'trackers'."""
    return VEST if isinstance(calibration, VestCalibration) else TRACKERS


def calibration_from_dict(kind, data):
    """The calibration of flavour `kind` from its `to_dict()` (SolverError when malformed)."""
    return VestCalibration.from_dict(data) if kind == VEST else Calibration.from_dict(data)


def calibration_mismatch(calibration, bone_map):
    """Why `calibration` does not fit a rig with `bone_map` (role -> bone), or None when it does.

    The same bones the solver's mappers check when they are given a calibration: the
    tracked parts (spine -> the root, head, hands; for a vest, each segment it drives).
    """
    rig_bones = {"spine": bone_map.get("root") or None, "head": bone_map.get("head") or None}
    rig_bones.update({part: bone_map.get(part) or None for part in ("hand.L", "hand.R") + tuple(VEST_PARTS[2:])})
    parts = calibration.bones if isinstance(calibration, VestCalibration) else {p: None for p in TRACKED_PARTS}
    for part in parts:
        made_for, here = calibration.bones.get(part), rig_bones.get(part)
        if made_for != here:
            return (f"the calibration was made for bone '{made_for}' as '{part}', this rig maps '{here}': "
                    "calibrate again for this rig")
    return None


def detect_kind(channels):
    """'vest' when the sources send segment orientations (upper arms, forearms), else 'trackers'.

    channels: {(channel, Kind)} of the samples at hand.
    """
    orientation_parts = {ch for ch, kind in channels if kind is Kind.ORIENTATION}
    return VEST if {"upper_arm.L", "upper_arm.R"} & orientation_parts else TRACKERS


class Mapping:
    """The solver mapper of one rig, tracker or vest flavour, with the calibration in use.

    `kind` is 'trackers' (spine/head/hands poses, the paper's set) or 'vest' (segment
    orientations, optionally a head or spine position tracker).
    """

    def __init__(self, skeleton, bone_map, kind=TRACKERS, calibration=None, rest_pose_kind="UNKNOWN",
                 position_part=None, tracker_point_offsets=None):
        self.skeleton = skeleton
        self.bone_map = bone_map
        self.kind = kind
        self.position_part = position_part
        # the marker set-up sheet: from each tracker to the body point it stands for
        self.tracker_point_offsets = dict(tracker_point_offsets or {})
        self.rig_tpose = rig_tpose(skeleton, bone_map, rest_pose_kind)
        self.live = self._new(calibration)

    def _new(self, calibration=None):
        if self.kind == VEST:
            mapper = VestMapper(self.skeleton, self.bone_map, position_part=self.position_part,
                                rig_tpose=self.rig_tpose)
        else:
            mapper = TrackerMapper(self.skeleton, self.bone_map, rig_tpose=self.rig_tpose,
                                   tracker_point_offsets=self.tracker_point_offsets)
        if calibration is not None:
            mapper.calibration = calibration
        return mapper

    @property
    def calibration(self):
        return self.live.calibration

    @calibration.setter
    def calibration(self, value):
        self.live.calibration = value
        self.live.reset()

    @property
    def parts(self):
        return VEST_PARTS if self.kind == VEST else TRACKED_PARTS

    def calibrate(self, tpose):
        """A new calibration from {part: (position, rotation)} (bursts or means)."""
        if self.kind == VEST:
            orientations = {p: q for p, (_pos, q) in tpose.items() if p in VEST_PARTS}
            position = tpose[self.position_part][0] if self.position_part in tpose else None
            calibration = self.live.calibrate(orientations, position)
        else:
            missing = [p for p in TRACKED_PARTS if p not in tpose]
            if missing:
                raise MappingError(f"the T-pose has no samples of the {', '.join(missing)} tracker"
                                   f"{'s' if len(missing) > 1 else ''}: are they streaming?")
            calibration = self.live.calibrate({p: tpose[p] for p in TRACKED_PARTS})
        return calibration

    def map_live(self, poses, orientations, fingers):
        """One frame from the newest samples; None until there is enough to place the root."""
        if self.kind == VEST:
            if not orientations:  # the vest mapper is driven by orientations; a position alone waits
                return None
            position = poses.get(self.position_part, (None,))[0] if self.position_part else None
            return self.live.map(orientations, position, fingers or None)
        return self.live.map(poses, fingers or None)

    def batch_mapper(self):
        """A mapper of its own for one take (fresh held state: a take maps the same every time)."""
        return self._new(self.calibration)

    def map_frames(self, frames, mapper=None):
        """(rotations (N, J, 4), translations (N, J, 3), pose) of frames on the grid; with
        `mapper` (from `batch_mapper`), continuing that take's held state."""
        mapper = mapper or self.batch_mapper()
        if self.kind == VEST:
            orientations = {p: q for p, q in frames.orientations.items() if p in VEST_PARTS}
            position = frames.poses[self.position_part][0] if self.position_part in frames.poses else None
            out = mapper.map_batch(orientations, position, frames.scalars or None)
        else:
            trackers = {p: v for p, v in frames.poses.items() if p in TRACKED_PARTS}
            if "spine" not in trackers:
                raise MappingError("the recording has no 'spine' tracker samples: the root cannot be placed")
            out = mapper.map_batch(trackers, frames.scalars or None)
        return out.rotations, out.translations, out
