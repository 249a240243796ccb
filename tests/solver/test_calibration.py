"""T-pose calibration (eq. 1), mounting offsets, root mapping, spine distribution, JSON."""

import json
import math

import numpy as np
import pytest

from demoblend_addon import humanoid
from solver import SolverError, quat, skeleton_from_bone_table
from solver.calibration import (
    Calibration, apply_mounting_offset, average_pose, calibrate, heading, local_channels, map_frame,
    mounting_offset, scale_factor, shoulder_point, tracked_bones,
)
from solver.spine import SpineChain, distribute_spine

RIG = skeleton_from_bone_table(*humanoid.bone_table())
BONES = tracked_bones(humanoid.BONE_MAP)
UP = np.array([0.0, 0.0, 1.0])


def _performer_skeleton(body_scale=1.1, arm_scale=1.08):
    """A performer of other proportions: taller overall, arms longer still (scaled about the
    shoulders), so hands stay at shoulder height in the T-pose."""
    names, parents, heads, tails, rolls = humanoid.bone_table()
    heads = [np.array(h) * body_scale for h in heads]
    tails = [np.array(t) * body_scale for t in tails]
    arm = ("upper_arm", "forearm", "hand", "thumb", "index", "middle", "ring", "pinky")
    for i, name in enumerate(names):
        base, _, side = name.partition(".")
        if side and base.startswith(arm):
            sign = 1.0 if side == "L" else -1.0
            shoulder = np.array([sign * 0.17, 0.0, 1.42]) * body_scale
            heads[i] = shoulder + arm_scale * (heads[i] - shoulder)
            tails[i] = shoulder + arm_scale * (tails[i] - shoulder)
    return skeleton_from_bone_table(names, parents, heads, tails, rolls)


PERFORMER = _performer_skeleton()
# How each tracker sits on its body part (tracker rotation = bone rotation · offset⁻¹).
STRAPS = {
    "spine": quat.from_axis_angle([0.3, -1.0, 0.2], 2.1),
    "head": quat.from_axis_angle([1.0, 0.4, 0.0], -0.9),
    "hand.L": quat.from_axis_angle([0.0, 1.0, 1.0], 1.3),
    "hand.R": quat.from_axis_angle([1.0, 0.0, -0.5], 0.4),
}
# Where the performer stands in the capture space: turned 70 degrees, off the origin.
STANCE_ROT = quat.from_axis_angle(UP, math.radians(70.0))
STANCE_POS = np.array([1.3, -0.4, 0.0])


def _trackers(pose, translations=None, stance_rot=STANCE_ROT, stance_pos=STANCE_POS):
    """Tracker samples (capture space) of the performer in a pose: each tracker sits on the
    head of its bone, turned by its strap."""
    pos, rot = PERFORMER.fk(pose, translations)
    out = {}
    for part, bone in BONES.items():
        j = PERFORMER.index(bone)
        world_pos = quat.rotate(stance_rot, pos[..., j, :]) + stance_pos
        world_rot = quat.multiply(stance_rot, rot[..., j, :])
        out[part] = (world_pos, quat.multiply(world_rot, quat.conjugate(STRAPS[part])))
    return out


@pytest.fixture(scope="module")
def calibration():
    return calibrate(RIG, BONES, _trackers(PERFORMER.rest_pose()))


def test_eq1_scale_factors(calibration):
    perf_pos, _ = PERFORMER.fk(PERFORMER.rest_pose())
    rig_pos, _ = RIG.fk(RIG.rest_pose())
    p = shoulder_point(perf_pos[PERFORMER.index("hand.L")], perf_pos[PERFORMER.index("hand.R")])
    pv = shoulder_point(rig_pos[RIG.index("hand.L")], rig_pos[RIG.index("hand.R")])
    for part in ("hand.L", "hand.R", "head"):
        e = perf_pos[PERFORMER.index(BONES[part])]
        ev = rig_pos[RIG.index(BONES[part])]
        expected = np.linalg.norm(ev - pv) / np.linalg.norm(e - p)
        assert calibration.scale_factors[part] == pytest.approx(expected, rel=1e-12)
    # the performer is bigger, arms more so
    assert calibration.scale_factors["hand.L"] < calibration.scale_factors["head"] < 1.0
    assert calibration.scale_factors["hand.L"] == pytest.approx(calibration.scale_factors["hand.R"], rel=1e-12)
    assert scale_factor([2.0, 0, 0], [0, 0, 0], [0, 1.0, 0], [0, 0, 0]) == 2.0


