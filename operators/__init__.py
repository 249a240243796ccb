"""DemoBlend's operators (bpy.types.Operator classes only): thin, they validate, call the core, report."""

from ..demoblend_addon.registration import register_modules_factory
from . import bone_map, capture, clusters, rig, training

register, unregister = register_modules_factory((rig, bone_map, capture, clusters, training))
