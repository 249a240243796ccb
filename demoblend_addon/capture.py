"""The live session: device sources -> mapping -> the pose on the armature, and takes recorded.

A `LiveSession` owns its sources, the tracker (or vest) mapper built from the armature's
skeleton, bone map and stored calibration, the `Recorder`, and (for live devices) a raw
take file written by a `TakeWriter` sink. `pump()` is one main-thread tick: drain the
newest pose of every channel plus every button event, map, write the pose in bulk, act on
controller buttons (WiiMote A: record start/stop, B: mark the stroke as the param frame,
Home: T-pose calibration; each answered by a rumble pulse), finish takes whose data is in,
and refresh the per-source status line. `calibrate_glove` captures a data glove's open hand
and fist from its newest raw readings; from then on the glove source sends 0..1 curls, and
the calibration is stored with the T-pose one (on the armature and in the performer file).

Nothing here keys live: every device sample goes to the `Recorder` from the reader threads;
while a take records, a pump now and then maps the frames whose samples are all in (one
`map_batch` a second), so at stop only the last frames are mapped and one Action is
written in bulk (`actions.write_pose_action`).

Session state lives in Python objects (`active_session()`), never in the Scene. Sessions
stop cleanly on file load (`load_pre`), on disable (`unregister`) and on quit (`exit_pre`,
or `atexit` on Blender 4.5). `run_take()` is the blocking path of `demoblend.stream`: a take
file through the same pipeline, bounded, for background mode.
"""

from __future__ import annotations

import atexit
import datetime
import json
import logging
import math
import os
import pathlib
import time
from dataclasses import dataclass, field, replace

import numpy as np

import bpy
from bpy.app.handlers import persistent

from ..solver.errors import SolverError
from ..solver.mapping import GLOVE_CHANNELS, TrackerMapper, VestCalibration, VestMapper, VEST_PARTS
from ..solver.calibration import Calibration, TRACKED_PARTS, arms_to_tpose
from . import bone_map as bone_maps
from . import actions
from . import recorder as rec
from . import rig_profiles
from .devices.glove import FingerCalibration
from .devices.replay import ReplaySource
from .devices.sample import FLAG_STALE, FLAG_UNCALIBRATED, FLAG_UNTRACKED, Kind
from .devices.source import SourceState
from .devices.takefile import TAKE_SUFFIX, TakeFormatError, TakeWriter, read_take
from .devices.wiimote import BUTTON_BITS
from .rig import RigBridge

log = logging.getLogger(__package__)

#: the extension's own package (`bl_ext.<repo>.demoblend`), for extension_path_user
ROOT_PACKAGE = __package__.rpartition(".")[0]

_NS = 1_000_000_000
#: T-pose windows (s before, s after) around the moment that asks for a calibration
HOME_WINDOW = (1.0, 0.0)        # the controller's Home press, after holding the T-pose a second
NOW_WINDOW = (0.5, 0.0)         # "calibrate now" from the samples just received
COUNTDOWN_WINDOW = (0.0, 0.5)   # at the end of a countdown: the half second after it
#: how long a finished recording waits for samples still in flight (wall clock)
FINALIZE_TIMEOUT_S = 1.0
#: status refresh period (wall clock)
STATUS_PERIOD_S = 0.25
#: how often a take being recorded maps its newest frames (wall clock)
PREMAP_PERIOD_S = 0.5
#: performer calibration files
PERFORMER_FORMAT = "demoblend-performer"
PERFORMER_VERSION = 1

#: raw readings one glove capture averages (a quarter second of a 60 Hz glove)
GLOVE_CAPTURE_READINGS = 15
#: the two hand poses a glove calibration captures, and the FingerCalibration method of each
GLOVE_POSES = {"OPEN": ("open hand", "capture_open"), "FIST": ("fist", "capture_fist")}

#: the glove channels that carry finger curls -> the hand's side
FINGER_CHANNELS = {channel: side for side, channel in GLOVE_CHANNELS.items()}

# What each controller button does; names as `devices.wiimote.BUTTON_BITS`.
CONTROLLER_ACTIONS = {"a": "record", "b": "param", "home": "calibrate"}


class CaptureError(SolverError):
    """A problem the user can fix (a missing file, a rig without bone map, no calibration)."""


# ---------------------------------------------------------------------------------------
# Paths
# ---------------------------------------------------------------------------------------


def user_directory(kind):
    """A folder under the extension's user directory ('takes', 'performers'), created."""
    return pathlib.Path(bpy.utils.extension_path_user(ROOT_PACKAGE, path=kind, create=True))


def take_directory(settings=None):
    """Where raw takes go: the scene's chosen folder, else the extension's user folder."""
    folder = getattr(settings, "take_directory", "") if settings is not None else ""
    if folder:
        path = pathlib.Path(bpy.path.abspath(folder))
        path.mkdir(parents=True, exist_ok=True)
        return path
    return user_directory("takes")


def _timestamp():
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def _utc_now():
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def unique_path(folder, stem, suffix):
    path = pathlib.Path(folder) / f"{stem}{suffix}"
    k = 2
    while path.exists():
        path = pathlib.Path(folder) / f"{stem}-{k}{suffix}"
        k += 1
    return path


# ---------------------------------------------------------------------------------------
# Takes from disk
# ---------------------------------------------------------------------------------------


def load_take(path):
    """Read and check a take file; CaptureError with the file and byte offset when unusable.

    A take that ends without an end record (a crash or an unplug while it was written) is
    accepted with its samples; one damaged in the middle (CRC mismatch, unreadable
    record) is refused: replaying it would silently lose the rest.
    """
    path = os.fspath(path)
    if not path:
        raise CaptureError("no take file given")
    if not os.path.isfile(path):
        raise CaptureError(f"take file {path} does not exist")
    try:
        take = read_take(path)
    except TakeFormatError as exc:
        raise CaptureError(str(exc)) from None
    except OSError as exc:
        raise CaptureError(f"cannot read take file {path}: {exc.strerror or exc}") from None
    damaged = [w for w in take.warnings if "corrupt" in w or "unreadable" in w or "not a header" in w]
    if damaged:
        raise CaptureError(f"take file is damaged: {damaged[0]}")
    if not take.samples:
        raise CaptureError(f"take file {path} holds no samples")
    return take


# ---------------------------------------------------------------------------------------
# The armature side: bone map, calibration storage, A-pose rigs
# ---------------------------------------------------------------------------------------


def armature_bone_map(obj):
    """The armature's stored bone map (role -> bone), or CaptureError saying what is missing."""
    if obj is None or obj.type != "ARMATURE":
        raise CaptureError(f"'{getattr(obj, 'name', obj)}' is not an armature")
    if not bone_maps.has_bone_map(obj):
        raise CaptureError(f"armature '{obj.name}' has no bone map: detect it in the DemoBlend Rig panel "
                           "(Detect Bone Map) first")
    mapping = bone_maps.read(obj)
    missing = [role for role in ("root", "spine", "head", "upper_arm.L", "forearm.L", "hand.L",
                                 "upper_arm.R", "forearm.R", "hand.R") if not mapping.get(role)]
    if missing:
        raise CaptureError(f"the bone map of '{obj.name}' has no bone for {', '.join(missing)}: "
                           "assign them in the DemoBlend Rig panel")
    return mapping


#: rest poses whose arms are not level: such a rig is calibrated against its arms lifted
LIFTED_REST_POSES = (rig_profiles.A_POSE, rig_profiles.OTHER_POSE)


