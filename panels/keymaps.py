"""DemoBlend's shortcut: Shift+Alt+R in the 3D Viewport starts/stops recording a take.

One item in the add-on keyconfig (the user can rebind it in Preferences > Keymap); it is
removed exactly, item by item, on unregister.
"""

import bpy

#: (keymap name, space type, operator, event type, modifiers)
RECORD_KEY = ("3D View", "VIEW_3D", "demoblend.record", "R", {"shift": True, "alt": True})

_items = []


def register():
    keyconfig = bpy.context.window_manager.keyconfigs.addon
    if keyconfig is None:  # background mode without a window manager keyconfig
        return
    name, space, idname, key, modifiers = RECORD_KEY
    keymap = keyconfig.keymaps.new(name=name, space_type=space)
    item = keymap.keymap_items.new(idname, type=key, value="PRESS", **modifiers)
    item.properties.mode = "TOGGLE"
    _items.append((keymap, item))


def unregister():
    for keymap, item in _items:
        try:
            keymap.keymap_items.remove(item)
        except (ReferenceError, RuntimeError):  # the keyconfig went first (Blender quitting)
            pass
    _items.clear()
