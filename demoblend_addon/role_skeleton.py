"""The solver's view of a real rig: its role bones alone, each under its role parent; and back.

Real rigs put bones between DemoBlend's roles: a ``root``/``reference`` bone above the hips
(Unreal, Perception Neuron BVH, Rigify's ``torso`` chain), twist segments inside a limb
(Rigify's ``DEF-upper_arm.L.001``), metacarpals between the hand and the fingers. The
solver's mappers want the roles as one clean tree (the hips on top, the forearm a child of
the upper arm). `RoleSkeleton` gives them that tree -- a `solver.Skeleton` of the role bones
only, with their armature-space rest, each under the role it hangs from (`role_parents`) --
and turns the poses solved on it back into local channels of every bone of the real rig:

- a bone above the root, or between two roles (``reference``, a metacarpal), keeps the
  pose it had (its rest, or its own animation when the rig was built) and the role bones
  below it get whatever local rotation puts them where the solver wants them in armature
  space;
- the segments of a role (`rig_profiles.role_segments`: bones between a role's bone and the
  next role's) and its twist helpers (leaf bones on the limb's axis, Unreal's
  ``lowerarm_twist_01_l``) share the limb's twist about the limb's axis, as the spine
  distribution shares the bend, each by how far along the limb it sits (a half-way
  segment: half): the next role's twist (the wrist's pronation, for a forearm), and for a
  limb twisting at its top joint (upper arm, thigh, neck) the role's own twist too, its
  first bone then keeping only its swing -- as Rigify's deform chain does. The next role
  keeps its solved orientation; rotating about the axis through its head leaves that head
  where the solver put it: the hand lands exactly.

Pure numpy (no bpy): the Blender side is `rig_targets`.
"""

from __future__ import annotations

import numpy as np

from ..solver import Skeleton, quat
from ..solver.body import ARM_ROLES, FINGERS, LEG_CHAIN, PHALANGES, SIDES
from ..solver.errors import SolverError
from . import rig_profiles

LEG_ROLE_CHAIN = LEG_CHAIN + ("toe",)
#: limbs that twist at their top joint (a ball joint): their own twist is shared down their
#: segments, the first keeping only its swing. A forearm or shin (below a hinge) keeps its
#: own rotation whole; its segments share the next role's twist (the wrist's, the ankle's).
PROXIMAL_TWIST = ("upper_arm", "thigh", "neck")


# Quaternion math for the per-frame way back, each a few numpy calls on a whole group of
# bones (the `solver.quat` functions cost tens of numpy calls each, which one live frame on
# a few bones pays in full): a * b = sum_ij a_i b_j H[4i+j] and R(q) = sum_ij q_i q_j S[4i+j]
# (homogeneous, equal to `quat.to_matrix` for unit q). Same values as `solver.quat` to
# rounding, the same signs.

def _product_tables():
    basis = np.eye(4)
    hamilton = np.array([quat.multiply(basis[i], basis[j]) for i in range(4) for j in range(4)])
    rotation = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    for (a, b), row, col, sign in [((w, w), 0, 0, 1), ((x, x), 0, 0, 1), ((y, y), 0, 0, -1), ((z, z), 0, 0, -1),
                                   ((w, w), 1, 1, 1), ((x, x), 1, 1, -1), ((y, y), 1, 1, 1), ((z, z), 1, 1, -1),
                                   ((w, w), 2, 2, 1), ((x, x), 2, 2, -1), ((y, y), 2, 2, -1), ((z, z), 2, 2, 1),
                                   ((x, y), 0, 1, 2), ((w, z), 0, 1, -2), ((x, z), 0, 2, 2), ((w, y), 0, 2, 2),
                                   ((x, y), 1, 0, 2), ((w, z), 1, 0, 2), ((y, z), 1, 2, 2), ((w, x), 1, 2, -2),
                                   ((x, z), 2, 0, 2), ((w, y), 2, 0, -2), ((y, z), 2, 1, 2), ((w, x), 2, 1, 2)]:
        rotation[a, b, row, col] += sign
    return hamilton, rotation.reshape(16, 9)


_HAMILTON, _ROTATION = _product_tables()
#: times a quaternion: its conjugate
CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])


def mul(a, b):
    """Hamilton products a * b of (..., k, 4) arrays (either may be a (k, 4) constant)."""
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(outer.shape[:-2] + (16,)) @ _HAMILTON


