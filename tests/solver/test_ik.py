"""Analytic arm IK: reach, exact hand orientation, torso avoidance, closest pose, continuity,
and independence from the rig's rest pose (T / A) and bone rolls."""

import math

import numpy as np
import pytest

from demoblend_addon import humanoid
from solver import SolverError, quat, skeleton_from_bone_table
from solver.body import SIDES
from solver.ik import ArmChain, TorsoCapsule, segment_distance, solve_arm_batch
from solver.ik_scalar import _segment_distance_scalar, solve_arm
PARENT_BONES = ("hips", "spine_01", "spine_02", "spine_03", "neck", "clavicle.L", "clavicle.R")


# -- rigs -----------------------------------------------------------------------------------


def _table(arm_down=0.0, arm_rolls=None, hand_offset=None, elbow_bend=0.0):
    """The sample rig's bone table, its arms rotated down by `arm_down` (rad) about the
    shoulder (an A-pose), with extra rolls on the arm bones, optionally the hand's head
    moved off the forearm's tail (an unconnected hand), and the forearm bent forward by
    `elbow_bend` (rad; negative bends it backwards) in the rest pose."""
    entries = humanoid.bones()
    arm_prefixes = ("upper_arm", "forearm", "hand", "thumb", "index", "middle", "ring", "pinky")
    out = []
    for name, parent, head, tail, roll in entries:
        base, _, side = name.partition(".")
        head, tail = np.array(head, float), np.array(tail, float)
        if side and base.startswith(arm_prefixes):
            sign = 1.0 if side == "L" else -1.0
            if elbow_bend and base != "upper_arm":
                elbow = np.array([sign * 0.45, 0.0, 1.42])
                bend = quat.from_axis_angle([0.0, 0.0, -sign], elbow_bend)
                head = elbow + quat.rotate(bend, head - elbow)
                tail = elbow + quat.rotate(bend, tail - elbow)
            shoulder = np.array([sign * 0.17, 0.0, 1.42])
            rot = quat.from_axis_angle([0.0, sign * 1.0, 0.0], arm_down)
            head = shoulder + quat.rotate(rot, head - shoulder)
            tail = shoulder + quat.rotate(rot, tail - shoulder)
            if arm_rolls and base in arm_rolls:
                roll = roll + sign * arm_rolls[base]
            if hand_offset is not None and base == "hand":
                shift = np.array(hand_offset) * np.array([sign, 1.0, 1.0])
                head, tail = head + shift, tail + shift
        out.append((name, parent, tuple(head), tuple(tail), roll))
    names = [e[0] for e in out]
    index = {n: i for i, n in enumerate(names)}
    parents = [-1 if e[1] is None else index[e[1]] for e in out]
    return names, parents, [e[2] for e in out], [e[3] for e in out], [e[4] for e in out]


SKELETON = skeleton_from_bone_table(*humanoid.bone_table())
RIGS = {
    "t_pose": SKELETON,
    "a_pose": skeleton_from_bone_table(*_table(arm_down=math.radians(45.0))),
    "rolled": skeleton_from_bone_table(*_table(arm_rolls={"upper_arm": 0.8, "forearm": -1.3, "hand": 2.4})),
    "bent_elbow": skeleton_from_bone_table(*_table(elbow_bend=math.radians(20.0), arm_down=math.radians(10.0))),
    "hyperextended_elbow": skeleton_from_bone_table(*_table(elbow_bend=math.radians(-12.0))),
    "a_pose_rolled_unconnected": skeleton_from_bone_table(*_table(
        arm_down=math.radians(30.0), arm_rolls={"upper_arm": -2.0, "forearm": 0.6, "hand": -0.4},
        hand_offset=(0.0, 0.01, 0.005))),
}


def _chain(skeleton, side, **options):
    return ArmChain.from_bone_map(skeleton, humanoid.BONE_MAP, side, **options)


def _random_rotations(rng, n, max_angle):
    axes = rng.normal(size=(n, 3))
    return quat.from_axis_angle(axes, rng.uniform(0.0, max_angle, n))


