"""Armature-space poses: joint world transforms of a clip frame, a blend or a solve result.

What callers need after a solve -- where the wrist is, where the index finger points, the
pose to compare with Blender's evaluated armature -- without building root / translation
arrays for `Skeleton.fk` by hand. "World" here is armature space (Blender's
`PoseBone.matrix`, Z up); the armature object's own transform is the caller's.
"""

from dataclasses import dataclass

import numpy as np

from . import quat
from .skeleton import Skeleton, compose_matrices


def root_translations(skeleton, root_translation, lead=()):
    """Per-joint pose translations (..., J, 3): the root's `location`, zero for the others."""
    translations = np.zeros(tuple(lead) + (skeleton.n_joints, 3))
    if root_translation is not None:
        translations[..., 0, :] = root_translation
    return translations


@dataclass(frozen=True, eq=False)
class WorldPose:
    """Joint transforms in armature space: positions (..., J, 3), rotations (..., J, 4).

    Leading axes are frames, examples or both, as the call that made it says. Look joints
    up by name (or index): `position("hand.R")`, `point("hand.R", offset)`,
    `direction("index_03.R", axis)`.
    """

    skeleton: Skeleton
    positions: np.ndarray
    rotations: np.ndarray

    @classmethod
    def of(cls, skeleton, rotations, root_translation=None):
        """Forward kinematics of local rotations (..., J, 4) and the root's location (..., 3)."""
        rotations = np.asarray(rotations, dtype=float)
        translations = root_translations(skeleton, root_translation, rotations.shape[:-2])
        positions, world_rotations = skeleton.fk(rotations, translations)
        return cls(skeleton, positions, world_rotations)

    def position(self, joint):
        """Head of `joint` (..., 3)."""
        return self.positions[..., self.skeleton.index(joint), :]

    def rotation(self, joint):
        """Armature-space rotation of `joint` (..., 4), w-first."""
        return self.rotations[..., self.skeleton.index(joint), :]

    def point(self, joint, offset=(0.0, 0.0, 0.0)):
        """A point fixed in `joint`'s frame (e.g. a constraint's offset), in armature space (..., 3)."""
        j = self.skeleton.index(joint)
        return self.positions[..., j, :] + quat.rotate(self.rotations[..., j, :], np.asarray(offset, dtype=float))

    def direction(self, joint, axis):
        """A direction fixed in `joint`'s frame (e.g. a pointing axis), in armature space (..., 3)."""
        return quat.rotate(self.rotation(joint), np.asarray(axis, dtype=float))

    @property
    def matrices(self):
        """Pose matrices (..., J, 4, 4), Blender `PoseBone.matrix`."""
        return compose_matrices(self.positions, self.rotations)
