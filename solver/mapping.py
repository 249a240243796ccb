"""The live mapping of the paper's §3 as one reusable object: trackers (or an IMU vest) in,
a whole-skeleton pose out, one frame at a time or a whole take at once.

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

``VestMapper(skeleton, bone_map, calibration=None, *, position_part=None, include_neck=True,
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

Also: `VestCalibration` (frozen, ``to_dict`` / ``from_dict``), `FingerChains` and
``finger_curl_rotations(chains, curls)``, `check_bone_map`, `REQUIRED_ROLES`,
`VEST_PARTS`, `FINGERS`, `GLOVE_CHANNELS`.

The tracker path's order per frame is `calibration.map_frame` -> `local_channels` (root) ->
`distribute_spine` -> `solve_arm` per hand -> glove curls; each bone's quaternion is then
kept on the hemisphere of the previous frame's, so a recorded Action has no sign flips.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import quat
from .calibration import (
    TRACKED_PARTS, Calibration, SpineChain, average_pose, calibrate, distribute_spine,
    local_channels, map_frame, yaw_between,
)
from .calibration import heading as heading_of
from .errors import SolverError
from .ik import ArmChain, TorsoCapsule, solve_arm, solve_arm_batch
from .skeleton import Skeleton

SIDES = ("L", "R")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
GLOVE_CHANNELS = {"L": "glove.L", "R": "glove.R"}
ARM_ROLES = ("upper_arm", "forearm", "hand")
REQUIRED_ROLES = ("root", "spine", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ARM_ROLES)
VEST_PARTS = ("spine", "head", "upper_arm.L", "upper_arm.R", "forearm.L", "forearm.R", "hand.L", "hand.R")
VEST_REQUIRED_PARTS = ("spine", "head")   # an arm without sensors stays in its rest pose

# Largest flexion (rad) of each phalanx at a curl of 1 (a fist): MCP, PIP, DIP for the
# fingers; the thumb's CMC/MCP/IP joints flex less.
FINGER_FLEXION = (math.radians(85.0), math.radians(100.0), math.radians(70.0))
THUMB_FLEXION = (math.radians(35.0), math.radians(50.0), math.radians(65.0))
# How far the thumb's curl leans across the palm (toward the little finger) rather than
# straight toward the palm: it opposes the fingers instead of folding onto the index.
_THUMB_ACROSS = 1.0


# ---------------------------------------------------------------------------------------
# Bone maps
# ---------------------------------------------------------------------------------------


def check_bone_map(skeleton, bone_map, required=REQUIRED_ROLES):
    """Raise a SolverError naming every required role the bone map lacks, or every role
    whose bone is not in the skeleton; return the map as a plain dict."""
    if not isinstance(skeleton, Skeleton):
        raise SolverError("the mapping needs a solver Skeleton")
    try:
        bone_map = dict(bone_map)
    except (TypeError, ValueError):
        raise SolverError("the bone map must be a mapping of role -> bone name") from None
    missing = []
    for role in required:
        value = bone_map.get(role)
        if role == "spine":
            if isinstance(value, str):
                value = [value]
            if not value:
                missing.append(role)
        elif not value:
            missing.append(role)
    if missing:
        raise SolverError(
            f"the bone map has no bone for role{'s' if len(missing) > 1 else ''} {', '.join(missing)}: "
            f"assign {'them' if len(missing) > 1 else 'it'} in the rig's bone map")
    unknown = []
    for role, value in bone_map.items():
        if not value:
            continue
        for bone in ([value] if isinstance(value, str) else list(value)):
            if bone not in skeleton._index:
                unknown.append(f"{role} -> '{bone}'")
    if unknown:
        raise SolverError(f"the bone map names bones this armature does not have: {', '.join(unknown)}")
    if isinstance(bone_map.get("spine"), str):
        bone_map["spine"] = [bone_map["spine"]]
    return bone_map


# ---------------------------------------------------------------------------------------
# Fingers
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FingerChains:
    """The phalanges of one hand the glove curls.

    joints: joint indices, five fingers (thumb..pinky) x up to three phalanges, flattened;
    finger: for each joint, which glove value (0 thumb .. 4 pinky) drives it;
    axes: each joint's flexion axis in its own rest frame (a positive rotation curls);
    max_angles: each joint's flexion (rad) at a curl of 1.
    """

    side: str
    joints: tuple
    finger: tuple
    axes: tuple
    max_angles: tuple

    @property
    def index(self):
        """The joints as an index array (cached), for writing a pose's rows at once."""
        cached = self.__dict__.get("_index")
        if cached is None:
            cached = np.array(self.joints, dtype=np.int64)
            object.__setattr__(self, "_index", cached)
        return cached