def rig_tpose(skeleton, bone_map, rest_pose_kind):
    """The rig's T-pose as local rotations (J, 4) when its rest pose is not one, else None
    (a T-posed or unmeasured rig is calibrated against its rest pose as it is)."""
    return arms_to_tpose(skeleton, bone_map) if rest_pose_kind in LIFTED_REST_POSES else None


def stored_calibration(obj):
    """(kind, dict) of the calibration stored on the armature, or (None, None)."""
    store = obj.data.demoblend_calibration
    if not store.data:
        return None, None
    try:
        data = json.loads(store.data)
    except ValueError as exc:
        raise CaptureError(f"the calibration stored on '{obj.name}' is not valid JSON ({exc}): calibrate again") from None
    return ("vest" if data.get("kind") == "vest" else "trackers"), data


def store_calibration(obj, calibration, *, origin="", performer="", filepath="", tpose=None):
    """Save a calibration on the armature (Armature.demoblend_calibration)."""
    store = obj.data.demoblend_calibration
    store.data = json.dumps(calibration.to_dict(), sort_keys=True)
    store.kind = "VEST" if isinstance(calibration, VestCalibration) else "TRACKERS"
    store.origin = origin
    store.performer = performer
    store.filepath = filepath
    store.created = _utc_now()
    store.tpose = json.dumps(_tpose_json(tpose)) if tpose else ""


def _tpose_json(tpose):
    out = {}
    for part, value in tpose.items():
        if isinstance(value, tuple) and len(value) == 2:
            out[part] = {"position": [float(c) for c in np.ravel(value[0])],
                         "rotation": [float(c) for c in np.ravel(value[1])]}
        else:
            out[part] = {"rotation": [float(c) for c in np.ravel(value)]}
    return out


def _tpose_from_json(data):
    out = {}
    for part, value in (data or {}).items():
        rotation = np.asarray(value["rotation"], dtype=float)
        position = np.asarray(value.get("position", (0.0, 0.0, 0.0)), dtype=float)
        out[part] = (position, rotation)
    return out


def stored_glove_calibration(obj):
    """{glove channel: {'open': [...], 'fist': [...]}} stored on the armature ({} when none)."""
    text = obj.data.demoblend_calibration.glove
    if not text:
        return {}
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise CaptureError(f"the glove calibration stored on '{obj.name}' is not valid JSON ({exc}): "
                           "capture the open hand and the fist again") from None
    return data if isinstance(data, dict) else {}


def stored_gloves_or_empty(obj):
    """The armature's glove calibration ({} when none or damaged): a damaged one is left out
    (and logged) rather than costing a T-pose calibration or a take being processed."""
    try:
        return stored_glove_calibration(obj) if obj is not None else {}
    except CaptureError as exc:
        log.warning("%s", exc)
        return {}


def store_glove_calibration(obj, gloves):
    """Save the gloves' open-hand / fist readings on the armature, beside its T-pose calibration."""
    obj.data.demoblend_calibration.glove = json.dumps(gloves, sort_keys=True) if gloves else ""


def normalise_take_gloves(take, gloves):
    """`take` with its raw (uncalibrated) glove readings turned into curls through `gloves`
    ({channel: open/fist dict}), so a take recorded before the glove was calibrated re-solves
    with its fingers; the take itself when nothing changes."""
    calibrations = {channel: FingerCalibration.from_dict(values) for channel, values in gloves.items()
                    if channel in FINGER_CHANNELS}
    calibrations = {channel: c for channel, c in calibrations.items() if c.complete}
    if not calibrations:
        return take
    samples, changed = [], 0
    for sample in take.samples:
        calibration = calibrations.get(sample.channel)
        if calibration is not None and sample.kind is Kind.SCALARS and sample.flags & FLAG_UNCALIBRATED:
            sample = replace(sample, data=tuple(calibration.normalise(sample.data)),
                             flags=sample.flags & ~FLAG_UNCALIBRATED)
            changed += 1
        samples.append(sample)
    return replace(take, samples=samples) if changed else take


def write_performer_file(path, calibration, tpose, *, performer="", rig="", origin="", glove=None):
    """A performer calibration file: the calibration, the raw T-pose it came from and the
    gloves' open-hand / fist readings (JSON).

    The raw T-pose lets the same performer be calibrated onto another rig later.
    """
    payload = {
        "format": PERFORMER_FORMAT, "version": PERFORMER_VERSION, "created_utc": _utc_now(),
        "performer": performer, "rig": rig, "origin": origin,
        "kind": "vest" if isinstance(calibration, VestCalibration) else "trackers",
        "calibration": calibration.to_dict(), "tpose": _tpose_json(tpose or {}), "glove": dict(glove or {}),
    }
    return _write_json_atomically(path, payload)


def update_performer_glove(path, glove):
    """Put the gloves' calibration into an existing performer file; False when there is none
    yet (the next T-pose calibration writes it with the gloves)."""
    if path is None or not os.path.isfile(path):
        return False
    payload = read_performer_file(path)
    payload["glove"] = dict(glove)
    _write_json_atomically(path, payload)
    return True


def _write_json_atomically(path, payload):
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)  # never a half-written calibration
    return path