def _random_parent_poses(rng, skeleton, n, max_angle=0.35):
    """Poses with the spine, neck and clavicles turned at random (the arms' parents)."""
    pose = np.tile(quat.IDENTITY, (n, skeleton.n_joints, 1))
    for name in PARENT_BONES:
        pose[:, skeleton.index(name)] = _random_rotations(rng, n, max_angle)
    return pose


def _rotation_error(a, b):
    """Angle (rad) between unit quaternions, accurate near zero (arccos is not)."""
    rel = quat.multiply(quat.conjugate(a), b)
    return 2.0 * np.arcsin(np.clip(np.linalg.norm(rel[..., 1:], axis=-1), 0.0, 1.0))


def _reachable_targets(rng, chain, pose):
    """Wrist targets well inside the reach sphere of each pose's shoulder."""
    pos, _ = chain.skeleton.fk(pose)
    shoulder = pos[:, chain.upper_arm]
    a, b = chain.upper_length, chain.lower_length
    direction = rng.normal(size=shoulder.shape)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    dist = rng.uniform(abs(a - b) + 0.03, a + b - 0.005, len(shoulder))
    return shoulder + direction * dist[:, None]


# -- reach and orientation --------------------------------------------------------------------


@pytest.mark.parametrize("rig", sorted(RIGS))
@pytest.mark.parametrize("side", SIDES)
def test_reaches_random_targets_with_exact_hand_orientation(rig, side):
    skeleton = RIGS[rig]
    rng = np.random.default_rng(7 + SIDES.index(side))
    chain = _chain(skeleton, side)
    n = 200
    pose = _random_parent_poses(rng, skeleton, n)
    targets = _reachable_targets(rng, chain, pose)
    hand_rotations = quat.normalize(rng.normal(size=(n, 4)))
    solved = solve_arm_batch(chain, pose, targets, hand_rotations, sequence=False)
    assert np.all(solved.reached)
    pos, rot = skeleton.fk(solved.pose(pose))
    assert np.max(np.linalg.norm(pos[:, chain.hand] - targets, axis=-1)) < 1e-6
    assert np.max(_rotation_error(rot[:, chain.hand], hand_rotations)) < 1e-9
    assert np.allclose(pos[:, chain.forearm], solved.elbow_position, atol=1e-9)
    # the parents were only read
    untouched = [j for j in range(skeleton.n_joints) if j not in chain.bones]
    assert np.array_equal(solved.pose(pose)[:, untouched], pose[:, untouched])