def _finger_chains(skeleton, bone_map, side, flexion=None):
    """Flexion axes from the rig's rest pose, so the curl works whatever the bone rolls.

    The palm's side is found from the hand's own geometry: with `radial` the direction
    across the knuckles toward the index (pinky knuckle -> index knuckle) and `d` a
    finger's direction, the palm faces ``side_sign * d x radial`` (a left and a right hand
    are mirror images). A finger curls toward the palm: about ``d x palm``. The thumb curls
    toward the palm and across it, toward the little finger.
    """
    rest = skeleton.rest_matrices
    phalanges = {}
    for finger in FINGERS:
        names = [bone_map.get(f"{finger}_{k:02d}.{side}") for k in (1, 2, 3)]
        joints = [skeleton.index(n) for n in names if n]
        if joints:
            phalanges[finger] = joints
    if not phalanges:
        return None
    knuckles = {f: rest[j[0], :3, 3] for f, j in phalanges.items()}
    directions = {f: rest[j[0], :3, 1] for f, j in phalanges.items()}   # a bone's Y axis runs head -> tail
    long_fingers = [f for f in FINGERS[1:] if f in phalanges]
    hand_dir = None
    hand = bone_map.get(f"hand.{side}")
    if hand:
        hand_dir = rest[skeleton.index(hand), :3, 1]
    mean_dir = np.mean([directions[f] for f in long_fingers], axis=0) if long_fingers else hand_dir
    if mean_dir is None:
        mean_dir = directions[next(iter(phalanges))]
    mean_dir = mean_dir / np.linalg.norm(mean_dir)
    radial = None
    if len(long_fingers) >= 2:
        radial = knuckles[long_fingers[0]] - knuckles[long_fingers[-1]]
    elif long_fingers and "thumb" in phalanges:
        radial = knuckles["thumb"] - knuckles[long_fingers[0]]
    sign = 1.0 if side == "L" else -1.0
    palm = None
    if radial is not None:
        radial = radial - mean_dir * float(np.dot(radial, mean_dir))
        if np.linalg.norm(radial) > 1e-6:
            radial = radial / np.linalg.norm(radial)
            palm = sign * np.cross(mean_dir, radial)
    if palm is None:
        # no spread of knuckles to read: a T-posed hand is taken palm down
        down = np.array([0.0, 0.0, -1.0])
        palm = down - mean_dir * float(np.dot(down, mean_dir))
        if np.linalg.norm(palm) < 1e-6:
            palm = np.array([0.0, -1.0, 0.0])
        radial = sign * np.cross(palm / np.linalg.norm(palm), mean_dir)
    palm = palm / np.linalg.norm(palm)
    joints, finger_index, axes, angles = [], [], [], []
    for f_index, finger in enumerate(FINGERS):
        if finger not in phalanges:
            continue
        if finger == "thumb":
            toward = palm - _THUMB_ACROSS * radial
            limits = THUMB_FLEXION
        else:
            toward = palm
            limits = FINGER_FLEXION
        if flexion is not None and finger in flexion:
            limits = tuple(float(a) for a in flexion[finger])
        for k, j in enumerate(phalanges[finger]):
            d = rest[j, :3, 1]
            axis = np.cross(d, toward)
            if np.linalg.norm(axis) < 1e-6:
                axis = np.cross(d, palm)
            if np.linalg.norm(axis) < 1e-6:
                raise SolverError(f"cannot find the flexion axis of finger bone '{skeleton.names[j]}'")
            axis = axis / np.linalg.norm(axis)
            local = rest[j, :3, :3].T @ axis
            joints.append(j)
            finger_index.append(f_index)
            axes.append(tuple(float(c) for c in local))
            angles.append(float(limits[min(k, len(limits) - 1)]))
    return FingerChains(side, tuple(joints), tuple(finger_index), tuple(axes), tuple(angles))


def finger_curl_rotations(chains, curls):
    """Local rotations (n, 4) of a hand's phalanges for 5 curls (0 open .. 1 fist), or
    ((F, n, 4) for curls (F, 5)). Values are clamped to 0..1."""
    curls = np.clip(np.asarray(curls, dtype=float), 0.0, 1.0)
    half = 0.5 * curls[..., list(chains.finger)] * np.asarray(chains.max_angles)
    axes = np.asarray(chains.axes)
    return np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * axes), axis=-1)


def _curl_rows(chains, curls):
    """finger_curl_rotations for one frame on floats (the live path)."""
    rows = []
    for f, axis, limit in zip(chains.finger, chains.axes, chains.max_angles):
        c = curls[f]
        c = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
        h = 0.5 * c * limit
        s = math.sin(h)
        rows.append((math.cos(h), s * axis[0], s * axis[1], s * axis[2]))
    return rows


def _check_curls(channel, values):
    try:
        values = [float(v) for v in values]
    except (TypeError, ValueError):
        raise SolverError(f"glove '{channel}' must give 5 numbers (thumb..pinky)") from None
    if len(values) < 5:
        raise SolverError(f"glove '{channel}' gave {len(values)} values; it needs 5 (thumb..pinky)")
    return values[:5]