def read_performer_file(path):
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CaptureError(f"calibration file {path} does not exist")
    try:
        with open(path, encoding="utf-8") as f:
            payload = json.load(f)
    except ValueError as exc:
        raise CaptureError(f"calibration file {path} is not valid JSON: {exc}") from None
    except OSError as exc:
        raise CaptureError(f"cannot read calibration file {path}: {exc.strerror or exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != PERFORMER_FORMAT:
        raise CaptureError(f"{path} is not a DemoBlend performer calibration file")
    if int(payload.get("version", 0)) > PERFORMER_VERSION:
        raise CaptureError(f"{path} is calibration file version {payload.get('version')}; update DemoBlend")
    return payload


# ---------------------------------------------------------------------------------------
# Mapping: one adapter over the solver's tracker and vest mappers
# ---------------------------------------------------------------------------------------


class Mapping:
    """The solver mapper of one rig, tracker or vest flavour, with the calibration in use.

    `kind` is 'trackers' (spine/head/hands poses, the paper's set) or 'vest' (segment
    orientations, optionally a head or spine position tracker).
    """

    def __init__(self, skeleton, bone_map, kind="trackers", calibration=None, rest_pose_kind="UNKNOWN",
                 position_part=None, tracker_point_offsets=None):
        self.skeleton = skeleton
        self.bone_map = bone_map
        self.kind = kind
        self.position_part = position_part
        # the marker set-up sheet: from each tracker to the body point it stands for
        self.tracker_point_offsets = dict(tracker_point_offsets or {})
        self.rig_tpose = rig_tpose(skeleton, bone_map, rest_pose_kind)
        self.live = self._new(calibration)

    def _new(self, calibration=None):
        if self.kind == "vest":
            mapper = VestMapper(self.skeleton, self.bone_map, position_part=self.position_part,
                                rig_tpose=self.rig_tpose)
        else:
            mapper = TrackerMapper(self.skeleton, self.bone_map, rig_tpose=self.rig_tpose,
                                   tracker_point_offsets=self.tracker_point_offsets)
        if calibration is not None:
            mapper.calibration = calibration
        return mapper

    @property
    def calibration(self):
        return self.live.calibration

    @calibration.setter
    def calibration(self, value):
        self.live.calibration = value
        self.live.reset()

    @property
    def parts(self):
        return VEST_PARTS if self.kind == "vest" else TRACKED_PARTS

    def calibrate(self, tpose):
        """A new calibration from {part: (position, rotation)} (bursts or means)."""
        if self.kind == "vest":
            orientations = {p: q for p, (_pos, q) in tpose.items() if p in VEST_PARTS}
            position = tpose[self.position_part][0] if self.position_part in tpose else None
            calibration = self.live.calibrate(orientations, position)
        else:
            missing = [p for p in TRACKED_PARTS if p not in tpose]
            if missing:
                raise CaptureError(f"the T-pose has no samples of the {', '.join(missing)} tracker"
                                   f"{'s' if len(missing) > 1 else ''}: are they streaming?")
            calibration = self.live.calibrate({p: tpose[p] for p in TRACKED_PARTS})
        return calibration

    def map_live(self, poses, orientations, fingers):
        """One frame from the newest samples; None until there is enough to place the root."""
        if self.kind == "vest":
            if not orientations:  # the vest mapper is driven by orientations; a position alone waits
                return None
            position = poses.get(self.position_part, (None,))[0] if self.position_part else None
            return self.live.map(orientations, position, fingers or None)
        return self.live.map(poses, fingers or None)

    def batch_mapper(self):
        """A mapper of its own for one take (fresh held state: a take maps the same every time)."""
        return self._new(self.calibration)

    def map_frames(self, frames, mapper=None):
        """(rotations (N, J, 4), translations (N, J, 3), pose) of frames on the grid; with
        `mapper` (from `batch_mapper`), continuing that take's held state."""
        mapper = mapper or self.batch_mapper()
        if self.kind == "vest":
            orientations = {p: q for p, q in frames.orientations.items() if p in VEST_PARTS}
            position = frames.poses[self.position_part][0] if self.position_part in frames.poses else None
            out = mapper.map_batch(orientations, position, frames.scalars or None)
        else:
            trackers = {p: v for p, v in frames.poses.items() if p in TRACKED_PARTS}
            if "spine" not in trackers:
                raise CaptureError("the recording has no 'spine' tracker samples: the root cannot be placed")
            out = mapper.map_batch(trackers, frames.scalars or None)
        return out.rotations, out.translations, out


def calibration_from_dict(kind, data):
    return VestCalibration.from_dict(data) if kind == "vest" else Calibration.from_dict(data)


def detect_kind(channels):
    """'vest' when the sources send segment orientations (upper arms, forearms), else 'trackers'."""
    orientation_parts = {ch for ch, kind in channels if kind is Kind.ORIENTATION}
    return "vest" if {"upper_arm.L", "upper_arm.R"} & orientation_parts else "trackers"


# ---------------------------------------------------------------------------------------
# The session
# ---------------------------------------------------------------------------------------


@dataclass
class SourceStatus:
    """One line of the Devices panel."""

    name: str
    type: str
    state: str
    reason: str
    rate_hz: float = 0.0
    drops: int = 0
    received: int = 0


@dataclass
class _Recording:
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


@dataclass
class _Calibrating:
    t_ns: int
    window: tuple
    origin: str
    deadline: float


def _ended(source):
    """The source stopped delivering (unplugged, failed, or a replay ran out) and is drained."""
    return source.state in (SourceState.DISCONNECTED, SourceState.ERROR) and source.pending_count() == 0


def _drops(source):
    s = source.stats
    return int(s.gaps + s.malformed + s.sink_errors)


def _is_controller(source_name, types):
    kind = types.get(source_name, "")
    return "wiimote" in kind or "wiimote" in source_name.lower()


class LiveSession:
    """Sources -> mapping -> armature pose, controller buttons and the recorder (see module doc).

    obj: the armature object (kept by name: undo and file loads replace ID pointers).
    sources: device sources (not started). calibration: a Calibration / VestCalibration, or
    None to stream uncalibrated until the first calibration (no pose is written before).
    raw_take_path: where a TakeWriter keeps every sample (None: no raw file, e.g. when
    the sources replay a take file that already is the raw take).
    """

    def __init__(self, obj, sources, *, calibration=None, kind=None, raw_take_path=None, take_prefix="Take",
                 hide_meshes=False, controller=True, calibrate_on_home=True, performer="", performer_path=None,
                 take_file=None, push_undo=True, source_types=None, position_part=None, tracker_point_offsets=None):
        self.object_name = obj.name
        self.bone_map = armature_bone_map(obj)
        self.bridge = RigBridge(obj)
        self.sources = list(sources)
        self.source_types = {s.name: s.source_type for s in self.sources}
        self.source_types.update(source_types or {})
        self.kind = kind or "trackers"
        self.rest_pose_kind = obj.data.demoblend_bone_map.rest_pose
        self.messages = []         # (level, text) for the operator to report
        self.mapping = Mapping(self.bridge.skeleton, self.bone_map, self.kind, None, self.rest_pose_kind,
                               position_part, tracker_point_offsets)
        if calibration is not None:
            try:
                self.mapping.calibration = calibration
            except SolverError as exc:
                # a calibration for other bones (renamed since): stream, and ask for a new T-pose
                self.messages.append(("WARNING", f"the stored calibration does not fit: {exc}"))
                calibration = None
        self.timebase = rec.Timebase()
        for source in self.sources:
            if isinstance(source, ReplaySource) and source.speed not in (None, 1.0):
                # a sped-up replay compresses its host stamps but not the device clocks it
                # replays: keep everything on the (replayed) host timeline
                self.timebase.use_host_clock(source.name)
        self.recorder = rec.Recorder(self.timebase)
        self.raw_take_path = None if raw_take_path is None else pathlib.Path(raw_take_path)
        self.take_file = take_file
        self.writer = None
        self.take_prefix = take_prefix
        self.hide_meshes = hide_meshes
        self.controller = controller
        self.calibrate_on_home = calibrate_on_home
        self.performer = performer
        self.performer_path = performer_path
        self.push_undo = push_undo
        self.calibration_origin = "stored on the armature" if calibration is not None else ""
        self.recording = None
        self.calibrating = None
        self.takes = []            # names of the Actions written
        self.status = []
        self.status_serial = 0     # counts status refreshes (the UI redraws its sidebar on a change)
        self.running = False
        self.stop_reason = ""
        self.poses_written = 0
        self.map_errors = 0
        self._latest_pose = {}
        self._latest_orientation = {}
        self._latest_fingers = {}
        self._hidden = {}
        self._status_wall = 0.0
        self._status_received = {}
        self._rig_check_wall = 0.0
        self._last_error = ""
        self._sinks = {}
        self._started_ns = 0
        self._closing = []         # stopped takes waiting for their last samples
        self._warned = set()
        self._presses = []         # (action, t_ns, device, source) of controller presses, in order
        try:
            self.apply_glove_calibration(stored_glove_calibration(obj))
        except CaptureError as exc:  # the gloves stream raw until captured again
            self.messages.append(("WARNING", str(exc)))

    # -- life cycle -----------------------------------------------------------------------

    @property
    def object(self):
        return bpy.data.objects.get(self.object_name)

    def start(self):
        if self.raw_take_path is not None:
            self.writer = TakeWriter(self.raw_take_path, self.sources,
                                     metadata={"armature": self.object_name, "performer": self.performer,
                                               "app": "DemoBlend"})
        self._started_ns = time.monotonic_ns()
        try:
            for source in self.sources:
                sink = self._sinks[source.name] = self.recorder.sink_for(source.name)
                source.add_sink(sink)
                if self.writer is not None:
                    source.add_sink(self.writer)
                source.open()
                source.start()
        except Exception:
            # the source that failed may have opened its port or socket before failing:
            # close them all (closing is idempotent), the first error is the one reported
            self._release_sources()
            raise
        self.running = True
        if self.hide_meshes:
            self._hide_deforming_meshes()
        _register_session(self)
        log.info("stream started on '%s' with %s", self.object_name, ", ".join(s.name for s in self.sources))

    def stop(self, reason="stopped", write=True):
        """Stop the sources, finish a recording in progress (its Action when `write`), clean up.

        Whatever fails on the way (a device that will not close, a take that cannot be
        written), every source, the raw take file and the hidden meshes are still released.
        """
        if not self.running:
            return
        self.running = False
        self.stop_reason = reason
        try:
            if self.recording is not None:
                self._close_recording(self.now_ns(), reason)
            if write and self._closing:
                # what the devices sent up to now is still on its way: let it arrive (bounded)
                deadline = time.monotonic() + FINALIZE_TIMEOUT_S
                while not self._data_is_in(max(r.stop[0] for r in self._closing)) and time.monotonic() < deadline:
                    time.sleep(0.005)
            self._close_sources()  # joins the reader threads: every sample is in the recorder now
            if self._closing and not write:
                where = f" in the raw take {self.raw_take_path}" if self.raw_take_path else ""
                self._message("WARNING", f"recording not written ({reason}); every sample is kept{where}")
                self._closing.clear()
            self._finalize_ready(force=True)
            self._refresh_status(time.monotonic())
        finally:
            self._release_sources()
            self._restore_meshes()
            _unregister_session(self)
        log.info("stream on '%s' stopped: %s", self.object_name, reason)

    def _release_sources(self):
        """Close every source, detach the recorder's and the raw take's sinks, close the take."""
        self._close_sources()
        for source in self.sources:
            source.remove_sink(self._sinks.get(source.name))
            if self.writer is not None:
                source.remove_sink(self.writer)
        if self.writer is not None:
            self.writer.close()

    def _close_sources(self):
        for source in self.sources:
            try:
                source.close()
            except Exception:  # noqa: BLE001 - one bad device must not keep the others open
                log.exception("cannot close source %s", source.name)

    @property
    def finished(self):
        """Every source has ended (a replayed take ran out) and nothing waits to be written."""
        ended = all(_ended(s) for s in self.sources)
        return ended and self.idle and self.calibrating is None and not self._presses

    @property
    def all_ended(self):
        """Every source is done for good (DISCONNECTED: a replay ran out), not just lost for now."""
        return self.finished and all(s.state is SourceState.DISCONNECTED for s in self.sources)

    @property
    def idle(self):
        """No take is being recorded or waits to be written."""
        return self.recording is None and not self._closing

    @property
    def is_recording(self):
        return self.recording is not None

    # -- one tick -------------------------------------------------------------------------

    def pump(self):
        """One main-thread tick; returns True when a pose was written."""
        obj = self.object
        if obj is None:
            self.stop(f"armature '{self.object_name}' was removed")
            self._message("ERROR", f"stream stopped: armature '{self.object_name}' was removed")
            return False
        for source in self.sources:
            for sample in source.drain(newest_only=True):
                kind = sample.kind
                if kind is Kind.BUTTONS:
                    self._on_buttons(source, sample)
                elif sample.flags & (FLAG_UNTRACKED | FLAG_STALE):
                    continue
                elif kind is Kind.POSE:
                    self._latest_pose[sample.channel] = (sample.data[:3], sample.data[3:7])
                elif kind is Kind.ORIENTATION:
                    self._latest_orientation[sample.channel] = sample.data[:4]
                elif kind is Kind.SCALARS and sample.channel in FINGER_CHANNELS:  # not a 5DT's '.tilt'
                    if sample.flags & FLAG_UNCALIBRATED:
                        self._warn_once("glove", f"{sample.source}: the glove sends raw readings (not "
                                                 "calibrated): the fingers stay as they are until its open "
                                                 "hand and fist are captured (Calibrate panel)")
                    else:
                        self._latest_fingers[sample.channel] = sample.data
                    side = FINGER_CHANNELS[sample.channel]
                    if side not in self.mapping.live.fingers:
                        self._warn_once(f"fingers.{side}", f"the bone map of '{self.object_name}' has no finger "
                                                           f"bones of the {'left' if side == 'L' else 'right'} "
                                                           f"hand: {sample.channel} moves nothing (assign them "
                                                           "in the DemoBlend Rig panel)")
        if self.calibrating is not None:
            self._try_calibrate()
        if self._presses:
            self._run_presses()
        if self.recording is not None:
            self._watch_recording()
        if self.recording is not None and time.monotonic() - self.recording.premap_wall > PREMAP_PERIOD_S:
            self.recording.premap_wall = time.monotonic()
            try:
                self._premap(self.recording)
            except SolverError as exc:
                self._warn_once("premap", f"mapping the take failed: {exc}")
        if self._closing:
            self._finalize_ready()
        wrote = self._write_live_pose(obj)
        now = time.monotonic()
        if now - self._status_wall >= STATUS_PERIOD_S:
            self._refresh_status(now)
        return wrote

    def _write_live_pose(self, obj):
        if self.mapping.calibration is None or not (self._latest_pose or self._latest_orientation):
            return False
        now = time.monotonic()
        if now - self._rig_check_wall > 1.0:
            self._rig_check_wall = now
            if not self.bridge.matches(obj):
                self.stop("the armature's bones changed")
                self._message("ERROR", f"stream stopped: the bones of '{self.object_name}' changed")
                return False
        try:
            poses = {p: v for p, v in self._latest_pose.items() if p in TRACKED_PARTS or p == self.mapping.position_part}
            pose = self.mapping.map_live(poses, self._latest_orientation, self._latest_fingers)
        except SolverError as exc:
            self.map_errors += 1
            if str(exc) != self._last_error:
                self._last_error = str(exc)
                log.warning("live mapping: %s", exc)
            return False
        if pose is None:
            return False
        self._latest_pose.clear()
        self._latest_orientation.clear()
        self._latest_fingers.clear()
        self.bridge.write_pose(obj, pose.rotations, pose.translations)
        self.poses_written += 1
        return True

    # -- controller -----------------------------------------------------------------------

    def _on_buttons(self, source, sample):
        if not self.controller or not _is_controller(sample.source, self.source_types):
            return
        pressed = int(sample.data[1]) if len(sample.data) > 1 else 0
        if not pressed:
            return
        t_ns = self.recorder.time_of(sample, source.name)
        for name, bit in BUTTON_BITS.items():
            if pressed & bit and name in CONTROLLER_ACTIONS:
                self._presses.append((CONTROLLER_ACTIONS[name], t_ns, sample.source, source))

    def _run_presses(self):
        """Act on the controller's presses in order; a calibration still waiting for its
        T-pose samples holds back the presses after it (a take must not start uncalibrated)."""
        while self._presses:
            if self.calibrating is not None and self._try_calibrate() is None:
                return
            action, t_ns, device, source = self._presses.pop(0)
            done = False
            if action == "record":
                done = self.toggle_recording(t_ns, by=f"{device} A")
            elif action == "param":
                done = self.mark_param(t_ns)
            elif action == "calibrate" and self.calibrate_on_home:
                done = self.request_calibration(t_ns, HOME_WINDOW, origin=f"{device} Home")
            if done and hasattr(source, "pulse"):
                source.pulse()  # the performer feels that the press was taken

    # -- recording ------------------------------------------------------------------------

    def now_ns(self):
        """'Now' on the recorder's clock: the newer of the host clock and the newest sample."""
        newest = self.recorder.newest_ns()
        now = time.monotonic_ns()
        return now if newest is None else max(now, newest)

    def toggle_recording(self, t_ns=None, by="user"):
        if self.recording is not None:
            return self.stop_recording(t_ns, reason=f"stopped by {by}")
        return self.start_recording(t_ns, by=by)

    def start_recording(self, t_ns=None, by="user"):
        if self.recording is not None:
            self._message("WARNING", "already recording")
            return False
        if self.mapping.calibration is None:
            self._message("ERROR", "not calibrated: stand in a T-pose and calibrate (Home or Calibrate) first")
            return False
        t_ns = time.monotonic_ns() if t_ns is None else t_ns
        self.recorder.open(t_ns)
        scene = bpy.context.scene
        self.recording = _Recording(t_ns, by, {s.name: _drops(s) for s in self.sources},
                                    scene.render.fps / scene.render.fps_base, self.mapping.batch_mapper(),
                                    self.calibration_origin)
        self._message("INFO", f"recording ({by})")
        return True

    def stop_recording(self, t_ns=None, reason="stopped"):
        """Close the take at `t_ns` (default: now); its Action is written once its data is in."""
        if self.recording is None:
            return False
        self._close_recording(self.now_ns() if t_ns is None else t_ns, reason)
        self._finalize_ready()
        return True

    def _close_recording(self, t_ns, reason):
        recording, self.recording = self.recording, None
        recording.stop = (max(t_ns, recording.t0_ns), reason, time.monotonic() + FINALIZE_TIMEOUT_S)
        self._closing.append(recording)

    def mark_param(self, t_ns=None):
        if self.recording is None:
            self._message("WARNING", "not recording: the stroke (B) marks a frame of a take being recorded")
            return False
        self.recording.param_times.append(self.now_ns() if t_ns is None else t_ns)
        return True

    def _watch_recording(self):
        """An unplugged or ended source closes the take with what was recorded."""
        recording = self.recording
        for source in self.sources:
            newest = self.recorder.newest_ns(source.name)
            if newest is not None and newest >= recording.t0_ns and _ended(source):
                reason = f"{source.name}: {source.state.value} ({source.state_reason})"
                self._close_recording(newest, reason)
                if not (isinstance(source, ReplaySource) and source.finished):
                    self._message("WARNING", f"recording stopped, {reason}: everything recorded so far is kept")
                return

    def _data_is_in(self, t_ns):
        """Every sample up to `t_ns` has reached the recorder, as far as can be known."""
        for source in self.sources:
            # a source counts a batch as received before its sinks see it: wait for them
            if self.recorder.sunk(source.name) < source.stats.received:
                return False
            if source.state is not SourceState.STREAMING:  # nothing more on its way
                continue
            newest = self.recorder.newest_ns(source.name)
            if newest is None or newest < t_ns:
                return False
        return True

    def _finalize_ready(self, force=False):
        """Write every closed take whose samples are all in (or waited long enough), in order."""
        written = []
        while self._closing:
            recording = self._closing[0]
            t1, reason, deadline = recording.stop
            if not force and not self._data_is_in(t1) and time.monotonic() < deadline:
                break  # samples up to t1 are still in flight
            self._closing.pop(0)
            try:
                written.append(self._write_take(recording, t1, reason))
            except (SolverError, rec.RecorderError) as exc:
                self._message("ERROR", f"take not written: {exc}")
        pinned = [r.t0_ns for r in self._closing] + ([self.recording.t0_ns] if self.recording else [])
        self.recorder.repin(min(pinned) if pinned else None)
        return written

    # A take's frames are mapped while it is being recorded, a batch whenever every mapped
    # channel has samples past the next frames (map_batch continues its held state, so the
    # batches add up to one call): at stop only the last frames are left, and the Action is
    # written at once.

    def _mapped_stream(self, _source, channel, kind):
        if kind is Kind.SCALARS:
            return channel in FINGER_CHANNELS
        if kind is Kind.POSE:
            return channel in self.mapping.parts or channel == self.mapping.position_part
        return kind is Kind.ORIENTATION and self.mapping.kind == "vest" and channel in self.mapping.parts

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
            param_frame = int(np.clip(1 + round((params[-1] - t0) * fps / _NS), 1, n))
        end_ns = rec.frame_time_ns(t0, fps, n - 1)
        drops = {s.name: max(0, _drops(s) - recording.drops_at_start.get(s.name, 0)) for s in self.sources}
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
            "calibration": json.dumps(recording.mapper.calibration.to_dict(), sort_keys=True),
            "calibration_origin": recording.calibration_origin,
            "take_file": str(self.take_file or self.raw_take_path or ""),
            "take_range_s": [round((t0 - take_start) / _NS, 6), round((end_ns - take_start) / _NS, 6)],
            "fps": float(fps),
            "frames": int(n),
            "mapping": self.mapping.kind,
            "stop_reason": reason,
            "started_by": recording.started_by,
            "param_presses": len(params),
            "recorded_utc": _utc_now(),
        }
        if math.isfinite(recording.clearance_min):
            metadata["elbow_clearance_min_m"] = round(recording.clearance_min, 5)
        driven = self._driven_bones(rotations)
        action = actions.write_pose_action(obj, self.bridge, rotations, translations, numbers,
                                           name=self._take_name(), root_bone=self.bone_map.get("root"),
                                           driven_bones=driven, param_frame=param_frame, metadata=metadata)
        self.takes.append(action.name)
        self._message("INFO", f"recorded '{action.name}': {n} frames at {fps:g} fps"
                              + (f", param frame {param_frame}" if param_frame else "")
                              + (f" ({reason})" if "stopped by" not in reason else ""))
        if self.push_undo:
            push_undo_step(f"DemoBlend: record {action.name}")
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

    def _driven_bones(self, rotations):
        """The bones a take keys: every mapped role's bone, and any other bone that moved."""
        names = self.bridge.skeleton.names
        roles = set()
        for value in self.bone_map.values():
            roles.update([value] if isinstance(value, str) else value)
        moved = np.any(np.abs(rotations - rotations[:1]) > 1e-6, axis=(0, 2))
        return [n for n, m in zip(names, moved) if n in roles or m]

    def _take_name(self):
        k = len(self.takes) + 1
        while True:
            name = f"{self.take_prefix}_{k:02d}" if self.take_file else f"{self.take_prefix} {k:03d}"
            if bpy.data.actions.get(name) is None:
                return name
            k += 1

    # -- calibration ----------------------------------------------------------------------

    def request_calibration(self, t_ns=None, window=NOW_WINDOW, origin="user"):
        """Calibrate from the T-pose held around `t_ns` (window = s before, s after)."""
        t_ns = self.now_ns() if t_ns is None else t_ns
        self.calibrating = _Calibrating(t_ns, window, origin, time.monotonic() + FINALIZE_TIMEOUT_S + window[1])
        return self._try_calibrate() is not False

    def _try_calibrate(self):
        job = self.calibrating
        t_end = job.t_ns + int(job.window[1] * _NS)
        if not self._data_is_in(t_end) and time.monotonic() < job.deadline:
            return None
        self.calibrating = None
        tpose = self.recorder.tpose(job.t_ns - int(job.window[0] * _NS), t_end,
                                    prefer_orientation=self.mapping.kind == "vest")
        try:
            calibration = self.set_calibration_from_tpose(tpose, origin=job.origin)
        except SolverError as exc:
            self._message("ERROR", f"calibration failed: {exc}")
            return False
        return calibration

    def set_calibration_from_tpose(self, tpose, origin=""):
        calibration = self.mapping.calibrate(tpose)
        self.calibration_origin = origin
        obj = self.object
        path = ""
        if self.performer_path is not None:
            path = str(write_performer_file(self.performer_path, calibration, tpose, performer=self.performer,
                                            rig=self.object_name, origin=origin,
                                            glove=stored_gloves_or_empty(obj)))
        if obj is not None:
            store_calibration(obj, calibration, origin=origin, performer=self.performer, filepath=path, tpose=tpose)
        self._message("INFO", f"calibrated '{self.object_name}' ({origin})"
                              + (f"; performer file {path}" if path else ""))
        return calibration

    # -- glove calibration ----------------------------------------------------------------

    def glove_inputs(self):
        """[(source, channel)] of the gloves this session can calibrate: the sources that
        normalise their readings through a FingerCalibration and keep the raw ones."""
        out = []
        for source in self.sources:
            parser = getattr(source, "parser", None)
            if isinstance(getattr(parser, "calibration", None), FingerCalibration) and hasattr(parser, "recent_raw"):
                out.append((source, parser.channel))
        return out

    def apply_glove_calibration(self, gloves):
        """Give each glove source its stored open-hand / fist readings ({channel: dict})."""
        for source, channel in self.glove_inputs():
            if channel in gloves:
                # one attribute swap: the reader thread normalises with the old or the new map
                source.parser.calibration = FingerCalibration.from_dict(gloves[channel])

    def calibrate_glove(self, pose):
        """Capture the open hand ('OPEN') or the fist ('FIST') from every glove's newest raw
        readings; store them on the armature and in the performer file. -> {channel: complete}"""
        if pose not in GLOVE_POSES:
            raise CaptureError(f"glove pose must be one of {', '.join(GLOVE_POSES)}, not {pose!r}")
        what, method = GLOVE_POSES[pose]
        inputs = self.glove_inputs()
        if not inputs:
            raise CaptureError("no data glove to calibrate in this stream: enable the 5DT or CSV glove in the "
                               "DemoBlend Devices panel")
        obj = self.object
        if obj is None:
            raise CaptureError(f"armature '{self.object_name}' is gone")
        captures = []
        for source, channel in inputs:
            readings = source.parser.recent_raw(GLOVE_CAPTURE_READINGS)
            if source.state not in (SourceState.STREAMING, SourceState.STALE) or not readings:
                raise CaptureError(f"{source.name} ({channel}) sends no readings ({source.state.value}): "
                                   "is the glove connected?")
            captures.append((source, channel, readings))
        gloves = stored_gloves_or_empty(obj)  # a damaged stored one is replaced by this capture
        done = {}
        for source, channel, readings in captures:  # every glove checked first: all or nothing
            calibration = source.parser.calibration
            getattr(calibration, method)(readings)
            gloves[channel] = calibration.to_dict()
            done[channel] = calibration.complete
        store_glove_calibration(obj, gloves)
        try:
            in_file = update_performer_glove(self.performer_path, gloves)
        except CaptureError as exc:  # the armature has it: the next T-pose calibration rewrites the file
            in_file = False
            self._message("WARNING", f"performer file not updated: {exc}")
        for channel, complete in done.items():
            step = "the fingers follow the glove" if complete else \
                f"now capture the {'fist' if pose == 'OPEN' else 'open hand'}"
            self._message("INFO", f"{channel}: {what} captured; {step}"
                                  + (f" (saved in {self.performer_path})" if in_file else ""))
        return done

    # -- status, meshes, messages ---------------------------------------------------------

    def _refresh_status(self, now):
        dt = now - self._status_wall if self._status_wall else 0.0
        self._status_wall = now
        lines = []
        for source in self.sources:
            received = source.stats.received
            before = self._status_received.get(source.name)
            rate = (received - before) / dt if before is not None and dt > 0 else 0.0
            self._status_received[source.name] = received
            lines.append(SourceStatus(source.name, source.source_type, source.state.value, source.state_reason,
                                      rate, _drops(source), received))
        self.status = lines
        self.status_serial += 1

    def _deforming_meshes(self, obj):
        out = []
        for other in bpy.data.objects:
            if other.type != "MESH":
                continue
            deformed = other.parent == obj and other.parent_type == "ARMATURE"
            deformed = deformed or any(m.type == "ARMATURE" and m.object == obj for m in other.modifiers)
            if deformed:
                out.append(other)
        return out

    def _hide_deforming_meshes(self):
        obj = self.object
        for mesh in self._deforming_meshes(obj) if obj is not None else ():
            self._hidden[mesh.name] = mesh.hide_viewport
            mesh.hide_viewport = True  # not evaluated at all while hidden: the pose updates stay cheap

    def _restore_meshes(self):
        for name, was_hidden in self._hidden.items():
            mesh = bpy.data.objects.get(name)
            if mesh is not None:
                mesh.hide_viewport = was_hidden
        self._hidden.clear()

    def _message(self, level, text):
        (log.warning if level in ("WARNING", "ERROR") else log.info)("%s", text)
        self.messages.append((level, text))

    def _warn_once(self, key, text):
        if key not in self._warned:
            self._warned.add(key)
            self._message("WARNING", text)

    def pop_messages(self):
        messages, self.messages = self.messages, []
        return messages


