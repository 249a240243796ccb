"""The solver's role tree of a rig and the way back onto its real bones, without bpy.

Rigs with bones above the root, twist segments inside the limbs and twist helpers beside
them: a pose solved on the role tree, written back through `RoleSkeleton.to_rig` and run
through the real rig's own forward kinematics, puts every role bone where the solver put
it (the root, the hands exactly), and the twist is shared along the limb.
"""

import pathlib
import sys

import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import rig_variants  # noqa: E402

from demoblend_addon import humanoid  # noqa: E402
from tests.support.extension_layout import import_core  # noqa: E402

rs = import_core("demoblend_addon.role_skeleton")
solver = import_core("solver")
quat = import_core("solver.quat")


def _rig(bones):
    names, parents, heads, tails, rolls = rig_variants.table(bones)
    skeleton = solver.skeleton_from_bone_table(names, parents, heads, tails, rolls)
    parent_names = [None if p < 0 else skeleton.names[p] for p in skeleton.parents]
    return skeleton, parent_names


def _random_pose(skeleton, rng, spread=0.6):
    axes = rng.normal(size=(skeleton.n_joints, 3))
    angles = rng.uniform(-spread, spread, size=skeleton.n_joints)
    rotations = quat.from_axis_angle(axes / np.linalg.norm(axes, axis=1, keepdims=True), angles)
    translations = np.zeros((skeleton.n_joints, 3))
    translations[0] = rng.normal(scale=0.2, size=3)
    return rotations, translations


def _angle(a, b):
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)))


def test_the_sample_rig_is_its_own_role_tree():
    skeleton, parents = _rig(humanoid.bones())
    roles = rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, humanoid.BONE_MAP)
    assert roles.pass_through and roles.skeleton.names[0] == "hips"
    rotations, translations = _random_pose(roles.skeleton, np.random.default_rng(1))
    rig_rotations, rig_locations = roles.to_rig(rotations, translations)
    want = roles.skeleton.fk(rotations, translations)
    got = skeleton.fk(rig_rotations, rig_locations)
    index = [skeleton.index(n) for n in roles.skeleton.names]
    assert np.allclose(got[0][index], want[0], atol=1e-9)


@pytest.mark.parametrize("variant", ["unreal_style", "split_limbs"])
def test_a_pose_on_the_role_tree_lands_on_the_real_bones(variant):
    bones, bone_map = getattr(rig_variants, variant)()
    skeleton, parents = _rig(bones)
    roles = rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, bone_map)
    assert not roles.pass_through
    assert roles.skeleton.parents[roles.skeleton.index(bone_map["root"])] == -1, "the root has no parent there"
    rng = np.random.default_rng(7)
    for _ in range(5):
        rotations, translations = _random_pose(roles.skeleton, rng)
        want_pos, want_rot = roles.skeleton.fk(rotations, translations)
        rig_rotations, rig_locations = roles.to_rig(rotations, translations)
        got_pos, got_rot = skeleton.fk(rig_rotations, rig_locations)
        for j, name in enumerate(roles.skeleton.names):
            k = skeleton.index(name)
            assert np.linalg.norm(got_pos[k] - want_pos[j]) < 1e-9, name
            if name not in (bone_map["upper_arm.L"], bone_map["upper_arm.R"], bone_map["forearm.L"],
                            bone_map["forearm.R"]) or variant == "unreal_style":
                assert _angle(got_rot[k], want_rot[j]) < 1e-4, name
        root = skeleton.index("root")
        assert np.allclose(rig_rotations[root], quat.IDENTITY) and np.allclose(rig_locations[root], 0.0), \
            "the bone above the root keeps its rest"


def test_twist_segments_and_helpers_share_the_limb_twist():
    for variant, segment in (("split_limbs", "forearm.L.001"), ("unreal_style", "lowerarm_twist_01_l")):
        bones, bone_map = getattr(rig_variants, variant)()
        skeleton, parents = _rig(bones)
        roles = rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, bone_map)
        sk = roles.skeleton
        rotations = sk.rest_pose()
        hand = sk.index(bone_map["hand.L"])
        axis, _source = sk.bone_axis(sk.index(bone_map["forearm.L"]))
        # the hand turned 80° about the forearm (pronation), in the forearm's frame
        rotations[hand] = quat.from_axis_angle(quat.rotate(quat.conjugate(sk.rest_rotations[hand]), axis),
                                               np.radians(80.0))
        rig_rotations, rig_locations = roles.to_rig(rotations, np.zeros((sk.n_joints, 3)))
        _pos, got_rot = skeleton.fk(rig_rotations, rig_locations)
        rest_rot = skeleton.fk(skeleton.rest_pose())[1]
        forearm = skeleton.index(bone_map["forearm.L"])
        twist = _angle(got_rot[skeleton.index(segment)], rest_rot[skeleton.index(segment)])
        assert twist == pytest.approx(40.0, abs=0.5), f"{variant}: the segment takes half of the hand's twist"
        assert _angle(got_rot[forearm], rest_rot[forearm]) < 1e-4
        assert _angle(got_rot[skeleton.index(bone_map["hand.L"])], rest_rot[skeleton.index(bone_map["hand.L"])]) \
            == pytest.approx(80.0, abs=1e-4)


