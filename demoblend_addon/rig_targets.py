"""What a capture session drives on an armature: the live pose and the recorded take.

`capture_rig(obj, bone_map)` gives the session its `CaptureRig`: the solver's role tree of
the rig (`role_skeleton.RoleSkeleton`: roots with parents, twist segments, bones between
roles) over the bulk pose I/O of a `rig.RigBridge`. Its `skeleton` is the one the mappers
solve on; `write_pose` puts one solved frame on the armature, `write_action` a whole take
into one Action (through `actions.write_pose_action`). A generated Rigify rig gets
`rigify_controls.RigifyControlRig` instead, which poses and keys the rig's controls.
`begin` / `end` bracket a stream (Rigify switches the arms to FK for it).
"""

from __future__ import annotations

import numpy as np

from . import actions
from .rig import RigBridge
from .role_skeleton import RoleSkeleton


class CaptureRig:
    """The role tree of one armature for the mappers, and the way back onto its bones.

    Duck-types the parts of `RigBridge` a session uses (`skeleton`, `matches`,
    `write_pose`); `rig` is the RigBridge of every bone.
    """

    def __init__(self, obj, bone_map, rig=None):
        self.object_name = obj.name
        self.bone_map = bone_map
        self.rig = rig or RigBridge(obj)
        sk = self.rig.skeleton
        parents = [None if p < 0 else sk.names[p] for p in sk.parents]
        standing = world_standing_rest(obj, sk.rest_matrices)
        # bones the mapping does not drive keep the pose they have now (their rest, or
        # the frame of their own animation the stream starts on); the roles are solved
        # where they stand in the world (Z up, metres), whatever the object's turn and scale
        self.roles = RoleSkeleton(sk.names, parents, standing.rest, bone_map,
                                  held=self.rig.read_pose(obj), space_scale=standing.scale)
        self.skeleton = self.roles.skeleton
        index = {n: i for i, n in enumerate(sk.names)}
        self._driven_indices = tuple(index[n] for n in self.roles.driven)

    @property
    def warnings(self):
        return self.rig.warnings

    def matches(self, obj):
        """True while the armature still has the bones this was built for."""
        return self.rig.matches(obj)

    def rebuilt(self, obj):
        """A CaptureRig of `obj` now, when its role tree is still this one's (the same bones
        after an undo, perhaps in other rotation modes), else None."""
        other = capture_rig(obj, self.bone_map)
        return other if other.skeleton.names == self.skeleton.names else None

    def begin(self, obj):
        """A stream starts on `obj` (nothing to prepare on a plain rig)."""

    def end(self, obj):
        """The stream on `obj` ended."""

    def read_pose(self, obj):
        """The armature's current pose as local channels on `skeleton` ((Js, 4), (Js, 3))."""
        return self.roles.from_rig(*self.rig.read_pose(obj))

    def write_pose(self, obj, rotations, translations):
        """One solved frame (local channels on `skeleton`) onto the armature, in bulk."""
        rig_rotations, rig_locations = self.roles.to_rig(rotations, translations)
        self.rig.write_pose(obj, rig_rotations, rig_locations, changed=self._driven_indices)

    def write_action(self, obj, rotations, translations, frames, *, name, param_frame=None, metadata=None):
        """A take's solved frames ((N, Js, 4), (N, Js, 3)) as one Action on `obj`; returns it."""
        rig_rotations, rig_locations = self.roles.to_rig(rotations, translations)
        return actions.write_pose_action(obj, self.rig, rig_rotations, rig_locations, frames, name=name,
                                         root_bone=self.roles.root, driven_bones=self.driven_bones(rig_rotations),
                                         param_frame=param_frame, metadata=metadata)

    def driven_bones(self, rig_rotations):
        """The bones a take keys: every role bone and segment, and any other bone that moved."""
        driven = set(self.roles.driven)
        moved = np.any(np.abs(rig_rotations - rig_rotations[:1]) > 1e-6, axis=(0, 2))
        return [n for n, m in zip(self.rig.skeleton.names, moved) if n in driven or m]


class StandingRest:
    """Rest matrices (J, 4, 4) as the bones stand in the world, less the object's location:
    turned by the object's rotation, positions times its (uniform) `scale`."""

    def __init__(self, rest, scale):
        self.rest, self.scale = rest, scale


def world_standing_rest(obj, rest):
    """The `StandingRest` of armature-space rest matrices `rest` of `obj`.

    A rig scaled unevenly cannot be solved in metres: RigError naming the object."""
    from .rig import RigError

    matrix = np.array(obj.matrix_world, dtype=float)
    scales = np.linalg.norm(matrix[:3, :3], axis=0)
    if scales.min() <= 0.0 or scales.max() - scales.min() > 1e-3 * scales.max():
        raise RigError(f"armature '{obj.name}' is scaled unevenly ({', '.join(f'{s:g}' for s in scales)}): "
                       "apply its scale (Object > Apply > Scale) before streaming onto it")
    scale = float(scales.mean())
    turn = matrix[:3, :3] / scales
    standing = np.array(rest, dtype=float)
    standing[:, :3, :3] = turn @ standing[:, :3, :3]
    standing[:, :3, 3] = scale * (standing[:, :3, 3] @ turn.T)
    return StandingRest(standing, scale)


def capture_rig(obj, bone_map):
    """The `CaptureRig` a session drives `obj` through: Rigify's controls on a generated
    Rigify rig whose deform bones are mapped, else the mapped bones themselves."""
    from . import rigify_controls

    rig = RigBridge(obj)
    if rigify_controls.control_set(obj, bone_map) is not None:
        return rigify_controls.RigifyControlRig(obj, bone_map, rig)
    return CaptureRig(obj, bone_map, rig)
