"""The sample humanoid: reproducible, the documented size and names, saved and reloaded."""

import math

import numpy as np
import pytest

import bpy


def _rest_table(obj):
    return sorted(
        (b.name, b.parent.name if b.parent else "", tuple(np.round(b.head_local, 6)),
         tuple(np.round(b.tail_local, 6)), b.use_connect)
        for b in obj.data.bones)


def test_rig_dimensions_and_orientation(ext, sample_rig):
    bones = sample_rig.data.bones
    tops = max(max(b.head_local.z, b.tail_local.z) for b in bones)
    assert tops == pytest.approx(1.75, abs=1e-6)
    assert min(min(b.head_local.z, b.tail_local.z) for b in bones) >= 0.0
    # T-pose: the left arm points along +X, the right along -X; the face looks down -Y.
    assert bones["hand.L"].head_local.x > 0.6 and bones["hand.R"].head_local.x < -0.6
    assert bones["toe.L"].tail_local.y < bones["foot.L"].head_local.y
    assert len(bones) == 52
    humanoid = ext("demoblend_addon.humanoid")
    for role, bone in humanoid.BONE_MAP.items():
        for name in ([bone] if isinstance(bone, str) else bone):
            assert name in bones, f"role {role}: bone {name} missing"


def test_rig_is_reproducible_and_survives_save_reload(ext, sample_rig, tmp_path):
    first = _rest_table(sample_rig)
    first_name = sample_rig.name
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    second = bpy.context.view_layer.objects.active
    second_name = second.name
    assert second_name != first_name and _rest_table(second) == first
    path = str(tmp_path / "rig.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)  # invalidates every Python reference to old data
    assert _rest_table(bpy.data.objects[first_name]) == first
    assert bpy.context.scene.demoblend.armature == bpy.data.objects[second_name]


def test_operator_refuses_outside_object_mode(ext, sample_rig):
    bpy.ops.object.mode_set(mode="POSE")
    assert not bpy.ops.demoblend.sample_rig_add.poll()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert bpy.ops.demoblend.sample_rig_add.poll()


def test_build_script_writes_the_same_rig(ext, sample_rig, tmp_path):
    import pathlib
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parents[2]
    output = tmp_path / "sample_rig.blend"
    run = subprocess.run([sys.executable, str(root / "sample_rigs" / "build_sample_rig.py"), "--output", str(output)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    expected = _rest_table(sample_rig)
    bpy.ops.wm.open_mainfile(filepath=str(output))
    rig = bpy.data.objects["DemoBlend Humanoid"]
    assert _rest_table(rig) == expected
    assert rig.data.demoblend_bone_map.profile == "sample"


def test_main_panel_draws_the_character_and_its_takes(ext, sample_rig):
    import ui_layout

    log = ui_layout.draw(bpy.types.DEMOBLEND_PT_main)
    assert ("prop", "armature") in log
    assert "52 bones" in ui_layout.labels(log)
    assert "No takes recorded yet" in ui_layout.labels(log)
    bpy.context.scene.demoblend.armature = None
    log = ui_layout.draw(bpy.types.DEMOBLEND_PT_main)
    assert ("operator", "demoblend.sample_rig_add") in log


def test_the_body_mesh_deforms_with_the_armature(ext, sample_rig):
    body = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent == sample_rig)
    assert any(m.type == "ARMATURE" and m.object == sample_rig for m in body.modifiers)
    assert {g.name for g in body.vertex_groups} == {b.name for b in sample_rig.data.bones}
    hand = sample_rig.pose.bones["hand.R"]
    group = body.vertex_groups["hand.R"].index
    vertex = next(v for v in body.data.vertices if any(g.group == group for g in v.groups))
    rest = body.matrix_world @ vertex.co
    offset = (sample_rig.matrix_world @ hand.matrix).inverted() @ rest  # the vertex in the hand's frame
    # lift the right arm 60° and bend the elbow
    from mathutils import Quaternion
    sample_rig.pose.bones["upper_arm.R"].rotation_quaternion = Quaternion((0.0, 1.0, 0.0), math.radians(60.0))
    sample_rig.pose.bones["forearm.R"].rotation_quaternion = Quaternion((0.0, 0.0, 1.0), math.radians(40.0))
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = body.evaluated_get(depsgraph)
    moved = evaluated.matrix_world @ evaluated.data.vertices[vertex.index].co
    expected = sample_rig.matrix_world @ hand.matrix @ offset
    assert (moved - expected).length < 0.003, "the vertex near the right hand follows the hand"
    assert (moved - rest).length > 0.2, "and the hand really moved"
