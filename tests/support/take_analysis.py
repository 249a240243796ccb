"""Reading a synthetic-performer take back and measuring a mapping against the
performer's ground truth: the analysis the tests and benchmarks share.

`sample_rigs/performer.py` writes the takes and can regenerate their noise-free motion
from the seed (`perform`); this module groups a take's samples into frames
(`tracker_arrays`, `tracker_frames`, `channel_arrays`, `held_at`), finds its T-pose
(`calibration_window`, `tpose_burst`) and maps it onto a rig exactly as the live session
would (`reconstruction_report`: calibrate on the T-pose, map every tracker frame or, for
the vest take, every sensor frame), comparing the rig's wrists with where eq. 1 says they
should be. Test code only: it is not shipped with the extension.
"""

import pathlib

import numpy as np

from demoblend_addon.devices import wiimote
from demoblend_addon.devices.sample import Kind
from demoblend_addon.devices.takefile import read_take
from sample_rigs import performer
from solver import quat
from solver.calibration import map_frame
from solver.mapping import TrackerMapper
from solver.vest import VestMapper



def tracker_arrays(take, source=None, parts=("spine", "head", "hand.L", "hand.R")):
    """POSE samples grouped into frames by host time: (t_host_ns (F,), {part: (positions
    (F, 3), rotations (F, 4))}) with NaN rows where a part has no sample in a frame.
    `source` picks one source by name (default: every POSE source)."""
    stamps = {}
    for s in take.samples:
        if s.kind != Kind.POSE or s.channel not in parts or (source is not None and s.source != source):
            continue
        stamps.setdefault(s.t_host_ns, {})[s.channel] = s.data
    times = np.array(sorted(stamps), dtype=np.int64)
    out = {}
    for part in parts:
        rows = np.full((len(times), 7), np.nan)
        for i, stamp in enumerate(times.tolist()):
            data = stamps[stamp].get(part)
            if data is not None:
                rows[i] = data
        if np.any(np.isfinite(rows[:, 0])):
            out[part] = (rows[:, :3], rows[:, 3:])
    return times, out


def channel_arrays(take, channel, kind, source=None):
    """(t_host_ns (N,), data (N, k)) of one channel's samples."""
    rows = [(s.t_host_ns, s.data) for s in take.samples
            if s.channel == channel and s.kind == kind and (source is None or s.source == source)]
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    return np.array([r[0] for r in rows], dtype=np.int64), np.array([r[1] for r in rows], dtype=float)


def held_at(times, values_times, values):
    """The newest of `values` at or before each of `times` (NaN before the first)."""
    k = np.searchsorted(values_times, times, side="right") - 1
    out = np.full((len(times), values.shape[1]), np.nan)
    ok = k >= 0
    out[ok] = values[k[ok]]
    return out


def _plan_of(take):
    meta = take.header.get("metadata", {})
    if meta.get("generator") != performer.GENERATOR:
        raise ValueError(f"{take.path} was not written by the synthetic performer")
    if meta.get("generator_version") != performer.GENERATOR_VERSION:
        raise ValueError(f"{take.path} was written by performer version {meta.get('generator_version')}, "
                         f"this is version {performer.GENERATOR_VERSION}: regenerate the takes")
    plan = performer._plan(meta["take"], int(meta["seed"]))
    recorded = [d.get("t_stroke_ns") for d in meta.get("demonstrations", [])]
    if recorded != [performer.T0_NS + int(round(d.t_stroke * 1e9)) for d in plan.demonstrations]:
        # the ground truth is regenerated from the seed: it must be the same performance
        raise ValueError(f"{take.path} does not match this performer's plan for seed {meta['seed']}: "
                         f"it was written by another revision; regenerate the takes")
    return plan, meta


def _window_average(times, arrays, window):
    inside = (times >= window[0]) & (times <= window[1])
    out = {}
    for part, (p, q) in arrays.items():
        ok = inside & np.all(np.isfinite(p), axis=1)
        out[part] = (p[ok], q[ok])
    return out


def calibration_window(take):
    """(start, end) t_host_ns of the take's T-pose burst: the header's ground truth when
    there is one, else the second before the first WiiMote Home press."""
    window = take.header.get("metadata", {}).get("calibration", {}).get("tpose_window_ns")
    if window:
        return int(window[0]), int(window[1])
    home = wiimote.BUTTON_BITS["home"]
    for s in take.samples:
        if s.channel == "buttons" and s.kind == Kind.BUTTONS and int(s.data[1]) & home:
            return s.t_host_ns - 1_000_000_000, s.t_host_ns
    raise ValueError(f"{take.path}: no Home press marks a T-pose to calibrate on")


