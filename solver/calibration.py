"""T-pose calibration and the tracker-to-rig mapping of the paper's §3 (eq. 1, spine, root).

A performer wearing trackers on the spine, head and both hands stands in a T-pose; the rig
stands in its T-pose too. `calibrate` measures, once:

* the eq. 1 scale factors ``s_i = |e_i^v - p^v| / |e_i - p|`` for both hands and the head,
  where ``p`` is the point on the performer's spine at shoulder height and ``p^v`` the same
  point on the rig. Both are taken as the midpoint of the two hands in the T-pose: it lies
  on the body's mid line at shoulder height on the performer and on the rig alike, whereas
  a spine tracker worn on the back sits centimetres behind the spine;
* the mounting offsets, one per tracker: ``rig_bone_rotation = tracker_rotation · offset``;
* an alignment (a turn about the up axis and a floor translation) that puts the
  performer's capture space onto the rig, so they face the same way at calibration;
* the root: the rig root bone follows the spine tracker's body point (the point below
  ``p`` on the spine, carried by the tracker) scaled by the shoulder-height ratio, and its
  heading (by default only the turn about up: a pelvis tilt bends the spine instead of
  tipping the untracked legs).

Each frame, `map_frame` turns the tracker samples into rig targets: the root's armature-space
position and rotation, every tracked bone's rotation, and the scaled positions of the hands
(the wrists, for the arm IK) and head: the tracked part is expressed relative to ``p`` in
the root frame, multiplied by ``s_i`` and put back relative to ``p^v`` in the rig's root
frame. `spine.distribute_spine` then bends the spine between the root and the tracked head
(Monheit & Badler) so the head bone's world orientation equals the tracked one exactly.

Everything is in armature space (metres, Z up by default, quaternions w-first); the floor is
the plane through the origin perpendicular to `up`. `Calibration` is a frozen record with
`to_dict` / `from_dict` (JSON-able) to be stored on the armature and in performer files.
Functions broadcast over leading axes where they take arrays, so a whole take maps at once;
one frame at a time they run on Python floats (tens of µs, for the live mapping).

Public API
----------
``calibrate(skeleton, bones, tpose, rig_rotations=None, rig_translations=None,
tracker_point_offsets=None, rig_point_offsets=None, up=(0, 0, 1), heading_only=True)
-> Calibration``; ``bones = tracked_bones(bone_map)`` ({'spine': root bone, 'head', 'hand.L',
'hand.R'}), ``tpose = {part: (position, rotation)}`` (e.g. ``average_pose`` of a burst).
``map_frame(calibration, samples) -> MappedFrame`` (root_position, root_rotation,
rotations {part: bone world rotation}, positions {part: bone head target}, shoulder_point).
(`SpineChain` and `distribute_spine` are in `spine`.) Pieces: ``scale_factor``,
``shoulder_point``, ``mounting_offset``, ``apply_mounting_offset``, ``heading``,
``yaw_between``, ``average_pose``, ``arms_to_tpose(skeleton, bone_map, up=(0, 0, 1))`` (an
A-pose rig's T-pose as local rotations, the ``rig_rotations`` of `calibrate`),
``local_channels(skeleton, joint, world_position, world_rotation, parent_position,
parent_rotation) -> (location, rotation_quaternion)``.

A live frame is: ``m = map_frame(cal, samples)``; ``translations[root], pose[root] =
local_channels(skeleton, root, m.root_position, m.root_rotation)``; ``pose =
spine.distribute_spine(chain, pose, m.rotations['head'])``; then each arm ``solve_arm(arm,
pose, m.positions['hand.L'], m.rotations['hand.L'], translations).write(pose)``.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .body import SIDES, TRACKED_PARTS
from .errors import SolverError
from .skeleton import Skeleton

CALIBRATION_VERSION = 1

SCALED_PARTS = ("hand.L", "hand.R", "head")

# The shoulders are not tracked: each frame p is estimated twice, by the T-pose's p turned
# with the trunk's lean about the body point (the pelvis -> head tracker line), and by the
# T-pose's p carried rigidly by the head tracker; the first errs when the head nods, the
# second when the neck bends, and their mean is taken (on the PN gestures it halves the
# p99 of the centre's error against the recording's own shoulders).
HEAD_CARRIED_SHARE = 0.5



# ---------------------------------------------------------------------------------------
# Small pieces
# ---------------------------------------------------------------------------------------


def shoulder_point(hand_left, hand_right):
    """The spine point at shoulder height in a T-pose: the midpoint of the two hands."""
    return 0.5 * (np.asarray(hand_left, dtype=float) + np.asarray(hand_right, dtype=float))


def scale_factor(rig_point, rig_center, performer_point, performer_center, part="part"):
    """Eq. 1: ``|e^v - p^v| / |e - p|`` for one tracked part."""
    rig_d = float(np.linalg.norm(np.asarray(rig_point, float) - np.asarray(rig_center, float)))
    perf_d = float(np.linalg.norm(np.asarray(performer_point, float) - np.asarray(performer_center, float)))
    if not (math.isfinite(rig_d) and math.isfinite(perf_d)):
        raise SolverError(f"calibration of '{part}': positions are not finite")
    if perf_d < 1e-3:
        raise SolverError(
            f"calibration of '{part}': the tracker is {perf_d * 1000:.1f} mm from the shoulder "
            f"point; is the performer standing in a T-pose with every tracker seen?")
    if rig_d < 1e-3:
        raise SolverError(f"calibration of '{part}': the rig's point coincides with its shoulder point")
    return rig_d / perf_d


def mounting_offset(tracker_rotation, bone_rotation):
    """The offset with ``bone_rotation = tracker_rotation · offset`` (both world, same instant)."""
    return quat.normalize(quat.multiply(quat.conjugate(quat.normalize(tracker_rotation)), quat.normalize(bone_rotation)))


def apply_mounting_offset(tracker_rotation, offset):
    """The bone rotation a tracker rotation implies: ``tracker_rotation · offset``."""
    return quat.normalize(quat.multiply(quat.normalize(tracker_rotation), offset))


def heading(rotation, up=(0.0, 0.0, 1.0)):
    """The turn about `up` contained in `rotation` (its twist about up), broadcasting."""
    q = quat.normalize(rotation)
    up = np.asarray(up, dtype=float)
    along = q[..., 1:] @ up
    twist = np.concatenate((q[..., :1], along[..., None] * up), axis=-1)
    n = np.linalg.norm(twist, axis=-1, keepdims=True)
    # A rotation of 180 degrees about a horizontal axis has no defined heading: keep none.
    return np.where(n > 1e-9, twist / np.where(n > 1e-9, n, 1.0), quat.IDENTITY)


def yaw_between(a, b, up=(0.0, 0.0, 1.0)):
    """The turn about `up` that takes the horizontal part of direction a onto that of b."""
    up = np.asarray(up, dtype=float)
    a = np.asarray(a, dtype=float) - up * np.dot(a, up)
    b = np.asarray(b, dtype=float) - up * np.dot(b, up)
    if np.linalg.norm(a) < 1e-9 or np.linalg.norm(b) < 1e-9:
        raise SolverError("cannot find a heading from a vertical direction")
    angle = math.atan2(float(np.dot(np.cross(a, b), up)), float(np.dot(a, b)))
    return quat.from_axis_angle(up, angle)


def average_pose(positions, rotations):
    """Mean position and rotation of a burst of samples (N, 3) / (N, 4), e.g. 1 s of T-pose."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    rotations = quat.normalize(np.asarray(rotations, dtype=float).reshape(-1, 4))
    if len(positions) == 0 or len(rotations) == 0:
        raise SolverError("no samples to average")
    aligned = quat.hemisphere_align(rotations, rotations[0])
    return positions.mean(axis=0), quat.normalize(aligned.mean(axis=0))


