"""Inverse blending: recovery of known weights, bad input, unreachable targets, warm starts,
batches, every optimizer, and the chain evaluation against full forward kinematics."""

import numpy as np
import pytest

import solver
from demoblend_addon import humanoid
from solver import quat
from solver.clip import MotionClip
from solver.cover import hull_distance

SKELETON = solver.skeleton_from_bone_table(*humanoid.bone_table())
ARM = ["spine_01", "spine_02", "spine_03", "upper_arm.R", "forearm.R", "hand.R", "index_01.R"]


def reaching_like_cluster(n, seed=0, n_frames=30):
    """n smooth clips whose right arm and spine move differently (synthetic, no IK needed)."""
    rng = np.random.default_rng(seed)
    clips = []
    for i in range(n):
        t = np.linspace(0.0, 1.0, n_frames)[:, None]
        rot = np.tile(quat.IDENTITY, (n_frames, SKELETON.n_joints, 1))
        for name in ARM:
            j = SKELETON.index(name)
            axis = rng.normal(size=3)
            angle = rng.uniform(0.2, 0.9) * t[:, 0] * (1.0 if name.startswith(("upper", "fore")) else 0.3)
            rot[:, j] = quat.from_axis_angle(np.broadcast_to(axis, (n_frames, 3)), angle)
        root = np.zeros((n_frames, 3))
        root[:, 1] = 0.02 * i * t[:, 0]
        clips.append(MotionClip(SKELETON, rot, root, 30.0, n_frames - (i % 3), None, f"ex{i}", frame_start=1))
    return solver.Cluster(clips, "synthetic")


def hand_position(cluster, indices, weights, effector="hand.R"):
    rot, root = cluster.blend_param_pose(indices, weights)
    translations = np.zeros((SKELETON.n_joints, 3))
    translations[0] = root
    return SKELETON.fk_effector(rot, effector, translations)


@pytest.fixture(scope="module")
def cluster():
    return reaching_like_cluster(10)


def test_chain_evaluation_matches_full_forward_kinematics(cluster):
    constraints = [solver.PositionConstraint("hand.R", offset=(0.0, 0.08, 0.01)),
                   solver.PointingConstraint("index_01.R", axis=(0.0, 1.0, 0.0), origin=(0.0, 0.02, 0.0)),
                   solver.RotationConstraint("hand.R")]
    blender = solver.InverseBlender(cluster, constraints, k=5)
    rng = np.random.default_rng(3)
    indices = np.array([[0, 3, 5, 7, 9]])
    weights = rng.dirichlet(np.ones(5), size=(1, 4))
    local, root = blender.chain_blend.gather(indices)
    world = blender.chain_blend.world(local, root, weights)
    for b in range(4):
        rot, root_t = cluster.blend_param_pose(indices[0], weights[0, b])
        translations = np.zeros((SKELETON.n_joints, 3))
        translations[0] = root_t
        pos, rots = SKELETON.fk(rot, translations)
        h, i = SKELETON.index("hand.R"), SKELETON.index("index_01.R")
        assert np.allclose(world["hand.R"][0, b, 0], pos[h] + quat.rotate(rots[h], [0.0, 0.08, 0.01]), atol=1e-12)
        assert np.allclose(world["index_01.R"][0, b, 0], pos[i] + quat.rotate(rots[i], [0.0, 0.02, 0.0]), atol=1e-12)
        assert np.allclose(world["index_01.R"][0, b, 1], quat.rotate(rots[i], [0.0, 1.0, 0.0]), atol=1e-12)
        assert np.allclose(world["hand.R"][0, b, 1:4], quat.to_matrix(rots[h]).T, atol=1e-12)


