"""Live capture benchmark in headless Blender: live mapping + pose write, recording, reconstruction.

Run `python tests/benchmarks/bench_capture.py` with a venv's Python that has `bpy` (about
30 s). Measures, on the sample humanoid with the extension enabled as Blender loads it:

* the live path per frame: map the newest samples of the 4 trackers + the right glove
  (`mapping_adapter.Mapping.map_live`) and write the pose (`RigBridge.write_pose`, one bulk
  `foreach_set`), over the shipped pointing take's frames: median / p95 (bar: 0.5 ms);
* recording: the cost of buffering one device sample (`Recorder` sink, as the reader
  threads call it) over a 10-minute take at 120 Hz (4 trackers, a 60 Hz glove and the
  WiiMote's 100 Hz accelerometer), early vs late, to show it stays flat;
* the stop (`LiveSession.stop_recording`, bar: 3 s): the frames are resampled to the
  scene's 30 fps and mapped in batches by the session's pumps while recording (here one
  pump per 2000 samples; live, a second of frames per pump), so the stop maps the last frames and writes the Action in bulk;
  also timed with nothing mapped before the stop (every frame mapped at once);
* reconstruction on the synthetic performer (`tests.support.take_analysis.reconstruction_report`)
  for every shipped take: hand error where reachable, elbow inside the torso.

Prints a table and writes out/bench/capture.json. Timings are reported, never asserted.
"""

import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bars import write_results  # noqa: E402
from sample_rigs import headless  # noqa: E402

TAKES = ROOT / "sample_rigs" / "takes"
NS = 1_000_000_000
RECORD_MINUTES = 10.0
TRACKER_HZ = 120
GLOVE_HZ = 60
ACCEL_HZ = 100
SCENE_FPS = 30


def _percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100.0 * (len(values) - 1))))]


def bench_live(m, obj, take):
    """Mapping + bulk pose write per frame, the pump's work, over the take's tracker frames."""
    mapping = m.capture.mapping_for_take(obj, take)
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    mapping.calibration = calibration
    bridge = m.rig_targets.capture_rig(obj, m.capture.armature_bone_map(obj))  # what a session writes through
    frames = {}
    glove = None
    pose_kind, scalar_kind = m.sample.Kind.POSE, m.sample.Kind.SCALARS
    for s in take.samples:
        if s.kind is pose_kind:
            frames.setdefault(s.t_host_ns, [{}, None])[0][s.channel] = (s.data[:3], s.data[3:7])
            frames[s.t_host_ns][1] = glove
        elif s.kind is scalar_kind and s.channel == "glove.R":
            glove = s.data
    ordered = [frames[t] for t in sorted(frames) if len(frames[t][0]) == 4 and frames[t][1] is not None]
    times, mapped, written = [], [], []
    for k, (poses, curls) in enumerate(ordered[:4000]):
        start = time.perf_counter()
        pose = mapping.map_live(poses, {}, {"glove.R": curls})
        middle = time.perf_counter()
        bridge.write_pose(obj, pose.rotations, pose.translations)
        end = time.perf_counter()
        times.append((end - start) * 1e3)
        mapped.append((middle - start) * 1e3)
        written.append((end - middle) * 1e3)
    times, mapped, written = times[200:], mapped[200:], written[200:]  # warm-up
    depsgraph = []
    view_layer = __import__("bpy").context.view_layer
    for poses, curls in ordered[:300]:
        start = time.perf_counter()
        pose = mapping.map_live(poses, {}, {"glove.R": curls})
        bridge.write_pose(obj, pose.rotations, pose.translations)
        view_layer.update()
        depsgraph.append((time.perf_counter() - start) * 1e3)
    return {
        "mapping_ms_median": statistics.median(times),
        "mapping_ms_p95": _percentile(times, 95),
        "mapping_map_ms_median": statistics.median(mapped),         # of which the mapping ...
        "mapping_pose_write_ms_median": statistics.median(written),  # ... and the pose write
        "mapping_frames": len(times),
        "mapping_with_depsgraph_update_ms_median": statistics.median(depsgraph),
    }, calibration, ordered


