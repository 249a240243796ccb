"""DemoBlend's operators (bpy.types.Operator classes only): thin, they validate, call the core, report."""

from . import bone_map, capture, rig

_modules = (rig, bone_map, capture)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
