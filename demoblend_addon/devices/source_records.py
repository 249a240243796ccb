"""What a source reports: its counters, its failures (each distinct one once) and its refused channels."""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import asdict, dataclass, replace


@dataclass
class SourceStats:
    """Counters of one source. Mutated by the reader thread; read them from anywhere."""

    received: int = 0      # samples published
    packets: int = 0       # transport frames/packets/datagrams read (subclasses count)
    malformed: int = 0     # frames that failed to parse, wrong checksum, bad framing
    gaps: int = 0          # samples missing according to the device's sequence numbers
    reconnects: int = 0    # successful connections after a loss
    connect_failures: int = 0  # attempts to connect that failed
    coalesced: int = 0     # pose-like samples skipped by newest-only drains or queue compaction
    stale_events: int = 0  # times the source went STALE
    sent: int = 0          # output commands written
    send_errors: int = 0   # output commands that failed to write
    send_dropped: int = 0  # output commands dropped because the outbox was full
    send_coalesced: int = 0  # pending state commands replaced by a newer one with the same key
    send_expired: int = 0  # one-shot commands dropped because they were still queued too long
    sink_errors: int = 0   # exceptions raised by sinks (logged, not propagated)
    rejected_values: int = 0  # samples with non-finite/absurd values (also counted in malformed)
    channel_stale_events: int = 0  # times one channel went silent among live ones and was held
    reader_failures: int = 0  # times the reader failed (connect, loss, error) and was restarted

    def snapshot(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class SourceFailure:
    """What went wrong with a source, for the session and the UI to read (never parse text).

    ``phase`` says where: ``"connect"`` (the transport could not be opened), ``"lost"`` (a
    transport error while streaming: unplugged, server closed), ``"reader"`` (an unexpected
    exception in the reader -- a bug or a hostile input the parsers did not catch), or
    ``"fatal"`` (retrying cannot help; the reader stopped). ``retrying`` is False only for
    fatal failures. ``repeats`` counts identical failures in a row (same phase, exception
    type and reason): the source reports the first one and only counts the others."""

    source: str
    phase: str
    reason: str
    exception: str            # the exception's class name
    retrying: bool
    repeats: int = 1
    t_monotonic: float = 0.0  # time.monotonic() of the first of the repeats


@dataclass(frozen=True)
class ChannelFlag:
    """Why a channel's values were refused: the latest reason and how many samples."""

    channel: str
    reason: str
    rejected: int


class FailureLog:
    """A source's failures: the newest one, and the ones not reported yet -- each distinct
    failure once; identical repeats in a row only raise ``repeats`` until :meth:`recovered`.
    Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last: SourceFailure | None = None
        self._repeat_key: tuple | None = None  # what the last failure was, to count repeats
        self._new: collections.deque[SourceFailure] = collections.deque(maxlen=16)

    @property
    def last(self) -> SourceFailure | None:
        return self._last

    def pop(self) -> list[SourceFailure]:
        """Failures not reported yet, oldest first."""
        with self._lock:
            found = list(self._new)
            self._new.clear()
        return found

    def note(self, source: str, phase: str, exc: BaseException, retrying: bool) -> bool:
        """Record a failure of ``source``; True when it is new (not a repeat of the last one)."""
        reason = str(exc) or type(exc).__name__
        key = (phase, reason, type(exc).__name__, retrying)
        with self._lock:
            previous = self._last
            if previous is not None and key == self._repeat_key:
                self._last = replace(previous, repeats=previous.repeats + 1)
                return False
            failure = SourceFailure(source, phase, reason, type(exc).__name__, retrying,
                                    t_monotonic=time.monotonic())
            self._last = failure
            self._repeat_key = key
            self._new.append(failure)
        return True

    def recovered(self) -> None:
        """The source worked well again: the next failure is news even if it is the same."""
        with self._lock:
            self._repeat_key = None