def arms_to_tpose(skeleton, bone_map, up=(0.0, 0.0, 1.0)):
    """Local rotations (J, 4) that lift a rig's arms from their rest pose to a T-pose.

    For an A-posed rig (arms lowered at rest): each upper arm swings, about the horizontal
    axis across its own vertical plane, until its shoulder -> wrist line is horizontal,
    keeping its direction round the body; the forearm and hand follow unbent. A side
    without upper arm or hand roles, or whose arm points straight up or down, stays at rest.
    The result is the rig's T-pose for `calibrate` (``rig_rotations``).
    """
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up)
    pose = skeleton.rest_pose()
    positions, rotations = skeleton.fk(pose)
    for side in SIDES:
        upper, hand = bone_map.get(f"upper_arm.{side}"), bone_map.get(f"hand.{side}")
        if not upper or not hand:
            continue
        j, h = skeleton.index(upper), skeleton.index(hand)
        arm = positions[h] - positions[j]
        level = arm - np.dot(arm, up) * up
        if np.linalg.norm(level) < 1e-6:
            continue
        level *= np.linalg.norm(arm) / np.linalg.norm(level)
        swing = quat.between_vectors(arm, level)
        # a pose channel lives in the bone's rest frame: conjugate the world swing into it
        pose[j] = quat.normalize(quat.multiply(quat.multiply(quat.conjugate(rotations[j]), swing), rotations[j]))
    return pose


def local_channels(skeleton, joint, world_position, world_rotation, parent_position=None,
                   parent_rotation=None):
    """Blender `location` and `rotation_quaternion` that put `joint` at a world transform.

    The inverse of the skeleton's pose convention: for a root joint the parent is the
    armature; otherwise pass the parent's current armature-space position and rotation.
    """
    j = skeleton.index(joint)
    rest_t = skeleton.rest_translations[j]
    rest_r = skeleton.rest_rotations[j]
    world_position = np.asarray(world_position, dtype=float)
    world_rotation = np.asarray(world_rotation, dtype=float)
    has_parent = skeleton.parents[j] >= 0
    if has_parent and (parent_position is None or parent_rotation is None):
        raise SolverError(f"'{skeleton.names[j]}' has a parent: give its current position and rotation")
    if world_position.shape == (3,) and world_rotation.shape == (4,) and not has_parent:
        # one root transform per live frame: float math, numpy would cost ten times more
        location, rotation = root_channels_floats(quat.conjugate_tuple(rest_r.tolist()), rest_t.tolist(),
                                                  world_position.tolist(), world_rotation.tolist())
        return np.array(location), np.array(rotation)
    world_rotation = quat.normalize(world_rotation)
    if has_parent:
        inv_parent = quat.conjugate(quat.normalize(parent_rotation))
        world_position = quat.rotate(inv_parent, world_position - np.asarray(parent_position, dtype=float))
        world_rotation = quat.multiply(inv_parent, world_rotation)
    inv_rest = quat.conjugate(rest_r)
    location = quat.rotate(inv_rest, world_position - rest_t)
    rotation = quat.normalize(quat.multiply(inv_rest, world_rotation))
    return location, rotation