def test_recovers_known_weights_from_a_target_they_produce():
    # 4 examples, 3 free weights, a 3-DOF target: the weights are determined.
    cluster = reaching_like_cluster(4, seed=1)
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=4, tolerance=1e-9)
    known = np.array([0.1, 0.4, 0.2, 0.3])
    target, _ = hand_position(cluster, np.arange(4), known)
    result = blender.solve(target)
    assert result.reached and result.error < 1e-9
    recovered = np.zeros(4)
    recovered[result.indices] = result.weights
    assert np.allclose(recovered, known, atol=1e-5)
    # The solved weights reproduce the target through the full skeleton FK, and the baked
    # whole motion reaches it at its param frame.
    p, _ = hand_position(cluster, result.indices, result.weights)
    assert np.linalg.norm(p - target) < 1e-8
    motion = blender.blend_motion(result)
    translations = np.zeros((motion.n_frames, SKELETON.n_joints, 3))
    translations[:, 0] = motion.root_translation
    pos, _ = SKELETON.fk_effector(motion.rotations, "hand.R", translations)
    assert np.linalg.norm(pos[int(motion.param_index)] - target) < 1e-8


@pytest.mark.parametrize("method", ["lm", "nelder_mead", "hill_climbing", "gradient_descent", "coordinate_search"])
def test_every_optimizer_improves_on_rbf(cluster, method):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=6)
    rng = np.random.default_rng(4)
    target, _ = hand_position(cluster, [1, 4, 6], rng.dirichlet(np.ones(3)))
    result = blender.solve(target, method=method)
    rbf = blender.rbf(target)
    assert result.method == method
    assert result.error <= rbf.error
    assert result.error < 0.25 * rbf.error or result.reached
    assert np.isclose(result.weights.sum(), 1.0) and np.all(result.weights >= 0.0)
    # the reported error is the blend's actual distance to the target
    p, _ = hand_position(cluster, result.indices, result.weights)
    assert np.linalg.norm(p - target) == pytest.approx(result.error, abs=1e-9)


def test_default_reaches_blend_targets_precisely(cluster):
    # All examples blended, so the blend that made each target is available to the solver.
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=10)
    rng = np.random.default_rng(5)
    for _ in range(10):
        idx = rng.choice(10, size=3, replace=False)
        target, _ = hand_position(cluster, idx, rng.dirichlet(np.ones(3)))
        result = blender.solve(target)
        assert result.reached and result.error <= blender.tolerance


