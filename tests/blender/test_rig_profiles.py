"""Bone maps on real armatures: detection per rig naming, storage on the armature, editing, reporting."""

import math
import pathlib
import sys

import pytest

import bpy
from mathutils import Matrix, Vector

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "rig_profiles"))
import rig_specs  # noqa: E402
import rig_variants  # noqa: E402

PN_BVH = ROOT / "tests" / "data" / "pn-gestures" / "pointhere2.bvh"


@pytest.fixture
def bone_map(ext):
    return ext("demoblend_addon.bone_map")


@pytest.fixture
def rp(ext):
    return ext("demoblend_addon.rig_profiles")


@pytest.fixture
def humanoid(ext):
    return ext("demoblend_addon.humanoid")


def _make_active(obj):
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _build_armature(name, table):
    """An armature object from (name, parent, head, tail) rows, left active in Object Mode."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.collection.objects.link(obj)
    _make_active(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    for bone_name, parent, head, tail in table:
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail = head, tail
        if parent is not None:
            bone.parent = data.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _rest(obj):
    return {b.name: (b.matrix_local.copy(), b.length) for b in obj.data.bones}


def _detect(obj):
    """Run the operator on `obj` as the character (as the Rig panel does)."""
    bpy.context.scene.demoblend.armature = obj
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return obj.data.demoblend_bone_map


# -- each rig -------------------------------------------------------------------------------


def test_sample_rig(sample_rig, bone_map, rp, humanoid):
    before = _rest(sample_rig)
    stored = _detect(sample_rig)
    assert stored.profile == "sample"
    assert bone_map.read(sample_rig) == humanoid.BONE_MAP
    assert bone_map.missing_roles(sample_rig) == ()
    assert bone_map.segments(sample_rig) == {}
    assert stored.rest_pose == "T_POSE"
    assert abs(stored.arm_angle) < 1e-6
    assert _rest(sample_rig) == before, "detection never changes the bones"


def test_rigify_metarig(rigify_metarig, bone_map):
    before = _rest(rigify_metarig)
    stored = _detect(rigify_metarig)
    assert stored.profile == "rigify_metarig"
    assert bone_map.missing_roles(rigify_metarig) == ()
    m = bone_map.read(rigify_metarig)
    assert (m["root"], m["spine"], m["neck"], m["head"]) == (
        "spine", ["spine.001", "spine.002", "spine.003"], "spine.004", "spine.006")
    assert (m["clavicle.R"], m["index_01.L"], m["thumb_03.R"]) == ("shoulder.R", "f_index.01.L", "thumb.03.R")
    assert bone_map.segments(rigify_metarig) == {"neck": ("spine.005",)}
    # The metarig's arms are lowered ~28°: an A-pose. Its rolls and rest stay untouched.
    assert stored.rest_pose == "A_POSE"
    assert math.degrees(stored.arm_angle) == pytest.approx(28.0, abs=2.0)
    assert _rest(rigify_metarig) == before


def test_rigify_generated_rig_maps_def_bones(rigify_generated_file, bone_map):
    bpy.ops.wm.open_mainfile(filepath=str(rigify_generated_file))
    rig = bpy.data.objects["rig"]
    assert len(rig.data.bones) > 500
    _make_active(rig)
    stored = _detect(rig)
    assert stored.profile == "rigify_deform"
    assert bone_map.missing_roles(rig) == ()
    m = bone_map.read(rig)
    assert m["spine"] == ["DEF-spine.001", "DEF-spine.002", "DEF-spine.003"]
    assert (m["root"], m["neck"], m["head"]) == ("DEF-spine", "DEF-spine.004", "DEF-spine.006")
    assert (m["upper_arm.L"], m["forearm.L"], m["hand.L"]) == ("DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.L")
    assert (m["index_01.R"], m["thumb_01.L"]) == ("DEF-f_index.01.R", "DEF-thumb.01.L")
    assert all(rig.data.bones[b].use_deform for r, b in m.items() if r != "spine")
    # split bones: the twist segment follows its role
    segments = bone_map.segments(rig)
    assert segments["upper_arm.L"] == ("DEF-upper_arm.L.001",)
    assert segments["forearm.R"] == ("DEF-forearm.R.001",)
    assert stored.rest_pose == "A_POSE"


def test_detection_says_a_generated_rigify_rig_streams_through_its_controls_and_its_org_bones_would_not(
        rigify_generated_file, bone_map):
    bpy.ops.wm.open_mainfile(filepath=str(rigify_generated_file))
    rig = bpy.data.objects["rig"]
    _make_active(rig)
    _detect(rig)
    kind, text = bone_map.how_it_streams(rig)
    assert kind == "CONTROLS" and "controls" in text
    # the ORG- bones are all found by name, but constraints move them and no control set is known
    bpy.context.scene.demoblend.armature = rig
    assert bpy.ops.demoblend.bone_map_detect(profile="rigify_org") == {"FINISHED"}
    kind, text = bone_map.how_it_streams(rig)
    assert kind == "CONSTRAINED" and "ORG-" in text and "follow constraints" in text


def test_mixamo_rig(bone_map):
    rig = _build_armature("Mixamo Character", rig_specs.bone_table(rig_specs.mixamo("mixamorig:")))
    stored = _detect(rig)
    assert stored.profile == "mixamo"
    assert bone_map.missing_roles(rig) == ()
    m = bone_map.read(rig)
    assert m["spine"] == ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"]
    assert (m["upper_arm.L"], m["pinky_03.R"]) == ("mixamorig:LeftArm", "mixamorig:RightHandPinky3")
    assert stored.rest_pose == "T_POSE"


def test_mixamo_names_on_the_sample_rig(sample_rig, bone_map, humanoid):
    """The sample rig renamed as Mixamo names it (mixamorig1: prefix): same bones, same rolls."""
    renames = rig_variants.MIXAMO_NAMES
    for old, new in renames.items():
        sample_rig.data.bones[old].name = f"mixamorig1:{new}"
    stored = _detect(sample_rig)
    assert stored.profile == "mixamo"
    m = bone_map.read(sample_rig)
    expected = {role: ([f"mixamorig1:{renames[b]}" for b in bones] if isinstance(bones, list)
                       else f"mixamorig1:{renames[bones]}") for role, bones in humanoid.BONE_MAP.items()}
    assert m == expected


@pytest.mark.parametrize("name, version, angle", [("unreal_ue4", 4, 45.0), ("unreal_ue5", 5, 40.0)])
def test_unreal_mannequins(bone_map, name, version, angle):
    rig = _build_armature(f"SK_Mannequin_UE{version}", rig_specs.bone_table(rig_specs.unreal(version), angle))
    stored = _detect(rig)
    assert stored.profile == name
    assert bone_map.missing_roles(rig) == ()
    m = bone_map.read(rig)
    assert m["root"] == "pelvis"  # not the ground 'root' bone
    assert len(m["spine"]) == (5 if version == 5 else 3)
    assert (m["forearm.L"], m["index_01.R"]) == ("lowerarm_l", "index_01_r")
    assert stored.rest_pose == "A_POSE"
    assert math.degrees(stored.arm_angle) == pytest.approx(angle, abs=1e-3)
    if version == 5:
        assert bone_map.segments(rig) == {"neck": ("neck_02",)}


def test_cmu_bvh_import_reports_missing_fingers(tmp_path, bone_map, rp):
    path = tmp_path / "02_01.bvh"
    path.write_text(rig_specs.cmu_bvh_text())
    assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.056444) == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    assert rig.type == "ARMATURE" and rig.animation_data.action is not None
    # Missing roles are a WARNING (the operator still finishes and stores the map).
    stored = _detect(rig)
    assert stored.profile == "cmu_bvh"
    missing = bone_map.missing_roles(rig)
    assert set(missing) == set(rp.FINGER_ROLES) - {"index_01.L", "index_01.R", "thumb_01.L", "thumb_01.R"}
    m = bone_map.read(rig)
    assert (m["root"], m["spine"], m["neck"], m["head"]) == ("Hips", ["LowerBack", "Spine", "Spine1"], "Neck", "Head")
    assert (m["hand.L"], m["index_01.L"], m["thumb_01.R"]) == ("LeftHand", "LeftHandIndex1", "RThumb")
    assert bone_map.segments(rig)["neck"] == ("Neck1",)
    assert stored.rest_pose == "T_POSE"


@pytest.mark.skipif(not PN_BVH.exists(), reason="pn-gestures data not present")
def test_perception_neuron_bvh(bone_map):
    assert bpy.ops.import_anim.bvh(filepath=str(PN_BVH), global_scale=0.01) == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    stored = _detect(rig)
    assert stored.profile == "perception_neuron"
    assert bone_map.missing_roles(rig) == ()
    m = bone_map.read(rig)
    assert (m["root"], m["spine"]) == ("Hips", ["Spine", "Spine1", "Spine2", "Spine3"])
    assert (m["hand.R"], m["ring_02.L"]) == ("RightHand", "LeftHandRing2")
    assert stored.rest_pose == "T_POSE"


def test_a_pose_copy_of_the_sample_rig(sample_rig, bone_map):
    copy = sample_rig.copy()
    copy.data = sample_rig.data.copy()
    copy.name = "A-Pose Humanoid"
    bpy.context.collection.objects.link(copy)
    _make_active(copy)
    bpy.ops.object.mode_set(mode="EDIT")
    edit_bones = copy.data.edit_bones
    for side, sign in (("L", 1.0), ("R", -1.0)):
        shoulder = edit_bones[f"upper_arm.{side}"].head.copy()
        # about the shoulder, lowering the arm by 45° (about +Y for the left arm, -Y for the right)
        pivot = Matrix.Translation(shoulder) @ Matrix.Rotation(sign * math.radians(45.0), 4, "Y") \
            @ Matrix.Translation(-shoulder)
        upper_arm = edit_bones[f"upper_arm.{side}"]
        arm = [upper_arm] + list(upper_arm.children_recursive)
        # Compute every new matrix before setting any: moving a parent's tail drags its
        # connected children's heads along.
        matrices = [pivot @ bone.matrix for bone in arm]
        for bone, matrix in zip(arm, matrices):
            bone.matrix = matrix
    bpy.ops.object.mode_set(mode="OBJECT")
    elbow = copy.data.bones["forearm.L"].head_local
    assert elbow.z < 1.3, "the arm was lowered"
    stored = _detect(copy)
    assert stored.profile == "sample"
    assert stored.rest_pose == "A_POSE"
    assert math.degrees(stored.arm_angle) == pytest.approx(45.0, abs=1e-3)
    # the original keeps its own map data and T-pose
    assert _detect(sample_rig).rest_pose == "T_POSE"


def test_rest_pose_measured_in_world_orientation(bone_map):
    """A Y-up armature turned upright by its object (as FBX imports do) is still a T-pose."""
    table = [(n, p, (h[0], h[2], -h[1]), (t[0], t[2], -t[1]))  # Z-up -> Y-up data
             for n, p, h, t in rig_specs.bone_table(rig_specs.mixamo())]
    rig = _build_armature("Y-up", table)
    rig.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    bpy.context.view_layer.update()
    assert _detect(rig).rest_pose == "T_POSE"
    assert Vector(rig.data.bones["mixamorig:LeftArm"].head_local).y > 1.0


# -- storage and editing --------------------------------------------------------------------


def test_map_survives_save_and_reload(sample_rig, bone_map, humanoid, tmp_path):
    _detect(sample_rig)
    bone_map.set_role(sample_rig, "neck", "spine_03")
    expected = {**humanoid.BONE_MAP, "neck": "spine_03"}
    path = tmp_path / "mapped.blend"
    name = sample_rig.name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = bpy.data.objects[name]
    stored = rig.data.demoblend_bone_map
    assert stored.profile == "sample"
    assert stored.rest_pose == "T_POSE"
    assert bone_map.read(rig) == expected
    assert bone_map.has_bone_map(rig.data)


def test_editing_roles(sample_rig, bone_map, ext):
    rig_error = ext("demoblend_addon.rig").RigError
    _detect(sample_rig)
    stored = sample_rig.data.demoblend_bone_map
    # as the panel's prop_search does: set the item's bone
    item = next(i for i in stored.roles if i.role == "hand.L")
    item.bone = "forearm.L"
    assert bone_map.read(sample_rig)["hand.L"] == "forearm.L"
    item.bone = ""
    assert bone_map.missing_roles(sample_rig) == ("hand.L",)
    bone_map.set_role(sample_rig, "hand.L", "hand.L")
    # the spine chain is a list; shortening and lengthening keep the role's place
    bone_map.set_role(sample_rig, "spine", ["spine_02", "spine_03"])
    assert bone_map.read(sample_rig)["spine"] == ["spine_02", "spine_03"]
    bone_map.set_role(sample_rig, "spine", ["spine_01", "spine_02", "spine_03"])
    roles = [i.role for i in stored.roles]
    assert roles[:6] == ["root", "spine", "spine", "spine", "neck", "head"]
    assert bone_map.missing_roles(sample_rig) == ()
    # a renamed bone makes its role missing, it does not follow the rename
    sample_rig.data.bones["head"].name = "skull"
    assert bone_map.missing_roles(sample_rig) == ("head",)
    with pytest.raises(rig_error, match="no bone 'nope'"):
        bone_map.set_role(sample_rig, "head", "nope")
    with pytest.raises(rig_error, match="not a DemoBlend role"):
        bone_map.set_role(sample_rig, "tail", "skull")


def test_spine_add_and_remove_operators(sample_rig, bone_map):
    stored = _detect(sample_rig)
    stored.active_role_index = 3  # the last spine entry
    assert bpy.ops.demoblend.bone_map_spine_edit(action="ADD") == {"FINISHED"}
    assert [i.role for i in stored.roles][1:5] == ["spine"] * 4
    assert stored.active_role_index == 4 and stored.roles[4].bone == ""
    stored.roles[4].bone = "neck"
    assert bone_map.read(sample_rig)["spine"] == ["spine_01", "spine_02", "spine_03", "neck"]
    assert bpy.ops.demoblend.bone_map_spine_edit(action="REMOVE") == {"FINISHED"}
    assert bone_map.read(sample_rig)["spine"] == ["spine_01", "spine_02", "spine_03"]
    assert stored.active_role_index == 3  # the new last spine entry, not the neck after it
    stored.active_role_index = 0  # the root: not a spine entry
    with pytest.raises(RuntimeError, match="Select a spine entry"):
        bpy.ops.demoblend.bone_map_spine_edit(action="REMOVE")
    # down to one entry, which is emptied rather than removed: the role stays listed to assign
    stored.active_role_index = 1
    for _ in range(3):
        assert bpy.ops.demoblend.bone_map_spine_edit(action="REMOVE") == {"FINISHED"}
    assert [i.role for i in stored.roles].count("spine") == 1 and stored.roles[1].bone == ""
    assert "spine" in bone_map.missing_roles(sample_rig)


def test_clear_operator(sample_rig, bone_map):
    _detect(sample_rig)
    assert bpy.ops.demoblend.bone_map_clear() == {"FINISHED"}
    assert not bone_map.has_bone_map(sample_rig)
    assert bone_map.read(sample_rig) == {}
    with pytest.raises(RuntimeError, match="no bone map yet"):
        bpy.ops.demoblend.bone_map_clear()


# -- reporting ------------------------------------------------------------------------------


def test_unknown_rig_is_stored_as_custom_with_every_role_missing(bone_map, rp):
    rig = _build_armature("Tentacle", [("Bone", None, (0, 0, 0), (0, 0, 1)),
                                       ("Bone.001", "Bone", (0, 0, 1), (0, 0, 2))])
    stored = _detect(rig)  # a WARNING, not an error: the roles can be assigned by hand
    assert stored.profile == rp.CUSTOM
    assert bone_map.missing_roles(rig) == rp.ROLES
    assert len(stored.roles) == len(rp.ROLES)
    bone_map.set_role(rig, "root", "Bone")
    assert bone_map.read(rig) == {"root": "Bone"}


def test_missing_roles_after_deleting_bones(sample_rig, bone_map):
    _make_active(sample_rig)
    bpy.ops.object.mode_set(mode="EDIT")
    edit_bones = sample_rig.data.edit_bones
    for name in ("hand.R", "thumb_01.R", "thumb_02.R", "thumb_03.R"):
        edit_bones.remove(edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    _detect(sample_rig)
    assert bone_map.missing_roles(sample_rig) == ("hand.R", "thumb_01.R", "thumb_02.R", "thumb_03.R")


def test_forced_profile(sample_rig):
    stored = sample_rig.data.demoblend_bone_map
    bpy.context.scene.demoblend.armature = sample_rig
    assert bpy.ops.demoblend.bone_map_detect(profile="rigify_metarig") == {"FINISHED"}
    assert stored.profile == "rigify_metarig"


def test_poll_says_why(sample_rig):
    bpy.context.scene.demoblend.armature = None
    bpy.context.view_layer.objects.active = None
    with pytest.raises(RuntimeError, match="Set a DemoBlend character"):
        bpy.ops.demoblend.bone_map_detect()
    _make_active(sample_rig)
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="Leave Edit Mode"):
        bpy.ops.demoblend.bone_map_detect()
    bpy.ops.object.mode_set(mode="OBJECT")
    # no character: the active armature is used
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    assert sample_rig.data.demoblend_bone_map.profile == "sample"


def test_rig_panel_is_a_sub_panel_of_the_main_panel(extension):
    panel = bpy.types.DEMOBLEND_PT_rig
    assert panel.bl_parent_id == "DEMOBLEND_PT_main"
    assert panel.bl_label == "Rig"
    assert hasattr(bpy.types, "DEMOBLEND_UL_bone_roles")


def _draw_rig_panel():
    import ui_layout

    return ui_layout.draw(bpy.types.DEMOBLEND_PT_rig)


def test_rig_panel_draws_the_map_and_the_missing_roles(sample_rig, bone_map, rp):
    log = _draw_rig_panel()
    assert ("operator", "demoblend.bone_map_detect") in log
    assert ("template_list", "roles") not in log  # nothing to list before detection
    _detect(sample_rig)
    bone_map.set_role(sample_rig, "hand.R", "")
    log = _draw_rig_panel()
    assert ("label", "DemoBlend Sample Humanoid") in log
    assert ("prop", "rest_pose") in log and ("template_list", "roles") in log
    assert {("operator property", f"demoblend.bone_map_spine_edit.action={action}")
            for action in ("ADD", "REMOVE")} <= set(log)
    assert any(kind == "label" and f"Missing 1 of {len(rp.ROLES)}" in text for kind, text in log)
    assert ("label", "hand.R") in log
    # one row of the list, as the UIList draws it
    row_log = []
    item = next(i for i in sample_rig.data.demoblend_bone_map.roles if i.role == "head")
    ul = type("UL", (), {})()
    import ui_layout

    bpy.types.DEMOBLEND_UL_bone_roles.draw_item(ul, bpy.context, ui_layout.CheckingLayout(row_log), None, item, 0,
                                                None, "")
    assert row_log == [("label", "head"), ("prop_search", "head")]
    bpy.context.scene.demoblend.armature = None
    bpy.context.view_layer.objects.active = None
    assert _draw_rig_panel() == [("label", "No character armature")]


def test_role_list_filters_by_role(sample_rig):
    stored = _detect(sample_rig)
    ul = type("UL", (), {"filter_name": "hand", "bitflag_filter_item": 1 << 30, "use_filter_invert": False})()
    flags, order = bpy.types.DEMOBLEND_UL_bone_roles.filter_items(ul, bpy.context, stored, "roles")
    shown = [item.role for item, flag in zip(stored.roles, flags) if flag & (1 << 30)]
    assert shown == ["hand.L", "hand.R"] and order == []
