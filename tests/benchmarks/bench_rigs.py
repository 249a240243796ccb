"""Capture onto a rig Rigify generated, in headless Blender: the live path's cost and its precision.

Run `python tests/benchmarks/bench_rigs.py` with a venv's Python that has `bpy` (about a
minute: Rigify generates its human rig first). On the generated rig, detected and mapped
through its DEF bones, over the shipped pointing take's tracker frames:

* `mapping_ms_median_rigify_generated`: the live path per frame -- map the newest samples
  of the 4 trackers + the right glove (`mapping_adapter.Mapping.map_live`) and pose the
  rig's controls (`rigify_controls.RigifyControlRig.write_pose`, one bulk write), no
  depsgraph evaluation (bar: 1 ms); split into `rigify_solver_mapping_ms_median` (the
  mappers) and `rigify_control_write_ms_median` (placing the controls and writing them), and
  `mapping_cpu_ms_median_rigify_generated` / `rigify_control_write_cpu_ms_median`, the same
  in this thread's CPU time (the machine may be shared: CPU time leaves other processes'
  load out);
* `rigify_depsgraph_ms_median`: Blender's evaluation of the rig's constraints after each
  write (`view_layer.update()`), reported apart: it is Blender's cost, not ours;
* `hand_error_mm_max_rigify_generated`: the evaluated DEF hands (through the depsgraph) against
  the solver's hands, over every 10th frame.

Merges these keys into out/bench/capture.json (read, update, write) and prints a table.
Timings are reported, never asserted.
"""

import json
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sample_rigs import headless  # noqa: E402

OUT = ROOT / "out" / "bench"
TAKES = ROOT / "sample_rigs" / "takes"
SCENE_FPS = 30


def tracker_frames(m, take):
    """[(poses {part: (position, rotation)}, right-glove curls)] at each tracker frame of a take."""
    frames, glove = {}, None
    pose_kind, scalar_kind = m.sample.Kind.POSE, m.sample.Kind.SCALARS
    for s in take.samples:
        if s.kind is pose_kind:
            frames.setdefault(s.t_host_ns, [{}, None])[0][s.channel] = (s.data[:3], s.data[3:7])
            frames[s.t_host_ns][1] = glove
        elif s.kind is scalar_kind and s.channel == "glove.R":
            glove = s.data
    return [frames[t] for t in sorted(frames) if len(frames[t][0]) == 4 and frames[t][1] is not None]


def bench_rigify(m, bpy):
    import addon_utils

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = SCENE_FPS
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    bpy.context.view_layer.objects.active = rig
    bpy.context.scene.demoblend.armature = rig
    bpy.ops.demoblend.bone_map_detect()
    take = m.takefile.read_take(TAKES / "pointing.dbtake")
    mapping = m.capture.mapping_for_take(rig, take)
    calibration, _tpose, _how = m.capture.calibrate_from_take(mapping, take)
    mapping.calibration = calibration
    target = m.rig_targets.capture_rig(rig, m.capture.armature_bone_map(rig))
    target.begin(rig)
    ordered = tracker_frames(m, take)
    times, solver_times, write_times, cpu_times, write_cpu_times = [], [], [], [], []
    for poses, curls in ordered[:2000]:
        cpu_start = time.thread_time()
        start = time.perf_counter()
        pose = mapping.map_live(poses, {}, {"glove.R": curls})
        mapped, cpu_mapped = time.perf_counter(), time.thread_time()
        target.write_pose(rig, pose.rotations, pose.translations)
        end, cpu_end = time.perf_counter(), time.thread_time()
        cpu_times.append((cpu_end - cpu_start) * 1e3)
        write_cpu_times.append((cpu_end - cpu_mapped) * 1e3)
        times.append((end - start) * 1e3)
        solver_times.append((mapped - start) * 1e3)
        write_times.append((end - mapped) * 1e3)
    times, solver_times, write_times, cpu_times, write_cpu_times = (
        t[100:] for t in (times, solver_times, write_times, cpu_times, write_cpu_times))
    depsgraph, errors = [], []
    view_layer = bpy.context.view_layer
    hands = [target.skeleton.index(target.bone_map[f"hand.{s}"]) for s in "LR"]
    for k, (poses, curls) in enumerate(ordered[:600:10]):
        pose = mapping.map_live(poses, {}, {"glove.R": curls})
        target.write_pose(rig, pose.rotations, pose.translations)
        start = time.perf_counter()
        view_layer.update()
        depsgraph.append((time.perf_counter() - start) * 1e3)
        positions, _rot = target.skeleton.fk(pose.rotations, pose.translations)
        for j in hands:
            head = rig.pose.bones[target.skeleton.names[j]].head
            errors.append(1e3 * sum((a - b) ** 2 for a, b in zip(head, positions[j])) ** 0.5)
    target.end(rig)
    return {
        "mapping_ms_median_rigify_generated": statistics.median(times),
        "mapping_frames_rigify_generated": len(times),
        "mapping_cpu_ms_median_rigify_generated": statistics.median(cpu_times),
        "rigify_solver_mapping_ms_median": statistics.median(solver_times),
        "rigify_control_write_ms_median": statistics.median(write_times),
        "rigify_control_write_cpu_ms_median": statistics.median(write_cpu_times),
        "rigify_depsgraph_ms_median": statistics.median(depsgraph),
        "hand_error_mm_max_rigify_generated": max(errors),
        "rigify_bones": len(rig.data.bones),
    }


def main():
    headless.isolate_user_resources()
    import bpy

    package, _repo = headless.enable_from_source("demoblend_bench")
    import importlib

    class m:  # noqa: N801 - a namespace of the extension's modules
        capture = importlib.import_module(f"{package}.demoblend_addon.capture")
        rig_targets = importlib.import_module(f"{package}.demoblend_addon.rig_targets")
        sample = importlib.import_module(f"{package}.demoblend_addon.devices.sample")
        takefile = importlib.import_module(f"{package}.demoblend_addon.devices.takefile")

    results = bench_rigify(m, bpy)
    rows = [
        ("generated Rigify rig: live mapping + control pose write (median)",
         f"{results['mapping_ms_median_rigify_generated']:.3f} ms", "<= 1 ms"),
        ("  the same, this thread's CPU time (median)", f"{results['mapping_cpu_ms_median_rigify_generated']:.3f} ms",
         ""),
        ("  of which the solver's mapping (median)", f"{results['rigify_solver_mapping_ms_median']:.3f} ms", ""),
        ("  of which placing and writing the controls (median)",
         f"{results['rigify_control_write_ms_median']:.3f} ms", ""),
        ("    the same, this thread's CPU time (median)", f"{results['rigify_control_write_cpu_ms_median']:.3f} ms",
         ""),
        ("  Blender's depsgraph evaluation of its constraints (median)",
         f"{results['rigify_depsgraph_ms_median']:.2f} ms", "(Blender)"),
        ("  evaluated DEF hands vs the solver (max)", f"{results['hand_error_mm_max_rigify_generated']:.4f} mm",
         "<= 1 mm"),
    ]
    width = max(len(r[0]) for r in rows)
    print(f"DemoBlend rig benchmark (Blender {bpy.app.version_string}, {results['rigify_bones']} bones)")
    for name, value, bar in rows:
        print(f"  {name:<{width}}  {value:>12}  {bar}")
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "capture.json"
    merged = json.loads(path.read_text()) if path.exists() else {}
    merged.update(results)
    path.write_text(json.dumps(merged, indent=2, default=float) + "\n")
    print(f"merged into {path}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # bpy 4.5 can hang at interpreter exit after Rigify generated a rig
