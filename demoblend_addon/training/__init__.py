"""The training phase (paper §4-5): clusters solved toward targets, baked into Actions.

- `problem`: a cluster (the Scene's PropertyGroup, or a plain `ClusterSpec`) -> a cached
  solver `InverseBlender` on its armature; Empties -> armature-space targets.
- `bake`: one target -> one verified Action (`bake_target`).
- `follow`: live re-solving toward a moving Empty, with environment contact feedback.
- `coverage`: error maps over a sphere or box of targets (RBF vs inverse blending).
- `batch`: many targets -> many Actions, with progress and cancel.
- `export`: baked Actions through Blender's glTF 2.0 / FBX exporters plus a JSON sidecar.

Everything here runs on Blender's main thread; the operators (operators/training.py) only
check their input, call these and report.
"""

from ..registration import register_modules_factory
from ..clusters import clips
from . import follow, properties

register, unregister = register_modules_factory((properties, clips, follow))
