"""The controller command table: a button press runs a named command on the live session.

Two tables, so a workflow step is a row, never a branch in the session:

- `COMMANDS`: name -> `Command(name, run, description, label)`. `run(press)` gets a `Press`
  (the session, the button, when it was pressed, the source that sent it) and returns
  True when it took the press: the controller then answers with a rumble pulse.
- `BINDINGS`: (controller kind, button) -> command name, the buttons of every phase. A
  controller is known by its source TYPE (`controller_kind(source_type)`: a WiiMote
  source's `source_type`, or the type a take file's header gives it), never by a substring
  of its name; buttons are the names of `devices.wiimote.BUTTON_BITS` ('a', 'b', 'home',
  'plus', 'minus', 'one', ...).
- `PHASE_BINDINGS`: (phase, controller kind, button) -> command name, what a button does
  in one phase ('MODELING', 'TRAINING') over its every-phase binding; '' unbinds it there.
  The add-on preferences fill it (`preferences.py`: the editable WiiMote mapping), so the
  D-pad steps through examples while modeling and moves the followed target while training.

The session calls `presses_in(sample, source_types, phase=active_phase())` for each
buttons sample (in the order of `BUTTON_BITS`), queues them, and runs each with
`run_press(press)` on the main thread, in order (so bpy may be used inside a command:
`bpy.context` is the window's). `active_phase()` asks the provider the modeling tools set
(`set_phase_provider`: the scene's phase); without one, only `BINDINGS` count. A command
with `needs_session` runs only on a live stream; the others get `press.session` None when
a key runs them without one (`demoblend.command_run`).

Adding a command (the modeling tools add theirs so, in `clusters/controller.py`), from any
module that is loaded with the extension::

    from demoblend_addon import commands

    def _snapshot(press):
        obj = bpy.context.active_object                  # whatever the command needs
        return obj is not None and take_snapshot(obj)    # True: the press was taken

    commands.add_command("pose_snapshot", _snapshot, "Keep the current pose", label="snapshot")
    commands.bind("wiimote", "two", "pose_snapshot")                     # every phase
    commands.bind("wiimote", "two", "pose_snapshot", phase="TRAINING")   # or one phase only

and `commands.remove_command("pose_snapshot")` in that module's `unregister()` (it unbinds
it too). A press bound to a name that has no row (yet) is ignored. A key runs a command
through the `demoblend.command_run` operator (`name` = the command), which any keymap item
can call. No bpy here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

from .devices.sample import Kind
from .devices.wiimote import BUTTON_BITS
from .devices.wiimote_source import WiiMoteSource

#: a WiiMote: the live source's type, and the type the shipped takes' headers give it
WIIMOTE = "wiimote"
#: source type -> controller kind
CONTROLLER_TYPES = {WiiMoteSource.source_type: WIIMOTE, "wiimote": WIIMOTE}
#: the controller kind of a key in Blender's keymap (`demoblend.command_run`)
KEYBOARD = "keyboard"


@dataclass(frozen=True)
class Press:
    """One controller press, as a command gets it."""

    session: object     # the LiveSession (capture.session) the press came in on
    command: str        # the name of the command it runs
    controller: str     # the controller kind ('wiimote')
    button: str         # the button ('a', 'b', 'home', ...)
    device: str         # the device's name in its samples ('wiimote')
    t_ns: int           # when it was pressed, on the session's recording clock
    source: object      # the Source that delivered it (`pulse()` rumbles, when it has one)

    @property
    def label(self):
        """'wiimote A', 'wiimote Home', 'a key': the press in words (take metadata, calibration origin)."""
        if self.controller == KEYBOARD:
            return "a key"
        return f"{self.device} {button_label(self.button)}"


@dataclass(frozen=True)
class Command:
    """A row of the table: what a named command does."""

    name: str
    run: Callable[[Press], bool]
    description: str    # one line: what it does
    label: str = ""     # two words for the Devices panel's button legend (default: the name)
    needs_session: bool = False  # runs only on a live stream (record, calibrate)


COMMANDS: dict[str, Command] = {}
BINDINGS: dict[tuple[str, str], str] = {}
PHASE_BINDINGS: dict[tuple[str, str, str], str] = {}
PHASES = ("MODELING", "TRAINING")

_phase_provider = [None]  # a callable -> the current phase, set by the modeling tools


def add_command(name, run, description, *, label="", replace=False, needs_session=False):
    """Add the row `name` (refused when it exists, unless `replace`); returns the Command."""
    if name in COMMANDS and not replace:
        raise ValueError(f"controller command {name!r} exists already")
    if not callable(run):
        raise TypeError(f"controller command {name!r}: run must be callable")
    COMMANDS[name] = command = Command(name, run, description, label or name.replace("_", " "), needs_session)
    return command


def remove_command(name):
    """Remove the row `name` and every binding to it (nothing when there is none)."""
    COMMANDS.pop(name, None)
    for table in (BINDINGS, PHASE_BINDINGS):
        for key in [key for key, bound in table.items() if bound == name]:
            del table[key]


def _checked_button(controller, button):
    if controller == WIIMOTE and button not in BUTTON_BITS:
        raise ValueError(f"the WiiMote has no button {button!r} (it has {', '.join(BUTTON_BITS)})")


def bind(controller, button, command, *, phase=None):
    """Make `button` of controller kind `controller` run `command` (replaces its binding):
    in every phase, or (`phase`) in that phase only, over the every-phase binding."""
    _checked_button(controller, button)
    if phase is None:
        BINDINGS[(controller, button)] = command
    elif phase not in PHASES:
        raise ValueError(f"no phase {phase!r} (there are {', '.join(PHASES)})")
    else:
        PHASE_BINDINGS[(phase, controller, button)] = command


def unbind(controller, button, *, phase=None):
    """Drop a binding: the every-phase one, or (`phase`) that phase's (the every-phase one shows again)."""
    if phase is None:
        BINDINGS.pop((controller, button), None)
    else:
        PHASE_BINDINGS.pop((phase, controller, button), None)


