"""Analytic arm IK with a swivel angle and torso avoidance (Tolani et al. 2000; Kallmann 2008).

The live mapping (paper §3) drives each arm from one tracked wrist: shoulder–elbow–wrist
are solved in closed form, the elbow's swivel about the shoulder–wrist axis starts low
(elbow down, slightly out) and is swung outward until the upper arm and forearm clear a
capsule around the torso, and the result is written as LOCAL pose rotations of the rig's
own upper arm, forearm and hand bones (Blender `rotation_quaternion`, the convention of
`skeleton.py`), so it lands on any rig whatever its bone axes, rolls and rest pose.

This module holds the chain, the torso proxy, the solutions and the vectorised solver;
the one-pose solver on Python floats, the same math, is `ik_scalar.solve_arm`.

Public API
----------
``ArmChain.from_skeleton(skeleton, upper_arm, forearm, hand, side=None, torso=None, ...)``
    Everything about one arm that does not change per frame (indices, lengths, rest
    offsets, the elbow hinge axis, the torso capsule), built once.
    ``ArmChain.from_bone_map(skeleton, bone_map, side)`` does the same from a DemoBlend
    bone map (roles ``upper_arm.L``, ``forearm.L``, ``hand.L``, ...).
``TorsoCapsule``
    The body proxy: a segment between two points fixed to two bones of the spine (so it
    bends and turns with the spine) and a radius. ``TorsoCapsule.from_skeleton`` derives
    it from the rig; pass your own to override.
``ik_scalar.solve_arm(chain, rotations, target_position, target_rotation=None,
translations=None, swivel=None, avoid_torso=True) -> ArmSolution``
    One pose. ``rotations`` (J, 4) / ``translations`` (J, 3) or None are the whole current
    pose (local, Blender channels); only the arm's ancestors are read (spine, clavicle),
    nothing is modified. ``target_position`` is the wrist (the hand bone's head) and
    ``target_rotation`` the hand bone's rotation, both in armature space; with None the
    hand keeps its current local rotation. ``swivel`` overrides the starting swivel angle
    (radians). Pure Python floats inside: no numpy per-call overhead (about 40 µs per
    arm on the sample rig; `tests/benchmarks/bench_ik.py`).
``solve_arm_batch(chain, rotations, target_positions, target_rotations=None,
translations=None, swivel=None, avoid_torso=True, sequence=True) -> ArmBatchSolution``
    F poses at once, vectorised (about 15 µs per frame for long clips); ``rotations``
    (F, J, 4) or one (J, 4) pose for all targets; ``swivel`` a scalar or (F,). With
    ``sequence`` the output quaternions are sign-continuous along F, else each is on the
    hemisphere of the bone's rotation in ``rotations``. Equals `ik_scalar.solve_arm` per frame.
``ArmSolution`` / ``ArmBatchSolution``
    ``rotations`` ((3, 4) / (F, 3, 4): upper arm, forearm, hand local quaternions),
    ``bones`` (their joint indices), ``swivel_angle``, ``reached`` (the wrist is on the
    target within ``chain.reach_tolerance``; otherwise the arm is in the closest reachable
    pose, straight toward the target), ``elbow_position``, ``wrist_position``,
    ``target_error`` (m), ``clearance`` (m from the torso capsule surface, < 0 = inside).
    ``pose(rotations)`` returns a copy of a full pose with the three bones written;
    ``write(rotations)`` writes them in place.

Conventions (armature space, metres, Z up, the character faces -Y by default)
------------------------------------------------------------------------------
The swivel angle φ places the elbow at ``E = C + r (cos φ u + sin φ v)`` on the circle of
possible elbows (centre C on the shoulder–wrist axis n). ``u`` is the world down vector
projected onto the plane ⟂ n, blended toward the body's back (near-down n) or front
(near-up n) so it stays defined when the arm points straight down or up; ``v = ±n × u``
with the sign chosen per side so that a positive φ always swings the elbow outward.
φ = 0 is "elbow as low as possible".

The upper arm is turned so that the rig's elbow hinge axis (from the rest pose's bend, or
for a straight rest arm the axis that flexes the forearm toward the body's front;
``elbow_axis`` overrides it) is normal to the shoulder–elbow–wrist plane: that is the roll
a rig's elbow is built for, and it varies continuously with φ. The forearm bends about the
same hinge and then takes ``forearm_twist`` (default all) of the hand's twist about the
forearm axis (pronation lives in the forearm, not in the wrist); the hand takes the target
orientation exactly. The forearm's and hand's own `location` channels are taken as zero.

Swivel from the evidence (issue 14): with ``swivel_distance_gain`` the default swings out
by ``gain (1 - d / (a + b))`` as the hand comes in toward the shoulder (d the shoulder–
wrist distance). With ``hand_swivel_weight`` > 0 and a hand target rotation, the
starting φ then moves from that default toward ``φ_hand = atan2(-h·v, -h·u)``,
the elbow on the circle farthest back along ``h``, the direction the forearm would point
for a straight wrist given the hand's orientation (the least wrist deviation). The step
is ``w |h⊥n| (1 + cos Δ)/2 · Δ`` with Δ = φ_hand - φ_default wrapped to (-π, π]: it fades
out when the hand says nothing (its axis along the shoulder–wrist line) and when the
evidence points opposite to the default, so φ stays a continuous function of the target.

Continuity: φ is a continuous function of the target (the torso search refines the first
clear angle by a bracketing root search, not a grid), and so are the rotations, except
near the swivel reference's one singular direction (see `VERTICAL_REFERENCE_BLEND`) and
when the hand turns more than 180 degrees about the forearm from the bent-elbow frame
(the twist takes the short way). Out-of-reach and too-close targets are clamped to
``[|a - b|, a + b]`` (less 1e-9 of the reach) along the shoulder–target line.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .body import ARM_CHAIN, SIDES
from .errors import SolverError
from .skeleton import Skeleton

# Tuning constants, shared by both solvers (this module's batch one and `ik_scalar`'s).
#
# How strongly the swivel reference leans toward the body's back (arm pointing down) or
# front (arm pointing up). 0 would be the plain projected down vector, undefined for a
# vertical arm; 0.6 leaves the one unavoidable singular direction (hairy-ball theorem) at
# about 28 degrees behind straight down, a direction arms seldom take.
VERTICAL_REFERENCE_BLEND = 0.6

# The swivel search swings the elbow outward in steps of this size before refining the
# first clear angle by a bracketing root search (so φ varies continuously with the target).
SWIVEL_STEP = math.radians(10.0)
ROOT_STEPS = 10
GOLDEN_STEPS = 40
INV_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

# Parts of the segments tested against the torso: skip the shoulder joint itself (it sits
# on the torso's edge) and the wrist (a hand may rest on the chest).
UPPER_ARM_TEST_FROM = 0.2
FOREARM_TEST_TO = 0.85

_SIDE_SUFFIXES = {
    "L": (".l", "_l", "-l", " l", "left", ".left", "_left"),
    "R": (".r", "_r", "-r", " r", "right", ".right", "_right"),
}


# ---------------------------------------------------------------------------------------
# Torso proxy
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TorsoCapsule:
    """A capsule around the torso: the segment bottom→top, inflated by `radius` (m).

    Each end point is fixed to a bone: `bottom_offset` is the point in the rest frame of
    joint `bottom_joint` (a joint index), likewise for the top, so the capsule follows the
    current pose of the spine. `from_skeleton` builds the default one.
    """

    bottom_joint: int
    bottom_offset: tuple
    top_joint: int
    top_offset: tuple
    radius: float

    def __post_init__(self):
        try:
            radius = float(self.radius)
        except (TypeError, ValueError):
            radius = float("nan")
        if not (math.isfinite(radius) and radius >= 0.0):
            raise SolverError(f"torso capsule radius must be a non-negative number, got {self.radius!r}")
        for name in ("bottom_offset", "top_offset"):
            v = tuple(float(c) for c in _finite_vector(getattr(self, name), f"torso capsule {name}"))
            object.__setattr__(self, name, v)
        object.__setattr__(self, "bottom_joint", int(self.bottom_joint))
        object.__setattr__(self, "top_joint", int(self.top_joint))
        object.__setattr__(self, "radius", radius)

    @classmethod
    def from_points(cls, skeleton, bottom_joint, bottom_point, top_joint, top_point, radius):
        """A capsule from two REST-pose armature-space points, each fixed to a joint."""
        bj = skeleton.index(bottom_joint)
        tj = skeleton.index(top_joint)
        rest = skeleton.rest_matrices
        offsets = []
        for j, point in ((bj, bottom_point), (tj, top_point)):
            point = _finite_vector(point, "torso capsule point")
            offsets.append(rest[j, :3, :3].T @ (point - rest[j, :3, 3]))
        return cls(bj, offsets[0], tj, offsets[1], float(radius))

    @classmethod
    def from_skeleton(cls, skeleton, upper_arm, radius=None, body_up=(0.0, 0.0, 1.0),
                      radius_share=0.7):
        """The default torso proxy for an arm, derived from the rig's rest pose.

        The axis runs along `body_up` through the chest joint (the upper arm's grandparent,
        e.g. spine_03 above the clavicle), from shoulder height down by 90 % of the arm's
        length; the top is fixed to the chest, the bottom to the ancestor nearest to it
        (the hips), so the capsule leans and bends with the spine. The radius defaults to
        `radius_share` of the shoulder's distance from that axis.
        """
        ui = skeleton.index(upper_arm)
        chain = skeleton.chain(ui)
        if len(chain) < 2:
            raise SolverError(
                f"upper arm '{skeleton.names[ui]}' has no parent bone to carry a torso; "
                f"give a TorsoCapsule explicitly")
        chest = int(chain[-3]) if len(chain) >= 3 else int(chain[-2])
        rest = skeleton.rest_matrices
        up = _unit(_finite_vector(body_up, "body_up"), "body_up")
        shoulder = rest[ui, :3, 3]
        chest_head = rest[chest, :3, 3]
        top = chest_head + up * float(np.dot(shoulder - chest_head, up))
        forearm_children = np.flatnonzero(skeleton.parents == ui)
        arm_length = 0.0
        if forearm_children.size:
            f = int(forearm_children[0])
            arm_length = float(np.linalg.norm(skeleton.rest_translations[f]))
            hand_children = np.flatnonzero(skeleton.parents == f)
            if hand_children.size:
                arm_length += float(np.linalg.norm(skeleton.rest_translations[int(hand_children[0])]))
        if arm_length <= 0.0:
            arm_length = 2.0 * float(np.linalg.norm(shoulder - top))
        bottom = top - up * 0.9 * arm_length
        ancestors = [int(j) for j in chain[:-1]]
        bottom_joint = min(ancestors, key=lambda j: float(np.linalg.norm(rest[j, :3, 3] - bottom)))
        if radius is None:
            lateral = shoulder - top
            lateral = lateral - up * float(np.dot(lateral, up))
            radius = radius_share * float(np.linalg.norm(lateral))
        return cls.from_points(skeleton, bottom_joint, bottom, chest, top, radius)

    def to_dict(self, skeleton=None):
        """A JSON-able dict; with a skeleton, joints are stored by name."""
        name = (lambda j: skeleton.names[j]) if skeleton is not None else (lambda j: j)
        return {"bottom_joint": name(self.bottom_joint), "bottom_offset": list(self.bottom_offset),
                "top_joint": name(self.top_joint), "top_offset": list(self.top_offset),
                "radius": self.radius}

    @classmethod
    def from_dict(cls, data, skeleton=None):
        """The inverse of to_dict (joints by name need the skeleton)."""
        joint = (lambda j: skeleton.index(j)) if skeleton is not None else int
        try:
            return cls(joint(data["bottom_joint"]), data["bottom_offset"], joint(data["top_joint"]),
                       data["top_offset"], data["radius"])
        except KeyError as missing:
            raise SolverError(f"torso capsule is missing {missing.args[0]}") from None


# ---------------------------------------------------------------------------------------
# The chain
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ArmChain:
    """One arm of one skeleton, with everything the solver precomputes once.

    Build it with `from_skeleton` or `from_bone_map`. Fields are read-only; the vectors
    are in the frames named (e.g. `elbow_axis` in the upper arm's local frame).
    """

    skeleton: Skeleton
    side: str
    upper_arm: int
    forearm: int
    hand: int
    upper_length: float
    lower_length: float
    elbow_axis: np.ndarray          # hinge, upper arm local frame, ⟂ the elbow offset
    forearm_elbow_axis: np.ndarray  # the same hinge in the forearm's local frame
    torso: TorsoCapsule
    chest: int
    body_forward: np.ndarray        # the body's front, in the chest's local frame
    world_down: np.ndarray          # armature space
    default_swivel: float
    swivel_search_range: float
    forearm_twist: float
    reach_tolerance: float
    hand_swivel_weight: float = 0.0
    swivel_distance_gain: float = 0.0
    _batch: dict = field(init=False, repr=False)    # arrays for solve_arm_batch
    _single: dict = field(init=False, repr=False)   # float tuples for ik_scalar.solve_arm

    @property
    def bones(self):
        """Joint indices of (upper arm, forearm, hand), the rows of a solution's rotations."""
        return (self.upper_arm, self.forearm, self.hand)

    @property
    def parent(self):
        return int(self.skeleton.parents[self.upper_arm])

    @classmethod
    def from_bone_map(cls, skeleton, bone_map, side, **options):
        """The arm of `side` ('L' or 'R') named by a DemoBlend bone map (role -> bone)."""
        side = _check_side(side)
        try:
            names = [bone_map[f"{role}.{side}"] for role in ARM_CHAIN]
        except KeyError as missing:
            raise SolverError(f"the bone map has no bone for role {missing.args[0]}") from None
        return cls.from_skeleton(skeleton, *names, side=side, **options)

    @classmethod
    def from_skeleton(cls, skeleton, upper_arm, forearm, hand, side=None, torso=None,
                      elbow_axis=None, body_forward=(0.0, -1.0, 0.0), body_up=(0.0, 0.0, 1.0),
                      world_down=(0.0, 0.0, -1.0), default_swivel=math.radians(15.0),
                      swivel_search_range=math.radians(150.0), forearm_twist=1.0,
                      reach_tolerance=1e-6, hand_swivel_weight=0.0, swivel_distance_gain=0.0):
        """Precompute one arm.

        upper_arm, forearm, hand: bone names (or indices); each must be the parent of the
            next. side: 'L' / 'R'; None reads it from the name suffix, else from where the
            shoulder sits relative to the chest. torso: a TorsoCapsule, None = derived from
            the rig. elbow_axis: the elbow hinge in the upper arm's local frame (flexion is
            a positive rotation about it), None = from the rig's rest pose.
            body_forward, body_up: the character's front and up at rest, armature space.
            default_swivel: the starting swivel (rad; elbow low, slightly out).
            swivel_search_range: how far (rad) the elbow may swing outward to clear the
            torso. forearm_twist: share (0..1) of the hand's twist taken by the forearm.
            reach_tolerance: a wrist closer than this (m) to its target counts as reached.
            hand_swivel_weight: how far (0..1) the starting swivel moves from
            `default_swivel` toward the swivel the hand target's orientation implies (the
            elbow for which the wrist is straight, `hand_swivel`); 0 = the low default only.
            swivel_distance_gain: how much (rad) the starting swivel swings outward as the
            hand comes in from full reach to the shoulder (``gain (1 - d / (a + b))``): a
            person's elbow lifts out as the arm folds; 0 = the default at every distance.
        """
        if not isinstance(skeleton, Skeleton):
            raise SolverError("ArmChain needs a solver Skeleton")
        u, f, h = (skeleton.index(b) for b in (upper_arm, forearm, hand))
        names = skeleton.names
        if skeleton.parents[f] != u:
            raise SolverError(f"forearm '{names[f]}' is not a child of upper arm '{names[u]}'")
        if skeleton.parents[h] != f:
            raise SolverError(f"hand '{names[h]}' is not a child of forearm '{names[f]}'")
        if skeleton.parents[u] < 0:
            raise SolverError(f"upper arm '{names[u]}' has no parent (a clavicle or chest bone)")
        elbow_offset = skeleton.rest_translations[f]
        wrist_offset = skeleton.rest_translations[h]
        a = float(np.linalg.norm(elbow_offset))
        b = float(np.linalg.norm(wrist_offset))
        if a < 1e-6:
            raise SolverError(f"upper arm '{names[u]}' has zero length (forearm head on its head)")
        if b < 1e-6:
            raise SolverError(f"forearm '{names[f]}' has zero length (hand head on its head)")
        fwd = _unit(_finite_vector(body_forward, "body_forward"), "body_forward")
        up = _unit(_finite_vector(body_up, "body_up"), "body_up")
        down = _unit(_finite_vector(world_down, "world_down"), "world_down")
        if abs(float(np.dot(fwd, up))) > 0.5:
            raise SolverError("body_forward and body_up must be roughly perpendicular")
        for value, label in ((default_swivel, "default_swivel"), (swivel_search_range, "swivel_search_range"),
                             (forearm_twist, "forearm_twist"), (reach_tolerance, "reach_tolerance"),
                             (hand_swivel_weight, "hand_swivel_weight"),
                             (swivel_distance_gain, "swivel_distance_gain")):
            if not math.isfinite(value):
                raise SolverError(f"{label} must be a finite number, got {value}")
        if not 0.0 <= forearm_twist <= 1.0:
            raise SolverError(f"forearm_twist is a share between 0 and 1, got {forearm_twist}")
        if not 0.0 <= hand_swivel_weight <= 1.0:
            raise SolverError(f"hand_swivel_weight is a share between 0 and 1, got {hand_swivel_weight}")

        rest = skeleton.rest_matrices
        if torso is None:
            torso = TorsoCapsule.from_skeleton(skeleton, u, body_up=up)
        elif not isinstance(torso, TorsoCapsule):
            raise SolverError("torso must be a TorsoCapsule")
        for j in (torso.bottom_joint, torso.top_joint):
            skeleton.index(j)
        chest = torso.top_joint

        if side is None:
            side = _side_from_name(names[u])
        if side is None:
            left = np.cross(up, fwd)
            side = "L" if float(np.dot(rest[u, :3, 3] - rest[chest, :3, 3], left)) >= 0.0 else "R"
        side = _check_side(side)

        # The elbow hinge: the rest pose's own bend when there is one (as Blender's IK reads
        # it), else the axis that flexes a straight arm's forearm toward the body's front
        # (then up, for a rig whose arms rest pointing forward). A rest elbow bent clearly
        # backwards is a modelling accident, not a hinge: anatomy wins then.
        upper_dir = rest[u, :3, :3] @ (elbow_offset / a)
        lower_dir = rest[f, :3, :3] @ (wrist_offset / b)
        if elbow_axis is not None:
            hinge_local = _finite_vector(elbow_axis, "elbow_axis")
        else:
            anatomical = np.cross(upper_dir, fwd)
            if np.linalg.norm(anatomical) < 0.3:
                anatomical = np.cross(upper_dir, up)
            anatomical = anatomical / np.linalg.norm(anatomical)
            bend = np.cross(upper_dir, lower_dir)
            bend_size = float(np.linalg.norm(bend))
            if bend_size > math.sin(math.radians(5.0)) and float(np.dot(bend, anatomical)) > -0.5 * bend_size:
                hinge_world = bend
            else:
                hinge_world = anatomical
            hinge_local = rest[u, :3, :3].T @ hinge_world
        t_dir = elbow_offset / a
        hinge_local = hinge_local - t_dir * float(np.dot(hinge_local, t_dir))
        if np.linalg.norm(hinge_local) < 1e-6:
            raise SolverError(f"elbow_axis of '{names[u]}' is along the bone; it must be across it")
        hinge_local = hinge_local / np.linalg.norm(hinge_local)
        rest_r_f = skeleton.rest_rotations[f]
        hinge_fore = quat.rotate(quat.conjugate(rest_r_f), hinge_local)
        w_dir = wrist_offset / b
        hinge_fore = hinge_fore - w_dir * float(np.dot(hinge_fore, w_dir))
        if np.linalg.norm(hinge_fore) < 1e-6:
            raise SolverError(f"the elbow hinge of '{names[u]}' lies along forearm '{names[f]}'")
        hinge_fore = hinge_fore / np.linalg.norm(hinge_fore)
        forward_chest = rest[chest, :3, :3].T @ fwd

        return cls(skeleton=skeleton, side=side, upper_arm=u, forearm=f, hand=h,
                   upper_length=a, lower_length=b, elbow_axis=hinge_local,
                   forearm_elbow_axis=hinge_fore, torso=torso, chest=chest,
                   body_forward=forward_chest, world_down=down,
                   default_swivel=float(default_swivel),
                   swivel_search_range=float(swivel_search_range),
                   forearm_twist=float(forearm_twist), reach_tolerance=float(reach_tolerance),
                   hand_swivel_weight=float(hand_swivel_weight),
                   swivel_distance_gain=float(swivel_distance_gain))

    def __post_init__(self):
        sk = self.skeleton
        u, f, h = self.upper_arm, self.forearm, self.hand
        p = int(sk.parents[u])
        joints = set(int(j) for j in sk.chain(p))
        for j in (self.torso.bottom_joint, self.torso.top_joint, self.chest):
            joints.update(int(k) for k in sk.chain(j))
        joints = np.array(sorted(joints), dtype=np.int64)
        a, b = self.upper_length, self.lower_length
        eps = 1e-9 * (a + b)
        tf = sk.rest_translations[f] / a
        th = sk.rest_translations[h] / b
        hu = np.asarray(self.elbow_axis, dtype=float)
        hf = np.asarray(self.forearm_elbow_axis, dtype=float)
        upper_frame = np.stack((tf, hu, np.cross(tf, hu)), axis=-1)   # columns
        fore_frame = np.stack((th, hf, np.cross(th, hf)), axis=-1)
        npd = {
            "joints": joints, "parent": p,
            "rest_t_u": sk.rest_translations[u].copy(), "rest_r_u": sk.rest_rotations[u].copy(),
            "rest_r_f": sk.rest_rotations[f].copy(), "rest_r_h": sk.rest_rotations[h].copy(),
            "upper_frame_T": upper_frame.T.copy(), "fore_frame_T": fore_frame.T.copy(),
            "twist_axis": th.copy(),
            # the forearm's axis in the hand's frame with the wrist straight (hand_swivel)
            "hand_axis": quat.rotate(quat.conjugate(sk.rest_rotations[h]), th),
            "lo": abs(a - b) + eps, "hi": a + b - eps,
        }
        object.__setattr__(self, "_batch", npd)
        # Plain-float copies for the single-pose path (tuples index fastest in CPython).
        ancestors = tuple(int(j) for j in joints)
        tup = lambda v: tuple(float(x) for x in v)
        single = {
            "ancestors": ancestors,
            # what `ik_scalar.solve_arm` reads of a pose: the ancestors and the arm's own bones
            "read_joints": tuple(sorted(set(ancestors) | set(self.bones))),
            "read_index": np.array(sorted(set(ancestors) | set(self.bones)), dtype=np.int64),
            "parent": p, "rest_t_u": tup(npd["rest_t_u"]), "rest_r_u": tup(npd["rest_r_u"]),
            "rest_r_f": tup(npd["rest_r_f"]), "rest_r_h": tup(npd["rest_r_h"]),
            "rest_r_h_conjugate": tup(quat.conjugate(npd["rest_r_h"])),
            "upper_frame_q": tup(quat.from_matrix(npd["upper_frame_T"])),
            "fore_frame_q": tup(quat.from_matrix(npd["fore_frame_T"])),
            "twist_axis": tup(th), "hand_axis": tup(npd["hand_axis"]), "lo": npd["lo"], "hi": npd["hi"],
            "cap_bottom_joint": self.torso.bottom_joint, "cap_top_joint": self.torso.top_joint,
            "cap_bottom_offset": self.torso.bottom_offset, "cap_top_offset": self.torso.top_offset,
            "chest": self.chest, "body_forward": tup(self.body_forward),
            "world_down": tup(self.world_down),
        }
        object.__setattr__(self, "_single", single)


def _check_side(side):
    s = str(side).upper()[:1]
    if s not in SIDES:
        raise SolverError(f"side must be 'L' or 'R', got {side!r}")
    return s


def _side_from_name(name):
    low = name.lower()
    for side, suffixes in _SIDE_SUFFIXES.items():
        if any(low.endswith(s) for s in suffixes):
            return side
    if low.startswith(("left", "l_", "l.")) or "left" in low:
        return "L"
    if low.startswith(("right", "r_", "r.")) or "right" in low:
        return "R"
    return None


def _finite_vector(v, label):
    try:
        v = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise SolverError(f"{label} must be a 3-vector, got {v!r}") from None
    if not np.all(np.isfinite(v)):
        raise SolverError(f"{label} must be finite, got {tuple(v)}")
    return v


def _unit(v, label):
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise SolverError(f"{label} must not be a zero vector")
    return v / n


# ---------------------------------------------------------------------------------------
# Solutions
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ArmSolution:
    """One solved arm: local rotations (3, 4) for `bones` (upper arm, forearm, hand)."""

    rotations: np.ndarray
    bones: tuple
    swivel_angle: float
    reached: bool
    elbow_position: np.ndarray
    wrist_position: np.ndarray
    target_error: float
    clearance: float

    @property
    def rotation_by_bone(self):
        """{joint index: (4,) local quaternion}."""
        return {j: self.rotations[k] for k, j in enumerate(self.bones)}

    def pose(self, rotations):
        """A copy of the full pose `rotations` (J, 4) with the arm's three bones written."""
        out = np.array(rotations, dtype=float)
        out[list(self.bones)] = self.rotations
        return out

    def write(self, rotations):
        """Write the arm's three rotations into `rotations` (J, 4) in place."""
        rotations[list(self.bones)] = self.rotations
        return rotations


@dataclass(frozen=True, eq=False)
class ArmBatchSolution:
    """F solved arms: `rotations` (F, 3, 4) for `bones`; the other fields have a leading F."""

    rotations: np.ndarray
    bones: tuple
    swivel_angle: np.ndarray
    reached: np.ndarray
    elbow_position: np.ndarray
    wrist_position: np.ndarray
    target_error: np.ndarray
    clearance: np.ndarray

    def pose(self, rotations):
        """A copy of the poses `rotations` ((F, J, 4) or one (J, 4)) with the arm written."""
        rotations = np.asarray(rotations, dtype=float)
        n = self.rotations.shape[0]
        out = np.array(np.broadcast_to(rotations, (n,) + rotations.shape[-2:]))
        out[:, list(self.bones)] = self.rotations
        return out

    def write(self, rotations):
        rotations[:, list(self.bones)] = self.rotations
        return rotations

    def __len__(self):
        return self.rotations.shape[0]

    def __getitem__(self, i):
        return ArmSolution(self.rotations[i], self.bones, float(self.swivel_angle[i]),
                           bool(self.reached[i]), self.elbow_position[i], self.wrist_position[i],
                           float(self.target_error[i]), float(self.clearance[i]))


# ---------------------------------------------------------------------------------------
# Batch solver (numpy, vectorised over frames)
# ---------------------------------------------------------------------------------------


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _normalized(v, fallback):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > 1e-9
    return np.where(ok, v / np.where(ok, n, 1.0), fallback), ok[..., 0]


def segment_distance(p0, p1, q0, q1):
    """Distance between segments p0–p1 and q0–q1 (broadcasting over leading axes).

    The closest-point computation of Ericson, Real-Time Collision Detection, §5.1.9.
    """
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = _dot(d1, d1)
    e = _dot(d2, d2)
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    a_ok = a > 1e-18
    e_ok = e > 1e-18
    a_safe = np.where(a_ok, a, 1.0)
    e_safe = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    general = denom > 1e-18 * (a * e + 1e-30)
    s = np.clip(np.where(general, (b * f - c * e) / np.where(general, denom, 1.0), 0.0), 0.0, 1.0)
    t = (b * s + f) / e_safe
    s = np.where(t < 0.0, np.clip(-c / a_safe, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate segments (points): the closest point of the other segment to them
    s = np.where(e_ok, s, np.clip(-c / a_safe, 0.0, 1.0))
    t = np.where(e_ok, t, 0.0)
    t = np.where(a_ok, t, np.clip(f / e_safe, 0.0, 1.0))
    s = np.where(a_ok, s, 0.0)
    return np.linalg.norm((p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None]), axis=-1)


def _clearance_np(S, C, r, n_u, n_v, phi, W, cap0, cap1, radius):
    """Capsule clearance (m) of the arm at swivel angles phi (broadcast with the rest)."""
    w = np.cos(phi)[..., None] * n_u + np.sin(phi)[..., None] * n_v
    E = C + r[..., None] * w
    upper = segment_distance(S + UPPER_ARM_TEST_FROM * (E - S), E, cap0, cap1)
    fore = segment_distance(E, E + FOREARM_TEST_TO * (W - E), cap0, cap1)
    return np.minimum(upper, fore) - radius


def _swivel_search_np(chain, S, C, r, u, v, W, cap0, cap1, phi0):
    """Smallest φ ≥ φ0 (up to the search range) whose arm clears the torso; else the
    grid angle with the most clearance."""
    radius = chain.torso.radius
    n_steps = max(1, int(math.ceil(chain.swivel_search_range / SWIVEL_STEP)))
    steps = np.linspace(0.0, chain.swivel_search_range, n_steps + 1)
    grid = phi0[:, None] + steps[None, :]                      # (F, K)
    ex = (slice(None), None)
    clear = _clearance_np(S[ex], C[ex], r[:, None], u[ex], v[ex], grid, W[ex], cap0[ex], cap1[ex], radius)
    ok = clear >= 0.0
    first = np.argmax(ok, axis=1)
    any_ok = ok[np.arange(len(first)), first]
    phi = np.where(any_ok, grid[np.arange(len(first)), first], grid[np.arange(len(first)), np.argmax(clear, axis=1)])
    refine = any_ok & (first > 0)
    if np.any(refine):
        idx = np.flatnonzero(refine)
        lo = grid[idx, first[idx] - 1]
        hi = grid[idx, first[idx]]
        f_lo = clear[idx, first[idx] - 1]
        f_hi = clear[idx, first[idx]]
        kept = np.zeros(len(idx))
        args = (S[idx], C[idx], r[idx], u[idx], v[idx])
        for _ in range(ROOT_STEPS):
            # Illinois false position: keeps the bracket, converges superlinearly
            mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            f_mid = _clearance_np(*args, mid, W[idx], cap0[idx], cap1[idx], radius)
            good = f_mid >= 0.0
            f_lo = np.where(good & (kept > 0), 0.5 * f_lo, f_lo)
            f_hi = np.where(~good & (kept < 0), 0.5 * f_hi, f_hi)
            hi = np.where(good, mid, hi)
            f_hi = np.where(good, f_mid, f_hi)
            lo = np.where(good, lo, mid)
            f_lo = np.where(good, f_lo, f_mid)
            kept = np.where(good, 1.0, -1.0)
        phi[idx] = hi
    stuck = ~any_ok
    if np.any(stuck):
        # Nothing clears (a target inside or behind the torso): the least penetrating
        # angle, refined between its grid neighbours so it moves smoothly with the target.
        idx = np.flatnonzero(stuck)
        best = np.argmax(clear[idx], axis=1)
        lo = grid[idx, np.maximum(best - 1, 0)]
        hi = grid[idx, np.minimum(best + 1, grid.shape[1] - 1)]
        args = (S[idx], C[idx], r[idx], u[idx], v[idx])
        for _ in range(GOLDEN_STEPS):
            m1 = hi - INV_GOLDEN * (hi - lo)
            m2 = lo + INV_GOLDEN * (hi - lo)
            c1 = _clearance_np(*args, m1, W[idx], cap0[idx], cap1[idx], radius)
            c2 = _clearance_np(*args, m2, W[idx], cap0[idx], cap1[idx], radius)
            lo = np.where(c1 < c2, m1, lo)
            hi = np.where(c1 < c2, hi, m2)
        phi[idx] = 0.5 * (lo + hi)
    return phi


def _frames_to_quat(columns, local_frame_T):
    """Rotation taking a local orthonormal frame onto world columns, as a quaternion."""
    return quat.from_matrix(columns @ local_frame_T)


def solve_arm_batch(chain, rotations, target_positions, target_rotations=None, translations=None,
                    swivel=None, avoid_torso=True, sequence=True):
    """Solve one arm for F targets at once (see the module docstring)."""
    if not isinstance(chain, ArmChain):
        raise SolverError("solve_arm_batch needs an ArmChain (ArmChain.from_skeleton)")
    sk = chain.skeleton
    nd = chain._batch
    targets = np.asarray(target_positions, dtype=float)
    if targets.ndim == 1:
        targets = targets[None]
    if targets.ndim != 2 or targets.shape[1] != 3:
        raise SolverError(f"target positions must have shape (frames, 3), got {targets.shape}")
    n = targets.shape[0]
    if not np.all(np.isfinite(targets)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(targets), axis=1))[0])
        raise SolverError(f"wrist target of '{sk.names[chain.hand]}' is not finite (frame {bad})")
    rotations = np.asarray(rotations, dtype=float)
    if rotations.shape == (sk.n_joints, 4):
        rotations = np.broadcast_to(rotations, (n, sk.n_joints, 4))
    if rotations.shape != (n, sk.n_joints, 4):
        raise SolverError(f"pose rotations must have shape ({n}, {sk.n_joints}, 4) or "
                          f"({sk.n_joints}, 4), got {rotations.shape}")
    if translations is not None:
        translations = np.asarray(translations, dtype=float)
        if translations.shape == (sk.n_joints, 3):
            translations = np.broadcast_to(translations, (n, sk.n_joints, 3))
        if translations.shape != (n, sk.n_joints, 3):
            raise SolverError(f"pose translations must have shape ({n}, {sk.n_joints}, 3), got {translations.shape}")
    if target_rotations is not None:
        target_rotations = np.asarray(target_rotations, dtype=float)
        if target_rotations.ndim == 1:
            target_rotations = np.broadcast_to(target_rotations, (n, 4))
        if target_rotations.shape != (n, 4):
            raise SolverError(f"hand target rotations must have shape ({n}, 4), got {target_rotations.shape}")
        norms = np.linalg.norm(target_rotations, axis=-1)
        if not np.all(np.isfinite(norms)) or np.any(norms < 1e-9):
            raise SolverError(f"hand target rotation of '{sk.names[chain.hand]}' is not a valid quaternion")
        target_rotations = target_rotations / norms[:, None]
    if swivel is None:
        phi0 = np.full(n, chain.default_swivel)
    else:
        phi0 = np.broadcast_to(np.asarray(swivel, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(phi0)):
            raise SolverError("swivel angle must be finite")

    pos, rot = sk.fk(rotations, translations, joints=nd["joints"])
    p = nd["parent"]
    Pp, Rp = pos[:, p], rot[:, p]
    offset_u = nd["rest_t_u"]
    if translations is not None:
        offset_u = offset_u + quat.rotate(nd["rest_r_u"], translations[:, chain.upper_arm])
    S = Pp + quat.rotate(Rp, offset_u)
    R_ubase = quat.multiply(Rp, nd["rest_r_u"])
    cap = chain.torso
    cap0 = pos[:, cap.bottom_joint] + quat.rotate(rot[:, cap.bottom_joint], np.array(cap.bottom_offset))
    cap1 = pos[:, cap.top_joint] + quat.rotate(rot[:, cap.top_joint], np.array(cap.top_offset))
    fwd = quat.rotate(rot[:, chain.chest], chain.body_forward)

    a, b = chain.upper_length, chain.lower_length
    D = targets - S
    d_raw = np.linalg.norm(D, axis=-1)
    nvec, _ = _normalized(D, fwd)
    d = np.clip(d_raw, nd["lo"], nd["hi"])
    c = (a * a - b * b + d * d) / (2.0 * d)
    r = np.sqrt(np.maximum(a * a - c * c, 0.0))
    C = S + nvec * c[:, None]
    W = S + nvec * d[:, None]
    down = chain.world_down
    g = down - VERTICAL_REFERENCE_BLEND * (nvec @ down)[:, None] * fwd
    u, ok = _normalized(g - _dot(g, nvec)[:, None] * nvec, 0.0)
    if not np.all(ok):
        # the reference's singular direction: any perpendicular will do, as in solve_arm
        u_front, ok_front = _normalized(fwd - _dot(fwd, nvec)[:, None] * nvec, 0.0)
        u_last, _ = _normalized(np.cross(nvec, down + fwd), 0.0)
        u = np.where(ok[:, None], u, np.where(ok_front[:, None], u_front, u_last))
    side_sign = 1.0 if chain.side == "L" else -1.0
    v = side_sign * np.cross(nvec, u)
    if swivel is None and chain.swivel_distance_gain != 0.0:
        phi0 = phi0 + chain.swivel_distance_gain * (1.0 - d / (a + b))
    if swivel is None and target_rotations is not None and chain.hand_swivel_weight > 0.0:
        h = quat.rotate(target_rotations, nd["hand_axis"])
        hu, hv = _dot(h, u), _dot(h, v)
        delta = np.arctan2(-hv, -hu) - phi0
        delta = np.arctan2(np.sin(delta), np.cos(delta))
        phi0 = phi0 + chain.hand_swivel_weight * np.hypot(hu, hv) * 0.5 * (1.0 + np.cos(delta)) * delta
    phi = phi0
    clearance = _clearance_np(S, C, r, u, v, phi, W, cap0, cap1, cap.radius)
    blocked = np.flatnonzero(clearance < 0.0) if avoid_torso else ()
    if len(blocked):
        # only the frames whose low elbow cuts the torso pay for the search
        k = blocked
        phi[k] = _swivel_search_np(chain, S[k], C[k], r[k], u[k], v[k], W[k], cap0[k], cap1[k], phi0[k])
        clearance[k] = _clearance_np(S[k], C[k], r[k], u[k], v[k], phi[k], W[k], cap0[k], cap1[k], cap.radius)
    wdir = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    E = C + r[:, None] * wdir
    hinge = np.cross(wdir, nvec)
    e_dir = (E - S) / a
    f_dir = (W - E) / b
    Qu = _frames_to_quat(np.stack((e_dir, hinge, np.cross(e_dir, hinge)), axis=-1), nd["upper_frame_T"])
    Qf = _frames_to_quat(np.stack((f_dir, hinge, np.cross(f_dir, hinge)), axis=-1), nd["fore_frame_T"])
    rest_r_f, rest_r_h = nd["rest_r_f"], nd["rest_r_h"]
    R_fbase = quat.multiply(Qu, rest_r_f)
    if target_rotations is None:
        current_h = quat.normalize(rotations[:, chain.hand])
        Qh = quat.multiply(quat.multiply(Qf, rest_r_h), current_h)
    else:
        Qh = target_rotations
        if chain.forearm_twist > 0.0:
            delta = quat.multiply(quat.multiply(quat.conjugate(Qf), Qh), quat.conjugate(rest_r_h))
            axis = nd["twist_axis"]
            along = delta[:, 1:] @ axis
            twist = np.concatenate((delta[:, :1], along[:, None] * axis), axis=-1)
            tn = np.linalg.norm(twist, axis=-1, keepdims=True)
            twist = np.where(tn > 1e-9, twist / np.where(tn > 1e-9, tn, 1.0), quat.IDENTITY)
            if chain.forearm_twist < 1.0:
                twist = quat.power(twist, chain.forearm_twist)
            Qf = quat.multiply(Qf, twist)
    q_u = quat.multiply(quat.conjugate(R_ubase), Qu)
    q_f = quat.multiply(quat.conjugate(R_fbase), Qf)
    q_h = quat.multiply(quat.conjugate(quat.multiply(Qf, rest_r_h)), Qh)
    out = quat.normalize(np.stack((q_u, q_f, q_h), axis=1))
    current = rotations[:, list(chain.bones)]
    if sequence and n > 1:
        out[0] = quat.hemisphere_align(out[0], current[0])
        out = quat.make_continuous(out, axis=0)
    else:
        out = quat.hemisphere_align(out, current)
    err = np.linalg.norm(W - targets, axis=-1)
    reached = err <= chain.reach_tolerance
    return ArmBatchSolution(out, chain.bones, phi, reached, E, W, err, clearance)

