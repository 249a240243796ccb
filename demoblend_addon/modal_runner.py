"""The one modal runner: a job's steps pumped on a window timer, or run blocking.

Every long-running operator (`demoblend.stream`, the calibration countdown, and next
`demoblend.follow`) is a `ModalJob` run by this module, in the pattern of Blender's own
extension manager (bl_pkg's `CommandHandle`):

- `invoke()` with a window: `start_modal(operator, context, job)` starts the job, adds a
  window timer and the modal handler; each TIMER event runs one `job.step(context)`.
- background mode (no event loop: `INVOKE_DEFAULT` runs `execute`) and scripts:
  `execute(operator, context, job)` runs THE SAME steps blocking (`run_blocking`), bounded
  by a timeout.
- Esc only REQUESTS the stop (`job.request_stop('Esc')`) and runs one step at once; the
  job winds down in its next steps (a take still receiving its last samples is written
  first) and the modal ends when `step()` says the job is over. Nothing on the UI thread
  sleeps for it. Only `cancel()` (Blender ends the modal itself: its window closes, a file
  loads) finishes the job synchronously, bounded, because Blender requires it then.
- a step that raises: `job.abort('error')` releases what the job holds, the modal ends
  with the error reported (`errors.report_exception`).

A job (subclass `ModalJob`, override what it needs)::

    class FollowJob(modal_runner.ModalJob):
        timer_step_s = 1 / 60          # the modal's timer period
        def start(self, context): ...  # open what it needs (may raise: nothing is started then)
        def step(self, context):       # one main-thread tick; True when the job is over
            ...
            return self.stop_asked     # e.g. over once Esc asked for it
        def request_stop(self, reason):
            self.stop_asked = True     # never blocks
        def abort(self, reason): ...   # release everything now (after an error); must not raise

and its operator::

    class DEMOBLEND_OT_follow(modal_runner.ModalJobOperator, bpy.types.Operator):
        def execute(self, context):
            return modal_runner.execute(self, context, FollowJob(...), timeout_s=self.timeout)
        def invoke(self, context, event):
            return modal_runner.start_modal(self, context, FollowJob(...))
        # modal() and cancel() come from ModalJobOperator

The job's `pop_messages()` [(level, text)] are reported through the operator after every
step; `succeeded` decides {'FINISHED'} or {'CANCELLED'} at the end; `header_text` (not
None) is shown in the area header while the job runs; `redraw_serial` (any value) tags
the sidebar for a redraw when it changes, `redraws_viewport` the 3D viewports each step;
`undo_refused` (a message) swallows Ctrl+Z while the job runs.
"""

from __future__ import annotations

import time

import bpy

from .errors import report_exception


class ModalJob:
    """The steps a modal operator runs (see the module docstring); defaults for every hook."""

    #: seconds between two steps in the modal (the window timer)
    timer_step_s = 0.1
    #: seconds between two steps when run blocking (lets device threads run)
    blocking_pause_s = 0.001
    #: tag the 3D viewports' main regions for a redraw after each step
    redraws_viewport = False
    #: a message: Ctrl+Z (and Ctrl+Shift+Z) are swallowed with it while the job runs; None passes them
    undo_refused = None

    def start(self, context):
        """Open what the job needs; an exception here means nothing was started."""

    def step(self, context):
        """One main-thread tick; returns True when the job is over."""
        raise NotImplementedError

    def request_stop(self, reason):
        """Ask the job to end (Esc, a timeout); it must not block: later steps wind it down."""

    def abort(self, reason):
        """End at once, releasing everything (a step raised); must not raise."""

    def pop_messages(self):
        """[(level, text)] for the operator to report, since the last call."""
        return []

    @property
    def succeeded(self):
        """At the end: True -> {'FINISHED'}, False -> {'CANCELLED'}."""
        return True

    @property
    def header_text(self):
        """Text for the area header while the job runs (None: the header as it is)."""
        return None

    @property
    def redraw_serial(self):
        """Changes when the sidebar shows something new (None: never redrawn for the job)."""
        return None


def classify_event(event):
    """What a running job does with an event: 'TIMER', 'STOP' (Esc), 'UNDO' (Ctrl/Cmd+Z) or 'PASS'."""
    if event.type == "TIMER":
        return "TIMER"
    if event.type == "ESC" and event.value == "PRESS":
        return "STOP"
    if event.type == "Z" and event.value == "PRESS" and (event.ctrl or event.oskey):
        return "UNDO"  # undo and redo (with shift) alike
    return "PASS"


