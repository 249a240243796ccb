"""Planted feet: both legs solved by analytic two-bone IK when the root moves (issue 14).

The paper's mapping tracks the upper body only; the root follows the spine tracker, so
when the performer squats or leans, the rig's root drops and tilts and legs left at rest
would sink through the floor. Here each leg (thigh -> shin -> foot; a toe below keeps its
rest pose) is solved in closed form every frame so that the ankle stays where
the foot was planted, the sole flat on the floor, the knee bending forward (in the plane
of the pelvis's and the foot's front), the leg never stretched past a soft limit.

Feet stay planted while the root travels; a foot is re-planted under the body (a step)
only when the root has travelled more than `step_distance` from where it stood when the
foot was planted, or turned more than `step_turn`: feet never slide frame by frame.

`LegChain.from_bone_map(skeleton, bone_map, side)` builds one leg once (roles
``thigh.L``, ``shin.L``, ``foot.L``: `body.LEG_ROLES`; `legs_from_bone_map` both legs);
`plant_feet(legs, state, root_positions, root_rotations, rest_root_rotation)` walks the
feet along a batch of frames; `solve_legs(legs, rotations, translations, ankles, feet)`
writes the legs into poses (F, J, 4) in place. `plant_feet_single` / `solve_legs_single`
are their twins for one live frame on Python floats (numpy's per-call overhead would cost
ten times the arithmetic; `solve_legs_floats`, on a `skeleton.FloatPose`, is what the
live mapper runs); the mapping tests hold `map` and `map_batch` equal.
Armature space, metres, Z up, the body facing `body_forward` at rest (Blender's -Y by
default). Pure numpy.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .body import SIDES
from .errors import SolverError
from .ik_scalar import _frame_quat
from .skeleton import FloatPose, Skeleton

# A leg never straightens beyond this share of its length (or its rest extension, when the
# rig's legs are straighter at rest): past it the ankle follows a soft (exponential)
# approach to full extension, so a rising root lifts the foot smoothly instead of snapping
# the knee straight (the "soft IK" of animation rigs).
SOFT_EXTENSION = 0.98
# Re-plant a foot when the root has travelled this far (m, along the floor) or turned this
# much since the foot was planted.
STEP_DISTANCE = 0.30
STEP_TURN = math.radians(45.0)


def _unit(v, label):
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if not (math.isfinite(n) and n > 1e-9):
        raise SolverError(f"{label} must be a non-zero finite vector")
    return v / n


@dataclass(frozen=True, eq=False)
class LegChain:
    """One leg of one rig, precomputed: joint indices, lengths, rest frames, the knee hinge."""

    skeleton: Skeleton
    side: str
    thigh: int
    shin: int
    foot: int
    upper_length: float
    lower_length: float
    root: int
    thigh_frame_T: np.ndarray      # rows: (shin offset dir, hinge, cross) in the thigh's frame
    shin_frame_T: np.ndarray       # the same for the shin (foot offset dir, hinge, cross)
    rest_ankle: np.ndarray         # the foot joint's rest position from the root's, armature axes
    rest_ankle_height: float       # the foot joint's rest height above the floor (z = 0)
    soft_start: float              # hip-ankle distance where the soft limit begins (>= the rest one)
    rest_foot_rotation: np.ndarray # the foot's rest world rotation
    forward: np.ndarray            # the body's front at rest, armature space
    body_forward: np.ndarray       # the same in the root's local frame (the pelvis's front)
    up: np.ndarray
    _joints: np.ndarray = field(repr=False)
    _fast: dict = field(init=False, repr=False)

    def __post_init__(self):
        sk = self.skeleton
        tup = lambda v: tuple(float(c) for c in v)
        object.__setattr__(self, "_fast", {
            "parent": int(sk.parents[self.thigh]),
            # what a solve reads of a pose: the joints down to the hip, and the leg's own bones
            "read": frozenset(int(j) for j in self._joints) | {self.thigh, self.shin, self.foot},
            "rest_r_t": tup(sk.rest_rotations[self.thigh]), "rest_r_s": tup(sk.rest_rotations[self.shin]),
            "rest_r_f": tup(sk.rest_rotations[self.foot]),
            "thigh_frame_q": tup(quat.from_matrix(self.thigh_frame_T)),
            "shin_frame_q": tup(quat.from_matrix(self.shin_frame_T)),
            "rest_ankle": tup(self.rest_ankle), "rest_foot_rotation": tup(self.rest_foot_rotation),
            "rest_foot_inverse": tup(quat.conjugate(self.rest_foot_rotation)),
            "forward": tup(self.forward), "body_forward": tup(self.body_forward), "up": tup(self.up),
        })

    @property
    def bones(self):
        return (self.thigh, self.shin, self.foot)

    @classmethod
    def from_bone_map(cls, skeleton, bone_map, side, root=None, body_forward=(0.0, -1.0, 0.0),
                      up=(0.0, 0.0, 1.0)):
        """The leg of `side` named by a DemoBlend bone map (roles thigh/shin/foot.{side})."""
        if side not in SIDES:
            raise SolverError(f"side must be 'L' or 'R', got {side!r}")
        try:
            names = [bone_map[f"{role}.{side}"] for role in ("thigh", "shin", "foot")]
        except KeyError as missing:
            raise SolverError(f"the bone map has no bone for role {missing.args[0]}") from None
        if not all(names):
            raise SolverError(f"the bone map has no bones for the {side} leg")
        root = skeleton.index(root if root is not None else bone_map["root"])
        return cls.build(skeleton, *names, side=side, root=root, body_forward=body_forward, up=up)

    @classmethod
    def build(cls, skeleton, thigh, shin, foot, side, root, body_forward=(0.0, -1.0, 0.0), up=(0.0, 0.0, 1.0)):
        t, s, f = (skeleton.index(b) for b in (thigh, shin, foot))
        names = skeleton.names
        if skeleton.parents[s] != t or skeleton.parents[f] != s:
            raise SolverError(f"leg bones '{names[t]}' -> '{names[s]}' -> '{names[f]}' must be parent and child")
        chain = [int(j) for j in skeleton.chain(t)]
        if root not in chain:
            raise SolverError(f"thigh '{names[t]}' is not below the root '{names[root]}'")
        a = float(np.linalg.norm(skeleton.rest_translations[s]))
        b = float(np.linalg.norm(skeleton.rest_translations[f]))
        if a < 1e-6 or b < 1e-6:
            raise SolverError(f"the {side} leg has a zero-length thigh or shin")
        fwd = _unit(body_forward, "body_forward")
        up = _unit(up, "up")
        rest = skeleton.rest_matrices
        hip, knee, ankle = rest[t, :3, 3], rest[s, :3, 3], rest[f, :3, 3]
        # The knee hinge: the leg flexes about the body's left-right axis (knee forward).
        axis = _unit(ankle - hip, f"the {side} leg's hip-to-ankle line")
        knee_dir = fwd - axis * float(np.dot(fwd, axis))
        hinge_world = _unit(np.cross(axis, knee_dir), "the knee hinge")
        t_dir = skeleton.rest_translations[s] / a
        hinge_t = rest[t, :3, :3].T @ hinge_world
        hinge_t = _unit(hinge_t - t_dir * float(np.dot(hinge_t, t_dir)), "the knee hinge")
        s_dir = skeleton.rest_translations[f] / b
        hinge_s = rest[s, :3, :3].T @ hinge_world
        hinge_s = _unit(hinge_s - s_dir * float(np.dot(hinge_s, s_dir)), "the knee hinge")
        thigh_frame = np.stack((t_dir, hinge_t, np.cross(t_dir, hinge_t)), axis=-1)
        shin_frame = np.stack((s_dir, hinge_s, np.cross(s_dir, hinge_s)), axis=-1)
        root_rot = quat.from_matrix(rest[root, :3, :3])
        root_pos = rest[root, :3, 3]
        rest_ankle = ankle - root_pos
        foot_rot = quat.from_matrix(rest[f, :3, :3])
        joints = np.array(sorted(chain), dtype=np.int64)      # FK up to the hip is all a solve reads
        return cls(skeleton, side, t, s, f, a, b, root, thigh_frame.T.copy(), shin_frame.T.copy(),
                   rest_ankle, float(ankle @ up), max(SOFT_EXTENSION * (a + b), float(np.linalg.norm(ankle - hip))),
                   foot_rot, fwd, quat.rotate(quat.conjugate(root_rot), fwd), up,
                   joints)


def legs_from_bone_map(skeleton, bone_map, root=None, body_forward=(0.0, -1.0, 0.0), up=(0.0, 0.0, 1.0)):
    """{side: LegChain} for every side whose thigh, shin and foot the bone map names."""
    legs = {}
    for side in SIDES:
        if all(bone_map.get(f"{role}.{side}") for role in ("thigh", "shin", "foot")):
            legs[side] = LegChain.from_bone_map(skeleton, bone_map, side, root=root, body_forward=body_forward, up=up)
    return legs


def _heading(rotations, up):
    """The turn about `up` of rotations (..., 4) (their twist about up)."""
    along = rotations[..., 1:] @ up
    twist = np.concatenate((rotations[..., :1], along[..., None] * up), axis=-1)
    n = np.linalg.norm(twist, axis=-1, keepdims=True)
    return np.where(n > 1e-9, twist / np.where(n > 1e-9, n, 1.0), quat.IDENTITY)


@dataclass
class FootState:
    """Where each foot is planted: {side: (ankle, heading, root position at the plant)}, float
    tuples (3, 4, 3), shared by the batch and the single-frame paths."""

    planted: dict = field(default_factory=dict)

    def reset(self):
        self.planted = {}


def plant_feet(legs, state, root_positions, root_rotations, rest_root_rotation, floor_height=0.0,
               step_distance=STEP_DISTANCE, step_turn=STEP_TURN):
    """Ankle targets {side: (F, 3)} and foot rotations {side: (F, 4)} along F frames.

    A foot planted before (in `state`) stays where it is until the root has moved
    `step_distance` along the floor, or turned `step_turn`, since it was planted; then (and
    on the first frame) it is planted under the body: the rest ankle carried by the root's
    position and heading, at its rest height above the floor, its sole flat. `state` is
    updated to the last frame. rest_root_rotation: the root's rest world rotation (its
    heading at rest is the feet's).
    """
    root_positions = np.asarray(root_positions, dtype=float)
    root_rotations = np.asarray(root_rotations, dtype=float)
    n = root_positions.shape[0]
    ankles, feet = {}, {}
    if not legs:
        return ankles, feet
    up = next(iter(legs.values())).up
    rest_heading = _heading(np.asarray(rest_root_rotation, float), up)
    turn = quat.multiply(_heading(root_rotations, up), quat.conjugate(rest_heading))   # (F, 4)
    flat = lambda v: v - np.outer(v @ up, up) if v.ndim == 2 else v - up * float(v @ up)
    for side, leg in legs.items():
        home = root_positions + quat.rotate(turn, leg.rest_ankle)
        home = flat(home) + up * (floor_height + leg.rest_ankle_height)
        out_a = np.empty((n, 3))
        out_q = np.empty((n, 4))
        start = 0
        planted = state.planted.get(side)
        while start < n:
            if planted is None:
                planted = (tuple(home[start].tolist()), tuple(turn[start].tolist()),
                           tuple(root_positions[start].tolist()))
            ankle, heading, stood = (np.array(v) for v in planted)
            moved = np.linalg.norm(flat(root_positions[start:] - stood), axis=-1)
            turned = 2.0 * np.arccos(np.clip(np.abs(turn[start:] @ heading), 0.0, 1.0))
            away = np.flatnonzero((moved > step_distance) | (turned > step_turn))
            stop = n if not len(away) else start + int(away[0])
            out_a[start:stop] = ankle
            out_q[start:stop] = quat.multiply(heading, leg.rest_foot_rotation)
            if stop < n:
                planted = (tuple(home[stop].tolist()), tuple(turn[stop].tolist()), tuple(root_positions[stop].tolist()))
            start = stop
        state.planted[side] = planted
        ankles[side], feet[side] = out_a, out_q
    return ankles, feet


def solve_legs(legs, rotations, translations, ankles, feet):
    """Write each leg of poses `rotations` (F, J, 4) (root placed; `translations` (F, J, 3))
    in place so its ankle is on `ankles[side]` (F, 3) and its foot takes `feet[side]` (F, 4)
    (world rotations), the knee forward; returns {side: reached ankle positions (F, 3)}."""
    out = {}
    for side, leg in legs.items():
        sk = leg.skeleton
        pos, rot = sk.fk(rotations, translations, joints=leg._joints)
        parent = int(sk.parents[leg.thigh])
        H = pos[:, leg.thigh]
        base_t = quat.multiply(rot[:, parent], sk.rest_rotations[leg.thigh])
        target = ankles[side]
        a, b = leg.upper_length, leg.lower_length
        D = target - H
        d_raw = np.linalg.norm(D, axis=-1)
        n = D / np.maximum(d_raw, 1e-9)[:, None]
        full = a + b
        soft = min(leg.soft_start, full * (1.0 - 1e-6))
        over = np.maximum(d_raw - soft, 0.0)
        d = np.where(d_raw > soft, soft + (full - soft) * (1.0 - np.exp(-over / (full - soft))), d_raw)
        d = np.clip(d, abs(a - b) + 1e-6, full * (1.0 - 1e-9))
        c = (a * a - b * b + d * d) / (2.0 * d)
        r = np.sqrt(np.maximum(a * a - c * c, 0.0))
        # the knee goes toward the front of the pelvis and of the foot, whichever is defined
        fwd = quat.rotate(rot[:, leg.root], leg.body_forward) + quat.rotate(
            quat.multiply(feet[side], quat.conjugate(leg.rest_foot_rotation)), leg.forward)
        u = fwd - (np.sum(fwd * n, axis=-1))[:, None] * n
        un = np.linalg.norm(u, axis=-1, keepdims=True)
        u = np.where(un > 1e-6, u / np.maximum(un, 1e-12), _any_perpendicular(n))
        K = H + n * c[:, None] + u * r[:, None]
        A = H + n * d[:, None]
        hinge = np.cross(n, u)
        e_dir = (K - H) / a
        f_dir = (A - K) / b
        Qt = quat.from_matrix(np.stack((e_dir, hinge, np.cross(e_dir, hinge)), axis=-1) @ leg.thigh_frame_T)
        Qs = quat.from_matrix(np.stack((f_dir, hinge, np.cross(f_dir, hinge)), axis=-1) @ leg.shin_frame_T)
        q_t = quat.multiply(quat.conjugate(base_t), Qt)
        q_s = quat.multiply(quat.conjugate(quat.multiply(Qt, sk.rest_rotations[leg.shin])), Qs)
        q_f = quat.multiply(quat.conjugate(quat.multiply(Qs, sk.rest_rotations[leg.foot])), feet[side])
        new = quat.normalize(np.stack((q_t, q_s, q_f), axis=1))
        bones = list(leg.bones)
        rotations[:, bones] = quat.hemisphere_align(new, rotations[:, bones])
        out[side] = A
    return out


def _any_perpendicular(n):
    """A unit vector perpendicular to each row of n (F, 3)."""
    x = np.cross(n, np.array([1.0, 0.0, 0.0]))
    y = np.cross(n, np.array([0.0, 1.0, 0.0]))
    pick = np.linalg.norm(x, axis=-1, keepdims=True) > 0.5
    v = np.where(pick, x, y)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------
# One frame on Python floats (the live path): the same math as above
# ---------------------------------------------------------------------------------------


def plant_feet_single(legs, state, root_position, root_rotation, rest_root_rotation, floor_height=0.0,
                      step_distance=STEP_DISTANCE, step_turn=STEP_TURN):
    """`plant_feet` for one frame: {side: ankle (3-tuple)}, {side: foot rotation (4-tuple)}."""
    ankles, feet = {}, {}
    if not legs:
        return ankles, feet
    mul, conj, rot = quat.multiply_tuple, quat.conjugate_tuple, quat.rotate_tuple
    up = next(iter(legs.values()))._fast["up"]
    px, py, pz = root_position.tolist() if isinstance(root_position, np.ndarray) else root_position
    rest_heading = quat.twist_tuple(tuple(rest_root_rotation), up)
    q = root_rotation.tolist() if isinstance(root_rotation, np.ndarray) else root_rotation
    turn = mul(quat.twist_tuple(quat.normalize_tuple(q), up), conj(rest_heading))
    for side, leg in legs.items():
        fast = leg._fast
        planted = state.planted.get(side)
        replant = planted is None
        if not replant:
            _ankle, heading, stood = planted
            mx, my, mz = px - stood[0], py - stood[1], pz - stood[2]
            along = mx * up[0] + my * up[1] + mz * up[2]
            mx, my, mz = mx - along * up[0], my - along * up[1], mz - along * up[2]
            dot = abs(turn[0] * heading[0] + turn[1] * heading[1] + turn[2] * heading[2] + turn[3] * heading[3])
            turned = 2.0 * math.acos(min(max(dot, 0.0), 1.0))
            replant = math.sqrt(mx * mx + my * my + mz * mz) > step_distance or turned > step_turn
        if replant:
            o = rot(turn, fast["rest_ankle"])
            hx, hy, hz = px + o[0], py + o[1], pz + o[2]
            lift = floor_height + leg.rest_ankle_height - (hx * up[0] + hy * up[1] + hz * up[2])
            planted = ((hx + up[0] * lift, hy + up[1] * lift, hz + up[2] * lift), turn, (px, py, pz))
            state.planted[side] = planted
        ankles[side] = planted[0]
        feet[side] = mul(planted[1], fast["rest_foot_rotation"])
    return ankles, feet


def solve_legs_single(legs, rotations, translations, ankles, feet):
    """`solve_legs` for one pose (J, 4) in place, on floats; returns {side: ankle (3,)}."""
    if not legs:
        return {}
    read = sorted(set().union(*(leg._fast["read"] for leg in legs.values())))
    pose = FloatPose.from_arrays(next(iter(legs.values())).skeleton, rotations, translations, read)
    out = solve_legs_floats(legs, pose, ankles, feet)
    for leg in legs.values():
        for j in leg.bones:
            rotations[j] = pose.rotations[j]
    return {side: np.array(ankle) for side, ankle in out.items()}


def solve_legs_floats(legs, pose, ankles, feet):
    """`solve_legs_single` on a `skeleton.FloatPose` in place (the live path); returns {side:
    the ankle reached (3-tuple)}."""
    mul, cmul, rot, norm = quat.multiply_tuple, quat.conjugate_multiply_tuple, quat.rotate_tuple, quat.normalize_tuple
    out = {}
    rows = pose.rotations
    world = pose.world
    for side, leg in legs.items():
        fast = leg._fast
        hx, hy, hz = world(leg.thigh)[0]
        base_t = mul(world(fast["parent"])[1], fast["rest_r_t"])
        tx, ty, tz = ankles[side]
        a, b = leg.upper_length, leg.lower_length
        dx, dy, dz = tx - hx, ty - hy, tz - hz
        d_raw = math.sqrt(dx * dx + dy * dy + dz * dz)
        k = 1.0 / max(d_raw, 1e-9)
        nx, ny, nz = dx * k, dy * k, dz * k
        full = a + b
        soft = min(leg.soft_start, full * (1.0 - 1e-6))
        d = soft + (full - soft) * (1.0 - math.exp(-(d_raw - soft) / (full - soft))) if d_raw > soft else d_raw
        d = min(max(d, abs(a - b) + 1e-6), full * (1.0 - 1e-9))
        c = (a * a - b * b + d * d) / (2.0 * d)
        r = math.sqrt(max(a * a - c * c, 0.0))
        foot = feet[side]
        f1 = rot(world(leg.root)[1], fast["body_forward"])
        f2 = rot(mul(foot, fast["rest_foot_inverse"]), fast["forward"])
        fx, fy, fz = f1[0] + f2[0], f1[1] + f2[1], f1[2] + f2[2]
        along = fx * nx + fy * ny + fz * nz
        ux, uy, uz = fx - along * nx, fy - along * ny, fz - along * nz
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        if un > 1e-6:
            ux, uy, uz = ux / un, uy / un, uz / un
        else:
            ux, uy, uz = _any_perpendicular(np.array([(nx, ny, nz)]))[0].tolist()
        # the knee and ankle relative to the hip, then the bones' directions
        kx, ky, kz = nx * c + ux * r, ny * c + uy * r, nz * c + uz * r
        ax, ay, az = nx * d, ny * d, nz * d
        hinge = (ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux)
        Qt = _frame_quat((kx / a, ky / a, kz / a), hinge, fast["thigh_frame_q"])
        Qs = _frame_quat(((ax - kx) / b, (ay - ky) / b, (az - kz) / b), hinge, fast["shin_frame_q"])
        for j, q in zip(leg.bones, (norm(cmul(base_t, Qt)), norm(cmul(mul(Qt, fast["rest_r_s"]), Qs)),
                                    norm(cmul(mul(Qs, fast["rest_r_f"]), foot)))):
            old = rows[j]
            if q[0] * old[0] + q[1] * old[1] + q[2] * old[2] + q[3] * old[3] < 0.0:
                q = (-q[0], -q[1], -q[2], -q[3])
            rows[j] = q
        pose.moved(leg.thigh)
        out[side] = (hx + ax, hy + ay, hz + az)
    return out
