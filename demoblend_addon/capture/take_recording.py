"""A take recorded by the live session: mapped in batches while it records, one Action at stop.

A take's frames are mapped while it is being recorded, a batch whenever every mapped
channel has samples past the next frames (`map_batch` continues its held state, so the
batches add up to one call): at stop only the last frames are left, and the Action is
written at once through the session's rig (`rig_targets.CaptureRig.write_action`), with the `param` marker at the last
stroke press, the frames as its trim and the take's provenance as metadata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import bpy

from .. import recording as rec
from ..clusters import takes as cluster_takes
from ..devices.replay import ReplaySource
from ..devices.sample import Kind
from ..mapping_adapter import FINGER_CHANNELS, VEST
from . import registry
from .calibration_store import calibration_json
from .common import NS, CaptureError, utc_now

#: how long a finished recording waits for samples still in flight (wall clock)
FINALIZE_TIMEOUT_S = 1.0


def lost_samples(source):
    """Samples a source lost so far: sequence gaps, malformed frames, sinks that failed."""
    s = source.stats
    return int(s.gaps + s.malformed + s.sink_errors)


@dataclass
class RecordedTake:
    """A take being recorded, then waiting for its last samples, then written."""

    t0_ns: int
    started_by: str
    drops_at_start: dict
    fps: float
    mapper: object              # the solver mapper this take is mapped with (its own held state)
    calibration_origin: str = ""
    param_times: list = field(default_factory=list)
    stop: tuple = None          # (t1_ns, reason, wall deadline) once stopped, waiting for its data
    grid_t0: int = None         # the time of frame 1: the first tracker sample after t0
    done: int = 0               # frames mapped so far
    rotations: list = field(default_factory=list)     # mapped batches (n, J, 4)
    translations: list = field(default_factory=list)  # (n, J, 3)
    clearance_min: float = math.inf
    premap_wall: float = 0.0


class TakeRecording:
    """The live session's half that turns a recorded span into an Action (mixed into
    `session.LiveSession`; it uses the session's recorder, mapping, sources and config)."""

    # A take's frames are mapped while it is being recorded, a batch whenever every mapped
    # channel has samples past the next frames (map_batch continues its held state, so the
    # batches add up to one call): at stop only the last frames are left, and the Action is
    # written at once.

    def _mapped_stream(self, _source, channel, kind):
        if kind is Kind.SCALARS:
            return channel in FINGER_CHANNELS
        if kind is Kind.POSE:
            return channel in self.mapping.parts or channel == self.mapping.position_part
        return kind is Kind.ORIENTATION and self.mapping.kind == VEST and channel in self.mapping.parts

    def _tracker_stream(self, source, channel, kind):
        return kind in (Kind.POSE, Kind.ORIENTATION) and self._mapped_stream(source, channel, kind)

    def _premap(self, recording, k_end=None):
        """Map the recording's frames up to k_end (default: as far as every channel has data)."""
        if recording.grid_t0 is None:
            first = self.recorder.first_at_or_after(recording.t0_ns, self._tracker_stream)
            if first is None:
                return
            recording.grid_t0 = first  # a take starts when its data does
        fps, t0 = recording.fps, recording.grid_t0
        if k_end is None:
            bounds = self.recorder.stream_bounds(self._mapped_stream)
            if not bounds:
                return
            frontier = min(last for _first, last in bounds.values())
            if frontier < t0:
                return
            k_end = rec.frame_count(t0, frontier, fps)
            if k_end - recording.done < max(1, int(fps)):
                return  # batches of a second at least: a batch costs ~3 ms however short
        k0 = recording.done
        if k_end <= k0:
            return
        segment = self.recorder.segment(rec.frame_time_ns(t0, fps, k0), rec.frame_time_ns(t0, fps, k_end - 1),
                                        keep=self._mapped_stream)
        frames = rec.resample_frames(segment, t0, fps, k0, k_end)
        rotations, translations, mapped = self.mapping.map_frames(frames, recording.mapper)
        recording.rotations.append(rotations)
        recording.translations.append(translations)
        clearance = np.concatenate([np.ravel(v) for v in mapped.clearance.values()]) if mapped.clearance else []
        clearance = np.asarray(clearance, dtype=float)
        clearance = clearance[np.isfinite(clearance)]
        if clearance.size:
            recording.clearance_min = min(recording.clearance_min, float(clearance.min()))
        recording.done = k_end

    def _write_take(self, recording, t1, reason):
        obj = self.object
        if obj is None:
            raise CaptureError(f"armature '{self.object_name}' is gone")
        if recording.mapper is None:
            raise CaptureError("not calibrated when the take started")
        self._premap(recording)
        if recording.grid_t0 is None or recording.grid_t0 > t1:
            raise rec.RecorderError("no tracker samples were recorded in this take")
        fps, t0 = recording.fps, recording.grid_t0
        last = self.recorder.last_at_or_before(t1, self._tracker_stream)
        n = rec.frame_count(t0, min(t1, last if last is not None else t0), fps)
        self._premap(recording, k_end=n)
        rotations = np.concatenate(recording.rotations)[:n]
        translations = np.concatenate(recording.translations)[:n]
        numbers = np.arange(1, n + 1, dtype=float)
        params = [t for t in recording.param_times if recording.t0_ns <= t <= t1]
        param_frame = None
        if params:
            param_frame = int(np.clip(1 + round((params[-1] - t0) * fps / NS), 1, n))
        end_ns = rec.frame_time_ns(t0, fps, n - 1)
        drops = {s.name: max(0, lost_samples(s) - recording.drops_at_start.get(s.name, 0)) for s in self.sources}
        segment = self.recorder.segment(t0, end_ns, times_only=True)
        stats = rec.segment_statistics(segment, t0, end_ns, drops, self.source_types)
        mapped_channels = {channel for (_src, channel), (kind, _t, _v) in segment.streams.items()
                           if self._tracker_stream(_src, channel, kind)}
        pose_stats = [s for s in stats if s["samples"] and set(s["channels"]) & mapped_channels]
        take_start = self._take_start_ns()
        metadata = {
            "sources": stats,
            "effective_hz": min((s["effective_hz"] for s in pose_stats if s["effective_hz"] > 0), default=0.0),
            "drops": int(sum(drops.values())),
            "max_gap_ms": max((s["max_gap_ms"] for s in pose_stats), default=0.0),
            "calibration": calibration_json(recording.mapper.calibration),
            "calibration_origin": recording.calibration_origin,
            "take_file": str(self.config.take_file or self.raw_take_path or ""),
            "take_range_s": [round((t0 - take_start) / NS, 6), round((end_ns - take_start) / NS, 6)],
            "fps": float(fps),
            "frames": int(n),
            "mapping": self.mapping.kind,
            "stop_reason": reason,
            "started_by": recording.started_by,
            "param_presses": len(params),
            "recorded_utc": utc_now(),
        }
        if math.isfinite(recording.clearance_min):
            metadata["elbow_clearance_min_m"] = round(recording.clearance_min, 5)
        action = self.bridge.write_action(obj, rotations, translations, numbers, name=self._take_name(),
                                          param_frame=param_frame, metadata=metadata)
        cluster_takes.take_recorded(self, action)  # an example of its cluster (SessionConfig.cluster)
        self.takes.append(action.name)
        self._message("INFO", f"recorded '{action.name}': {n} frames at {fps:g} fps"
                              + (f", param frame {param_frame}" if param_frame else "")
                              + (f" ({reason})" if "stopped by" not in reason else ""))
        if self.config.push_undo:
            registry.push_undo_step(f"DemoBlend: record {action.name}")
        return action

    def _take_start_ns(self):
        """Where the take file starts on the recorder's clock: a replay's first sample, else
        the start of the session (when the raw take file was created)."""
        for source in self.sources:
            if isinstance(source, ReplaySource):
                first = self.recorder.first_ns(source.name)
                if first is not None:
                    return first
        return self._started_ns

    def _take_name(self):
        k = len(self.takes) + 1
        while True:
            prefix = self.config.take_prefix
            name = f"{prefix}_{k:02d}" if self.config.take_file else f"{prefix} {k:03d}"
            if bpy.data.actions.get(name) is None:
                return name
            k += 1