def test_unreachable_target_is_flagged_and_never_worse_than_rbf(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    for target in ([3.0, -2.0, 1.0], [0.0, 0.0, -1.0], [-0.3, -0.5, 2.5]):
        result = blender.solve(target)
        assert not result.reached and result.unreachable
        assert result.error <= result.rbf_errors[0] + 1e-12
        assert result.errors.shape == (1,) and result.error > 0.1
        for method in ("nelder_mead", "coordinate_search"):
            other = blender.solve(target, method=method)
            assert other.error <= other.rbf_errors[0] + 1e-12


def test_warm_start_is_used_when_it_helps(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    target, _ = hand_position(cluster, [2, 5], [0.3, 0.7])
    first = blender.solve(target)
    nudged = target + [0.001, 0.0, -0.0005]
    cold = blender.solve(nudged)
    warm = blender.solve(nudged, warm_start=first)
    assert warm.error <= max(cold.error, blender.tolerance)
    assert warm.iterations <= cold.iterations
    # Same target again from its own solution: nothing to do.
    again = blender.solve(target, warm_start=first)
    assert again.iterations == 0 and again.reached
    # A tuple (indices, weights) works too, and warm starts never make a solve worse than RBF.
    bad = blender.solve(target, warm_start=(first.indices[:1], [1.0]))
    assert bad.error <= bad.rbf_errors[0] + 1e-12
    # A tuple whose indices and weights do not pair up is refused, naming both counts.
    with pytest.raises(solver.SolverError, match="3 example indices but 2 weights"):
        blender.solve(target, warm_start=(first.indices[:3], [0.5, 0.5]))


def test_a_warm_start_within_tolerance_returns_without_iterating(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    target, _ = hand_position(cluster, [2, 5], [0.3, 0.7])
    first = blender.solve(target)
    assert first.reached and first.iterations >= 1 and not first.warm_started
    again = blender.solve(target, warm_start=first)
    # The RBF start missed (LM had to iterate), so the warm start is the better one; it meets
    # the tolerance, so it is the result: no LM step, and only its own evaluation.
    assert again.warm_started and again.reached and again.iterations == 0
    assert again.evaluations < first.evaluations
    assert np.array_equal(again.indices, first.indices) and np.array_equal(again.weights, first.weights)
    assert np.array_equal(again.errors, first.errors)
    # The RBF start is still reported, as in a cold solve of the same target.
    assert np.array_equal(again.rbf_weights, first.rbf_weights)
    assert np.allclose(again.rbf_errors, first.rbf_errors, rtol=0.0, atol=1e-15)


def _same_result(a, b, atol=1e-9):
    # The one-target path gives the batch path's very floats on this machine's OpenBLAS; another
    # BLAS may order a reduction differently (~1e-10), which is still the same solve.
    assert np.array_equal(a.indices, b.indices)
    for name in ("weights", "errors", "rbf_weights", "rbf_errors"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=atol), name
    assert a.objective == pytest.approx(b.objective, rel=0.0, abs=atol)
    assert (a.reached, a.iterations, a.evaluations, a.warm_started) == \
        (b.reached, b.iterations, b.evaluations, b.warm_started)


def test_one_target_solves_equal_the_batch_path_cold_and_warm(cluster):
    # solve() has its own one-target path (warm start and LM start evaluated in one batch);
    # solve_batch() of one target takes the general one. A target gliding between examples,
    # in short and long steps, re-solved warm and cold, must come out the same both ways --
    # with the warm start winning on some steps and the RBF start on others.
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=6)
    rng = np.random.default_rng(11)
    ends = [hand_position(cluster, [i], [1.0])[0] for i in range(10)]
    path = []
    for a, b in zip(range(9), range(1, 10)):
        for t in np.linspace(0.0, 1.0, rng.integers(2, 8), endpoint=False):
            path.append((1.0 - t) * ends[a] + t * ends[b] + rng.normal(scale=0.002, size=3))
    path.append(np.array([3.0, -2.0, 1.0]))  # out of reach: LM stalls, restarts
    previous, starts = None, []
    for target in path:
        _same_result(blender.solve(target), blender.solve_batch([target]).result(0))
        warm = blender.solve(target, warm_start=previous)
        _same_result(warm, blender.solve_batch([target], warm_starts=[previous]).result(0))
        starts.append(warm.warm_started)
        previous = warm
    assert any(starts) and not all(starts[1:])
    # (indices, weights) warm starts, with and without overlap with the chosen examples.
    for warm_start in ((previous.indices[:2], [0.5, 0.5]), (np.array([previous.indices[0]]), [1.0])):
        _same_result(blender.solve(path[3], warm_start=warm_start),
                     blender.solve_batch([path[3]], warm_starts=[warm_start]).result(0))
    outside = (np.array([i for i in range(10) if i not in blender.solve(path[0]).indices][:1]), [1.0])
    _same_result(blender.solve(path[0], warm_start=outside),
                 blender.solve_batch([path[0]], warm_starts=[outside]).result(0))


def _glide(cluster, steps):
    """Targets gliding from example to example: the hand of their blends (points the
    cluster reaches)."""
    return [hand_position(cluster, [a, a + 1], [1.0 - t + 1e-9, t + 1e-9])[0]
            for a in range(cluster.n_examples - 1) for t in np.linspace(0.0, 1.0, steps, endpoint=False)]


def _continued(result, k):
    # A continued solve blends nothing before its first LM step: its evaluations are whole
    # LM iterations (k + 1 poses each); any other solve evaluates its start first.
    return result.warm_started and result.evaluations == (k + 1) * result.iterations


def test_a_moving_target_is_continued_from_its_previous_solve(cluster):
    k = 8
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=k)
    previous, continued, reordered, evaluations, cold_evaluations = None, 0, 0, 0, 0
    for target in _glide(cluster, 6):
        result = blender.solve(target, warm_start=previous)
        cold = blender.solve(target)
        assert result.reached
        # The reported error is the blend's own distance to the target.
        p, _ = hand_position(cluster, result.indices, result.weights)
        assert np.linalg.norm(p - target) == pytest.approx(result.error, abs=1e-12)
        # The RBF start is the cold solve's, although a continued solve never needed it.
        assert np.array_equal(result.rbf_weights, cold.rbf_weights) if np.array_equal(
            result.indices, cold.indices) else True
        if previous is not None and _continued(result, k):
            continued += 1
            evaluations += result.evaluations
            cold_evaluations += cold.evaluations
            same_set = set(previous.indices.tolist()) == set(result.indices.tolist())
            reordered += same_set and previous.indices.tolist() != result.indices.tolist()
        previous = result
    # Nearly every step continues -- also when the nearest examples come back in another
    # order -- with fewer blends than cold solves.
    assert continued >= 35 and reordered >= 1
    assert evaluations < cold_evaluations


def test_a_continued_solve_that_misses_is_never_worse_than_rbf_and_is_not_continued(cluster):
    k = 8
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=k)
    path = _glide(cluster, 4)[:6]
    previous = None
    for target in path:
        previous = blender.solve(target, warm_start=previous)
    assert previous.reached
    # A big jump on the same way (the curvature prediction scaled far beyond what it saw)
    # and then out of reach: the first still reaches, the second is the closest blend.
    ahead = path[-1] + 5.0 * (path[-1] - path[-2])
    jump = blender.solve(ahead, warm_start=previous)
    assert jump.error <= max(blender.solve(ahead).error, blender.tolerance) + 1e-9
    far = blender.solve(ahead + np.array([2.0, -2.0, 1.0]), warm_start=jump)
    assert not far.reached and far.error <= far.rbf_errors[0] + 1e-12
    after = blender.solve(path[-1], warm_start=far)
    assert after.reached and not _continued(after, k)