# ---------------------------------------------------------------------------------------
# The mapped pose
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MappedPose:
    """One mapped frame (or a batch: every array with a leading frame axis).

    rotations / translations: local pose channels of the whole skeleton (J, 4) / (J, 3).
    reached, clearance, swivel, wrist_targets, wrist_positions, elbow_positions: per arm
        side ('L', 'R'); see the module docstring.
    root_position / root_rotation: the root bone's armature-space transform.
    """

    rotations: np.ndarray
    translations: np.ndarray
    reached: dict
    clearance: dict
    swivel: dict
    wrist_targets: dict
    wrist_positions: dict
    elbow_positions: dict
    root_position: np.ndarray
    root_rotation: np.ndarray

    @property
    def is_batch(self):
        return self.rotations.ndim == 3

    def __len__(self):
        if not self.is_batch:
            raise TypeError("a single MappedPose has no length")
        return self.rotations.shape[0]

    def __getitem__(self, i):
        if not self.is_batch:
            raise TypeError("a single MappedPose cannot be indexed")
        pick = lambda d: {side: v[i] for side, v in d.items()}
        return MappedPose(self.rotations[i], self.translations[i],
                          {k: bool(v[i]) for k, v in self.reached.items()},
                          {k: float(v[i]) for k, v in self.clearance.items()},
                          {k: float(v[i]) for k, v in self.swivel.items()},
                          pick(self.wrist_targets), pick(self.wrist_positions), pick(self.elbow_positions),
                          self.root_position[i], self.root_rotation[i])


_NAN3 = np.full(3, np.nan)


def _align_to_previous(pose, previous):
    """Flip each bone's quaternion to the hemisphere of the previous frame's (in place)."""
    if previous is not None:
        flip = np.einsum("ij,ij->i", pose, previous) < 0.0
        if flip.any():
            pose[flip] *= -1.0
    return pose


def _continuous(poses, previous):
    """Batch version of `_align_to_previous`, frame after frame (in place)."""
    if previous is not None:
        _align_to_previous(poses[0], previous)
    return quat.make_continuous(poses, axis=0)


def _forward_fill(values, held, label):
    """Rows of NaN take the last valid row (or `held` before the first); returns
    (filled, seen) where seen[f] says whether any value exists up to frame f."""
    values = np.array(values, dtype=float)
    valid = np.all(np.isfinite(values.reshape(values.shape[0], -1)), axis=1)
    n = values.shape[0]
    index = np.where(valid, np.arange(n), -1)
    np.maximum.accumulate(index, out=index)
    seen = index >= 0
    filled = values[np.maximum(index, 0)]
    if held is not None:
        filled[~seen] = held
        seen[:] = True
    return filled, seen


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
        self.bone_map = check_bone_map(skeleton, bone_map)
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
        self.fingers = {}
        for side in SIDES:
            chains = _finger_chains(skeleton, self.bone_map, side, finger_flexion)
            if chains is not None:
                self.fingers[side] = chains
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
                targets[side] = wrists[side] = elbows[side] = _NAN3
        if fingers:
            for side, chains in self.fingers.items():
                values = fingers.get(GLOVE_CHANNELS[side])
                if values is not None:
                    self._held_curls[side] = _check_curls(GLOVE_CHANNELS[side], values)
        for side, curls in self._held_curls.items():
            chains = self.fingers.get(side)
            if chains is not None:
                pose[chains.index] = _curl_rows(chains, curls)
        self._previous = _align_to_previous(pose, self._previous)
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
                filled, seen[part] = _forward_fill(stacked[part], held_row, part)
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
        curls_held = dict(self._held_curls)
        for side, chains in self.fingers.items():
            channel = GLOVE_CHANNELS[side]
            values = None if not fingers_arrays else fingers_arrays.get(channel)
            held = curls_held.get(side)
            if values is None:
                if held is None:
                    continue
                curls = np.tile(np.asarray(held, float), (n, 1))
                seen_curls = np.ones(n, dtype=bool)
            else:
                values = np.asarray(values, dtype=float)
                if values.ndim != 2 or values.shape[0] != n or values.shape[1] < 5:
                    raise SolverError(f"glove '{channel}' arrays must be ({n}, 5) curls (thumb..pinky)")
                curls, seen_curls = _forward_fill(values[:, :5], None if held is None else np.asarray(held, float),
                                                  channel)
            rows = finger_curl_rotations(chains, curls)
            joints = list(chains.joints)
            pose[:, joints] = np.where(seen_curls[:, None, None], rows, pose[:, joints])
            if seen_curls[-1]:
                curls_held[side] = [float(c) for c in curls[-1]]
        pose = _continuous(pose, self._previous)
        # continue from here, as F calls of map() would
        for part, (positions, rotations) in samples.items():
            if seen[part][-1]:
                self._held[part] = (positions[-1].copy(), rotations[-1].copy())
        self._held_curls = curls_held
        self._previous = pose[-1].copy()
        return MappedPose(pose, translations, reached, clearance, swivel, targets, wrists, elbows,
                          m.root_position, m.root_rotation)


