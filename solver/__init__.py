"""DemoBlend's solver: kinematics, arm IK, calibration, blending and inverse blending.

Pure numpy + scipy: this package never imports bpy, so it runs (and is tested) in any
Python process. Blending and inverse blending need numpy only (Blender bundles numpy, not
scipy); scipy, where present, speeds up small linear solves and is required only by the
Nelder-Mead optimizer. Imports inside it are relative only, so it works both as the top-level
package `solver` and as a sub-package of the installed extension.

Inverse blending in three calls (paper §5; see `inverse_blend`):

    cluster = Cluster([MotionClip(skeleton, rotations, root, fps, param_frame, frame_start=1), ...])
    blender = InverseBlender(cluster, PositionConstraint("hand.R"), k=8)   # once
    result = blender.solve(target)              # per target (warm_start= for live follow)
    motion = blender.blend_motion(result)       # the whole time-aligned motion, to bake
"""

from .errors import SolverError
from .skeleton import Skeleton, bone_rest_matrix, compose_matrices, skeleton_from_bone_table
from . import quat
from .clip import MotionClip
from .pose import WorldPose
from .align import Timeline, aligned_timeline, align_clips, warp_frames
from .blend import COMMON_STARTS, Cluster, blend_quaternions, blend_translations, cluster_reference, normalize_weights
from .constraints import (
    Constraint, ConstraintSet, HeightRangeConstraint, PlanarConstraint, PointingConstraint,
    PositionConstraint, RotationConstraint,
)
from .rbf import default_sigma, project_weights, rbf_weights
from .optimize import OPTIMIZERS
from .inverse_blend import InverseBlender
from .solve_result import BatchResult, SolveResult
from .bvh import BvhMotion, parse_bvh, read_bvh
from . import ik, calibration, legs, shoulders, tpose_checks
from .ik import ArmBatchSolution, ArmChain, ArmSolution, TorsoCapsule, solve_arm_batch
from .ik_scalar import solve_arm
from .calibration import Calibration, MappedFrame, calibrate, map_frame, mounting_offset, scale_factor
from .spine import SpineChain, distribute_spine

__all__ = [
    "SolverError", "Skeleton", "bone_rest_matrix", "compose_matrices", "quat", "skeleton_from_bone_table",
    "MotionClip", "WorldPose", "COMMON_STARTS", "Timeline", "aligned_timeline", "align_clips", "warp_frames",
    "Cluster", "blend_quaternions", "blend_translations", "cluster_reference", "normalize_weights",
    "Constraint", "ConstraintSet", "HeightRangeConstraint", "PlanarConstraint", "PointingConstraint",
    "PositionConstraint", "RotationConstraint",
    "default_sigma", "project_weights", "rbf_weights",
    "OPTIMIZERS", "BatchResult", "InverseBlender", "SolveResult",
    "BvhMotion", "parse_bvh", "read_bvh",
    "ik", "calibration", "legs", "shoulders", "tpose_checks",
    "ArmBatchSolution", "ArmChain", "ArmSolution", "TorsoCapsule", "solve_arm", "solve_arm_batch",
    "Calibration", "MappedFrame", "SpineChain", "calibrate", "distribute_spine", "map_frame",
    "mounting_offset", "scale_factor",
]
