"""The modeling phase on the controller: its rows of the command table, the phase, the feedback.

Every modeling function is a row of `commands.COMMANDS` that runs the same operator a
panel button or a script runs (`bpy.ops.demoblend.*`), so a WiiMote press, a key
(`demoblend.command_run`, the add-on keymap) and a script do one thing one way, each
edit one undo step. Which button runs which row is the add-on preferences' editable
mapping (`preferences.py`, bound per phase in `commands.PHASE_BINDINGS`); this module
tells the command table the scene's phase (`commands.set_phase_provider`).

Feedback on the device: the LEDs show the phase (LED 1 modeling, LED 2 training) and LED 4
lights while a take records (`show_state`, each session tick, sent only on a change); a
short rumble confirms a press that was taken (the session's) and a new example
(`confirm`).
"""

import weakref

import bpy

from .. import commands
from ..devices.wiimote import LED1, LED2, LED4
from . import model

#: LEDs per phase, and the one added while recording
PHASE_LEDS = {"MODELING": LED1, "TRAINING": LED2}
RECORDING_LED = LED4
#: what the viewport's view cycles through (the camera only when the scene has one)
VIEW_CYCLE = ("PERSP", "ORTHO", "CAMERA")

# source -> the LED mask last sent to it
_leds_sent = weakref.WeakKeyDictionary()


# ---------------------------------------------------------------------------------------
# Feedback
# ---------------------------------------------------------------------------------------


def scene_phase():
    """The phase of the context's scene ('MODELING' / 'TRAINING'), None without a scene."""
    scene = getattr(bpy.context, "scene", None)
    settings = getattr(scene, "demoblend", None) if scene is not None else None
    return settings.phase if settings is not None else None


def controller_phase():
    """Whose buttons count (`commands.set_phase_provider`): the scene's phase, but training
    while a target is followed in either phase, so its D-pad keeps moving the target."""
    from ..training import follow  # the training tools import the clusters: not at load time

    return "TRAINING" if getattr(follow, "_active", None) else scene_phase()


def led_mask(phase, recording):
    """The LED bits for `phase` (None: modeling) and the recording state."""
    return PHASE_LEDS.get(phase or "MODELING", LED1) | (RECORDING_LED if recording else 0)


def show_state(session):
    """Light the session's controllers' LEDs for the phase and the recording (only on a change)."""
    mask = led_mask(scene_phase(), session.is_recording)
    for source in session.sources:
        if hasattr(source, "set_leds") and _leds_sent.get(source) != mask:
            _leds_sent[source] = mask
            source.set_leds(mask)


def confirm(session):
    """A short rumble on the session's controllers (a new example); True when one rumbled."""
    pulsed = False
    for source in session.sources:
        if hasattr(source, "pulse"):
            source.pulse()
            pulsed = True
    return pulsed


# ---------------------------------------------------------------------------------------
# The rows
# ---------------------------------------------------------------------------------------