def test_a_warm_start_from_another_blender_is_not_continued(cluster):
    k = 8
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=k)
    target = _glide(cluster, 4)[9]
    first = blender.solve(target)
    sub = blender.subset(range(cluster.n_examples))  # the same examples, another blender
    again = sub.solve(target + 0.002, warm_start=first)
    assert again.reached and not _continued(again, k)
    assert _continued(blender.solve(target + 0.002, warm_start=first), k)


def test_batch_equals_singles(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    rng = np.random.default_rng(7)
    targets = np.array([hand_position(cluster, rng.choice(10, 3, replace=False), rng.dirichlet(np.ones(3)))[0]
                        for _ in range(12)] + [[2.0, 2.0, 2.0]])
    batch = blender.solve_batch(targets)
    assert len(batch) == 13 and batch.weights.shape == (13, 8)
    for i, target in enumerate(targets):
        single = blender.solve(target)
        assert np.array_equal(batch.indices[i], single.indices)
        assert np.allclose(batch.weights[i], single.weights, atol=1e-6)
        assert np.allclose(batch.errors[i], single.errors, atol=1e-7)
        assert batch.reached[i] == single.reached
        assert batch.result(i).iterations == single.iterations
    assert not batch.reached[-1]
    warm = blender.solve_batch(targets, warm_starts=[batch.result(i) for i in range(13)])
    assert np.all(warm.iterations[batch.reached] == 0)
    assert np.all(warm.objective <= batch.objective + 1e-15)


def test_multiple_constraints_with_priorities(cluster):
    constraints = [solver.PositionConstraint("hand.R"),
                   solver.RotationConstraint("hand.R", axis=(0.0, 1.0, 0.0), priority=0.5)]
    blender = solver.InverseBlender(cluster, constraints, k=10)
    rot, root = cluster.blend_param_pose([0, 3, 8], [0.2, 0.5, 0.3])
    translations = np.zeros((SKELETON.n_joints, 3))
    translations[0] = root
    p, q = SKELETON.fk_effector(rot, "hand.R", translations)
    result = blender.solve([p, q])
    assert result.errors.shape == (2,)
    assert np.all(result.errors <= result.rbf_errors + 1e-12)
    assert result.errors[0] < 1e-3


def test_bad_input_raises_a_clear_message(cluster):
    position = solver.PositionConstraint("hand.R")
    with pytest.raises(solver.SolverError, match="empty"):
        solver.InverseBlender([], position)
    with pytest.raises(solver.SolverError, match="larger than the cluster"):
        solver.InverseBlender(cluster, position, k=11)
    names, parents, heads, tails, rolls = humanoid.bone_table()
    other = solver.skeleton_from_bone_table(names, parents, [(h[0], h[1], h[2] * 0.9) for h in heads],
                                            [(t[0], t[1], t[2] * 0.9) for t in tails], rolls)
    foreign = MotionClip(other, cluster.clips[0].rotations, None, 30.0, 3, name="other rig", frame_start=0)
    with pytest.raises(solver.SolverError, match="different skeletons"):
        solver.InverseBlender(list(cluster.clips) + [foreign], position)
    blender = solver.InverseBlender(cluster, position, k=4)
    with pytest.raises(solver.SolverError, match="NaN"):
        blender.solve([0.0, np.nan, 1.0])
    with pytest.raises(solver.SolverError, match="NaN"):
        blender.solve_batch([[0.0, 0.0, 1.0], [np.inf, 0.0, 0.0]])
    with pytest.raises(solver.SolverError, match="parameterization frame"):
        MotionClip(SKELETON, cluster.clips[0].rotations, None, 30.0, None, name="unmarked", frame_start=0)
    with pytest.raises(solver.SolverError, match="'wrist.R' is not in the skeleton"):
        solver.InverseBlender(cluster, solver.PositionConstraint("wrist.R"))
    with pytest.raises(solver.SolverError, match="unknown optimizer"):
        blender.solve([0.0, 0.0, 1.0], method="simulated_annealing")
    with pytest.raises(solver.SolverError, match="3 numbers"):
        blender.solve([0.0, 1.0])


@pytest.mark.parametrize("options, message", [
    ({"tolerance": 0.0}, r"tolerance must be a positive number, got 0\.0"),
    ({"tolerance": -1e-4}, r"tolerance must be a positive number, got -0\.0001"),
    ({"tolerance": float("nan")}, r"tolerance must be a positive number, got nan"),
    ({"tolerance": "tight"}, r"tolerance must be a positive number, got 'tight'"),
    ({"sigma": 0.0}, r"sigma must be a positive number, got 0\.0"),
    ({"sigma": -2.0}, r"sigma must be a positive number, got -2\.0"),
    ({"max_iterations": -1}, r"max_iterations must be at least 0, got -1"),
    ({"max_iterations": 2.5}, r"max_iterations must be a whole number, got 2\.5"),
    ({"k": 0}, r"k must be at least 1, got 0"),
    ({"k": -3}, r"k must be at least 1, got -3"),
])
def test_bad_solver_parameters_raise_a_clear_message(cluster, options, message):
    with pytest.raises(solver.SolverError, match=message):
        solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), **options)


