"""The live mapping of the paper's §3 as one reusable object: trackers (or an IMU vest) in,
a whole-skeleton pose out, one frame at a time or a whole take at once.

In the solver, *mapping* means exactly this: device parts (`body.TRACKED_PARTS`,
`body.VEST_PARTS`, the `body.GLOVE_CHANNELS`) onto a rig pose, done by a *mapper*. The
role -> bone table it reads is a *bone map* (`mapped_pose.check_bone_map`), never a mapping.
This module holds the tracker mapper; the vest's is `vest.VestMapper`, the glove's fingers
`fingers`, what both share `mapped_pose`; the API of all of them is documented here.

`TrackerMapper` drives a rig from the paper's four trackers (spine, head, both hands) and
an optional data glove: the root (pelvis) takes the spine tracker's position and full
orientation, the spine bends by the rotation between the tracked spine and the tracked
head, spread over the spine joints (Monheit & Badler), the clavicles elevate, protract
and lend reach with the hands (`shoulders`, after Parger et al. 2018), each arm is solved
by the analytic IK with its swivel started from the low default blended with what the
tracked hand's orientation implies, and torso avoidance, the hands take their trackers'
orientations, the fingers curl from the glove, and both legs are solved onto planted
feet (`legs`) so the root can squat and lean without a foot leaving or entering the floor. `VestMapper` does the same from the IMU vest's orientations (devices.md §3):
each segment takes its sensor's orientation through a mounting offset and a heading found
at the T-pose, forward kinematics on the rig's own segment lengths places the hands, and an
optional head or spine position tracker places the root, and the legs are solved onto
planted feet as for the trackers.

Everything is in armature space: metres, Z up, quaternions (w, x, y, z), poses as LOCAL
Blender channels (`rotation_quaternion` (J, 4), `location` (J, 3)) in the skeleton's joint
order, ready for a bulk `foreach_set`. Pure numpy; never bpy.

Public API
----------
``TrackerMapper(skeleton, bone_map, calibration=None, *, torso=None, include_neck=True,
spine_share=1.0, heading_only=False, up=(0, 0, 1), rig_tpose=None,
tracker_point_offsets=None, rig_point_offsets=None, avoid_torso=True, arm_options=None,
finger_flexion=None, plant_feet=True, follow_shoulders=True, check_tpose=True,
body_forward=(0, -1, 0))``
    Builds the arm chains, spine chain and finger chains once. ``bone_map`` is a DemoBlend
    bone map (role -> bone name; ``spine`` an ordered list); missing `REQUIRED_ROLES`
    raise a SolverError naming them all (`check_bone_map`). ``torso``: a `TorsoCapsule`
    for both arms, ``{'L': ..., 'R': ...}``, or None (derived from the rig). ``rig_tpose``:
    the rig's T-pose as local rotations (J, 4) when its rest pose is not one (an A-pose
    rig). ``tracker_point_offsets``: {part: offset from the tracker to the wrist, in the
    tracker's frame} (a marker set-up sheet; the shipped takes carry theirs in the header's
    ``metadata['tracker_point_offsets']``). ``arm_options``: extra `ArmChain` arguments
    (``hand_swivel_weight`` defaults to `HAND_SWIVEL_WEIGHT`, ``swivel_distance_gain`` to
    `SWIVEL_DISTANCE_GAIN`). ``heading_only``: the root
    takes only the spine tracker's turn about up (for a tracker worn loosely), else its full
    orientation. ``plant_feet``: solve the legs (roles ``thigh``/``shin``/``foot``) onto
    planted feet. ``follow_shoulders``: move the clavicles with the hands.
    ``check_tpose``: check the calibration T-pose (`tpose_checks`). ``body_forward``: the
    rig's front at rest, armature space (for the elbows, knees and clavicles).

    ``.calibrate(tpose) -> Calibration``: ``tpose = {part: (position, rotation)}`` for
    'spine', 'head', 'hand.L', 'hand.R' in capture space (Blender axes), each one sample
    ((3,), (4,)) or a burst ((N, 3), (N, 4)) that is averaged. Stored on the mapper as
    ``.calibration`` (settable with a `Calibration` or its ``to_dict()``). The T-pose is
    checked first: ``.tpose_checks`` holds the `tpose_checks.TposeCheck` list (also in
    the calibration's ``tpose_checks``, as dicts); a failed check of severity 'error'
    (hand trackers swapped, an arm more than 25 degrees off level) raises `TposeRefused`
    (its ``checks`` the list) and nothing is calibrated; a 'warning' ("left arm 10° low")
    calibrates and is kept there for the caller to show; an arm found off level is first
    swung back to level about its estimated shoulder (`tpose_checks.straighten_tpose`).

    ``.map(trackers, fingers=None) -> MappedPose``: one frame. ``trackers = {part:
    (position (3,), rotation (4,))}`` or ``{part: sample.data}`` (a POSE sample's 7
    values). A part missing this frame holds its last value; a part never seen leaves its
    limb at rest; the spine must have been seen once. Leave out samples flagged untracked:
    a non-finite sample raises a SolverError and is not held. ``fingers = {'glove.R': 5
    curls 0..1 thumb..pinky, 'glove.L': ...}``, held likewise. About 0.3 ms per frame on
    the sample rig with four trackers, a glove, the clavicles and the planted legs, on a
    slow machine (`tests/benchmarks/bench_mapping.py` measures it with and without the
    legs and clavicles).

    ``.map_batch(trackers_arrays, fingers_arrays=None) -> MappedPose`` with a leading
    frame axis: ``{part: ((F, 3), (F, 4)) or (F, 7) rows}``, ``{'glove.R': (F, 5)}``; a
    NaN row is a missing sample (held). Equal to F calls of ``map``: it continues from, and
    updates, the same held state; vectorised (`solve_arm_batch`), ~0.05 ms per frame.

    ``.reset()`` forgets held samples and the previous pose (a new take).

``vest.VestMapper(skeleton, bone_map, calibration=None, *, position_part=None, include_neck=True,
spine_share=1.0, heading_only=True, up=(0, 0, 1), body_forward=(0, -1, 0),
spine_sensor_forward=(1, 0, 0), position_offset=None, rig_tpose=None, finger_flexion=None,
plant_feet=True)``
    Sensors give orientations in an IMU world that is Z up (MDV1 firmware sends Blender's
    frame) but turned about up by an unknown heading. ``position_part``: 'head', 'spine'
    or None, the optional position tracker placing the root. ``position_offset``: the rig
    point that tracker stands for, in the tracked bone's frame (rig metres); None = the
    top of the head (along the head bone, estimated as 0.135 x the head joint's height;
    from Blender pass ``(0, head_bone.length, 0)``) or the root bone's head.

    ``.calibrate(orientations, position=None) -> VestCalibration``: the sensors'
    orientations {part: (4,) or (N, 4)} at the T-pose (parts of `VEST_PARTS`; spine and
    head required; an arm segment with a sensor follows it, one without stays at rest, as
    on the paper's one-arm vest: spine, head, upper_arm.R, forearm.R, hand.R) and that
    tracker's position (3,) or (N, 3). ``.map(orientations, position=None, fingers=None)
    -> MappedPose`` (~0.15 ms) and ``.map_batch(orientations_arrays, positions=None,
    fingers_arrays=None)`` as above, NaN rows held; ``reached`` is always True there.
    ``.reset()``.

``MappedPose``
    ``rotations`` (J, 4) / ``translations`` (J, 3): local channels of the whole skeleton
    (only the root has a location). Per arm side 'L' / 'R', dicts: ``reached`` (the wrist
    is on its target; False for a hand never seen), ``clearance`` (m from the torso
    capsule, < 0 = inside; NaN when not solved), ``swivel`` (rad), ``wrist_targets``,
    ``wrist_positions``, ``elbow_positions`` (armature space). ``root_position``,
    ``root_rotation`` (armature space). A batch has a leading F on every array;
    ``len(batch)`` and ``batch[i]`` give one frame.

Also: `vest.VestCalibration` (frozen, ``to_dict`` / ``from_dict``), `fingers.FingerChains`
and ``fingers.finger_curl_rotations(chains, curls)``, `mapped_pose.check_bone_map`,
`REQUIRED_ROLES`; the vocabulary (`VEST_PARTS`, `FINGERS`, `GLOVE_CHANNELS`) is `body`'s.

The tracker path's order per frame is `calibration.map_frame` -> `local_channels` (root) ->
`spine.distribute_spine` -> `shoulders.place_clavicles_single` -> `shoulders.lean_trunk_single`
-> `ik_scalar.solve_arm`
per hand -> glove curls -> `legs.plant_feet_single` + `legs.solve_legs_single`; each
bone's quaternion is then kept on the hemisphere of the previous frame's, so a recorded
Action has no sign flips. `map` runs those steps' `*_floats` cores on one
`skeleton.FloatPose` (the frame's pose as float tuples, each joint's transform computed
once and shared by the stages: per live frame the cost is the number of Python and numpy
operations, not the arithmetic); `map_batch` runs the vectorised twins of the same steps.
"""

