"""A skeleton (names, parents, rest transforms) and its forward kinematics.

The convention is Blender's pose evaluation, so that a pose computed here lands on the
armature unchanged: for bone i with parent p,

    pose_i = pose_p @ rest_rel_i @ basis_i,   rest_rel_i = rest_p^-1 @ rest_i,
    basis_i = Translation(location_i) @ Rotation(rotation_quaternion_i)

where `rest_i` is the armature-space rest matrix (`Bone.matrix_local`) and `pose_i` the
armature-space pose matrix (`PoseBone.matrix`). Bone scale is taken as 1: the rigs we drive
are rigid, and keeping scale out lets every transform stay a (position, quaternion) pair.
"""

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .errors import SolverError


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Joint hierarchy with rest offsets, topologically ordered (a parent before its children).

    `rest_translations[i]` / `rest_rotations[i]` place joint i's rest frame in its parent's
    rest frame (for a root joint: in armature space). `tips` (optional, joint name -> point
    in that joint's rest frame): where a bone ends when the file says so -- a BVH End Site,
    a Blender bone's tail; `bone_axis` uses it.
    """

    names: tuple
    parents: np.ndarray
    rest_translations: np.ndarray
    rest_rotations: np.ndarray
    tips: dict = None
    _index: dict = field(init=False, repr=False, compare=False)
    _chains: dict = field(init=False, repr=False, compare=False)
    _levels: tuple = field(init=False, repr=False, compare=False)
    _floats: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        parents = np.asarray(self.parents, dtype=np.int64)
        t = np.asarray(self.rest_translations, dtype=float)
        r = quat.normalize(np.asarray(self.rest_rotations, dtype=float))
        n = len(names)
        if parents.shape != (n,) or t.shape != (n, 3) or r.shape != (n, 4):
            raise SolverError(
                f"skeleton arrays disagree: {n} names, parents {parents.shape}, "
                f"translations {t.shape}, rotations {r.shape}")
        bad = ~(np.all(np.isfinite(t), axis=1) & np.all(np.isfinite(r), axis=1))
        if np.any(bad):
            raise SolverError(
                f"joint '{names[int(np.flatnonzero(bad)[0])]}' has a rest transform that is not "
                f"finite (a zero rotation, NaN or inf)")
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise SolverError(f"skeleton has duplicate joint names: {', '.join(dup)}")
        for i, p in enumerate(parents):
            if p >= i or p < -1:
                raise SolverError(
                    f"joint '{names[i]}' has parent index {p}; parents must come before "
                    f"their children (-1 for a root)")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest_translations", t)
        object.__setattr__(self, "rest_rotations", r)
        tips = {}
        for joint, tip in (self.tips or {}).items():
            if joint not in names:
                raise SolverError(f"tip given for joint '{joint}', which is not in the skeleton")
            tip = np.asarray(tip, dtype=float)
            if tip.shape != (3,) or not np.all(np.isfinite(tip)):
                raise SolverError(f"tip of joint '{joint}' must be three finite numbers")
            tips[str(joint)] = tip
        object.__setattr__(self, "tips", tips)
        object.__setattr__(self, "_index", {name: i for i, name in enumerate(names)})
        object.__setattr__(self, "_chains", {})
        # Joints grouped by depth, so full FK runs one vectorised step per level of the
        # hierarchy instead of one per joint (same operations, same results).
        depth = np.zeros(n, dtype=np.int64)
        for i, p in enumerate(parents):
            if p >= 0:
                depth[i] = depth[p] + 1
        levels = tuple(
            (np.flatnonzero(depth == d), parents[depth == d]) for d in range(int(depth.max(initial=0)) + 1))
        object.__setattr__(self, "_levels", levels)
        # Plain-float copies for `FloatPose` (the live path): parents, rest offsets and
        # rotations as tuples, and each joint's descendants (itself included).
        below = [{i} for i in range(n)]
        for i in range(n - 1, -1, -1):
            if parents[i] >= 0:
                below[parents[i]] |= below[i]
        object.__setattr__(self, "_floats", (
            tuple(int(p) for p in parents), tuple(tuple(v) for v in t.tolist()),
            tuple(tuple(q) for q in r.tolist()), tuple(frozenset(b) for b in below)))

    # -- construction ---------------------------------------------------------------

    @classmethod
    def from_rest_matrices(cls, names, parents, rest_matrices, tips=None):
        """Build from armature-space rest matrices (J, 4, 4), e.g. Blender `Bone.matrix_local`.

        tips: optional {joint name: tip in its frame}, e.g. (0, Bone.length, 0).
        """
        m = np.asarray(rest_matrices, dtype=float)
        parents = np.asarray(parents, dtype=np.int64)
        rel = m.copy()
        has_parent = parents >= 0
        if np.any(has_parent):
            pm = m[parents[has_parent]]
            rel[has_parent] = np.linalg.inv(pm) @ m[has_parent]
        return cls(names, parents, rel[:, :3, 3], quat.from_matrix(rel[:, :3, :3]), tips)

    # -- lookup ----------------------------------------------------------------------

    @property
    def n_joints(self):
        return len(self.names)

    def index(self, name):
        """Joint index of `name`; a SolverError naming the joint when it is not here."""
        if isinstance(name, (int, np.integer)):
            if not 0 <= int(name) < self.n_joints:
                raise SolverError(f"joint index {name} is outside this {self.n_joints}-joint skeleton")
            return int(name)
        try:
            return self._index[name]
        except KeyError:
            raise SolverError(f"joint '{name}' is not in the skeleton") from None

    def chain(self, effector):
        """Indices from the root down to `effector` (inclusive), cached."""
        i = self.index(effector)
        c = self._chains.get(i)
        if c is None:
            path = []
            j = i
            while j >= 0:
                path.append(j)
                j = int(self.parents[j])
            c = np.array(path[::-1], dtype=np.int64)
            self._chains[i] = c
        return c

    def same_structure(self, other, atol=1e-6):
        """True when `other` has the same joints, hierarchy and rest pose."""
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and np.allclose(self.rest_translations, other.rest_translations, atol=atol)
            and np.allclose(np.abs(np.sum(self.rest_rotations * other.rest_rotations, axis=-1)), 1.0, atol=atol)
        )

    @property
    def has_bone_frames(self):
        """True when rest rotations orient the bones (Blender: each bone along its local +Y).

        False for rigs whose rest frames are all parallel to the root's (BVH): there a
        bone's direction is only in its offsets -- toward its child or End Site.
        """
        relative = self.rest_rotations[self.parents >= 0]
        return bool(np.any(np.abs(relative[:, 0]) < 1.0 - 1e-9))

    def bone_axis(self, joint):
        """The direction joint's bone points along, in its own frame: (unit (3,), source).

        In order: its tip when known (BVH End Site, Blender tail) -> "tip"; on a rig with
        bone frames, local +Y, Blender's convention -> "+Y"; else toward its child's head
        -> "child '<name>'" (several children: their mean offset -> "children"); a leaf
        without a tip continues its parent's bone -> "parent".
        """
        j = self.index(joint)
        name = self.names[j]
        children = np.flatnonzero(self.parents == j)
        if name in self.tips:
            vector, source = self.tips[name], "tip"
        elif self.has_bone_frames or (len(children) == 0 and self.parents[j] < 0):
            vector, source = np.array([0.0, 1.0, 0.0]), "+Y"
        elif len(children) == 1:
            vector, source = self.rest_translations[children[0]], f"child '{self.names[children[0]]}'"
        elif len(children) > 1:
            vector, source = self.rest_translations[children].mean(axis=0), "children"
        else:
            vector, source = quat.rotate(quat.conjugate(self.rest_rotations[j]), self.rest_translations[j]), "parent"
        length = float(np.linalg.norm(vector))
        if length < 1e-9:
            raise SolverError(
                f"joint '{name}' has no bone direction (its {source} offset has zero length); "
                f"give the axis explicitly")
        return np.asarray(vector, dtype=float) / length, source

    @property
    def rest_matrices(self):
        """Armature-space rest matrices (J, 4, 4)."""
        pos, rot = self.fk(np.tile(quat.IDENTITY, (self.n_joints, 1)))
        return compose_matrices(pos, rot)

    def rest_pose(self):
        """Identity local rotations (J, 4): the rest pose."""
        return np.tile(quat.IDENTITY, (self.n_joints, 1))

    # -- forward kinematics ----------------------------------------------------------

    def fk(self, rotations, translations=None, joints=None):
        """Armature-space positions (..., J, 3) and rotations (..., J, 4) of a pose or batch.

        rotations: local pose rotations (..., J, 4), Blender `rotation_quaternion`.
        translations: local pose translations (..., J, 3), Blender `location`; None = zero.
        joints: optional sorted index array; only those joints (and they must include every
        ancestor of each) are evaluated, the others stay NaN. Use `chain()` for an effector.
        """
        rotations = np.asarray(rotations, dtype=float)
        lead = rotations.shape[:-2]
        n = self.n_joints
        pos = np.full(lead + (n, 3), np.nan)
        rot = np.full(lead + (n, 4), np.nan)
        local_rot = quat.multiply(self.rest_rotations, quat.normalize(rotations))
        if translations is not None:
            translations = np.asarray(translations, dtype=float)
            # location is expressed in the bone's rest frame, after the rest offset
            local_pos = self.rest_translations + quat.rotate(self.rest_rotations, translations)
        else:
            local_pos = np.broadcast_to(self.rest_translations, lead + (n, 3))
        if joints is None:
            roots = self._levels[0][0]
            pos[..., roots, :] = local_pos[..., roots, :]
            rot[..., roots, :] = local_rot[..., roots, :]
            for idx, par in self._levels[1:]:
                pr = rot[..., par, :]
                pos[..., idx, :] = pos[..., par, :] + quat.rotate(pr, local_pos[..., idx, :])
                rot[..., idx, :] = quat.multiply(pr, local_rot[..., idx, :])
            return pos, rot
        parents = self.parents
        for i in joints:
            p = parents[i]
            if p < 0:
                pos[..., i, :] = local_pos[..., i, :]
                rot[..., i, :] = local_rot[..., i, :]
            else:
                pr = rot[..., p, :]
                pos[..., i, :] = pos[..., p, :] + quat.rotate(pr, local_pos[..., i, :])
                rot[..., i, :] = quat.multiply(pr, local_rot[..., i, :])
        return pos, rot

    def fk_effector(self, rotations, effector, translations=None):
        """Position (..., 3) and rotation (..., 4) of one joint, evaluating only its chain."""
        rotations = np.asarray(rotations, dtype=float)
        c = self.chain(effector)
        rest_t = self.rest_translations[c]
        rest_r = self.rest_rotations[c]
        local_rot = quat.multiply(rest_r, quat.normalize(rotations[..., c, :]))
        if translations is not None:
            local_pos = rest_t + quat.rotate(rest_r, np.asarray(translations, dtype=float)[..., c, :])
        else:
            local_pos = np.broadcast_to(rest_t, rotations.shape[:-2] + rest_t.shape)
        pos = local_pos[..., 0, :]
        rot = local_rot[..., 0, :]
        for k in range(1, len(c)):
            pos = pos + quat.rotate(rot, local_pos[..., k, :])
            rot = quat.multiply(rot, local_rot[..., k, :])
        return pos, rot

    def fk_matrices(self, rotations, translations=None):
        """Armature-space pose matrices (..., J, 4, 4), Blender `PoseBone.matrix`."""
        return compose_matrices(*self.fk(rotations, translations))


class FloatPose:
    """One pose on Python floats, with its armature-space transforms computed on demand.

    The live mapping's stages (spine, clavicles, arms, legs, fingers) read and write one
    frame's pose here instead of in numpy arrays: for one pose numpy's per-call overhead
    costs ten times the arithmetic, and each stage would otherwise redo the forward
    kinematics of the joints above it. `rotations` is a list of (w, x, y, z) tuples (local,
    Blender channels, the skeleton's order), `locations` {joint: (x, y, z)} for the joints
    whose location is not zero. `world(j)` is joint j's (position, rotation) by the
    convention of `Skeleton.fk`, cached; a stage that writes rotations calls `moved(j)`
    for the topmost joint it changed, so the transforms below are computed afresh.
    """

    __slots__ = ("rotations", "locations", "_world", "_floats")

    def __init__(self, skeleton, rotations, locations=None):
        self.rotations = rotations
        self.locations = {} if locations is None else locations
        self._world = {}
        self._floats = skeleton._floats

    @classmethod
    def from_arrays(cls, skeleton, rotations, translations=None, joints=None):
        """The pose of arrays (J, 4) / (J, 3) or None (every location, zero or not, is kept);
        with `joints` (indices), only their rows are read (the others are None)."""
        rotations = np.asarray(rotations, dtype=float)
        if joints is None:
            rows = [tuple(q) for q in rotations.tolist()]
            joints = range(len(rows))
        else:
            joints = list(joints)
            rows = [None] * len(rotations)
            for j, q in zip(joints, rotations[joints].tolist()):
                rows[j] = tuple(q)
        locations = None
        if translations is not None:
            locations = dict(zip(joints, (tuple(v) for v in np.asarray(translations, dtype=float)[joints].tolist())))
        return cls(skeleton, rows, locations)

    def world(self, j):
        """(position, rotation) of joint j in armature space, float tuples."""
        w = self._world.get(j)
        if w is not None:
            return w
        parents, rest_t, rest_r, _below = self._floats
        rr = rest_r[j]
        aw, ax, ay, az = rr
        bw, bx, by, bz = self.rotations[j]
        n = math.sqrt(bw * bw + bx * bx + by * by + bz * bz)
        bw, bx, by, bz = bw / n, bx / n, by / n, bz / n
        # the local frame: rest rotation times the pose's (quat.multiply_tuple, inlined)
        lw = aw * bw - ax * bx - ay * by - az * bz
        lx = aw * bx + ax * bw + ay * bz - az * by
        ly = aw * by - ax * bz + ay * bw + az * bx
        lz = aw * bz + ax * by - ay * bx + az * bw
        t = rest_t[j]
        location = self.locations.get(j)
        if location is not None:
            o = quat.rotate_tuple(rr, location)
            t = (t[0] + o[0], t[1] + o[1], t[2] + o[2])
        p = parents[j]
        if p < 0:
            w = (t, (lw, lx, ly, lz))
        else:
            (px, py, pz), (w_, x, y, z) = self.world(p)
            # the offset turned by the parent (quat.rotate_tuple) and the frames chained
            vx, vy, vz = t
            tx = 2.0 * (y * vz - z * vy)
            ty = 2.0 * (z * vx - x * vz)
            tz = 2.0 * (x * vy - y * vx)
            w = ((px + (vx + w_ * tx + (y * tz - z * ty)), py + (vy + w_ * ty + (z * tx - x * tz)),
                  pz + (vz + w_ * tz + (x * ty - y * tx))),
                 (w_ * lw - x * lx - y * ly - z * lz, w_ * lx + x * lw + y * lz - z * ly,
                  w_ * ly - x * lz + y * lw + z * lx, w_ * lz + x * ly - y * lx + z * lw))
        self._world[j] = w
        return w

    def moved(self, j, transform=None):
        """Joint j's rotation (or location) changed: forget the transforms of j and below.
        `transform`: j's new (position, rotation) when the caller has it already."""
        world = self._world
        if world:
            below = self._floats[3][j]
            for k in [k for k in world if k in below]:
                del world[k]
        if transform is not None:
            world[j] = transform

    def array(self):
        """The rotations as a (J, 4) array."""
        return np.fromiter(itertools.chain.from_iterable(self.rotations), float, 4 * len(self.rotations)).reshape(-1, 4)


def compose_matrices(positions, rotations):
    """(..., 3) positions and (..., 4) rotations to (..., 4, 4) rigid transforms."""
    positions = np.asarray(positions, dtype=float)
    m = np.zeros(positions.shape[:-1] + (4, 4))
    m[..., :3, :3] = quat.to_matrix(rotations)
    m[..., :3, 3] = positions
    m[..., 3, 3] = 1.0
    return m


def _plain(vector):
    """A vector as '(x, y, z)' with plain floats (numpy 2 would print np.float64(...))."""
    return "(" + ", ".join(f"{float(c):g}" for c in vector) + ")"


def bone_rest_matrix(head, tail, roll):
    """Armature-space rest matrix (4, 4) of a bone from its head, tail and roll.

    This is Blender's `vec_roll_to_mat3_normalized` (BKE_armature), including its special
    case for bones pointing down -Y, so a skeleton built from an edit-bone table equals the
    `Bone.matrix_local` Blender computes for the same table.
    """
    head = np.asarray(head, dtype=float)
    nor = np.asarray(tail, dtype=float) - head
    length = np.linalg.norm(nor)
    if length < 1e-9:
        raise SolverError(f"bone with head {_plain(head)} has zero length")
    x, y, z = nor / length
    safe_threshold = 6.1e-3
    critical_threshold_sq = 2.5e-4 ** 2
    theta = 1.0 + y
    theta_alt = x * x + z * z
    if theta > safe_threshold or theta_alt > critical_threshold_sq:
        if theta <= safe_threshold:
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125
        b = np.array([
            [1.0 - x * x / theta, x, -x * z / theta],
            [-x, y, -z],
            [-x * z / theta, z, 1.0 - z * z / theta],
        ])
    else:
        b = np.diag([-1.0, -1.0, 1.0])
    roll_matrix = quat.to_matrix(quat.from_axis_angle(np.array([x, y, z]), roll))
    m = np.eye(4)
    m[:3, :3] = roll_matrix @ b
    m[:3, 3] = head
    return m


def skeleton_from_bone_table(names, parents, heads, tails, rolls):
    """A Skeleton from an edit-bone table (Blender's head / tail / roll per bone)."""
    names = list(names)
    if not len(names) == len(parents) == len(heads) == len(tails) == len(rolls):
        raise SolverError(
            f"bone table columns disagree: {len(names)} names, {len(parents)} parents, "
            f"{len(heads)} heads, {len(tails)} tails, {len(rolls)} rolls")
    mats = []
    for name, h, t, r in zip(names, heads, tails, rolls):
        h = np.asarray(h, dtype=float)
        t = np.asarray(t, dtype=float)
        if h.shape != (3,) or t.shape != (3,):
            raise SolverError(f"bone '{name}': head and tail must be 3-vectors")
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(t)) and np.isfinite(float(r))):
            raise SolverError(f"bone '{name}': its head, tail or roll is not finite")
        if np.linalg.norm(t - h) < 1e-9:
            raise SolverError(f"bone '{name}' has zero length (head and tail both at {_plain(h)})")
        mats.append(bone_rest_matrix(h, t, r))
    # Each bone's tail, in its own frame: along +Y by its length (Blender's bone frame).
    tips = {n: (0.0, float(np.linalg.norm(np.asarray(t, float) - np.asarray(h, float))), 0.0)
            for n, h, t in zip(names, heads, tails)}
    return Skeleton.from_rest_matrices(names, parents, np.array(mats), tips)
