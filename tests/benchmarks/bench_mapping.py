"""Live mapping benchmark: `TrackerMapper.map` per frame, `map_batch` per frame, the vest
path, and the reconstruction of the shipped synthetic-performer takes on the sample rig.

Run `python tests/benchmarks/bench_mapping.py`. The per-frame cases replay the shipped
pointing take frame by frame (four trackers + the glove, calibrated on its T-pose) through
`TrackerMapper.map`, as the live session's pump does (also without the planted legs and
the moving clavicles, to show what they cost); `map_batch` maps the whole take at once. The reconstruction rows are `tests.support.take_analysis.reconstruction_report` per take:
hand error against the performer's ground truth scaled per eq. 1, and frames with an elbow
inside the torso proxy. Prints a table and writes out/bench/mapping.json. Timings are
reported, never asserted (DESIGN.md §5: mapping + pose write ≤ 0.5 ms per frame, of which
the mapping's own budget is 0.3 ms).
"""

import json
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from demoblend_addon.devices.sample import Kind  # noqa: E402
from demoblend_addon.devices.takefile import read_take  # noqa: E402
from demoblend_addon import humanoid  # noqa: E402
from sample_rigs import performer  # noqa: E402
from solver import skeleton_from_bone_table  # noqa: E402
from solver.mapping import TrackerMapper  # noqa: E402
from solver.vest import VestMapper  # noqa: E402
from tests.support import take_analysis  # noqa: E402

OUT = ROOT / "out" / "bench"
TAKES = ROOT / "sample_rigs" / "takes"
REPEATS_BATCH = 3


def _stats_ms(samples_ns):
    a = np.asarray(samples_ns, dtype=float) / 1e6
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "mean_ms": float(a.mean()), "max_ms": float(a.max()), "frames": int(len(a))}


def _calibrated_tracker_mapper(skeleton, take, **options):
    meta = take.header["metadata"]
    mapper = TrackerMapper(skeleton, humanoid.BONE_MAP, tracker_point_offsets=meta["tracker_point_offsets"], **options)
    mapper.calibrate(take_analysis.tpose_burst(take))
    times, trackers, fingers = take_analysis.tracker_frames(take)
    after = times >= take_analysis.calibration_window(take)[1]
    arrays = {part: (rows[after, :3], rows[after, 3:]) for part, rows in trackers.items()}
    return mapper, arrays, fingers["glove.R"][after]


def bench_map(skeleton, take, **options):
    mapper, arrays, glove = _calibrated_tracker_mapper(skeleton, take, **options)
    n = len(glove)
    frames = [{p: (a[i], b[i]) for p, (a, b) in arrays.items()} for i in range(n)]
    fingers = [{"glove.R": g} for g in glove.tolist()]
    for i in range(min(200, n)):                      # warm up
        mapper.map(frames[i], fingers[i])
    mapper.reset()
    times = []
    for frame, glove_frame in zip(frames, fingers):
        t0 = time.perf_counter_ns()
        mapper.map(frame, glove_frame)
        times.append(time.perf_counter_ns() - t0)
    live = _stats_ms(times)
    batch_times = []
    for _ in range(REPEATS_BATCH):
        mapper.reset()
        t0 = time.perf_counter_ns()
        mapper.map_batch(arrays, {"glove.R": glove})
        batch_times.append(time.perf_counter_ns() - t0)
    batch_ms = float(np.median(batch_times)) / 1e6
    return live, {"frames": n, "call_ms": batch_ms, "per_frame_ms": batch_ms / n}