def test_scaled_hands_land_on_the_rig_at_t_pose(calibration):
    mapped = map_frame(calibration, _trackers(PERFORMER.rest_pose()))
    rig_pos, rig_rot = RIG.fk(RIG.rest_pose())
    for part in ("hand.L", "hand.R", "head"):
        assert np.allclose(mapped.positions[part], rig_pos[RIG.index(BONES[part])], atol=1e-9)
    root = RIG.index(BONES["spine"])
    assert np.allclose(mapped.root_position, rig_pos[root], atol=1e-9)
    assert quat.angle_between(mapped.root_rotation, rig_rot[root]) < 1e-6


def test_mounting_offsets_give_the_rig_bone_rotations(calibration):
    tpose = _trackers(PERFORMER.rest_pose())
    mapped = map_frame(calibration, tpose)
    _, rig_rot = RIG.fk(RIG.rest_pose())
    for part in ("spine", "head", "hand.L", "hand.R"):
        assert quat.angle_between(mapped.rotations[part], rig_rot[RIG.index(BONES[part])]) < 1e-6
    # the performer turns a hand by G (world): the rig's hand turns by the same G, seen in
    # the rig's space
    pose = PERFORMER.rest_pose()
    g_local = quat.from_axis_angle([0.2, 1.0, 0.3], 0.8)
    pose[PERFORMER.index("hand.L")] = g_local
    moved = map_frame(calibration, _trackers(pose))
    _, perf_rot = PERFORMER.fk(PERFORMER.rest_pose())
    _, perf_rot_moved = PERFORMER.fk(pose)
    j = PERFORMER.index("hand.L")
    g_world = quat.multiply(perf_rot_moved[j], quat.conjugate(perf_rot[j]))
    a = np.array(calibration.alignment_rotation)
    g_rig = quat.multiply(quat.multiply(a, quat.multiply(STANCE_ROT, g_world)),
                          quat.conjugate(quat.multiply(a, STANCE_ROT)))
    expected = quat.multiply(g_rig, rig_rot[RIG.index("hand.L")])
    assert quat.angle_between(moved.rotations["hand.L"], expected) < 1e-6
    # the offset helpers invert each other
    t = quat.normalize(np.random.default_rng(0).normal(size=(5, 4)))
    b = quat.normalize(np.random.default_rng(1).normal(size=(5, 4)))
    assert np.allclose(np.abs(np.sum(apply_mounting_offset(t, mounting_offset(t, b)) * b, axis=-1)), 1.0)