# ---------------------------------------------------------------------------------------
# Building sessions
# ---------------------------------------------------------------------------------------


def _parse_mapping(text, key_type=str):
    """"a=b, c=d" -> {a: b, c: d} (an empty text: None, the source's default)."""
    out = {}
    for item in (text or "").replace(";", ",").split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise CaptureError(f"mapping entry {item!r} must read name=body_part")
        try:
            out[key_type(key.strip())] = value.strip()
        except ValueError:
            raise CaptureError(f"mapping entry {item!r}: {key.strip()!r} is not a number") from None
    return out or None


def sources_from_settings(settings):
    """Device sources configured in the scene's DemoBlend capture settings (not started)."""
    from .devices import serial_sources, vmc, vrpn, wiimote

    sources = []
    if settings.use_replay:
        speed = settings.replay_speed if settings.replay_speed > 0 else None
        sources.append(ReplaySource(load_take(bpy.path.abspath(settings.replay_path)), speed=speed,
                                    loop=settings.replay_loop))
    if settings.use_vmc:
        sources.append(vmc.VMCSource(address=settings.vmc_address or vmc.DEFAULT_ADDRESS, port=settings.vmc_port,
                                     mapping=_parse_mapping(settings.vmc_mapping)))
    if settings.use_vrpn:
        try:
            sources.append(vrpn.VRPNSource(settings.vrpn_device, sensor_map=_parse_mapping(settings.vrpn_sensor_map, int)))
        except ValueError as exc:
            raise CaptureError(str(exc)) from None
    if settings.use_vest:
        sources.append(serial_sources.VestSource(port=settings.vest_port))
    if settings.use_glove:
        if settings.glove_protocol == "5DT":
            sources.append(serial_sources.FiveDtGloveSource(port=settings.glove_port, hand=settings.glove_hand))
        else:
            sources.append(serial_sources.CsvGloveSource(port=settings.glove_port,
                                                         channel=f"glove.{settings.glove_hand}"))
    if settings.use_imu:
        sources.append(serial_sources.Bno08xRvcSource(port=settings.imu_port, channel=settings.imu_channel))
    if settings.use_wiimote:
        sources.append(wiimote.WiiMoteSource())
    if not sources:
        raise CaptureError("no device source is enabled: turn one on in the DemoBlend Devices panel")
    return sources


