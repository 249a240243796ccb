"""Skeleton and forward kinematics: hand-computed chains, Blender's pose convention,
effector-only evaluation, rest matrices and Blender's bone roll matrix."""

import math

import numpy as np
import pytest

from demoblend_addon import humanoid
from solver import SolverError, Skeleton, bone_rest_matrix, compose_matrices, quat, skeleton_from_bone_table

HUMANOID = skeleton_from_bone_table(*humanoid.bone_table())


def _rz(angle):
    return quat.from_axis_angle([0.0, 0.0, 1.0], angle)


def _three_bone_chain():
    """Three joints along +Y, 1 m and 2 m apart, rest rotations identity."""
    return Skeleton(("a", "b", "c"), [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 2, 0]], np.tile(quat.IDENTITY, (3, 1)))


def test_fk_of_a_hand_computed_chain():
    sk = _three_bone_chain()
    pose = sk.rest_pose()
    pose[0] = _rz(math.pi / 2)      # the whole chain turns to -X
    pose[1] = _rz(-math.pi / 2)     # b turns back: c points along -X + (0, 2, 0) rotated back
    pos, rot = sk.fk(pose)
    assert np.allclose(pos, [[0, 0, 0], [-1, 0, 0], [-1, 2, 0]], atol=1e-12)
    assert quat.angle_between(rot[2], quat.IDENTITY) < 1e-7
    # location is applied in the bone's rest frame, after its rest offset
    translations = np.zeros((3, 3))
    translations[1] = [0.5, 0.0, 0.0]
    pos, _ = sk.fk(pose, translations)
    assert np.allclose(pos[1], [-1.0, 0.5, 0.0], atol=1e-12)   # +X of a, which points to +Y
    assert np.allclose(pos[2], [-1.0, 2.5, 0.0], atol=1e-12)


def test_fk_with_rest_rotations_by_hand():
    # b's rest frame is turned 90 degrees about Z from a's: b's local +Y is a's -X.
    sk = Skeleton(("a", "b"), [-1, 0], [[1, 0, 0], [0, 1, 0]], [quat.IDENTITY, _rz(math.pi / 2)])
    pose = sk.rest_pose()
    pose[1] = quat.from_axis_angle([1.0, 0.0, 0.0], math.pi / 2)  # about b's own X (= a's +Y)
    pos, rot = sk.fk(pose, np.array([[0, 0, 0], [0, 2, 0]], dtype=float))
    assert np.allclose(pos[0], [1, 0, 0])
    assert np.allclose(pos[1], [1 - 2, 1, 0], atol=1e-12)          # location 2 along b's +Y = -X
    expected = quat.multiply(_rz(math.pi / 2), quat.from_axis_angle([1, 0, 0], math.pi / 2))
    assert quat.angle_between(rot[1], expected) < 1e-7
    assert np.allclose(quat.rotate(rot[1], [0, 0, 1]), [1, 0, 0], atol=1e-12)  # Z -> -Y -> +X


def _fk_by_matrices(sk, rotations, translations):
    """Blender's convention written with 4x4 matrices: pose = parent @ rest_rel @ T(loc) @ R(q)."""
    rest = compose_matrices(sk.rest_translations, sk.rest_rotations)
    out = np.zeros((sk.n_joints, 4, 4))
    for i in range(sk.n_joints):
        basis = compose_matrices(translations[i], rotations[i])
        local = rest[i] @ basis
        out[i] = local if sk.parents[i] < 0 else out[sk.parents[i]] @ local
    return out


def test_fk_matches_the_matrix_convention_on_the_humanoid():
    rng = np.random.default_rng(1)
    for _ in range(5):
        rotations = quat.normalize(rng.normal(size=(HUMANOID.n_joints, 4)))
        translations = rng.normal(size=(HUMANOID.n_joints, 3)) * 0.1
        expected = _fk_by_matrices(HUMANOID, rotations, translations)
        assert np.allclose(HUMANOID.fk_matrices(rotations, translations), expected, atol=1e-12)


