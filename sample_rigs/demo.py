"""The headless demo (`make demo`): DemoBlend's main job on the shipped sample data.

As a pipeline script would, through the operators: add the sample humanoid, detect its
bone map, then process each shipped demonstration take (sample_rigs/takes/) — T-pose
calibration from the take, every A...A demonstration recorded as its own Action with its
parameterization frame marked — and save the scene. Later stages (clusters -> bakes
toward Empties) extend this same script.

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

    takes = sorted(pathlib.Path(args.takes).glob("*.dbtake"))
    for take in takes:
        before = set(bpy.data.actions)
        t0 = time.perf_counter()
        bpy.ops.demoblend.stream(take=str(take), record=True, calibration="TAKE", speed=0.0)
        made = [a for a in bpy.data.actions if a not in before]
        marked = sum(1 for a in made if "param" in a.pose_markers)
        frames = sum(int(a.frame_range[1] - a.frame_range[0]) + 1 for a in made)
        print(f"  take {take.name}: {len(made)} Actions ({marked} with a param frame, {frames} frames) "
              f"in {time.perf_counter() - t0:.1f} s")

    output = pathlib.Path(args.output).resolve()
    output.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(output))
    print(f"  saved {output} in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Skip bpy's C++ static destructors, which can deadlock at exit (bpy 4.5).
    import os

    os._exit(code)