def tpose_burst(take, source="vrpn:Vicon"):
    """The tracker samples of the take's T-pose burst, {part: (positions (N, 3), rotations
    (N, 4))}: what `TrackerMapper.calibrate` averages."""
    times, arrays = tracker_arrays(take, source=source)
    return _window_average(times, arrays, calibration_window(take))


def tracker_frames(take, source="vrpn:Vicon", glove="glove.R"):
    """A take's tracker frames ready for `TrackerMapper.map_batch`: (t_host_ns (F,),
    {part: (F, 7) POSE rows, NaN where missing}, {glove: (F, 5) the newest glove sample at
    each frame, NaN before the first})."""
    times, arrays = tracker_arrays(take, source=source)
    trackers = {part: np.concatenate((p, q), axis=1) for part, (p, q) in arrays.items()}
    glove_t, glove_v = channel_arrays(take, glove, Kind.SCALARS)
    fingers = {glove: held_at(times, glove_t, glove_v)} if len(glove_t) else {}
    return times, trackers, fingers


def reconstruction_report(take_path, skeleton_, bone_map, *, tracker_point_offsets_=None, **mapper_options):
    """Map a tracker take onto a rig as the live session would and measure it.

    Calibrates on the take's T-pose (the second before the Home press), maps every tracker
    frame (`TrackerMapper.map_batch`, held samples and the glove included) and compares the
    rig's wrists with the eq. 1 image of the performer's noise-free wrists (a calibration
    from the noise-free T-pose applied to noise-free trackers): where the rig's hand should
    be. Returns a dict: frames, hand_frames (frames x 2 hands), unreachable_frames (hand
    frames whose true image is out of the rig's reach from its mapped shoulder; excluded),
    hand_error_mm_median / _p95 / _max (over reachable hand frames), elbow_in_torso_frames
    (frames where either arm's upper arm or forearm is inside the torso capsule),
    min_clearance_mm, scale_factors, stroke_error_mm_max (right wrist at the B presses that
    are reachable) and strokes_unreachable. ``mapper_options`` go to `TrackerMapper`
    (e.g. ``rig_tpose`` for an A-pose rig); the hand trackers' point offsets default to the
    take's set-up sheet. A vest take reports segment orientation errors instead.
    """
    take = read_take(take_path)
    plan, meta = _plan_of(take)
    if plan.name == "pointing_vest":
        return _vest_report(take, plan, meta, skeleton_, bone_map, mapper_options.get("rig_tpose"))
    offsets = tracker_point_offsets_ if tracker_point_offsets_ is not None else meta.get("tracker_point_offsets", {})
    window = calibration_window(take)
    mapper = TrackerMapper(skeleton_, bone_map, tracker_point_offsets=offsets, **mapper_options)
    mapper.calibrate(tpose_burst(take))
    times, trackers, fingers = tracker_frames(take)
    after = times >= window[1]
    mapped = mapper.map_batch({part: rows[after] for part, rows in trackers.items()},
                              {k: v[after] for k, v in fingers.items()})
    # the truth: the same camera frames (from their device times), noise-free, through a
    # noise-free calibration
    device = {s.t_host_ns: s.t_device for s in take.samples if s.kind == Kind.POSE and s.source == "vrpn:Vicon"}
    frame = np.rint((np.array([device[t] for t in times[after].tolist()]) - performer.OPTICAL_DEVICE_T0) * performer.TRACKER_HZ)
    motion = performer.perform(plan, (frame.astype(np.int64) * 1_000_000_000 // performer.TRACKER_HZ) / 1e9)
    clean = performer.tracker_samples_clean(motion)
    tpose_t = np.arange(window[0] - performer.T0_NS, window[1] - performer.T0_NS,
                        1_000_000_000 // performer.TRACKER_HZ) / 1e9
    tpose_motion = performer.perform(plan, tpose_t)
    tpose_clean = {k: (p, q) for k, (p, q) in performer.tracker_samples_clean(tpose_motion).items()}
    ideal = TrackerMapper(skeleton_, bone_map, tracker_point_offsets=offsets, **mapper_options)
    ideal_cal = ideal.calibrate(tpose_clean)
    truth = map_frame(ideal_cal, clean)
    pos, _ = skeleton_.fk(mapped.rotations, mapped.translations)
    errors, reachable_all, unreachable = [], [], 0
    for side in ("L", "R"):
        chain = mapper.arms[side]
        expected = truth.positions[f"hand.{side}"]
        shoulder = pos[:, chain.upper_arm]
        distance = np.linalg.norm(expected - shoulder, axis=-1)
        reach = chain.upper_length + chain.lower_length
        reachable = (distance <= reach - 0.002) & (distance >= abs(chain.upper_length - chain.lower_length) + 0.002)
        wrist = pos[:, chain.hand]
        err = np.linalg.norm(wrist - expected, axis=-1)
        errors.append(err[reachable])
        reachable_all.append(reachable)
        unreachable += int(np.count_nonzero(~reachable))
    errors = np.concatenate(errors) * 1000.0
    clearance = np.minimum(mapped.clearance["L"], mapped.clearance["R"])
    # at the stroke (the B press): the parameterization frames
    stroke_errors, stroke_unreachable = [], 0
    for d in meta["demonstrations"]:
        k = min(int(np.searchsorted(times[after], d["t_stroke_button_ns"])), len(clearance) - 1)
        if reachable_all[1][k]:
            stroke_errors.append(float(np.linalg.norm(pos[k, mapper.arms["R"].hand] - truth.positions["hand.R"][k])))
        else:
            stroke_unreachable += 1
    cal = mapper.calibration
    return {
        "take": pathlib.Path(take_path).name, "frames": int(len(clearance)), "hand_frames": int(2 * len(clearance)),
        "unreachable_frames": unreachable,
        "hand_error_mm_median": float(np.median(errors)), "hand_error_mm_p95": float(np.percentile(errors, 95)),
        "hand_error_mm_max": float(np.max(errors)),
        "stroke_error_mm_max": 1000.0 * max(stroke_errors, default=float("nan")),
        "strokes_unreachable": stroke_unreachable,
        "elbow_in_torso_frames": int(np.count_nonzero(clearance < 0.0)),
        "min_clearance_mm": 1000.0 * float(np.nanmin(clearance)),
        "scale_factors": {k: round(v, 5) for k, v in cal.scale_factors.items()},
        "demonstrations": len(meta["demonstrations"]),
    }


def _vest_report(take, plan, meta, skeleton_, bone_map, rig_tpose=None):
    """Segment orientation error of the vest take mapped onto the rig, in degrees."""
    channels = sorted({s.channel for s in take.samples if s.source == "vest" and s.kind == Kind.ORIENTATION})
    stamps = {}
    for s in take.samples:
        if s.source == "vest" and s.kind == Kind.ORIENTATION:
            stamps.setdefault(s.t_host_ns, {})[s.channel] = (s.data, s.t_device)
    times = np.array(sorted(stamps), dtype=np.int64)
    orient = {c: np.array([stamps[t][c][0] for t in times.tolist()]) for c in channels}
    t_dev = np.array([stamps[t][channels[0]][1] for t in times.tolist()])
    hat_t, hat = channel_arrays(take, "head", Kind.POSE, source="vrpn:Hat")
    hat_pos = held_at(times, hat_t, hat[:, :3])
    window = meta["calibration"]["tpose_window_ns"]
    mapper = VestMapper(skeleton_, bone_map, position_part="head", rig_tpose=rig_tpose)
    inside = (times >= window[0]) & (times <= window[1]) & np.all(np.isfinite(hat_pos), axis=1)
    mapper.calibrate({c: v[inside] for c, v in orient.items()}, hat_pos[inside])
    after = times >= window[1]
    mapped = mapper.map_batch({c: v[after] for c, v in orient.items()}, hat_pos[after])
    frame = np.rint((t_dev[after] - performer.VEST_DEVICE_T0_US / 1e6) * performer.VEST_HZ).astype(np.int64)
    motion = performer.perform(plan, (frame * 1_000_000_000 // performer.VEST_HZ) / 1e9)
    _, rig_world = skeleton_.fk(mapped.rotations, mapped.translations)
    # each rig segment should turn from its own T-pose as the performer's turned from theirs
    _, rig_tpose_world = skeleton_.fk(skeleton_.rest_pose() if rig_tpose is None else rig_tpose)
    _, perf_rest_world = performer.skeleton().fk(performer.skeleton().rest_pose())
    errors = {}
    for part in channels:
        bone = skeleton_.index(bone_map["root"] if part == "spine" else bone_map[part])
        perf_bone = performer.skeleton().index("hips" if part == "spine" else part)
        truth = quat.multiply(quat.multiply(motion.world[:, perf_bone], quat.conjugate(perf_rest_world[perf_bone])),
                              rig_tpose_world[bone])
        errors[part] = np.degrees(quat.angle_between(rig_world[:, bone], truth))
    arm = np.concatenate([errors[p] for p in channels if p not in ("spine",)])
    return {"take": pathlib.Path(take.path).name, "frames": int(after.sum()),
            "segment_error_deg_median": float(np.median(arm)), "segment_error_deg_max": float(np.max(arm)),
            "per_segment_deg_max": {p: float(np.max(e)) for p, e in errors.items()},
            "demonstrations": len(meta["demonstrations"])}
