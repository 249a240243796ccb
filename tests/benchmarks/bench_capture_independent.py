"""Capture accuracy against an independent truth: real human motion, the source's own FK.

Run `python tests/benchmarks/bench_capture_independent.py` with a venv's Python that has
`bpy` (about a minute). The performer is `tests/support/independent_performer.py`: the
eight Perception Neuron gestures of `tests/data/pn-gestures/` (real motion, fingers
included) with trackers strapped onto the source skeleton, recorded into a take through
independent encoders (python-osc, cobs + crc, struct). The take is processed onto

* the sample humanoid (1.75 m, T-pose rest),
* the same scaled to 0.85 (a smaller body, where eq. 1 matters: scale factors ~0.87), and
* Blender's Rigify human metarig scaled to 0.85 (other proportions, an A-pose rest),

with the public operator, as a pipeline does: `bpy.ops.demoblend.stream(take=...,
record=True, calibration="TAKE")`. Every recorded Action is played back in Blender and
its pose compared with the source's own forward kinematics scaled by the body ratio (eq. 1
measured from the two skeletons, never from DemoBlend's calibration): hand position error
(mm, every frame of both hands), elbow direction (angle between the arm-plane normals,
bent arms), trunk direction and lean, head orientation (deg), finger curl (units of a fist).

Sensitivity: the same take with eq. 1 disabled (every scale factor forced to 1.0) and with
the scale factors 3 % too large (the stored calibration edited, then `calibration="STORED"`);
a take whose calibration T-pose is held with the arms 10 degrees low (issue 14); and the
paper's five-IMU vest variant (segment orientation errors) on the sample rig.

MERGES its keys into out/bench/capture.json (read-modify-write: bench_capture.py writes
that file too): the headline ``independent_*`` keys are the worst of the rigs, calibrated;
``independent_sensitivity`` holds each rig's median hand error per variant; everything per
rig and variant is under ``independent_capture``. Prints a table of
medians. Timings are not this benchmark's business.
"""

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
HEADLINE = ("hand_error_mm_median", "hand_error_mm_p95", "hand_error_mm_max", "hand_error_mm_p99",
            "hand_error_reachable_mm_median", "hand_error_reachable_mm_p95", "hand_error_reachable_mm_max",
            "elbow_deg_median", "head_deg_median", "finger_error_median", "trunk_deg_median",
            "trunk_lean_deg_max_error", "hand_unreachable_share")


def run(take_path=None):
    from tests.support import independent_performer as ip

    headless.isolate_user_resources()
    import bpy

    headless.enable_from_source("demoblend_bench_independent")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = SCENE_FPS
    folder = pathlib.Path(tempfile.mkdtemp(prefix="demoblend-independent-"))
    take = ip.write_take(pathlib.Path(take_path) if take_path else folder / "pn_gestures.dbtake", seed=0)
    variants = {"calibrated": None, "eq1_disabled": ip.miscalibrate(force=1.0),
                "scale_plus_3pct": ip.miscalibrate(1.03)}
    results = {"take": {"excerpts": [e.path.name for e in take.performance.excerpts],
                        "duration_s": round(take.performance.duration, 3),
                        "dropped_tracker_samples": take.dropped, "noise": take.metadata["noise"]},
               "rigs": {}}
    small = ip.SMALLER_BODY_SCALE
    for rig_name, kind, scale in (("sample_rig", "sample", 1.0), (f"sample_rig_x{small:g}", "sample", small),
                                  (f"rigify_metarig_x{small:g}", "rigify", small)):
        obj = ip.add_rig(kind, scale)
        per_rig = {}
        for variant, edit in variants.items():
            result = ip.measure(obj, take, calibration_edit=edit)
            per_rig[variant] = ip.summary(result, prefix="")
            per_rig[variant]["body_ratio"] = {k: round(v, 4) for k, v in result["scale_factors"].items()}
        results["rigs"][rig_name] = per_rig
        if kind == "sample" and scale == 1.0:
            # issue 14: a T-pose held with the arms 10 degrees low, calibrated on as it is
            drooped = ip.write_take(folder / "pn_gestures_droop10.dbtake", seed=0, tpose_droop_deg=DROOP_DEG)
            results["tpose_droop"] = dict(ip.summary(ip.measure(obj, drooped), prefix=""), droop_deg=DROOP_DEG,
                                          rig=rig_name)
            # the paper's five-IMU vest (MDV1 bundles by cobs + crc) and a head position tracker
            vest = ip.measure_vest(obj, ip.write_take(folder / "pn_gestures_vest.dbtake", seed=0, suit="vest"))
            results["vest"] = {"rig": rig_name, "segment_deg_median": {k: float(np.median(e)) for k, e in vest.items()},
                               "segment_deg_max": {k: float(np.max(e)) for k, e in vest.items()}}
    return results, bpy.app.version_string