import dataclasses
import math

import numpy as np

from . import quat
from .body import ARM_CHAIN, SIDES, TRACKED_PARTS
from .calibration import (
    Calibration, average_pose, calibrate, local_channels, map_frame, map_frame_floats, root_channels_floats,
)
from .errors import SolverError
from .fingers import curl_fingers_batch, curl_fingers_floats, hand_finger_chains
from .ik import ArmChain, TorsoCapsule, solve_arm_batch
from .ik_scalar import solve_arm_floats
from .legs import FootState, legs_from_bone_map, plant_feet, plant_feet_single, solve_legs, solve_legs_floats
from .shoulders import (
    TrunkLean, clavicles_from_bone_map, lean_trunk, lean_trunk_floats, place_clavicles, place_clavicles_floats,
)
from .mapped_pose import (
    MappedPose, NAN3, align_to_previous, calibration_mismatch, check_bone_map, continuous, forward_fill,
)
from .skeleton import FloatPose
from .spine import SpineChain, distribute_spine, distribute_spine_floats
from .tpose_checks import check_tpose, refused, straighten_tpose


class TposeRefused(SolverError):
    """A T-pose the calibration refuses; `checks` holds every `tpose_checks.TposeCheck`."""

    def __init__(self, message, checks):
        super().__init__(message)
        self.checks = list(checks)

