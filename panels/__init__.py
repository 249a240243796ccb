"""DemoBlend's UI: the "DemoBlend" sidebar tab of the 3D viewport and menu entries."""

from ..demoblend_addon.registration import register_modules_factory
from . import capture, keymaps, main, menus, rig

register, unregister = register_modules_factory((main, rig, capture, menus, keymaps))