@pytest.mark.parametrize("side", SIDES)
def test_locations_of_the_parents_and_the_upper_arm_are_followed(side):
    rng = np.random.default_rng(31)
    chain = _chain(RIGS["rolled"], side)
    skeleton = chain.skeleton
    n = 40
    pose = _random_parent_poses(rng, skeleton, n)
    translations = np.zeros((n, skeleton.n_joints, 3))
    for name in ("hips", "spine_02", f"clavicle.{side}", f"upper_arm.{side}"):
        translations[:, skeleton.index(name)] = rng.normal(size=(n, 3)) * 0.03
    pos, _ = skeleton.fk(pose, translations)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    targets = pos[:, chain.upper_arm] + 0.4 * direction
    hand_rotations = quat.normalize(rng.normal(size=(n, 4)))
    batch = solve_arm_batch(chain, pose, targets, hand_rotations, translations, sequence=False)
    solved_pos, _ = skeleton.fk(batch.pose(pose), translations)
    assert np.all(batch.reached)
    assert np.max(np.linalg.norm(solved_pos[:, chain.hand] - targets, axis=-1)) < 1e-9
    for i in range(0, n, 7):
        one = solve_arm(chain, pose[i], targets[i], hand_rotations[i], translations[i])
        assert np.allclose(one.rotations, batch.rotations[i], rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("evidence", [{}, {"hand_swivel_weight": 1.0, "swivel_distance_gain": 1.0}])
@pytest.mark.parametrize("side", SIDES)
def test_single_pose_path_equals_batch(side, evidence):
    rng = np.random.default_rng(3)
    chain = _chain(SKELETON, side, **evidence)
    n = 60
    pose = _random_parent_poses(rng, SKELETON, n)
    targets = _reachable_targets(rng, chain, pose)
    targets[::5] += rng.normal(size=targets[::5].shape)  # some out of reach
    hand_rotations = quat.normalize(rng.normal(size=(n, 4)))
    batch = solve_arm_batch(chain, pose, targets, hand_rotations, sequence=False)
    for i in range(n):
        one = solve_arm(chain, pose[i], targets[i], hand_rotations[i])
        # equal to rounding; where nothing clears the torso, to the 1-D search's resolution
        tol = 1e-12 if batch.clearance[i] >= 0.0 else 1e-5
        assert np.allclose(one.rotations, batch.rotations[i], rtol=0.0, atol=tol)
        assert one.swivel_angle == pytest.approx(batch.swivel_angle[i], abs=tol)
        assert one.reached == batch.reached[i]
        assert np.allclose(one.elbow_position, batch.elbow_position[i], rtol=0.0, atol=tol)
        assert one.clearance == pytest.approx(batch.clearance[i], abs=tol)


def test_hand_keeps_its_local_rotation_without_an_orientation_target():
    chain = _chain(SKELETON, "L")
    pose = SKELETON.rest_pose()
    hand_local = quat.from_axis_angle([0.3, 1.0, -0.2], 0.7)
    pose[chain.hand] = hand_local
    target = SKELETON.fk(pose)[0][chain.upper_arm] + np.array([0.25, -0.3, -0.1])
    solved = solve_arm(chain, pose, target)
    assert solved.reached
    assert _rotation_error(solved.rotations[2], hand_local) < 1e-12


def test_straight_rest_arm_is_recovered_with_the_rest_swivel():
    # T-pose, wrist on its rest position: a swivel of +90 degrees puts the elbow behind the
    # arm (the rest hinge), so the solution is the rest pose up to the reach margin.
    chain = _chain(SKELETON, "L")
    rest = SKELETON.rest_pose()
    pos, rot = SKELETON.fk(rest)
    solved = solve_arm(chain, rest, pos[chain.hand], rot[chain.hand], swivel=math.pi / 2, avoid_torso=False)
    assert np.max(_rotation_error(solved.rotations, quat.IDENTITY)) < 1e-4


@pytest.mark.parametrize("rig", ["a_pose", "rolled", "bent_elbow", "hyperextended_elbow"])
@pytest.mark.parametrize("side", SIDES)
def test_rest_pose_and_rolls_do_not_change_the_world_solution(rig, side):
    # The rigs differ only in how the arm bones rest and roll (same lengths), so the solved
    # arm must be the same in the world: same elbows, bone directions and hinge. A rest
    # elbow bent forward gives the hinge the straight arm gets from anatomy; one bent
    # backwards is not taken for a hinge.
    rng = np.random.default_rng(11)
    n = 100
    pose = _random_parent_poses(rng, SKELETON, n)
    base = _chain(SKELETON, side)
    other = _chain(RIGS[rig], side)
    targets = _reachable_targets(rng, base, pose)
    hand_rotations = quat.normalize(rng.normal(size=(n, 4)))
    a = solve_arm_batch(base, pose, targets, hand_rotations)
    b = solve_arm_batch(other, pose, targets, hand_rotations)
    assert np.allclose(a.elbow_position, b.elbow_position, atol=1e-9)
    _, rot_a = SKELETON.fk(a.pose(pose))
    _, rot_b = RIGS[rig].fk(b.pose(pose))
    hinge_a = quat.rotate(rot_a[:, base.upper_arm], base.elbow_axis)
    hinge_b = quat.rotate(rot_b[:, other.upper_arm], other.elbow_axis)
    assert np.allclose(hinge_a, hinge_b, atol=1e-9)
    for bone in (base.upper_arm, base.forearm):   # same indices on both rigs
        y_a = quat.rotate(rot_a[:, bone], [0.0, 1.0, 0.0])
        y_b = quat.rotate(rot_b[:, bone], [0.0, 1.0, 0.0])
        assert np.allclose(y_a, y_b, atol=1e-9)
    assert np.max(_rotation_error(rot_b[:, other.hand], hand_rotations)) < 1e-9


@pytest.mark.parametrize("side", SIDES)
def test_elbow_bends_about_the_rig_hinge(side):
    # The forearm's rotation relative to the upper arm is a bend about the hinge followed by
    # a twist about the forearm: the hinge stays perpendicular to the arm plane and the
    # elbow never hyperextends.
    rng = np.random.default_rng(5)
    chain = _chain(RIGS["rolled"], side)
    skeleton = chain.skeleton
    n = 100
    pose = _random_parent_poses(rng, skeleton, n)
    targets = _reachable_targets(rng, chain, pose)
    solved = solve_arm_batch(chain, pose, targets, quat.normalize(rng.normal(size=(n, 4))))
    pos, rot = skeleton.fk(solved.pose(pose))
    upper = pos[:, chain.forearm] - pos[:, chain.upper_arm]
    lower = pos[:, chain.hand] - pos[:, chain.forearm]
    hinge = quat.rotate(rot[:, chain.upper_arm], chain.elbow_axis)
    plane = np.cross(upper, lower)
    plane /= np.linalg.norm(plane, axis=-1, keepdims=True)
    assert np.allclose(np.sum(hinge * plane, axis=-1), 1.0, atol=1e-9)


# -- torso avoidance --------------------------------------------------------------------------


def _capsule_points(chain, pose):
    pos, rot = chain.skeleton.fk(pose)
    cap = chain.torso
    bottom = pos[..., cap.bottom_joint, :] + quat.rotate(rot[..., cap.bottom_joint, :], cap.bottom_offset)
    top = pos[..., cap.top_joint, :] + quat.rotate(rot[..., cap.top_joint, :], cap.top_offset)
    return bottom, top


def _sampled_clearance(chain, pose, solved):
    """Distance of the tested arm segments from the capsule axis, by dense sampling."""
    pos, _ = chain.skeleton.fk(solved.pose(pose))
    bottom, top = _capsule_points(chain, pose)
    s, e, w = pos[:, chain.upper_arm], pos[:, chain.forearm], pos[:, chain.hand]
    t = np.linspace(0.0, 1.0, 201)[None, :, None]
    arm = np.concatenate((s[:, None] + (0.2 + 0.8 * t) * (e - s)[:, None],
                          e[:, None] + 0.85 * t * (w - e)[:, None]), axis=1)
    axis = bottom[:, None] + t * (top - bottom)[:, None]
    d = np.linalg.norm(arm[:, :, None, :] - axis[:, None, :, :], axis=-1)
    return d.min(axis=(1, 2)) - chain.torso.radius


@pytest.mark.parametrize("side", SIDES)
def test_elbow_and_forearm_swing_out_of_the_torso(side):
    # Targets in front of the chest and across the body, where the default low elbow would
    # put the forearm into the torso.
    rng = np.random.default_rng(21)
    chain = _chain(SKELETON, side)
    sign = 1.0 if side == "L" else -1.0
    n = 120
    pose = _random_parent_poses(rng, SKELETON, n, max_angle=0.15)
    targets = np.column_stack((sign * rng.uniform(-0.25, 0.05, n), rng.uniform(-0.35, -0.2, n),
                               rng.uniform(1.0, 1.35, n)))
    free = solve_arm_batch(chain, pose, targets, avoid_torso=False)
    solved = solve_arm_batch(chain, pose, targets)
    assert np.sum(free.clearance < 0.0) > n // 6          # the test does exercise the search
    clear = solved.clearance >= -1e-9
    assert clear.mean() > 0.9
    assert np.all(_sampled_clearance(chain, pose, solved)[clear] > -2e-3)
    # where no swivel clears (deep across the body), the least penetrating one is taken
    phis = chain.default_swivel + np.linspace(0.0, chain.swivel_search_range, 301)
    for i in np.flatnonzero(~clear):
        scan = solve_arm_batch(chain, pose[i], np.tile(targets[i], (len(phis), 1)), swivel=phis,
                               avoid_torso=False, sequence=False)
        assert np.all(scan.clearance < 0.0)
        assert solved.clearance[i] >= scan.clearance.max() - 1e-6
    moved = free.clearance < 0.0
    assert np.all(solved.swivel_angle[moved] > chain.default_swivel)
    assert np.all(solved.swivel_angle[~moved] == chain.default_swivel)
    assert np.array_equal(solved.reached, free.reached)  # avoiding the torso costs no reach


def test_custom_torso_capsule_is_used():
    thin = TorsoCapsule.from_skeleton(SKELETON, "upper_arm.L", radius=0.01)
    chain = _chain(SKELETON, "L", torso=thin)
    target = np.array([-0.3, -0.2, 1.4])  # across the chest: the low elbow would cut through it
    assert solve_arm(chain, SKELETON.rest_pose(), target).swivel_angle == chain.default_swivel
    wide = _chain(SKELETON, "L")
    assert solve_arm(wide, SKELETON.rest_pose(), target).swivel_angle > wide.default_swivel


def test_torso_capsule_round_trips_through_a_dict():
    capsule = _chain(SKELETON, "R").torso
    data = capsule.to_dict(SKELETON)
    assert data["top_joint"] == "spine_03" and data["bottom_joint"] == "hips"
    assert TorsoCapsule.from_dict(data, SKELETON) == capsule
    assert TorsoCapsule.from_dict(capsule.to_dict()) == capsule
    with pytest.raises(SolverError, match="missing radius"):
        TorsoCapsule.from_dict({k: v for k, v in data.items() if k != "radius"}, SKELETON)


def test_capsule_follows_the_spine():
    chain = _chain(SKELETON, "L")
    pose = SKELETON.rest_pose()
    bottom0, top0 = _capsule_points(chain, pose)
    pose[SKELETON.index("spine_02")] = quat.from_axis_angle([1.0, 0.0, 0.0], 0.4)
    bottom1, top1 = _capsule_points(chain, pose)
    assert np.allclose(bottom0, bottom1) and not np.allclose(top0, top1, atol=0.02)


def test_segment_distance_against_sampling():
    rng = np.random.default_rng(2)
    p0, p1, q0, q1 = rng.normal(size=(4, 300, 3))
    q1[:20] = q0[:20]  # degenerate segments (points)
    p1[20:30] = p0[20:30] + 1e-3 * (q1[20:30] - q0[20:30])  # nearly parallel
    t = np.linspace(0.0, 1.0, 201)
    a = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]
    b = q0[:, None] + t[None, :, None] * (q1 - q0)[:, None]
    sampled = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    exact = segment_distance(p0, p1, q0, q1)
    scalar = [_segment_distance_scalar(*map(tuple, x)) for x in zip(p0, p1, q0, q1)]
    assert np.allclose(scalar, exact, rtol=0.0, atol=1e-12)
    assert np.all(exact <= sampled + 1e-12)
    assert np.allclose(exact, sampled, atol=2e-2)