def root_channels_floats(inverse_rest_rotation, rest_translation, world_position, world_rotation):
    """`local_channels` of a root joint on float tuples: (location, rotation_quaternion) from
    its armature-space position and rotation, given its rest offset and inverse rest rotation."""
    t, p = rest_translation, world_position
    location = quat.rotate_tuple(inverse_rest_rotation, (p[0] - t[0], p[1] - t[1], p[2] - t[2]))
    rotation = quat.normalize_tuple(quat.multiply_tuple(inverse_rest_rotation, quat.normalize_tuple(world_rotation)))
    return location, rotation


def tracked_bones(bone_map):
    """{part: bone} for the paper's four trackers from a DemoBlend bone map (role -> bone)."""
    roles = {"spine": "root", "head": "head", "hand.L": "hand.L", "hand.R": "hand.R"}
    try:
        return {part: bone_map[role] for part, role in roles.items()}
    except KeyError as missing:
        raise SolverError(f"the bone map has no bone for role {missing.args[0]}") from None


# ---------------------------------------------------------------------------------------
# The calibration record
# ---------------------------------------------------------------------------------------


def _vec(v, n, label):
    try:
        out = tuple(float(c) for c in np.asarray(v, dtype=float).reshape(n))
    except (TypeError, ValueError):
        raise SolverError(f"calibration field {label} must be {n} numbers, got {v!r}") from None
    if not all(math.isfinite(c) for c in out):
        raise SolverError(f"calibration field {label} is not finite: {out}")
    return out


