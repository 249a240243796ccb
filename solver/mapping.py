"""The live mapping of the paper's §3 as one reusable object: trackers (or an IMU vest) in,
a whole-skeleton pose out, one frame at a time or a whole take at once.

In the solver, *mapping* means exactly this: device parts (`body.TRACKED_PARTS`,
`body.VEST_PARTS`, the `body.GLOVE_CHANNELS`) onto a rig pose, done by a *mapper*. The
role -> bone table it reads is a *bone map* (`mapped_pose.check_bone_map`), never a mapping.
This module holds the tracker mapper; the vest's is `vest.VestMapper`, the glove's fingers
`fingers`, what both share `mapped_pose`; the API of all of them is documented here.

`TrackerMapper` drives a rig from the paper's four trackers (spine, head, both hands) and
an optional data glove: the root follows the spine tracker, the spine bends toward the
head tracker (Monheit & Badler), each arm is solved by the analytic IK with swivel angle
and torso avoidance, the hands take their trackers' orientations, the fingers curl from
the glove. `VestMapper` does the same from the IMU vest's orientations (devices.md §3):
each segment takes its sensor's orientation through a mounting offset and a heading found
at the T-pose, forward kinematics on the rig's own segment lengths places the hands, and an
optional head or spine position tracker places the root. Legs stay in their rest pose.

Everything is in armature space: metres, Z up, quaternions (w, x, y, z), poses as LOCAL
Blender channels (`rotation_quaternion` (J, 4), `location` (J, 3)) in the skeleton's joint
order, ready for a bulk `foreach_set`. Pure numpy; never bpy.

Public API
----------
``TrackerMapper(skeleton, bone_map, calibration=None, *, torso=None, include_neck=True,
spine_share=1.0, heading_only=True, up=(0, 0, 1), rig_tpose=None,
tracker_point_offsets=None, rig_point_offsets=None, avoid_torso=True, arm_options=None,
finger_flexion=None)``
    Builds the arm chains, spine chain and finger chains once. ``bone_map`` is a DemoBlend
    bone map (role -> bone name; ``spine`` an ordered list); missing `REQUIRED_ROLES`
    raise a SolverError naming them all (`check_bone_map`). ``torso``: a `TorsoCapsule`
    for both arms, ``{'L': ..., 'R': ...}``, or None (derived from the rig). ``rig_tpose``:
    the rig's T-pose as local rotations (J, 4) when its rest pose is not one (an A-pose
    rig). ``tracker_point_offsets``: {part: offset from the tracker to the wrist, in the
    tracker's frame} (a marker set-up sheet; the shipped takes carry theirs in the header's
    ``metadata['tracker_point_offsets']``). ``arm_options``: extra `ArmChain` arguments.

    ``.calibrate(tpose) -> Calibration``: ``tpose = {part: (position, rotation)}`` for
    'spine', 'head', 'hand.L', 'hand.R' in capture space (Blender axes), each one sample
    ((3,), (4,)) or a burst ((N, 3), (N, 4)) that is averaged. Stored on the mapper as
    ``.calibration`` (settable with a `Calibration` or its ``to_dict()``).

    ``.map(trackers, fingers=None) -> MappedPose``: one frame. ``trackers = {part:
    (position (3,), rotation (4,))}`` or ``{part: sample.data}`` (a POSE sample's 7
    values). A part missing this frame holds its last value; a part never seen leaves its
    limb at rest; the spine must have been seen once. Leave out samples flagged untracked:
    a non-finite sample raises a SolverError and is not held. ``fingers = {'glove.R': 5
    curls 0..1 thumb..pinky, 'glove.L': ...}``, held likewise. About 0.2 ms per frame on
    the sample rig with four trackers and a glove (`tests/benchmarks/bench_mapping.py`).

    ``.map_batch(trackers_arrays, fingers_arrays=None) -> MappedPose`` with a leading
    frame axis: ``{part: ((F, 3), (F, 4)) or (F, 7) rows}``, ``{'glove.R': (F, 5)}``; a
    NaN row is a missing sample (held). Equal to F calls of ``map``: it continues from, and
    updates, the same held state; vectorised (`solve_arm_batch`), ~0.05 ms per frame.

    ``.reset()`` forgets held samples and the previous pose (a new take).

``vest.VestMapper(skeleton, bone_map, calibration=None, *, position_part=None, include_neck=True,
spine_share=1.0, heading_only=True, up=(0, 0, 1), body_forward=(0, -1, 0),
spine_sensor_forward=(1, 0, 0), position_offset=None, rig_tpose=None, finger_flexion=None)``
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
`spine.distribute_spine` -> `ik_scalar.solve_arm` per hand -> glove curls; each bone's
quaternion is then kept on the hemisphere of the previous frame's, so a recorded Action
has no sign flips.
"""

import math

import numpy as np

from . import quat
from .body import ARM_CHAIN, SIDES, TRACKED_PARTS
from .calibration import Calibration, average_pose, calibrate, local_channels, map_frame
from .errors import SolverError
from .fingers import curl_fingers, curl_fingers_batch, hand_finger_chains
from .ik import ArmChain, TorsoCapsule, solve_arm_batch
from .ik_scalar import solve_arm
from .mapped_pose import MappedPose, NAN3, align_to_previous, check_bone_map, continuous, forward_fill
from .spine import SpineChain, distribute_spine

REQUIRED_ROLES = ("root", "spine", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ARM_CHAIN)