# -- out of reach -----------------------------------------------------------------------------


@pytest.mark.parametrize("side", SIDES)
def test_out_of_reach_gives_the_straight_arm_toward_the_target(side):
    rng = np.random.default_rng(9)
    chain = _chain(RIGS["a_pose_rolled_unconnected"], side)
    skeleton = chain.skeleton
    n = 50
    pose = _random_parent_poses(rng, skeleton, n)
    shoulder = skeleton.fk(pose)[0][:, chain.upper_arm]
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    reach = chain.upper_length + chain.lower_length
    targets = shoulder + direction * rng.uniform(reach + 0.01, reach + 1.0, n)[:, None]
    hand_rotations = quat.normalize(rng.normal(size=(n, 4)))
    solved = solve_arm_batch(chain, pose, targets, hand_rotations, sequence=False)
    assert not np.any(solved.reached)
    pos, rot = skeleton.fk(solved.pose(pose))
    wrist = pos[:, chain.hand]
    assert np.allclose(wrist, shoulder + direction * reach, atol=1e-6)
    assert np.allclose(solved.target_error, np.linalg.norm(targets - wrist, axis=-1), atol=1e-9)
    elbow_dir = (pos[:, chain.forearm] - shoulder) / chain.upper_length
    assert np.allclose(elbow_dir, direction, atol=1e-3)
    assert np.max(_rotation_error(rot[:, chain.hand], hand_rotations)) < 1e-9
    # too close to the shoulder is out of reach as well (the arm cannot fold further)
    a, b = chain.upper_length, chain.lower_length
    near = solve_arm(chain, pose[0], shoulder[0] + direction[0] * 0.5 * abs(a - b))
    assert not near.reached
    single = solve_arm(chain, pose[0], targets[0], hand_rotations[0])
    assert not single.reached and single.target_error > 0.009


