"""DemoBlend's core: the bpy glue (properties, rig bridge, actions) and the bpy-free device layer.

This file itself imports nothing from Blender, so `demoblend_addon.devices` can be imported
in a plain Python process; the submodules that need bpy import it themselves.
"""
