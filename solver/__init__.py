"""DemoBlend's solver: kinematics, arm IK, calibration, blending and inverse blending.

Pure numpy + scipy: this package never imports bpy, so it runs (and is tested) in any
Python process. Imports inside it are relative only, so it works both as the top-level
package `solver` and as a sub-package of the installed extension.
"""

from .errors import SolverError
from .skeleton import Skeleton, compose_matrices
from . import quat

__all__ = ["SolverError", "Skeleton", "compose_matrices", "quat"]
