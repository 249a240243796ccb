"""Clavicles that follow the hand (issue 14): elevation and protraction from where the hand
goes, and the reach a person gets from the shoulder girdle when the arm alone falls short.

People do not reach from a fixed shoulder. Following the shoulder heuristics of Parger et
al. 2018 ("Human upper-body inverse kinematics for increased embodiment in consumer-grade
VR"), each clavicle turns about its own head, in the chest's frame:

* *elevation* (the shoulder rises) with the hand's direction above the horizontal, seen
  from the shoulder: `ELEVATION_GAIN` of that angle, up to `ELEVATION_MAX`;
* *protraction* (the shoulder comes forward) with the hand's direction in front of the
  shoulder and across the body: `PROTRACTION_GAIN` of its angle from straight out
  sideways, up to `PROTRACTION_MAX`, faded out as the direction turns vertical (a hand
  hanging at the side or raised overhead says nothing about front or back);

both faded in with the arm's extension (nothing while the hand is within half the arm's
reach, all of it from 90 %), so a hand near the body leaves the shoulder at rest. Then,
when the wrist target is still beyond the arm's reach from the moved shoulder, the
clavicle turns further toward the target, by the smallest angle that brings the target
within reach, as long as the clavicle stays within `RECRUIT_MAX` of its rest direction;
then the trunk leans toward it (`lean_trunk`, about the lowest spine joint, up to
`TRUNK_RECRUIT_MAX` per arm, the head keeping its tracked orientation); a target farther
still is left to the arm's closest solution (the paper's fallback).

Every step is a continuous function of the targets (clamps and a smooth fade, no
thresholds that jump), so consecutive frames never pop. `ClavicleChain.from_bone_map`
builds one side once; `place_clavicles(clavicles, rotations, translations, targets)`
writes the clavicles of poses (F, J, 4) in place, vectorised over F, and
`place_clavicles_single` is its twin for one live pose on Python floats (the mapping
tests hold the two equal). Pure numpy.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .body import SIDES
from .errors import SolverError
from .ik_scalar import _cross, _dotv, _norm
from .skeleton import FloatPose, Skeleton

ELEVATION_GAIN = 0.5
ELEVATION_MAX = math.radians(30.0)
PROTRACTION_GAIN = 0.3
PROTRACTION_MAX = math.radians(30.0)
# protraction fades in as the hand's forward share of its horizontal direction reaches this
FRONT_FADE = 0.3
# the fade-in with the hand's distance from the shoulder, as a share of the arm's reach
EXTENSION_START = 0.5
EXTENSION_FULL = 0.9
# how far (rad) the clavicle may turn from its rest direction in all, recruited reach included
RECRUIT_MAX = math.radians(45.0)
# how far (rad) the trunk may lean further, per arm, toward a target the clavicle left out
# of reach (about the lowest spine joint; the head keeps its tracked orientation)
TRUNK_RECRUIT_MAX = math.radians(10.0)
# the recruited reach aims this share inside the arm's full extension (the arm IK clamps
# at 1 - 1e-9 of it; a hair more keeps the reached flag robust to rounding)
REACH_SHARE = 1.0 - 1e-6


@dataclass(frozen=True, eq=False)
class ClavicleChain:
    """One clavicle: its joint, the chest it hangs from, the arm it carries, the body axes."""

    skeleton: Skeleton
    side: str
    clavicle: int
    upper_arm: int
    reach: float                 # upper arm + forearm length
    rest_direction: np.ndarray   # clavicle head -> shoulder at rest, in the chest's frame (unit)
    up: np.ndarray               # the body's up, in the chest's frame
    forward: np.ndarray          # the body's front, in the chest's frame
    outward: np.ndarray          # away from the body on this side, in the chest's frame
    _joints: np.ndarray = field(repr=False)
    _fast: dict = field(init=False, repr=False)

    def __post_init__(self):
        sk = self.skeleton
        tup = lambda v: tuple(float(c) for c in v)
        object.__setattr__(self, "_fast", {
            "chest": int(sk.parents[self.clavicle]),
            "rest_rotation": tup(sk.rest_rotations[self.clavicle]), "up": tup(self.up),
            "forward": tup(self.forward), "outward": tup(self.outward),
            "rest_direction": tup(self.rest_direction),
        })

    @classmethod
    def from_bone_map(cls, skeleton, bone_map, side, body_forward=(0.0, -1.0, 0.0), body_up=(0.0, 0.0, 1.0)):
        if side not in SIDES:
            raise SolverError(f"side must be 'L' or 'R', got {side!r}")
        names = [bone_map.get(f"{role}.{side}") for role in ("clavicle", "upper_arm", "forearm", "hand")]
        if not all(names):
            raise SolverError(f"the bone map has no clavicle, upper arm, forearm or hand on side {side}")
        c, u, f, h = (skeleton.index(n) for n in names)
        if skeleton.parents[u] != c:
            raise SolverError(f"upper arm '{skeleton.names[u]}' is not a child of clavicle '{skeleton.names[c]}'")
        if skeleton.parents[c] < 0:
            raise SolverError(f"clavicle '{skeleton.names[c]}' has no parent (a chest bone)")
        chest = int(skeleton.parents[c])
        rest = skeleton.rest_matrices
        frame = rest[chest, :3, :3]
        span = rest[u, :3, 3] - rest[c, :3, 3]
        if np.linalg.norm(span) < 1e-6:
            raise SolverError(f"clavicle '{skeleton.names[c]}' has zero length")
        up = np.asarray(body_up, float) / np.linalg.norm(body_up)
        forward = np.asarray(body_forward, float) / np.linalg.norm(body_forward)
        outward = np.cross(up, forward)                      # the body's left
        if side == "R":
            outward = -outward
        reach = float(np.linalg.norm(skeleton.rest_translations[f]) + np.linalg.norm(skeleton.rest_translations[h]))
        joints = np.array(sorted(set(int(j) for j in skeleton.chain(u))), dtype=np.int64)
        return cls(skeleton, side, c, u, reach, frame.T @ (span / np.linalg.norm(span)), frame.T @ up,
                   frame.T @ forward, frame.T @ outward, joints)


def clavicles_from_bone_map(skeleton, bone_map, **options):
    """{side: ClavicleChain} for each side whose bone map names a clavicle that is the upper
    arm's parent (another layout, e.g. a segment between them, keeps its shoulder still)."""
    out = {}
    for side in SIDES:
        clavicle, upper = bone_map.get(f"clavicle.{side}"), bone_map.get(f"upper_arm.{side}")
        if not (clavicle and upper) or clavicle not in skeleton._index or upper not in skeleton._index:
            continue
        if skeleton.parents[skeleton.index(upper)] != skeleton.index(clavicle) or skeleton.parents[skeleton.index(clavicle)] < 0:
            continue
        out[side] = ClavicleChain.from_bone_map(skeleton, bone_map, side, **options)
    return out


