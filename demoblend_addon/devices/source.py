"""The Source interface every device implements, its reader-thread base, and device-clock helpers.

Contract for subclass authors
=============================

A *source* turns one transport (a UDP port, a TCP connection, a serial port, a HID device,
a take file) into timestamped :class:`~.sample.Sample` objects in Blender's frame (metres,
Z up, right-handed, quaternions ``(w, x, y, z)``) -- axes and quaternion order are converted
*inside* the source, before a Sample is built.

Life cycle (all called from the main thread)::

    src.open()     # validate settings, allocate; never blocks on the device
    src.start()    # start the reader thread; it connects (and reconnects) by itself
    ... src.drain() every tick, src.send(cmd) for rumble/LEDs ...
    src.stop()     # stop and join the thread, close the transport (open() state kept)
    src.close()    # stop() + release everything; the source cannot be restarted

``with src:`` is ``open(); start()`` on entry and ``close()`` on exit.

Reading samples -- two consumers, one queue:

* ``drain()`` (== ``drain(newest_only=False)``) returns *every* sample published since the
  last drain, in arrival order. This is what a recorder uses.
* ``drain(newest_only=True)`` returns every event sample (``Kind.BUTTONS``: edges are never
  dropped) plus only the newest pose-like sample (pose, orientation, scalars, accel) per
  ``(source, channel, kind)`` -- a channel carrying two kinds (a BNO08x sends orientation
  and acceleration on one) keeps the newest of each; the skipped ones are counted in
  ``stats.coalesced``. This is what a live view uses.
* ``add_sink(callable)`` registers a function called *in the reader thread* with every
  sample as it is published (a :class:`~.takefile.TakeWriter` is such a callable). A recorder
  that must not depend on the drain rate uses a sink; the live view can then drain with
  ``newest_only=True`` and nothing is lost.
* If nobody drains for a long time, pose-like samples pending in the queue are coalesced to
  the newest per channel and kind once more than ``max_pending_poses`` are waiting (counted in
  ``stats.coalesced``); events are still never dropped. Sinks always see every sample.

State: ``src.state`` is a :class:`SourceState`, ``src.state_reason`` a sentence for the UI.
Counters: ``src.stats`` is a live :class:`SourceStats` (``stats.snapshot()`` copies it).

Untrusted values. Every new sample is checked before it is queued or handed to a sink
(:mod:`.checks`: non-finite or absurd times, positions beyond 1e4 m, quaternions whose
norm is far from 1, zero included). A bad sample never passes on: it is counted in
``stats.malformed`` and ``stats.rejected_values``, its channel is listed in
``src.flagged_channels`` (channel -> :class:`ChannelFlag` with the reason and the count),
and the channel's last good value is re-published in its place flagged ``FLAG_UNTRACKED``
(nothing, if it never had one). Nothing a sender sends can stop the reader.

Failures -- what a session reads (decide on these fields, never on ``state_reason``):

* ``src.last_error`` -- the newest :class:`SourceFailure` (``source``, ``phase``:
  ``"connect"`` / ``"lost"`` / ``"reader"`` / ``"fatal"`` or a source's own, e.g. VRPN's
  ``"not_served"`` and replay's ``"take_damage"``; ``reason``; ``exception`` class name;
  ``retrying``; ``repeats``), kept after recovery;
* ``src.pop_failures()`` -- the failures not yet reported, each distinct one *once*
  (identical repeats in a row only raise ``repeats``, until a connection has worked for
  ``stable_connection_s`` again): a session calls it every tick and
  shows what it returns, and the recording goes on while ``retrying`` is True;
* ``stats.reader_failures`` -- how many times the reader failed and was restarted.

If the reader fails for *any* reason -- a transport error, or an unexpected exception
from a parser or a hook (a bug, a hostile input) -- the thread does not die: it
disconnects, records the failure (logged once, with the traceback for an unexpected one),
waits the back-off and reconnects. Only :class:`FatalSourceError` and
:class:`EndOfStream` end it. The back-off restarts from ``backoff_initial_s`` only after a
connection delivered data for ``stable_connection_s`` (default ``backoff_max_s``); one that
dies after a little data (a server that sends a few bytes and drops) keeps doubling it.

Silent channels. A channel (per ``(source, channel, kind)``) that stays silent for
``stale_after_periods`` times its own measured period -- never less than the source's
``expected_period_s`` -- while other channels of the source are live is held: its last
value is re-published once flagged ``FLAG_STALE`` (``stats.channel_stale_events``;
``src.stale_channels`` lists the channels held now). When every channel is silent the whole
source goes STALE as before. Off with ``per_channel_stale = False`` or without an
``expected_period_s``.

Writing a threaded source: subclass :class:`ThreadedSource` and implement

``_connect()``
    Open the transport *and* run the device's initialisation (LEDs, reporting mode,
    calibration read, cookie exchange...). Called again after every loss, so it must work
    from scratch each time. Raise an exception (``OSError`` and friends) on failure.
``_read(timeout_s) -> list[Sample]``
    Block at most ``timeout_s`` for data; return the samples of every frame completed
    (possibly ``[]``). Stamp ``t_host_ns = time.monotonic_ns()`` when a frame completes (or
    map the device clock with :class:`~.device_clock.DeviceClock`). Raise an exception from
    ``transport_errors`` (``OSError``, ``serial.SerialException`` -- itself an ``OSError`` --
    or :class:`TransportLost`) when the device is gone; raise :class:`EndOfStream` when a
    finite stream (a take file) is exhausted; raise :class:`FatalSourceError` for a problem
    that retrying cannot fix (e.g. a protocol version mismatch). Count bad frames in
    ``self.stats.malformed`` and sequence gaps in ``self.stats.gaps`` (see
    :class:`~.device_clock.SequenceCounter`) -- a parser never raises on bad bytes.
``_write(command)``
    Send one command from the outbox (called only from the reader thread, between reads,
    at most once per ``min_write_interval_s``). Commands are whatever the subclass accepts
    (bytes for most). Optional; the default raises ``NotImplementedError`` when used.
``_disconnect()``
    Close the transport; must not raise and must be safe to call twice. For devices that
    need it (WiiMote rumble off) do the "safe state" writes here.

Optional hooks: ``_on_connected()`` (after each successful connect, in the thread),
``_waiting_reason()`` (the STALE reason before the first data, e.g. "listening on
127.0.0.1:39539, no data yet"), ``settings()`` (JSON-able settings for take headers) and
``_wait_backoff(seconds)`` (tests record the back-off sequence through it). ``_connect``
may raise :class:`EndOfStream` too (an empty take). Sinks run in the reader thread: keep
them short and thread-safe (``TakeWriter.append`` is).

Output commands may declare how the outbox treats them (plain bytes declare nothing):

``coalesce_key`` (attribute)
    A *state* command (rumble on/off, LEDs): a newer command with the same key replaces a
    pending one, so only the newest state is written -- a queue that filled while the
    device was away never replays stale states, and a full outbox never drops a state.
``expires_after_s`` (attribute, or the source's ``_command_expiry_s(command)``)
    A *one-shot* command (a haptic pulse) that is worthless when late: dropped, and counted
    in ``stats.send_expired``, when it is still queued that long after ``send()``.

When the outbox is full, the oldest command without a coalescing key is dropped (counted
in ``stats.send_dropped``); a state command is only dropped when nothing else is queued.
Writes are spaced and expiry is judged on ``self.clock`` (``time.monotonic``; tests inject
one), and every write is stamped in ``write_log`` -- the schedule the spacing is checked on.

The base class provides the thread, both queues, STALE after ``stale_after_periods`` (3)
times ``expected_period_s`` without data (the last pose of every channel and kind is
re-published once with ``FLAG_STALE``), an optional watchdog (``watchdog_s``: no data for that long counts
as a loss), reconnection with exponential back-off ``backoff_initial_s`` (0.5 s) doubling to
``backoff_max_s`` (5 s) -- class attributes, override them per instance in tests --, a
``reconnects`` counter, the ERROR state with its reason, and a clean stop (the thread is
joined; ``_disconnect()`` always runs).

Thread-safety: ``drain``, ``send``, ``state`` and ``stats`` may be used from any thread.

Around it: :mod:`.device_clock` (device clocks, sequence gaps), :mod:`.source_records`
(stats, failures, flags), :mod:`.outbox` (the command outbox), :class:`~.checks.SampleScreen`
(refused values). This module stays over ~600 lines for one reason: this contract, kept whole
beside the two classes it specifies (Source, ThreadedSource: ~580 lines of code).
"""

