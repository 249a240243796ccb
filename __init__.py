"""DemoBlend: model character motion by direct demonstration, then bake it toward targets.

Registration only: every submodule registers its own classes, in order, and unregisters
in reverse.
"""

if "bpy" in locals():
    # "Reload Scripts" re-runs this file in its old namespace: drop the cached submodules
    # and our references to them, or `from . import x` would keep the previous code.
    import sys
    import types

    for _name in [n for n in sys.modules if n.startswith(__name__ + ".")]:
        del sys.modules[_name]
    for _attr, _value in list(globals().items()):
        if isinstance(_value, types.ModuleType) and _value.__name__.startswith(__name__ + "."):
            del globals()[_attr]

import bpy  # noqa: E402,F401  (its presence in globals() marks a reload, above)

from .demoblend_addon import bone_map, capture, capture_props, properties, versioning  # noqa: E402
from .demoblend_addon.registration import register_modules_factory  # noqa: E402
from .demoblend_addon import training  # noqa: E402
from .demoblend_addon import preferences  # noqa: E402
from .demoblend_addon.clusters import controller as cluster_controller  # noqa: E402
from . import operators, panels  # noqa: E402

register, unregister = register_modules_factory(
    (properties, bone_map, capture_props, versioning, capture, training, cluster_controller, preferences, operators,
     panels))
