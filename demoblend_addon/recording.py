"""The recording: every device sample buffered as it arrives, its timebase, and resampling.

Reader threads hand each sample to `Recorder.sink` (a `Source.add_sink` callable), so what
is recorded never depends on how often Blender's main loop ticks. Samples go into chunked,
preallocated numpy buffers (one per source and channel), so a sample costs the same at
minute ten as at second one; outside a recording only a pre-roll window is kept, so a
recording can start at the timestamp of the button press that asked for it even when
the main thread sees that press late.

`Recorder.segment(t0, t1)` copies a time span out; `resample_frames` puts every channel
on the scene's frame grid (positions lerped, quaternions slerped; the samples' timestamps
are the timebase, see `Timebase`), ready for the solver's `map_batch` (the live session
maps a take in batches while it records, `capture.session.LiveSession._premap`); at stop
`actions.write_pose_action` writes ONE Action in bulk.

No bpy here: this module is pure (numpy and the device samples).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from ..solver import quat
from ..solver.body import GLOVE_CHANNELS
from .devices.sample import FLAG_STALE, FLAG_UNCALIBRATED, FLAG_UNTRACKED, Kind

log = logging.getLogger(__package__)


_NS = 1_000_000_000
#: rows per buffer chunk: large enough that allocation is rare, small enough to trim finely
CHUNK_ROWS = 4096
#: a device clock that jumps by more than this against the host clock is re-anchored
REANCHOR_S = 1.0
#: the widest sample a stream stores (a pose is 7 values; gloves send up to 10)
MAX_WIDTH = 16

_POSE_WIDTH = {Kind.POSE: 7, Kind.ORIENTATION: 4, Kind.ACCEL: 3}


class RecorderError(ValueError):
    """A recording that cannot become an Action (the message says why)."""


# ---------------------------------------------------------------------------------------
# Time
# ---------------------------------------------------------------------------------------


class Timebase:
    """One clock for every sample: the device's timestamps where the device has a clock.

    A sample with `t_device` is placed at ``host0 + (t_device - device0)``, where
    ``(device0, host0)`` are the device and host stamps of the first sample of its device
    (its source object and sample source name): spacing comes from the device clock (no
    USB/network jitter), the offset between devices from the host clock. A device clock
    that jumps (reboot, wrap) by more than `REANCHOR_S` against the host is re-anchored.
    Samples without a device clock keep their `t_host_ns`, and so does every sample of a
    source read with `host_clock=True`: a replayed take, whose host stamps already are the
    take's own timeline (rebased) at any replay speed.
    """

    def __init__(self, host_clock_only=False):
        self._lock = threading.Lock()
        self._anchors = {}  # (via, source) -> [device0_s, host0_ns, last_device_s, last_host_ns]
        self._host_clock = set()
        self.host_clock_only = host_clock_only
        self.reanchors = 0

    def use_host_clock(self, via):
        """Ignore the device clocks of the samples a source object `via` delivers."""
        with self._lock:
            self._host_clock.add(via)

    def time_ns(self, sample, via=None):
        t_device = sample.t_device
        if t_device is None or self.host_clock_only or via in self._host_clock:
            return sample.t_host_ns
        key = (via, sample.source)
        with self._lock:
            anchor = self._anchors.get(key)
            if anchor is None:
                anchor = self._anchors[key] = [t_device, sample.t_host_ns, t_device, sample.t_host_ns]
            else:
                step_device = t_device - anchor[2]
                step_host = (sample.t_host_ns - anchor[3]) / _NS
                if step_device < -REANCHOR_S or step_device - step_host > REANCHOR_S:
                    anchor[0], anchor[1] = t_device, sample.t_host_ns
                    self.reanchors += 1
                anchor[2], anchor[3] = t_device, sample.t_host_ns
            return anchor[1] + int(round((t_device - anchor[0]) * _NS))


# ---------------------------------------------------------------------------------------
# Buffers
# ---------------------------------------------------------------------------------------


class _Stream:
    """The samples of one (source, channel) in chunks of `CHUNK_ROWS` preallocated rows."""

    __slots__ = ("kind", "width", "_times", "_values", "_t", "_v", "_fill", "count", "first_ns", "last_ns",
                 "max_gap_ns")

    def __init__(self, kind, width):
        self.kind = kind
        self.width = width
        self._times = []   # full chunks and the current one
        self._values = []
        self._t = None
        self._v = None
        self._fill = CHUNK_ROWS
        self.count = 0
        self.first_ns = None
        self.last_ns = None
        self.max_gap_ns = 0

    def append(self, t_ns, data):
        if self._fill == CHUNK_ROWS:
            self._t = np.empty(CHUNK_ROWS, dtype=np.int64)
            self._v = np.full((CHUNK_ROWS, self.width), np.nan)
            self._times.append(self._t)
            self._values.append(self._v)
            self._fill = 0
        i = self._fill
        self._t[i] = t_ns
        n = len(data)
        if n == self.width:
            self._v[i] = data
        else:
            self._v[i, :min(n, self.width)] = data[:self.width]
        self._fill = i + 1
        self.count += 1
        last = self.last_ns
        if last is None:
            self.first_ns = t_ns
        elif t_ns - last > self.max_gap_ns:
            self.max_gap_ns = t_ns - last
        self.last_ns = t_ns

    def arrays(self, t0_ns=None, t1_ns=None, with_values=True):
        """(times (n,) int64, values (n, width) or None) buffered, in arrival order.

        With a window, only the chunks that can hold [t0, t1] and one sample either side
        are copied, so cutting a short span out of a long take stays cheap.
        """
        if not self._times:
            return np.empty(0, dtype=np.int64), (np.empty((0, self.width)) if with_values else None)
        times = self._times[:-1] + [self._t[:self._fill]]
        values = self._values[:-1] + [self._v[:self._fill]]
        if t0_ns is not None and len(times) > 1:
            firsts = [int(t[0]) for t in times]
            lo = max(0, int(np.searchsorted(firsts, t0_ns, side="right")) - 2)
            hi = min(len(times), int(np.searchsorted(firsts, t1_ns, side="right")) + 1)
            times, values = times[lo:hi], values[lo:hi]
        return np.concatenate(times), (np.concatenate(values) if with_values else None)

    def trim_before(self, t_ns):
        """Drop whole chunks that end before `t_ns` (one stays, for interpolation at `t_ns`)."""
        while len(self._times) > 1 and self._times[1][0] < t_ns:
            del self._times[0]
            del self._values[0]


@dataclass
class SourceTally:
    """What one source delivered to the recorder (counted in its reader thread)."""

    samples: int = 0
    stale: int = 0        # held re-publications (not new data), not buffered
    untracked: int = 0    # samples the device flagged untracked, not buffered
    uncalibrated: int = 0  # raw (uncalibrated) glove readings, kept in the raw take only


@dataclass
class Segment:
    """One time span of a recording, copied out of the buffers (safe to use on any thread).

    streams: {(source, channel): (kind, times ns (n,), values (n, width))}, each with one
    sample before `t0_ns` and one after `t1_ns` when available (for interpolation).
    events: [(t_ns, source, channel, state, pressed, released)] of button samples in span.
    """

    t0_ns: int
    t1_ns: int
    streams: dict
    events: list
    tallies: dict = field(default_factory=dict)

    def channels(self, kinds):
        """{channel: (source, times, values)}, the best-filled source per channel."""
        out = {}
        for (source, channel), (kind, times, values) in self.streams.items():
            if kind not in kinds or len(times) == 0:
                continue
            if channel not in out or len(times) > len(out[channel][1]):
                out[channel] = (source, times, values)
        return out

    def data_span_ns(self, kinds=(Kind.POSE, Kind.ORIENTATION)):
        """(first, last) sample time inside [t0, t1] over the given kinds, or None."""
        first, last = None, None
        for (_source, _channel), (kind, times, _values) in self.streams.items():
            if kind not in kinds:
                continue
            inside = times[(times >= self.t0_ns) & (times <= self.t1_ns)]
            if len(inside) == 0:
                continue
            first = int(inside[0]) if first is None else min(first, int(inside[0]))
            last = int(inside[-1]) if last is None else max(last, int(inside[-1]))
        return None if first is None else (first, last)


class Recorder:
    """Buffers every sample handed to `sink` (any thread); cuts segments out on request.

    While no recording is open only the last `preroll_s` seconds are kept. `open(t)` pins
    the buffers from `t` on; `segment(t0, t1)` copies a span out; `close()` unpins.
    """

    def __init__(self, timebase=None, preroll_s=60.0):
        self.timebase = timebase or Timebase()
        self.preroll_ns = int(preroll_s * _NS)
        self._lock = threading.Lock()
        self._streams = {}
        self._events = []
        self.tallies = {}
        self._pinned_from = None   # t_ns from which nothing may be trimmed (an open recording)
        self._newest_ns = None
        self._newest_by_source = {}
        self._first_by_source = {}
        self._sunk_by_source = {}
        self._since_trim = 0

    # -- the reader-thread side -----------------------------------------------------------

    def sink_for(self, via):
        """The `Source.add_sink` callable for the source object named `via`."""
        def sink(sample):
            self.sink(sample, via)
        sink.recorder = self
        return sink

    def sink(self, sample, via=None):
        """Buffer one sample delivered by source object `via` (thread-safe, O(1))."""
        t_ns = self.timebase.time_ns(sample, via)
        kind = sample.kind
        with self._lock:
            tally = self.tallies.get(sample.source)
            if tally is None:
                tally = self.tallies[sample.source] = SourceTally()
            tally.samples += 1
            if not sample.flags & FLAG_STALE:  # held re-sends are not counted as received either
                self._sunk_by_source[via] = self._sunk_by_source.get(via, 0) + 1
            newest = self._newest_by_source.get(via)
            if newest is None:
                self._first_by_source[via] = t_ns
            if newest is None or t_ns > newest:
                self._newest_by_source[via] = t_ns
            if self._newest_ns is None or t_ns > self._newest_ns:
                self._newest_ns = t_ns
            if kind is Kind.BUTTONS:
                state, pressed, released = (tuple(sample.data) + (0, 0, 0))[:3]
                self._events.append((t_ns, sample.source, sample.channel, int(state), int(pressed), int(released)))
                return
            if sample.flags & FLAG_STALE:
                tally.stale += 1
                return
            if sample.flags & FLAG_UNTRACKED:
                tally.untracked += 1
                return
            if sample.flags & FLAG_UNCALIBRATED and kind is Kind.SCALARS:
                tally.uncalibrated += 1  # raw glove counts would curl every finger shut
                return
            key = (sample.source, sample.channel)
            stream = self._streams.get(key)
            if stream is None:
                width = _POSE_WIDTH.get(kind, min(max(len(sample.data), 1), MAX_WIDTH))
                stream = self._streams[key] = _Stream(kind, width)
            stream.append(t_ns, sample.data)
            self._since_trim += 1
            if self._since_trim >= CHUNK_ROWS:
                self._since_trim = 0
                self._trim()

    def _trim(self):
        if self._newest_ns is None:
            return
        horizon = self._newest_ns - self.preroll_ns
        if self._pinned_from is not None:
            horizon = min(horizon, self._pinned_from)
        for stream in self._streams.values():
            stream.trim_before(horizon)
        if self._events and self._events[0][0] < horizon:
            self._events = [e for e in self._events if e[0] >= horizon]

    # -- the main-thread side -------------------------------------------------------------

    def time_of(self, sample, via=None):
        """A sample's time on the recorder's clock (for button presses seen by the pump)."""
        return self.timebase.time_ns(sample, via)

    def newest_ns(self, via=None):
        """The newest sample time seen (from one source object, or from all), or None."""
        with self._lock:
            return self._newest_ns if via is None else self._newest_by_source.get(via)

    def sunk(self, via):
        """How many new (not held) samples source object `via` has handed to the recorder."""
        with self._lock:
            return self._sunk_by_source.get(via, 0)

    def first_ns(self, via):
        """The time of the first sample a source object delivered, or None."""
        with self._lock:
            return self._first_by_source.get(via)

    def open(self, t_ns):
        """Keep everything from `t_ns` on (a recording starts there)."""
        with self._lock:
            self._pinned_from = t_ns if self._pinned_from is None else min(self._pinned_from, t_ns)

    def close(self):
        """Every recording is written: fall back to the pre-roll window."""
        self.repin(None)

    def repin(self, t_ns):
        """Keep everything from `t_ns` on (the oldest take not yet written), or unpin (None)."""
        with self._lock:
            self._pinned_from = t_ns
            self._trim()

    def segment(self, t0_ns, t1_ns, keep=None, times_only=False):
        """Copy the span [t0, t1] (plus one sample either side per stream) out of the buffers.

        keep: a predicate on (source, channel, kind) choosing the streams (default: all);
        times_only: copy sample times but not values (statistics).
        """
        with self._lock:
            items = [(key, stream.kind, *stream.arrays(t0_ns, t1_ns, not times_only))
                     for key, stream in self._streams.items() if keep is None or keep(*key, stream.kind)]
            events = [e for e in self._events if t0_ns <= e[0] <= t1_ns]
            tallies = {k: SourceTally(**vars(v)) for k, v in self.tallies.items()}
        streams = {}
        for key, kind, times, values in items:
            if len(times) == 0:
                continue
            if np.any(np.diff(times) < 0):  # two threads' samples are never mixed in one stream,
                order = np.argsort(times, kind="stable")  # but a re-anchored clock may step back
                times = times[order]
                values = None if values is None else values[order]
            lo = max(int(np.searchsorted(times, t0_ns, side="left")) - 1, 0)
            hi = min(int(np.searchsorted(times, t1_ns, side="right")) + 1, len(times))
            if lo >= hi:
                continue
            streams[key] = (kind, times[lo:hi].copy(), None if values is None else values[lo:hi].copy())
        return Segment(int(t0_ns), int(t1_ns), streams, events, tallies)

    def stream_bounds(self, keep=None):
        """{(source, channel): (first_ns, last_ns)} of the buffered streams chosen by `keep`."""
        with self._lock:
            return {key: (stream.first_ns, stream.last_ns) for key, stream in self._streams.items()
                    if stream.count and (keep is None or keep(*key, stream.kind))}

    def first_at_or_after(self, t_ns, keep=None):
        """The earliest buffered sample time >= t_ns among the chosen streams, or None."""
        best = None
        with self._lock:
            streams = [s for key, s in self._streams.items() if s.count and (keep is None or keep(*key, s.kind))]
            for stream in streams:
                if stream.last_ns is None or stream.last_ns < t_ns:
                    continue
                times, _ = stream.arrays(t_ns, t_ns, with_values=False)
                later = times[times >= t_ns]
                if len(later):
                    first = int(later.min())
                    best = first if best is None else min(best, first)
        return best

    def last_at_or_before(self, t_ns, keep=None):
        """The latest buffered sample time <= t_ns among the chosen streams, or None."""
        best = None
        with self._lock:
            streams = [s for key, s in self._streams.items() if s.count and (keep is None or keep(*key, s.kind))]
            for stream in streams:
                times, _ = stream.arrays(t_ns, t_ns, with_values=False)
                earlier = times[times <= t_ns]
                if len(earlier):
                    last = int(earlier.max())
                    best = last if best is None else max(best, last)
        return best

    def tpose(self, t_from_ns, t_to_ns, parts=None, prefer_orientation=False):
        """{part: (mean position, mean rotation)} of the samples in [t_from, t_to]."""
        segment = self.segment(t_from_ns, t_to_ns)
        return tpose_from_segment(segment, parts, prefer_orientation)


# ---------------------------------------------------------------------------------------
# Segments -> frames
# ---------------------------------------------------------------------------------------


def tpose_from_segment(segment, parts=None, prefer_orientation=False):
    """{part: (position (3,), rotation (4,))} averaged over the segment's own span.

    Positions come from pose channels; rotations from pose channels too, or, with
    `prefer_orientation` (a vest), from orientation channels where a part has one (a vest's
    head IMU beside a hat's position tracker). A part with only an orientation gets a zero
    position. Rotations are averaged on one hemisphere and renormalised.
    """
    def means(kinds):
        out = {}
        for channel, (_source, times, values) in segment.channels(kinds).items():
            if parts is not None and channel not in parts:
                continue
            inside = (times >= segment.t0_ns) & (times <= segment.t1_ns)
            if not np.any(inside):
                continue
            v = values[inside]
            rotation = v[:, 3:7] if v.shape[1] >= 7 else v[:, :4]
            rotation = quat.hemisphere_align(rotation, rotation[0])
            position = v[:, :3].mean(axis=0) if v.shape[1] >= 7 else None
            out[channel] = (position, quat.normalize(rotation.mean(axis=0)))
        return out

    poses = means({Kind.POSE})
    orientations = means({Kind.ORIENTATION})
    out = {}
    for part in set(poses) | set(orientations):
        position = poses[part][0] if part in poses else np.zeros(3)
        if part in orientations and (prefer_orientation or part not in poses):
            rotation = orientations[part][1]
        else:
            rotation = poses[part][1]
        out[part] = (position, rotation)
    return out


def _interpolation(times, grid):
    """Indices (a, b) and weights u so that value(grid) = lerp(v[a], v[b], u), held at the ends."""
    n = len(times)
    b = np.searchsorted(times, grid, side="right")
    a = np.clip(b - 1, 0, n - 1)
    b = np.clip(b, 0, n - 1)
    ta, tb = times[a].astype(np.float64), times[b].astype(np.float64)
    span = tb - ta
    u = np.where(span > 0, (grid - ta) / np.where(span > 0, span, 1.0), 0.0)
    return a, b, np.clip(u, 0.0, 1.0)


def resample_positions(times, values, grid):
    a, b, u = _interpolation(times, grid)
    return values[a] + (values[b] - values[a]) * u[:, None]


def resample_rotations(times, values, grid):
    a, b, u = _interpolation(times, grid)
    return quat.slerp(values[a], values[b], u)


@dataclass
class FrameData:
    """A segment on the frame grid: what the mapper needs, frame by frame."""

    fps: float
    t0_ns: int
    n_frames: int
    poses: dict          # {part: (positions (N, 3), rotations (N, 4))}
    orientations: dict   # {part: rotations (N, 4)} of orientation-only channels (a vest)
    scalars: dict        # {channel: values (N, k)} (gloves)
    sources: dict        # {channel: source name} (the orientation's source where a part has both)
    first_frame: int = 0  # k of the first frame held here (0-based, on the grid from t0)

    def frame_of(self, t_ns):
        """The (1-based, rounded) frame number of a time on the grid."""
        return 1 + int(round((t_ns - self.t0_ns) * self.fps / _NS))


def frame_count(t0_ns, t_end_ns, fps):
    """Frames of the grid t0 + k / fps that fall in [t0, t_end]."""
    if not (fps > 0 and math.isfinite(fps)):
        raise RecorderError(f"frame rate must be positive, got {fps}")
    return int(math.floor(max(t_end_ns - t0_ns, 0) * fps / _NS + 1e-9)) + 1


def frame_time_ns(t0_ns, fps, k):
    """The time of grid frame k (0-based); int64 ns, since float seconds lose ns over long takes."""
    return t0_ns + int(round(k * _NS / fps))


def resample(segment, fps, start_ns=None, end_ns=None):
    """Put a segment on the grid t0 + k / fps, k = 0..N-1.

    t0 is the later of the segment start and its first pose sample (a take starts when its
    data does), the last frame the earlier of the segment end and the last pose sample
    (an unplugged device ends the take). Channels are held beyond their own ends.
    """
    span = segment.data_span_ns()
    if span is None:
        raise RecorderError("no tracker samples were recorded in this span")
    t0 = max(segment.t0_ns if start_ns is None else start_ns, span[0])
    t1 = min(segment.t1_ns if end_ns is None else end_ns, span[1])
    return resample_frames(segment, t0, fps, 0, frame_count(t0, max(t1, t0), fps))


def resample_frames(segment, t0_ns, fps, k0, k1):
    """Frames k0 .. k1-1 of the grid t0 + k / fps (the segment must cover them, with the
    one sample either side that `Recorder.segment` keeps)."""
    n = k1 - k0
    grid = t0_ns + np.round(np.arange(k0, k1) * (_NS / fps)).astype(np.int64)
    grid_f = grid.astype(np.float64)
    poses, orientations, scalars, sources = {}, {}, {}, {}
    for channel, (source, times, values) in segment.channels({Kind.POSE}).items():
        poses[channel] = (resample_positions(times, values[:, :3], grid_f),
                          resample_rotations(times, quat.normalize(values[:, 3:7]), grid_f))
        sources[channel] = source
    for channel, (source, times, values) in segment.channels({Kind.ORIENTATION}).items():
        orientations[channel] = resample_rotations(times, quat.normalize(values[:, :4]), grid_f)
        sources[channel] = source
    for channel, (source, times, values) in segment.channels({Kind.SCALARS}).items():
        if channel not in GLOVE_CHANNELS.values():  # finger curls only (not a 5DT's raw '.tilt')
            continue
        width = int(np.sum(~np.isnan(values[0]))) if len(values) else 0
        scalars[channel] = resample_positions(times, values[:, :max(width, 1)], grid_f)
        sources[channel] = source
    return FrameData(fps, int(t0_ns), n, poses, orientations, scalars, sources, k0)


# ---------------------------------------------------------------------------------------
# Statistics for the Action's metadata
# ---------------------------------------------------------------------------------------


def segment_statistics(segment, t0_ns, t1_ns, drops=None, types=None):
    """Per source: channels, samples in span, effective Hz, max gap (ms); plus the totals.

    drops: {source: samples lost by the device (sequence gaps, malformed frames)} measured
    by the caller across the recording; types: {source: source type}.
    """
    per_source = {}
    for (source, channel), (kind, times, _values) in segment.streams.items():
        inside = times[(times >= t0_ns) & (times <= t1_ns)]
        entry = per_source.setdefault(source, {"name": source, "type": (types or {}).get(source, ""),
                                                "channels": [], "samples": 0, "effective_hz": 0.0,
                                                "max_gap_ms": 0.0, "drops": int((drops or {}).get(source, 0))})
        entry["channels"].append(channel)
        entry["samples"] += int(len(inside))
        if len(inside) >= 2:
            duration = (inside[-1] - inside[0]) / _NS
            if duration > 0:
                entry["effective_hz"] = max(entry["effective_hz"], (len(inside) - 1) / duration)
            entry["max_gap_ms"] = max(entry["max_gap_ms"], float(np.max(np.diff(inside))) / 1e6)
    for source, count in (drops or {}).items():
        per_source.setdefault(source, {"name": source, "type": (types or {}).get(source, ""), "channels": [],
                                       "samples": 0, "effective_hz": 0.0, "max_gap_ms": 0.0,
                                       "drops": int(count)})
    for entry in per_source.values():
        entry["channels"].sort()
        entry["effective_hz"] = round(entry["effective_hz"], 2)
        entry["max_gap_ms"] = round(entry["max_gap_ms"], 3)
    return sorted(per_source.values(), key=lambda e: e["name"])