from __future__ import annotations

import collections
import enum
import logging
import threading
import time
from dataclasses import replace
from typing import Any, Callable, Iterable

from .checks import SampleScreen
from .outbox import Outbox, OutboxEntry
from .sample import FLAG_STALE, POSE_LIKE_KINDS, Kind, Sample
from .source_records import ChannelFlag, FailureLog, SourceFailure, SourceStats

log = logging.getLogger(__name__)

SampleSink = Callable[[Sample], Any]


class SourceState(str, enum.Enum):
    DISCONNECTED = "disconnected"  # not started, stopped, or a finite stream ended
    CONNECTING = "connecting"      # opening the transport / running the device init
    STREAMING = "streaming"        # data arrives within the expected period
    STALE = "stale"                # connected, but no data for 3x the expected period
    ERROR = "error"                # the last attempt failed; state_reason says why


class TransportLost(OSError):
    """Raised by a subclass's ``_read``/``_write`` when its device went away."""


class EndOfStream(Exception):
    """Raised by ``_read`` when a finite stream (a take file) has no more samples."""


class FatalSourceError(Exception):
    """A problem retrying cannot fix (bad settings, protocol version mismatch)."""


class Source:
    """Base of every source: state, counters, the sample queue, the outbox and sinks.

    Subclasses that are not thread-based may call :meth:`_publish` from wherever their
    samples come from. See the module docstring for the full contract.
    """

    #: short type name written into take headers ("vmc", "vrpn", "replay", ...)
    source_type = "source"
    max_pending_poses = 8192
    outbox_maxlen = 64
    #: channels remembered in ``flagged_channels`` (names come from the network)
    max_flagged_channels = 256

    def __init__(self, name: str) -> None:
        self.name = name
        self.stats = SourceStats()
        self._lock = threading.Lock()
        self._pending: list[Sample] = []
        self._pending_poses = 0
        self._last_pose: dict[tuple[str, str, Kind], Sample] = {}
        self._outbox = Outbox(self.stats)
        self._sinks: list[SampleSink] = []
        self._state = SourceState.DISCONNECTED
        self._state_reason = "not started"
        self._opened = False
        self._closed = False
        self._screen = SampleScreen(name, self.stats)
        # per (source, channel, kind): [monotonic arrival of the newest sample, period estimate s]
        self._arrivals: dict[tuple[str, str, Kind], list[float]] = {}
        self._failures = FailureLog()

    # ----- state -----------------------------------------------------------------------
    @property
    def state(self) -> SourceState:
        return self._state

    @property
    def state_reason(self) -> str:
        return self._state_reason

    def _set_state(self, state: SourceState, reason: str) -> None:
        if state != self._state or reason != self._state_reason:
            log.debug("%s: %s (%s)", self.name, state.value, reason)
        self._state = state
        self._state_reason = reason

    @property
    def last_error(self) -> SourceFailure | None:
        """The most recent failure (None until one happens); kept after recovery."""
        return self._failures.last

    def pop_failures(self) -> list[SourceFailure]:
        """Failures not reported yet, oldest first: each distinct failure appears once
        (identical repeats only raise ``last_error.repeats``). Any thread."""
        return self._failures.pop()

    def _note_failure(self, phase: str, exc: BaseException, retrying: bool) -> bool:
        """Record a failure; True when it is new (not a repeat of the last one)."""
        return self._failures.note(self.name, phase, exc, retrying)

    def _recovered(self) -> None:
        """The source worked well again: the next failure is news even if it is the same."""
        self._failures.recovered()

    @property
    def flagged_channels(self) -> dict[str, ChannelFlag]:
        """Channels whose values were refused (non-finite, absurd): channel -> ChannelFlag."""
        return self._screen.flagged()

    @property
    def stale_channels(self) -> list[str]:
        """Channels currently held with FLAG_STALE (silent for 3x their period)."""
        with self._lock:
            return sorted({key[1] for key, s in self._last_pose.items() if s.flags & FLAG_STALE})

    def settings(self) -> dict[str, Any]:
        """JSON-serialisable settings, written into take-file headers."""
        return {}

    def describe(self) -> dict[str, Any]:
        """This source as a take-file header entry."""
        return {
            "name": self.name,
            "type": self.source_type,
            "settings": self.settings(),
            "units": "m",
            "axes": "blender: right-handed, Z up; quaternions w,x,y,z",
        }

    # ----- life cycle ------------------------------------------------------------------
    def open(self) -> None:
        if self._closed:
            raise RuntimeError(f"source {self.name!r} is closed and cannot be reopened")
        self._opened = True

    def start(self) -> None:
        if not self._opened:
            self.open()

    def stop(self) -> None:
        self._set_state(SourceState.DISCONNECTED, "stopped")

    def close(self) -> None:
        self.stop()
        self._closed = True
        self._opened = False

    def __enter__(self) -> "Source":
        self.open()
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ----- samples ---------------------------------------------------------------------
    def add_sink(self, sink: SampleSink) -> None:
        """Call ``sink(sample)`` for every sample, in the publishing (reader) thread."""
        with self._lock:
            self._sinks = [*self._sinks, sink]

    def remove_sink(self, sink: SampleSink) -> None:
        with self._lock:
            self._sinks = [s for s in self._sinks if s is not sink]

    def _publish(self, samples: Iterable[Sample], *, count: bool = True) -> None:
        """Queue samples for ``drain`` and hand them to the sinks. Any thread may call it.

        ``count=False`` for re-published (held) samples, which are not new data. New samples
        are checked (:func:`~.checks.sample_problem`): one with a non-finite or absurd value
        is replaced by its channel's last good value flagged ``FLAG_UNTRACKED`` (dropped when
        there is none), counted in ``stats.malformed``/``rejected_values`` and its channel
        flagged in ``flagged_channels``."""
        samples = list(samples)
        if not samples:
            return
        if count:
            samples = self._screen.screen(samples, self._last_good, self.max_flagged_channels)
            if not samples:
                return
        now = time.monotonic()
        with self._lock:
            pending = self._pending
            last_pose = self._last_pose
            arrivals = self._arrivals
            for sample in samples:
                pending.append(sample)
                if sample.kind in POSE_LIKE_KINDS:
                    self._pending_poses += 1
                    key = (sample.source, sample.channel, sample.kind)
                    if count:
                        previous = last_pose.get(key)
                        arrival = arrivals.get(key)
                        if arrival is None:
                            arrivals[key] = [now, 0.0]
                        else:
                            arrival[0] = now
                            if previous is not None and sample.t_host_ns > previous.t_host_ns:
                                step = (sample.t_host_ns - previous.t_host_ns) / 1e9
                                # the channel's own period: a smoothed interval between its samples
                                arrival[1] = step if not arrival[1] else 0.9 * arrival[1] + 0.1 * step
                    last_pose[key] = sample
            if count:
                self.stats.received += len(samples)
            if self._pending_poses > self.max_pending_poses:
                self._pending, kept_poses, dropped = _coalesce(pending)
                self._pending_poses = kept_poses
                self.stats.coalesced += dropped
            sinks = self._sinks
        for sink in sinks:
            for sample in samples:
                try:
                    sink(sample)
                except Exception:  # a broken sink must not kill the reader thread
                    self.stats.sink_errors += 1
                    if self.stats.sink_errors == 1:
                        log.exception("%s: sink %r failed (further failures are counted only)",
                                      self.name, sink)
                    break

    def _last_good(self, key: tuple[str, str, Kind]) -> Sample | None:
        with self._lock:
            return self._last_pose.get(key)

    def drain(self, newest_only: bool = False) -> list[Sample]:
        """Every sample since the last drain, or (``newest_only``) every event plus the newest
        pose-like sample per channel. Never blocks."""
        with self._lock:
            pending, self._pending, self._pending_poses = self._pending, [], 0
        if not newest_only or not pending:
            return pending
        kept, _, dropped = _coalesce(pending)
        if dropped:
            with self._lock:
                self.stats.coalesced += dropped
        return kept

    def drain_all(self) -> list[Sample]:
        """Alias of ``drain(newest_only=False)``."""
        return self.drain(newest_only=False)

    def pending_count(self) -> int:
        with self._lock:
            return len(self._pending)

    def last_pose(self, channel: str, source: str | None = None, kind: Kind | None = None) -> Sample | None:
        """The newest pose-like sample ever published on a channel (not consumed by drain).

        With ``kind``, the newest of that kind. Without, the newest POSE or ORIENTATION
        sample when the channel has one (what a heading reset or a live view wants from a
        channel that also carries acceleration), else the newest of its other kinds."""
        key_source = source or self.name
        with self._lock:
            if kind is not None:
                return self._last_pose.get((key_source, channel, Kind(kind)))
            found = [self._last_pose.get((key_source, channel, k)) for k in _POSE_KIND_PREFERENCE]
        preferred = [s for s in found[:2] if s is not None] or [s for s in found[2:] if s is not None]
        return max(preferred, key=lambda s: s.t_host_ns) if preferred else None

    # ----- output ----------------------------------------------------------------------
    #: the clock of command expiry and write spacing (``time.monotonic``); tests inject one
    clock: Callable[[], float] = staticmethod(time.monotonic)

    def _command_expiry_s(self, command: Any) -> float | None:
        """Seconds after ``send()`` at which a still-queued ``command`` is dropped (None: never).
        Default: the command's ``expires_after_s`` attribute; sources override for defaults."""
        return getattr(command, "expires_after_s", None)

    def send(self, command: Any) -> None:
        """Queue an output command (rumble, LEDs); the I/O thread writes it. Never blocks.

        A command with a ``coalesce_key`` replaces a pending one with the same key; one with
        an expiry is dropped if still queued when it expires (see the module docstring)."""
        expiry_s = self._command_expiry_s(command)
        deadline = None if expiry_s is None else self.clock() + expiry_s
        self._outbox.put(command, getattr(command, "coalesce_key", None), deadline, self.outbox_maxlen)

    def _pop_entry(self) -> OutboxEntry | None:
        """The next command entry that has not expired (expired ones are counted and dropped)."""
        return self._outbox.pop(self.clock)

    def _pop_command(self) -> Any | None:
        entry = self._pop_entry()
        return None if entry is None else entry[0]

    def _requeue_entry(self, entry: OutboxEntry) -> None:
        """Put back a command that failed to write (:meth:`.outbox.Outbox.requeue`)."""
        self._outbox.requeue(entry)

    def _requeue_command(self, command: Any) -> None:
        self._requeue_entry((command, getattr(command, "coalesce_key", None), None))