def test_fk_effector_equals_fk_for_every_joint_and_batches():
    rng = np.random.default_rng(2)
    rotations = quat.normalize(rng.normal(size=(7, HUMANOID.n_joints, 4)))
    translations = rng.normal(size=(7, HUMANOID.n_joints, 3)) * 0.05
    pos, rot = HUMANOID.fk(rotations, translations)
    for name in HUMANOID.names:
        j = HUMANOID.index(name)
        p, r = HUMANOID.fk_effector(rotations, name, translations)
        assert np.allclose(p, pos[:, j], atol=1e-12)
        assert np.allclose(r, rot[:, j], atol=1e-12)
    p, r = HUMANOID.fk_effector(rotations[0], "hand.L")
    assert p.shape == (3,) and r.shape == (4,)


def test_level_by_level_fk_equals_joint_by_joint():
    # full FK runs one vectorised step per hierarchy level; listing every joint takes the
    # joint-by-joint path: the same floats either way
    rng = np.random.default_rng(4)
    rotations = quat.normalize(rng.normal(size=(3, HUMANOID.n_joints, 4)))
    translations = rng.normal(size=(HUMANOID.n_joints, 3)) * 0.05
    every = np.arange(HUMANOID.n_joints)
    for args in ((rotations, translations), (rotations[0], None), (rotations, None)):
        a = HUMANOID.fk(*args)
        b = HUMANOID.fk(*args, joints=every)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_fk_on_a_chain_evaluates_only_the_chain():
    chain = HUMANOID.chain("hand.R")
    assert [HUMANOID.names[j] for j in chain] == ["hips", "spine_01", "spine_02", "spine_03",
                                                 "clavicle.R", "upper_arm.R", "forearm.R", "hand.R"]
    pose = HUMANOID.rest_pose()
    pos, _ = HUMANOID.fk(pose, joints=chain)
    full, _ = HUMANOID.fk(pose)
    assert np.allclose(pos[chain], full[chain])
    others = np.setdiff1d(np.arange(HUMANOID.n_joints), chain)
    assert np.all(np.isnan(pos[others]))
    assert HUMANOID.chain("hand.R") is chain  # cached


def test_from_rest_matrices_round_trips():
    names, parents, heads, tails, rolls = humanoid.bone_table()
    mats = np.array([bone_rest_matrix(h, t, r) for h, t, r in zip(heads, tails, rolls)])
    sk = Skeleton.from_rest_matrices(names, parents, mats)
    assert np.allclose(sk.rest_matrices, mats, atol=1e-12)
    again = Skeleton.from_rest_matrices(names, parents, sk.rest_matrices)
    assert again.same_structure(sk)
    pos, _ = sk.fk(sk.rest_pose())
    assert np.allclose(pos[sk.index("hand.L")], [0.71, 0.0, 1.42])


