"""Capture fidelity on real human motion (issue 14), against an independent truth.

Run `python tests/benchmarks/bench_capture_fidelity.py` with a venv's Python that has `bpy`
(a few minutes). The performer is issue 13's `tests/support/independent_performer.py`:
the eight Perception Neuron gestures of `tests/data/pn-gestures/`, trackers strapped onto
the source skeleton with noise, dropouts, latency and a hand-measured set-up sheet, the
truth only the source's own FK scaled by the body ratio. Its take is captured through the
public operator (`bpy.ops.demoblend.stream(take=..., record=True, calibration="TAKE")`)
onto

* the sample humanoid (1.75 m, T-pose rest) and
* Blender's Rigify human metarig scaled to 0.85 (other proportions, an A-pose rest),

and each recorded Action is played back in Blender and compared with the source
(`independent_performer.compare`): hand position (mm, every frame of both hands), elbow
direction (deg between the arm planes, bent arms), trunk lean (deg, |source lean - rig
lean| from vertical), frames with any bone below the floor. Elbows inside the torso: the
same take mapped by the rig's own capture mapping (`capture.mapping_for`, the solver the
operator runs), frames where either arm's clearance from the torso capsule is negative.

The same again with the calibration T-pose held 10 degrees low, with the T-pose checks
the calibration reports (`solver.tpose_checks`: field, measured, limit, message).

MERGES its keys into out/bench/capture.json (read-modify-write; bench_capture.py and
bench_capture_independent.py write that file too): the worst rig's
``independent_hand_error_mm_p99`` (bar <= 5 mm), ``independent_elbow_deg_median`` (<= 20),
``independent_trunk_lean_deg_max_error`` (<= 10), ``independent_feet_below_floor_frames``
(0), ``independent_elbow_in_torso_frames`` (0); ``independent_tpose_droop10_*`` the same
with the drooped T-pose and ``independent_tpose_droop10_checks`` its failed checks; every
rig's numbers under ``capture_fidelity``. Prints the bars beside the values. Timings are
not this benchmark's business (bench_mapping.py, bench_capture.py).
"""

import importlib
import json
import os
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sample_rigs import headless  # noqa: E402

OUT = ROOT / "out" / "bench"
SCENE_FPS = 30
DROOP_DEG = 10.0
RIGS = (("sample_rig", "sample", 1.0), ("rigify_metarig_x0.85", "rigify", 0.85))
# key -> (bar, how the value must compare to it)
BARS = {"hand_error_mm_p99": 5.0, "elbow_deg_median": 20.0, "trunk_lean_deg_max_error": 10.0,
        "feet_below_floor_frames": 0, "elbow_in_torso_frames": 0}


def _tracker_frames(take_path):
    """The take's VMC tracker frames and T-pose burst, as the capture reads them."""
    from demoblend_addon.devices.takefile import read_take
    from tests.support import take_analysis

    take = read_take(take_path)
    times, trackers, _fingers = take_analysis.tracker_frames(take, source="vmc", glove="glove.R")
    after = times >= take_analysis.calibration_window(take)[1]
    return (take, take_analysis.tpose_burst(take, source="vmc"),
            {part: rows[after] for part, rows in trackers.items()})


def _mapping_checks(ext, obj, take_path):
    """Map the take with the rig's own capture mapping: T-pose checks and torso frames."""
    capture = ext("capture")
    take, burst, trackers = _tracker_frames(take_path)
    offsets = take.header["metadata"].get("tracker_point_offsets")
    mapping = capture.mapping_for(obj, "trackers", None, offsets)
    mapper = mapping.live
    mapper.calibrate(burst)
    out = mapper.map_batch(trackers)
    inside = np.minimum(np.nan_to_num(out.clearance["L"], nan=1.0), np.nan_to_num(out.clearance["R"], nan=1.0)) < 0.0
    return {"elbow_in_torso_frames": int(np.count_nonzero(inside)),
            "tpose_checks": [dict(c) for c in mapper.calibration.tpose_checks]}


def run():
    from tests.support import independent_performer as ip

    headless.isolate_user_resources()
    import bpy

    package, _repo = headless.enable_from_source("demoblend_bench_fidelity")
    ext = lambda name: importlib.import_module(f"{package}.demoblend_addon.{name}")   # the installed extension
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = SCENE_FPS
    folder = pathlib.Path(tempfile.mkdtemp(prefix="demoblend-fidelity-"))
    takes = {"calibrated": ip.write_take(folder / "pn_gestures.dbtake", seed=0),
             f"tpose_droop{DROOP_DEG:g}": ip.write_take(folder / "pn_gestures_droop.dbtake", seed=0,
                                                          tpose_droop_deg=DROOP_DEG)}
    results = {"take": {"excerpts": [e.path.name for e in takes["calibrated"].performance.excerpts],
                        "duration_s": round(takes["calibrated"].performance.duration, 3)},
               "rigs": {}}
    for rig_name, kind, scale in RIGS:
        obj = ip.add_rig(kind, scale)
        per_rig = {}
        for variant, take in takes.items():
            compared = ip.measure(obj, take)
            row = ip.summary(compared, prefix="")
            row.update(_mapping_checks(ext, obj, take.path))
            row["feet_below_floor_frames"] = compared["feet_below_floor_frames"]
            row["body_ratio"] = {k: round(v, 4) for k, v in compared["scale_factors"].items()}
            per_rig[variant] = row
        results["rigs"][rig_name] = per_rig
        bpy.data.objects.remove(obj)
    return results, bpy.app.version_string


def merge(results, version):
    """Read-modify-write out/bench/capture.json with this benchmark's keys."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "capture.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        data = {}
    rigs = results["rigs"]
    for variant, prefix in (("calibrated", "independent_"), (f"tpose_droop{DROOP_DEG:g}", f"independent_tpose_droop{DROOP_DEG:g}_")):
        rows = [r[variant] for r in rigs.values()]
        for key in BARS:
            data[prefix + key] = max(r[key] for r in rows)
    droop = f"tpose_droop{DROOP_DEG:g}"
    data[f"independent_tpose_droop{DROOP_DEG:g}_checks"] = {
        rig: [c for c in r[droop]["tpose_checks"] if not c["ok"]] for rig, r in rigs.items()}
    data["capture_fidelity"] = dict(results, blender=version, python=sys.version.split()[0],
                                    bars=BARS)
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return path


def main():
    results, version = run()
    path = merge(results, version)
    print(f"DemoBlend capture fidelity against an independent truth (Blender {version}; "
          f"{results['take']['duration_s']:.1f} s of {len(results['take']['excerpts'])} PN gestures)")
    print(f"  {'rig, T-pose':<36} " + " ".join(f"{k:>26}" for k in BARS))
    print(f"  {'bar':<36} " + " ".join(f"{('<= ' + str(v)):>26}" for v in BARS.values()))
    for rig, variants in results["rigs"].items():
        for variant, r in variants.items():
            print(f"  {rig + ', ' + variant:<36} " + " ".join(f"{r[k]:>26.2f}" if isinstance(r[k], float)
                                                           else f"{r[k]:>26}" for k in BARS))
            for c in r["tpose_checks"]:
                if not c["ok"]:
                    print(f"      T-pose check {c['field']}: {c['message']} ({c['severity']})")
    print(f"merged into {path}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Skip bpy's C++ static destructors, which can deadlock at exit (bpy 4.5).
    os._exit(code)