def test_any_target_gives_a_finite_unit_pose():
    rng = np.random.default_rng(41)
    for side in SIDES:
        chain = _chain(RIGS["a_pose_rolled_unconnected"], side)
        n = 400
        pose = _random_parent_poses(rng, chain.skeleton, n, max_angle=1.0)
        shoulder = chain.skeleton.fk(pose)[0][:, chain.upper_arm]
        targets = shoulder + rng.normal(size=(n, 3)) * rng.choice([0.01, 0.3, 3.0], size=(n, 1))
        solved = solve_arm_batch(chain, pose, targets, quat.normalize(rng.normal(size=(n, 4))), sequence=False)
        assert np.all(np.isfinite(solved.rotations))
        assert np.allclose(np.linalg.norm(solved.rotations, axis=-1), 1.0)
        assert np.all(np.isfinite(solved.swivel_angle)) and np.all(np.isfinite(solved.clearance))


def test_degenerate_targets_stay_finite():
    # the target on the shoulder itself, and on the swivel reference's singular direction
    # (straight down and about 28 degrees behind): a defined pose, the same on both paths
    chain = _chain(SKELETON, "L")
    rest = SKELETON.rest_pose()
    shoulder = SKELETON.fk(rest)[0][chain.upper_arm]
    c = math.sqrt((-1.0 + math.sqrt(1.0 + 4 * 0.36)) / (2 * 0.36))
    singular = np.array([0.0, 0.6 * c, -1.0]) / np.linalg.norm([0.0, 0.6 * c, -1.0])
    targets = np.array([shoulder, shoulder + 0.4 * singular, shoulder + [1e-13, 0.0, 0.0]])
    batch = solve_arm_batch(chain, rest, targets, sequence=False)
    assert np.all(np.isfinite(batch.rotations)) and np.all(np.isfinite(batch.elbow_position))
    assert list(batch.reached) == [False, True, False]
    for i, target in enumerate(targets):
        one = solve_arm(chain, rest, target)
        assert np.allclose(one.rotations, batch.rotations[i], rtol=0.0, atol=1e-12)