def _axis_rotation(axis, angle):
    """Quaternions (F, 4) turning by `angle` (F,) about unit axes (F, 3)."""
    half = 0.5 * angle
    return np.concatenate((np.cos(half)[:, None], np.sin(half)[:, None] * axis), axis=-1)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def place_clavicles(clavicles, rotations, translations, targets, recruit=True):
    """Turn each side's clavicle of poses (F, J, 4) in place toward its wrist target (F, 3)
    (`targets[side]`, armature space; a side without a target stays as it is). Returns
    {side: (elevation + protraction (F,), recruited angle (F,))} in radians. A NaN target row
    is no target: that frame's clavicle stays as it is (a hand not seen yet)."""
    out = {}
    for side, chain in clavicles.items():
        if side not in targets:
            continue
        sk = chain.skeleton
        target = np.asarray(targets[side], dtype=float)
        valid = np.all(np.isfinite(target), axis=-1)
        pos, rot = sk.fk(rotations, translations, joints=chain._joints)
        target = np.where(valid[:, None], target, pos[:, chain.upper_arm])
        c, u = chain.clavicle, chain.upper_arm
        chest_rot = rot[:, int(sk.parents[c])]
        pivot = pos[:, c]
        shoulder = pos[:, u]
        up = quat.rotate(chest_rot, chain.up)
        forward = quat.rotate(chest_rot, chain.forward)
        outward = quat.rotate(chest_rot, chain.outward)
        to_hand = target - shoulder
        distance = np.linalg.norm(to_hand, axis=-1)
        along_up = np.sum(to_hand * up, axis=-1)
        along_forward = np.sum(to_hand * forward, axis=-1)
        along_out = np.sum(to_hand * outward, axis=-1)
        extension = _smoothstep((distance / chain.reach - EXTENSION_START) / (EXTENSION_FULL - EXTENSION_START))
        height = np.arctan2(along_up, np.hypot(along_forward, along_out))
        elevation = np.clip(ELEVATION_GAIN * height, 0.0, ELEVATION_MAX) * extension
        # the angle from straight out sideways toward the front (90 deg: straight ahead,
        # more: across the body); a hand behind the shoulder does not protract it
        horizontal = np.hypot(along_forward, along_out)
        front = np.arctan2(along_forward, along_out)
        # faded in with the hand's forward share, so a hand behind or beside the shoulder
        # (where the angle wraps round) does not protract it
        ahead = _smoothstep(along_forward / np.maximum(FRONT_FADE * horizontal, 1e-12))
        level = _smoothstep(horizontal / np.maximum(distance, 1e-12))
        protraction = np.clip(PROTRACTION_GAIN * front, 0.0, PROTRACTION_MAX) * extension * level * ahead
        lift = _axis_rotation(_unit_rows(np.cross(outward, up)), elevation)
        ahead = _axis_rotation(_unit_rows(np.cross(outward, forward)), protraction)
        turn = quat.multiply(ahead, lift)
        arm = quat.rotate(turn, shoulder - pivot)
        recruited = np.zeros(len(target))
        if recruit:
            # toward the target as far as it takes to bring it in reach, within the budget the
            # elevation and protraction left of RECRUIT_MAX (the angle from the rest direction)
            rest_dir = quat.rotate(chest_rot, chain.rest_direction)
            span = np.linalg.norm(arm, axis=-1)
            used = np.arccos(np.clip(np.sum(arm * rest_dir, axis=-1) / np.maximum(span, 1e-12), -1.0, 1.0))
            axis, recruited = _reach_turn(pivot, pivot + arm, target, chain.reach * REACH_SHARE,
                                          np.maximum(RECRUIT_MAX - used, 0.0))
            turn = quat.multiply(_axis_rotation(axis, recruited), turn)
        world = quat.multiply(turn, rot[:, c])
        base = quat.multiply(chest_rot, sk.rest_rotations[c])
        local = quat.normalize(quat.multiply(quat.conjugate(base), world))
        rotations[:, c] = np.where(valid[:, None], quat.hemisphere_align(local, rotations[:, c]), rotations[:, c])
        out[side] = (elevation + protraction, recruited)
    return out


