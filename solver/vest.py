"""The IMU vest's live mapping (devices.md §3: q_seg = R_w · q_imu · M): segment
orientations in, a whole-skeleton pose out, one frame at a time or a whole take at once.

`VestMapper` is the vest twin of `mapping.TrackerMapper` (the public API of both is in
`mapping`'s module docstring): each segment takes its sensor's orientation through a
mounting offset and a heading found at the T-pose, forward kinematics on the rig's own
segment lengths places the hands, and an optional head or spine position tracker places
the root. Legs stay in their rest pose. `VestCalibration` is what its T-pose measured,
JSON-able; its stored dict says ``"kind": "vest"`` (`body.VEST_SUIT`; the key keeps that
name because calibrations stored on armatures and in performer files carry it).
Pure numpy; never bpy.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import quat
from .body import ARM_CHAIN, SIDES, VEST_PARTS, VEST_REQUIRED_PARTS, VEST_SUIT
from .calibration import heading as heading_of
from .calibration import yaw_between
from .errors import SolverError
from .fingers import curl_fingers, curl_fingers_batch, hand_finger_chains
from .legs import FootState, legs_from_bone_map, plant_feet, plant_feet_single, solve_legs, solve_legs_single
from .mapped_pose import (
    MappedPose, NAN3, align_to_previous, calibration_mismatch, check_bone_map, continuous, forward_fill,
)
from .spine import SpineChain, distribute_spine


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
        return {"kind": VEST_SUIT, "version": self.version, "bones": dict(self.bones),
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
                 finger_flexion=None, plant_feet=True):
        required = ("root", "spine", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ARM_CHAIN[:2])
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
        self.fingers = hand_finger_chains(skeleton, self.bone_map, finger_flexion)
        # both legs planted while the position tracker moves the root (`legs`)
        self.legs = legs_from_bone_map(skeleton, self.bone_map, body_forward=body_forward, up=up) if plant_feet else {}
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
        problem = calibration_mismatch(value.bones, self.bones, value.bones)
        if problem:
            raise SolverError(problem)
        self._calibration = value

    def reset(self):
        self._held = {}
        self._held_position = None
        self._held_curls = {}
        self._feet = FootState()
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
        curl_fingers(pose, self.fingers, self._held_curls, fingers)
        if self.legs:
            root_now = tuple(rest_t[self.root][i] + shift[i] for i in range(3))
            ankles, feet = plant_feet_single(self.legs, self._feet, root_now, root_rot, root_rest_r)
            solve_legs_single(self.legs, pose, translations, ankles, feet)
        self._previous = align_to_previous(pose, self._previous)
        at = lambda j: np.array([positions[j][i] + shift[i] for i in range(3)])
        wrists = {s: (at(self._wrist_joint[s]) if s in self._wrist_joint else NAN3) for s in SIDES}
        elbows = {s: (at(self._elbow_joint[s]) if s in self._elbow_joint else NAN3) for s in SIDES}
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
            f, seen = forward_fill(values, held, part)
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
                pos, seen = forward_fill(positions, self._held_position, "position")
                if not seen.all():
                    pos = None if not seen.any() else pos
                    if pos is not None:
                        pos[~seen] = pos[seen][0]
            elif self._held_position is not None:
                pos = np.tile(self._held_position, (n, 1))
        segments = self._segments(filled)
        pose, translations, root_position, root_rotation = self._pose(segments, pos, n)
        curls_held = curl_fingers_batch(pose, self.fingers, self._held_curls, fingers_arrays, n)
        if self.legs:
            ankles, feet = plant_feet(self.legs, self._feet, root_position, root_rotation,
                                      self.skeleton.rest_rotations[self.root])
            solve_legs(self.legs, pose, translations, ankles, feet)
        pose = continuous(pose, self._previous)
        for part, q in filled.items():
            self._held[part] = q[-1].copy()
        if pos is not None:
            self._held_position = pos[-1].copy()
        self._held_curls = curls_held
        self._previous = pose[-1].copy()
        return self._fill_result(pose, translations, root_position, root_rotation)