# -- continuity -------------------------------------------------------------------------------


def _path(side, n):
    """A wrist path sweeping from the side, over the front, across the chest and back."""
    sign = 1.0 if side == "L" else -1.0
    s = np.linspace(0.0, 1.0, n)
    angle = math.pi * (0.1 + 1.1 * s)
    x = sign * (0.17 + 0.3 * np.cos(angle))
    y = -0.2 - 0.15 * np.sin(angle)
    z = 1.3 + 0.12 * np.sin(2.0 * math.pi * s)
    return np.column_stack((x, y, z))


@pytest.mark.parametrize("evidence", [{}, {"hand_swivel_weight": 1.0, "swivel_distance_gain": 1.0}])
@pytest.mark.parametrize("rig", ["t_pose", "a_pose_rolled_unconnected"])
@pytest.mark.parametrize("side", SIDES)
def test_continuous_as_the_target_moves(rig, side, evidence):
    skeleton = RIGS[rig]
    chain = _chain(skeleton, side, **evidence)
    n = 2000
    targets = _path(side, n)
    step = np.max(np.linalg.norm(np.diff(targets, axis=0), axis=-1))
    # the hand turns slowly along the path too
    hand = quat.from_axis_angle([0.2, 0.3, 1.0], np.linspace(0.0, 1.2, n))
    pose = skeleton.rest_pose()
    solved = solve_arm_batch(chain, pose, targets, hand)
    assert np.all(solved.reached)
    assert np.any(solved.swivel_angle > chain.default_swivel + 0.2)  # the torso was avoided
    dphi = np.abs(np.diff(solved.swivel_angle))
    # radians per metre of wrist travel: no jump (the evidence terms make the elbow a little
    # livelier, never discontinuous)
    slope = 20.0 if evidence else 10.0
    assert dphi.max() < slope * step
    for k in range(3):
        q = solved.rotations[:, k]
        assert np.all(np.sum(q[1:] * q[:-1], axis=-1) > 0.0)  # sign-continuous
        assert _rotation_error(q[1:], q[:-1]).max() < slope * step
    dpos = np.linalg.norm(np.diff(solved.elbow_position, axis=0), axis=-1)
    assert dpos.max() < 0.3 * slope * step
    # the single-pose path, fed its own previous pose as a live session does, agrees
    current = pose.copy()
    for i in range(0, n, 97):
        one = solve_arm(chain, current, targets[i], hand[i])
        one.write(current)
        assert np.allclose(np.abs(np.sum(one.rotations * solved.rotations[i], axis=-1)), 1.0, atol=1e-9)