# How far the elbow's starting swivel follows what the tracked hand's orientation implies
# (`ik.ArmChain.hand_swivel_weight`); the rest stays with the low default (paper §3).
HAND_SWIVEL_WEIGHT = 1.0
# ... and how far (rad) it swings outward as the hand comes in from full reach to the
# shoulder (`ik.ArmChain.swivel_distance_gain`): the elbow lifts out as the arm folds.
SWIVEL_DISTANCE_GAIN = 1.0

REQUIRED_ROLES = ("root", "spine", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ARM_CHAIN)


def _pose_sample(part, value):
    """One tracker sample as validated float tuples (position, rotation): a (position,
    rotation) pair or a POSE sample's 7 values. A bad sample raises and is not held."""
    try:
        if len(value) == 7:
            px, py, pz, qw, qx, qy, qz = _floats(value)
        else:
            position, rotation = value
            px, py, pz, qw, qx, qy, qz = _floats(position) + _floats(rotation)
    except (TypeError, ValueError):
        raise SolverError(f"the sample of '{part}' must be (position, rotation) or 7 numbers "
                          f"(px, py, pz, qw, qx, qy, qz)") from None
    finite = math.isfinite
    if not (finite(px) and finite(py) and finite(pz) and finite(qw) and finite(qx) and finite(qy) and finite(qz)):
        raise SolverError(f"the sample of '{part}' is not finite")
    if qw * qw + qx * qx + qy * qy + qz * qz < 1e-18:
        raise SolverError(f"the sample of '{part}' has a zero quaternion")
    return ((px, py, pz), (qw, qx, qy, qz))


def _floats(values):
    """A list of Python floats of a sequence or array."""
    return values.tolist() if isinstance(values, np.ndarray) else list(map(float, values))