def run_blocking(job, context, *, timeout_s=None):
    """Step a started `job` in this thread until it is over; the one blocking pump loop.

    Returns True when the job ended by itself, False when `timeout_s` passed first (the
    job is still running then: the caller decides how it ends). Exceptions propagate.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while not job.step(context):
        if deadline is not None and time.monotonic() > deadline:
            return False
        time.sleep(job.blocking_pause_s)
    return True


def report_messages(operator, messages):
    for level, text in messages:
        operator.report({level}, text)


def execute(operator, context, job, *, timeout_s=None, report=True):
    """An operator's execute(): start `job`, run its steps blocking, report; the result set.

    After `timeout_s` the job is asked to stop and given its wind-down (a second), then
    aborted if still running. With `report`, the job's messages go to `operator.report`.
    """
    try:
        job.start(context)
    except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
        return report_exception(operator, exc)
    try:
        if not run_blocking(job, context, timeout_s=timeout_s):
            job.request_stop(f"timed out after {timeout_s:g} s")
            if not run_blocking(job, context, timeout_s=1.0):
                job.abort("timed out")
    except Exception as exc:  # noqa: BLE001
        job.abort("error")
        return report_exception(operator, exc)
    if report:
        report_messages(operator, job.pop_messages())
    return {"FINISHED"} if job.succeeded else {"CANCELLED"}


def start_modal(operator, context, job):
    """An operator's invoke(): start `job` and run it modal on a window timer.

    Without a window (background mode) it runs blocking instead, as `execute` does.
    """
    if bpy.app.background or context.window is None:
        return execute(operator, context, job)
    try:
        job.start(context)
    except Exception as exc:  # noqa: BLE001
        return report_exception(operator, exc)
    runner = ModalRunner(job)
    runner.add_timer(context.window_manager, context.window)
    operator._modal_runner = runner
    context.window_manager.modal_handler_add(operator)
    report_messages(operator, job.pop_messages())
    return {"RUNNING_MODAL"}


# Runners whose modal is running. Blender frees a running modal without calling cancel()
# when its operator class is unregistered (the extension disabled or reloaded), so
# `finish_all` ends these jobs and removes their timers and header texts then.
_running = set()


def finish_all(reason="DemoBlend was disabled"):
    """End every running modal job at once (must not raise): the extension is going away."""
    for runner in list(_running):
        try:
            runner.job.request_stop(reason)
            runner.job.abort(reason)
        except Exception:  # noqa: BLE001 - shutting down: release every runner whatever happens
            pass
        runner.finish(bpy.context)


class ModalRunner:
    """The state of one running modal job: the job, its timer, what was drawn."""

    def __init__(self, job):
        self.job = job
        self.timer = None
        self._window_manager = None
        self._drawn_serial = None
        self._header_shown = False
        self._header_area = None

    def add_timer(self, window_manager, window):
        """Start the job's window timer: from now on the runner counts as running (`finish_all`)."""
        self._window_manager = window_manager
        self.timer = window_manager.event_timer_add(self.job.timer_step_s, window=window)
        _running.add(self)

    def modal(self, operator, context, event):
        """The operator's modal(): one step per TIMER event, Esc requests the stop."""
        job = self.job
        what = classify_event(event)
        if what == "UNDO" and job.undo_refused:
            operator.report({"WARNING"}, job.undo_refused)
            return {"RUNNING_MODAL"}  # swallowed: Blender's undo never sees it
        if what == "PASS" or what == "UNDO":
            return {"PASS_THROUGH"}
        if what == "STOP":
            job.request_stop("Esc")
        try:
            over = job.step(context)  # Esc: at once, as bl_pkg does, so a job that can end now does
        except Exception as exc:  # noqa: BLE001 - a bug in one step must not leave devices open
            job.abort("error")
            report_messages(operator, job.pop_messages())
            self.finish(context)
            return report_exception(operator, exc)
        report_messages(operator, job.pop_messages())
        if over:
            self.finish(context)
            return {"FINISHED"} if job.succeeded else {"CANCELLED"}
        self._show(context)
        return {"RUNNING_MODAL"}

    def cancel(self, operator, context):
        """The operator's cancel(): Blender ends the modal now, so the job ends now (bounded)."""
        job = self.job
        job.request_stop("cancelled")
        try:
            if not run_blocking(job, context, timeout_s=2.0):
                job.abort("cancelled")
        except Exception:  # noqa: BLE001 - ending anyway: release everything
            job.abort("error")
        report_messages(operator, job.pop_messages())
        self.finish(context)

    def finish(self, context):
        """Remove the timer and the header text (idempotent)."""
        _running.discard(self)
        if self.timer is not None:
            (self._window_manager or context.window_manager).event_timer_remove(self.timer)
            self.timer = None
        if self._header_shown:
            area = self._header_area if self._header_area is not None else context.area
            try:
                area.header_text_set(None)
            except (AttributeError, ReferenceError):
                pass  # the area went away with its screen
        self._header_shown = False
        self._header_area = None

    def _show(self, context):
        job = self.job
        text = job.header_text
        if text is not None and context.area:
            context.area.header_text_set(text)
            self._header_shown = True
            self._header_area = context.area
        serial = job.redraw_serial
        sidebar = serial is not None and serial != self._drawn_serial
        self._drawn_serial = serial
        if not (job.redraws_viewport or sidebar):
            return
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if (region.type == "WINDOW" and job.redraws_viewport) or (sidebar and region.type == "UI"):
                        region.tag_redraw()


class ModalJobOperator:
    """Mix into a `bpy.types.Operator` whose invoke() calls `start_modal`: modal() and cancel()."""

    def modal(self, context, event):
        return self._modal_runner.modal(self, context, event)

    def cancel(self, context):
        self._modal_runner.cancel(self, context)