def _ten_minutes(m, ordered):
    """10 minutes of device samples: the take's tracker frames looped, plus glove and accel."""
    S, Kind = m.sample.Sample, m.sample.Kind
    n = int(RECORD_MINUTES * 60 * TRACKER_HZ)
    out = []
    glove_every = TRACKER_HZ // GLOVE_HZ
    for k in range(n):
        poses, curls = ordered[k % len(ordered)]
        t = 10 * NS + k * NS // TRACKER_HZ
        for part, (p, q) in poses.items():
            out.append(S("vrpn:Vicon", part, t, t / NS, k, Kind.POSE, tuple(p) + tuple(q)))
        if k % glove_every == 0:
            out.append(S("glove", "glove.R", t + 4_000_000, None, k, Kind.SCALARS, tuple(curls)))
    for k in range(int(RECORD_MINUTES * 60 * ACCEL_HZ)):
        out.append(S("wiimote", "accel", 10 * NS + k * NS // ACCEL_HZ + 1_700_000, None, None, Kind.ACCEL,
                     (0.0, 0.0, 1.0)))
    out.sort(key=lambda s: s.t_host_ns)
    return out


def _record(m, obj, calibration, samples, pump):
    """Feed 10 minutes of samples as the reader threads would, then stop: (per-block us, pump s, stop s)."""
    session = m.capture.LiveSession(obj, [], calibration=calibration, take_prefix="Bench", push_undo=False)
    session.running = True  # no device threads: the benchmark is the reader thread
    sink = session.recorder.sink_for("bench")
    assert session.start_recording(t_ns=0, by="benchmark")
    block = 2000
    per_sample_us, pump_s = [], 0.0
    for k in range(0, len(samples), block):
        chunk = samples[k:k + block]
        start = time.perf_counter()
        for sample in chunk:
            sink(sample)
        per_sample_us.append((time.perf_counter() - start) / len(chunk) * 1e6)
        if pump:  # the main thread's ticks meanwhile: they map the frames whose data is in
            start = time.perf_counter()
            session.recording.premap_wall = 0.0
            session.pump()
            pump_s += time.perf_counter() - start
    start = time.perf_counter()
    assert session.stop_recording(t_ns=samples[-1].t_host_ns + NS, reason="benchmark")
    stop_s = time.perf_counter() - start
    session.running = False
    return session, per_sample_us, pump_s, stop_s