def test_optimizer_options_reach_the_optimizer_and_unknown_ones_are_refused(cluster):
    rng = np.random.default_rng(11)
    target, _ = hand_position(cluster, [1, 4, 6], rng.dirichlet(np.ones(3)))
    constraint = solver.PositionConstraint("hand.R")
    coarse = solver.InverseBlender(cluster, constraint, k=6, method="coordinate_search", tolerance=1e-6,
                                   method_options={"delta": 0.05, "max_sweeps": 2})
    fine = solver.InverseBlender(cluster, constraint, k=6, method="coordinate_search", tolerance=1e-6,
                                 method_options={"delta": 0.0005, "max_sweeps": 200})
    few, many = coarse.solve(target), fine.solve(target)
    assert few.iterations <= 2 < many.iterations and many.error < few.error
    # per call: the same blender runs another optimizer's options, or its own by default
    again = coarse.solve(target, method_options={"delta": 0.0005, "max_sweeps": 200})
    assert again.error == pytest.approx(many.error, abs=1e-12) and coarse.solve(target).error == few.error
    with pytest.raises(solver.SolverError, match=r"optimizer 'lm' has no option delta; it takes: max_iterations"):
        solver.InverseBlender(cluster, constraint, method_options={"delta": 0.1})
    with pytest.raises(solver.SolverError, match=r"method_options must be a dict"):
        solver.InverseBlender(cluster, constraint, method_options=[("delta", 0.1)])


