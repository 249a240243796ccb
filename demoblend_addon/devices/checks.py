"""The one place that decides whether a value from a device is usable.

Every float that arrives from a network or serial device -- device times, positions,
quaternions, finger values, accelerations -- is untrusted. A NaN, an infinity, a position
further than :data:`MAX_ABS_POSITION_M` from the origin or a quaternion whose norm is far
from 1 (a zero quaternion included) must never reach a clock, a pose or an Action.

Two users, one set of rules:

* :meth:`~.source.Source._publish` runs every new sample of every source (VMC, VRPN, the
  serial devices, the WiiMote, replayed takes) through its :class:`SampleScreen`, which
  applies :func:`sample_problem`. A sample with a problem is not passed on: it is counted (``stats.malformed`` and ``stats.rejected_values``),
  its channel is flagged (``Source.flagged_channels``) and, when the channel had a good value
  before, that value is re-published flagged ``FLAG_UNTRACKED`` in its place -- what the vest
  already does for a sensor that reports a fault.
* Parsers that keep state built from values (VMC chains local bone poses into world poses;
  a device clock maps device times) check *before* they store, with :func:`pose_problem`,
  :func:`quaternion_problem` and :func:`usable_device_time`, so one bad value cannot poison
  the values derived from it later.

The functions return ``None`` for a usable value or a short reason (``"non-finite value"``,
``"position: value beyond 10000"``, ``"quaternion norm 0"`` ...): reasons are for people; code
decides on ``None`` / not ``None`` only.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import replace
from typing import Callable, Sequence

from .sample import FLAG_STALE, FLAG_UNTRACKED, POSE_LIKE_KINDS, Kind, Sample
from .source_records import ChannelFlag, SourceStats

log = logging.getLogger(__name__)

#: a position coordinate further than this (metres) is absurd for a motion-capture volume
MAX_ABS_POSITION_M = 1e4
#: a quaternion whose norm differs from 1 by more than this is not a rotation (0 included)
QUATERNION_NORM_TOLERANCE = 0.2
#: device clocks in seconds (VMC: since start, VRPN: Unix time); beyond this is absurd
MAX_ABS_DEVICE_TIME_S = 1e11
#: finger values (raw ADC units when uncalibrated, up to u16) and accelerations (g)
MAX_ABS_SCALAR = 1e6

_isfinite = math.isfinite
# squared-norm bounds equivalent to |norm - 1| <= QUATERNION_NORM_TOLERANCE
_NORM2_LOW = (1.0 - QUATERNION_NORM_TOLERANCE) ** 2
_NORM2_HIGH = (1.0 + QUATERNION_NORM_TOLERANCE) ** 2


def _quick_pose_ok(px, py, pz, qa, qb, qc, qd) -> bool:
    """True for a plainly good pose, in a handful of comparisons (the common case). NaN
    fails every comparison and an infinity every bound, so anything else -- bad values,
    non-numbers -- goes to the detailed checks, which name the problem."""
    limit = MAX_ABS_POSITION_M
    try:
        norm2 = qa * qa + qb * qb + qc * qc + qd * qd
        return (-limit <= px <= limit and -limit <= py <= limit and -limit <= pz <= limit
                and _NORM2_LOW <= norm2 <= _NORM2_HIGH)
    except TypeError:
        return False


def usable_device_time(t: object) -> bool:
    """True for a finite device time (seconds) within :data:`MAX_ABS_DEVICE_TIME_S`."""
    return values_problem((t,), MAX_ABS_DEVICE_TIME_S) is None


def values_problem(values: Sequence[float], limit: float) -> str | None:
    """None when every value is a finite number within ``limit``; else why not."""
    for value in values:
        try:
            if not _isfinite(value):
                return "non-finite value"
        except TypeError:
            return "not a number"
        if not -limit <= value <= limit:
            return f"value beyond {limit:g}"
    return None


def quaternion_problem(q: Sequence[float]) -> str | None:
    """None for a finite quaternion of norm 1 (within the tolerance); else why not."""
    problem = values_problem(q, 2.0)
    if problem is not None:
        return f"quaternion: {problem}"
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return f"quaternion norm {norm:.3g}"
    return None


def position_problem(p: Sequence[float]) -> str | None:
    """None for a finite position within :data:`MAX_ABS_POSITION_M` metres; else why not."""
    problem = values_problem(p, MAX_ABS_POSITION_M)
    return None if problem is None else f"position: {problem}"


def pose_problem(position: Sequence[float], quaternion: Sequence[float]) -> str | None:
    """None for a usable (position, quaternion) pair, in whatever axes and order."""
    if len(position) == 3 and len(quaternion) == 4 and _quick_pose_ok(*position, *quaternion):
        return None
    return position_problem(position) or quaternion_problem(quaternion)


def sample_problem(sample: Sample) -> str | None:
    """None when every value of a Sample is usable; else the first problem found.

    POSE data is ``(px, py, pz, qw, qx, qy, qz)`` and ORIENTATION ``(qw, qx, qy, qz)``; a
    pose-like sample of another length has only its values checked (finite, bounded)."""
    if sample.t_device is not None and not usable_device_time(sample.t_device):
        return "device time not finite or absurd"
    data = sample.data
    kind = sample.kind
    if kind is Kind.POSE:
        if len(data) == 7:
            if _quick_pose_ok(*data):
                return None
            return pose_problem(data[:3], data[3:])
        return values_problem(data, MAX_ABS_POSITION_M)
    if kind is Kind.ORIENTATION:
        if len(data) == 4:
            if _quick_pose_ok(0.0, 0.0, 0.0, *data):
                return None
            return quaternion_problem(data)
        return values_problem(data, 2.0)
    if kind is Kind.SCALARS or kind is Kind.ACCEL:
        return values_problem(data, MAX_ABS_SCALAR)
    return None  # buttons: integers decoded from bytes


class SampleScreen:
    """One source's use of :func:`sample_problem`: the samples it may pass on.

    A refused sample is counted (``stats.malformed`` and ``stats.rejected_values``), its
    channel flagged (:meth:`flagged`, at most ``max_flagged`` channels: names come from the
    network) and, for a pose-like kind, its channel's last good value is put in its place
    flagged ``FLAG_UNTRACKED`` (nothing, when the channel never had one). Thread-safe."""

    def __init__(self, source: str, stats: SourceStats) -> None:
        self.source = source
        self.stats = stats
        self._lock = threading.Lock()
        self._flagged: dict[str, ChannelFlag] = {}

    def flagged(self) -> dict[str, ChannelFlag]:
        """Channels whose values were refused: channel -> ChannelFlag (a copy)."""
        with self._lock:
            return dict(self._flagged)

    def screen(self, samples: list[Sample], last_good: Callable[[tuple[str, str, Kind]], Sample | None],
               max_flagged: int) -> list[Sample]:
        """``samples`` itself when every one is usable (the common case), else a new list with
        every unusable one replaced or dropped. ``last_good((source, channel, kind))`` is the
        newest good sample published before this batch."""
        for sample in samples:
            if sample_problem(sample) is not None:
                break
        else:
            return samples
        kept: list[Sample] = []
        good_in_batch: dict[tuple[str, str, Kind], Sample] = {}
        stats = self.stats
        for sample in samples:
            problem = sample_problem(sample)
            key = (sample.source, sample.channel, sample.kind)
            if problem is None:
                kept.append(sample)
                good_in_batch[key] = sample
                continue
            with self._lock:
                stats.malformed += 1
                stats.rejected_values += 1
                flag = self._flagged.get(sample.channel)
                if flag is not None or len(self._flagged) < max_flagged:
                    self._flagged[sample.channel] = ChannelFlag(sample.channel, problem,
                                                                1 if flag is None else flag.rejected + 1)
            good = good_in_batch.get(key) or last_good(key)
            if stats.rejected_values == 1:
                log.warning("%s: refused a sample on %s (%s); further ones are counted in "
                            "stats.rejected_values", self.source, sample.channel, problem)
            if good is not None and sample.kind in POSE_LIKE_KINDS:  # events are never invented
                t_host_ns = sample.t_host_ns if isinstance(sample.t_host_ns, int) else time.monotonic_ns()
                kept.append(replace(good, t_host_ns=t_host_ns, t_device=None, seq=None,
                                    flags=(good.flags | FLAG_UNTRACKED) & ~FLAG_STALE))
        return kept