def test_tracker_and_rig_point_offsets():
    # Hand markers sit 6 cm off the wrist (in the tracker's frame); the head tracker is on
    # glasses, in front of and above the head bone's head, matched to an eye point on the rig.
    marker = {"hand.L": np.array([0.0, 0.06, 0.01]), "hand.R": np.array([0.02, -0.05, 0.0])}
    eyes_rig = {"head": (0.0, 0.1, 0.08)}       # in the rig's head bone frame (+Z: the face)
    eyes_perf = 1.1 * np.array(eyes_rig["head"])  # the performer is 1.1 times the rig

    def trackers(pose):
        samples = _trackers(pose)
        _, rot = PERFORMER.fk(pose)
        for part in ("hand.L", "hand.R"):
            position, rotation = samples[part]
            samples[part] = (position + quat.rotate(rotation, marker[part]), rotation)
        position, rotation = samples["head"]
        j = PERFORMER.index("head")
        samples["head"] = (position + quat.rotate(quat.multiply(STANCE_ROT, rot[j]), eyes_perf), rotation)
        return samples

    offsets = {part: -m for part, m in marker.items()}   # tracker -> wrist
    cal = calibrate(RIG, BONES, trackers(PERFORMER.rest_pose()), tracker_point_offsets=offsets,
                    rig_point_offsets=eyes_rig)
    rig_pos, _ = RIG.fk(RIG.rest_pose())
    mapped = map_frame(cal, trackers(PERFORMER.rest_pose()))
    for part in ("hand.L", "hand.R", "head"):
        assert np.allclose(mapped.positions[part], rig_pos[RIG.index(BONES[part])], atol=1e-9)
    # eq. 1 measured between the eye points
    perf_pos, perf_rot = PERFORMER.fk(PERFORMER.rest_pose())
    p = shoulder_point(perf_pos[PERFORMER.index("hand.L")], perf_pos[PERFORMER.index("hand.R")])
    pv = shoulder_point(rig_pos[RIG.index("hand.L")], rig_pos[RIG.index("hand.R")])
    eye = perf_pos[PERFORMER.index("head")] + quat.rotate(perf_rot[PERFORMER.index("head")], eyes_perf)
    eye_v = rig_pos[RIG.index("head")] + quat.rotate(RIG.fk(RIG.rest_pose())[1][RIG.index("head")], eyes_rig["head"])
    assert cal.scale_factors["head"] == pytest.approx(np.linalg.norm(eye_v - pv) / np.linalg.norm(eye - p), rel=1e-9)
    # a turned hand: the mapped wrist is the scaled wrist, whatever the marker does
    pose = PERFORMER.rest_pose()
    pose[PERFORMER.index("forearm.L")] = quat.from_axis_angle([0.0, 0.0, 1.0], -1.0)
    pose[PERFORMER.index("hand.L")] = quat.from_axis_angle([1.0, 0.5, 0.0], 0.9)
    moved = map_frame(cal, trackers(pose))
    wrist = PERFORMER.fk(pose)[0][PERFORMER.index("hand.L")]
    a = np.array(cal.alignment_rotation)
    expected = pv + cal.scale_factors["hand.L"] * quat.rotate(quat.multiply(a, STANCE_ROT), wrist - p)
    assert np.allclose(moved.positions["hand.L"], expected, atol=1e-9)
    back = Calibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    assert back == cal


def test_root_follows_the_spine_tracker_position_and_heading(calibration):
    # The performer turns 90 degrees in place (about the spine) and steps 0.5 m sideways.
    turn = quat.from_axis_angle(UP, math.pi / 2)
    perf_pos, _ = PERFORMER.fk(PERFORMER.rest_pose())
    hips = perf_pos[PERFORMER.index("hips")]
    pivot = np.array([hips[0], hips[1], 0.0])
    step = np.array([0.5, 0.0, 0.0])
    stance_rot = quat.multiply(STANCE_ROT, turn)
    stance_pos = STANCE_POS + quat.rotate(STANCE_ROT, pivot - quat.rotate(turn, pivot) + step)
    moved = map_frame(calibration, _trackers(PERFORMER.rest_pose(), stance_rot=stance_rot, stance_pos=stance_pos))
    rig_pos, rig_rot = RIG.fk(RIG.rest_pose())
    root = RIG.index("hips")
    a = np.array(calibration.alignment_rotation)
    step_rig = calibration.root_scale * quat.rotate(quat.multiply(a, STANCE_ROT), step)
    assert np.allclose(moved.root_position, rig_pos[root] + step_rig, atol=1e-9)
    assert quat.angle_between(moved.root_rotation, quat.multiply(turn, rig_rot[root])) < 1e-6
    # the hands, still in a T-pose, turned with the body about the rig's root
    for part in ("hand.L", "hand.R"):
        rig_hand = rig_pos[RIG.index(BONES[part])]
        expected = rig_pos[root] + step_rig + quat.rotate(turn, rig_hand - rig_pos[root])
        assert np.allclose(moved.positions[part], expected, atol=1e-9)


def test_a_take_maps_at_once_as_frame_by_frame(calibration):
    # (frames, ...) arrays broadcast; one frame at a time takes the float-tuple path
    rng = np.random.default_rng(17)
    n = 20
    pose = np.tile(PERFORMER.rest_pose(), (n, 1, 1))
    for name in ("hips", "spine_02", "neck", "head", "upper_arm.L", "forearm.R", "hand.L", "hand.R"):
        pose[:, PERFORMER.index(name)] = quat.from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 1.0, n))
    samples = _trackers(pose)
    batch = map_frame(calibration, samples)
    assert batch.positions["hand.L"].shape == (n, 3) and batch.root_rotation.shape == (n, 4)
    for i in range(n):
        one = map_frame(calibration, {k: (p[i], q[i]) for k, (p, q) in samples.items()})
        assert np.allclose(one.root_position, batch.root_position[i], atol=1e-12)
        assert np.allclose(one.root_rotation, batch.root_rotation[i], atol=1e-12)
        assert np.allclose(one.shoulder_point, batch.shoulder_point[i], atol=1e-12)
        for part in ("hand.L", "hand.R", "head"):
            assert np.allclose(one.positions[part], batch.positions[part][i], atol=1e-12)
        for part in ("spine", "head", "hand.L", "hand.R"):
            assert np.allclose(one.rotations[part], batch.rotations[part][i], atol=1e-12)