def test_swivel_override_moves_the_elbow_outward():
    chain = _chain(SKELETON, "L")
    rest = SKELETON.rest_pose()
    target = SKELETON.fk(rest)[0][chain.upper_arm] + np.array([0.1, -0.35, -0.05])
    low = solve_arm(chain, rest, target, swivel=0.0, avoid_torso=False)
    out = solve_arm(chain, rest, target, swivel=math.radians(60), avoid_torso=False)
    assert out.elbow_position[0] > low.elbow_position[0] + 0.05   # left elbow goes to +X
    assert out.elbow_position[2] > low.elbow_position[2]
    right = _chain(SKELETON, "R")
    mirrored = target * np.array([-1.0, 1.0, 1.0])
    out_r = solve_arm(right, rest, mirrored, swivel=math.radians(60), avoid_torso=False)
    assert np.allclose(out_r.elbow_position * np.array([-1.0, 1.0, 1.0]), out.elbow_position, atol=1e-12)


# -- bad input --------------------------------------------------------------------------------


def test_bad_input_is_named():
    with pytest.raises(SolverError, match="'upper_arm.X' is not in the skeleton"):
        ArmChain.from_skeleton(SKELETON, "upper_arm.X", "forearm.L", "hand.L")
    with pytest.raises(SolverError, match="not a child"):
        ArmChain.from_skeleton(SKELETON, "upper_arm.L", "forearm.R", "hand.L")
    with pytest.raises(SolverError, match="side"):
        ArmChain.from_skeleton(SKELETON, "upper_arm.L", "forearm.L", "hand.L", side="middle")
    with pytest.raises(SolverError, match="no bone for role"):
        ArmChain.from_bone_map(SKELETON, {"upper_arm.L": "upper_arm.L"}, "L")
    names, parents, heads, tails, rolls = humanoid.bone_table()
    heads = list(heads)
    heads[names.index("hand.L")] = heads[names.index("forearm.L")]
    collapsed = skeleton_from_bone_table(names, parents, heads, tails, rolls)
    with pytest.raises(SolverError, match="'forearm.L' has zero length"):
        _chain(collapsed, "L")
    chain = _chain(SKELETON, "L")
    rest = SKELETON.rest_pose()
    with pytest.raises(SolverError, match="'hand.L' is not finite"):
        solve_arm(chain, rest, [0.5, np.nan, 1.2])
    with pytest.raises(SolverError, match="'hand.L' is not finite"):
        solve_arm_batch(chain, rest, [[0.5, 0.0, 1.2], [np.inf, 0.0, 1.0]])
    with pytest.raises(SolverError, match="not a valid quaternion"):
        solve_arm(chain, rest, [0.5, 0.0, 1.2], [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(SolverError, match="shape"):
        solve_arm(chain, rest[:5], [0.5, 0.0, 1.2])
    with pytest.raises(SolverError, match="3-vector"):
        solve_arm(chain, rest, [0.5, 0.0])
    with pytest.raises(SolverError, match="radius"):
        TorsoCapsule(0, (0, 0, 0), 1, (0, 0, 0), float("nan"))


@pytest.mark.parametrize("side", SIDES)
def test_the_hand_orientation_moves_the_elbow_to_a_straight_wrist(side):
    """With the hand evidence, a hand turned the way a forearm at some swivel would hold it
    (a straight wrist) moves the elbow from the low default toward that swivel, the more
    the closer the two agree; without it the elbow stays low."""
    rng = np.random.default_rng(7)
    low = _chain(SKELETON, side)
    follow = _chain(SKELETON, side, hand_swivel_weight=1.0)
    pose = SKELETON.rest_pose()
    n = 40
    targets = _reachable_targets(rng, low, np.tile(pose, (n, 1, 1)))
    wanted = rng.uniform(low.default_swivel + 0.2, low.default_swivel + 1.2, n)
    # the hand of a straight wrist at the wanted swivel: solve with it forced, read the hand
    forced = solve_arm_batch(low, pose, targets, swivel=wanted, avoid_torso=False, sequence=False)
    _, world = SKELETON.fk(forced.pose(pose))
    straight = quat.multiply(world[:, low.forearm], SKELETON.rest_rotations[low.hand])
    free = solve_arm_batch(follow, pose, targets, straight, avoid_torso=False, sequence=False)
    default = solve_arm_batch(low, pose, targets, straight, avoid_torso=False, sequence=False)
    assert np.allclose(default.swivel_angle, low.default_swivel)
    moved = free.swivel_angle - low.default_swivel
    assert np.all(moved > 0.0) and np.all(free.swivel_angle < wanted)
    # the blend (ik's module docstring): |h x n| (1 + cos d) / 2 of the way, h the forearm axis
    positions, _ = SKELETON.fk(forced.pose(pose))
    axis = (forced.wrist_position - forced.elbow_position) / low.lower_length
    arm = forced.wrist_position - positions[:, low.upper_arm]
    arm /= np.linalg.norm(arm, axis=-1, keepdims=True)
    perp = np.linalg.norm(np.cross(axis, arm), axis=-1)
    delta = wanted - low.default_swivel
    assert np.allclose(moved, perp * 0.5 * (1.0 + np.cos(delta)) * delta, atol=1e-9)


def test_the_elbow_swings_out_as_the_hand_comes_in():
    """With the distance term the starting swivel is the default plus gain (1 - d / reach)."""
    chain = _chain(SKELETON, "R", swivel_distance_gain=1.0)
    rest = SKELETON.rest_pose()
    positions, _ = SKELETON.fk(rest)
    shoulder = positions[chain.upper_arm]
    reach = chain.upper_length + chain.lower_length
    share = np.linspace(0.35, 0.95, 7)
    targets = shoulder + np.outer(share * reach, [-0.3, -0.9, -0.3] / np.linalg.norm([-0.3, -0.9, -0.3]))
    solved = solve_arm_batch(chain, rest, targets, avoid_torso=False, sequence=False)
    assert np.allclose(solved.swivel_angle, chain.default_swivel + 1.0 * (1.0 - share), atol=1e-9)