def clear_phase_bindings(controller):
    """Drop every phase binding of `controller` (the preferences set them all again)."""
    for key in [key for key in PHASE_BINDINGS if key[1] == controller]:
        del PHASE_BINDINGS[key]


def binding(controller, button, phase=None):
    """The command name `button` runs in `phase` (None: every phase's binding only), or None."""
    if phase is not None and (phase, controller, button) in PHASE_BINDINGS:
        return PHASE_BINDINGS[(phase, controller, button)] or None
    return BINDINGS.get((controller, button))


def set_phase_provider(provider):
    """`provider()` -> the current phase ('MODELING', 'TRAINING' or None); None removes it."""
    _phase_provider[0] = provider


def active_phase():
    """The current phase as the provider tells it (None: no provider, or it cannot tell)."""
    provider = _phase_provider[0]
    return provider() if provider is not None else None


def button_legend_items(controller, phase=None):
    """['A: record', 'B: stroke', 'Home: calibrate', ...]: what each bound button does (in
    `phase`, or every phase's bindings with None), in the order the buttons were bound."""
    buttons = [button for kind, button in BINDINGS if kind == controller]
    buttons += [button for ph, kind, button in PHASE_BINDINGS
                if ph == phase and kind == controller and button not in buttons]
    items = []
    for button in buttons:
        command = COMMANDS.get(binding(controller, button, phase) or "")
        if command is not None:
            items.append(f"{button_label(button)}: {command.label}")
    return items


def button_legend(controller, phase=None):
    """'A: record  B: stroke  Home: calibrate': `button_legend_items` on one line."""
    return "  ".join(button_legend_items(controller, phase))


def button_label(button):
    """'a' -> 'A', 'home' -> 'Home': a button as printed on the controller."""
    return button.upper() if len(button) == 1 else button.capitalize()


def controller_kind(source_type):
    """The controller kind of a source type ('hid.wiimote' -> 'wiimote'), None for other devices."""
    return CONTROLLER_TYPES.get(source_type or "")


def presses_in(sample, source_types, phase=None):
    """[(controller, button, command name)] a buttons sample presses, in `BUTTON_BITS` order.

    sample: a `Kind.BUTTONS` sample (data: state, pressed edges, released edges);
    source_types: {device name in the samples: source type}; phase: whose bindings count
    over the every-phase ones (None: only those). Buttons without a binding, and samples
    of devices that are no controller, give nothing.
    """
    if sample.kind is not Kind.BUTTONS:
        return []
    controller = controller_kind(source_types.get(sample.source))
    if controller is None:
        return []
    pressed = int(sample.data[1]) if len(sample.data) > 1 else 0
    if not pressed:
        return []
    bound = [(button, binding(controller, button, phase)) for button, bit in BUTTON_BITS.items() if pressed & bit]
    return [(controller, button, command) for button, command in bound if command]


def key_press(session, command, t_ns):
    """The `Press` a keyboard shortcut (the `demoblend.command_run` operator) gives `command`
    (`session` None: no stream runs)."""
    return Press(session, command, KEYBOARD, "key", KEYBOARD, t_ns, None)


def rebound(press):
    """`press` with the command its button runs NOW (an earlier press of the same batch may
    have switched the phase); keys and buttons no longer bound keep theirs."""
    if press.controller == KEYBOARD:
        return press
    command = binding(press.controller, press.button, active_phase())
    return dataclasses.replace(press, command=command) if command and command != press.command else press


def run_press(press):
    """Run the command of `press`; True when it took the press (False: none, or it declined)."""
    command = COMMANDS.get(press.command)
    return bool(command.run(press)) if command is not None else False


# ---------------------------------------------------------------------------------------
# The capture workflow's rows (README: A records, B marks the stroke, Home calibrates)
# ---------------------------------------------------------------------------------------


def _record_toggle(press):
    return press.session.toggle_recording(press.t_ns, by=press.label)


def _param_mark(press):
    # recording: the take's mark at the press's sample time; else the modeling tools' row
    # marks the active example at the current frame (when they are loaded)
    session = press.session
    if session is not None and session.is_recording:
        return session.mark_param(press.t_ns)
    if EXAMPLE_MARK in COMMANDS:
        return run_press(dataclasses.replace(press, command=EXAMPLE_MARK))
    return session.mark_param(press.t_ns) if session is not None else False


def _calibrate(press):
    return press.session.calibrate_from_press(press.t_ns, origin=press.label)


#: the row B falls back to when no take is being recorded (added by clusters.controller)
EXAMPLE_MARK = "example_mark"

add_command("record_toggle", _record_toggle, "Start recording a take, or stop and write it", label="record",
            needs_session=True)
add_command("param_mark", _param_mark, "Mark the stroke: the take's parameterization frame while recording, "
                                       "else the active example's at the current frame", label="stroke")
add_command("calibrate", _calibrate, "T-pose calibration from the second before the press", label="calibrate",
            needs_session=True)
bind(WIIMOTE, "a", "record_toggle")
bind(WIIMOTE, "b", "param_mark")
bind(WIIMOTE, "home", "calibrate")