def bench_vest(skeleton, take):
    channels = ("spine", "head", "upper_arm.R", "forearm.R", "hand.R")
    stamps = {}
    for s in take.samples:
        if s.source == "vest" and s.kind == Kind.ORIENTATION:
            stamps.setdefault(s.t_host_ns, {})[s.channel] = s.data
    times = np.array(sorted(stamps), dtype=np.int64)
    orientations = {c: np.array([stamps[t][c] for t in times.tolist()]) for c in channels}
    hat_t, hat = take_analysis.channel_arrays(take, "head", Kind.POSE, source="vrpn:Hat")
    hat_pos = take_analysis.held_at(times, hat_t, hat[:, :3])
    window = take_analysis.calibration_window(take)
    inside = (times >= window[0]) & (times <= window[1]) & np.all(np.isfinite(hat_pos), axis=1)
    mapper = VestMapper(skeleton, humanoid.BONE_MAP, position_part="head")
    mapper.calibrate({c: v[inside] for c, v in orientations.items()}, hat_pos[inside])
    after = np.flatnonzero(times >= window[1])
    run = []
    for i in after.tolist():
        frame = {c: v[i] for c, v in orientations.items()}
        t0 = time.perf_counter_ns()
        mapper.map(frame, hat_pos[i])
        run.append(time.perf_counter_ns() - t0)
    return _stats_ms(run)


def main():
    skeleton = skeleton_from_bone_table(*humanoid.bone_table())
    results = {"machine": platform.platform(), "python": platform.python_version(), "numpy": np.__version__}
    pointing = read_take(TAKES / "pointing.dbtake")
    live, batch = bench_map(skeleton, pointing)
    results["map"] = live
    results["map_batch"] = batch
    # what the planted legs and the moving clavicles cost per frame (issue 14), same take
    bare, _ = bench_map(skeleton, pointing, plant_feet=False, follow_shoulders=False)
    results["map_without_legs_and_shoulders"] = bare
    results["vest_map"] = bench_vest(skeleton, read_take(TAKES / "pointing_vest.dbtake"))
    reports = {}
    for name in performer.TAKE_NAMES:
        t0 = time.perf_counter()
        reports[name] = take_analysis.reconstruction_report(TAKES / f"{name}.dbtake", skeleton, humanoid.BONE_MAP)
        reports[name]["report_s"] = time.perf_counter() - t0
    results["reconstruction"] = reports
    tracker_reports = [reports[n] for n in ("pointing", "pouring", "reaching")]
    # the headline numbers, under the names issue 5's capture.json uses
    results["mapping_ms_median"] = live["median_ms"]
    results["mapping_ms_p95"] = live["p95_ms"]
    results["hand_error_mm_median"] = float(np.median([r["hand_error_mm_median"] for r in tracker_reports]))
    results["hand_error_mm_max"] = float(max(r["hand_error_mm_max"] for r in tracker_reports))
    results["elbow_in_torso_frames"] = int(sum(r["elbow_in_torso_frames"] for r in tracker_reports))

    print(f"{'per frame (pointing take, 4 trackers + glove)':<52} {'median ms':>10} {'p95 ms':>10} {'max ms':>10}")
    for label, r in (("TrackerMapper.map", live), ("  without legs and clavicles", bare),
                     ("VestMapper.map (5 IMUs + hat)", results["vest_map"])):
        print(f"{label:<52} {r['median_ms']:>10.3f} {r['p95_ms']:>10.3f} {r['max_ms']:>10.3f}")
    print(f"{'TrackerMapper.map_batch, ' + str(batch['frames']) + ' frames':<52} "
          f"{batch['per_frame_ms']:>10.4f} {'':>10} {'':>10}  ({batch['call_ms']:.0f} ms per call)")
    print()
    print(f"{'reconstruction on the sample rig':<22} {'frames':>7} {'unreach.':>9} {'err med mm':>11} "
          f"{'err p95 mm':>11} {'err max mm':>11} {'elbow in torso':>15}")
    for name in ("pointing", "pouring", "reaching"):
        r = reports[name]
        print(f"{name:<22} {r['frames']:>7} {r['unreachable_frames']:>9} {r['hand_error_mm_median']:>11.2f} "
              f"{r['hand_error_mm_p95']:>11.2f} {r['hand_error_mm_max']:>11.2f} {r['elbow_in_torso_frames']:>15}")
    v = reports["pointing_vest"]
    print(f"{'pointing_vest':<22} {v['frames']:>7}   segment orientation error: median "
          f"{v['segment_error_deg_median']:.2f} deg, max {v['segment_error_deg_max']:.2f} deg")
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "mapping.json"
    path.write_text(json.dumps(results, indent=2))
    print(f"\nwrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