def stored_or_none(obj, kind):
    """The armature's stored calibration when it fits `kind` and this rig, else None."""
    stored_kind, data = stored_calibration(obj)
    if data is None or stored_kind != kind:
        return None
    try:
        return calibration_from_dict(kind, data)
    except SolverError:
        return None


def session_from_settings(context, obj):
    """A LiveSession for the scene's configured devices on `obj` (not started)."""
    settings = context.scene.demoblend_capture
    sources = sources_from_settings(settings)
    live = [s for s in sources if not isinstance(s, ReplaySource)]
    kind = "vest" if settings.use_vest else "trackers"
    raw = None
    if live and settings.save_raw_takes:
        raw = unique_path(take_directory(settings), f"session-{_timestamp()}", TAKE_SUFFIX)
    types = {}
    take_file = None
    offsets = None
    position_part = settings.vest_position_part if settings.vest_position_part != "NONE" else None
    for source in sources:
        if isinstance(source, ReplaySource):
            take_types, offsets = take_setup(source.take)
            types.update(take_types)
            take_file = source.take.path
            if kind == "trackers":
                kind, take_position = take_kind(source.take)
                position_part = position_part or take_position
    performer_path = None
    if settings.save_performer_file:
        performer_path = performer_file_path(settings)
    calibration = stored_or_none(obj, kind)
    session = LiveSession(obj, sources, calibration=calibration, kind=kind, raw_take_path=raw,
                          take_prefix=settings.take_prefix or "Take", hide_meshes=settings.hide_deforming_meshes,
                          performer=settings.performer, performer_path=performer_path, source_types=types,
                          take_file=take_file if not live else None, position_part=position_part,
                          tracker_point_offsets=offsets)
    if calibration is None and obj.data.demoblend_calibration.data:
        session.messages.append(("WARNING", f"the calibration stored on '{obj.name}' does not fit this {kind} "
                                            "stream: stand in a T-pose and calibrate"))
    return session


