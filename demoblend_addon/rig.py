"""Armature <-> solver bridge: a `solver.Skeleton` from any armature, and poses in bulk.

`RigBridge` is built once per armature (and rebuilt when its bones change). It orders the
bones parents-first for the solver, remembers how that order maps onto `pose.bones`, and
reads or writes a whole pose with one `foreach_get` / `foreach_set` per property, so the
live mapping never pays per-bone Python or depsgraph costs.
"""

import numpy as np

from ..solver import Skeleton, quat
from ..solver.errors import SolverError


#: the largest value a float property of Blender holds
_FLOAT32_MAX = float(np.finfo(np.float32).max)
#: ... squared: a sum of squares at most this has every value within it (one reduction)
_FLOAT32_MAX_SQUARED = _FLOAT32_MAX * _FLOAT32_MAX


class RigError(SolverError):
    """An armature the bridge cannot drive as it is (the message names the bones)."""


def _topological_order(names, parent_names):
    index = {n: i for i, n in enumerate(names)}
    order, placed = [], set()
    children = {}
    roots = []
    for n, p in zip(names, parent_names):
        (children.setdefault(p, []) if p is not None else roots).append(n)
    stack = list(reversed(roots))
    while stack:
        n = stack.pop()
        order.append(index[n])
        placed.add(n)
        stack.extend(reversed(children.get(n, [])))
    return np.array(order, dtype=np.int64)


def _matrices(collection, attribute):
    n = len(collection)
    flat = np.empty(n * 16, dtype=np.float32)
    collection.foreach_get(attribute, flat)
    # bpy matrices are stored column-major: transpose each to numpy's row-major.
    return flat.reshape(n, 4, 4).transpose(0, 2, 1).astype(np.float64)