def rotate(q, v):
    """Vectors v (..., k, 3) (or one (3,)) rotated by unit quaternions q (..., k, 4)."""
    outer = q[..., :, None] * q[..., None, :]
    matrices = (outer.reshape(outer.shape[:-2] + (16,)) @ _ROTATION).reshape(outer.shape[:-2] + (3, 3))
    return (matrices @ v[..., None])[..., 0]


def between_vectors(a, b):
    """`quat.between_vectors(a, b)` in fewer numpy calls (opposite vectors go to it)."""
    a = a / np.sqrt(np.sum(a * a, axis=-1, keepdims=True))
    b = b / np.sqrt(np.sum(b * b, axis=-1, keepdims=True))
    d = np.sum(a * b, axis=-1, keepdims=True)
    if (d < -1.0 + 1e-12).any():
        return quat.between_vectors(a, b)
    a0, a1, a2 = a[..., 0:1], a[..., 1:2], a[..., 2:3]
    b0, b1, b2 = b[..., 0:1], b[..., 1:2], b[..., 2:3]
    q = np.concatenate((1.0 + d, a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)
    return q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))


def slerp(a, b, t):
    """`quat.slerp(a, quat.hemisphere_align(b, a), t)` in fewer numpy calls (t: scalar or (k,))."""
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    theta = np.arccos(np.minimum(np.abs(d), 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    q = wa * a + wb * b
    return q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))


def role_parents(bone_map):
    """{role bone: the role bone it hangs from (None for the root)} of a bone map.

    The humanoid tree of DESIGN.md §4: root -> spine chain -> neck -> head; the top of the
    spine -> clavicle -> upper arm -> forearm -> hand -> each finger's phalanges; root ->
    thigh -> shin -> foot -> toe. A role the map leaves out is skipped (the head of a rig
    without a neck hangs from the top of the spine).
    """
    root = bone_map.get("root")
    if not root:
        raise SolverError("the bone map has no root bone")
    parents = {root: None}

    def link(bone, parent):
        if bone and bone not in parents:
            parents[bone] = parent
            return bone
        return parent

    top = root
    for bone in bone_map.get("spine") or ():
        top = link(bone, top)
    neck = link(bone_map.get("neck"), top)
    link(bone_map.get("head"), neck)
    for side in SIDES:
        parent = top
        for role in ARM_ROLES:
            parent = link(bone_map.get(f"{role}.{side}"), parent)
        hand = bone_map.get(f"hand.{side}")
        if hand:
            for finger in FINGERS:
                parent = hand
                for k in PHALANGES:
                    parent = link(bone_map.get(f"{finger}_{k:02d}.{side}"), parent)
        parent = root
        for role in LEG_ROLE_CHAIN:
            parent = link(bone_map.get(f"{role}.{side}"), parent)
    return parents


def _topological(parents):
    """Bones of {bone: parent} ordered parents first (depth first from the root)."""
    children = {}
    roots = []
    for bone, parent in parents.items():
        (children.setdefault(parent, []) if parent is not None else roots).append(bone)
    order, stack = [], list(reversed(roots))
    while stack:
        bone = stack.pop()
        order.append(bone)
        stack.extend(reversed(children.get(bone, [])))
    return order


def _levels(parent_index):
    """Joints grouped by depth: [(indices, parent indices)], roots first."""
    depth = np.zeros(len(parent_index), dtype=np.int64)
    for i, p in enumerate(parent_index):
        if p >= 0:
            depth[i] = depth[p] + 1
    return [(np.flatnonzero(depth == d), parent_index[depth == d]) for d in range(int(depth.max(initial=0)) + 1)]


