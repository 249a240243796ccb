"""The live session: device sources -> mapping -> the pose on the armature, and takes recorded.

A `LiveSession` is built from the armature, its sources and one frozen `SessionConfig`. It
owns the tracker (or vest) `Mapping` built from the armature's skeleton, bone map and
calibration, the `recording.Recorder`, and (for live devices) a raw take file written by
a `TakeWriter` sink. `pump()` is one main-thread tick: drain the newest pose of every
channel plus every button event, map, write the pose in bulk, run the controller's
commands (`commands`: WiiMote A records, B marks the stroke, Home calibrates; each
answered by a rumble pulse), finish takes whose data is in, refresh the per-source status
line, and end the session once a requested stop (`request_stop`) has nothing left to write.

Nothing here keys live: every device sample goes to the recorder from the reader threads;
while a take records, a pump now and then maps the frames whose samples are all in, so at
stop only the last frames are mapped and one Action is written in bulk (`take_recording`).
Glove calibration is `gloves.GloveCalibration`'s half of the session.

Over ~600 lines on purpose: the pump, the recording watch, the calibration requests and the
reliability guards (restarting readers, refused values, a rig edited mid-stream) are one
state machine on one set of fields; writing a take (`take_recording`), the gloves
(`gloves`) and the set-up (`setup`) are already their own rooms.
"""

from __future__ import annotations

import logging
import pathlib
import time
from dataclasses import dataclass, field, replace

import bpy

from ...solver.errors import SolverError
from .. import commands
from .. import recording as rec
from ..clusters import controller as cluster_controller
from ..devices.replay import ReplaySource
from ..devices.sample import FLAG_STALE, FLAG_UNCALIBRATED, FLAG_UNTRACKED, Kind
from ..devices.source import SourceState
from ..devices.takefile import TakeWriter
from ..mapping_adapter import FINGER_CHANNELS, TRACKED_PARTS, TRACKERS, Mapping, tpose_check_messages
from ..rig_targets import capture_rig
from . import registry
from ..actions import ActionError, metadata as action_metadata
from ..rig import RigError
from .calibration_store import measure_calibration, save_calibration, stored_glove_calibration
from .common import NS, CaptureError, armature_bone_map, hide_deforming_meshes, restore_meshes, take_setup
from .gloves import GloveCalibration
from .take_recording import FINALIZE_TIMEOUT_S, RecordedTake, TakeRecording, lost_samples

log = logging.getLogger(__package__)

#: T-pose windows (s before, s after) around the moment that asks for a calibration
HOME_WINDOW = (1.0, 0.0)        # the controller's calibrate press, after holding the T-pose a second
NOW_WINDOW = (0.5, 0.0)         # "calibrate now" from the samples just received
COUNTDOWN_WINDOW = (0.0, 0.5)   # at the end of a countdown: the half second after it
#: status refresh period (wall clock)
STATUS_PERIOD_S = 0.25
#: how often a take being recorded maps its newest frames (wall clock)
PREMAP_PERIOD_S = 0.5


@dataclass(frozen=True)
class SessionConfig:
    """How a session runs: everything but the armature and the sources (`setup` builds it
    from the scene's capture settings; `offline` for a take file)."""

    kind: str = TRACKERS                # 'trackers' or 'vest' (`mapping_adapter`)
    calibration: object = None          # Calibration / VestCalibration; None: uncalibrated until the first T-pose
    calibration_origin: str = ""        # what it was measured from ('' with a calibration: the armature's)
    raw_take_path: object = None        # where a TakeWriter keeps every sample (None: no raw file)
    take_file: object = None            # the take file being replayed (names Actions '<prefix>_01')
    take_prefix: str = "Take"           # Actions are '<prefix> 001', ...
    hide_meshes: bool = False           # hide the deforming meshes while streaming
    controller: bool = True             # controller buttons run their commands
    controller_calibrates: bool = True  # ... including the calibrate command (Home)
    performer: str = ""                 # who wears the trackers
    performer_path: object = None       # the performer file calibrations are saved in (None: none)
    push_undo: bool = True              # each recorded take pushes an undo step
    source_types: dict = field(default_factory=dict)  # device name in samples -> source type
    position_part: str = None           # the vest's position tracker ('head', 'spine' or None)
    tracker_point_offsets: dict = None  # the marker set-up sheet (tracker -> body point offsets)
    cluster: str = ""                   # each take becomes an example of this cluster ('': the active one; None: none)
    cluster_gesture: str = ""           # the gesture of that cluster when it is made for the takes
    untracked_arms: str = "RELAXED"     # an arm the vest has no sensors for: RELAXED, REST or HOLD (its pose at start)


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
class _Calibrating:
    t_ns: int
    window: tuple
    origin: str
    deadline: float