def test_heading_only_keeps_the_root_upright_and_crouch_is_scaled(calibration):
    pose = PERFORMER.rest_pose()
    pose[PERFORMER.index("hips")] = quat.from_axis_angle([1.0, 0.0, 0.0], 0.4)   # pelvis tilt
    translations = np.zeros((PERFORMER.n_joints, 3))
    translations[PERFORMER.index("hips")] = [0.0, -0.2, 0.0]     # crouch (the hips bone points up)
    mapped = map_frame(calibration, _trackers(pose, translations))
    rig_pos, rig_rot = RIG.fk(RIG.rest_pose())
    root = RIG.index("hips")
    assert quat.angle_between(mapped.root_rotation, rig_rot[root]) < 1e-6
    perf_hips_drop = PERFORMER.fk(pose, translations)[0][PERFORMER.index("hips")] - \
        PERFORMER.fk(PERFORMER.rest_pose())[0][PERFORMER.index("hips")]
    drop = (mapped.root_position - rig_pos[root]) @ UP
    assert drop == pytest.approx(calibration.root_scale * perf_hips_drop @ UP, abs=1e-9)
    assert drop < -0.1
    full = Calibration.from_dict({**calibration.to_dict(), "heading_only": False})
    tilted = map_frame(full, _trackers(pose, translations))
    assert quat.angle_between(tilted.root_rotation, rig_rot[root]) == pytest.approx(0.4, abs=1e-6)


def test_rig_t_pose_other_than_rest():
    # An A-pose rig is calibrated in a T-pose given as pose channels.
    names, parents, heads, tails, rolls = humanoid.bone_table()
    a_rig_table = [list(x) for x in (names, parents, heads, tails, rolls)]
    for i, name in enumerate(names):
        base, _, side = name.partition(".")
        if side and base in ("upper_arm", "forearm", "hand"):
            sign = 1.0 if side == "L" else -1.0
            shoulder = np.array([sign * 0.17, 0.0, 1.42])
            r = quat.from_axis_angle([0.0, sign, 0.0], math.radians(40.0))
            a_rig_table[2][i] = tuple(shoulder + quat.rotate(r, np.array(heads[i]) - shoulder))
            a_rig_table[3][i] = tuple(shoulder + quat.rotate(r, np.array(tails[i]) - shoulder))
    a_rig = skeleton_from_bone_table(*a_rig_table)
    t_pose = a_rig.rest_pose()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        j = a_rig.index(f"upper_arm.{side}")
        _, rot = a_rig.fk(a_rig.rest_pose())
        lift = quat.from_axis_angle([0.0, -sign, 0.0], math.radians(40.0))   # world lift
        t_pose[j] = quat.multiply(quat.multiply(quat.conjugate(rot[j]), lift), rot[j])
    cal = calibrate(a_rig, BONES, _trackers(PERFORMER.rest_pose()), rig_rotations=t_pose)
    mapped = map_frame(cal, _trackers(PERFORMER.rest_pose()))
    t_pos, _ = a_rig.fk(t_pose)
    assert np.allclose(mapped.positions["hand.L"], t_pos[a_rig.index("hand.L")], atol=1e-9)
    assert np.allclose(t_pos[a_rig.index("hand.L")], RIG.fk(RIG.rest_pose())[0][RIG.index("hand.L")], atol=1e-9)