#: last_pose() without a kind: POSE and ORIENTATION first, then the other pose-like kinds
_POSE_KIND_PREFERENCE = (Kind.POSE, Kind.ORIENTATION, Kind.SCALARS, Kind.ACCEL)


def _coalesce(samples: list[Sample]) -> tuple[list[Sample], int, int]:
    """Keep every event and the newest pose-like sample per (source, channel, kind), in order.

    Returns (kept samples, number of pose-like samples kept, number dropped)."""
    newest: dict[tuple[str, str, Kind], int] = {}
    for index, sample in enumerate(samples):
        if sample.kind in POSE_LIKE_KINDS:
            newest[(sample.source, sample.channel, sample.kind)] = index
    keep_indices = set(newest.values())
    kept = [s for i, s in enumerate(samples) if s.kind not in POSE_LIKE_KINDS or i in keep_indices]
    pose_total = sum(1 for s in samples if s.kind in POSE_LIKE_KINDS)
    return kept, len(keep_indices), pose_total - len(keep_indices)


class ThreadedSource(Source):
    """A source with one reader thread that connects, reads, writes and reconnects.

    Subclasses implement ``_connect``, ``_read``, ``_disconnect`` (and ``_write`` for
    output); see the module docstring.
    """

    #: exceptions that mean "the device is gone": disconnect, back off, reconnect
    transport_errors: tuple[type[BaseException], ...] = (OSError, TransportLost, EOFError)
    #: seconds the reader blocks in ``_read``; also the worst-case latency of ``send``/``stop``
    read_timeout_s = 0.05
    #: the device's normal sample period; None disables STALE detection
    expected_period_s: float | None = None
    stale_after_periods = 3.0
    #: no data for this long counts as a loss (reconnect); None disables the watchdog
    watchdog_s: float | None = None
    backoff_initial_s = 0.5
    backoff_max_s = 5.0
    #: a connection that delivered data for at least this long (default: ``backoff_max_s``)
    #: restarts the back-off from ``backoff_initial_s``; one that dies sooner -- a server
    #: that sends a little and drops -- keeps doubling it like a failed connect
    stable_connection_s: float | None = None
    #: hold a channel silent for ``stale_after_periods`` times its own period among live ones
    per_channel_stale = True
    #: minimum spacing of output writes (the WiiMote needs ~10 ms)
    min_write_interval_s = 0.0
    join_timeout_s = 5.0
    #: how many recent writes ``write_log`` keeps
    write_log_size = 256
    #: True when ``_write`` stamps each transport write itself (``_record_write``), e.g. a
    #: command that becomes several reports, or none; else the outbox stamps each command
    records_own_writes = False

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._connected = False
        self._got_data = False
        self._last_write = -float("inf")
        #: the write schedule: (time on ``self.clock``, what was written) of the recent writes,
        #: stamped when each write finished -- the spacing the source guarantees is between these
        self.write_log: collections.deque[tuple[float, Any]] = collections.deque(maxlen=self.write_log_size)

    def _record_write(self, what: Any) -> float:
        """Stamp a finished write on the source's clock: the write schedule and the spacing."""
        now = self.clock()
        self._last_write = now
        self.write_log.append((now, what))
        return now

    # ----- subclass hooks --------------------------------------------------------------
    def _connect(self) -> None:
        raise NotImplementedError

    def _read(self, timeout_s: float) -> list[Sample]:
        raise NotImplementedError

    def _write(self, command: Any) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no output")

    def _disconnect(self) -> None:
        pass

    def _on_connected(self) -> None:
        """Called in the reader thread after every successful ``_connect`` (reset clocks...)."""

    def _waiting_reason(self) -> str:
        """The state reason between connecting and the first data (override for detail)."""
        return "connected, no data yet"

    # ----- life cycle ------------------------------------------------------------------
    def start(self) -> None:
        super().start()
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop_event.clear()
        self._set_state(SourceState.CONNECTING, "starting")
        self._thread = threading.Thread(target=self._run, name=f"demoblend-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop_event.set()
        thread = self._thread
        if thread is not None:
            thread.join(self.join_timeout_s)
            if thread.is_alive():
                log.error("%s: reader thread did not stop within %.1f s", self.name, self.join_timeout_s)
                self._set_state(SourceState.ERROR, "reader thread did not stop (device call hung)")
                return
            self._thread = None
        if self._state not in (SourceState.DISCONNECTED, SourceState.ERROR):
            self._set_state(SourceState.DISCONNECTED, "stopped")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait_state(self, states: Iterable[SourceState], timeout_s: float) -> bool:
        """Block until the state is one of ``states`` (True) or the timeout passes (False)."""
        wanted = set(states)
        deadline = time.monotonic() + timeout_s
        while self._state not in wanted:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    # ----- the reader thread -----------------------------------------------------------
    def _run(self) -> None:
        backoff = self.backoff_initial_s
        ever_connected = False
        final: tuple[SourceState, str] = (SourceState.DISCONNECTED, "stopped")
        try:
            while not self._stop_event.is_set():
                self._set_state(SourceState.CONNECTING,
                                "reconnecting" if ever_connected else "connecting")
                try:
                    self._connect()
                except EndOfStream as exc:
                    final = (SourceState.DISCONNECTED, str(exc) or "end of stream")
                    return
                except FatalSourceError as exc:
                    final = self._fatal(exc)
                    return
                except Exception as exc:
                    self._safe_disconnect()
                    self.stats.connect_failures += 1
                    self._fail_and_wait(exc, backoff, "cannot connect", "connect")
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    continue
                if ever_connected:
                    self.stats.reconnects += 1
                ever_connected = True
                self._connected = True
                self._got_data = False
                connected_at = time.monotonic()
                try:
                    self._on_connected()
                    self._set_state(SourceState.STALE, self._waiting_reason())
                    self._stream()
                except EndOfStream as exc:
                    final = (SourceState.DISCONNECTED, str(exc) or "end of stream")
                    return
                except FatalSourceError as exc:
                    final = self._fatal(exc)
                    return
                except Exception as exc:  # anything at all: restart the reader, never die
                    self._safe_disconnect()
                    stable_s = self.backoff_max_s if self.stable_connection_s is None else self.stable_connection_s
                    if self._got_data and time.monotonic() - connected_at >= stable_s:
                        backoff = self.backoff_initial_s  # it worked for a while: afresh
                        self._recovered()
                    expected = isinstance(exc, self.transport_errors)
                    self._fail_and_wait(exc, backoff, "lost" if expected else "error",
                                        "lost" if expected else "reader")
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    continue
                return  # _stream returned: stop requested
        finally:
            self._safe_disconnect()
            self._set_state(*final)

    def _fatal(self, exc: FatalSourceError) -> tuple[SourceState, str]:
        self._note_failure("fatal", exc, retrying=False)
        log.error("%s: %s", self.name, exc)
        return (SourceState.ERROR, str(exc))

    def _fail_and_wait(self, exc: BaseException, backoff: float, what: str, phase: str) -> None:
        """ERROR with the reason, the failure recorded (and logged once), then the back-off."""
        self.stats.reader_failures += 1
        detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        self._set_state(SourceState.ERROR, f"{what}: {detail}; retrying in {backoff:.1f} s")
        if self._note_failure(phase, exc, retrying=True):
            if phase == "reader":
                log.error("%s: unexpected error in the reader (restarting it)", self.name, exc_info=exc)
            else:
                log.warning("%s: %s: %s; retrying in %.1f s", self.name, what, detail, backoff)
        else:
            log.debug("%s: %s again: %s; retrying in %.1f s", self.name, what, detail, backoff)
        self._wait_backoff(backoff)

    def _wait_backoff(self, seconds: float) -> None:
        """Sleep before the next connection attempt; returns early when stop is requested."""
        self._stop_event.wait(seconds)

    def _safe_disconnect(self) -> None:
        self._connected = False
        try:
            self._disconnect()
        except Exception:
            log.exception("%s: error while disconnecting", self.name)

    def _stream(self) -> None:
        """Read until stop is requested; exceptions propagate to ``_run``."""
        last_data = time.monotonic()
        stale = True
        next_channel_check = 0.0
        while not self._stop_event.is_set():
            self._service_outbox()
            samples = self._read(self.read_timeout_s)
            now = time.monotonic()
            period = self.expected_period_s
            if samples:
                self._got_data = True
                last_data = now
                self._publish(samples)
                if stale:
                    stale = False
                    self._set_state(SourceState.STREAMING, "receiving data")
            silent_for = now - last_data
            if period is not None and self.per_channel_stale and not stale and now >= next_channel_check:
                # the source is live (else it goes STALE as a whole below): hold silent channels
                next_channel_check = now + min(period, self.read_timeout_s)
                self._hold_silent_channels(now, period)
            if samples:
                continue
            if self.watchdog_s is not None and silent_for > self.watchdog_s:
                raise TransportLost(f"no data for {silent_for:.1f} s (watchdog)")
            if not stale and period is not None and silent_for > self.stale_after_periods * period:
                stale = True
                self.stats.stale_events += 1
                self._set_state(SourceState.STALE, f"no data for {silent_for * 1000:.0f} ms")
                self._publish_stale_poses()

    def _hold_silent_channels(self, now: float, period: float) -> None:
        """Hold (re-publish flagged FLAG_STALE) every channel silent for ``stale_after_periods``
        times its own period -- never sooner than the whole source would go STALE -- while
        other channels of the source stay live (devices.md §6)."""
        now_ns = time.monotonic_ns()
        periods = self.stale_after_periods
        held = []
        with self._lock:
            last_pose = self._last_pose
            newest = max((arrival[0] for arrival in self._arrivals.values()), default=0.0)
            if now - newest > periods * period:
                return  # every channel is silent: that is the whole source going STALE
            for key, (arrived, own_period) in self._arrivals.items():
                if now - arrived > periods * max(own_period, period):
                    sample = last_pose.get(key)
                    if sample is not None and not sample.flags & FLAG_STALE:
                        held.append(replace(sample, t_host_ns=now_ns, flags=sample.flags | FLAG_STALE))
            if held:
                self.stats.channel_stale_events += len(held)
        self._publish(held, count=False)

    def _publish_stale_poses(self) -> None:
        """Hold the last pose of every channel, flagged, so consumers see it is not live."""
        now_ns = time.monotonic_ns()
        with self._lock:
            held = [replace(s, t_host_ns=now_ns, flags=s.flags | FLAG_STALE)
                    for s in self._last_pose.values() if not s.flags & FLAG_STALE]
        self._publish(held, count=False)

    def _service_outbox(self) -> None:
        while True:
            if self.min_write_interval_s:
                if self.clock() - self._last_write < self.min_write_interval_s:
                    return
            entry = self._pop_entry()
            if entry is None:
                return
            command = entry[0]
            try:
                self._write(command)
            except self.transport_errors:
                self.stats.send_errors += 1
                self._requeue_entry(entry)
                raise
            except Exception:
                self.stats.send_errors += 1
                log.exception("%s: cannot write %r", self.name, command)
                continue
            self.stats.sent += 1
            if not self.records_own_writes:
                self._record_write(command)
            if self.min_write_interval_s:
                return

