"""Rig profile detection from bone names alone, in a process without bpy."""

import json
import pathlib
import re
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import rig_specs  # noqa: E402

from demoblend_addon import humanoid  # noqa: E402
from solver import body  # noqa: E402
from tests.support.extension_layout import import_core  # noqa: E402

# rig_profiles reads the role vocabulary from the solver (..solver.body), as installed
rp = import_core("demoblend_addon.rig_profiles")

RIGIFY = json.loads((HERE / "data" / "rigify_human.json").read_text())
PN_GESTURES = HERE.parent / "data" / "pn-gestures"


def _names_parents(pairs):
    return [n for n, _ in pairs], dict(pairs)


def _sample():
    return [b[0] for b in humanoid.bones()], {b[0]: b[1] for b in humanoid.bones()}


# -- the role vocabulary ----------------------------------------------------------------------


def test_roles_are_the_sample_rigs_bone_map_roles():
    assert rp.ROLES == tuple(humanoid.BONE_MAP)
    assert len(rp.ROLES) == 4 + 2 * 4 + 2 * 3 + 2 * 15
    assert rp.CHAIN_ROLES == {"spine"}


def test_the_roles_are_the_solvers_vocabulary():
    # one definition: the profiles, the solver and the bone map speak the same roles
    assert (rp.ROLES, rp.SIDES, rp.FINGERS, rp.ARM_ROLES) == (body.ROLES, body.SIDES, body.FINGERS, body.ARM_ROLES)


def test_module_never_imports_bpy():
    root = HERE.parents[1]
    code = ("import sys; sys.path.insert(0, '.'); from tests.support.extension_layout import import_core; "
            "import_core('demoblend_addon.rig_profiles'); assert 'bpy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], cwd=root, check=True)


def test_every_profile_maps_only_known_roles():
    for profile in rp.PROFILES.values():
        assert set(profile.roles) <= set(rp.ROLES), profile.name
        assert {"root", "spine", "neck", "head"} <= set(profile.roles), profile.name


# -- each naming is detected ----------------------------------------------------------------


def test_sample_rig_maps_exactly_its_bone_map():
    detection = rp.detect(*_sample())
    assert detection.profile == "sample"
    assert detection.bone_map == humanoid.BONE_MAP
    assert detection.missing_roles == ()
    assert detection.score == 1.0
    assert detection.segments == {}


def test_rigify_metarig():
    detection = rp.detect(*_names_parents(RIGIFY["metarig"]))
    assert detection.profile == "rigify_metarig"
    assert detection.missing_roles == ()
    m = detection.bone_map
    assert (m["root"], m["spine"], m["neck"], m["head"]) == (
        "spine", ["spine.001", "spine.002", "spine.003"], "spine.004", "spine.006")
    assert (m["clavicle.L"], m["upper_arm.R"], m["hand.L"]) == ("shoulder.L", "upper_arm.R", "hand.L")
    assert (m["thumb_01.L"], m["index_03.R"], m["pinky_02.L"]) == ("thumb.01.L", "f_index.03.R", "f_pinky.02.L")
    # spine.005 is the upper neck: a segment of the neck role, between it and the head
    assert detection.segments == {"neck": ("spine.005",)}


def test_rigify_generated_rig_maps_deform_bones_and_twist_segments():
    detection = rp.detect(*_names_parents(RIGIFY["generated"]))
    assert detection.profile == "rigify_deform"
    assert detection.missing_roles == ()
    m = detection.bone_map
    assert all(b.startswith("DEF-") for r, b in m.items() if r != "spine")
    assert m["spine"] == ["DEF-spine.001", "DEF-spine.002", "DEF-spine.003"]
    assert (m["root"], m["neck"], m["head"]) == ("DEF-spine", "DEF-spine.004", "DEF-spine.006")
    # split bones: the role is the first segment, the twist segment is listed after it
    assert m["upper_arm.L"] == "DEF-upper_arm.L" and m["forearm.R"] == "DEF-forearm.R"
    assert detection.segments["upper_arm.L"] == ("DEF-upper_arm.L.001",)
    assert detection.segments["forearm.R"] == ("DEF-forearm.R.001",)
    assert detection.segments["neck"] == ("DEF-spine.005",)
    assert "clavicle.L" not in detection.segments  # DEF-upper_arm hangs off ORG-shoulder, not DEF-shoulder
    assert "constraints" in detection.note


def test_rigify_generated_rig_org_bones_on_request():
    names, parents = _names_parents(RIGIFY["generated"])
    detection = rp.detect(names, parents, profile="rigify_org")
    assert detection.missing_roles == ()
    assert detection.bone_map["spine"] == ["ORG-spine.001", "ORG-spine.002", "ORG-spine.003"]
    assert (detection.bone_map["hand.L"], detection.bone_map["thumb_01.R"]) == ("ORG-hand.L", "ORG-thumb.01.R")
    # automatic detection prefers the deform bones (they are what the mesh follows)
    assert rp.detect(names, parents).profile == "rigify_deform"


@pytest.mark.parametrize("name", sorted(rig_specs.SPECS))
def test_each_naming_is_detected(name):
    names, parents = rig_specs.names_and_parents(rig_specs.SPECS[name]())
    detection = rp.detect(names, parents)
    assert detection.profile == name
    if name == "cmu_bvh":
        # one finger segment and a thumb per hand: every other finger role is missing
        assert detection.missing_body_roles == ()
        assert set(detection.missing_roles) == set(rp.FINGER_ROLES) - {
            "index_01.L", "index_01.R", "thumb_01.L", "thumb_01.R"}
    else:
        assert detection.missing_roles == ()


def test_names_mapped_as_each_tool_names_them():
    def detect(spec):
        return rp.detect(*rig_specs.names_and_parents(spec)).bone_map

    m = detect(rig_specs.mixamo())
    assert m["spine"] == ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"]
    assert (m["clavicle.L"], m["forearm.R"], m["index_03.L"]) == (
        "mixamorig:LeftShoulder", "mixamorig:RightForeArm", "mixamorig:LeftHandIndex3")
    m = detect(rig_specs.unreal(4))
    assert (m["root"], m["spine"], m["forearm.L"], m["thumb_02.R"]) == (
        "pelvis", ["spine_01", "spine_02", "spine_03"], "lowerarm_l", "thumb_02_r")
    m = detect(rig_specs.unreal(5))
    assert m["spine"] == [f"spine_0{i}" for i in range(1, 6)]
    assert (m["neck"], m["index_01.L"]) == ("neck_01", "index_01_l")  # not the metacarpal
    m = detect(rig_specs.cmu())
    assert (m["spine"], m["neck"], m["index_01.R"], m["thumb_01.L"]) == (
        ["LowerBack", "Spine", "Spine1"], "Neck", "RightHandIndex1", "LThumb")
    m = detect(rig_specs.perception_neuron())
    assert (m["root"], m["spine"], m["middle_01.L"]) == ("Hips", ["Spine", "Spine1", "Spine2", "Spine3"],
                                                         "LeftHandMiddle1")


def test_second_neck_bones_are_neck_segments():
    for spec, expected in ((rig_specs.unreal(5), ("neck_02",)), (rig_specs.cmu(), ("Neck1",))):
        assert rp.detect(*rig_specs.names_and_parents(spec)).segments["neck"] == expected


@pytest.mark.skipif(not PN_GESTURES.exists(), reason="pn-gestures data not present")
def test_perception_neuron_bvh_joint_names():
    text = (PN_GESTURES / "pointhere2.bvh").read_text()
    names = re.findall(r"^\s*(?:ROOT|JOINT)\s+(\S+)", text, re.MULTILINE)
    detection = rp.detect(names)  # names only: the spine comes from the templates
    assert detection.profile == "perception_neuron"
    assert detection.missing_roles == ()
    assert detection.bone_map["spine"] == ["Spine", "Spine1", "Spine2", "Spine3"]


# -- prefixes, case, look-alikes ------------------------------------------------------------


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "mixamorig12:", "Character1:", "mixamorig_", ""])
def test_mixamo_prefixes(prefix):
    names, parents = rig_specs.names_and_parents(rig_specs.mixamo(prefix))
    detection = rp.detect(names, parents)
    assert detection.profile == "mixamo"
    assert detection.missing_roles == ()
    assert detection.bone_map["hand.L"] == f"{prefix}LeftHand"


