"""Device clocks and sequence numbers: wrapping counters, gap counting, device time -> host time."""

from __future__ import annotations

import collections

from .checks import usable_device_time


class Unwrapper:
    """Turns a counter that wraps at ``modulus`` into a monotonically extended value.

    A step backwards by more than half the modulus is taken as a wrap; smaller steps
    backwards are reordering and are returned as-is (not unwrapped forward)."""

    def __init__(self, modulus: float) -> None:
        if modulus <= 0:
            raise ValueError("modulus must be positive")
        self.modulus = modulus
        self._epoch = 0.0
        self._last: float | None = None

    def reset(self) -> None:
        self._epoch = 0.0
        self._last = None

    def __call__(self, value: float) -> float:
        last = self._last
        if last is not None:
            if value - last < -self.modulus / 2:
                self._epoch += self.modulus
            elif value - last > self.modulus / 2 and self._epoch >= self.modulus:
                # a late sample from before the last wrap
                return value + self._epoch - self.modulus
        self._last = value
        return value + self._epoch


def sequence_gap(previous: int, current: int, modulus: int) -> int:
    """Samples missing between two sequence numbers of a counter wrapping at ``modulus``.

    0 for consecutive numbers; duplicates and reordered (older) numbers also give 0."""
    step = (current - previous) % modulus
    if step == 0 or step > modulus // 2:
        return 0
    return step - 1


class SequenceCounter:
    """Counts missing sequence numbers of one stream (wrapping at ``modulus``)."""

    def __init__(self, modulus: int = 1 << 16) -> None:
        self.modulus = modulus
        self._previous: int | None = None
        self.gaps = 0

    def reset(self) -> None:
        self._previous = None

    def update(self, seq: int) -> int:
        """Feed the next sequence number; returns how many were missing before it."""
        previous = self._previous
        missing = 0 if previous is None else sequence_gap(previous, seq, self.modulus)
        if previous is None or (seq - previous) % self.modulus <= self.modulus // 2:
            self._previous = seq % self.modulus
        self.gaps += missing
        return missing


class DeviceClock:
    """Maps a device clock (seconds) to host ``time.monotonic_ns()`` without jitter.

    ``offset = min(t_host - t_device)`` over the last ``window_s`` seconds of host time: the
    least-delayed sample of the window sets the offset, so transport jitter (which only ever
    *adds* delay) does not show in the mapped times, and a mapped time is never later than
    the host's arrival stamp of its sample. Drift between the clocks is followed as the
    window slides. ``wrap_s`` unwraps a device clock that wraps (e.g. a u32 microsecond
    counter: ``wrap_s=2**32 / 1e6``).

    Jumps. A sample that arrives more than ``reset_after_s`` *before* it was sent (by the
    current mapping) proves the device clock jumped forward: the mapping restarts at once.
    A sample more than ``reset_after_s`` *late* is usually the host's fault (a stall that
    delivers a burst of old samples) and must not move the mapping; only when every sample
    for ``late_persist_s`` of host time is that late (a device that rebooted and restarted
    its clock near zero) does the mapping restart, from the least-late of those samples.
    """

    def __init__(self, window_s: float = 5.0, wrap_s: float | None = None,
                 reset_after_s: float = 1.0, late_persist_s: float = 0.5) -> None:
        self.window_ns = int(window_s * 1e9)
        self.reset_after_ns = int(reset_after_s * 1e9)
        self.late_persist_ns = int(late_persist_s * 1e9)
        self._unwrap = Unwrapper(wrap_s) if wrap_s else None
        # monotonic deque of (t_host_ns, offset_ns) with increasing offsets: the front is the minimum
        self._window: collections.deque[tuple[int, int]] = collections.deque()
        # the current run of late samples: (host time of its first, (t_host_ns, offset_ns) of its least late)
        self._late_run: tuple[int, tuple[int, int]] | None = None
        self.resets = 0
        self.refused = 0  # device times refused as unusable

    def reset(self) -> None:
        self._window.clear()
        self._late_run = None
        if self._unwrap is not None:
            self._unwrap.reset()

    @property
    def offset_ns(self) -> int | None:
        return self._window[0][1] if self._window else None

    def to_host_ns(self, t_device_s: float, t_host_ns: int) -> int:
        """The host time of a device timestamp, given the host time the sample arrived.

        An unusable device time (non-finite, absurd: :func:`~.checks.usable_device_time`)
        never reaches the mapping: the arrival time is returned as it is."""
        if not usable_device_time(t_device_s):
            self.refused += 1
            return t_host_ns
        if self._unwrap is not None:
            t_device_s = self._unwrap(t_device_s)
        device_ns = int(round(t_device_s * 1e9))
        offset = t_host_ns - device_ns
        window = self._window
        if window:
            current = window[0][1]
            if offset < current - self.reset_after_ns:
                # arrived "before it was sent": the device clock jumped forward
                window.clear()
                self._late_run = None
                self.resets += 1
            elif offset > current + self.reset_after_ns:
                run = self._late_run
                if run is None:
                    run = self._late_run = (t_host_ns, (t_host_ns, offset))
                elif offset < run[1][1]:
                    run = self._late_run = (run[0], (t_host_ns, offset))
                if t_host_ns - run[0] >= self.late_persist_ns:
                    # late for long enough that it is the device clock, not a host stall
                    window.clear()
                    window.append(run[1])
                    self._late_run = None
                    self.resets += 1
            else:
                self._late_run = None
        while window and window[-1][1] >= offset:
            window.pop()
        window.append((t_host_ns, offset))
        horizon = t_host_ns - self.window_ns
        while len(window) > 1 and window[0][0] < horizon:
            window.popleft()
        return device_ns + window[0][1]
