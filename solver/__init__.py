"""DemoBlend's solver: kinematics, arm IK, calibration, blending and inverse blending.

Pure numpy + scipy: this package never imports bpy, so it runs (and is tested) in any
Python process. Imports inside it are relative only, so it works both as the top-level
package `solver` and as a sub-package of the installed extension.
"""

from .errors import SolverError
from .skeleton import Skeleton, bone_rest_matrix, compose_matrices, skeleton_from_bone_table
from . import quat

__all__ = ["SolverError", "Skeleton", "bone_rest_matrix", "compose_matrices", "quat", "skeleton_from_bone_table"]
