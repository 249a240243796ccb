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

import numpy as np

from ..solver import quat
from ..solver.body import GLOVE_CHANNELS, SIDES, TRACKED_PARTS, TRACKER_SUIT, VEST_PARTS, VEST_SUIT
from ..solver.calibration import Calibration, arms_to_tpose
from ..solver.errors import SolverError
from ..solver.mapped_pose import calibration_mismatch as bone_fit_problem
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

#: what an arm the vest has no sensor for does: hang beside the body, keep the rig's rest
#: pose, or hold the pose it had when the stream started
UNTRACKED_RELAXED, UNTRACKED_REST, UNTRACKED_HOLD = "RELAXED", "REST", "HOLD"
UNTRACKED_ARM_MODES = (UNTRACKED_RELAXED, UNTRACKED_REST, UNTRACKED_HOLD)
#: the relaxed arm: the upper arm this far out from straight down, the elbow bent this much
RELAXED_ABDUCTION_DEG = 8.0
RELAXED_ELBOW_DEG = 15.0


class MappingError(SolverError):
    """A T-pose or a recording the mapping cannot use (the message says what is missing)."""


def rig_tpose(skeleton, bone_map, rest_pose_kind):
    """The rig's T-pose as local rotations (J, 4) when its rest pose is not one, else None
    (a T-posed or unmeasured rig is calibrated against its rest pose as it is)."""
    return arms_to_tpose(skeleton, bone_map) if rest_pose_kind in LIFTED_REST_POSES else None


def rig_forward(skeleton, bone_map, up=(0.0, 0.0, 1.0)):
    """The way the rig faces in its rest pose (a unit vector, one of ±X, ±Y when the rig stands
    square): from the shoulders, left minus right, crossed with up -- detected, not assumed
    (an imported character may face +Y or ±X). (0, -1, 0), Blender's front, when the map has
    no upper arms."""
    positions, _rot = skeleton.fk(skeleton.rest_pose())
    try:
        left = positions[skeleton.index(bone_map["upper_arm.L"])]
        right = positions[skeleton.index(bone_map["upper_arm.R"])]
    except (KeyError, SolverError):
        return np.array([0.0, -1.0, 0.0])
    forward = np.cross(left - right, np.asarray(up, dtype=float))
    forward -= np.dot(forward, up) * np.asarray(up, dtype=float)
    length = np.linalg.norm(forward)
    return forward / length if length > 1e-9 else np.array([0.0, -1.0, 0.0])


def relaxed_arms(skeleton, bone_map, forward, up=(0.0, 0.0, 1.0)):
    """{side: {joint: local rotation (4,)}}: each arm hanging beside the body, a little out
    (`RELAXED_ABDUCTION_DEG`), the elbow a little bent forward (`RELAXED_ELBOW_DEG`), the
    hand straight; relative to the rest pose of everything above the arm."""
    up = np.asarray(up, dtype=float)
    forward = np.asarray(forward, dtype=float)
    _pos, world = skeleton.fk(skeleton.rest_pose())
    out = {}
    for side in SIDES:
        try:
            upper = skeleton.index(bone_map[f"upper_arm.{side}"])
            fore = skeleton.index(bone_map[f"forearm.{side}"])
        except (KeyError, SolverError):
            continue
        outward = np.cross(up, forward) * (1.0 if side == "L" else -1.0)  # the left arm's outside: +X facing -Y
        out_angle = np.radians(RELAXED_ABDUCTION_DEG)
        upper_target = -np.cos(out_angle) * up + np.sin(out_angle) * outward
        fore_target = upper_target + np.tan(np.radians(RELAXED_ELBOW_DEG)) * forward
        fore_target /= np.linalg.norm(fore_target)
        rotations = {}
        r_upper = world[upper]
        swing = quat.between_vectors(quat.rotate(r_upper, skeleton.bone_axis(upper)[0]), upper_target)
        rotations[upper] = quat.multiply(quat.conjugate(r_upper), quat.multiply(swing, r_upper))
        r_fore = quat.multiply(swing, world[fore])
        bend_swing = quat.between_vectors(quat.rotate(r_fore, skeleton.bone_axis(fore)[0]), fore_target)
        rotations[fore] = quat.multiply(quat.conjugate(r_fore), quat.multiply(bend_swing, r_fore))
        out[side] = rotations
    return out


