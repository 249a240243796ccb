"""The headless demo (`make demo`): DemoBlend's main job on the shipped sample data.

Today it builds the sample scene — the sample humanoid added by its operator, as a
pipeline script would — and saves it; later stages (demonstration takes -> clusters ->
bakes toward Empties) extend this same script.

    python sample_rigs/demo.py [--output out/demo.blend]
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
