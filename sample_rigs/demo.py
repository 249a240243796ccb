"""The headless demo (`make demo`): DemoBlend's main job on the shipped sample data.

As a pipeline script would, through the operators: add the sample humanoid, detect its
bone map, then process each shipped demonstration take (sample_rigs/takes/) — T-pose
calibration from the take, every A...A demonstration recorded as its own Action with its
parameterization frame marked where B was pressed, and made an example of the cluster
named after the take (pointing, pointing_vest, pouring, reaching; the gesture from the
take's header). Each example's trim is then tightened to the motion of its hand
(`demoblend.trim_set`). Then the training stage (`sample_rigs/demo_training.py`): target
Empties, bakes, the coverage map, a batch bake, glTF export, `poses.png`, `coverage.png`
and `report.md` beside the output. The file is saved with the pointing cluster active:
its first example on the rig, its mark on the Timeline, the sidebar open. It prints a
short summary and exits non-zero on any failure.

    python sample_rigs/demo.py [--output out/demo.blend] [--takes DIR]
"""

import argparse
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sample_rigs import headless  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default=str(ROOT / "out" / "demo.blend"))
    parser.add_argument("--takes", default=str(ROOT / "sample_rigs" / "takes"),
                        help="folder of .dbtake files to process (default: the shipped takes)")
    args = parser.parse_args(argv)
    started = time.perf_counter()

    headless.isolate_user_resources()
    import bpy

    package, _repo = headless.enable_from_source("demoblend_demo")
    print(f"DemoBlend {sys.modules[package].__name__} enabled on Blender {bpy.app.version_string}")

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.name = "DemoBlend Demo"
    scene.render.fps = 30
    bpy.ops.demoblend.sample_rig_add()
    rig = bpy.context.view_layer.objects.active
    print(f"  sample rig '{rig.name}': {len(rig.data.bones)} bones, "
          f"height {max(b.tail_local.z for b in rig.data.bones):.2f} m")
    bpy.ops.demoblend.bone_map_detect()
    print(f"  bone map: profile '{rig.data.demoblend_bone_map.profile}'")

    output = pathlib.Path(args.output).resolve()
    output.parent.mkdir(parents=True, exist_ok=True)
    # each performer's calibration goes to its own file beside the demo, not to the user folder
    capture_settings = scene.demoblend_capture
    capture_settings.save_performer_file = True
    capture_settings.calibration_directory = str(output.parent / "performers")

    takes = sorted(pathlib.Path(args.takes).glob("*.dbtake"))
    for take in takes:
        capture_settings.performer = _performer_of(take)
        before = set(bpy.data.actions)
        t0 = time.perf_counter()
        bpy.ops.demoblend.stream(take=str(take), record=True, calibration="TAKE", speed=0.0)
        made = [a for a in bpy.data.actions if a not in before]
        marked = sum(1 for a in made if "param" in a.pose_markers)
        frames = sum(int(a.frame_range[1] - a.frame_range[0]) + 1 for a in made)
        print(f"  take {take.name}: {len(made)} Actions ({marked} with a param frame, {frames} frames) "
              f"in {time.perf_counter() - t0:.1f} s")

    for cluster in scene.demoblend.clusters:
        trim_to_motion(scene, rig, cluster, sys.modules[package])
    failures = [] if len(scene.demoblend.clusters) == len(takes) else [
        f"{len(takes)} takes made {len(scene.demoblend.clusters)} clusters"]

    from sample_rigs import demo_training

    training = demo_training.run(scene, output.parent)
    for row in training["bakes"]:
        errors = ", ".join(_error_text(kind, error) for kind, error in zip(row["kinds"], row["errors"]))
        print(f"  bake {row['action']}: {errors}{'' if row['reached'] else ' (not reached)'}, "
              f"Blender vs solver {row['residual_mm']:.4f} mm, solve {row['solve_ms']:.2f} ms")
    print(f"  batch: {training['batch']}")
    print(f"  wrote {', '.join(training['pictures'] + training['exported'] + [training['report']])}")
    failures += training["failures"]

    show_cluster(scene, "pointing")
    bpy.ops.wm.save_as_mainfile(filepath=str(output))
    print(f"  saved {output} in {time.perf_counter() - started:.1f} s")
    for failure in failures:
        print(f"  FAILED: {failure}")
    return 1 if failures else 0