def test_with_segments_the_upper_arm_keeps_its_swing_and_the_segment_half_its_twist():
    bones, bone_map = rig_variants.split_limbs()
    skeleton, parents = _rig(bones)
    roles = rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, bone_map)
    sk = roles.skeleton
    rotations = sk.rest_pose()
    upper = sk.index("upper_arm.L")
    rotations[upper] = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(60.0))  # about its own axis
    rig_rotations, _loc = roles.to_rig(rotations, np.zeros((sk.n_joints, 3)))
    assert _angle(rig_rotations[skeleton.index("upper_arm.L")], quat.IDENTITY) < 1e-4
    assert _angle(rig_rotations[skeleton.index("upper_arm.L.001")], quat.IDENTITY) == pytest.approx(30.0, abs=1e-4)


def test_a_map_naming_bones_the_rig_lacks_is_refused():
    skeleton, parents = _rig(humanoid.bones())
    broken = dict(humanoid.BONE_MAP, head="no_such_bone")
    with pytest.raises(solver.SolverError, match="no_such_bone"):
        rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, broken)


@pytest.mark.parametrize("variant", ["unreal_style", "split_limbs", "sample"])
def test_reading_a_rig_pose_back_gives_the_solved_pose(variant):
    bones, bone_map = (humanoid.bones(), humanoid.BONE_MAP) if variant == "sample" else getattr(rig_variants, variant)()
    skeleton, parents = _rig(bones)
    roles = rs.RoleSkeleton(skeleton.names, parents, skeleton.rest_matrices, bone_map)
    rotations, translations = _random_pose(roles.skeleton, np.random.default_rng(11))
    back_rotations, back_translations = roles.from_rig(*roles.to_rig(rotations, translations))
    want = roles.skeleton.fk(rotations, translations)
    got = roles.skeleton.fk(back_rotations, back_translations)
    assert np.allclose(got[0], want[0], atol=1e-9)
    hands = [roles.skeleton.index(bone_map[f"hand.{s}"]) for s in "LR"]
    assert np.all(_angle(got[1][hands], want[1][hands]) < 1e-4)


@pytest.mark.parametrize("facing_deg, forward", [(0.0, (0, -1, 0)), (90.0, (1, 0, 0)), (180.0, (0, 1, 0)),
                                                 (-90.0, (-1, 0, 0))])
def test_the_way_a_rig_faces_is_found_from_its_shoulders(facing_deg, forward):
    adapter = import_core("demoblend_addon.mapping_adapter")
    skeleton, parents = _rig(humanoid.bones())
    turn = np.eye(4)
    c, s = np.cos(np.radians(facing_deg)), np.sin(np.radians(facing_deg))
    turn[:2, :2] = [[c, -s], [s, c]]
    roles = rs.RoleSkeleton(skeleton.names, parents, turn @ skeleton.rest_matrices, humanoid.BONE_MAP)
    assert np.allclose(adapter.rig_forward(roles.skeleton, humanoid.BONE_MAP), forward, atol=1e-6)
    # and the relaxed arms hang below the shoulders, out to the side, whichever way it faces
    arms = adapter.relaxed_arms(roles.skeleton, humanoid.BONE_MAP, forward)
    rotations = roles.skeleton.rest_pose()
    for joints in arms.values():
        for j, q in joints.items():
            rotations[j] = q
    positions, _r = roles.skeleton.fk(rotations)
    for side in "LR":
        shoulder = positions[roles.skeleton.index(f"upper_arm.{side}")]
        hand = positions[roles.skeleton.index(f"hand.{side}")]
        assert hand[2] < shoulder[2] - 0.4
        assert np.dot(hand - shoulder, np.asarray(forward, float)) > 0.0, "the elbow bends forward"
