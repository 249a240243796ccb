"""The running session and the app handlers that end it; the recorded-take count the UI shows.

Session state lives in Python objects (`active_session()`), never in the Scene. Sessions
stop cleanly on file load (`load_pre`), on disable (`unregister`) and on quit (`exit_pre`,
or `atexit` on Blender 4.5); undo while streaming is survived (`undo_post` rebinds the rig).
"""

from __future__ import annotations

import atexit
import logging

import bpy
from bpy.app.handlers import persistent

from .. import modal_runner
from ..actions import PROP_PREFIX

log = logging.getLogger(__package__)

#: every Action recorded from a take carries its raw take's path under this key
RECORDED_TAKE_KEY = PROP_PREFIX + "take_file"

_sessions = []


def active_session():
    """The running LiveSession, or None."""
    return _sessions[-1] if _sessions else None


def register_session(session):
    if session not in _sessions:
        _sessions.append(session)


def unregister_session(session):
    if session in _sessions:
        _sessions.remove(session)


def stop_all(reason, write=True):
    for session in list(_sessions):
        try:
            session.stop(reason, write=write)
        except Exception:  # noqa: BLE001 - shutting down: stop every session whatever happens
            log.exception("cannot stop the stream on '%s'", session.object_name)
        unregister_session(session)


def adopt_calibration(obj, calibration, origin, gloves=None):
    """A running stream on `obj` maps with the new calibration from its next tick."""
    session = active_session()
    if session is not None and session.object_name == obj.name:
        session.adopt_calibration(calibration, origin, gloves)


def push_undo_step(message):
    """One undo step for data written outside an UNDO operator (a take recorded while streaming)."""
    try:
        bpy.ops.ed.undo_push(message=message)
    except RuntimeError as exc:  # no window context (a script): nothing to push to
        log.debug("no undo step pushed: %s", exc)


# ---------------------------------------------------------------------------------------
# The count of recorded takes (the main panel shows it; a redraw must not scan every Action)
# ---------------------------------------------------------------------------------------

_take_count = {"actions": None, "takes": 0}


def recorded_take_count():
    """How many Actions were recorded from takes; recounted only after the Actions changed
    (an evaluation that updated an Action: added, removed, written; a file load; undo; or
    another number of them), not on every redraw."""
    actions = bpy.data.actions
    if _take_count["actions"] != len(actions):
        _take_count["takes"] = sum(1 for action in actions if RECORDED_TAKE_KEY in action)
        _take_count["actions"] = len(actions)
    return _take_count["takes"]


def _forget_take_count():
    _take_count["actions"] = None


# ---------------------------------------------------------------------------------------
# Handlers
# ---------------------------------------------------------------------------------------


@persistent
def _load_pre(*_args):
    # The current file goes away: an Action written now would go with it; the raw take stays.
    if _sessions:
        stop_all("a file was loaded", write=False)


@persistent
def _load_post(*_args):
    _forget_take_count()  # another file: other Actions, perhaps as many


@persistent
def _depsgraph_update_post(_scene, depsgraph):
    if depsgraph.id_type_updated("ACTION"):  # an Action added, removed or edited
        _forget_take_count()


@persistent
def _undo_pre(*_args):
    for session in _sessions:
        session.report("WARNING", "undo while streaming: the stream keeps running; stop it (Esc) before undoing")


@persistent
def _undo_post(*_args):
    _forget_take_count()
    # Undo rebuilt every ID: drop anything cached that points into the old data.
    for session in list(_sessions):
        obj = session.object
        if obj is None:
            session.stop("the armature is gone after undo", write=False)
            session.report("ERROR", f"stream stopped: armature '{session.object_name}' is gone after undo")
        elif not session.bridge.matches(obj):
            bridge = session.bridge.rebuilt(obj)
            if bridge is None:
                # the mapping was built for the bones before the undo: it would pose the wrong ones
                session.stop("the armature's bones changed with undo")
                session.report("ERROR", f"stream stopped: the bones of '{session.object_name}' changed with undo")
            else:
                session.bridge = bridge  # the same bones, another rotation mode


@persistent
def _exit_pre(*_args):
    stop_all("Blender is quitting", write=False)


def _at_exit():
    stop_all("Python is exiting", write=False)


_HANDLERS = [("load_pre", _load_pre), ("load_post", _load_post), ("depsgraph_update_post", _depsgraph_update_post),
             ("undo_pre", _undo_pre),
             ("undo_post", _undo_post), ("redo_pre", _undo_pre), ("redo_post", _undo_post),
             ("exit_pre", _exit_pre)]


def register():
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name, None)
        if handlers is not None and fn not in handlers:
            handlers.append(fn)
    atexit.register(_at_exit)  # Blender 4.5 has no exit_pre handler


def unregister():
    modal_runner.finish_all("DemoBlend was disabled")
    stop_all("DemoBlend was disabled")
    atexit.unregister(_at_exit)
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name, None)
        if handlers is not None and fn in handlers:
            handlers.remove(fn)
    _forget_take_count()