def _failure_text(exc):
    """An operator's RuntimeError ('Error: ...', or its poll message) as one line."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[-1] if lines else str(exc)
    for prefix in ("Error: ", "Warning: "):
        if text.startswith(prefix):
            text = text[len(prefix):]
    if "poll()" in text:  # "Operator bpy.ops.demoblend.x.poll() <its poll message>"
        text = text.split("poll()", 1)[1].strip(" ,:") or "not possible now"
    return text


def run_operator(press, idname, properties=None, *, invoke=False):
    """Run `bpy.ops.demoblend.<idname>` for `press`; True when it finished (or went modal).

    On a live stream a refusal is reported to the session (a press never stops the
    stream); from a key without one it is raised as a ClusterError for the operator.
    """
    operator = getattr(bpy.ops.demoblend, idname)
    try:
        result = operator("INVOKE_DEFAULT", **(properties or {})) if invoke else operator(**(properties or {}))
    except RuntimeError as exc:
        text = f"{press.label}: {_failure_text(exc)}"
        if press.session is None:
            raise model.ClusterError(text) from None
        press.session.report("WARNING", text)
        return False
    return bool({"FINISHED", "RUNNING_MODAL"} & set(result))


def _operator_row(idname, properties=None, invoke=False):
    def run(press):
        values = properties(press) if callable(properties) else properties
        return run_operator(press, idname, values, invoke=invoke)
    return run


def _example_mark(press):
    if model.active_action(bpy.context.scene) is None and press.session is not None:
        return press.session.mark_param(press.t_ns)  # no example: the session says what B does
    return run_operator(press, "param_mark")


def _new_cluster_gesture(_press):
    active = model.active_cluster(bpy.context.scene)
    return {"gesture": active.gesture if active is not None else "POINTING"}


def _view_space():
    """The 3D viewport the view cycle turns: the context's, else the first of a window's screen."""
    space = getattr(bpy.context, "space_data", None)
    if space is not None and space.type == "VIEW_3D":
        return space
    screens = [bpy.context.screen] if getattr(bpy.context, "screen", None) else []
    screens += [window.screen for window in (bpy.context.window_manager.windows if bpy.context.window_manager else ())]
    for screen in screens:
        for area in screen.areas:
            if area.type == "VIEW_3D":
                return area.spaces.active
    return None


def _view_cycle(press):
    space = _view_space()
    if space is None or space.region_3d is None:
        if press.session is not None:
            press.session.report("WARNING", f"{press.label}: no 3D viewport to change the view of")
            return False
        raise model.ClusterError("There is no 3D viewport to change the view of")
    views = [view for view in VIEW_CYCLE if view != "CAMERA" or bpy.context.scene.camera is not None]
    region = space.region_3d
    current = region.view_perspective
    region.view_perspective = views[(views.index(current) + 1) % len(views)] if current in views else views[0]
    for area in (bpy.context.screen.areas if getattr(bpy.context, "screen", None) else ()):
        if area.type == "VIEW_3D":
            area.tag_redraw()
    return True


#: (name, label, description, run): the modeling rows of the command table
ROWS = (
    (commands.EXAMPLE_MARK, "mark", "Mark the active example's parameterization frame at the current frame",
     _example_mark),
    ("param_nudge_back", "mark -1", "Move the active example's parameterization frame one frame back",
     _operator_row("param_nudge", {"frames": -1})),
    ("param_nudge_forward", "mark +1", "Move the active example's parameterization frame one frame forward",
     _operator_row("param_nudge", {"frames": 1})),
    ("cluster_new", "new cluster", "Add a cluster (of the active one's gesture) on the character and make it active",
     _operator_row("cluster_add", _new_cluster_gesture)),
    ("example_replay", "replay", "Replay the active example (after a take: the one just recorded) in the viewport",
     _operator_row("example_play", invoke=True)),
    ("example_step_next", "next example", "Make the next example of the active cluster active",
     _operator_row("example_step", {"direction": "NEXT"})),
    ("example_step_previous", "prev. example", "Make the previous example of the active cluster active",
     _operator_row("example_step", {"direction": "PREVIOUS"})),
    ("trim_start", "trim start", "Start the active example's trim at the current frame",
     _operator_row("trim_set", {"side": "START"})),
    ("trim_end", "trim end", "End the active example's trim at the current frame",
     _operator_row("trim_set", {"side": "END"})),
    ("phase_toggle", "phase", "Switch between the modeling and the training phase",
     _operator_row("phase_set", {"phase": "TOGGLE"})),
    ("view_cycle", "view", "Cycle the 3D viewport: perspective, orthographic, camera", _view_cycle),
)


def register():
    for name, label, description, run in ROWS:
        commands.add_command(name, run, description, label=label)
    commands.set_phase_provider(controller_phase)


def unregister():
    commands.set_phase_provider(None)
    for name, _label, _description, _run in ROWS:
        commands.remove_command(name)
    _leds_sent.clear()
