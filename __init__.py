"""DemoBlend: model character motion by direct demonstration, then bake it toward targets.

Registration only: every submodule registers its own classes, in order, and unregisters
in reverse.
"""

if "bpy" in locals():
    # "Reload Scripts": drop this package's cached submodules so the imports below load
    # the edited code, not the modules of the previous enable.
    import sys

    for _name in [n for n in sys.modules if n.startswith(__name__ + ".")]:
        del sys.modules[_name]

import bpy  # noqa: E402,F401  (its presence in globals() marks a reload, above)

from .demoblend_addon import properties, versioning  # noqa: E402
from . import operators, panels  # noqa: E402

_modules = (properties, versioning, operators, panels)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
