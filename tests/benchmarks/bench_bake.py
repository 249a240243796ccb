"""Training-phase benchmark in headless Blender: warm re-solves, bakes, a 114-target batch, leave-one-out.

Run `python tests/benchmarks/bench_bake.py` with a venv's Python that has `bpy` (about a
minute). The sample humanoid records the shipped reaching and pointing takes through
`demoblend.stream`, as a user would; then, with the extension enabled as Blender loads it:

* `resolve_warm_ms_median`: a target gliding over the reaching cluster's cover (from
  example to example, through their blends), re-solved each step warm-started from the
  previous solution (bar: 0.3 ms); cold solves of the same targets; also the whole live
  follow step (solve + pose write, `follow_update_ms_median`);
* `bake_action_ms_median`: one bake -- solve, blend the whole motion, write the Action of
  every bone (52, full body), verify in Blender -- on a cluster whose examples last 90
  frames (the recorded reaches time-stretched to 90 frames; bar: 50 ms);
* `batch_114_s`: the paper's 114 targets (a 0.8 m sphere cap) as Empties, batch-baked
  into 114 Actions (bar: 10 s), with `baked_vs_solver_mm_max` over them (bar: 1 mm);
* `loo_median_mm`: leave-one-out over the reaching cluster -- each example's own stroke
  target solved without that example -- with no common start and with floor + heading
  (`loo_median_mm_common_start`).

Wall-clock medians are the bars; CPU-time medians are reported next to them, because on a
shared machine the wall clock also counts other processes. Prints a table and writes
out/bench/bake.json. Timings are reported, never asserted.
"""

import importlib
import json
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
BAKE_FRAMES = 90
STEPS_PER_PAIR = 10
BAKE_REPEATS = 15


def _takes(bpy, prefix):
    return tuple(sorted((a for a in bpy.data.actions if a.name.startswith(prefix)), key=lambda a: a.name))


def stretched_examples(bpy, ext, rig, originals, frames):
    """Copies of `originals` resampled to `frames` frames each (param frame moved along)."""
    import numpy as np

    clips, actions = ext("demoblend_addon.clusters.clips"), ext("demoblend_addon.actions")
    bridge = clips.bridge_for(rig)
    out = []
    for action in originals:
        clip = clips.action_clip(rig, action)
        source = np.linspace(clip.frame_start, clip.frame_end, frames)
        rotations, root = clip.sample(source)
        translations = np.zeros(rotations.shape[:2] + (3,))
        translations[:, 0] = root
        param = 1 + int(round((clip.param_frame - clip.frame_start) / (clip.n_frames - 1) * (frames - 1)))
        out.append(actions.write_pose_action(
            rig, bridge, rotations, translations, np.arange(1, frames + 1), name=f"long_{action.name}",
            root_bone=bridge.skeleton.names[0], driven_bones=list(bridge.skeleton.names), param_frame=param,
            assign=False))
    return tuple(out)


def glide_path(setup, ends):
    """A target gliding over the cover: from example to nearest unvisited example, in steps,
    each point the hand position of that pair's blend (a point the cluster reaches)."""
    import numpy as np

    order, left = [0], set(range(1, len(ends)))
    while left:
        nearest = min(left, key=lambda j: np.linalg.norm(ends[j] - ends[order[-1]]))
        order.append(nearest)
        left.remove(nearest)
    points = []
    for a, b in zip(order, order[1:]):
        for w in np.linspace(0.0, 1.0, STEPS_PER_PAIR, endpoint=False):
            pose = setup.blender.world_pose((np.array([a, b]), np.array([1.0 - w, w]) + 1e-9))
            points.append(pose.position(setup.bones[0]))
    return np.array(points)


