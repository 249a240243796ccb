"""DemoBlend's shortcuts: the controller's commands as keys, so nothing needs a WiiMote.

Shift+Alt+R starts/stops recording a take (`demoblend.record`); every other key runs a
row of the command table through `demoblend.command_run`, the same row the WiiMote
button runs (`COMMAND_KEYS`), in the 3D Viewport and in the Dope Sheet / Action Editor
(where the marks are). They live in the add-on keyconfig (the user rebinds them in
Preferences > Keymap) and are removed exactly, item by item, on unregister.
"""

import bpy

#: (keymap name, space type, operator, event type, modifiers)
RECORD_KEY = ("3D View", "VIEW_3D", "demoblend.record", "R", {"shift": True, "alt": True})
#: the keymaps the command keys go in: (name, space type)
COMMAND_KEYMAPS = (("3D View", "VIEW_3D"), ("Dopesheet", "DOPESHEET_EDITOR"))
MODIFIERS = {"shift": True, "alt": True}
#: command-table row -> key (with Shift+Alt); the WiiMote button of the default mapping in the comment
COMMAND_KEYS = (
    ("param_mark", "B"),                  # B
    ("param_nudge_back", "MINUS"),        # -
    ("param_nudge_forward", "EQUAL"),     # +
    ("cluster_new", "ONE"),               # 1
    ("example_replay", "TWO"),            # 2
    ("example_step_previous", "LEFT_ARROW"),  # D-pad left
    ("example_step_next", "RIGHT_ARROW"),     # D-pad right
    ("view_cycle", "UP_ARROW"),           # D-pad up
    ("phase_toggle", "DOWN_ARROW"),       # D-pad down
    ("calibrate", "HOME"),                # Home
    ("trim_start", "LEFT_BRACKET"),       # (keys only)
    ("trim_end", "RIGHT_BRACKET"),
)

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
    for name, space in COMMAND_KEYMAPS:
        keymap = keyconfig.keymaps.new(name=name, space_type=space)
        for command, key in COMMAND_KEYS:
            item = keymap.keymap_items.new("demoblend.command_run", type=key, value="PRESS", **MODIFIERS)
            item.properties.name = command
            _items.append((keymap, item))


def unregister():
    for keymap, item in _items:
        try:
            keymap.keymap_items.remove(item)
        except (ReferenceError, RuntimeError):  # the keyconfig went first (Blender quitting)
            pass
    _items.clear()
