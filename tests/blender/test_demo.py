"""`make demo`'s script runs headless and writes a .blend that opens with the rig and the
Actions recorded from the shipped demonstration takes."""

import pathlib
import subprocess
import sys

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_demo_writes_a_blend_with_the_rig(extension, tmp_path):
    output = tmp_path / "demo.blend"
    run = subprocess.run([sys.executable, str(ROOT / "sample_rigs" / "demo.py"), "--output", str(output)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "saved" in run.stdout
    bpy.ops.wm.open_mainfile(filepath=str(output))
    rigs = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert [r.name for r in rigs] == ["DemoBlend Humanoid"]
    assert len(rigs[0].data.bones) == 52
    assert bpy.context.scene.demoblend.armature == rigs[0]
    takes = sorted(p.stem for p in (ROOT / "sample_rigs" / "takes").glob("*.dbtake"))
    assert takes, "the demonstration takes ship with the repository"
    for take in takes:
        assert f"take {take}.dbtake:" in run.stdout
    recorded = [a for a in bpy.data.actions if a.get("demoblend_take_file")]
    assert len(recorded) >= 3 * 12
    assert all(a.use_fake_user and "param" in a.pose_markers for a in recorded)