def test_bone_rest_matrix_special_cases():
    def axes(m):
        return m[:3, 0], m[:3, 1], m[:3, 2]

    # along +Y: the identity frame
    assert np.allclose(bone_rest_matrix([0, 0, 0], [0, 2, 0], 0.0)[:3, :3], np.eye(3))
    # along -Y exactly: Blender's special case, X and Y flipped
    assert np.allclose(bone_rest_matrix([0, 0, 0], [0, -1, 0], 0.0)[:3, :3], np.diag([-1.0, -1.0, 1.0]))
    # along +X (the sample rig's left arm): X forward (-Y), Z up
    x, y, z = axes(bone_rest_matrix([0, 0, 0], [1, 0, 0], 0.0))
    assert np.allclose(x, [0, -1, 0]) and np.allclose(y, [1, 0, 0]) and np.allclose(z, [0, 0, 1])
    # along +Z (a spine): X stays +X, Z points to -Y
    x, y, z = axes(bone_rest_matrix([0, 0, 1], [0, 0, 2], 0.0))
    assert np.allclose(x, [1, 0, 0]) and np.allclose(y, [0, 0, 1]) and np.allclose(z, [0, -1, 0])
    # roll turns X and Z about the bone's Y
    x, y, z = axes(bone_rest_matrix([0, 0, 0], [0, 0, 1], math.pi / 2))
    assert np.allclose(y, [0, 0, 1]) and np.allclose(x, [0, 1, 0], atol=1e-12)
    # nearly along -Y (inside Blender's thresholds) and random directions: orthonormal,
    # right-handed, Y along the bone, and continuous into the -Y case
    rng = np.random.default_rng(3)
    dirs = np.concatenate((rng.normal(size=(200, 3)),
                           [[1e-3, -1, 0], [0, -1, 1e-4], [1e-5, -1, 1e-5], [3e-3, -1, -2e-3]]))
    for k, d in enumerate(dirs):
        m = bone_rest_matrix([0.1, 0.2, 0.3], np.array([0.1, 0.2, 0.3]) + d, rng.uniform(-3, 3))
        r = m[:3, :3]
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)
        # inside Blender's critical cone around -Y the frame snaps to the -Y case
        tol = 1e-9 if k < 200 else 3e-4
        assert np.allclose(r[:, 1], d / np.linalg.norm(d), atol=tol)
        assert np.allclose(m[:3, 3], [0.1, 0.2, 0.3])
    near = bone_rest_matrix([0, 0, 0], [1e-5, -1, 0], 0.0)[:3, :3]
    assert np.allclose(near, np.diag([-1.0, -1.0, 1.0]), atol=1e-4)


def test_bad_input_names_the_joint():
    with pytest.raises(SolverError, match="'wrist' is not in the skeleton"):
        HUMANOID.index("wrist")
    with pytest.raises(SolverError, match="outside"):
        HUMANOID.index(10_000)
    with pytest.raises(SolverError, match="joint 'b' has parent index 2"):
        Skeleton(("a", "b", "c"), [-1, 2, 0], np.zeros((3, 3)), np.tile(quat.IDENTITY, (3, 1)))
    with pytest.raises(SolverError, match="duplicate joint names: a"):
        Skeleton(("a", "a"), [-1, 0], np.zeros((2, 3)), np.tile(quat.IDENTITY, (2, 1)))
    with pytest.raises(SolverError, match="disagree"):
        Skeleton(("a", "b"), [-1], np.zeros((2, 3)), np.tile(quat.IDENTITY, (2, 1)))
    with pytest.raises(SolverError, match="joint 'b' has a rest transform that is not finite"):
        Skeleton(("a", "b"), [-1, 0], [[0, 0, 0], [np.nan, 0, 0]], np.tile(quat.IDENTITY, (2, 1)))
    names, parents, heads, tails, rolls = humanoid.bone_table()
    tails = list(tails)
    tails[names.index("forearm.L")] = heads[names.index("forearm.L")]
    with pytest.raises(SolverError, match="bone 'forearm.L' has zero length") as info:
        skeleton_from_bone_table(names, parents, heads, tails, rolls)
    # plain numbers under numpy 1 and 2 alike (numpy 2 would print np.float64(...))
    head = tuple(float(c) for c in heads[names.index("forearm.L")])
    assert "np." not in str(info.value)
    assert "(" + ", ".join(f"{c:g}" for c in head) + ")" in str(info.value)
    with pytest.raises(SolverError, match=r"bone with head \(1, 1, 1\) has zero length"):
        bone_rest_matrix([1, 1, 1], [1, 1, 1], 0.0)
    rolls = list(rolls)
    rolls[3] = float("nan")
    with pytest.raises(SolverError, match="bone 'spine_03'.*not finite"):
        skeleton_from_bone_table(names, parents, heads, humanoid.bone_table()[3], rolls)