def _ended(source):
    """The source stopped delivering (unplugged, failed, or a replay ran out) and is drained;
    not while its reader restarts itself after an unexpected failure (`_restarting`)."""
    if source.state is SourceState.ERROR and _restarting(source):
        return False
    return source.state in (SourceState.DISCONNECTED, SourceState.ERROR) and source.pending_count() == 0


def _restarting(source):
    """The source's reader failed unexpectedly (a bug, a hostile input: `SourceFailure.phase`
    'reader') and restarts after its back-off: a recording goes on through it. A device that
    is gone ('lost': unplugged) still ends the take with what was recorded."""
    if not getattr(source, "running", False):
        return False
    failure = source.last_error
    # None: the failure is being recorded this instant (the state is set first)
    return failure is None or (failure.retrying and failure.phase == "reader")


class LiveSession(TakeRecording, GloveCalibration):
    """Sources -> mapping -> armature pose, controller commands and the recording (module doc).

    obj: the armature object (kept by name: undo and file loads replace ID pointers).
    sources: device sources (not started). config: a `SessionConfig`; keywords are a
    shorthand for its fields (``LiveSession(obj, sources, take_prefix="X")`` is
    ``LiveSession(obj, sources, SessionConfig(take_prefix="X"))``).
    """

    def __init__(self, obj, sources, config=None, **changes):
        config = config or SessionConfig()
        self.config = config = replace(config, **changes) if changes else config
        self.object_name = obj.name
        self._object_uid = obj.session_uid  # follows a rename (the name is how undo is survived)
        self._bone_count = len(obj.pose.bones)  # a bone added or removed shows here first
        self.bone_map = armature_bone_map(obj)
        self.bridge = capture_rig(obj, self.bone_map)  # the role tree the mapping solves, and back
        self.sources = list(sources)
        self.source_types = {s.name: s.source_type for s in self.sources}
        for source in self.sources:
            if isinstance(source, ReplaySource):  # a replayed take knows its devices' types
                self.source_types.update(take_setup(source.take)[0])
        self.source_types.update(config.source_types or {})
        self.kind = config.kind
        self.rest_pose_kind = obj.data.demoblend_bone_map.rest_pose
        self.messages = []         # (level, text) for the operator to report
        held = self.bridge.read_pose(obj)[0] if config.untracked_arms == "HOLD" else None
        self.mapping = Mapping(self.bridge.skeleton, self.bone_map, self.kind, None, self.rest_pose_kind,
                               config.position_part, config.tracker_point_offsets,
                               untracked_arms=config.untracked_arms, held_rotations=held)
        calibration = config.calibration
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
        self.raw_take_path = None if config.raw_take_path is None else pathlib.Path(config.raw_take_path)
        self.performer_path = config.performer_path
        self.writer = None
        self.calibration_origin = config.calibration_origin or ("stored on the armature" if calibration else "")
        self.recording = None
        self.calibrating = None
        self.takes = []            # names of the Actions written
        self.status = []
        self.status_serial = 0     # counts status refreshes (the UI redraws its sidebar on a change)
        self.running = False
        self.stop_reason = ""
        self.poses_written = 0
        self.map_errors = 0
        self._stop_request = None  # (reason, write) once a stop is asked for and not done yet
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
        self._rejected_seen = {}   # source name -> stats.rejected_values already reported
        self._presses = []         # commands.Press of controller presses, in order
        try:
            self.apply_glove_calibration(stored_glove_calibration(obj))
        except CaptureError as exc:  # the gloves stream raw until captured again
            self.messages.append(("WARNING", str(exc)))

    # -- read-only state (what operators and panels may ask) ------------------------------

    @property
    def is_calibrated(self):
        """The mapping has a calibration: poses are written and takes can be recorded."""
        return self.mapping.calibration is not None

    @property
    def calibration(self):
        """The calibration in use (Calibration / VestCalibration), or None."""
        return self.mapping.calibration

    @property
    def stop_requested(self):
        """A stop was asked for (`request_stop`); the session ends once its take is written."""
        return self._stop_request is not None

    # -- life cycle -----------------------------------------------------------------------

    @property
    def object(self):
        obj = bpy.data.objects.get(self.object_name)
        return obj if obj is not None else self._renamed_object()

    def _renamed_object(self):
        """The armature under its new name when it was renamed (found by its session_uid:
        the stream goes on, said once), else None (it is gone)."""
        uid = self._object_uid
        obj = next((o for o in bpy.data.objects if o.session_uid == uid and o.type == "ARMATURE"), None)
        if obj is None:
            return None
        old, self.object_name = self.object_name, obj.name
        bridge = self.bridge.rebuilt(obj)  # the same bones under the new name (else the bone check stops it)
        if bridge is not None:
            self.bridge = bridge
        self._message("INFO", f"the armature '{old}' was renamed '{obj.name}': the stream goes on")
        return obj

    def start(self):
        if self.raw_take_path is not None:
            self.writer = TakeWriter(self.raw_take_path, self.sources,
                                     metadata={"armature": self.object_name, "performer": self.config.performer,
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
        self.bridge.begin(obj=self.object)
        if self.config.hide_meshes:
            self._hidden = hide_deforming_meshes(self.object)
        registry.register_session(self)
        log.info("stream started on '%s' with %s", self.object_name, ", ".join(s.name for s in self.sources))

    def request_stop(self, reason="stopped", write=True):
        """Ask the session to end, without waiting here (Esc, the end of a take, a timeout).

        A recording in progress is closed now; the next pumps write it once its samples
        are in (at most `FINALIZE_TIMEOUT_S` later) and then stop the session, so no tick
        of the UI thread ever sleeps for it. `stop()` is the blocking way.
        """
        if not self.running or self._stop_request is not None:
            return
        self._stop_request = (reason, write)
        if self.recording is not None:
            self._close_recording(self.now_ns(), reason)

    def _stop_when_ready(self):
        reason, write = self._stop_request
        if not write or not self._closing:
            self.stop(reason, write=write)  # nothing left to wait for: stop() does not sleep

    def stop(self, reason="stopped", write=True, wait=True):
        """Stop the sources, finish a recording in progress (its Action when `write`), clean up.

        With `wait`, samples still on their way are waited for (at most
        `FINALIZE_TIMEOUT_S`) before the take is written; whatever fails on the way (a
        device that will not close, a take that cannot be written), every source, the raw
        take file and the hidden meshes are still released.
        """
        if not self.running:
            return
        self.running = False
        self.stop_reason = reason
        self._stop_request = None
        try:
            if self.recording is not None:
                self._close_recording(self.now_ns(), reason)
            if write and wait and self._closing:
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
            if self.object is not None:
                self.bridge.end(self.object)
            restore_meshes(self._hidden)
            self._hidden = {}
            registry.unregister_session(self)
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
        self._object_uid = obj.session_uid  # undo may give the same armature a new one
        for source in self.sources:
            self._report_source_problems(source)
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
        cluster_controller.show_state(self)  # the controller's LEDs: phase and recording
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
        if self._stop_request is not None and self.running:
            self._stop_when_ready()
        return wrote

    def _write_live_pose(self, obj):
        now = time.monotonic()
        # the bone count every tick (a bone added or removed: the next write would not fit),
        # the names and rotation modes once a second
        if len(obj.pose.bones) != self._bone_count or now - self._rig_check_wall > 1.0:
            self._rig_check_wall = now
            if len(obj.pose.bones) != self._bone_count or not self.bridge.matches(obj):
                self._stop_for_changed_bones()
                return False
        if not self.is_calibrated or not (self._latest_pose or self._latest_orientation):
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
        try:
            self.bridge.write_pose(obj, pose.rotations, pose.translations)
        except RigError as exc:  # a non-finite pose is refused, the rig left as it was
            self.map_errors += 1
            self._warn_once("pose_write", f"live pose not written: {exc}")
            return False
        self.poses_written += 1
        return True

    def _stop_for_changed_bones(self):
        """A bone was added, removed or renamed: the mapping would pose the wrong bones. The
        take in progress is written (its Action keys the bones by name), then one message."""
        if not self.running:
            return
        self.stop("the character's bones changed")
        frames = 0
        for name in self.takes:
            action = bpy.data.actions.get(name)
            frames += int(action_metadata(action, "frames", 0) or 0) if action is not None else 0
        self._message("ERROR", f"the character's bones changed: stream stopped, {frames} frames recorded and kept")

    def _report_source_problems(self, source):
        """Once each: a failure of the source (with its reason; the source restarts itself
        while `retrying`), and a channel whose values it refused (non-finite, absurd)."""
        for failure in source.pop_failures():
            if failure.phase == "take_damage" and self.config.take_file:
                continue  # the take's loader reported every damaged place, with its offset
            if not failure.retrying:
                self._message("ERROR", f"{failure.source} stopped: {failure.reason}")
                continue
            what = {"reader": "its reader failed", "lost": "the device was lost",
                    "connect": "cannot connect"}.get(failure.phase, failure.phase.replace("_", " "))
            goes_on = "; the recording goes on" if self.recording is not None and failure.phase == "reader" else ""
            self._message("WARNING", f"{failure.source}: {what} ({failure.exception}: {failure.reason}); "
                                     f"restarting it with back-off{goes_on}")
        rejected = source.stats.rejected_values
        if rejected != self._rejected_seen.get(source.name, 0):
            self._rejected_seen[source.name] = rejected
            for channel, flag in source.flagged_channels.items():
                self._warn_once(f"rejected:{source.name}:{channel}",
                                f"{source.name}: refused samples of {channel} ({flag.reason}): each is left out, "
                                "the channel holding its last good value")

    # -- controller -----------------------------------------------------------------------

    def _on_buttons(self, source, sample):
        if not self.config.controller:
            return
        presses = commands.presses_in(sample, self.source_types, commands.active_phase())
        if presses:
            t_ns = self.recorder.time_of(sample, source.name)
            for controller, button, command in presses:
                self._presses.append(commands.Press(self, command, controller, button, sample.source, t_ns, source))

    def _run_presses(self):
        """Run the controller's commands in order; a calibration still waiting for its
        T-pose samples holds back the presses after it (a take must not start uncalibrated)."""
        while self._presses:
            if self.calibrating is not None and self._try_calibrate() is None:
                return
            press = commands.rebound(self._presses.pop(0))  # the phase may have changed since it came in
            if commands.run_press(press) and hasattr(press.source, "pulse"):
                press.source.pulse()  # the performer feels that the press was taken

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
        if not self.is_calibrated:
            self._message("ERROR", "not calibrated: stand in a T-pose and calibrate (Home or Calibrate) first")
            return False
        t_ns = time.monotonic_ns() if t_ns is None else t_ns
        self.recorder.open(t_ns)
        scene = bpy.context.scene
        self.recording = RecordedTake(t_ns, by, {s.name: lost_samples(s) for s in self.sources},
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
            except (SolverError, rec.RecorderError, ActionError) as exc:  # ActionError: a non-finite key refused
                self._message("ERROR", f"take not written: {exc}")
        pinned = [r.t0_ns for r in self._closing] + ([self.recording.t0_ns] if self.recording else [])
        self.recorder.repin(min(pinned) if pinned else None)
        return written

    # -- calibration ----------------------------------------------------------------------

    def request_calibration(self, t_ns=None, window=NOW_WINDOW, origin="user"):
        """Calibrate from the T-pose held around `t_ns` (window = s before, s after)."""
        t_ns = self.now_ns() if t_ns is None else t_ns
        self.calibrating = _Calibrating(t_ns, window, origin, time.monotonic() + FINALIZE_TIMEOUT_S + window[1])
        return self._try_calibrate() is not False

    def _try_calibrate(self):
        job = self.calibrating
        t_end = job.t_ns + int(job.window[1] * NS)
        if not self._data_is_in(t_end) and time.monotonic() < job.deadline:
            return None
        self.calibrating = None
        tpose = self.recorder.tpose(job.t_ns - int(job.window[0] * NS), t_end,
                                    prefer_orientation=self.mapping.kind == "vest")
        try:
            calibration = self.set_calibration_from_tpose(tpose, origin=job.origin)
        except SolverError as exc:
            self._message("ERROR", f"calibration failed: {exc}")
            return False
        return calibration

    def calibrate_from_press(self, t_ns, origin):
        """The controller's calibrate command: the T-pose held the second before `t_ns`."""
        if not self.config.controller_calibrates:
            return False
        return self.request_calibration(t_ns, HOME_WINDOW, origin=origin)

    def set_calibration_from_tpose(self, tpose, origin=""):
        calibration = measure_calibration(self.mapping, tpose, f"from the T-pose ({origin or 'live'})")
        self.calibration_origin = origin
        path = save_calibration(self.object, calibration, tpose, origin=origin, performer=self.config.performer,
                                performer_path=self.performer_path)
        for level, text in tpose_check_messages(calibration):
            self._message(level, text)
        self._message("INFO", f"calibrated '{self.object_name}' ({origin})"
                              + (f"; performer file {path}" if path else ""))
        return calibration

    def adopt_calibration(self, calibration, origin, gloves=None):
        """Map with `calibration` from the next tick (loaded or measured elsewhere)."""
        try:
            self.mapping.calibration = calibration
            self.calibration_origin = origin
        except SolverError as exc:
            self._message("WARNING", f"the running stream keeps its calibration: {exc}")
        if gloves:
            self.apply_glove_calibration(gloves)

    # -- status, messages ---------------------------------------------------------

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
                                      rate, lost_samples(source), received))
        self.status = lines
        self.status_serial += 1

    def report(self, level, text):
        """A message for the user ('INFO', 'WARNING', 'ERROR'), reported by the operator."""
        self._message(level, text)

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