def _pose_sample(part, value):
    """One tracker sample as validated float tuples (position, rotation): a (position,
    rotation) pair or a POSE sample's 7 values. A bad sample raises and is not held."""
    as_floats = lambda v: v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]
    try:
        if len(value) == 7:
            values = as_floats(value)
        else:
            position, rotation = value
            values = as_floats(position) + as_floats(rotation)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 7:
        raise SolverError(f"the sample of '{part}' must be (position, rotation) or 7 numbers "
                          f"(px, py, pz, qw, qx, qy, qz)")
    if not all(map(math.isfinite, values)):
        raise SolverError(f"the sample of '{part}' is not finite")
    if values[3] * values[3] + values[4] * values[4] + values[5] * values[5] + values[6] * values[6] < 1e-18:
        raise SolverError(f"the sample of '{part}' has a zero quaternion")
    return (tuple(values[:3]), tuple(values[3:]))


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
                 spine_share=1.0, heading_only=True, up=(0.0, 0.0, 1.0), rig_tpose=None,
                 tracker_point_offsets=None, rig_point_offsets=None, avoid_torso=True,
                 arm_options=None, finger_flexion=None):
        self.skeleton = skeleton
        self.bone_map = check_bone_map(skeleton, bone_map, REQUIRED_ROLES)
        self.root = skeleton.index(self.bone_map["root"])
        if skeleton.parents[self.root] >= 0:
            raise SolverError(
                f"the root role's bone '{self.bone_map['root']}' has a parent; the mapping needs the "
                f"armature's top bone (the hips) as root")
        options = dict(arm_options or {})
        self.arms = {}
        for side in SIDES:
            capsule = torso.get(side) if isinstance(torso, dict) else torso
            if capsule is not None and not isinstance(capsule, TorsoCapsule):
                raise SolverError("torso must be a TorsoCapsule or {'L': ..., 'R': ...}")
            self.arms[side] = ArmChain.from_bone_map(skeleton, self.bone_map, side, torso=capsule, **options)
        self.spine = SpineChain.from_bone_map(skeleton, self.bone_map, include_neck=include_neck,
                                              share=spine_share)
        self.fingers = hand_finger_chains(skeleton, self.bone_map, finger_flexion)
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
        self._base = skeleton.rest_pose()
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
        for part, bone in self.bones.items():
            if value.bones.get(part) != bone:
                raise SolverError(
                    f"the calibration was made for bone '{value.bones.get(part)}' as '{part}', "
                    f"this rig maps '{bone}': calibrate again for this rig")
        self._calibration = value

    def reset(self):
        """Forget held tracker/glove samples and the previous pose (a new take)."""
        self._held = {}
        self._held_curls = {}
        self._previous = None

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
        self._calibration = calibrate(
            self.skeleton, self.bones, averaged, rig_rotations=self.rig_tpose,
            tracker_point_offsets=self.tracker_point_offsets, rig_point_offsets=self.rig_point_offsets,
            up=self.up, heading_only=self.heading_only)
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
        m = map_frame(cal, held)
        sk = self.skeleton
        pose = self._base.copy()
        translations = np.zeros((sk.n_joints, 3))
        translations[self.root], pose[self.root] = local_channels(sk, self.root, m.root_position, m.root_rotation)
        if "head" in m.rotations:
            pose = distribute_spine(self.spine, pose, m.rotations["head"])
        reached, clearance, swivel, targets, wrists, elbows = {}, {}, {}, {}, {}, {}
        for side, chain in self.arms.items():
            part = f"hand.{side}"
            if part in m.positions:
                solution = solve_arm(chain, pose, m.positions[part], m.rotations[part], translations,
                                     avoid_torso=self.avoid_torso)
                solution.write(pose)
                reached[side] = solution.reached
                clearance[side] = solution.clearance
                swivel[side] = solution.swivel_angle
                targets[side] = m.positions[part]
                wrists[side] = solution.wrist_position
                elbows[side] = solution.elbow_position
            else:
                reached[side], clearance[side], swivel[side] = False, math.nan, math.nan
                targets[side] = wrists[side] = elbows[side] = NAN3
        curl_fingers(pose, self.fingers, self._held_curls, fingers)
        self._previous = align_to_previous(pose, self._previous)
        return MappedPose(pose, translations, reached, clearance, swivel, targets, wrists, elbows,
                          m.root_position, m.root_rotation)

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
        reached, clearance, swivel, targets, wrists, elbows = {}, {}, {}, {}, {}, {}
        for side, chain in self.arms.items():
            part = f"hand.{side}"
            if part not in samples:
                reached[side] = np.zeros(n, dtype=bool)
                clearance[side], swivel[side] = np.full(n, np.nan), np.full(n, np.nan)
                targets[side] = wrists[side] = elbows[side] = np.full((n, 3), np.nan)
                continue
            solution = solve_arm_batch(chain, pose, m.positions[part], m.rotations[part], translations,
                                       avoid_torso=self.avoid_torso, sequence=False)
            ok = seen[part]
            bones = list(chain.bones)
            pose[:, bones] = np.where(ok[:, None, None], solution.rotations, pose[:, bones])
            reached[side] = solution.reached & ok
            clearance[side] = np.where(ok, solution.clearance, np.nan)
            swivel[side] = np.where(ok, solution.swivel_angle, np.nan)
            targets[side] = np.where(ok[:, None], m.positions[part], np.nan)
            wrists[side] = np.where(ok[:, None], solution.wrist_position, np.nan)
            elbows[side] = np.where(ok[:, None], solution.elbow_position, np.nan)
        curls_held = curl_fingers_batch(pose, self.fingers, self._held_curls, fingers_arrays, n)
        pose = continuous(pose, self._previous)
        # continue from here, as F calls of map() would
        for part, (positions, rotations) in samples.items():
            if seen[part][-1]:
                self._held[part] = (positions[-1].copy(), rotations[-1].copy())
        self._held_curls = curls_held
        self._previous = pose[-1].copy()
        return MappedPose(pose, translations, reached, clearance, swivel, targets, wrists, elbows,
                          m.root_position, m.root_rotation)
