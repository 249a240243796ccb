"""What both live mappers (`mapping.TrackerMapper`, `vest.VestMapper`) share: the bone-map
check, the `MappedPose` they return, held samples and sign-continuous quaternions.

A *bone map* is DemoBlend's role -> bone name table (`body.ROLES`; ``spine`` an ordered
list); "mapping" in the solver always means the live mapping of device parts onto a rig
pose (paper §3), never that table. Pure numpy.
"""

from dataclasses import dataclass

import numpy as np

from . import quat
from .errors import SolverError
from .skeleton import Skeleton


def check_bone_map(skeleton, bone_map, required):
    """Raise a SolverError naming every required role the bone map lacks, or every role
    whose bone is not in the skeleton; return the map as a plain dict."""
    if not isinstance(skeleton, Skeleton):
        raise SolverError("the mapping needs a solver Skeleton")
    try:
        bone_map = dict(bone_map)
    except (TypeError, ValueError):
        raise SolverError("the bone map must be a dict of role -> bone name") from None
    missing = []
    for role in required:
        value = bone_map.get(role)
        if role == "spine":
            if isinstance(value, str):
                value = [value]
            if not value:
                missing.append(role)
        elif not value:
            missing.append(role)
    if missing:
        raise SolverError(
            f"the bone map has no bone for role{'s' if len(missing) > 1 else ''} {', '.join(missing)}: "
            f"assign {'them' if len(missing) > 1 else 'it'} in the rig's bone map")
    unknown = []
    for role, value in bone_map.items():
        if not value:
            continue
        for bone in ([value] if isinstance(value, str) else list(value)):
            if bone not in skeleton._index:
                unknown.append(f"{role} -> '{bone}'")
    if unknown:
        raise SolverError(f"the bone map names bones this armature does not have: {', '.join(unknown)}")
    if isinstance(bone_map.get("spine"), str):
        bone_map["spine"] = [bone_map["spine"]]
    return bone_map


@dataclass(frozen=True, eq=False)
class MappedPose:
    """One mapped frame (or a batch: every array with a leading frame axis).

    rotations / translations: local pose channels of the whole skeleton (J, 4) / (J, 3).
    reached, clearance, swivel, wrist_targets, wrist_positions, elbow_positions: per arm
        side ('L', 'R'); see `mapping`'s module docstring.
    root_position / root_rotation: the root bone's armature-space transform.
    """

    rotations: np.ndarray
    translations: np.ndarray
    reached: dict
    clearance: dict
    swivel: dict
    wrist_targets: dict
    wrist_positions: dict
    elbow_positions: dict
    root_position: np.ndarray
    root_rotation: np.ndarray

    @property
    def is_batch(self):
        return self.rotations.ndim == 3

    def __len__(self):
        if not self.is_batch:
            raise TypeError("a single MappedPose has no length")
        return self.rotations.shape[0]

    def __getitem__(self, i):
        if not self.is_batch:
            raise TypeError("a single MappedPose cannot be indexed")
        pick = lambda d: {side: v[i] for side, v in d.items()}
        return MappedPose(self.rotations[i], self.translations[i],
                          {k: bool(v[i]) for k, v in self.reached.items()},
                          {k: float(v[i]) for k, v in self.clearance.items()},
                          {k: float(v[i]) for k, v in self.swivel.items()},
                          pick(self.wrist_targets), pick(self.wrist_positions), pick(self.elbow_positions),
                          self.root_position[i], self.root_rotation[i])


NAN3 = np.full(3, np.nan)


def calibration_mismatch(made_for, rig_bones, parts):
    """Why a calibration measured with `made_for` ({part: bone}) does not fit a rig mapping
    `rig_bones` ({part: bone}), looking at `parts`; None when it fits. The one fit rule of
    both mappers and the add-on's adapter."""
    for part in parts:
        calibrated, here = made_for.get(part), rig_bones.get(part)
        if calibrated != here:
            return (f"the calibration was made for bone '{calibrated}' as '{part}', this rig maps '{here}': "
                    "calibrate again for this rig")
    return None


def align_to_previous(pose, previous):
    """Flip each bone's quaternion to the hemisphere of the previous frame's (in place)."""
    if previous is not None:
        dots = np.einsum("ij,ij->i", pose, previous)
        if not dots.min() >= 0.0:  # one reduction in the common case (NaN: row by row)
            pose[dots < 0.0] *= -1.0
    return pose


def continuous(poses, previous):
    """Batch version of `align_to_previous`, frame after frame (in place)."""
    if previous is not None:
        align_to_previous(poses[0], previous)
    return quat.make_continuous(poses, axis=0)


def forward_fill(values, held, label):
    """Rows of NaN take the last valid row (or `held` before the first); returns
    (filled, seen) where seen[f] says whether any value exists up to frame f."""
    values = np.array(values, dtype=float)
    valid = np.all(np.isfinite(values.reshape(values.shape[0], -1)), axis=1)
    n = values.shape[0]
    index = np.where(valid, np.arange(n), -1)
    np.maximum.accumulate(index, out=index)
    seen = index >= 0
    filled = values[np.maximum(index, 0)]
    if held is not None:
        filled[~seen] = held
        seen[:] = True
    return filled, seen