def test_a_live_frame_end_to_end(calibration):
    # tracker samples -> root, spine, both arms on the rig: the head and hands land on the
    # mapped targets (the documented order of a live frame)
    from solver.ik import ArmChain
    from solver.ik_scalar import solve_arm

    rng = np.random.default_rng(23)
    spine = SpineChain.from_bone_map(RIG, humanoid.BONE_MAP)
    arms = {s: ArmChain.from_bone_map(RIG, humanoid.BONE_MAP, s) for s in ("L", "R")}
    root = RIG.index(BONES["spine"])
    reached = 0
    for _ in range(10):
        perf = PERFORMER.rest_pose()
        for name in ("hips", "spine_01", "spine_02", "neck", "head"):
            perf[PERFORMER.index(name)] = quat.from_axis_angle(rng.normal(size=3), rng.uniform(0, 0.3))
        for side in "LR":
            perf[PERFORMER.index(f"upper_arm.{side}")] = quat.from_axis_angle(rng.normal(size=3), rng.uniform(0, 1.0))
            perf[PERFORMER.index(f"forearm.{side}")] = quat.from_axis_angle([0, 0, 1], rng.uniform(-1.5, 0))
        mapped = map_frame(calibration, _trackers(perf))
        pose = RIG.rest_pose()
        translations = np.zeros((RIG.n_joints, 3))
        translations[root], pose[root] = local_channels(RIG, root, mapped.root_position, mapped.root_rotation)
        pose = distribute_spine(spine, pose, mapped.rotations["head"])
        solutions = {}
        for side, chain in arms.items():
            part = f"hand.{side}"
            solutions[side] = solve_arm(chain, pose, mapped.positions[part], mapped.rotations[part], translations)
            solutions[side].write(pose)
        pos, rot = RIG.fk(pose, translations)
        assert np.allclose(pos[root], mapped.root_position, atol=1e-9)
        assert quat.angle_between(rot[RIG.index("head")], mapped.rotations["head"]) < 1e-6
        for side, chain in arms.items():
            part = f"hand.{side}"
            assert quat.angle_between(rot[chain.hand], mapped.rotations[part]) < 1e-6
            if solutions[side].reached:
                assert np.allclose(pos[chain.hand], mapped.positions[part], atol=1e-6)
            reached += solutions[side].reached
    # the rig's spine bends unlike the performer's, so a stretched arm may fall short: the
    # paper's "closest possible solution"
    assert reached >= 14


# -- spine distribution ---------------------------------------------------------------------


def _spine_case(seed, n=50):
    rng = np.random.default_rng(seed)
    pose = np.tile(RIG.rest_pose(), (n, 1, 1))
    pose[:, RIG.index("hips")] = quat.from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 0.6, n))
    pose[:, RIG.index("spine_02")] = quat.from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 0.6, n))
    _, rot = RIG.fk(pose)
    head_target = quat.multiply(quat.from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 1.5, n)),
                                rot[:, RIG.index("head")])
    return pose, head_target


@pytest.mark.parametrize("include_neck", [False, True])
def test_spine_distribution_gives_the_exact_head_and_equal_shares(include_neck):
    chain = SpineChain.from_bone_map(RIG, humanoid.BONE_MAP, include_neck=include_neck)
    pose, head_target = _spine_case(4)
    out = distribute_spine(chain, pose, head_target)
    _, rot = RIG.fk(out)
    err = quat.multiply(quat.conjugate(rot[:, chain.head]), head_target)
    assert np.max(2 * np.arcsin(np.clip(np.linalg.norm(err[:, 1:], axis=-1), 0, 1))) < 1e-9
    # equal shares: every spine joint turns by the same angle about the same world axis
    angles = quat.to_axis_angle(out[:, list(chain.spine)])[1]
    assert np.allclose(angles, angles[:, :1], atol=1e-9)
    world_axes = []
    for j in chain.spine:
        frame = quat.multiply(rot[:, RIG.parents[j]], RIG.rest_rotations[j])
        axis, _ = quat.to_axis_angle(out[:, j])
        world_axes.append(quat.rotate(frame, axis))
    for axis in world_axes[1:]:
        assert np.allclose(axis, world_axes[0], atol=1e-9)
    # with the whole rotation in the spine, the head itself is left unturned
    assert np.max(quat.to_axis_angle(out[:, chain.head])[1]) < 1e-9
    # untouched joints stay as they were
    others = [j for j in range(RIG.n_joints) if j not in chain.spine and j != chain.head]
    assert np.array_equal(out[:, others], pose[:, others])