@pytest.mark.parametrize("case", [str.lower, str.upper])
def test_letter_case_does_not_matter(case):
    for name in ("mixamo", "unreal_ue4", "unreal_ue5", "perception_neuron"):
        names, parents = rig_specs.names_and_parents(rig_specs.SPECS[name]())
        renamed = {n: case(n) for n in names}
        detection = rp.detect([renamed[n] for n in names],
                              {renamed[n]: (renamed[p] if p else None) for n, p in parents.items()})
        assert detection.profile == name
        assert detection.missing_body_roles == ()
        assert detection.bone_map["hand.R"] == renamed[rp.detect(names).bone_map["hand.R"]]


def test_mixamo_without_prefix_or_end_bones_is_not_perception_neuron():
    spec = rig_specs.mixamo("")
    spec["extras"] = []
    side = spec["side"]
    spec["side"] = lambda s: {**side(s), "leg": side(s)["leg"][:3],
                              "fingers": {f: c[:3] for f, c in side(s)["fingers"].items()}}
    assert rp.detect(*rig_specs.names_and_parents(spec)).profile == "mixamo"


def test_ue4_and_ue5_told_apart_both_ways():
    assert rp.detect(*rig_specs.names_and_parents(rig_specs.unreal(4))).profile == "unreal_ue4"
    assert rp.detect(*rig_specs.names_and_parents(rig_specs.unreal(5))).profile == "unreal_ue5"
    # names only (no hierarchy) too
    assert rp.detect(rig_specs.names_and_parents(rig_specs.unreal(5))[0]).profile == "unreal_ue5"