def test_zero_iterations_and_a_given_sigma_are_accepted(cluster):
    target, _ = hand_position(cluster, [1, 4], [0.5, 0.5])
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=6, max_iterations=0,
                                    sigma=0.5)
    result = blender.solve(target)
    # no iterations allowed: the solve is its (RBF or single-example) start, never worse than RBF
    assert result.iterations == 0
    assert result.error <= result.rbf_errors[0] + 1e-12


def test_the_solver_never_imports_bpy():
    import subprocess
    import sys
    code = ("import sys, solver, solver.bvh, solver.inverse_blend; "
            "assert 'bpy' not in sys.modules and 'mathutils' not in sys.modules")
    root = str(__import__("pathlib").Path(__file__).resolve().parents[2])
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


def test_default_solver_runs_without_scipy():
    # Blender bundles numpy but not scipy: everything but Nelder-Mead must work without it.
    import subprocess
    import sys
    code = """
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "scipy" or name.startswith("scipy."):
            raise ImportError(name)
sys.meta_path.insert(0, Block())
import numpy as np, solver
from demoblend_addon import humanoid
sk = solver.skeleton_from_bone_table(*humanoid.bone_table())
rng = np.random.default_rng(0)
clips = []
for i in range(6):
    rot = np.tile(solver.quat.IDENTITY, (5, sk.n_joints, 1))
    for name in ("upper_arm.R", "forearm.R", "spine_02"):
        rot[:, sk.index(name)] = solver.quat.from_axis_angle(rng.normal(size=3), rng.uniform(0.2, 0.8))
    clips.append(solver.MotionClip(sk, rot, None, 30.0, 4, frame_start=0))
blender = solver.InverseBlender(clips, solver.PositionConstraint("hand.R"), k=6)
pose, root = blender.cluster.blend_param_pose([0, 1, 2], [0.3, 0.3, 0.4])
target = sk.fk_effector(pose, "hand.R")[0]
result = blender.solve(target)
assert result.reached, result
for method in ("hill_climbing", "gradient_descent", "coordinate_search", "rbf"):
    blender.solve(target, method=method)
far = blender.solve([3.0, -2.0, 1.0])  # the cover hint is numpy only too
assert far.outside_cover and far.cover_distance > 1.0, far
try:
    blender.solve(target, method="nelder_mead")
except solver.SolverError as exc:
    assert "scipy" in str(exc)
else:
    raise AssertionError("Nelder-Mead ran without scipy")
assert "scipy" not in sys.modules
"""
    root = str(__import__("pathlib").Path(__file__).resolve().parents[2])
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


# -- results as armature-space poses ------------------------------------------------------


def test_world_pose_of_a_result_at_its_param_frame_and_any_frame(cluster):
    offset = (0.0, 0.08, 0.01)
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R", offset=offset), k=10)
    target = blender.world_pose(([2, 7], [0.4, 0.6])).point("hand.R", offset)  # a blend reaches it
    result = blender.solve(target)
    assert result.reached
    pose = blender.world_pose(result)
    assert pose.positions.shape == (SKELETON.n_joints, 3) and pose.rotations.shape == (SKELETON.n_joints, 4)
    assert np.linalg.norm(pose.point("hand.R", offset) - target) <= blender.tolerance
    # The same as forward kinematics by hand, and as the errors the solve reported.
    pos, rot = hand_position(cluster, result.indices, result.weights)
    assert np.allclose(pose.position("hand.R"), pos, atol=1e-12)
    assert quat.angle_between(pose.rotation("hand.R"), rot) < 1e-9
    assert np.allclose(blender.pose_errors(pose, target), result.errors, atol=1e-12)
    # Any frame of the blended motion, by Blender frame number; its param frame is the pose above.
    motion = blender.blend_motion(result, frame_start=1)
    at_param = blender.world_pose(result, frame=motion.param_frame)
    assert np.allclose(at_param.positions, pose.positions, atol=1e-9)
    frames = blender.world_pose(result, frame=[1, 2, motion.param_frame])
    assert frames.positions.shape == (3, SKELETON.n_joints, 3)
    assert np.allclose(frames.positions[0], motion.world(1).positions)
    assert np.allclose(blender.world_pose((result.indices, result.weights)).positions, pose.positions)
    # Each example at its param frame: what example_world holds for the constraint's point.
    examples = blender.example_poses()
    assert examples.positions.shape == (cluster.n_examples, SKELETON.n_joints, 3)
    assert np.allclose(examples.point("hand.R", offset), blender.example_world["hand.R"][:, 0], atol=1e-12)
    assert np.allclose(examples.matrices[..., :3, 3], examples.positions)


