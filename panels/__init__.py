"""DemoBlend's UI: the "DemoBlend" sidebar tab of the 3D viewport and menu entries."""

from . import capture, keymaps, main, menus, rig

_modules = (main, rig, capture, menus, keymaps)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
