"""DemoBlend's UI: the "DemoBlend" sidebar tab of the 3D viewport and menu entries."""

from . import main, menus, rig

_modules = (main, rig, menus)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