def test_example_targets_are_met_by_their_examples(cluster):
    constraints = [solver.PositionConstraint("hand.R", offset=(0.0, 0.05, 0.0)),
                   solver.PointingConstraint("index_01.R"),
                   solver.RotationConstraint("hand.R", axis=(1.0, 0.0, 0.0)),
                   solver.PlanarConstraint("hand.R"), solver.HeightRangeConstraint("hand.R", 0.1, 0.3)]
    blender = solver.InverseBlender(cluster, constraints, k=6)
    targets = blender.example_targets(point_distance=2.0)
    assert targets.shape == (cluster.n_examples, blender.constraints.target_size)
    errors = blender.pose_errors(blender.example_poses(), targets)
    assert errors.shape == (cluster.n_examples, 5) and errors.max() < 1e-12


# -- hints: targets the examples do not cover -------------------------------------------------


def test_hull_distance_is_exact_on_a_known_hull():
    square = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.5, 0.5, 0.0]])
    assert hull_distance(square, [0.5, 0.5, 2.0]) == pytest.approx(2.0)
    assert hull_distance(square, [3.0, 0.5, 0.0]) == pytest.approx(2.0)
    assert hull_distance(square, [2.0, 2.0, 1.0]) == pytest.approx(np.sqrt(3.0))
    assert hull_distance(square, [0.3, 0.6, 0.0]) == pytest.approx(0.0, abs=1e-12)
    from scipy.optimize import nnls
    rng = np.random.default_rng(9)
    points = rng.normal(size=(12, 3))
    for query in rng.normal(size=(20, 3)) * 3.0:
        # The same as non-negative least squares with the sum-to-one row weighted heavily.
        heavy = 1e4
        w, _ = nnls(np.vstack((points.T, np.full(12, heavy))), np.append(query, heavy))
        assert hull_distance(points, query) == pytest.approx(np.linalg.norm(w @ points - query), abs=1e-6)


def test_a_far_target_says_it_is_outside_the_cover_with_the_distance(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    ends = blender.example_world["hand.R"][:, 0]
    target = ends.mean(axis=0) + np.array([0.0, 0.0, 1.5])
    result = blender.solve(target)
    assert not result.reached and result.outside_cover and not result.y_up_suspected
    # At least the gap to the highest example, at most the distance to the nearest one.
    assert 1.5 - (ends[:, 2].max() - ends[:, 2].mean()) - 1e-9 <= result.cover_distance
    assert result.cover_distance <= np.linalg.norm(ends - target, axis=1).min() + 1e-9
    assert result.cover_distances.shape == (1,)
    assert "outside what the examples cover" in result.hint and "'hand.R'" in result.hint
    # A reached target has none of it.
    near = blender.solve(blender.example_targets()[3])
    assert near.reached and not near.outside_cover and near.cover_distance == 0.0 and near.hint == ""
    # Batches carry the same, per target.
    batch = blender.solve_batch([target, blender.example_targets()[3]])
    assert batch.outside_cover.tolist() == [True, False]
    assert batch.cover_distance[0] == pytest.approx(result.cover_distance)
    assert batch.result(0).hint == result.hint


def test_a_y_up_target_is_recognised_as_the_wrong_space(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    inside = blender.example_targets()[[1, 4, 6]].mean(axis=0)
    x, y, z = inside
    as_y_up = np.array([x, z, -y])  # the same point written in a Y-up convention
    result = blender.solve(as_y_up)
    assert not result.reached and result.outside_cover and result.y_up_suspected
    assert "Y-up" in result.hint
    assert blender.solve(inside).reached


def test_a_miss_inside_the_cover_is_not_called_outside(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=3, tolerance=1e-9,
                                    max_iterations=1, restart=False)
    target = blender.example_targets()[[0, 5, 9]].mean(axis=0)
    result = blender.solve(target)
    assert not result.reached and not result.outside_cover
    assert result.cover_distance < 0.5 * blender.cover.spacings[0]
    assert result.hint.startswith("not reached: the target is within what the examples cover")


# -- stalled searches stop ----------------------------------------------------------------------


@pytest.mark.parametrize("method", ["nelder_mead", "gradient_descent"])
def test_searches_stop_when_stalled_on_an_unreachable_target(cluster, method):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8)
    for target in ([3.0, -2.0, 1.0], [0.0, 0.0, -1.0]):
        lm = blender.solve(target)
        other = blender.solve(target, method=method)
        assert not other.reached and other.outside_cover
        assert other.error <= other.rbf_errors[0] + 1e-12
        assert other.error == pytest.approx(lm.error, rel=1e-3)
        # Evaluations of the order of LM's, far below the budget (400 k = 3200 for NM).
        assert other.evaluations <= 10 * lm.evaluations, (other.evaluations, lm.evaluations)


@pytest.mark.parametrize("method", ["nelder_mead", "gradient_descent"])
def test_stall_rule_does_not_stop_a_search_that_is_getting_there(cluster, method):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=6)
    rng = np.random.default_rng(4)
    target, _ = hand_position(cluster, [1, 4, 6], rng.dirichlet(np.ones(3)))
    assert blender.solve(target, method=method).reached