@dataclass(frozen=True)
class Calibration:
    """What a T-pose calibration measured (see the module docstring); JSON-able via to_dict.

    bones: {part: rig bone name}; 'spine' names the rig root bone the spine tracker drives.
    scale_factors: {part: s_i} for the hands and head (eq. 1).
    mounting_offsets: {part: (w, x, y, z)}, rig bone rotation = aligned tracker rotation · offset.
    alignment_rotation / alignment_translation: capture space -> armature space,
        ``x' = R x + t``, ``q' = R q`` (R a turn about up).
    spine_point_offset: the spine tracker's body point (on the spine, below p), in the
        tracker's own frame.
    performer_root_point: that body point at calibration, aligned space.
    performer_shoulder_height: p above the body point, along up (m).
    rig_root_position / rig_root_rotation: the root bone's armature-space transform in the
        rig's T-pose.
    rig_shoulder_point: p^v relative to the rig root, in the root's frame at T-pose.
    root_scale: rig / performer shoulder height, applied to the root's travel.
    heading_only: the rig root takes only the spine tracker's turn about up.
    tracker_point_offsets: {part: offset in the tracker's frame} to the body point the
        tracker stands for (the wrist, for a hand), applied to every sample.
    rig_point_offsets: {part: offset in the bone's frame} from the bone's head to the rig
        point matched to that body point; mapped positions are turned back into the
        bone's head (the wrist target for the arm IK).
    trunk_axis: the unit direction from the body point to the head tracker at the T-pose
        (aligned space). Each frame the turn from it (after the heading) to the current
        direction is the trunk's lean, which carries p and p^v: a person leaning to reach
        moves the shoulders the hands are scaled about. Empty: p stays upright above the
        root (calibrations stored before it existed).
    head_shoulder_offset: p at the T-pose, from the head tracker's body point, in the head
        tracker's frame: p carried by the head (`HEAD_CARRIED_SHARE`); empty: not used.
    tpose_checks: the checks of the T-pose it was measured on (`tpose_checks.TposeCheck`
        dicts: field, measured, limit, unit, ok, severity, message), so whoever shows the
        calibration can say what was wrong with it.
    """

    bones: dict
    scale_factors: dict
    mounting_offsets: dict
    alignment_rotation: tuple
    alignment_translation: tuple
    spine_point_offset: tuple
    performer_root_point: tuple
    performer_shoulder_height: float
    rig_root_position: tuple
    rig_root_rotation: tuple
    rig_shoulder_point: tuple
    root_scale: float
    up: tuple = (0.0, 0.0, 1.0)
    heading_only: bool = True
    tracker_point_offsets: dict = field(default_factory=dict)
    rig_point_offsets: dict = field(default_factory=dict)
    trunk_axis: tuple = ()
    head_shoulder_offset: tuple = ()
    tpose_checks: tuple = ()
    version: int = CALIBRATION_VERSION
    _arrays: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        set_("bones", {str(k): str(v) for k, v in dict(self.bones).items()})
        if "spine" not in self.bones:
            raise SolverError("calibration needs a rig bone for the 'spine' tracker (the root)")
        set_("scale_factors", {str(k): float(v) for k, v in dict(self.scale_factors).items()})
        for part, s in self.scale_factors.items():
            if not (math.isfinite(s) and s > 0.0):
                raise SolverError(f"scale factor of '{part}' must be a positive number, got {s}")
        offsets = {}
        for part, q in dict(self.mounting_offsets).items():
            q = _vec(q, 4, f"mounting_offsets['{part}']")
            n = math.sqrt(sum(c * c for c in q))
            if n < 1e-9:
                raise SolverError(f"mounting offset of '{part}' is not a rotation")
            offsets[str(part)] = tuple(c / n for c in q)
        set_("mounting_offsets", offsets)
        for name in ("tracker_point_offsets", "rig_point_offsets"):
            set_(name, {str(k): _vec(v, 3, f"{name}['{k}']") for k, v in dict(getattr(self, name)).items()})
        for name, n in (("alignment_rotation", 4), ("alignment_translation", 3), ("spine_point_offset", 3),
                        ("performer_root_point", 3), ("rig_root_position", 3), ("rig_root_rotation", 4),
                        ("rig_shoulder_point", 3), ("up", 3)):
            set_(name, _vec(getattr(self, name), n, name))
        for name in ("performer_shoulder_height", "root_scale"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise SolverError(f"calibration field {name} is not finite")
            set_(name, v)
        if not self.root_scale > 0.0:
            raise SolverError(f"root_scale must be positive, got {self.root_scale}")
        set_("heading_only", bool(self.heading_only))
        if self.trunk_axis is None or len(tuple(self.trunk_axis)) == 0:
            set_("trunk_axis", ())
        else:
            axis = np.array(_vec(self.trunk_axis, 3, "trunk_axis"))
            if np.linalg.norm(axis) < 1e-6:
                raise SolverError("calibration field trunk_axis is a zero vector")
            set_("trunk_axis", tuple(float(c) for c in axis / np.linalg.norm(axis)))
        offset = self.head_shoulder_offset
        set_("head_shoulder_offset", () if offset is None or len(tuple(offset)) == 0
             else _vec(offset, 3, "head_shoulder_offset"))
        set_("tpose_checks", tuple(c.to_dict() if hasattr(c, "to_dict") else dict(c)
                                   for c in (self.tpose_checks or ())))
        set_("version", int(self.version))
        if self.version > CALIBRATION_VERSION:
            raise SolverError(
                f"calibration version {self.version} is newer than this DemoBlend understands "
                f"({CALIBRATION_VERSION}); update the extension")
        arrays = {k: np.array(getattr(self, k)) for k in (
            "alignment_rotation", "alignment_translation", "spine_point_offset", "performer_root_point",
            "rig_root_position", "rig_root_rotation", "rig_shoulder_point", "up")}
        arrays["offsets"] = {k: np.array(v) for k, v in self.mounting_offsets.items()}
        arrays["tracker_point_offsets"] = {k: np.array(v) for k, v in self.tracker_point_offsets.items()}
        arrays["rig_point_offsets"] = {k: np.array(v) for k, v in self.rig_point_offsets.items()}
        arrays["rig_shoulder_offset"] = quat.rotate(arrays["rig_root_rotation"], arrays["rig_shoulder_point"])
        if self.trunk_axis:
            arrays["trunk_axis"] = np.array(self.trunk_axis)
        if self.head_shoulder_offset:
            arrays["head_shoulder_offset"] = np.array(self.head_shoulder_offset)
        # the same as float tuples, for the single-frame path
        tuples = {k: tuple(float(c) for c in v) for k, v in arrays.items() if not isinstance(v, dict)}
        tuples["offsets"] = dict(self.mounting_offsets)
        tuples["tracker_point_offsets"] = dict(self.tracker_point_offsets)
        tuples["rig_point_offsets"] = dict(self.rig_point_offsets)
        arrays["tuples"] = tuples
        set_("_arrays", arrays)

    def to_dict(self):
        """A JSON-able dict (plain lists, floats and strings)."""
        return {
            "version": self.version,
            "bones": dict(self.bones),
            "scale_factors": dict(self.scale_factors),
            "mounting_offsets": {k: list(v) for k, v in self.mounting_offsets.items()},
            "alignment_rotation": list(self.alignment_rotation),
            "alignment_translation": list(self.alignment_translation),
            "spine_point_offset": list(self.spine_point_offset),
            "performer_root_point": list(self.performer_root_point),
            "performer_shoulder_height": self.performer_shoulder_height,
            "rig_root_position": list(self.rig_root_position),
            "rig_root_rotation": list(self.rig_root_rotation),
            "rig_shoulder_point": list(self.rig_shoulder_point),
            "root_scale": self.root_scale,
            "up": list(self.up),
            "heading_only": self.heading_only,
            "tracker_point_offsets": {k: list(v) for k, v in self.tracker_point_offsets.items()},
            "rig_point_offsets": {k: list(v) for k, v in self.rig_point_offsets.items()},
            "trunk_axis": list(self.trunk_axis),
            "head_shoulder_offset": list(self.head_shoulder_offset),
            "tpose_checks": [dict(c) for c in self.tpose_checks],
        }

    @classmethod
    def from_dict(cls, data):
        """The inverse of to_dict; a SolverError names a missing or bad field."""
        if not isinstance(data, dict):
            raise SolverError("a calibration must be a JSON object")
        names = ("bones", "scale_factors", "mounting_offsets", "alignment_rotation", "alignment_translation",
                 "spine_point_offset", "performer_root_point", "performer_shoulder_height",
                 "rig_root_position", "rig_root_rotation", "rig_shoulder_point", "root_scale")
        missing = [n for n in names if n not in data]
        if missing:
            raise SolverError(f"calibration is missing {', '.join(missing)}")
        kwargs = {n: data[n] for n in names}
        for optional in ("up", "heading_only", "tracker_point_offsets", "rig_point_offsets", "trunk_axis", "head_shoulder_offset", "tpose_checks",
                         "version"):
            if optional in data:
                kwargs[optional] = data[optional]
        return cls(**kwargs)

    def align(self, positions=None, rotations=None):
        """Capture-space positions (..., 3) and/or rotations (..., 4) into armature space."""
        a = self._arrays
        out_p = None if positions is None else quat.rotate(a["alignment_rotation"], positions) + a["alignment_translation"]
        out_q = None if rotations is None else quat.multiply(a["alignment_rotation"], quat.normalize(rotations))
        return out_p, out_q


# ---------------------------------------------------------------------------------------
# Calibrating
# ---------------------------------------------------------------------------------------


def _sample(tpose, part):
    try:
        position, rotation = tpose[part]
    except KeyError:
        raise SolverError(f"the T-pose has no sample for the '{part}' tracker") from None
    except (TypeError, ValueError):
        raise SolverError(f"the T-pose sample of '{part}' must be (position, rotation)") from None
    position = np.asarray(position, dtype=float)
    rotation = np.asarray(rotation, dtype=float)
    if position.shape != (3,) or rotation.shape != (4,):
        raise SolverError(f"the T-pose sample of '{part}' must be a 3-vector and a quaternion")
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(rotation))) or np.linalg.norm(rotation) < 1e-9:
        raise SolverError(f"the T-pose sample of '{part}' is not finite or not a rotation")
    return position, quat.normalize(rotation)


