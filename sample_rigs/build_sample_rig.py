"""Build the sample humanoid into its own .blend, reproducibly.

    python sample_rigs/build_sample_rig.py [--output out/sample_rig.blend]

The same bone table (demoblend_addon/humanoid.py) and the same builder as *Add → Armature →
DemoBlend Sample Humanoid*, run headless through the extension's operator.
"""

import argparse
import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sample_rigs import headless  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default=str(ROOT / "out" / "sample_rig.blend"))
    args = parser.parse_args(argv)
    headless.isolate_user_resources()
    import bpy

    headless.enable_from_source("demoblend_build")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.demoblend.sample_rig_add()
    bpy.ops.demoblend.bone_map_detect()
    rig = bpy.context.view_layer.objects.active
    output = pathlib.Path(args.output).resolve()
    output.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(output))
    print(f"saved '{rig.name}' ({len(rig.data.bones)} bones) to {output}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # skip bpy's static destructors, which can deadlock at exit (bpy 4.5)
