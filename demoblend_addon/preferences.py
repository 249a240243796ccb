"""The add-on preferences: the WiiMote mapping, per phase, editable in Preferences > Add-ons.

Each WiiMote button has one field per phase holding the name of the command-table row it
runs (`commands.COMMANDS`: `record_toggle`, `param_mark`, `example_step_next`, ...; the field
offers them as you type). An empty field leaves the button to its every-phase binding:
A records, B marks, Home calibrates, and while training the D-pad and 1 move the followed
target and + turns tilt steering on and off (the training tools' rows). Editing a field rebinds at once
(`commands.PHASE_BINDINGS`); the defaults are `DEFAULT_MAPPING`. Saved with Blender's
preferences.

Home calibrates in both phases (the shipped takes hold their T-pose with it, and the take
processor finds it there); the phase switches with D-pad down while modeling and with 2
while training (the D-pad belongs to the followed target there; while a target is
followed the training column counts in either phase: `clusters.controller.controller_phase`).
"""

import bpy

from . import commands

#: the extension's package (`bl_ext.<repo>.demoblend`): the preferences' bl_idname
ADDON_PACKAGE = __package__.rpartition(".")[0]

#: button -> (modeling command, training command); '' = the button's every-phase binding
DEFAULT_MAPPING = {
    "a": ("record_toggle", ""),
    "b": ("param_mark", ""),
    "minus": ("param_nudge_back", ""),
    "plus": ("param_nudge_forward", ""),
    "one": ("cluster_new", ""),
    "two": ("example_replay", "phase_toggle"),
    "left": ("example_step_previous", ""),
    "right": ("example_step_next", ""),
    "up": ("view_cycle", ""),
    "down": ("phase_toggle", ""),
    "home": ("calibrate", ""),
}
PHASE_FIELDS = (("MODELING", "modeling"), ("TRAINING", "training"))


def field_name(phase, button):
    """The preferences field of `button` in `phase`: 'wiimote_modeling_a', ..."""
    return f"wiimote_{dict(PHASE_FIELDS)[phase]}_{button}"


def _search_commands(_self, _context, text):
    text = text.strip().lower()
    return [(name, command.description) for name, command in commands.COMMANDS.items() if text in name]


def _mapping_changed(preferences, _context):
    apply_mapping(preferences)


def apply_mapping(preferences=None):
    """Bind the WiiMote's buttons per phase from `preferences` (None: the defaults)."""
    commands.clear_phase_bindings(commands.WIIMOTE)
    for button, defaults in DEFAULT_MAPPING.items():
        for (phase, _key), default in zip(PHASE_FIELDS, defaults):
            name = getattr(preferences, field_name(phase, button)) if preferences is not None else default
            if name.strip():
                commands.bind(commands.WIIMOTE, button, name.strip(), phase=phase)


def _fields():
    fields = {}
    for button, defaults in DEFAULT_MAPPING.items():
        label = commands.button_label(button)
        for (phase, key), default in zip(PHASE_FIELDS, defaults):
            fields[field_name(phase, button)] = bpy.props.StringProperty(
                name=f"{label} ({key})", default=default, search=_search_commands, update=_mapping_changed,
                description=f"Command the WiiMote's {label} runs in the {key} phase (empty: its every-phase "
                            "binding)")
    return fields


class DemoBlendPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE
    __annotations__ = _fields()

    def draw(self, _context):
        layout = self.layout
        layout.label(text="WiiMote buttons: a command of the table per phase (empty: the every-phase binding)")
        grid = layout.grid_flow(row_major=True, columns=4, even_columns=False, align=True)
        for heading in ("Button", "Modeling", "Training", "Every phase"):
            grid.label(text=heading)
        for button in DEFAULT_MAPPING:
            grid.label(text=commands.button_label(button))
            for phase, _key in PHASE_FIELDS:
                name = getattr(self, field_name(phase, button)).strip()
                cell = grid.row()
                cell.alert = bool(name) and name not in commands.COMMANDS  # no such row (yet)
                cell.prop(self, field_name(phase, button), text="")
            grid.label(text=commands.BINDINGS.get((commands.WIIMOTE, button), "-"))
        layout.label(text="The same commands are keys (Shift+Alt, in the 3D Viewport and the Dope Sheet): "
                          "Preferences > Keymap")


def preferences():
    """The add-on's preferences, or None (not enabled through the preferences)."""
    addon = bpy.context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None


def register():
    bpy.utils.register_class(DemoBlendPreferences)
    apply_mapping(preferences())


def unregister():
    commands.clear_phase_bindings(commands.WIIMOTE)
    bpy.utils.unregister_class(DemoBlendPreferences)