def tpose_check_messages(calibration):
    """(level, text) for each T-pose check a tracker calibration failed (its structured
    `tpose_checks`: field, measured, limit, unit, severity, message), to report; none for a
    vest calibration or a T-pose that passed every check."""
    return [("WARNING", f"T-pose check: {c['message']}") for c in getattr(calibration, "tpose_checks", ())
            if not c.get("ok", True)]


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
    parts = calibration.bones if isinstance(calibration, VestCalibration) else TRACKED_PARTS
    return bone_fit_problem(calibration.bones, rig_bones, parts)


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
                 position_part=None, tracker_point_offsets=None, untracked_arms=UNTRACKED_RELAXED,
                 held_rotations=None):
        self.skeleton = skeleton
        self.bone_map = bone_map
        self.kind = kind
        self.position_part = position_part
        # the marker set-up sheet: from each tracker to the body point it stands for
        self.tracker_point_offsets = dict(tracker_point_offsets or {})
        self.rig_tpose = rig_tpose(skeleton, bone_map, rest_pose_kind)
        self.forward = rig_forward(skeleton, bone_map)
        # The vest's position tracker moves in capture space, where the performer faces -Y
        # (Blender's front, as the vest mapper takes it): its travel turns to where the rig faces.
        facing_back = self.forward[1] > 1.0 - 1e-9  # +Y: a half turn about up (no unique shortest arc)
        self._capture_turn = np.array([0.0, 0.0, 0.0, 1.0]) if facing_back else \
            quat.between_vectors(np.array([0.0, -1.0, 0.0]), self.forward)
        if untracked_arms not in UNTRACKED_ARM_MODES:
            raise MappingError(f"untracked arms must be one of {', '.join(UNTRACKED_ARM_MODES)}, "
                               f"not {untracked_arms!r}")
        self.untracked_arms = untracked_arms
        self._untracked_pose = self._untracked_arm_pose(untracked_arms, held_rotations)
        self.live = self._new(calibration)

    def _facing(self, positions):
        """Capture-space positions of the vest's position tracker, turned as the rig faces."""
        return quat.rotate(self._capture_turn, np.asarray(positions, dtype=float))

    def _untracked_arm_pose(self, mode, held_rotations):
        """{side: {joint: local rotation}} an arm without a vest sensor takes."""
        if mode == UNTRACKED_RELAXED:
            return relaxed_arms(self.skeleton, self.bone_map, self.forward)
        chains = {}
        for side in SIDES:
            joints = [self.skeleton.index(self.bone_map[f"{role}.{side}"])
                      for role in ("upper_arm", "forearm", "hand") if self.bone_map.get(f"{role}.{side}")]
            if mode == UNTRACKED_REST:
                chains[side] = {j: np.array(quat.IDENTITY) for j in joints}
            elif held_rotations is not None:
                chains[side] = {j: np.asarray(held_rotations[j], dtype=float) for j in joints}
        return chains

    def _pose_untracked_arms(self, rotations, calibration):
        """Arms the vest has no sensor for take `untracked_arms` (in place; (J, 4) or (N, J, 4))."""
        bones = calibration.bones if calibration is not None else {}
        for side, joints in self._untracked_pose.items():
            if f"upper_arm.{side}" in bones:
                continue
            for j, rotation in joints.items():
                rotations[..., j, :] = quat.hemisphere_align(rotation, rotations[..., j, :])

    def _new(self, calibration=None):
        if self.kind == VEST:
            mapper = VestMapper(self.skeleton, self.bone_map, position_part=self.position_part,
                                rig_tpose=self.rig_tpose, body_forward=tuple(self.forward))
        else:
            mapper = TrackerMapper(self.skeleton, self.bone_map, rig_tpose=self.rig_tpose,
                                   tracker_point_offsets=self.tracker_point_offsets,
                                   body_forward=tuple(self.forward))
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
            position = self._facing(tpose[self.position_part][0]) if self.position_part in tpose else None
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
            position = None if position is None else self._facing(position)
            pose = self.live.map(orientations, position, fingers or None)
            self._pose_untracked_arms(pose.rotations, self.live.calibration)
            return pose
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
            position = self._facing(frames.poses[self.position_part][0]) if self.position_part in frames.poses \
                else None
            out = mapper.map_batch(orientations, position, frames.scalars or None)
            self._pose_untracked_arms(out.rotations, mapper.calibration)
        else:
            trackers = {p: v for p, v in frames.poses.items() if p in TRACKED_PARTS}
            if "spine" not in trackers:
                raise MappingError("the recording has no 'spine' tracker samples: the root cannot be placed")
            out = mapper.map_batch(trackers, frames.scalars or None)
        return out.rotations, out.translations, out