def test_spine_share_leaves_the_rest_to_the_head():
    chain = SpineChain.from_bone_map(RIG, humanoid.BONE_MAP, include_neck=False, share=0.5)
    pose, head_target = _spine_case(8, n=10)
    out = distribute_spine(chain, pose, head_target)
    _, rot = RIG.fk(out)
    assert np.allclose(np.abs(np.sum(rot[:, chain.head] * head_target, axis=-1)), 1.0, atol=1e-12)
    full = distribute_spine(SpineChain.from_bone_map(RIG, humanoid.BONE_MAP, include_neck=False), pose, head_target)
    half_angles = quat.to_axis_angle(out[:, list(chain.spine)])[1]
    full_angles = quat.to_axis_angle(full[:, list(chain.spine)])[1]
    assert np.allclose(half_angles, 0.5 * full_angles, atol=1e-9)
    one = distribute_spine(chain, pose[0], head_target[0])
    assert np.allclose(one, out[0])


# -- helpers, records, bad input -------------------------------------------------------------


def test_local_channels_invert_fk():
    rng = np.random.default_rng(6)
    pose = np.tile(RIG.rest_pose(), (1, 1))
    translations = np.zeros((RIG.n_joints, 3))
    world_pos = np.array([0.3, -0.2, 0.9])
    world_rot = quat.normalize(rng.normal(size=4))
    loc, q = local_channels(RIG, "hips", world_pos, world_rot)
    pose[0] = q
    translations[0] = loc
    pos, rot = RIG.fk(pose, translations)
    assert np.allclose(pos[0], world_pos) and quat.angle_between(rot[0], world_rot) < 1e-6
    # a child bone, given its parent's transform
    j = RIG.index("spine_02")
    parent = RIG.parents[j]
    loc, q = local_channels(RIG, j, world_pos, world_rot, pos[parent], rot[parent])
    pose[j] = q
    translations[j] = loc
    pos, rot = RIG.fk(pose, translations)
    assert np.allclose(pos[j], world_pos) and quat.angle_between(rot[j], world_rot) < 1e-6
    with pytest.raises(SolverError, match="has a parent"):
        local_channels(RIG, j, world_pos, world_rot)
    # a batch of root transforms equals one at a time
    many_pos = rng.normal(size=(6, 3))
    many_rot = quat.normalize(rng.normal(size=(6, 4)))
    locs, rots = local_channels(RIG, "hips", many_pos, many_rot)
    for i in range(6):
        loc, q = local_channels(RIG, "hips", many_pos[i], many_rot[i])
        assert np.allclose(loc, locs[i], atol=1e-12) and np.allclose(q, rots[i], atol=1e-12)


def test_heading_and_average_pose():
    yaw = quat.from_axis_angle(UP, 0.7)
    tilt = quat.from_axis_angle([1.0, 0.0, 0.0], 0.3)
    assert quat.angle_between(heading(quat.multiply(yaw, tilt)), yaw) < 0.05
    assert quat.angle_between(heading(yaw), yaw) < 1e-7
    rng = np.random.default_rng(3)
    q = quat.from_axis_angle([0.0, 0.0, 1.0], 0.5 + 0.01 * rng.normal(size=20))
    q[::2] *= -1.0  # the same rotations on the other hemisphere
    p, mean_q = average_pose(rng.normal(size=(20, 3)) * 0.001 + [1, 2, 3], q)
    assert np.allclose(p, [1, 2, 3], atol=1e-3)
    assert quat.angle_between(mean_q, quat.from_axis_angle([0, 0, 1], 0.5)) < 0.01


def test_json_round_trip(calibration):
    text = json.dumps(calibration.to_dict())
    back = Calibration.from_dict(json.loads(text))
    assert back == calibration
    samples = _trackers(PERFORMER.rest_pose())
    assert np.allclose(map_frame(back, samples).positions["hand.R"], map_frame(calibration, samples).positions["hand.R"])


