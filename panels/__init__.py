"""DemoBlend's UI: the "DemoBlend" sidebar tab of the 3D viewport and menu entries."""

from ..demoblend_addon.registration import register_modules_factory
from . import capture, clusters, keymaps, main, menus, rig, training

register, unregister = register_modules_factory((main, rig, capture, clusters, training, menus, keymaps))