def _performer_of(take):
    """Whose calibration a take makes: the performer its header names, else one per take (its
    file name), so processing several takes never overwrites one performer file with another."""
    sys.path.insert(0, str(ROOT))
    from demoblend_addon.devices.takefile import read_take

    performer = (read_take(take).header.get("metadata") or {}).get("performer")
    name = performer.get("name") if isinstance(performer, dict) else performer
    return name.strip() if isinstance(name, str) and name.strip() else take.stem


def _error_text(kind, error):
    """A constraint's residual for the summary: angles (pointing, rotation) in degrees, the rest in mm."""
    if kind in ("pointing", "rotation"):
        return f"{kind} {error * 180.0 / 3.141592653589793:.3f} deg"
    return f"{kind} {error * 1e3:.2f} mm"


#: a frame is "moving" when the hand moves faster than this share of its peak speed
#: (speeds averaged over 3 frames: the vest's IMU hand jitters by ~10 % of the peak)
MOVING_SHARE = 0.15
#: frames kept before the motion starts and after it ends
TRIM_MARGIN = 3


def trim_to_motion(scene, rig, cluster, extension):
    """Trim every example of `cluster` to where its right hand moves (plus a margin), through
    `demoblend.trim_set`, as an animator would after replaying it; the mark stays inside."""
    import importlib

    import bpy
    import numpy as np

    hand = importlib.import_module(f"{extension.__name__}.demoblend_addon.bone_map").read(rig).get("hand.R")
    actions = importlib.import_module(f"{extension.__name__}.demoblend_addon.actions")
    scene.demoblend.active_cluster_index = list(scene.demoblend.clusters).index(cluster)
    trimmed = []
    for index in range(len(cluster.examples)):
        cluster.active_example_index = index  # shows it: its Action on the rig
        action = cluster.examples[index].action
        start, end = actions.trim(action)
        frames = np.arange(start, end + 1)
        positions = []
        for frame in frames:
            scene.frame_set(int(frame))
            positions.append(tuple(rig.matrix_world @ rig.pose.bones[hand].head))
        speed = np.linalg.norm(np.diff(np.asarray(positions), axis=0), axis=1)
        speed = np.convolve(speed, np.ones(3) / 3, mode="same")
        moving = frames[1:][speed > MOVING_SHARE * speed.max()] if speed.size and speed.max() > 0 else frames
        mark = actions.param_frame(action)
        first = int(min(moving[0] - TRIM_MARGIN, mark if mark is not None else end))
        last = int(max(moving[-1] + TRIM_MARGIN, mark if mark is not None else start))
        bpy.ops.demoblend.trim_set(side="START", frame=max(start, first))
        bpy.ops.demoblend.trim_set(side="END", frame=min(end, last))
        trimmed.append(actions.trim(action))
    if cluster.k > len(cluster.examples):
        cluster.k = len(cluster.examples)  # the vest take has fewer demonstrations than the default k
    marked = sum(1 for e in cluster.examples if actions.param_frame(e.action) is not None)
    kept = sum(b - a + 1 for a, b in trimmed)
    print(f"  cluster {cluster.name} ({cluster.gesture.lower()}): {len(cluster.examples)} examples, "
          f"{marked} marked, trimmed to {kept} frames, k = {cluster.k}")


def show_cluster(scene, name):
    """Open the file on cluster `name`: its first example shown, the Timeline on its trim and
    mark, the sidebar open in the 3D viewports (Blender picks its tab when it first draws it)."""
    import bpy

    index = scene.demoblend.clusters.find(name)
    if index < 0:
        return
    bpy.ops.demoblend.cluster_activate(cluster=name)
    cluster = scene.demoblend.clusters[index]
    cluster.active_example_index = 0
    action = cluster.examples[0].action
    scene.frame_start, scene.frame_end = (int(f) for f in action.frame_range)
    marker = action.pose_markers.get("param")
    scene.frame_set(marker.frame if marker else scene.frame_start)
    for screen in bpy.data.screens:
        for area in screen.areas:
            if area.type == "VIEW_3D":
                area.spaces.active.show_region_ui = True


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Skip bpy's C++ static destructors, which can deadlock at exit (bpy 4.5).
    import os

    os._exit(code)