def calibrate(skeleton, bones, tpose, rig_rotations=None, rig_translations=None,
              tracker_point_offsets=None, rig_point_offsets=None, up=(0.0, 0.0, 1.0),
              heading_only=True, rig_shoulders=None):
    """Measure a Calibration from one T-pose.

    skeleton: the rig. bones: {part: bone}, at least the four TRACKED_PARTS ('spine' ->
        the rig root bone, e.g. `tracked_bones(bone_map)`); any other part present in both
        `bones` and `tpose` (a vest's upper arms, ...) gets a mounting offset too.
    tpose: {part: (position (3,), rotation (4,))}, the performer's trackers in capture
        space (already Blender axes: metres, up = `up`), e.g. `average_pose` of a burst.
    rig_rotations / rig_translations: the rig's T-pose as local pose channels (J, 4) /
        (J, 3); None = the rest pose (right for a rig modelled in a T-pose).
    tracker_point_offsets: {part: offset in the tracker's frame} from a tracker to the
        body point it stands for (e.g. the wrist for a glove's marker cluster).
    rig_point_offsets: {part: offset in the bone's frame} from a bone's head to the rig
        point matching the tracker (e.g. eye level for glasses on the head).
    rig_shoulders: the rig's two shoulder joints (the upper arms' heads, names or indices):
        p^v is then their midpoint, the rig's spine at shoulder height, wherever its T-pose
        holds the hands (a rig whose arms rest a little forward or back); None = the
        midpoint of the rig's hands, as for the performer.
    """
    if not isinstance(skeleton, Skeleton):
        raise SolverError("calibrate needs a solver Skeleton")
    bones = dict(bones)
    for part in TRACKED_PARTS:
        if part not in bones:
            raise SolverError(f"calibration needs a rig bone for the '{part}' tracker")
    joints = {part: skeleton.index(b) for part, b in bones.items()}
    up = np.asarray(up, dtype=float)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
        raise SolverError(f"up must be a non-zero 3-vector, got {up!r}")
    up = up / np.linalg.norm(up)
    tracker_point_offsets = dict(tracker_point_offsets or {})
    rig_point_offsets = dict(rig_point_offsets or {})

    if rig_rotations is None:
        rig_rotations = skeleton.rest_pose()
    rig_rotations = np.asarray(rig_rotations, dtype=float)
    if rig_rotations.shape != (skeleton.n_joints, 4):
        raise SolverError(f"rig T-pose rotations must have shape ({skeleton.n_joints}, 4)")
    rig_pos, rig_rot = skeleton.fk(rig_rotations, rig_translations)

    samples = {part: _sample(tpose, part) for part in TRACKED_PARTS}
    for part in bones:
        if part not in samples and part in tpose:
            samples[part] = _sample(tpose, part)

    def performer_point(part):
        position, rotation = samples[part]
        offset = tracker_point_offsets.get(part)
        return position if offset is None else position + quat.rotate(rotation, np.asarray(offset, float))

    def rig_point(part):
        j = joints[part]
        offset = rig_point_offsets.get(part)
        return rig_pos[j] if offset is None else rig_pos[j] + quat.rotate(rig_rot[j], np.asarray(offset, float))

    # Face the performer the way the rig faces: the hands' lateral axes are the most
    # reliable heading in a T-pose.
    perf_hands = (performer_point("hand.L"), performer_point("hand.R"))
    rig_hands = (rig_point("hand.L"), rig_point("hand.R"))
    lateral_perf = perf_hands[0] - perf_hands[1]
    lateral_rig = rig_hands[0] - rig_hands[1]
    if np.linalg.norm(lateral_perf - up * np.dot(lateral_perf, up)) < 0.2:
        raise SolverError("the hand trackers are less than 20 cm apart sideways: "
                          "is the performer standing in a T-pose?")
    align_rot = yaw_between(lateral_perf, lateral_rig, up)
    p_raw = shoulder_point(*perf_hands)
    if rig_shoulders is not None:
        p_rig = shoulder_point(*(rig_pos[skeleton.index(j)] for j in rig_shoulders))
    else:
        p_rig = shoulder_point(*rig_hands)
    floor = lambda x: x - up * np.dot(x, up)
    align_t = floor(p_rig) - floor(quat.rotate(align_rot, p_raw))

    def aligned(x):
        return quat.rotate(align_rot, x) + align_t

    p = aligned(p_raw)
    scale = {}
    for part in SCALED_PARTS:
        scale[part] = scale_factor(rig_point(part), p_rig, aligned(performer_point(part)), p, part)

    offsets = {}
    for part, (position, rotation) in samples.items():
        if part in joints:
            offsets[part] = tuple(mounting_offset(quat.multiply(align_rot, rotation), rig_rot[joints[part]]))

    # The spine tracker's body point: straight below p at the tracker's height, carried by
    # the tracker, so turning on the spot does not move the root even though a tracker on
    # the back swings round.
    spine_tracker_pos, spine_tracker_rot = samples["spine"]
    spine_rot = quat.multiply(align_rot, spine_tracker_rot)
    body_point = p - up * np.dot(p - aligned(performer_point("spine")), up)
    spine_point_offset = quat.rotate(quat.conjugate(spine_rot), body_point - aligned(spine_tracker_pos))
    performer_shoulder_height = float(np.dot(p - body_point, up))
    root = joints["spine"]
    rig_root_position = rig_pos[root]
    rig_root_rotation = rig_rot[root]
    rig_shoulder = quat.rotate(quat.conjugate(rig_root_rotation), p_rig - rig_root_position)
    head_point = aligned(performer_point("head"))
    trunk = head_point - body_point
    trunk_axis = tuple(trunk / np.linalg.norm(trunk)) if np.linalg.norm(trunk) > 1e-3 else ()
    head_rotation = quat.multiply(align_rot, samples["head"][1])
    head_shoulder_offset = tuple(quat.rotate(quat.conjugate(head_rotation), p - head_point))
    perf_height = float(np.dot(p, up))
    rig_height = float(np.dot(p_rig, up))
    if perf_height < 0.1 or rig_height < 0.1:
        raise SolverError("the shoulder point is below the floor: check the capture space's up axis and origin")
    return Calibration(
        bones={k: skeleton.names[j] for k, j in joints.items()},
        scale_factors=scale, mounting_offsets=offsets,
        alignment_rotation=align_rot, alignment_translation=align_t,
        spine_point_offset=spine_point_offset, performer_root_point=body_point,
        performer_shoulder_height=performer_shoulder_height,
        rig_root_position=rig_root_position, rig_root_rotation=rig_root_rotation,
        rig_shoulder_point=rig_shoulder, root_scale=rig_height / perf_height, up=up,
        heading_only=heading_only,
        tracker_point_offsets={k: v for k, v in tracker_point_offsets.items() if k != "spine"},
        rig_point_offsets=rig_point_offsets, trunk_axis=trunk_axis, head_shoulder_offset=head_shoulder_offset)