def test_hierarchy_extends_the_spine_chain_beyond_the_naming():
    names, parents = _sample()
    # a fourth spine bone the sample naming does not know, between spine_03 and the neck
    names = names + ["spine_04"]
    parents = {**parents, "spine_04": "spine_03", "neck": "spine_04"}
    detection = rp.detect(names, parents)
    assert detection.profile == "sample"
    assert detection.bone_map["spine"] == ["spine_01", "spine_02", "spine_03", "spine_04"]
    assert rp.detect(names).bone_map["spine"] == ["spine_01", "spine_02", "spine_03"]


# -- missing roles, custom rigs, forced profiles --------------------------------------------


def test_missing_roles_are_reported():
    names, parents = rig_specs.names_and_parents(rig_specs.mixamo())
    dropped = {"mixamorig:RightHand", "mixamorig:Neck"} | {n for n in names if "LeftHandPinky" in n}
    kept = [n for n in names if n not in dropped]
    detection = rp.detect(kept, {n: parents[n] for n in kept})
    assert detection.profile == "mixamo"
    assert set(detection.missing_roles) == {"neck", "hand.R", "pinky_01.L", "pinky_02.L", "pinky_03.L"}
    assert detection.missing_body_roles == ("neck", "hand.R")
    assert list(detection.missing_roles) == [r for r in rp.ROLES if r in detection.missing_roles]
    assert detection.score == pytest.approx((len(rp.ROLES) - 5) / len(rp.ROLES))
    # without the neck, the hierarchy chain is unknown: the spine comes from the names
    assert detection.bone_map["spine"] == ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"]


def test_unknown_naming_is_custom_with_every_role_missing():
    names = ["Bone"] + [f"Bone.{i:03d}" for i in range(1, 30)] + ["head"]
    detection = rp.detect(names)
    assert detection.profile == rp.CUSTOM
    assert detection.bone_map == {}
    assert detection.missing_roles == rp.ROLES
    assert detection.score == 0.0
    assert rp.detect([]).profile == rp.CUSTOM


def test_forced_profile():
    names, parents = _sample()
    forced = rp.detect(names, parents, profile="rigify_metarig")
    assert forced.profile == "rigify_metarig"
    assert forced.bone_map["upper_arm.L"] == "upper_arm.L"
    assert "root" in forced.missing_roles
    with pytest.raises(KeyError, match="unknown rig profile 'nope'"):
        rp.detect(names, profile="nope")


def test_describe_missing_groups_fingers():
    text = rp.describe_missing(["neck", "hand.R"] + [f"middle_0{k}.{s}" for s in "LR" for k in (1, 2, 3)]
                               + ["ring_02.L", "ring_03.L"])
    assert text == "neck, hand.R, middle_01-03.L/R, ring_02-03.L"
    assert rp.describe_missing(["thumb_01.L", "thumb_03.L"]) == "thumb_01,03.L"
    assert rp.describe_missing([f"r{i}" for i in range(20)], limit=3) == "r0, r1, r2, and 17 more"


def test_profile_labels():
    assert rp.profile_label("mixamo") == "Mixamo"
    assert rp.profile_label(rp.CUSTOM).startswith("Custom")
    assert rp.detect(*_sample()).label == "DemoBlend Sample Humanoid"


# -- rest pose ------------------------------------------------------------------------------


def test_arm_angle():
    assert rp.arm_angle_deg((0, 0, 1), (1, 0, 1)) == pytest.approx(0.0)
    assert rp.arm_angle_deg((0, 0, 1), (1, 0, 0)) == pytest.approx(45.0)
    assert rp.arm_angle_deg((0, 0, 1), (-1, 0, 2)) == pytest.approx(-45.0)
    # Y-up data
    assert rp.arm_angle_deg((0, 1, 0), (1, 0, 0), up=(0, 1, 0)) == pytest.approx(45.0)
    with pytest.raises(ValueError):
        rp.arm_angle_deg((0, 0, 1), (0, 0, 1))


@pytest.mark.parametrize("angle, kind", [(0, rp.T_POSE), (-10, rp.T_POSE), (15, rp.T_POSE), (28, rp.A_POSE),
                                         (45, rp.A_POSE), (85, rp.OTHER_POSE), (-60, rp.OTHER_POSE)])
def test_classify_rest_pose(angle, kind):
    table = rig_specs.bone_table(rig_specs.unreal(5), arm_angle_deg=angle)
    heads = {b[0]: b[2] for b in table}
    arms = [(heads[f"upperarm_{s}"], heads[f"lowerarm_{s}"]) for s in "lr"]
    pose = rp.classify_rest_pose(arms)
    assert pose.kind == kind
    assert pose.arm_angle_deg == pytest.approx(angle, abs=1e-6)


def test_classify_rest_pose_without_arms_is_unknown():
    pose = rp.classify_rest_pose([])
    assert pose.kind == rp.UNKNOWN_POSE


def test_sample_rig_rest_pose_is_t_pose():
    entries = {e[0]: e for e in humanoid.bones()}
    arms = [(entries[f"upper_arm.{s}"][2], entries[f"forearm.{s}"][2]) for s in "LR"]
    assert rp.classify_rest_pose(arms).kind == rp.T_POSE