def bench_recording(m, obj, calibration, ordered):
    samples = _ten_minutes(m, ordered)
    session, per_sample_us, pump_s, write_s = _record(m, obj, calibration, samples, pump=True)
    action = bpy_data_action(session)
    tenth = max(1, len(per_sample_us) // 10)  # about one minute of samples
    early = statistics.median(per_sample_us[3:tenth])  # after the interpreter's warm-up
    late = statistics.median(per_sample_us[-tenth:])
    _cold, _per, _pump, cold_s = _record(m, obj, calibration, samples, pump=False)
    # live, a pump maps a second of frames at a time: what that costs the tick it runs in
    newest = session.recorder.newest_ns()
    recording = session.recorder.segment(newest - 3 * NS, newest - 2 * NS)
    frames = m.recording.resample(recording, SCENE_FPS)
    batch = []
    for _ in range(20):
        mapper = session.mapping.batch_mapper()
        start = time.perf_counter()
        session.mapping.map_frames(frames, mapper)
        batch.append((time.perf_counter() - start) * 1e3)
    return {
        "record_samples": len(samples),
        "record_sample_us_early": early,
        "record_sample_us_late": late,
        "record_sample_us_max_block": max(per_sample_us),
        "record_write_s_10min": write_s,
        "record_mapping_while_recording_s": pump_s,
        "record_premap_ms_per_second_of_take": statistics.median(batch),
        "record_write_s_10min_nothing_mapped_yet": cold_s,
        "record_frames": int(action["demoblend_frames"]),
        "record_fcurves": len(action.layers[0].strips[0].channelbags[0].fcurves),
        "scene_fps": SCENE_FPS,
    }


def bpy_data_action(session):
    import bpy

    assert session.takes, session.pop_messages()
    return bpy.data.actions[session.takes[-1]]


def bench_reconstruction():
    from demoblend_addon import humanoid
    from solver import skeleton_from_bone_table
    from tests.support import take_analysis

    skeleton = skeleton_from_bone_table(*humanoid.bone_table())
    reports = {}
    for name in ("pointing", "pouring", "reaching"):
        reports[name] = take_analysis.reconstruction_report(TAKES / f"{name}.dbtake", skeleton, humanoid.BONE_MAP)
    try:
        reports["pointing_vest"] = take_analysis.reconstruction_report(TAKES / "pointing_vest.dbtake", skeleton,
                                                                       humanoid.BONE_MAP)
    except Exception as exc:  # noqa: BLE001 - report what the vest path says, keep the others
        reports["pointing_vest"] = {"error": f"{type(exc).__name__}: {exc}"}
    trackers = [reports[n] for n in ("pointing", "pouring", "reaching")]
    return {
        "hand_error_mm_median": max(r["hand_error_mm_median"] for r in trackers),
        "hand_error_mm_max": max(r["hand_error_mm_max"] for r in trackers),
        "elbow_in_torso_frames": sum(r["elbow_in_torso_frames"] for r in trackers),
        "reconstruction": reports,
    }


def main():
    headless.isolate_user_resources()
    import bpy

    package, _repo = headless.enable_from_source("demoblend_bench")
    import importlib

    class m:  # noqa: N801 - a namespace of the extension's modules
        capture = importlib.import_module(f"{package}.demoblend_addon.capture")
        rig = importlib.import_module(f"{package}.demoblend_addon.rig")
        rig_targets = importlib.import_module(f"{package}.demoblend_addon.rig_targets")
        sample = importlib.import_module(f"{package}.demoblend_addon.devices.sample")
        recording = importlib.import_module(f"{package}.demoblend_addon.recording")
        takefile = importlib.import_module(f"{package}.demoblend_addon.devices.takefile")

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = SCENE_FPS
    bpy.ops.demoblend.sample_rig_add()
    obj = bpy.context.view_layer.objects.active
    bpy.ops.demoblend.bone_map_detect()
    take = m.takefile.read_take(TAKES / "pointing.dbtake")

    results = {"blender": bpy.app.version_string, "python": sys.version.split()[0]}
    live, calibration, ordered = bench_live(m, obj, take)
    results.update(live)
    results.update(bench_recording(m, obj, calibration, ordered))
    results.update(bench_reconstruction())

    rows = [
        ("live mapping + pose write, 4 trackers + glove (median)", f"{results['mapping_ms_median']:.3f} ms",
         "<= 0.5 ms"),
        ("  p95", f"{results['mapping_ms_p95']:.3f} ms", ""),
        ("  of which the mapping (map_live) / the pose write (median)",
         f"{results['mapping_map_ms_median']:.3f} / {results['mapping_pose_write_ms_median']:.3f} ms", ""),
        ("  with a depsgraph update (median)", f"{results['mapping_with_depsgraph_update_ms_median']:.3f} ms", ""),
        ("recording: per sample, first minute", f"{results['record_sample_us_early']:.2f} us", "flat"),
        ("recording: per sample, last minute", f"{results['record_sample_us_late']:.2f} us", "flat"),
        ("recording: mapping done by the pumps meanwhile (total)",
         f"{results['record_mapping_while_recording_s']:.2f} s", ""),
        ("  live: the pump that maps a second of frames (30), once a second",
         f"{results['record_premap_ms_per_second_of_take']:.2f} ms", ""),
        (f"stop: write 10 min at {TRACKER_HZ} Hz ({results['record_frames']} frames, "
         f"{results['record_fcurves']} F-curves)", f"{results['record_write_s_10min']:.2f} s", "<= 3 s"),
        ("  the same with nothing mapped before the stop",
         f"{results['record_write_s_10min_nothing_mapped_yet']:.2f} s", ""),
        ("hand error, median (worst take)", f"{results['hand_error_mm_median']:.2f} mm", "<= 5 mm"),
        ("hand error, max (reachable)", f"{results['hand_error_mm_max']:.2f} mm", ""),
        ("frames with an elbow inside the torso", f"{results['elbow_in_torso_frames']}", "0"),
    ]
    for name, report in results["reconstruction"].items():
        if "error" in report:
            rows.append((f"  {name}", report["error"], ""))
        elif "hand_error_mm_median" in report:
            rows.append((f"  {name}: hand error median / p95 / max",
                         f"{report['hand_error_mm_median']:.2f} / {report['hand_error_mm_p95']:.2f} / "
                         f"{report['hand_error_mm_max']:.2f} mm", ""))
        else:
            rows.append((f"  {name}: segment error median / max",
                         f"{report['segment_error_deg_median']:.2f} / {report['segment_error_deg_max']:.2f} deg", ""))
    width = max(len(r[0]) for r in rows)
    print(f"DemoBlend capture benchmark (Blender {results['blender']}, Python {results['python']})")
    for name, value, bar in rows:
        print(f"  {name:<{width}}  {value:>22}  {bar}")
    write_results("capture.json", results)  # merged: other scripts add their keys to the same file
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Skip bpy's C++ static destructors, which can deadlock at exit (bpy 4.5).
    os._exit(code)