# ---------------------------------------------------------------------------------------
# Mapping a frame
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MappedFrame:
    """Rig targets for one frame (or a batch: every array with the samples' leading axes).

    root_position / root_rotation: the rig root bone's armature-space transform (use
        `local_channels` for its pose channels). rotations: {part: bone world rotation}.
    positions: {part: scaled position of the bone's head}: the wrists for the arm IK, the
        head.
    shoulder_point: p^v this frame, the centre the hands were scaled about.
    """

    root_position: np.ndarray
    root_rotation: np.ndarray
    rotations: dict
    positions: dict
    shoulder_point: np.ndarray


def map_frame(calibration, samples):
    """Tracker samples {part: (position, rotation)} (capture space, arrays broadcasting over
    leading axes) -> MappedFrame. The spine sample is required; others are optional."""
    if not isinstance(calibration, Calibration):
        raise SolverError("map_frame needs a Calibration")
    a = calibration._arrays
    if "spine" not in samples:
        raise SolverError("a frame needs the 'spine' tracker to place the root")
    checked = {}
    single = True
    for part, value in samples.items():
        try:
            position, rotation = value
        except (TypeError, ValueError):
            raise SolverError(f"the sample of '{part}' must be (position, rotation)") from None
        position = np.asarray(position, dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        if position.shape[-1:] != (3,) or rotation.shape[-1:] != (4,):
            raise SolverError(f"the sample of '{part}' must be a 3-vector and a (w, x, y, z) quaternion")
        if position.ndim == 1 and rotation.ndim == 1:
            # one frame: check on floats, numpy's reductions cost more than the mapping
            position, rotation = position.tolist(), rotation.tolist()
            if not all(map(math.isfinite, position + rotation)):
                raise SolverError(f"the sample of '{part}' is not finite")
            if sum(c * c for c in rotation) < 1e-18:
                raise SolverError(f"the sample of '{part}' has a zero quaternion")
        else:
            single = False
            if not (np.all(np.isfinite(position)) and np.all(np.isfinite(rotation))):
                raise SolverError(f"the sample of '{part}' is not finite")
            if np.any(np.sum(rotation * rotation, axis=-1) < 1e-18):
                raise SolverError(f"the sample of '{part}' has a zero quaternion")
        checked[part] = (position, rotation)
    if single:
        return _map_frame_single(calibration, checked)
    checked = {part: (np.asarray(p, dtype=float), np.asarray(q, dtype=float)) for part, (p, q) in checked.items()}
    aligned = {part: calibration.align(position, rotation) for part, (position, rotation) in checked.items()}
    up = a["up"]
    spine_pos, spine_rot = aligned["spine"]
    spine_bone = apply_mounting_offset(spine_rot, a["offsets"]["spine"])
    rest_root = a["rig_root_rotation"]
    turn = heading(quat.multiply(spine_bone, quat.conjugate(rest_root)), up)
    root_rotation = quat.multiply(turn, rest_root) if calibration.heading_only else spine_bone
    body_point = spine_pos + quat.rotate(spine_rot, a["spine_point_offset"])
    root_position = a["rig_root_position"] + calibration.root_scale * (body_point - a["performer_root_point"])
    # p and p^v ride above the root, turning with its heading and leaning with the trunk
    # (the body point -> head tracker line), in both modes: the pelvis tilt alone must not
    # swing the shoulder point of one body and not the other.
    lean = _trunk_lean(a, aligned, body_point, turn)
    upright = up * calibration.performer_shoulder_height
    leaning = quat.rotate(lean, upright) - upright
    if "head_shoulder_offset" in a and "head" in aligned:
        carried = _head_point(a, aligned) + quat.rotate(aligned["head"][1], a["head_shoulder_offset"])
        leaning = (1.0 - HEAD_CARRIED_SHARE) * leaning + HEAD_CARRIED_SHARE * (carried - body_point - upright)
    performer_p = body_point + upright + leaning
    # p^v: where it stood above the rig's root at the T-pose, moved by the performer's lean
    # as the root is moved by the performer's travel (root_scale): both centres follow the
    # one body's motion (p has no sideways offset from the body point to turn, so p^v
    # does not turn its own either: it stays the image of p)
    rig_p = root_position + a["rig_shoulder_offset"] + calibration.root_scale * leaning
    # Root-local scaling (paper §3): into the performer's root frame, times s_i, out of the
    # rig's. After the alignment both root frames turn together, so for a uniform s_i this
    # is s_i times the offset from p, added to p^v.
    positions = {}
    rotations = {}
    for part, (position, rotation) in aligned.items():
        if part in a["offsets"]:
            rotations[part] = apply_mounting_offset(rotation, a["offsets"][part])
        if part in calibration.scale_factors:
            if part in a["tracker_point_offsets"]:
                position = position + quat.rotate(rotation, a["tracker_point_offsets"][part])
            point = rig_p + calibration.scale_factors[part] * (position - performer_p)
            if part in a["rig_point_offsets"] and part in rotations:
                point = point - quat.rotate(rotations[part], a["rig_point_offsets"][part])
            positions[part] = point
    rotations["spine"] = root_rotation
    return MappedFrame(root_position, root_rotation, rotations, positions, rig_p)


def _trunk_lean(a, aligned, body_point, turn):
    """The trunk's lean this frame (..., 4): the shortest turn from the T-pose's body point ->
    head direction (turned by the heading) to the current one; none without a head sample."""
    if "trunk_axis" not in a or "head" not in aligned:
        return np.broadcast_to(quat.IDENTITY, np.shape(turn)).copy()
    head = _head_point(a, aligned)
    reference = quat.rotate(turn, a["trunk_axis"])
    now = head - body_point
    now = np.where(np.linalg.norm(now, axis=-1, keepdims=True) > 1e-3, now, reference)
    return quat.between_vectors(reference, now)


def _head_point(a, aligned):
    """The head tracker's body point this frame (its set-up sheet applied), aligned space."""
    head = aligned["head"][0]
    if "head" in a["tracker_point_offsets"]:
        head = head + quat.rotate(aligned["head"][1], a["tracker_point_offsets"]["head"])
    return head


def _between_tuple(a, b):
    """`quat.between_vectors` for two float 3-tuples (neither opposite nor zero)."""
    la = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    lb = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    a = (a[0] / la, a[1] / la, a[2] / la)
    b = (b[0] / lb, b[1] / lb, b[2] / lb)
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if d < -1.0 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)   # a trunk upside down: no lean is the safe reading
    q = (1.0 + d, a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    return quat.normalize_tuple(q)


def _map_frame_single(calibration, samples):
    """map_frame for one frame on float tuples (the live path): the same math."""
    root_position, root_rotation, rotations, positions, rig_p = map_frame_floats(calibration, samples)
    return MappedFrame(np.array(root_position), np.array(root_rotation),
                       {part: np.array(q) for part, q in rotations.items()},
                       {part: np.array(p) for part, p in positions.items()}, np.array(rig_p))


def map_frame_floats(calibration, samples):
    """`map_frame` of one frame of checked float samples {part: ((3,), (4,)) tuples} (the live
    mapper's held samples), all on float tuples: (root_position, root_rotation, rotations
    {part: bone world rotation}, positions {part: bone head target}, shoulder_point)."""
    t = calibration._arrays["tuples"]
    mul, rot, norm = quat.multiply_tuple, quat.rotate_tuple, quat.normalize_tuple
    align_q, (ax, ay, az) = t["alignment_rotation"], t["alignment_translation"]
    aligned = {}
    for part, (position, rotation) in samples.items():
        px, py, pz = rot(align_q, position)
        qw, qx, qy, qz = rotation
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        aligned[part] = ((px + ax, py + ay, pz + az), mul(align_q, (qw / n, qx / n, qy / n, qz / n)))
    up0, up1, up2 = t["up"]
    offsets = t["offsets"]
    spine_pos, spine_rot = aligned["spine"]
    spine_bone = norm(mul(spine_rot, offsets["spine"]))
    rest_root = t["rig_root_rotation"]
    turn = quat.twist_tuple(mul(spine_bone, quat.conjugate_tuple(rest_root)), t["up"])
    root_rotation = mul(turn, rest_root) if calibration.heading_only else spine_bone
    b0, b1, b2 = quat.transform_point_tuple(spine_pos, spine_rot, t["spine_point_offset"])
    k = calibration.root_scale
    rr, pr = t["rig_root_position"], t["performer_root_point"]
    root_position = (rr[0] + k * (b0 - pr[0]), rr[1] + k * (b1 - pr[1]), rr[2] + k * (b2 - pr[2]))
    h = calibration.performer_shoulder_height
    lean = (1.0, 0.0, 0.0, 0.0)
    head_pos = None
    if "head" in aligned:
        head_pos, head_rot = aligned["head"]
        if "head" in t["tracker_point_offsets"]:
            head_pos = quat.transform_point_tuple(head_pos, head_rot, t["tracker_point_offsets"]["head"])
    if "trunk_axis" in t and head_pos is not None:
        now = (head_pos[0] - b0, head_pos[1] - b1, head_pos[2] - b2)
        if now[0] * now[0] + now[1] * now[1] + now[2] * now[2] > 1e-6:
            lean = _between_tuple(rot(turn, t["trunk_axis"]), now)
    h0, h1, h2 = up0 * h, up1 * h, up2 * h
    o = rot(lean, (h0, h1, h2))
    l0, l1, l2 = o[0] - h0, o[1] - h1, o[2] - h2
    if "head_shoulder_offset" in t and head_pos is not None:
        o = rot(head_rot, t["head_shoulder_offset"])
        w = HEAD_CARRIED_SHARE
        v = 1.0 - w
        l0 = v * l0 + w * (head_pos[0] + o[0] - b0 - h0)
        l1 = v * l1 + w * (head_pos[1] + o[1] - b1 - h1)
        l2 = v * l2 + w * (head_pos[2] + o[2] - b2 - h2)
    p0, p1, p2 = b0 + h0 + l0, b1 + h1 + l1, b2 + h2 + l2
    o = t["rig_shoulder_offset"]
    rig_p = (root_position[0] + o[0] + k * l0, root_position[1] + o[1] + k * l1, root_position[2] + o[2] + k * l2)
    positions = {}
    rotations = {}
    tracker_offsets, rig_offsets = t["tracker_point_offsets"], t["rig_point_offsets"]
    scale_factors = calibration.scale_factors
    for part, (position, rotation) in aligned.items():
        bone_rotation = None
        if part in offsets:
            bone_rotation = rotations[part] = norm(mul(rotation, offsets[part]))
        s = scale_factors.get(part)
        if s is not None:
            if part in tracker_offsets:
                position = quat.transform_point_tuple(position, rotation, tracker_offsets[part])
            point = (rig_p[0] + s * (position[0] - p0), rig_p[1] + s * (position[1] - p1),
                     rig_p[2] + s * (position[2] - p2))
            if part in rig_offsets and bone_rotation is not None:
                o = rot(bone_rotation, rig_offsets[part])
                point = (point[0] - o[0], point[1] - o[1], point[2] - o[2])
            positions[part] = point
    rotations["spine"] = root_rotation
    return root_position, root_rotation, rotations, positions, rig_p
