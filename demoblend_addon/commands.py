"""The controller command table: a button press runs a named command on the live session.

Two tables, so a workflow step is a row, never a branch in the session:

- `COMMANDS`: name -> `Command(name, run, description, label)`. `run(press)` gets a `Press`
  (the session, the button, when it was pressed, the source that sent it) and returns
  True when it took the press: the controller then answers with a rumble pulse.
- `BINDINGS`: (controller kind, button) -> command name. A controller is known by its
  source TYPE (`controller_kind(source_type)`: a WiiMote source's `source_type`, or the
  type a take file's header gives it), never by a substring of its name; buttons are the
  names of `devices.wiimote.BUTTON_BITS` ('a', 'b', 'home', 'plus', 'minus', 'one', ...).

The session calls `presses_in(sample, source_types)` for each buttons sample (in the
order of `BUTTON_BITS`), queues them, and runs each with `run_press(press)` on the main
thread, in order (so bpy may be used inside a command: `bpy.context` is the window's).

Adding a command (the modeling tools' `example_next`, say), from any module that is
loaded with the extension::

    from demoblend_addon import commands

    def _example_next(press):
        cluster = active_cluster(bpy.context.scene)      # whatever the command needs
        return cluster is not None and cluster.select_next()   # True: the press was taken

    commands.add_command("example_next", _example_next, "Make the next example of the cluster active",
                         label="next example")
    commands.bind("wiimote", "plus", "example_next")

and `commands.remove_command("example_next")` in that module's `unregister()` (it unbinds
it too). A press bound to a name that has no row (yet) is ignored. A key runs a command
through the `demoblend.command_run` operator (`name` = the command), which any keymap item
can call. No bpy here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .devices.sample import Kind
from .devices.wiimote import BUTTON_BITS, WiiMoteSource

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


COMMANDS: dict[str, Command] = {}
BINDINGS: dict[tuple[str, str], str] = {}


def add_command(name, run, description, *, label="", replace=False):
    """Add the row `name` (refused when it exists, unless `replace`); returns the Command."""
    if name in COMMANDS and not replace:
        raise ValueError(f"controller command {name!r} exists already")
    if not callable(run):
        raise TypeError(f"controller command {name!r}: run must be callable")
    COMMANDS[name] = command = Command(name, run, description, label or name.replace("_", " "))
    return command


def remove_command(name):
    """Remove the row `name` and every binding to it (nothing when there is none)."""
    COMMANDS.pop(name, None)
    for key in [key for key, bound in BINDINGS.items() if bound == name]:
        del BINDINGS[key]


def bind(controller, button, command):
    """Make `button` of controller kind `controller` run `command` (replaces its binding)."""
    if controller == WIIMOTE and button not in BUTTON_BITS:
        raise ValueError(f"the WiiMote has no button {button!r} (it has {', '.join(BUTTON_BITS)})")
    BINDINGS[(controller, button)] = command


def unbind(controller, button):
    BINDINGS.pop((controller, button), None)


def button_legend_items(controller):
    """['A: record', 'B: stroke', 'Home: calibrate', ...]: what each bound button does, in
    the order the buttons were bound."""
    items = []
    for (kind, button), name in BINDINGS.items():
        command = COMMANDS.get(name)
        if kind == controller and command is not None:
            items.append(f"{button_label(button)}: {command.label}")
    return items


def button_legend(controller):
    """'A: record  B: stroke  Home: calibrate': `button_legend_items` on one line."""
    return "  ".join(button_legend_items(controller))


def button_label(button):
    """'a' -> 'A', 'home' -> 'Home': a button as printed on the controller."""
    return button.upper() if len(button) == 1 else button.capitalize()


def controller_kind(source_type):
    """The controller kind of a source type ('hid.wiimote' -> 'wiimote'), None for other devices."""
    return CONTROLLER_TYPES.get(source_type or "")


def presses_in(sample, source_types):
    """[(controller, button, command name)] a buttons sample presses, in `BUTTON_BITS` order.

    sample: a `Kind.BUTTONS` sample (data: state, pressed edges, released edges);
    source_types: {device name in the samples: source type}. Buttons without a binding,
    and samples of devices that are no controller, give nothing.
    """
    if sample.kind is not Kind.BUTTONS:
        return []
    controller = controller_kind(source_types.get(sample.source))
    if controller is None:
        return []
    pressed = int(sample.data[1]) if len(sample.data) > 1 else 0
    if not pressed:
        return []
    return [(controller, button, BINDINGS[(controller, button)]) for button, bit in BUTTON_BITS.items()
            if pressed & bit and (controller, button) in BINDINGS]


def key_press(session, command, t_ns):
    """The `Press` a keyboard shortcut (the `demoblend.command_run` operator) gives `command`."""
    return Press(session, command, KEYBOARD, "key", KEYBOARD, t_ns, None)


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
    return press.session.mark_param(press.t_ns)


def _calibrate(press):
    return press.session.calibrate_from_press(press.t_ns, origin=press.label)


add_command("record_toggle", _record_toggle, "Start recording a take, or stop and write it", label="record")
add_command("param_mark", _param_mark, "Mark the stroke: the take's parameterization frame", label="stroke")
add_command("calibrate", _calibrate, "T-pose calibration from the second before the press", label="calibrate")
bind(WIIMOTE, "a", "record_toggle")
bind(WIIMOTE, "b", "param_mark")
bind(WIIMOTE, "home", "calibrate")