def performer_file_path(settings):
    name = bpy.path.clean_name(settings.performer or "performer")
    folder = bpy.path.abspath(settings.calibration_directory) if settings.calibration_directory else None
    return pathlib.Path(folder or user_directory("performers")) / f"{name}.json"


# ---------------------------------------------------------------------------------------
# The blocking path: a take file through the pipeline
# ---------------------------------------------------------------------------------------


def take_setup(take):
    """What a take's header says about its set-up: (source types, tracker point offsets)."""
    types = {s.get("name", ""): s.get("type", "") for s in take.sources}
    offsets = (take.header.get("metadata") or {}).get("tracker_point_offsets") or None
    return types, offsets


def calibrate_from_take(mapping, take):
    """(calibration, tpose, how) from a take's T-pose, on the live pipeline's clock.

    The T-pose is the second before the take's Home press (the performer has held it
    by then, as live); without a Home press before the first A press, the stillest half
    second of the hands before that A press (or before the end).
    """
    types, _offsets = take_setup(take)
    recorder = rec.Recorder(rec.Timebase(), preroll_s=1e9)
    home = first_a = None
    for sample in take.samples:
        recorder.sink(sample, "take")
        if sample.kind is Kind.BUTTONS and _is_controller(sample.source, types):
            pressed = int(sample.data[1]) if len(sample.data) > 1 else 0
            t = recorder.time_of(sample, "take")
            if pressed & BUTTON_BITS["home"] and home is None:
                home = t
            if pressed & BUTTON_BITS["a"]:
                first_a = t
                break
    if home is not None:
        t0, t1, how = home - int(HOME_WINDOW[0] * _NS), home + int(HOME_WINDOW[1] * _NS), "its Home press"
    else:
        end = first_a if first_a is not None else recorder.newest_ns()
        t0, t1 = _stillest_window(recorder.segment(0, end), end)
        how = "the stillest half second before its first A press"
    tpose = recorder.tpose(t0, t1, prefer_orientation=mapping.kind == "vest")
    return mapping.calibrate(tpose), tpose, how