def main():
    headless.isolate_user_resources()
    import bpy
    import numpy as np
    from mathutils import Matrix, Vector

    package, _repo = headless.enable_from_source("demoblend_bench")
    ext = lambda name: importlib.import_module(f"{package}.{name}")  # noqa: E731
    P, bake, follow = ext("demoblend_addon.training.problem"), ext("demoblend_addon.training.bake"), \
        ext("demoblend_addon.training.follow")
    batch, coverage, modal_runner = ext("demoblend_addon.training.batch"), ext("demoblend_addon.training.coverage"), \
        ext("demoblend_addon.modal_runner")

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    bpy.ops.demoblend.sample_rig_add()
    rig = bpy.context.view_layer.objects.active
    scene.demoblend.armature = rig
    bpy.ops.demoblend.bone_map_detect()
    for take in ("reaching", "pointing"):
        bpy.ops.demoblend.stream(take=str(TAKES / f"{take}.dbtake"), record=True, calibration="TAKE", speed=0.0)
    reaching = P.ClusterSpec("reaching", rig, _takes(bpy, "reaching_"))
    results = {"blender": bpy.app.version_string, "examples": len(reaching.actions), "k": reaching.k}

    # -- warm re-solves along a path over the cover ---------------------------------------
    setup = P.training_setup(reaching)
    ends = setup.blender.example_poses().position("hand.R")
    centre = ends.mean(axis=0)
    path = glide_path(setup, ends)
    cold_ms, warm_ms, warm_cpu_ms, update_ms = [], [], [], []
    target = bpy.data.objects.new("Glider", None)
    scene.collection.objects.link(target)
    session = follow.FollowSession(bpy.context, reaching, target)
    previous = None
    for point in path:
        vector = setup.target_vector(Matrix.Translation(rig.matrix_world @ Vector(point)))
        cold_ms.append(setup.blender.solve(vector).time_s * 1000.0)
        c0 = time.process_time()
        previous = setup.blender.solve(vector, warm_start=previous)
        warm_cpu_ms.append((time.process_time() - c0) * 1000.0)
        warm_ms.append(previous.time_s * 1000.0)
        target.location = rig.matrix_world @ Vector(point)
        target.matrix_world = Matrix.Translation(target.location)
        t0 = time.perf_counter()
        session.update(bpy.context)
        update_ms.append((time.perf_counter() - t0) * 1000.0)
    session.finish()
    results.update(resolve_warm_ms_median=statistics.median(warm_ms), resolve_cold_ms_median=statistics.median(cold_ms),
                   resolve_warm_cpu_ms_median=statistics.median(warm_cpu_ms),
                   follow_update_ms_median=statistics.median(update_ms))

    # -- one bake of a 90-frame, full-body cluster ----------------------------------------
    long_spec = P.ClusterSpec("long", rig, stretched_examples(bpy, ext, rig, reaching.actions, BAKE_FRAMES))
    long_setup = P.training_setup(long_spec)
    goal = bpy.data.objects.new("Goal", None)
    scene.collection.objects.link(goal)
    goal.location = rig.matrix_world @ Vector(centre)
    bake_ms, bake_cpu_ms, frames = [], [], None
    for i in range(BAKE_REPEATS):
        goal.location = rig.matrix_world @ Vector(path[i * 7 % len(path)])
        t0, c0 = time.perf_counter(), time.process_time()
        outcome = bake.bake_target(bpy.context, long_spec, goal, setup=long_setup)
        bake_ms.append((time.perf_counter() - t0) * 1000.0)
        bake_cpu_ms.append((time.process_time() - c0) * 1000.0)
        frames = outcome.frame_range[1] - outcome.frame_range[0] + 1
    results.update(bake_action_ms_median=statistics.median(bake_ms), bake_action_cpu_ms_median=statistics.median(bake_cpu_ms),
                   bake_frames=frames,
                   bake_bones=len(long_setup.skeleton.names))

    # -- a batch of the paper's 114 targets -----------------------------------------------
    targets, _faces, _edges = coverage.coverage_targets(setup, "SPHERE", 114, 0.8, 0.0, 5)
    collection = bpy.data.collections.new("Sphere targets")
    scene.collection.children.link(collection)
    for i, p in enumerate(targets):
        obj = bpy.data.objects.new(f"S{i:03d}", None)
        obj.location = tuple(p)
        collection.objects.link(obj)
    job = batch.BatchBake(reaching, batch.collection_targets(collection), console=False)
    t0, c0 = time.perf_counter(), time.process_time()
    job.start(bpy.context)
    modal_runner.run_blocking(job, bpy.context)
    batch_s = time.perf_counter() - t0
    results["batch_114_cpu_s"] = time.process_time() - c0
    summary = job.summary()
    results.update(batch_114_s=batch_s, batch_baked=summary["baked"], batch_not_reached=summary["not_reached"],
                   baked_vs_solver_mm_max=summary["baked_vs_solver_mm_max"],
                   batch_error_mm_median=summary["error_mm_median"])

    # -- leave-one-out over the reaching cluster ------------------------------------------
    for key, common in (("loo_median_mm", "NONE"), ("loo_median_mm_common_start", "FLOOR_HEADING")):
        loo_setup = P.training_setup(P.ClusterSpec("reaching", rig, reaching.actions, k=min(8, len(reaching.actions) - 1),
                                                   common_start=common))
        goals = loo_setup.blender.example_targets()
        n = len(goals)
        solved = loo_setup.blender.solve_batch(goals, exclude=np.arange(n)[:, None])
        results[key] = float(np.median(solved.errors[:, 0]) * 1000.0)

    print(f"\nDemoBlend training benchmark (Blender {results['blender']}, {results['examples']} reaching examples, k = 8)")
    rows = [
        ("warm re-solve (median)", f"{results['resolve_warm_ms_median']:.3f} ms", "<= 0.3 ms"),
        ("  its CPU time (median)", f"{results['resolve_warm_cpu_ms_median']:.3f} ms", ""),
        ("cold solve (median)", f"{results['resolve_cold_ms_median']:.3f} ms", ""),
        ("follow step: solve + pose (median)", f"{results['follow_update_ms_median']:.3f} ms", ""),
        (f"bake, {frames} frames x {results['bake_bones']} bones (median)", f"{results['bake_action_ms_median']:.1f} ms",
         "<= 50 ms"),
        ("  its CPU time (median)", f"{results['bake_action_cpu_ms_median']:.1f} ms", ""),
        ("batch of 114 targets", f"{batch_s:.2f} s", "<= 10 s"),
        ("  its CPU time", f"{results['batch_114_cpu_s']:.2f} s", ""),
        ("baked vs solver (max over the batch)", f"{results['baked_vs_solver_mm_max']:.4f} mm", "<= 1 mm"),
        ("leave-one-out median, no common start", f"{results['loo_median_mm']:.1f} mm", ""),
        ("leave-one-out median, floor + heading", f"{results['loo_median_mm_common_start']:.1f} mm", ""),
    ]
    for name, value, bar in rows:
        print(f"  {name:<44} {value:>12}  {bar}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "bake.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    print(f"wrote {OUT / 'bake.json'}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    import os

    os._exit(code)  # skip bpy's static destructors, which can deadlock at exit (bpy 4.5)