def test_bad_input_is_named(calibration):
    tpose = _trackers(PERFORMER.rest_pose())
    with pytest.raises(SolverError, match="no sample for the 'head' tracker"):
        calibrate(RIG, BONES, {k: v for k, v in tpose.items() if k != "head"})
    with pytest.raises(SolverError, match="'hand.X' is not in the skeleton"):
        calibrate(RIG, {**BONES, "hand.L": "hand.X"}, tpose)
    together = dict(tpose)
    together["hand.L"] = tpose["hand.R"]
    with pytest.raises(SolverError, match="T-pose"):
        calibrate(RIG, BONES, together)
    bad = dict(tpose)
    bad["hand.R"] = (np.array([np.nan, 0.0, 1.0]), tpose["hand.R"][1])
    with pytest.raises(SolverError, match="'hand.R' is not finite"):
        calibrate(RIG, BONES, bad)
    data = calibration.to_dict()
    with pytest.raises(SolverError, match="missing root_scale"):
        Calibration.from_dict({k: v for k, v in data.items() if k != "root_scale"})
    with pytest.raises(SolverError, match="newer"):
        Calibration.from_dict({**data, "version": 99})
    with pytest.raises(SolverError, match="scale factor of 'head'"):
        Calibration.from_dict({**data, "scale_factors": {**data["scale_factors"], "head": -1.0}})
    with pytest.raises(SolverError, match="'spine' tracker"):
        map_frame(calibration, {"head": tpose["head"]})
    with pytest.raises(SolverError, match="not above head"):
        SpineChain(RIG, ("thigh.L",), "head")
    with pytest.raises(SolverError, match="not a finite quaternion"):
        distribute_spine(SpineChain.from_bone_map(RIG, humanoid.BONE_MAP), RIG.rest_pose(), [np.nan, 0, 0, 0])


def test_the_shoulder_point_leans_with_the_trunk(calibration):
    """The whole performer leaning 30 degrees forward about the hips (a stiff bow, the arms
    held in their T-pose): p follows the shoulders down and forward, so each hand's target is
    the T-pose target leaned about the rig's root, and the root itself turns with the spine
    tracker (its full orientation by default)."""
    assert calibration.trunk_axis and calibration.head_shoulder_offset
    rest = map_frame(calibration, _trackers(PERFORMER.rest_pose()))
    pose = PERFORMER.rest_pose()
    bow = quat.from_axis_angle([1.0, 0.0, 0.0], math.radians(30.0))     # the top toward -Y, the front
    pose[PERFORMER.index("hips")] = quat.multiply(quat.conjugate(PERFORMER.rest_rotations[0]),
                                                  quat.multiply(bow, PERFORMER.rest_rotations[0]))
    full = Calibration.from_dict({**calibration.to_dict(), "heading_only": False})
    leaned = map_frame(full, _trackers(pose))
    root = leaned.root_position
    for part in ("hand.L", "hand.R"):
        expected = root + quat.rotate(bow, rest.positions[part] - rest.root_position)
        # the rig's hips-to-shoulder height differs from the performer's scaled one: a few mm
        assert np.linalg.norm(leaned.positions[part] - expected) < 0.01, part
    # the same frame with the shoulder point held upright (an old calibration) lands far off
    upright = Calibration.from_dict({**full.to_dict(), "trunk_axis": [], "head_shoulder_offset": []})
    stiff = map_frame(upright, _trackers(pose))
    assert np.linalg.norm(stiff.positions["hand.L"] - leaned.positions["hand.L"]) > 0.01
    # one frame and a batch agree
    batch = map_frame(full, {k: (np.array([p, p]), np.array([q, q])) for k, (p, q) in _trackers(pose).items()})
    assert np.allclose(batch.positions["hand.R"][1], leaned.positions["hand.R"], atol=1e-12)
    assert np.allclose(batch.shoulder_point[0], leaned.shoulder_point, atol=1e-12)


def test_calibration_round_trips_its_trunk_and_checks_fields(calibration):
    data = json.loads(json.dumps(calibration.to_dict()))
    again = Calibration.from_dict(data)
    assert again.trunk_axis == pytest.approx(calibration.trunk_axis)
    assert again.head_shoulder_offset == pytest.approx(calibration.head_shoulder_offset)
    # calibrations stored before these fields existed still load (p then stays upright)
    old = {k: v for k, v in data.items() if k not in ("trunk_axis", "head_shoulder_offset", "tpose_checks")}
    assert Calibration.from_dict(old).trunk_axis == ()
    with pytest.raises(SolverError, match="trunk_axis"):
        Calibration.from_dict({**data, "trunk_axis": [0.0, 0.0, 0.0]})