# ---------------------------------------------------------------------------------------
# The IMU vest (devices.md §3: q_seg = R_w · q_imu · M)
# ---------------------------------------------------------------------------------------


def _unit_quat(q, label):
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,) or not np.all(np.isfinite(q)):
        raise SolverError(f"the orientation of '{label}' must be a finite (w, x, y, z) quaternion")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-9):
        raise SolverError(f"the orientation of '{label}' is a zero quaternion")
    return q / n


def _mean_quat(q, label):
    q = _unit_quat(q, label)
    if q.ndim == 1:
        return q
    aligned = quat.hemisphere_align(q, q[0])
    return quat.normalize(aligned.mean(axis=0))


def _vec3(v, label):
    try:
        out = tuple(float(c) for c in np.asarray(v, dtype=float).reshape(3))
    except (TypeError, ValueError):
        raise SolverError(f"{label} must be 3 numbers, got {v!r}") from None
    if not all(math.isfinite(c) for c in out):
        raise SolverError(f"{label} is not finite: {out}")
    return out


def _vec4(v, label):
    try:
        out = tuple(float(c) for c in np.asarray(v, dtype=float).reshape(4))
    except (TypeError, ValueError):
        raise SolverError(f"{label} must be 4 numbers, got {v!r}") from None
    n = math.sqrt(sum(c * c for c in out))
    if not (math.isfinite(n) and n > 1e-9):
        raise SolverError(f"{label} is not a rotation: {out}")
    return tuple(c / n for c in out)


@dataclass(frozen=True)
class VestCalibration:
    """What a vest T-pose calibration measured; JSON-able via to_dict.

    bones: {part: rig bone} of every calibrated sensor. heading: R_w, the turn about up
        from the IMU world to the armature. mounting_offsets: {part: M}, so the segment's
        armature-space rotation is ``heading · q_imu · M``.
    position_part: 'head', 'spine' or None: the position tracker placing the root.
    scale: rig / performer size (the performer's segment lengths measured as one factor),
        applied to the position tracker's travel.
    tracker_reference: the position tracker at the T-pose (capture space).
    rig_reference: the rig point matched to it at the T-pose (armature space).
    rig_point_offset: that point in the tracked bone's frame (from the bone's head).
    """

    bones: dict
    heading: tuple
    mounting_offsets: dict
    position_part: str = None
    scale: float = 1.0
    tracker_reference: tuple = (0.0, 0.0, 0.0)
    rig_reference: tuple = (0.0, 0.0, 0.0)
    rig_point_offset: tuple = (0.0, 0.0, 0.0)
    version: int = 1

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        set_("bones", {str(k): str(v) for k, v in dict(self.bones).items()})
        set_("heading", _vec4(self.heading, "vest heading"))
        set_("mounting_offsets", {str(k): _vec4(v, f"mounting offset of '{k}'")
                                  for k, v in dict(self.mounting_offsets).items()})
        if self.position_part not in (None, "head", "spine"):
            raise SolverError(f"the vest's position tracker must be on 'head' or 'spine', not {self.position_part!r}")
        scale = float(self.scale)
        if not (math.isfinite(scale) and scale > 0.0):
            raise SolverError(f"the vest calibration's scale must be positive, got {self.scale}")
        set_("scale", scale)
        for name in ("tracker_reference", "rig_reference", "rig_point_offset"):
            set_(name, _vec3(getattr(self, name), f"vest calibration {name}"))

    def to_dict(self):
        return {"kind": "vest", "version": self.version, "bones": dict(self.bones),
                "heading": list(self.heading),
                "mounting_offsets": {k: list(v) for k, v in self.mounting_offsets.items()},
                "position_part": self.position_part, "scale": self.scale,
                "tracker_reference": list(self.tracker_reference), "rig_reference": list(self.rig_reference),
                "rig_point_offset": list(self.rig_point_offset)}

    @classmethod
    def from_dict(cls, data):
        if not isinstance(data, dict):
            raise SolverError("a vest calibration must be a JSON object")
        missing = [k for k in ("bones", "heading", "mounting_offsets") if k not in data]
        if missing:
            raise SolverError(f"vest calibration is missing {', '.join(missing)}")
        kwargs = {k: data[k] for k in ("bones", "heading", "mounting_offsets", "position_part", "scale",
                                       "tracker_reference", "rig_reference", "rig_point_offset", "version")
                  if k in data}
        return cls(**kwargs)