def _unit_rows(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


# ---------------------------------------------------------------------------------------
# One pose on Python floats (the live path): the same math as `place_clavicles`
# ---------------------------------------------------------------------------------------


def _rotation_tuple(axis, angle):
    """The turn by `angle` about `axis` (normalised here; a zero axis gives no turn)."""
    n = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    n = max(n, 1e-12)
    s = math.sin(0.5 * angle) / n
    return (math.cos(0.5 * angle), axis[0] * s, axis[1] * s, axis[2] * s)


def _smoothstep_scalar(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def place_clavicles_single(clavicles, rotations, translations, targets, recruit=True):
    """`place_clavicles` for one pose (J, 4) in place; targets {side: (3,)}. Returns {side:
    (elevation + protraction, recruited angle, still out of reach)}: only a side still out
    of reach needs `lean_trunk_single`."""
    if not clavicles:
        return {}
    read = sorted(set().union(*(set(chain._joints.tolist()) for chain in clavicles.values())))
    pose = FloatPose.from_arrays(next(iter(clavicles.values())).skeleton, rotations, translations, read)
    out = place_clavicles_floats(clavicles, pose, {side: tuple(float(c) for c in target)
                                                   for side, target in targets.items()}, recruit)
    for chain in clavicles.values():
        rotations[chain.clavicle] = pose.rotations[chain.clavicle]
    return out


def place_clavicles_floats(clavicles, pose, targets, recruit=True):
    """`place_clavicles_single` on a `skeleton.FloatPose` (in place; targets {side: 3-tuple}):
    the live path, reading the transforms the pose has computed already."""
    mul, cmul, rot, norm = quat.multiply_tuple, quat.conjugate_multiply_tuple, quat.rotate_tuple, quat.normalize_tuple
    out, frames = {}, {}
    world = pose.world
    for side, chain in clavicles.items():
        target = targets.get(side)
        if target is None:
            continue
        fast = chain._fast
        pivot, clavicle_rot = world(chain.clavicle)
        px, py, pz = pivot
        sx, sy, sz = world(chain.upper_arm)[0]
        chest_rot = world(fast["chest"])[1]
        # the body's axes this frame: the chest's rotation as a matrix, applied to each
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = _matrix_tuple(chest_rot)
        a0, a1, a2 = fast["up"]
        upx, upy, upz = m00 * a0 + m01 * a1 + m02 * a2, m10 * a0 + m11 * a1 + m12 * a2, m20 * a0 + m21 * a1 + m22 * a2
        a0, a1, a2 = fast["forward"]
        fwx, fwy, fwz = m00 * a0 + m01 * a1 + m02 * a2, m10 * a0 + m11 * a1 + m12 * a2, m20 * a0 + m21 * a1 + m22 * a2
        a0, a1, a2 = fast["outward"]
        otx, oty, otz = m00 * a0 + m01 * a1 + m02 * a2, m10 * a0 + m11 * a1 + m12 * a2, m20 * a0 + m21 * a1 + m22 * a2
        hx, hy, hz = target[0] - sx, target[1] - sy, target[2] - sz
        distance = math.sqrt(hx * hx + hy * hy + hz * hz)
        along_up = hx * upx + hy * upy + hz * upz
        along_forward = hx * fwx + hy * fwy + hz * fwz
        along_out = hx * otx + hy * oty + hz * otz
        extension = _smoothstep_scalar((distance / chain.reach - EXTENSION_START) / (EXTENSION_FULL - EXTENSION_START))
        horizontal = math.hypot(along_forward, along_out)
        height = math.atan2(along_up, horizontal)
        elevation = min(max(ELEVATION_GAIN * height, 0.0), ELEVATION_MAX) * extension
        front = math.atan2(along_forward, along_out)
        ahead = _smoothstep_scalar(along_forward / max(FRONT_FADE * horizontal, 1e-12))
        level = _smoothstep_scalar(horizontal / max(distance, 1e-12))
        protraction = min(max(PROTRACTION_GAIN * front, 0.0), PROTRACTION_MAX) * extension * level * ahead
        turn = mul(_rotation_tuple((oty * fwz - otz * fwy, otz * fwx - otx * fwz, otx * fwy - oty * fwx), protraction),
                   _rotation_tuple((oty * upz - otz * upy, otz * upx - otx * upz, otx * upy - oty * upx), elevation))
        arm = rot(turn, (sx - px, sy - py, sz - pz))
        recruited = 0.0
        short = False
        if recruit:
            a0, a1, a2 = fast["rest_direction"]
            rest_dot = (arm[0] * (m00 * a0 + m01 * a1 + m02 * a2) + arm[1] * (m10 * a0 + m11 * a1 + m12 * a2)
                        + arm[2] * (m20 * a0 + m21 * a1 + m22 * a2))
            used = math.acos(min(max(rest_dot / max(_norm(arm), 1e-12), -1.0), 1.0))
            point = (px + arm[0], py + arm[1], pz + arm[2])
            axis, recruited, short = _reach_turn_scalar(pivot, point, target, chain.reach * REACH_SHARE,
                                                        max(RECRUIT_MAX - used, 0.0))
            if recruited > 0.0:
                turn = mul(_rotation_tuple(axis, recruited), turn)
        base = mul(chest_rot, fast["rest_rotation"])
        turned = mul(turn, clavicle_rot)
        _store(pose.rotations, chain.clavicle, norm(cmul(base, turned)))
        out[side] = (elevation + protraction, recruited, short)
        frames[chain.clavicle] = (pivot, turned)
    # the clavicles turned about their heads: what hangs from them is computed afresh
    for clavicle, frame in frames.items():
        pose.moved(clavicle, frame)
    return out


def _matrix_tuple(q):
    """The rotation matrix of a unit quaternion (w, x, y, z), row by row, as 9 floats."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


# ---------------------------------------------------------------------------------------
# Trunk lean: the last reach a body lends before the arm's closest pose
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TrunkLean:
    """The joint the trunk leans at (the lowest spine joint: everything above it turns
    rigidly) and the head, which keeps its tracked world orientation while the trunk leans."""

    skeleton: Skeleton
    joint: int
    head: int
    _joints: np.ndarray = field(repr=False)

    @classmethod
    def from_spine(cls, spine_chain, clavicles):
        """The lean of a `spine.SpineChain` (at its first joint) for these clavicles' arms."""
        sk = spine_chain.skeleton
        joints = set(int(j) for j in sk.chain(spine_chain.head))
        for chain in clavicles.values():
            joints |= set(int(j) for j in chain._joints)
        return cls(sk, int(spine_chain.spine[0]), int(spine_chain.head), np.array(sorted(joints), dtype=np.int64))


def _reach_turn(pivot, point, target, reach, budget):
    """The smallest turn (axis (F, 3), angle (F,)) about `pivot` bringing `point` within
    `reach` of `target`, at most `budget` rad; angle 0 where it already is (law of cosines)."""
    arm = point - pivot
    to_target = target - pivot
    span = np.linalg.norm(arm, axis=-1)
    distance = np.linalg.norm(to_target, axis=-1)
    short = np.linalg.norm(target - point, axis=-1) > reach
    psi = np.arccos(np.clip(np.sum(arm * to_target, axis=-1) / np.maximum(span * distance, 1e-12), -1.0, 1.0))
    need = (distance ** 2 + span ** 2 - reach ** 2) / np.maximum(2.0 * distance * span, 1e-12)
    goal = np.where(need >= 1.0, 0.0, np.arccos(np.clip(need, -1.0, 1.0)))
    axis = np.cross(arm, to_target)
    ok = short & (np.linalg.norm(axis, axis=-1) > 1e-12)
    return _unit_rows(np.where(ok[:, None], axis, [0.0, 0.0, 1.0])), np.where(ok, np.clip(psi - goal, 0.0, budget), 0.0)


def _reach_turn_scalar(pivot, point, target, reach, budget):
    """`_reach_turn` for one frame on float 3-tuples: (axis, angle, still out of reach after
    the turn)."""
    gap = (target[0] - point[0], target[1] - point[1], target[2] - point[2])
    if _norm(gap) <= reach:
        return (0.0, 0.0, 1.0), 0.0, False
    arm = (point[0] - pivot[0], point[1] - pivot[1], point[2] - pivot[2])
    to_target = (target[0] - pivot[0], target[1] - pivot[1], target[2] - pivot[2])
    span, distance = _norm(arm), _norm(to_target)
    axis = _cross(arm, to_target)
    if _norm(axis) <= 1e-12:
        return (0.0, 0.0, 1.0), 0.0, True
    psi = math.acos(min(max(_dotv(arm, to_target) / max(span * distance, 1e-12), -1.0), 1.0))
    need = (distance * distance + span * span - reach * reach) / max(2.0 * distance * span, 1e-12)
    goal = 0.0 if need >= 1.0 else math.acos(min(max(need, -1.0), 1.0))
    wanted = max(psi - goal, 0.0)
    # short of the budget, the target ends exactly at reach; at the budget it may stay out
    return axis, min(wanted, budget), wanted > budget


def lean_trunk(lean, clavicles, rotations, translations, targets, limit=TRUNK_RECRUIT_MAX):
    """Lean the trunk of poses (F, J, 4) in place, side after side, toward a wrist target
    the clavicle left beyond the arm's reach, by at most `limit` per side, the head keeping
    its world orientation. Returns {side: lean angle (F,)} (rad)."""
    sk = lean.skeleton
    out = {}
    head_parent = int(sk.parents[lean.head])
    for side, chain in clavicles.items():
        if side not in targets:
            continue
        pos, rot = sk.fk(rotations, translations, joints=lean._joints)
        target = np.asarray(targets[side], dtype=float)
        valid = np.all(np.isfinite(target), axis=-1)
        target = np.where(valid[:, None], target, pos[:, chain.upper_arm])     # no target: no lean
        axis, angle = _reach_turn(pos[:, lean.joint], pos[:, chain.upper_arm], target,
                                  chain.reach * REACH_SHARE, limit)
        out[side] = angle
        if not np.any(angle > 0.0):
            continue
        turn = _axis_rotation(axis, angle)
        parent = int(sk.parents[lean.joint])
        base = quat.multiply(rot[:, parent], sk.rest_rotations[lean.joint]) if parent >= 0 else \
            np.broadcast_to(sk.rest_rotations[lean.joint], rot[:, 0].shape)
        rotations[:, lean.joint] = quat.hemisphere_align(quat.normalize(
            quat.multiply(quat.conjugate(base), quat.multiply(turn, rot[:, lean.joint]))), rotations[:, lean.joint])
        # the head's parent turned with the trunk; the head keeps its world rotation
        head_base = quat.multiply(quat.multiply(turn, rot[:, head_parent]), sk.rest_rotations[lean.head])
        rotations[:, lean.head] = quat.hemisphere_align(quat.normalize(
            quat.multiply(quat.conjugate(head_base), rot[:, lean.head])), rotations[:, lean.head])
    return out


def lean_trunk_single(lean, clavicles, rotations, translations, targets, limit=TRUNK_RECRUIT_MAX):
    """`lean_trunk` for one pose (J, 4) in place, on floats."""
    pose = FloatPose.from_arrays(lean.skeleton, rotations, translations, lean._joints.tolist())
    out = lean_trunk_floats(lean, clavicles, pose, {side: tuple(float(c) for c in target)
                                                    for side, target in targets.items()}, limit)
    for j in (lean.joint, lean.head):
        rotations[j] = pose.rotations[j]
    return out


def lean_trunk_floats(lean, clavicles, pose, targets, limit=TRUNK_RECRUIT_MAX):
    """`lean_trunk_single` on a `skeleton.FloatPose` in place (targets {side: 3-tuple})."""
    mul, conj, norm = quat.multiply_tuple, quat.conjugate_tuple, quat.normalize_tuple
    sk = lean.skeleton
    out = {}
    head_parent = int(sk.parents[lean.head])
    world = pose.world
    for side, chain in clavicles.items():
        target = targets.get(side)
        if target is None:
            continue
        pivot = world(lean.joint)[0]
        point = world(chain.upper_arm)[0]
        axis, angle, _short = _reach_turn_scalar(pivot, point, target, chain.reach * REACH_SHARE, limit)
        out[side] = angle
        if angle <= 0.0:
            continue
        turn = _rotation_tuple(axis, angle)
        parent = int(sk.parents[lean.joint])
        rest_r = tuple(float(c) for c in sk.rest_rotations[lean.joint])
        lean_rot, head_parent_rot, head_rot = world(lean.joint)[1], world(head_parent)[1], world(lean.head)[1]
        base = mul(world(parent)[1], rest_r) if parent >= 0 else rest_r
        _store(pose.rotations, lean.joint, norm(mul(conj(base), mul(turn, lean_rot))))
        head_base = mul(mul(turn, head_parent_rot), tuple(float(c) for c in sk.rest_rotations[lean.head]))
        _store(pose.rotations, lean.head, norm(mul(conj(head_base), head_rot)))
        pose.moved(lean.joint)
    return out


def _store(rotations, joint, q):
    """Write quaternion q into rotations[joint], on the hemisphere of what was there."""
    old = rotations[joint]
    if q[0] * old[0] + q[1] * old[1] + q[2] * old[2] + q[3] * old[3] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    rotations[joint] = q