# -- sweeps: examples left out per target, subsets ---------------------------------------------


def test_leave_one_out_sweep_never_uses_the_left_out_example(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=5)
    targets = blender.example_targets()
    n = cluster.n_examples
    with_own = blender.solve_batch(targets)
    assert np.all(with_own.reached)
    sweep = blender.solve_batch(targets, exclude=range(n))
    for i in range(n):
        assert i not in sweep.indices[i]
        assert i in with_own.indices[i]
    assert np.median(sweep.errors) > np.median(with_own.errors)
    # One target, several examples out; a mask works the same as lists.
    single = blender.solve(targets[0], exclude=[0, 1, 2])
    assert not set(single.indices.tolist()) & {0, 1, 2}
    mask = np.zeros((n, n), dtype=bool)
    mask[np.arange(n), np.arange(n)] = True
    assert np.array_equal(blender.solve_batch(targets, exclude=mask).indices, sweep.indices)
    with pytest.raises(solver.SolverError, match="fewer than k = 5"):
        blender.solve(targets[0], exclude=range(6))
    with pytest.raises(solver.SolverError, match="exclude has 2 entries for 10 targets"):
        blender.solve_batch(targets, exclude=[0, 1])
    with pytest.raises(solver.SolverError, match="must lie in 0..9"):
        blender.solve(targets[0], exclude=[10])


def test_subset_blender_solves_as_one_built_from_scratch(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint("hand.R", offset=(0.0, 0.05, 0.0)), k=6)
    keep = [9, 0, 3, 4, 7, 8, 2]
    sub = blender.subset(keep)
    fresh = solver.InverseBlender(cluster.subset(keep), solver.PositionConstraint("hand.R", offset=(0.0, 0.05, 0.0)),
                                  k=6)
    assert sub.k == 6 and sub.cluster.n_examples == 7 and blender.cluster.n_examples == 10
    assert np.allclose(sub.normalizations, fresh.normalizations)
    targets = np.concatenate((blender.example_targets()[[1, 5, 6]], [[3.0, -2.0, 1.0]]))
    a, b = sub.solve_batch(targets), fresh.solve_batch(targets)
    assert np.array_equal(a.indices, b.indices)
    assert np.allclose(a.errors, b.errors, atol=1e-9)
    assert np.array_equal(a.reached, b.reached) and np.array_equal(a.outside_cover, b.outside_cover)
    # Indices of a subset's results refer to the subset; its poses are its own examples'.
    assert np.allclose(sub.example_poses().positions, blender.example_poses().positions[keep])
    assert solver.InverseBlender(cluster, solver.PositionConstraint("hand.R"), k=8).subset([1, 2, 3]).k == 3
