"""ReplaySource: plays a take file back through the Source interface; needs no hardware.

Samples keep their original ``source`` and ``channel`` names (so the mapping set up for a
live session applies unchanged); their ``t_host_ns`` is re-based so the first sample played
after ``start()`` or ``seek()`` is stamped "now" and the original spacing is kept. ``speed``
is the playback rate (1.0 = real time, 2.0 = twice as fast, the stamps are compressed
accordingly); ``speed=None`` plays as fast as the consumer drains (stamps keep the original
spacing and playback pauses while more than half of ``max_pending_poses`` wait undrained,
so nothing is coalesced away). At the end the state becomes DISCONNECTED with the reason
"end of take" -- or, with ``loop=True``, playback starts over.

A damaged take plays what is intact (the reader keeps every sample before the damage and
resynchronises after it); the damage is reported once through the Source failure API:
``pop_failures()`` / ``last_error`` hold a failure of phase ``"take_damage"`` whose reason
names the file and the first damaged offset, and ``damage`` lists every
:class:`~.takefile.TakeDamage`. A path that is not a readable take (missing, a directory,
a FIFO, a device, not a take file) raises from ``open()``, before any thread exists.
"""

from __future__ import annotations

import bisect
import logging
import os
import threading
import time
from dataclasses import replace
from typing import Any

from .sample import Sample
from .source import EndOfStream, SourceState, ThreadedSource
from .takefile import Take, TakeDamage, read_take

log = logging.getLogger(__name__)


class TakeDamaged(Exception):
    """The take being replayed is damaged; what is intact is played (see the module docstring)."""

    def __init__(self, take: Take) -> None:
        self.damage: list[TakeDamage] = list(take.damage)
        first = take.damage[0] if take.damage else None
        where = f"; first at byte {first.offset} ({first.kind.value})" if first is not None else ""
        super().__init__(f"take file {take.path} is damaged ({take.damage_count} place(s){where}); "
                         f"playing the {len(take.samples)} intact samples")


class ReplaySource(ThreadedSource):
    source_type = "replay"
    #: samples handed over per read when playing as fast as possible
    fast_batch = 512

    def __init__(self, take: Take | str | os.PathLike[str], *, speed: float | None = 1.0,
                 loop: bool = False, name: str | None = None) -> None:
        if isinstance(take, Take):
            self._take: Take | None = take
            self._path = take.path
        else:
            self._take = None
            self._path = os.fspath(take)
        super().__init__(name or f"replay:{os.path.basename(self._path)}")
        if speed is not None and speed <= 0:
            raise ValueError(f"replay speed must be positive or None, not {speed}")
        self.speed = speed
        self.loop = loop
        self._samples: list[Sample] = []
        self._times: list[int] = []
        self._index = 0
        self._seek_lock = threading.Lock()
        self._pending_seek: float | None = None
        self._anchor_take_ns = 0   # take time (t_host_ns in the file) that maps to _anchor_now_ns
        self._anchor_now_ns = 0
        self.loops_played = 0

    # ----- information -----------------------------------------------------------------
    @property
    def take(self) -> Take:
        """The take being played (read on first use)."""
        if self._take is None:
            self._take = read_take(self._path)
        return self._take

    def settings(self) -> dict[str, Any]:
        return {"path": self._path, "speed": self.speed, "loop": self.loop}

    @property
    def damage(self) -> list[TakeDamage]:
        """Every damaged place of the take (empty for an intact take)."""
        return list(self.take.damage)

    @property
    def duration_s(self) -> float:
        return self.take.duration_s

    @property
    def position_s(self) -> float:
        """Take time of the next sample to play, in seconds from the take's first sample."""
        if not self._times:
            return 0.0
        index = min(self._index, len(self._times) - 1)
        return (self._times[index] - self._times[0]) / 1e9

    @property
    def finished(self) -> bool:
        return self.state == SourceState.DISCONNECTED and self.state_reason == "end of take"

    def seek(self, t_s: float) -> None:
        """Continue from take time ``t_s`` (seconds from the first sample; clamped)."""
        with self._seek_lock:
            self._pending_seek = max(0.0, float(t_s))

    # ----- ThreadedSource hooks --------------------------------------------------------
    def open(self) -> None:
        super().open()
        take = self.take  # read (and fail) in open(), before any thread exists
        if take.damaged and self.last_error is None:
            problem = TakeDamaged(take)
            self._note_failure("take_damage", problem, retrying=True)
            log.warning("%s: %s", self.name, problem)
        self._samples = sorted(take.samples, key=lambda s: s.t_host_ns)
        self._times = [s.t_host_ns for s in self._samples]

    def _connect(self) -> None:
        if not self._samples:
            raise EndOfStream("end of take")
        if self._index >= len(self._samples):  # started again after the end: from the top
            self._index = 0
        self._rebase(self._index)

    def _rebase(self, index: int) -> None:
        index = min(index, len(self._times) - 1)
        self._anchor_take_ns = self._times[index]
        self._anchor_now_ns = time.monotonic_ns()

    def _apply_seek(self) -> None:
        with self._seek_lock:
            target, self._pending_seek = self._pending_seek, None
        if target is None:
            return
        wanted_ns = self._times[0] + int(target * 1e9)
        self._index = min(bisect.bisect_left(self._times, wanted_ns), len(self._times))
        if self._index < len(self._times):
            self._rebase(self._index)

    def _stamp(self, sample: Sample) -> Sample:
        elapsed = sample.t_host_ns - self._anchor_take_ns
        if self.speed is not None and self.speed != 1.0:
            elapsed = int(elapsed / self.speed)
        return replace(sample, t_host_ns=self._anchor_now_ns + elapsed)

    def _read(self, timeout_s: float) -> list[Sample]:
        self._apply_seek()
        if self._index >= len(self._samples):
            if not self.loop:
                raise EndOfStream("end of take")
            self.loops_played += 1
            self._index = 0
            self._rebase(0)
        if self.speed is None:
            return self._read_fast(timeout_s)
        deadline_ns = time.monotonic_ns() + int(timeout_s * 1e9)
        next_ns = self._play_time_ns(self._index)
        if next_ns > deadline_ns:
            time.sleep(timeout_s)
            return []
        if next_ns > time.monotonic_ns():
            time.sleep((next_ns - time.monotonic_ns()) / 1e9)
        now_ns = time.monotonic_ns()
        out = []
        while self._index < len(self._samples) and self._play_time_ns(self._index) <= now_ns:
            out.append(self._stamp(self._samples[self._index]))
            self._index += 1
        return out

    def _play_time_ns(self, index: int) -> int:
        elapsed = self._times[index] - self._anchor_take_ns
        if self.speed != 1.0:
            elapsed = int(elapsed / self.speed)
        return self._anchor_now_ns + elapsed

    def _read_fast(self, timeout_s: float) -> list[Sample]:
        # back-pressure instead of coalescing: hand over at most what fits below half the
        # queue's coalescing threshold, and wait for the consumer to drain otherwise
        room = min(self.fast_batch, self.max_pending_poses // 2 - self._pending_poses)
        if room <= 0:
            time.sleep(min(timeout_s, 0.005))
            return []
        end = min(self._index + room, len(self._samples))
        out = [self._stamp(s) for s in self._samples[self._index:end]]
        self._index = end
        return out