def _stillest_window(segment, end, width_s=0.5):
    width = int(width_s * _NS)
    hands = segment.channels({Kind.POSE})
    series = [(times, values[:, :3]) for channel, (_s, times, values) in hands.items() if channel.startswith("hand")]
    if not series:
        return end - width, end
    start = min(int(t[0]) for t, _ in series)
    best, best_score = end - width, math.inf
    for t in range(start, int(end - width) + 1, int(0.1 * _NS)):
        score = 0.0
        for times, positions in series:
            inside = (times >= t) & (times <= t + width)
            if inside.sum() < 2:
                score = math.inf
                break
            score += float(np.sum(np.var(positions[inside], axis=0)))
        if score < best_score:
            best, best_score = t, score
    return best, best + width


def _mapping_for(obj, kind, position_part=None, tracker_point_offsets=None):
    return Mapping(RigBridge(obj).skeleton, armature_bone_map(obj), kind, None, obj.data.demoblend_bone_map.rest_pose,
                   position_part, tracker_point_offsets)


def take_kind(take):
    """(kind, position part) of a take: a vest with a head (or spine) position tracker, or trackers."""
    channels = {(s.channel, s.kind) for s in take.samples}
    kind = detect_kind(channels)
    position_part = None
    if kind == "vest":
        position_part = next((p for p in ("head", "spine") if (p, Kind.POSE) in channels), None)
    return kind, position_part


def mapping_for_take(obj, take):
    kind, position_part = take_kind(take)
    _types, offsets = take_setup(take)
    return _mapping_for(obj, kind, position_part, offsets if kind == "trackers" else None)


def calibrate_take_file(obj, path, performer_path=None, performer=""):
    """Calibrate `obj` from a take file's T-pose; store it (and a performer file). -> (cal, file)"""
    take = load_take(path)
    mapping = mapping_for_take(obj, take)
    calibration, tpose, how = calibrate_from_take(mapping, take)
    origin = f"{os.path.basename(take.path)}: {how}"
    file = ""
    if performer_path is not None:
        file = str(write_performer_file(performer_path, calibration, tpose, performer=performer, rig=obj.name,
                                        origin=origin, glove=stored_gloves_or_empty(obj)))
    store_calibration(obj, calibration, origin=origin, performer=performer, filepath=file, tpose=tpose)
    _adopt(obj, calibration, origin)
    return calibration, file


