"""The capture's jobs for the modal runner: a stream, and the calibration countdown.

`StreamJob` runs a `LiveSession` (the `demoblend.stream` operator modal, live devices for
a duration in background mode, a take file processed headless); `CountdownJob` counts the
performer into the T-pose and then asks the running session for a calibration.
"""

from __future__ import annotations

import math
import time

from ..modal_runner import ModalJob
from . import registry
from .session import COUNTDOWN_WINDOW

#: seconds between two pumps of a stream: above Blender's 5 ms idle sleep, and well above
#: any tracker's frame time, so each tick has new data and a pose to show
STREAM_STEP_S = 1.0 / 120.0

UNDO_REFUSED = "Undo is off while streaming (the live pose is not an undo step): press Esc to stop first"


class StreamJob(ModalJob):
    """A LiveSession pumped until it ends: its sources end, a stop is asked for, or `duration_s`.

    until_drained: a take file being processed ends once every sample is through and every
    take written ("end of take"); live devices end when every source is gone for good.
    """

    timer_step_s = STREAM_STEP_S
    blocking_pause_s = 0.0005  # let the reader threads run
    redraws_viewport = True
    undo_refused = UNDO_REFUSED

    def __init__(self, session, *, duration_s=None, until_drained=False):
        self.session = session
        self.duration_s = duration_s
        self.until_drained = until_drained
        self.started = False   # start() succeeded
        self.aborted = False   # ended by abort() (a step raised)
        self._deadline = None

    def start(self, context):
        self.session.start()
        self.started = True
        if self.duration_s is not None:
            self._deadline = time.monotonic() + self.duration_s

    def step(self, context):
        session = self.session
        if session.running:
            session.pump()
        if session.running and not session.stop_requested:
            if self.until_drained and session.finished:
                session.request_stop("end of take")
            elif not self.until_drained and session.all_ended:
                session.request_stop("every source ended")  # a replayed take ran out
            elif self._deadline is not None and time.monotonic() > self._deadline:
                session.request_stop("duration reached")
        return not session.running

    def request_stop(self, reason):
        self.session.request_stop(reason)

    def abort(self, reason):
        # what was recorded is kept; samples still in flight are not waited for
        self.aborted = True
        self.session.stop(reason, write=True, wait=False)

    def pop_messages(self):
        return self.session.pop_messages()

    @property
    def succeeded(self):
        return bool(self.session.takes)

    @property
    def redraw_serial(self):
        return self.session.status_serial


class CountdownJob(ModalJob):
    """Counts `seconds` down in the area header, then the running session calibrates from
    the half second after it (its next pumps finish the calibration).

    The count is on the clock, not on the steps: Blender hands every window timer's TIMER
    event to every modal handler, so while the stream's 120 Hz timer runs, steps come far
    more often than this job's own timer period.
    """

    timer_step_s = 0.1
    blocking_pause_s = 0.1

    def __init__(self, seconds):
        self.seconds = float(seconds)
        self._deadline = None
        self._cancelled = False
        self._done = False
        self._messages = []

    def start(self, context):
        self._deadline = time.monotonic() + self.seconds

    @property
    def left(self):
        """Seconds still to count (the whole count before the job starts)."""
        return self.seconds if self._deadline is None else max(self._deadline - time.monotonic(), 0.0)

    def step(self, context):
        if self._cancelled:
            self._messages.append(("INFO", "Calibration cancelled"))
            return True
        session = registry.active_session()
        if session is None:
            self._cancelled = True
            self._messages.append(("ERROR", "The stream stopped during the countdown"))
            return True
        if self._deadline is None:
            self.start(context)
        if self.left > 0.0:
            return False
        session.request_calibration(window=COUNTDOWN_WINDOW, origin="the Calibrate countdown")
        self._done = True
        self._messages.append(("INFO", "Hold the T-pose ..."))
        return True

    def request_stop(self, reason):
        self._cancelled = True

    def abort(self, reason):
        self._cancelled = True

    def pop_messages(self):
        messages, self._messages = self._messages, []
        return messages

    @property
    def succeeded(self):
        return self._done

    @property
    def header_text(self):
        return f"T-pose in {math.ceil(self.left - 1e-6)} s ..."