def merge(results, version):
    """Read-modify-write out/bench/capture.json with the independent keys."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "capture.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        data = {}
    rigs = results["rigs"]
    calibrated = [r["calibrated"] for r in rigs.values()]
    for key in HEADLINE:
        data[f"independent_{key}"] = max(r[key] for r in calibrated)
    for stale in [k for k in data if k.endswith(("_eq1_disabled", "_scale_plus_3pct"))]:
        del data[stale]   # an earlier layout of these keys
    # sensitivity, per rig: the median hand error (every frame / reachable frames) of each variant
    data["independent_sensitivity"] = {
        rig: {variant: {"hand_error_mm_median": r["hand_error_mm_median"],
                        "hand_error_reachable_mm_median": r["hand_error_reachable_mm_median"]}
              for variant, r in variants.items()} for rig, variants in rigs.items()}
    data["independent_feet_below_floor_frames"] = sum(r["feet_below_floor_frames"] for r in calibrated)
    droop = results["tpose_droop"]
    data["independent_tpose_droop10_hand_error_mm_median"] = droop["hand_error_mm_median"]
    data["independent_tpose_droop10_hand_error_reachable_mm_median"] = droop["hand_error_reachable_mm_median"]
    data["independent_vest_segment_deg_median"] = max(results["vest"]["segment_deg_median"].values())
    data["independent_vest_segment_deg_max"] = max(results["vest"]["segment_deg_max"].values())
    data["independent_capture"] = dict(results, blender=version, python=sys.version.split()[0])
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return path


def main():
    results, version = run()
    path = merge(results, version)
    rows = []
    for rig, variants in results["rigs"].items():
        for variant, r in variants.items():
            rows.append((f"{rig}, {variant}",
                         " ".join(f"{r[k]:6.1f}" for k in ("hand_error_mm_median", "hand_error_mm_p95",
                                                            "hand_error_mm_max")),
                         f"{r['hand_error_reachable_mm_median']:6.1f} {r['hand_error_reachable_mm_p95']:6.1f}",
                         f"{r['elbow_deg_median']:6.1f}", f"{r['trunk_deg_median']:6.1f}",
                         f"{r['head_deg_median']:6.2f}", f"{r['finger_error_median']:6.3f}",
                         f"{100 * r['hand_unreachable_share']:5.1f} %"))
    print(f"DemoBlend capture against an independent truth (Blender {version}; "
          f"{results['take']['duration_s']:.1f} s of {len(results['take']['excerpts'])} PN gestures)")
    header = ("rig, calibration", "hand mm med/p95/max", "reachable", "elbow", "trunk", "head", "finger",
              "unreach.")
    width = max(len(r[0]) for r in rows + [header])
    widths = (20, 13, 6, 6, 6, 6, 8)
    for row in [header] + rows:
        print(f"  {row[0]:<{width}}  " + "  ".join(f"{v:>{w}}" for v, w in zip(row[1:], widths)))
    droop = results["tpose_droop"]
    print(f"  {droop['rig']}, T-pose {droop['droop_deg']:g} deg low: hand {droop['hand_error_mm_median']:.1f} mm "
          f"median ({droop['hand_error_reachable_mm_median']:.1f} reachable)")
    vest = results["vest"]
    print(f"  {vest['rig']}, 5-IMU vest: segment orientation error median "
          + ", ".join(f"{k} {m:.2f}" for k, m in vest["segment_deg_median"].items())
          + f" deg (max {max(vest['segment_deg_max'].values()):.2f})")
    print("  (deg: elbow plane normals, trunk hips->neck, head orientation; finger: curl error, 1 = a fist)")
    print(f"merged into {path}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Skip bpy's C++ static destructors, which can deadlock at exit (bpy 4.5).
    os._exit(code)