class VestMapper:
    """The IMU vest mapping of one rig; see the module docstring.

    Sensors drive segments by forward kinematics on the rig: the spine sensor the root
    (its heading only, by default: a tilt of the back bends the spine through the head
    instead of tipping the untracked legs), the head sensor the spine bend and the head
    (`distribute_spine`), each arm sensor its bone's world rotation exactly. The heading
    R_w comes from the spine sensor at the T-pose: its `spine_sensor_forward` axis (in the
    sensor's frame; the MDV1 heading reset uses +X) is taken to point where the rig faces.
    """

    def __init__(self, skeleton, bone_map, calibration=None, *, position_part=None, include_neck=True,
                 spine_share=1.0, heading_only=True, up=(0.0, 0.0, 1.0), body_forward=(0.0, -1.0, 0.0),
                 spine_sensor_forward=(1.0, 0.0, 0.0), position_offset=None, rig_tpose=None,
                 finger_flexion=None):
        required = ("root", "spine", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ("upper_arm", "forearm"))
        self.skeleton = skeleton
        self.bone_map = check_bone_map(skeleton, bone_map, required)
        self.root = skeleton.index(self.bone_map["root"])
        if skeleton.parents[self.root] >= 0:
            raise SolverError(f"the root role's bone '{self.bone_map['root']}' has a parent; the vest mapping "
                              f"needs the armature's top bone (the hips) as root")
        if position_part not in (None, "head", "spine"):
            raise SolverError(f"the vest's position tracker must be on 'head' or 'spine', not {position_part!r}")
        self.position_part = position_part
        self.bones = {"spine": self.bone_map["root"], "head": self.bone_map["head"]}
        for part in VEST_PARTS[2:]:
            if self.bone_map.get(part):
                self.bones[part] = self.bone_map[part]
        self.joints = {part: skeleton.index(b) for part, b in self.bones.items()}
        for part in ("forearm.L", "forearm.R", "hand.L", "hand.R"):
            if part in self.joints:
                parent_part = {"forearm": "upper_arm", "hand": "forearm"}[part.split(".")[0]] + part[-2:]
                if parent_part in self.joints and skeleton.parents[self.joints[part]] != self.joints[parent_part]:
                    raise SolverError(f"'{self.bones[part]}' ({part}) is not a child of "
                                      f"'{self.bones[parent_part]}' ({parent_part})")
        self.spine = SpineChain.from_bone_map(skeleton, self.bone_map, include_neck=include_neck, share=spine_share)
        self.fingers = {}
        for side in SIDES:
            chains = _finger_chains(skeleton, self.bone_map, side, finger_flexion)
            if chains is not None:
                self.fingers[side] = chains
        self.heading_only = bool(heading_only)
        up = np.asarray(_vec3(up, "up"))
        self.up = up / np.linalg.norm(up)
        self.body_forward = np.asarray(_vec3(body_forward, "body_forward"))
        self.spine_sensor_forward = np.asarray(_vec3(spine_sensor_forward, "spine_sensor_forward"))
        self.position_offset = None if position_offset is None else np.asarray(
            _vec3(position_offset, "position_offset"))
        self.rig_tpose = skeleton.rest_pose() if rig_tpose is None else np.array(rig_tpose, dtype=float)
        if self.rig_tpose.shape != (skeleton.n_joints, 4):
            raise SolverError(f"rig_tpose must be local rotations of shape ({skeleton.n_joints}, 4)")
        # the arm bones in FK order: each one's rotation is set from its sensor
        self._arm_parts = [p for p in ("upper_arm.L", "forearm.L", "hand.L", "upper_arm.R", "forearm.R", "hand.R")
                           if p in self.joints]
        self._base = skeleton.rest_pose()
        # the arms' ancestors (spine, clavicles), for the world frames the sensors are read in
        ancestors = set()
        for part in self._arm_parts:
            ancestors.update(int(k) for k in skeleton.chain(self.joints[part]))
        self._fk_joints = np.array(sorted(ancestors), dtype=np.int64)
        self._wrist_joint, self._elbow_joint = {}, {}
        for side in SIDES:
            fore = self.joints.get(f"forearm.{side}")
            if fore is None:
                continue
            hands = [int(k) for k in np.flatnonzero(skeleton.parents == fore)]
            hand = self.joints.get(f"hand.{side}", hands[0] if hands else None)
            self._elbow_joint[side] = fore
            if hand is not None:
                self._wrist_joint[side] = hand
        # float tuples for the one-frame path (numpy's per-call overhead would dominate)
        positioned = set()
        for j in list(self._wrist_joint.values()) + list(self._elbow_joint.values()) + \
                [self.joints["head"], self.root]:
            positioned.update(int(k) for k in skeleton.chain(j))
        tup = lambda v: tuple(float(c) for c in v)
        self._fast = {
            "rotation_joints": tuple(int(j) for j in self._fk_joints),
            "position_joints": tuple(sorted(positioned)),
            "parents": tuple(int(p) for p in skeleton.parents),
            "rest_t": tuple(tup(t) for t in skeleton.rest_translations),
            "rest_r": tuple(tup(r) for r in skeleton.rest_rotations),
            "arm": tuple((part, self.joints[part]) for part in self._arm_parts),
        }
        self._calibration = None
        if calibration is not None:
            self.calibration = calibration
        self.reset()

    @property
    def calibration(self):
        return self._calibration

    @calibration.setter
    def calibration(self, value):
        if isinstance(value, dict):
            value = VestCalibration.from_dict(value)
        if not isinstance(value, VestCalibration):
            raise SolverError("a VestMapper calibration must be a VestCalibration (or its to_dict())")
        for part, bone in value.bones.items():
            if self.bones.get(part) != bone:
                raise SolverError(f"the vest calibration drives '{bone}' from '{part}', this rig maps "
                                  f"'{self.bones.get(part)}': calibrate again for this rig")
        self._calibration = value

    def reset(self):
        self._held = {}
        self._held_position = None
        self._held_curls = {}
        self._previous = None

    def calibrate(self, orientations, position=None):
        """Heading, mounting offsets and scale from the vest's T-pose (module docstring)."""
        missing = [p for p in VEST_REQUIRED_PARTS if p not in orientations]
        if missing:
            raise SolverError(f"the vest T-pose has no orientation for {', '.join(missing)}")
        q0 = {p: _mean_quat(orientations[p], p) for p in self.joints if p in orientations}
        sk = self.skeleton
        rig_pos, rig_rot = sk.fk(self.rig_tpose)
        forward_now = quat.rotate(q0["spine"], self.spine_sensor_forward)
        try:
            heading = yaw_between(forward_now, self.body_forward, self.up)
        except SolverError:
            raise SolverError("the spine sensor's forward axis points straight up or down at the T-pose: "
                              "check spine_sensor_forward for how the sensor is worn") from None
        offsets = {}
        for part, q in q0.items():
            offsets[part] = tuple(quat.multiply(quat.conjugate(quat.multiply(heading, q)), rig_rot[self.joints[part]]))
        kwargs = {}
        if self.position_part is not None:
            if position is None:
                raise SolverError(f"the vest maps a '{self.position_part}' position tracker: give its "
                                  f"T-pose position")
            p = np.asarray(position, dtype=float)
            if p.ndim == 2:
                p = p.mean(axis=0)
            p = np.asarray(_vec3(p, "the position tracker's T-pose position"))
            joint = self.joints[self.position_part]
            if self.position_offset is not None:
                offset = self.position_offset
            elif self.position_part == "head":
                # a hat or glasses: taken at the top of the head, along the head bone (its Y);
                # a Skeleton has no bone tails, so the head's length is estimated
                offset = np.array([0.0, 0.135 * float(np.dot(rig_pos[joint], self.up)), 0.0])
            else:
                offset = np.zeros(3)
            rig_point = rig_pos[joint] + quat.rotate(rig_rot[joint], offset)
            tracker_height = float(np.dot(p, self.up))
            rig_height = float(np.dot(rig_point, self.up))
            if tracker_height < 0.1 or rig_height < 0.1:
                raise SolverError("the position tracker is below the floor at the T-pose: check the "
                                  "capture space's up axis and origin")
            # the performer's size as one factor: the tracked point's height, rig over performer
            scale = rig_height / tracker_height
            kwargs = dict(position_part=self.position_part, scale=scale, tracker_reference=p,
                          rig_reference=rig_point, rig_point_offset=offset)
        self._calibration = VestCalibration(bones={p: self.bones[p] for p in q0}, heading=heading,
                                            mounting_offsets=offsets, **kwargs)
        self.reset()
        return self._calibration

    def _segments(self, orientations):
        """Armature-space segment rotations {part: (..., 4)} from sensor orientations."""
        cal = self._calibration
        heading = np.asarray(cal.heading)
        return {part: quat.multiply(quat.multiply(heading, q), np.asarray(cal.mounting_offsets[part]))
                for part, q in orientations.items() if part in cal.mounting_offsets}

    def _pose(self, segments, positions, n):
        """Whole poses (n, J, 4) / (n, J, 3) from segment rotations (n, 4) and the tracker."""
        sk = self.skeleton
        cal = self._calibration
        pose = np.tile(self._base, (n, 1, 1))
        translations = np.zeros((n, sk.n_joints, 3))
        rest_r = sk.rest_rotations
        root_rest_pos, root_rest_rot = sk.rest_translations[self.root], rest_r[self.root]
        spine_rot = segments["spine"]
        if self.heading_only:
            turn = heading_of(quat.multiply(spine_rot, quat.conjugate(root_rest_rot)), self.up)
            root_rot = quat.multiply(turn, root_rest_rot)
        else:
            root_rot = spine_rot
        pose[:, self.root] = quat.multiply(quat.conjugate(root_rest_rot), root_rot)
        pose = distribute_spine(self.spine, pose, segments["head"])
        # arm bones, parents first: local = (parent world · rest)⁻¹ · segment world; a bone
        # without a sensor (a hand) keeps its rest local rotation and follows its parent
        _, world = sk.fk(pose, joints=self._fk_joints)
        for part in self._arm_parts:
            j = self.joints[part]
            frame = quat.multiply(world[:, int(sk.parents[j])], rest_r[j])
            if part in segments:
                pose[:, j] = quat.multiply(quat.conjugate(frame), segments[part])
            world[:, j] = quat.multiply(frame, quat.normalize(pose[:, j]))
        root_position = np.broadcast_to(root_rest_pos, (n, 3)).copy()
        if cal.position_part is not None and positions is not None:
            joint = self.joints[cal.position_part]
            target = np.asarray(cal.rig_reference) + cal.scale * (positions - np.asarray(cal.tracker_reference))
            pos, rot = sk.fk(pose, joints=sk.chain(joint))
            point = pos[:, joint] + quat.rotate(rot[:, joint], np.asarray(cal.rig_point_offset))
            root_position = root_rest_pos + (target - point)
        translations[:, self.root] = quat.rotate(quat.conjugate(root_rest_rot), root_position - root_rest_pos)
        return pose, translations, root_position, root_rot

    def _fill_result(self, pose, translations, root_position, root_rotation):
        sk = self.skeleton
        pos, _ = sk.fk(pose, translations)
        reached, clearance, swivel, targets, wrists, elbows = {}, {}, {}, {}, {}, {}
        n = pose.shape[0]
        for side in SIDES:
            fore = self.joints.get(f"forearm.{side}")
            hand = [k for k in np.flatnonzero(sk.parents == fore)] if fore is not None else []
            hand_j = self.joints.get(f"hand.{side}", hand[0] if hand else None)
            reached[side] = np.ones(n, dtype=bool)
            clearance[side] = np.full(n, np.nan)
            swivel[side] = np.full(n, np.nan)
            wrists[side] = pos[:, hand_j] if hand_j is not None else np.full((n, 3), np.nan)
            targets[side] = wrists[side]
            elbows[side] = pos[:, fore] if fore is not None else np.full((n, 3), np.nan)
        return MappedPose(pose, translations, reached, clearance, swivel, targets, wrists, elbows,
                          root_position, root_rotation)

    def map(self, orientations, position=None, fingers=None):
        """Map one vest frame (held values for missing sensors); see the module docstring.

        The same math as `map_batch` on Python floats (about 0.2 ms)."""
        cal = self._calibration
        if cal is None:
            raise SolverError("the vest mapper is not calibrated: run a T-pose calibration first")
        mul, conj, norm, rot = quat.multiply_tuple, quat.conjugate_tuple, quat.normalize_tuple, quat.rotate_tuple
        held = self._held
        for part in cal.mounting_offsets:
            q = orientations.get(part)
            if q is None:
                continue
            q = _unit_quat(q, part)
            if q.shape != (4,):
                raise SolverError(f"the orientation of '{part}' must be one (w, x, y, z) quaternion")
            held[part] = q
        for part in ("spine", "head"):
            if part not in held:
                raise SolverError(f"no orientation of the vest's '{part}' sensor yet")
        if position is not None:
            p = np.asarray(position, dtype=float)
            if p.shape != (3,):
                raise SolverError("the position tracker's position must be 3 numbers")
            if np.all(np.isfinite(p)):
                self._held_position = p
        fast = self._fast
        parents, rest_t, rest_r = fast["parents"], fast["rest_t"], fast["rest_r"]
        heading = cal.heading
        segments = {part: norm(mul(mul(heading, tuple(held[part].tolist())), offset))
                    for part, offset in cal.mounting_offsets.items() if part in held}
        sk = self.skeleton
        root_rest_r = rest_r[self.root]
        root_rot = segments["spine"]
        if self.heading_only:
            root_rot = mul(quat.twist_tuple(mul(root_rot, conj(root_rest_r)), tuple(self.up.tolist())), root_rest_r)
        pose = self._base.copy()
        pose[self.root] = norm(mul(conj(root_rest_r), root_rot))
        pose = distribute_spine(self.spine, pose, np.array(segments["head"]))
        local = pose.tolist()
        world = {}
        for j in fast["rotation_joints"]:
            q = mul(rest_r[j], local[j])
            world[j] = q if parents[j] < 0 else mul(world[parents[j]], q)
        for part, j in fast["arm"]:
            frame = mul(world[parents[j]], rest_r[j])
            if part in segments:
                local[j] = norm(mul(conj(frame), segments[part]))
            world[j] = mul(frame, local[j])
        # positions with the root at its rest place; the root's travel shifts them all
        positions, rotations = {}, {}
        for j in fast["position_joints"]:
            q = mul(rest_r[j], local[j])
            p = parents[j]
            if p < 0:
                positions[j], rotations[j] = rest_t[j], q
            else:
                o = rot(rotations[p], rest_t[j])
                pp = positions[p]
                positions[j] = (pp[0] + o[0], pp[1] + o[1], pp[2] + o[2])
                rotations[j] = mul(rotations[p], q)
        shift = (0.0, 0.0, 0.0)
        if cal.position_part is not None and self._held_position is not None:
            j = self.joints[cal.position_part]
            o = rot(rotations[j], cal.rig_point_offset)
            point = [positions[j][i] + o[i] for i in range(3)]
            tracked = self._held_position.tolist()
            target = [cal.rig_reference[i] + cal.scale * (tracked[i] - cal.tracker_reference[i]) for i in range(3)]
            shift = tuple(target[i] - point[i] for i in range(3))
        pose = np.array(local)
        translations = np.zeros((sk.n_joints, 3))
        translations[self.root] = rot(conj(root_rest_r), shift)
        if fingers:
            for side in self.fingers:
                values = fingers.get(GLOVE_CHANNELS[side])
                if values is not None:
                    self._held_curls[side] = _check_curls(GLOVE_CHANNELS[side], values)
        for side, curls in self._held_curls.items():
            pose[self.fingers[side].index] = _curl_rows(self.fingers[side], curls)
        self._previous = _align_to_previous(pose, self._previous)
        at = lambda j: np.array([positions[j][i] + shift[i] for i in range(3)])
        wrists = {s: (at(self._wrist_joint[s]) if s in self._wrist_joint else _NAN3) for s in SIDES}
        elbows = {s: (at(self._elbow_joint[s]) if s in self._elbow_joint else _NAN3) for s in SIDES}
        root_position = np.array([rest_t[self.root][i] + shift[i] for i in range(3)])
        return MappedPose(pose, translations, {s: True for s in SIDES}, {s: math.nan for s in SIDES},
                          {s: math.nan for s in SIDES}, dict(wrists), wrists, elbows, root_position,
                          np.array(root_rot))

    def map_batch(self, orientations_arrays, positions=None, fingers_arrays=None):
        """Map F vest frames; NaN rows are missing samples (held)."""
        if self._calibration is None:
            raise SolverError("the vest mapper is not calibrated: run a T-pose calibration first")
        n = None
        filled = {}
        for part in self._calibration.mounting_offsets:
            values = orientations_arrays.get(part)
            held = self._held.get(part)
            if values is None:
                if held is None:
                    continue
                filled[part] = None
                continue
            values = np.asarray(values, dtype=float)
            if values.ndim != 2 or values.shape[1] != 4 or (n is not None and values.shape[0] != n):
                raise SolverError(f"the orientations of '{part}' must be (frames, 4) like the others")
            n = values.shape[0]
            f, seen = _forward_fill(values, held, part)
            if not seen.all():
                raise SolverError(f"no orientation of the '{part}' sensor yet")
            filled[part] = _unit_quat(f, part)
        if n is None:
            raise SolverError("map_batch needs the vest sensors' orientations")
        for part, value in list(filled.items()):
            if value is None:
                filled[part] = np.tile(self._held[part], (n, 1))
        for part in ("spine", "head"):
            if part not in filled:
                raise SolverError(f"no orientation of the vest's '{part}' sensor yet")
        pos = None
        if self._calibration.position_part is not None:
            if positions is not None:
                positions = np.asarray(positions, dtype=float)
                if positions.shape != (n, 3):
                    raise SolverError(f"the position tracker's positions must be ({n}, 3)")
                pos, seen = _forward_fill(positions, self._held_position, "position")
                if not seen.all():
                    pos = None if not seen.any() else pos
                    if pos is not None:
                        pos[~seen] = pos[seen][0]
            elif self._held_position is not None:
                pos = np.tile(self._held_position, (n, 1))
        segments = self._segments(filled)
        pose, translations, root_position, root_rotation = self._pose(segments, pos, n)
        curls_held = dict(self._held_curls)
        for side, chains in self.fingers.items():
            channel = GLOVE_CHANNELS[side]
            values = None if not fingers_arrays else fingers_arrays.get(channel)
            held = curls_held.get(side)
            if values is None:
                if held is None:
                    continue
                curls, seen_curls = np.tile(np.asarray(held, float), (n, 1)), np.ones(n, dtype=bool)
            else:
                values = np.asarray(values, dtype=float)
                if values.ndim != 2 or values.shape[0] != n or values.shape[1] < 5:
                    raise SolverError(f"glove '{channel}' arrays must be ({n}, 5) curls (thumb..pinky)")
                curls, seen_curls = _forward_fill(values[:, :5], None if held is None else np.asarray(held, float),
                                                  channel)
            joints = list(chains.joints)
            pose[:, joints] = np.where(seen_curls[:, None, None], finger_curl_rotations(chains, curls),
                                       pose[:, joints])
            if seen_curls[-1]:
                curls_held[side] = [float(c) for c in curls[-1]]
        pose = _continuous(pose, self._previous)
        for part, q in filled.items():
            self._held[part] = q[-1].copy()
        if pos is not None:
            self._held_position = pos[-1].copy()
        self._held_curls = curls_held
        self._previous = pose[-1].copy()
        return self._fill_result(pose, translations, root_position, root_rotation)