class RigBridge:
    """Skeleton and bulk pose I/O of one armature object.

    Solver order (parents first) is the order of `skeleton.names`; `pose.bones` order may
    differ, and `_to_pose` / `_from_pose` translate between them.
    """

    def __init__(self, armature_object):
        if armature_object is None or armature_object.type != "ARMATURE":
            name = getattr(armature_object, "name", None)
            raise RigError(f"'{name}' is not an armature object")
        self.object_name = armature_object.name
        data = armature_object.data
        bones = data.bones
        bone_names = [b.name for b in bones]
        parent_names = [b.parent.name if b.parent else None for b in bones]
        order = _topological_order(bone_names, parent_names)
        names = [bone_names[i] for i in order]
        position = {n: k for k, n in enumerate(names)}
        parents = [-1 if parent_names[i] is None else position[parent_names[i]] for i in order]
        rest = _matrices(bones, "matrix_local")[order]
        self.skeleton = Skeleton.from_rest_matrices(names, parents, rest)
        pose_names = [pb.name for pb in armature_object.pose.bones]
        pose_position = {n: k for k, n in enumerate(pose_names)}
        # solver index -> pose.bones index
        self._to_pose = np.array([pose_position[n] for n in names], dtype=np.int64)
        self._n = len(names)
        self._pose_names = tuple(pose_names)
        # pose.bones indices of bones that keep another rotation mode (written one by one)
        self._other_mode = [k for k, pb in enumerate(armature_object.pose.bones)
                            if pb.rotation_mode != "QUATERNION"]
        self.warnings = self._unsupported(armature_object)
        self._write_buffers = None  # (rotations, locations) float32 in pose.bones order, made on the first write

    @staticmethod
    def _unsupported(armature_object):
        """Bones whose settings make Blender's evaluation differ from plain FK, by reason."""
        problems = []
        off_rotation = [b.name for b in armature_object.data.bones if not b.use_inherit_rotation]
        scale = [b.name for b in armature_object.data.bones if b.inherit_scale != "FULL"]
        non_local = [b.name for b in armature_object.data.bones if not b.use_local_location]
        euler = [pb.name for pb in armature_object.pose.bones if pb.rotation_mode != "QUATERNION"]
        if off_rotation:
            problems.append(f"bones that do not inherit rotation: {', '.join(off_rotation)}")
        if scale:
            problems.append(f"bones with partial scale inheritance: {', '.join(scale)}")
        if non_local:
            problems.append(f"bones with parent-space location: {', '.join(non_local)}")
        if euler:
            problems.append(f"bones not in quaternion rotation mode (written through Euler): {', '.join(euler)}")
        return problems

    def matches(self, armature_object):
        """True while the armature still has the bones this bridge was built for."""
        return (
            armature_object.name == self.object_name
            and tuple(pb.name for pb in armature_object.pose.bones) == self._pose_names
            and [k for k, pb in enumerate(armature_object.pose.bones)
                 if pb.rotation_mode != "QUATERNION"] == self._other_mode
        )

    # -- poses ------------------------------------------------------------------------

    def read_pose(self, armature_object):
        """(rotations (J, 4), locations (J, 3)) of the current pose in solver order.

        Bones in an Euler or axis-angle mode are read through their own rotation.
        """
        pose_bones = armature_object.pose.bones
        q = np.empty(self._n * 4, dtype=np.float32)
        loc = np.empty(self._n * 3, dtype=np.float32)
        pose_bones.foreach_get("rotation_quaternion", q)
        pose_bones.foreach_get("location", loc)
        q = q.reshape(-1, 4).astype(np.float64)
        loc = loc.reshape(-1, 3).astype(np.float64)
        for k in self._other_mode:
            q[k] = pose_bones[k].matrix_basis.to_quaternion()
        return quat.normalize(q[self._to_pose]), loc[self._to_pose]

    def write_pose(self, armature_object, rotations, locations=None, changed=None):
        """Set the whole pose (solver order) in one bulk write per property.

        Never changes the rig's settings (rotation modes, inheritance): bones in another
        rotation mode get the same rotation expressed in their own mode -- one by one, so
        `changed` (solver indices of the bones whose rotation may differ from what they
        hold) keeps the others out of that loop.
        """
        rotations = np.asarray(rotations, dtype=np.float64)
        if rotations.shape != (self._n, 4):
            raise RigError(f"pose for '{self.object_name}' has shape {rotations.shape}, expected ({self._n}, 4)")
        pose_bones = armature_object.pose.bones
        if len(pose_bones) != self._n:
            raise RigError(f"the bones of '{armature_object.name}' changed ({len(pose_bones)} bones, the pose is "
                           f"for {self._n}): not written")
        self._refuse_non_finite(rotations, "rotation")
        if locations is not None:
            locations = np.asarray(locations, dtype=np.float64)
            self._refuse_non_finite(locations, "location")
        # Blender's order and type, in buffers kept from frame to frame (foreach_set copies them)
        buffers = self._write_buffers
        if buffers is None:
            buffers = self._write_buffers = (np.empty((self._n, 4), dtype=np.float32),
                                             np.empty((self._n, 3), dtype=np.float32))
        q, loc = buffers
        q[self._to_pose] = rotations
        pose_bones.foreach_set("rotation_quaternion", q.ravel())
        if locations is not None:
            loc[self._to_pose] = locations
            pose_bones.foreach_set("location", loc.ravel())
        if self._other_mode:
            other = self._other_mode if changed is None else self._other_mode_among(changed)
            for k in other:
                _set_rotation_in_mode(pose_bones[k], q[k])
        # foreach_set bypasses RNA updates: tag the object once so the depsgraph re-evaluates
        # the pose (one tag per write, not one per bone) -- the tag Blender's own pose edits
        # give (ID_RECALC_GEOMETRY), without the whole-object tag's cost
        armature_object.update_tag(refresh={"DATA"})

    def _refuse_non_finite(self, values, what, rows=None):
        """RigError naming the bone and the frame when a value to write is NaN, infinite or
        beyond Blender's float32 (it would become infinite there, and every evaluation after
        would carry it). `rows`: the solver indices of `values`' rows (default: all bones)."""
        flat = values.ravel()
        if np.dot(flat, flat) <= _FLOAT32_MAX_SQUARED:  # the common case in one reduction; False for NaN
            return
        magnitude = np.abs(values)
        if magnitude.max() <= _FLOAT32_MAX:  # large, but every value fits
            return
        import bpy

        bad = ~(magnitude <= _FLOAT32_MAX).all(axis=-1)
        first = int(np.flatnonzero(bad)[0])
        bone = self.skeleton.names[first if rows is None else int(rows[first])]
        raise RigError(f"the {what} of bone '{bone}' at frame {bpy.context.scene.frame_current} is not finite "
                       f"({int(bad.sum())} bones in all): the pose was not written")

    def _other_mode_among(self, changed):
        """pose.bones indices of the bones in another rotation mode among solver indices `changed`."""
        key = tuple(changed)
        cached = getattr(self, "_other_cache", None)
        if cached is None or (cached[0] is not key and cached[0] != key):
            wanted = {int(self._to_pose[j]) for j in key}
            cached = self._other_cache = (key, [k for k in self._other_mode if k in wanted])
        return cached[1]

    def pose_matrices(self, armature_object):
        """Blender's evaluated armature-space `PoseBone.matrix` (J, 4, 4), solver order."""
        return _matrices(armature_object.pose.bones, "matrix")[self._to_pose]


def _set_rotation_in_mode(pose_bone, q):
    from mathutils import Quaternion

    rotation = Quaternion(q)
    if pose_bone.rotation_mode == "AXIS_ANGLE":
        axis, angle = rotation.to_axis_angle()
        pose_bone.rotation_axis_angle = (angle, *axis)
    else:
        pose_bone.rotation_euler = rotation.to_euler(pose_bone.rotation_mode, pose_bone.rotation_euler)