class RoleSkeleton:
    """The role tree of one rig for the solver (`skeleton`) and the way back (`to_rig`).

    names / parents / rest: the real rig's bones (parents as names, None on top) and their
    rest matrices (J, 4, 4), in one order (the `RigBridge`'s solver order): armature space,
    or the armature space turned and scaled by `space_scale` into a Z-up metre frame (an
    imported character's object is turned +90° about X and scaled 0.01: its bones are
    solved where they stand, and local channels do not change under such a turn; only the
    root's location is divided by `space_scale` on the way back).
    held: the local (rotations (J, 4), locations (J, 3)) the bones not driven keep.
    """

    def __init__(self, names, parents, rest, bone_map, held=None, space_scale=1.0):
        self.space_scale = float(space_scale)
        names = list(names)
        self.rig_names = tuple(names)
        index = {n: i for i, n in enumerate(names)}
        rest = np.asarray(rest, dtype=float)
        role_parent = role_parents(bone_map)
        missing = [b for b in role_parent if b not in index]
        if missing:
            raise SolverError(f"the bone map names bones the armature lacks: {', '.join(missing)}")
        order = _topological(role_parent)
        position = {b: k for k, b in enumerate(order)}
        self.skeleton = Skeleton.from_rest_matrices(
            order, [-1 if role_parent[b] is None else position[role_parent[b]] for b in order],
            rest[[index[b] for b in order]])
        self.root = bone_map["root"]
        segments = rig_profiles.role_segments(bone_map, dict(zip(names, parents)))
        self.segments = {role: tuple(chain) for role, chain in segments.items()}

        # The bones the way back computes: the roles, their segments and every ancestor of
        # those (whose pose places them); in the real hierarchy, parents first.
        real_parent = dict(zip(names, parents))
        has_children = {p for p in parents if p is not None}
        limb_bones = {bone_map.get(role) for role in rig_profiles.NEXT_ROLE} - {None}
        leaves = [n for n, p in real_parent.items() if p in limb_bones and n not in role_parent and n not in has_children]
        needed = set()
        for bone in list(order) + [s for chain in self.segments.values() for s in chain] + leaves:
            while bone is not None and bone not in needed:
                needed.add(bone)
                bone = real_parent[bone]
        sub = [n for n in names if n in needed]  # `names` is parents-first already
        sub_position = {n: k for k, n in enumerate(sub)}
        self._sub_rig = np.array([index[n] for n in sub], dtype=np.int64)
        self._sub_index = sub_position
        self._firsts = {}  # roles -> their sub indices (`shared_rotations`)
        sub_parent = np.array([-1 if real_parent[n] is None else sub_position[real_parent[n]] for n in sub])
        for k, p in enumerate(sub_parent):
            if p >= k:
                raise SolverError(f"bone '{sub[k]}' comes before its parent: the rig's bones must be given "
                                  "parents first")
        self._levels = _levels(sub_parent)
        sub_rest = rest[self._sub_rig]
        relative = sub_rest.copy()
        has_parent = sub_parent >= 0
        relative[has_parent] = np.linalg.inv(sub_rest[sub_parent[has_parent]]) @ sub_rest[has_parent]
        self._rest_rel_rotation = quat.from_matrix(relative[:, :3, :3])
        self._rest_rel_translation = relative[:, :3, 3]
        self._sub_parent = sub_parent
        n_rig = len(names)
        held_rotations = np.tile(quat.IDENTITY, (n_rig, 1)) if held is None else np.asarray(held[0], float)
        held_locations = np.zeros((n_rig, 3)) if held is None else np.asarray(held[1], float)
        self.held = (held_rotations.copy(), held_locations.copy())
        self._held_sub = held_rotations[self._sub_rig]
        # which sub bone each solver joint is
        self._role_sub = np.array([sub_position[b] for b in order], dtype=np.int64)
        self._role_rig = np.array([index[b] for b in order], dtype=np.int64)
        self._sub_root = sub_position[self.root]
        self._root_rig = index[self.root]
        self.helpers = []  # twist helpers: leaf bones on a limb's axis (Unreal's *_twist_01_*)
        self._segment_plan = self._plan_segments(bone_map, sub_position, position, names, real_parent, rest,
                                                 set(order))
        # bones the way back writes: roles, segments, twist helpers
        self.driven = (tuple(order) + tuple(s for chain in self.segments.values() for s in chain)
                       + tuple(self.helpers))
        # Pass-through: the real rig is the role tree already (the sample rig, Mixamo):
        # every role bone's real parent is its role parent, and nothing shares a twist.
        self.pass_through = not self._segment_plan and all(real_parent[b] == role_parent[b] for b in order)

    def _plan_segments(self, bone_map, sub_position, position, names, real_parent, rest, role_bones):
        """[(role sub index, role joint, next role joint, axis in the role's rest frame,
        swing only, [(sub index, share)])] for each limb role with segments or helpers."""
        plan = []
        sk = self.skeleton
        children = {}
        for name, parent in real_parent.items():
            children.setdefault(parent, []).append(name)
        for role, next_role in rig_profiles.NEXT_ROLE.items():
            first, nxt = bone_map.get(role), bone_map.get(next_role)
            if first not in position or nxt not in position:
                continue
            j_first, j_next = position[first], position[nxt]
            if sk.parents[j_next] != j_first:
                continue  # the next role hangs elsewhere in the role tree: nothing to share
            offset = sk.rest_translations[j_next]
            length = float(np.linalg.norm(offset))
            if length < 1e-9:
                continue
            axis = offset / length
            chain = list(self.segments.get(role, ()))
            helpers = [c for c in children.get(first, ()) if c not in role_bones and c not in chain
                       and not children.get(c) and self._on_axis(rest, names, first, c, axis, length)]
            if not chain and not helpers:
                continue
            shares = [(sub_position[b], self._share(rest, names, first, b, axis, length),
                       quat.multiply(quat.conjugate(self._rest_world(sub_position[first])),
                                     self._rest_world(sub_position[b])))
                      for b in chain + helpers]
            for b in helpers:
                self.helpers.append(b)
            proximal = role.partition(".")[0] in PROXIMAL_TWIST
            plan.append((sub_position[first], j_first, j_next, axis, proximal, bool(chain) and proximal, shares))
        return plan

    @staticmethod
    def _along(rest, names, first, bone, axis):
        """Where `bone`'s head lies on the limb axis from `first`'s head, in `first`'s rest frame
        ((distance along, distance off))."""
        index = {n: i for i, n in enumerate(names)}
        local = np.linalg.inv(rest[index[first]]) @ rest[index[bone]][:, 3]
        along = float(local[:3] @ axis)
        off = float(np.linalg.norm(local[:3] - along * axis))
        return along, off

    def _on_axis(self, rest, names, first, bone, axis, length):
        """A twist helper: its head on the limb's axis, between the two joints."""
        along, off = self._along(rest, names, first, bone, axis)
        return off <= 0.05 * length and -1e-6 <= along <= length * (1.0 + 1e-6)

    def _share(self, rest, names, first, bone, axis, length):
        """The share of the limb's twist a segment or helper takes: how far along the limb it sits."""
        along, _off = self._along(rest, names, first, bone, axis)
        return float(np.clip(along / length, 0.0, 1.0))

    # -- the way back -----------------------------------------------------------------

    def to_rig(self, rotations, translations):
        """Local channels of every real bone ((..., J, 4), (..., J, 3), the rig's order) from
        the solver's local channels on `skeleton` ((..., Js, 4), (..., Js, 3)).

        The bones not driven keep `held`; the root's location places it in armature space
        through whatever is above it.
        """
        rotations = np.asarray(rotations, dtype=float)
        translations = np.asarray(translations, dtype=float)
        lead = rotations.shape[:-2]
        n_rig = len(self.rig_names)
        if lead:
            out_rot = np.broadcast_to(self.held[0], lead + (n_rig, 4)).copy()
            out_loc = np.broadcast_to(self.held[1], lead + (n_rig, 3)).copy()
        else:  # one live frame
            out_rot, out_loc = self.held[0].copy(), self.held[1].copy()
        if self.pass_through:
            out_rot[..., self._role_rig, :] = rotations
            out_loc[..., self._role_rig, :] = translations if self.space_scale == 1.0 else translations / self.space_scale
            return out_rot, out_loc
        want_pos, want_rot = self.skeleton.fk(rotations, translations)
        wanted = self._wanted(rotations, want_rot)
        n_sub = len(self._sub_rig)
        world = np.empty(lead + (n_sub, 4))
        basis = np.empty(lead + (n_sub, 4))
        for idx, par in self._levels:
            rest_rel = self._rest_rel_rotation[idx]
            frame = rest_rel if par[0] < 0 else quat.multiply(world[..., par, :], rest_rel)
            w = wanted[..., idx, :]
            drive = np.isfinite(w[..., 0])
            held_world = quat.multiply(frame, self._held_sub[idx])
            world[..., idx, :] = np.where(drive[..., None], w, held_world)
            local = quat.multiply(quat.conjugate(frame), world[..., idx, :])
            basis[..., idx, :] = np.where(drive[..., None], local, self._held_sub[idx])
        driven_sub = np.isfinite(wanted[(0,) * len(lead)][..., 0]) if lead else np.isfinite(wanted[..., 0])
        rig_index = self._sub_rig[driven_sub]
        out_rot[..., rig_index, :] = quat.normalize(basis[..., driven_sub, :])
        # a driven bone sits at its rest offset (as the solver assumes); the root moves below
        out_loc[..., rig_index, :] = 0.0
        root = self.skeleton.index(self.root)
        out_loc[..., self._root_rig, :] = self._root_location(world, want_pos[..., root, :], lead) / self.space_scale
        return out_rot, out_loc

    def from_rig(self, rig_rotations, rig_locations):
        """The solver's local channels ((Js, 4), (Js, 3)) of a pose of the real rig's bones
        ((J, 4), (J, 3), the rig's order): the reverse of `to_rig` for the role bones (what
        a pose on the armature is, on the role tree)."""
        rig_rotations = np.asarray(rig_rotations, dtype=float)
        rig_locations = np.asarray(rig_locations, dtype=float) * self.space_scale
        if self.pass_through:
            translations = rig_locations[self._role_rig]
            translations[1:] = 0.0
            return rig_rotations[self._role_rig], translations
        n_sub = len(self._sub_rig)
        basis_rot, basis_loc = rig_rotations[self._sub_rig], rig_locations[self._sub_rig]
        world_rot, world_pos = np.empty((n_sub, 4)), np.empty((n_sub, 3))
        for idx, par in self._levels:
            local_rot = quat.multiply(self._rest_rel_rotation[idx], basis_rot[idx])
            local_pos = self._rest_rel_translation[idx] + quat.rotate(self._rest_rel_rotation[idx], basis_loc[idx])
            if par[0] < 0:
                world_rot[idx], world_pos[idx] = local_rot, local_pos
            else:
                world_rot[idx] = quat.multiply(world_rot[par], local_rot)
                world_pos[idx] = world_pos[par] + quat.rotate(world_rot[par], local_pos)
        sk = self.skeleton
        role_world = world_rot[self._role_sub]
        frames = np.where((sk.parents >= 0)[:, None], quat.multiply(role_world[np.maximum(sk.parents, 0)],
                                                                     sk.rest_rotations), sk.rest_rotations)
        rotations = quat.normalize(quat.multiply(quat.conjugate(frames), role_world))
        translations = np.zeros((sk.n_joints, 3))
        root = sk.index(self.root)
        translations[root] = quat.rotate(quat.conjugate(sk.rest_rotations[root]),
                                         world_pos[self._sub_root] - sk.rest_translations[root])
        return rotations, translations

    def _wanted(self, rotations, want_rot, firsts=None):
        """Wanted rotation (..., sub, 4) of each bone the way back computes (NaN: it keeps its
        basis); with `firsts` (sub indices of roles), only those roles' segments are shared."""
        wanted = np.full(rotations.shape[:-2] + (len(self._sub_rig), 4), np.nan)
        wanted[..., self._role_sub, :] = want_rot
        for plan in self._segment_plan:
            if firsts is None or plan[0] in firsts:
                self._share_twist(wanted, want_rot, rotations, *plan)
        return wanted

    def wanted_rotations(self, rotations, translations=None, roles=None, world=None):
        """{bone: rotation (..., 4)} the solved pose gives every driven bone (roles, segments,
        twist helpers), in the frame `skeleton` stands in: what the rig's deforming bones
        should show, however the rig gets them there (`rigify_controls`). `roles`: the role
        bones whose segments to share (default: all); `world`: the pose's FK rotations on
        `skeleton` when the caller has them already."""
        rotations = np.asarray(rotations, dtype=float)
        want_rot = world if world is not None else self.skeleton.fk(rotations, translations)[1]
        firsts = None if roles is None else {self._sub_index[b] for b in roles}
        wanted = self._wanted(rotations, want_rot, firsts)
        names = [self.rig_names[k] for k in self._sub_rig]
        return {names[k]: wanted[..., k, :] for k in range(len(names)) if np.isfinite(wanted[(0,) * (wanted.ndim - 2) + (k, 0)])}

    def shared_rotations(self, rotations, world, roles):
        """`wanted_rotations` of every bone the way back computes, as one array (..., sub, 4)
        (NaN where a bone keeps its basis; `sub_index` gives the rows): the live path's form,
        with no dictionary per frame. `world`: the pose's FK rotations on `skeleton`, in any
        frame turned from the solver's (the result turns with it)."""
        firsts = self._firsts.get(roles)
        if firsts is None:
            firsts = self._firsts[roles] = {self._sub_index[b] for b in roles}
        return self._wanted(np.asarray(rotations, dtype=float), world, firsts)

    @property
    def sub_index(self):
        """{bone: its row in `shared_rotations`}."""
        return self._sub_index

    def _share_twist(self, wanted, want_rot, rotations, first, j_first, j_next, axis, proximal, swing_only,
                     shares):
        """Segments and helpers take the limb's twist by where they sit along it: the blend
        (slerp, by that share) of the limb's top frame and the next role's, turned back onto
        the limb's axis -- Rigify's own rule for its deform segments. The top frame is the
        role's (a forearm keeps its own rotation whole) or, on a limb twisting at its top
        joint (`PROXIMAL_TWIST`), only its swing: there, with segments, the role's first bone
        keeps only its swing (module docstring)."""
        role_world = want_rot[..., j_first, :]
        if proximal:
            top = mul(role_world, _twist(rotations[..., j_first, :], axis) * CONJUGATE)
        else:
            top = role_world
        if swing_only:
            wanted[..., first, :] = top
        limb = rotate(top, axis)  # the limb's direction (the twist does not move it)
        next_world = want_rot[..., j_next, :]
        bones = [bone for bone, _share, _offset in shares]
        shares_along = np.array([share for _bone, share, _offset in shares])
        rest_offsets = np.array([offset for _bone, _share, offset in shares])  # each bone's rest in the role's rest
        tops = np.broadcast_to(top[..., None, :], top.shape[:-1] + (len(bones), 4))
        blend = slerp(tops, np.broadcast_to(next_world[..., None, :], tops.shape), shares_along)
        turn = between_vectors(rotate(blend, axis), np.broadcast_to(limb[..., None, :], blend.shape[:-1] + (3,)))
        wanted[..., bones, :] = mul(mul(turn, blend), rest_offsets)

    def _rest_world(self, sub_index):
        """Armature-space rest rotation of a sub bone."""
        chain = []
        k = sub_index
        while k >= 0:
            chain.append(k)
            k = self._sub_parent[k]
        rotation = quat.IDENTITY
        for k in reversed(chain):
            rotation = quat.multiply(rotation, self._rest_rel_rotation[k])
        return rotation

    def _root_location(self, world, root_position, lead):
        """The root's local location that puts its head at the solver's armature-space place."""
        k = self._sub_root
        parent = self._sub_parent[k]
        if parent < 0:
            frame_rot = np.broadcast_to(self._rest_rel_rotation[k], lead + (4,))
            offset = root_position - self._rest_rel_translation[k]
        else:
            parent_pos = self._held_position(parent, world, lead)
            parent_rot = world[..., parent, :]
            local = quat.rotate(quat.conjugate(parent_rot), root_position - parent_pos)
            offset = local - self._rest_rel_translation[k]
            frame_rot = np.broadcast_to(self._rest_rel_rotation[k], lead + (4,))
        return quat.rotate(quat.conjugate(frame_rot), offset)

    def _held_position(self, sub_index, world, lead):
        """Armature-space head of a bone above the root (its ancestors all held)."""
        chain = []
        k = sub_index
        while k >= 0:
            chain.append(k)
            k = self._sub_parent[k]
        position = np.zeros(lead + (3,))
        rig_locations = self.held[1][self._sub_rig] * self.space_scale
        for k in reversed(chain):
            parent = self._sub_parent[k]
            local = self._rest_rel_translation[k] + quat.rotate(self._rest_rel_rotation[k], rig_locations[k])
            position = local if parent < 0 else position + quat.rotate(world[..., parent, :], local)
        return position


def _twist(q, axis):
    """The twist of quaternions q (..., 4) about a unit axis (3,) (swing-twist split)."""
    along = q[..., 1:] @ axis
    t = np.concatenate((q[..., :1], along[..., None] * axis), axis=-1)
    norm = np.sqrt(np.sum(t * t, axis=-1, keepdims=True))
    return np.where(norm > 1e-9, t / np.where(norm > 1e-9, norm, 1.0), quat.IDENTITY)