def load_calibration_file(obj, path):
    """Put a performer file's calibration on `obj`; re-measured from its T-pose for another rig."""
    path = os.fspath(path)
    payload = read_performer_file(path)
    kind = "vest" if payload.get("kind") == "vest" else "trackers"
    mapping = _mapping_for(obj, kind)
    tpose = _tpose_from_json(payload.get("tpose"))
    try:
        calibration = calibration_from_dict(kind, payload.get("calibration"))
        mapping.calibration = calibration  # refuses a calibration made for other bones
        how = "as saved"
    except SolverError as exc:
        if not tpose:
            raise CaptureError(f"{os.path.basename(path)} was made for another rig ({exc}) and holds no T-pose "
                               "to re-measure it from") from None
        calibration = mapping.calibrate(tpose)
        how = "re-measured for this rig from the performer's T-pose"
    origin = f"{os.path.basename(path)} ({payload.get('origin') or 'performer file'})"
    store_calibration(obj, calibration, origin=origin, performer=payload.get("performer", ""), filepath=path,
                      tpose=tpose or None)
    gloves = payload.get("glove") or {}
    if gloves:
        store_glove_calibration(obj, gloves)
        how += f"; {', '.join(sorted(gloves))} calibrated"
    _adopt(obj, calibration, origin, gloves)
    return how


def _adopt(obj, calibration, origin, gloves=None):
    """A running stream on `obj` maps with the new calibration from its next tick."""
    session = active_session()
    if session is not None and session.object_name == obj.name:
        try:
            session.mapping.calibration = calibration
            session.calibration_origin = origin
        except SolverError as exc:
            session._message("WARNING", f"the running stream keeps its calibration: {exc}")
        if gloves:
            session.apply_glove_calibration(gloves)


def run_take(context, obj, path, *, record=True, calibration="TAKE", speed=None, timeout_s=600.0,
             take_prefix=None, performer_path=None, performer=""):
    """Stream a take file through the live pipeline, blocking, bounded by `timeout_s`.

    calibration: 'TAKE' (from the take's T-pose before its first A press) or 'STORED'
    (the armature's). With `record`, each A ... A demonstration becomes one Action, its B
    press the param marker. Returns the session (takes, messages). Nothing in the scene
    changes when the take, the rig or the calibration is unusable.
    """
    if active_session() is not None:
        raise CaptureError("a stream is already running: stop it first")
    take = normalise_take_gloves(load_take(path), stored_gloves_or_empty(obj))
    mapping = mapping_for_take(obj, take)
    kind = mapping.kind
    types, _offsets = take_setup(take)
    bridge = RigBridge(obj)
    tpose, origin = None, ""
    if calibration == "STORED":
        stored = stored_or_none(obj, kind)
        if stored is None:
            raise CaptureError(f"'{obj.name}' has no stored {kind} calibration for this rig: calibrate first")
        cal = stored
        origin = obj.data.demoblend_calibration.origin or "stored on the armature"
    else:
        cal, tpose, how = calibrate_from_take(mapping, take)
        origin = f"{os.path.basename(take.path)}: {how}"
    prefix = take_prefix or pathlib.Path(take.path).stem
    source = ReplaySource(take, speed=speed)
    session = LiveSession(obj, [source], calibration=cal, kind=kind, take_prefix=prefix, controller=record,
                          calibrate_on_home=False, take_file=os.path.abspath(take.path), push_undo=False,
                          source_types=types, position_part=mapping.position_part)
    session.calibration_origin = origin
    before = set(bpy.data.actions.keys())
    pose_before = bridge.read_pose(obj)
    deadline = time.monotonic() + timeout_s
    session.start()
    try:
        while True:
            session.pump()
            if session.finished:
                break
            if time.monotonic() > deadline:
                session.stop(f"timed out after {timeout_s:g} s", write=False)
                raise CaptureError(f"the take did not finish within {timeout_s:g} s (stopped)")
            time.sleep(0.0005)  # let the reader thread run
        session.stop("end of take")
    except BaseException:
        session.stop("error", write=False)
        for name in set(bpy.data.actions.keys()) - before:  # leave the scene as it was
            bpy.data.actions.remove(bpy.data.actions[name])
        if bpy.data.objects.get(obj.name) is not None:
            bridge.write_pose(obj, *pose_before)
        raise
    if tpose is not None:
        path = ""
        if performer_path is not None:
            path = str(write_performer_file(performer_path, cal, tpose, performer=performer, rig=obj.name,
                                            origin=origin, glove=stored_gloves_or_empty(obj)))
        store_calibration(obj, cal, origin=origin, performer=performer, filepath=path, tpose=tpose)
    return session


def run_live(context, obj, duration_s):
    """The blocking path without a take: the configured devices for `duration_s` seconds."""
    if active_session() is not None:
        raise CaptureError("a stream is already running: stop it first")
    session = session_from_settings(context, obj)
    session.push_undo = False
    session.start()
    deadline = time.monotonic() + duration_s
    try:
        while time.monotonic() < deadline and session.running:
            session.pump()
            if session.finished:
                break
            time.sleep(0.002)
    finally:
        session.stop("duration reached" if session.running else session.stop_reason)
    return session


# ---------------------------------------------------------------------------------------
# The session registry and the handlers that stop it
# ---------------------------------------------------------------------------------------

_sessions = []


def active_session():
    """The running LiveSession, or None."""
    return _sessions[-1] if _sessions else None


def _register_session(session):
    if session not in _sessions:
        _sessions.append(session)


def _unregister_session(session):
    if session in _sessions:
        _sessions.remove(session)


def stop_all(reason, write=True):
    for session in list(_sessions):
        try:
            session.stop(reason, write=write)
        except Exception:  # noqa: BLE001 - shutting down: stop every session whatever happens
            log.exception("cannot stop the stream on '%s'", session.object_name)
        _unregister_session(session)


def push_undo_step(message):
    """One undo step for data written outside an UNDO operator (a take recorded while streaming)."""
    try:
        bpy.ops.ed.undo_push(message=message)
    except RuntimeError as exc:  # no window context (a script): nothing to push to
        log.debug("no undo step pushed: %s", exc)


@persistent
def _load_pre(*_args):
    # The current file goes away: an Action written now would go with it; the raw take stays.
    if _sessions:
        stop_all("a file was loaded", write=False)


@persistent
def _undo_pre(*_args):
    for session in _sessions:
        session._message("WARNING", "undo while streaming: the stream keeps running; "
                                    "stop it (Esc) before undoing")


@persistent
def _undo_post(*_args):
    # Undo rebuilt every ID: drop anything cached that points into the old data.
    for session in list(_sessions):
        obj = session.object
        if obj is None:
            session.stop("the armature is gone after undo", write=False)
            session._message("ERROR", f"stream stopped: armature '{session.object_name}' is gone after undo")
        elif not session.bridge.matches(obj):
            bridge = RigBridge(obj)
            if bridge.skeleton.names != session.mapping.skeleton.names:
                # the mapping was built for the bones before the undo: it would pose the wrong ones
                session.stop("the armature's bones changed with undo")
                session._message("ERROR", f"stream stopped: the bones of '{session.object_name}' changed with undo")
            else:
                session.bridge = bridge  # the same bones, another rotation mode


@persistent
def _exit_pre(*_args):
    stop_all("Blender is quitting", write=False)


def _at_exit():
    stop_all("Python is exiting", write=False)


_HANDLERS = [("load_pre", _load_pre), ("undo_pre", _undo_pre), ("undo_post", _undo_post),
             ("redo_pre", _undo_pre), ("redo_post", _undo_post), ("exit_pre", _exit_pre)]


def register():
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name, None)
        if handlers is not None and fn not in handlers:
            handlers.append(fn)
    atexit.register(_at_exit)  # Blender 4.5 has no exit_pre handler


def unregister():
    stop_all("DemoBlend was disabled")
    atexit.unregister(_at_exit)
    for name, fn in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name, None)
        if handlers is not None and fn in handlers:
            handlers.remove(fn)