def _unit(q):
    """A quaternion tuple divided by its length."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _stack_parts(arrays, parts, label):
    """{part: (positions (F, 3), rotations (F, 4))} -> {part: (F, 7)} and F."""
    out = {}
    n = None
    for part in parts:
        if part not in arrays:
            continue
        value = arrays[part]
        if isinstance(value, np.ndarray) and value.ndim == 2 and value.shape[1] == 7:
            positions, rotations = value[:, :3], value[:, 3:]       # POSE sample rows
        else:
            try:
                positions, rotations = value
            except (TypeError, ValueError):
                raise SolverError(f"the {label} of '{part}' must be (positions, rotations) or (frames, 7) rows") \
                    from None
        positions = np.asarray(positions, dtype=float)
        rotations = np.asarray(rotations, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3 or rotations.ndim != 2 or rotations.shape[1] != 4:
            raise SolverError(f"the {label} of '{part}' must be (frames, 3) positions and (frames, 4) rotations")
        if positions.shape[0] != rotations.shape[0] or (n is not None and positions.shape[0] != n):
            raise SolverError(f"the {label} of '{part}' has a different number of frames than the others")
        n = positions.shape[0]
        out[part] = np.concatenate((positions, rotations), axis=1)
    return out, n


# ---------------------------------------------------------------------------------------
# Tracker mapping (paper §3)
# ---------------------------------------------------------------------------------------

class TrackerMapper:
    """The four-tracker (+ glove) live mapping of one rig; see the module docstring."""

    def __init__(self, skeleton, bone_map, calibration=None, *, torso=None, include_neck=True,
                 spine_share=1.0, heading_only=False, up=(0.0, 0.0, 1.0), rig_tpose=None,
                 tracker_point_offsets=None, rig_point_offsets=None, avoid_torso=True,
                 arm_options=None, finger_flexion=None, plant_feet=True, follow_shoulders=True,
                 check_tpose=True, body_forward=(0.0, -1.0, 0.0)):
        self.skeleton = skeleton
        self.bone_map = check_bone_map(skeleton, bone_map, REQUIRED_ROLES)
        self.root = skeleton.index(self.bone_map["root"])
        if skeleton.parents[self.root] >= 0:
            raise SolverError(
                f"the root role's bone '{self.bone_map['root']}' has a parent; the mapping needs the "
                f"armature's top bone (the hips) as root")
        options = dict(arm_options or {})
        options.setdefault("hand_swivel_weight", HAND_SWIVEL_WEIGHT)
        options.setdefault("swivel_distance_gain", SWIVEL_DISTANCE_GAIN)
        # the rig's front at rest (Blender's -Y unless the rig faces elsewhere), for the elbows'
        # swivel reference, the knees and the clavicles alike
        body_forward = tuple(float(c) for c in body_forward)
        options.setdefault("body_forward", body_forward)
        options.setdefault("body_up", tuple(float(c) for c in up))
        self.arms = {}
        for side in SIDES:
            capsule = torso.get(side) if isinstance(torso, dict) else torso
            if capsule is not None and not isinstance(capsule, TorsoCapsule):
                raise SolverError("torso must be a TorsoCapsule or {'L': ..., 'R': ...}")
            self.arms[side] = ArmChain.from_bone_map(skeleton, self.bone_map, side, torso=capsule, **options)
        self.spine = SpineChain.from_bone_map(skeleton, self.bone_map, include_neck=include_neck,
                                              share=spine_share)
        self.fingers = hand_finger_chains(skeleton, self.bone_map, finger_flexion)
        # both legs planted while the root moves, when the rig has them (`legs`)
        self.legs = legs_from_bone_map(skeleton, self.bone_map, body_forward=body_forward, up=up) if plant_feet else {}
        # clavicles that elevate, protract and lend reach with the hand (`shoulders`)
        self.clavicles = (clavicles_from_bone_map(skeleton, self.bone_map, body_forward=body_forward, body_up=up)
                          if follow_shoulders else {})
        # ... and a trunk that leans further when a clavicle alone cannot bring a hand in reach
        self.trunk_lean = TrunkLean.from_spine(self.spine, self.clavicles) if self.clavicles else None
        self.bones = {"spine": self.bone_map["root"], "head": self.bone_map["head"],
                      "hand.L": self.bone_map["hand.L"], "hand.R": self.bone_map["hand.R"]}
        self.heading_only = bool(heading_only)
        self.up = tuple(float(c) for c in up)
        self.rig_tpose = None if rig_tpose is None else np.array(rig_tpose, dtype=float)
        if self.rig_tpose is not None and self.rig_tpose.shape != (skeleton.n_joints, 4):
            raise SolverError(f"rig_tpose must be local rotations of shape ({skeleton.n_joints}, 4)")
        self.tracker_point_offsets = dict(tracker_point_offsets or {})
        self.rig_point_offsets = dict(rig_point_offsets or {})
        self.avoid_torso = bool(avoid_torso)
        self._check_tpose = bool(check_tpose)
        self.tpose_checks = []
        self._base = skeleton.rest_pose()
        # the live path's constants as floats: the rest pose's rows, the root's rest offset
        self._base_rows = [tuple(q) for q in self._base.tolist()]
        self._root_rest_t = tuple(skeleton.rest_translations[self.root].tolist())
        self._root_inverse_rest = quat.conjugate_tuple(tuple(skeleton.rest_rotations[self.root].tolist()))
        self._calibration = None
        if calibration is not None:
            self.calibration = calibration
        self.reset()

    # -- state ------------------------------------------------------------------------

    @property
    def calibration(self):
        return self._calibration

    @calibration.setter
    def calibration(self, value):
        if isinstance(value, dict):
            value = Calibration.from_dict(value)
        if not isinstance(value, Calibration):
            raise SolverError("a TrackerMapper calibration must be a Calibration (or its to_dict())")
        problem = calibration_mismatch(value.bones, self.bones, self.bones)
        if problem:
            raise SolverError(problem)
        self._calibration = value

    def reset(self):
        """Forget held tracker/glove samples and the previous pose (a new take)."""
        self._held = {}
        self._held_curls = {}
        self._curls_written = {}
        self._previous = None
        self._feet = FootState()


    # -- calibration ------------------------------------------------------------------

    def calibrate(self, tpose):
        """Measure and store the Calibration from a T-pose (see the module docstring)."""
        averaged = {}
        for part in TRACKED_PARTS:
            if part not in tpose:
                raise SolverError(f"the T-pose has no sample for the '{part}' tracker")
            try:
                position, rotation = tpose[part]
            except (TypeError, ValueError):
                raise SolverError(f"the T-pose sample of '{part}' must be (position, rotation)") from None
            position = np.asarray(position, dtype=float)
            rotation = np.asarray(rotation, dtype=float)
            if position.ndim == 2 or rotation.ndim == 2:
                position, rotation = average_pose(position, rotation)
            averaged[part] = (position, rotation)
        checks = []
        if self._check_tpose:
            # the body points the trackers stand for (the wrists, after the set-up sheet)
            points = {part: (p + quat.rotate(quat.normalize(q), np.asarray(self.tracker_point_offsets[part], float))
                             if part in self.tracker_point_offsets and part != "spine" else p, q)
                      for part, (p, q) in averaged.items()}
            checks = check_tpose(points, self.up)
            refusals = refused(checks)
            if refusals:
                self.tpose_checks = checks
                raise TposeRefused("the T-pose is refused: " + "; ".join(c.message for c in refusals), checks)
            # an arm held off level is swung back to level before eq. 1 is measured on it
            averaged, turned = straighten_tpose(averaged, checks, self.up, points=points)
            checks = [dataclasses.replace(c, message=f"{c.message} (straightened for the calibration)")
                      if c.field in {f"arm.{side}" for side in turned} else c for c in checks]
            self.tpose_checks = checks
        calibration = calibrate(
            self.skeleton, self.bones, averaged, rig_rotations=self.rig_tpose,
            tracker_point_offsets=self.tracker_point_offsets, rig_point_offsets=self.rig_point_offsets,
            up=self.up, heading_only=self.heading_only,
            rig_shoulders=(self.bone_map["upper_arm.L"], self.bone_map["upper_arm.R"]))
        self._calibration = dataclasses.replace(calibration, tpose_checks=tuple(c.to_dict() for c in checks))
        self.reset()
        return self._calibration

    def _require_calibration(self):
        if self._calibration is None:
            raise SolverError("the mapper is not calibrated: run a T-pose calibration first")
        return self._calibration

    # -- one frame --------------------------------------------------------------------

    def map(self, trackers, fingers=None):
        """Map one frame; see the module docstring."""
        cal = self._require_calibration()
        held = self._held
        for part in TRACKED_PARTS:
            value = trackers.get(part)
            if value is not None:
                held[part] = _pose_sample(part, value)
        if "spine" not in held:
            raise SolverError("no sample of the 'spine' tracker yet: the root cannot be placed")
        # One pose on floats through every stage, each joint's transform computed once
        # (`FloatPose`): numpy's per-call overhead would cost more than the arithmetic.
        root_position, root_rotation, rotations, positions, _centre = map_frame_floats(cal, held)
        root = self.root
        location, root_local = root_channels_floats(self._root_inverse_rest, self._root_rest_t, root_position,
                                                    root_rotation)
        pose = FloatPose(self.skeleton, list(self._base_rows), {root: location})
        pose.rotations[root] = root_local
        if "head" in rotations:
            distribute_spine_floats(self.spine, pose, quat.normalize_tuple(rotations["head"]))
        if self.clavicles:
            hands = {side: positions[f"hand.{side}"] for side in self.clavicles if f"hand.{side}" in positions}
            placed = place_clavicles_floats(self.clavicles, pose, hands)
            if any(short for _angle, _recruited, short in placed.values()):
                lean_trunk_floats(self.trunk_lean, self.clavicles, pose, hands)
        reached, clearance, swivel, seen = {}, {}, {}, []
        rows = pose.rotations
        for side, chain in self.arms.items():
            part = f"hand.{side}"
            target = positions.get(part)
            if target is not None:
                q_u, q_f, q_h, phi, reached[side], elbow, wrist, _err, clearance[side] = solve_arm_floats(
                    chain, pose, target, _unit(rotations[part]), chain.default_swivel, True, self.avoid_torso)
                rows[chain.upper_arm], rows[chain.forearm], rows[chain.hand] = q_u, q_f, q_h
                pose.moved(chain.upper_arm)
                swivel[side] = phi
                seen.append((side, target, wrist, elbow))
            else:
                reached[side], clearance[side], swivel[side] = False, math.nan, math.nan
        curl_fingers_floats(rows, self.fingers, self._held_curls, fingers, self._curls_written)
        if self.legs:
            ankles, feet = plant_feet_single(self.legs, self._feet, root_position, root_rotation,
                                             cal.rig_root_rotation)
            solve_legs_floats(self.legs, pose, ankles, feet)
        self._previous = out = align_to_previous(pose.array(), self._previous)
        translations = np.zeros((self.skeleton.n_joints, 3))
        translations[root] = location
        # the arms' points and the root in one array, handed out as rows
        points = np.array([p for _side, target, wrist, elbow in seen for p in (target, wrist, elbow)]
                          + [root_position])
        targets, wrists, elbows = {}, {}, {}
        for side in self.arms:
            targets[side] = wrists[side] = elbows[side] = NAN3
        for k, (side, _target, _wrist, _elbow) in enumerate(seen):
            targets[side], wrists[side], elbows[side] = points[3 * k], points[3 * k + 1], points[3 * k + 2]
        return MappedPose(out, translations, reached, clearance, swivel, targets, wrists, elbows,
                          points[-1], np.array(root_rotation))

    def _solve_legs(self, poses, translations, root_positions, root_rotations):
        """Both legs of poses (F, J, 4) onto the planted feet (in place); the feet's state
        walks along the F frames, so one batch equals F single frames."""
        ankles, feet = plant_feet(self.legs, self._feet, root_positions, root_rotations,
                                  self._calibration.rig_root_rotation)
        solve_legs(self.legs, poses, translations, ankles, feet)

    # -- a whole take -----------------------------------------------------------------

    def map_batch(self, trackers_arrays, fingers_arrays=None):
        """Map F frames at once; equal to F calls of `map` (see the module docstring)."""
        cal = self._require_calibration()
        sk = self.skeleton
        stacked, n = _stack_parts(trackers_arrays, TRACKED_PARTS, "tracker arrays")
        if n is None:
            if fingers_arrays:
                n = len(next(iter(fingers_arrays.values())))
            else:
                raise SolverError("map_batch needs at least the 'spine' tracker's arrays")
        samples, seen = {}, {}
        for part in TRACKED_PARTS:
            held = self._held.get(part)
            held_row = None if held is None else np.concatenate(
                (np.asarray(held[0], float), quat.normalize(np.asarray(held[1], float))))
            if part in stacked:
                filled, seen[part] = forward_fill(stacked[part], held_row, part)
            elif held_row is not None:
                filled, seen[part] = np.tile(held_row, (n, 1)), np.ones(n, dtype=bool)
            else:
                continue
            if not seen[part].any():
                del seen[part]
                continue
            if not seen[part].all():
                # before the first sample: any valid row keeps the math finite, the limb is reset below
                filled[~seen[part]] = filled[seen[part]][0]
            samples[part] = (filled[:, :3], filled[:, 3:])
        if "spine" not in samples or not seen["spine"].all():
            raise SolverError("no sample of the 'spine' tracker yet: the root cannot be placed")
        m = map_frame(cal, samples)
        pose = np.tile(self._base, (n, 1, 1))
        translations = np.zeros((n, sk.n_joints, 3))
        translations[:, self.root], pose[:, self.root] = local_channels(
            sk, self.root, m.root_position, m.root_rotation)
        if "head" in samples:
            bent = distribute_spine(self.spine, pose, m.rotations["head"])
            pose = np.where(seen["head"][:, None, None], bent, pose)
        if self.clavicles:
            # a hand not seen yet (NaN) moves neither its clavicle nor the trunk, as in map()
            hands = {side: np.where(seen[f"hand.{side}"][:, None], m.positions[f"hand.{side}"], np.nan)
                     for side in self.clavicles if f"hand.{side}" in samples}
            place_clavicles(self.clavicles, pose, translations, hands)
            lean_trunk(self.trunk_lean, self.clavicles, pose, translations, hands)
        reached, clearance, swivel, targets, wrists, elbows = {}, {}, {}, {}, {}, {}
        for side, chain in self.arms.items():
            part = f"hand.{side}"
            if part not in samples:
                reached[side] = np.zeros(n, dtype=bool)
                clearance[side], swivel[side] = np.full(n, np.nan), np.full(n, np.nan)
                targets[side] = wrists[side] = elbows[side] = np.full((n, 3), np.nan)
                continue
            ok = seen[part]
            # a part is seen from its first sample on: solve from there, as map() would
            first = int(np.argmax(ok))
            solution = solve_arm_batch(chain, pose[first:], m.positions[part][first:], m.rotations[part][first:],
                                       translations[first:], avoid_torso=self.avoid_torso, sequence=False)
            bones = list(chain.bones)
            pose[first:, bones] = solution.rotations
            reached[side] = np.zeros(n, dtype=bool)
            reached[side][first:] = solution.reached
            clearance[side], swivel[side] = np.full(n, np.nan), np.full(n, np.nan)
            clearance[side][first:], swivel[side][first:] = solution.clearance, solution.swivel_angle
            targets[side], wrists[side], elbows[side] = (np.full((n, 3), np.nan) for _ in range(3))
            targets[side][first:] = m.positions[part][first:]
            wrists[side][first:] = solution.wrist_position
            elbows[side][first:] = solution.elbow_position
        curls_held = curl_fingers_batch(pose, self.fingers, self._held_curls, fingers_arrays, n)
        if self.legs:
            self._solve_legs(pose, translations, m.root_position, m.root_rotation)
        pose = continuous(pose, self._previous)
        # continue from here, as F calls of map() would
        for part, (positions, rotations) in samples.items():
            if seen[part][-1]:
                self._held[part] = (positions[-1].copy(), rotations[-1].copy())
        self._held_curls = curls_held
        self._previous = pose[-1].copy()
        return MappedPose(pose, translations, reached, clearance, swivel, targets, wrists, elbows,
                          m.root_position, m.root_rotation)
