"""`make demo`'s script runs headless and writes a .blend that opens with the rig, the
Actions recorded from the shipped demonstration takes, and the clusters they built: one per
take, its examples marked and trimmed, the pointing cluster shown."""

import json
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

    # the clusters: one per take, named after it, of the gesture its header names
    scene = bpy.context.scene
    clusters = {c.name: c for c in scene.demoblend.clusters}
    assert sorted(clusters) == takes == ["pointing", "pointing_vest", "pouring", "reaching"]
    for take in takes:
        cluster = clusters[take]
        header = _header(ROOT / "sample_rigs" / "takes" / f"{take}.dbtake")
        assert cluster.gesture == header["kind"].upper() and cluster.armature == rigs[0]
        examples = [e.action for e in cluster.examples]
        assert examples == sorted((a for a in recorded if a.name.startswith(take + "_")
                                   and a.name[len(take) + 1:].isdigit()), key=lambda a: a.name)
        assert len(examples) == len(header["demonstrations"]) and cluster.k <= len(examples)
        for action in examples:
            start, end = (int(f) for f in action.frame_range)
            assert action.use_frame_range and 1 <= start <= action.pose_markers["param"].frame <= end
            assert end <= action["demoblend_frames"]  # trimmed inside the recorded span
        assert any(int(a.frame_range[0]) > 1 or int(a.frame_range[1]) < a["demoblend_frames"] for a in examples)
        assert f"cluster {take} ({cluster.gesture.lower()}): {len(examples)} examples, {len(examples)} marked" \
            in run.stdout
    # opened on the pointing cluster: its first example on the rig, its mark on the Timeline
    active = scene.demoblend.clusters[scene.demoblend.active_cluster_index]
    shown = active.examples[active.active_example_index].action
    assert active.name == "pointing" and active.active_example_index == 0
    assert rigs[0].animation_data.action == shown
    assert scene.timeline_markers["param"].frame == shown.pose_markers["param"].frame == scene.frame_current
    assert (scene.frame_start, scene.frame_end) == tuple(int(f) for f in shown.frame_range)
    layout = bpy.data.screens["Layout"]
    assert all(a.spaces.active.show_region_ui for a in layout.areas if a.type == "VIEW_3D")
    assert any(a.type == "DOPESHEET_EDITOR" for a in layout.areas)  # the Timeline, where the mark shows

    # the training stage: bakes toward target Empties, verified in Blender, and what a game gets
    baked = [a for a in bpy.data.actions if a.get("demoblend_target")]
    assert {a["demoblend_baked_cluster"] for a in baked} >= {"reaching", "pointing", "pouring"}
    assert all(a["demoblend_baked_vs_solver_mm"] <= 1.0 and "param" in a.pose_markers for a in baked)
    assert sum(1 for a in baked if a["demoblend_baked_cluster"] == "reaching") >= 114 + 3  # the sphere's batch
    for name in ("poses.png", "coverage.png", "report.md", "gestures.gltf", "gestures.json", "coverage.csv"):
        assert (tmp_path / name).stat().st_size > 0, name
    gltf = json.loads((tmp_path / "gestures.gltf").read_text())
    sidecar = json.loads((tmp_path / "gestures.json").read_text())
    assert len(gltf["animations"]) == len(sidecar["animations"]) >= 7
    report = (tmp_path / "report.md").read_text()
    assert "reaching_reaching_target_1" in report and "batch" in report.lower()


def _header(path):
    """A take file's header metadata, read as the extension reads it."""
    sys.path.insert(0, str(ROOT))
    from demoblend_addon.devices.takefile import read_take

    return read_take(path).header["metadata"]
