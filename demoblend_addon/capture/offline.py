"""Take files processed headless: calibrate from a take's T-pose, stream a take through the pipeline.

`run_take` is the blocking path of `demoblend.stream` with a take file (a pipeline, a
batch re-solve): a `ReplaySource` through the same `LiveSession` the live devices use,
stepped by the modal runner's one blocking loop, bounded, and nothing left changed in the
scene when the take, the rig or the calibration is unusable.
"""

from __future__ import annotations

import math
import os
import pathlib
from dataclasses import replace

import numpy as np

import bpy

from .. import commands
from .. import recording as rec
from ..clusters import model as cluster_model
from ..clusters import takes as cluster_takes
from ..devices.checks import sample_problem
from ..devices.glove import FingerCalibration
from ..devices.replay import ReplaySource
from ..devices.sample import FLAG_UNCALIBRATED, Kind
from ..mapping_adapter import FINGER_CHANNELS, VEST, tpose_check_messages
from ..modal_runner import run_blocking
from ..rig import RigBridge
from . import registry
from .calibration_store import measure_calibration, save_calibration, stored_calibration, stored_gloves_or_empty
from .common import NS, CaptureError, load_take, mapping_for_take, take_damage_messages, take_setup
from .jobs import StreamJob
from .session import HOME_WINDOW, LiveSession, SessionConfig


def calibrate_from_take(mapping, take):
    """(calibration, tpose, how) from a take's T-pose, on the live pipeline's clock.

    The T-pose is the second before the take's first calibrate press (Home: the performer
    has held it by then, as live); without one before the first record press (A), the
    stillest half second of the hands before that press (or before the end). A sample with
    a non-finite or absurd value is left out, as a live source leaves it out; a calibration
    with a value out of range is refused (CaptureError naming the field).
    """
    types, _offsets = take_setup(take)
    recorder = rec.Recorder(rec.Timebase(), preroll_s=1e9)
    home = first_a = None
    for sample in take.samples:
        if sample_problem(sample) is not None:
            continue
        recorder.sink(sample, "take")
        pressed = {command for _controller, _button, command in commands.presses_in(sample, types)}
        if pressed:
            t = recorder.time_of(sample, "take")
            if "calibrate" in pressed and home is None:
                home = t
            if "record_toggle" in pressed:
                first_a = t
                break
    if home is not None:
        t0, t1, how = home - int(HOME_WINDOW[0] * NS), home + int(HOME_WINDOW[1] * NS), "its Home press"
    else:
        end = first_a if first_a is not None else recorder.newest_ns()
        t0, t1 = _stillest_window(recorder.segment(0, end), end)
        how = "the stillest half second before its first A press"
    tpose = recorder.tpose(t0, t1, prefer_orientation=mapping.kind == VEST)
    return measure_calibration(mapping, tpose, f"from {os.path.basename(take.path)}'s T-pose ({how})"), tpose, how


def _stillest_window(segment, end, width_s=0.5):
    width = int(width_s * NS)
    hands = segment.channels({Kind.POSE})
    series = [(times, values[:, :3]) for channel, (_s, times, values) in hands.items() if channel.startswith("hand")]
    if not series:
        return end - width, end
    start = min(int(t[0]) for t, _ in series)
    best, best_score = end - width, math.inf
    for t in range(start, int(end - width) + 1, int(0.1 * NS)):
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



def calibrate_take_file(obj, path, performer_path=None, performer=""):
    """Calibrate `obj` from a take file's T-pose; store it (and a performer file). -> (cal, file)"""
    take = load_take(path)
    calibration, tpose, how = calibrate_from_take(mapping_for_take(obj, take), take)
    origin = f"{os.path.basename(take.path)}: {how}"
    file = save_calibration(obj, calibration, tpose, origin=origin, performer=performer,
                            performer_path=performer_path)
    registry.adopt_calibration(obj, calibration, origin)
    return calibration, file


def run_take(context, obj, path, *, record=True, calibration="TAKE", speed=None, timeout_s=600.0,
             take_prefix=None, performer_path=None, performer="", cluster="", examples=True):
    """Stream a take file through the live pipeline, blocking, bounded by `timeout_s`.

    calibration: 'TAKE' (from the take's T-pose before its first A press) or 'STORED'
    (the armature's). With `record`, each A ... A demonstration becomes one Action, its B
    press the param marker, and (with `examples`) an example of the cluster `cluster`
    (default: the one named after the take file; made, of the gesture the take's header
    names, when missing). The take's other button presses run their commands as live.
    Returns the session (takes, messages). Nothing in the scene changes when the take,
    the rig or the calibration is unusable.
    """
    if registry.active_session() is not None:
        raise CaptureError("a stream is already running: stop it first")
    take = normalise_take_gloves(load_take(path), stored_gloves_or_empty(obj))
    mapping = mapping_for_take(obj, take)
    kind = mapping.kind
    tpose = None
    if calibration == "STORED":
        cal = stored_calibration(obj, kind)  # CaptureError says why none fits
        origin = obj.data.demoblend_calibration.origin or "stored on the armature"
    else:
        cal, tpose, how = calibrate_from_take(mapping, take)
        origin = f"{os.path.basename(take.path)}: {how}"
    metadata = take.header.get("metadata") or {}
    config = SessionConfig(kind=kind, calibration=cal, calibration_origin=origin,
                           cluster=(cluster or pathlib.Path(take.path).stem) if examples else None,
                           cluster_gesture=cluster_model.gesture_of(metadata.get("kind")),
                           take_prefix=take_prefix or pathlib.Path(take.path).stem, controller=record,
                           controller_calibrates=False, take_file=os.path.abspath(take.path), push_undo=False,
                           source_types=take_setup(take)[0], position_part=mapping.position_part)
    session = LiveSession(obj, [ReplaySource(take, speed=speed)], config)
    session.messages.extend(take_damage_messages(take))  # what a damaged take skipped, with offsets
    session.messages.extend(tpose_check_messages(cal))  # what was wrong with the calibration's T-pose
    bridge = RigBridge(obj)
    before = set(bpy.data.actions.keys())
    pose_before = bridge.read_pose(obj)
    job = StreamJob(session, until_drained=True)
    job.start(context)
    try:
        if not run_blocking(job, context, timeout_s=timeout_s):
            session.stop(f"timed out after {timeout_s:g} s", write=False)
            raise CaptureError(f"the take did not finish within {timeout_s:g} s (stopped)")
    except BaseException:
        session.stop("error", write=False)
        cluster_takes.forget_examples(session)
        for name in set(bpy.data.actions.keys()) - before:  # leave the scene as it was
            bpy.data.actions.remove(bpy.data.actions[name])
        if bpy.data.objects.get(obj.name) is not None:
            bridge.write_pose(obj, *pose_before)
        raise
    if tpose is not None:
        save_calibration(obj, cal, tpose, origin=origin, performer=performer, performer_path=performer_path)
    return session
