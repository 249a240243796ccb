"""Inverse blending (paper §5): blend weights of a cluster's examples that meet constraints.

Build an `InverseBlender` once per cluster and constraint set; it precomputes everything a
solve needs -- the examples' param-frame rotations premultiplied by the rest rotations of
the effector chains (the blend is linear in them), their root positions, their features
and the constraints' normalisations -- so a solve only blends the k chosen examples' chain
joints and runs a short forward kinematics over them, vectorised over every weight vector
the optimizer wants at once (and over targets in a batch solve).

A solve: the k examples nearest the target in constraint (feature) space; Gaussian RBF
weights over them as the start (a warm start is used instead when it is better); then the
optimizer (default Levenberg-Marquardt, see `optimize`). Monotone optimizers and a final
comparison make sure a solve never ends worse than its RBF start; a target the cluster
cannot reach within the tolerance comes back with `reached = False`, its residual, and a
hint (`outside_cover`, `cover_distance`, `y_up_suspected`, `hint`: see `cover`).

Space: targets and results are in the cluster's armature space (Z up), which with a common
start is example 0's (see `blend.Cluster`). Frames are Blender frame numbers (see `clip`).
Results to poses: `world_pose(result, frame=None)` gives every joint's armature-space
transform (a `WorldPose`), `example_poses()` each example's at its param frame,
`pose_errors(pose, target)` the constraint errors of any pose (e.g. Blender's evaluated
one). Sweeps: `solve_batch(..., exclude=)` keeps examples out per target (leave-one-out,
with `example_targets()`), `subset(indices)` is the blender of a cluster variant, built
from what this one prepared.
"""

import functools
import inspect
import time

import numpy as np

from . import quat
from .blend import Cluster
from .chain_blend import ChainBlend
from .constraints import ConstraintSet
from .cover import Cover, CoverHint
from .errors import SolverError
from .optimize import FD_STEP, get_optimizer, jacobian_rows, levenberg_marquardt, levenberg_marquardt_one
from .pose import WorldPose
from .rbf import RbfKernel, project_weights, rbf_weights
from .solve_result import BatchResult, Continuation, RbfStart, SolveResult

class _Problem:
    """The optimizers' view of T targets: residuals of blends of each target's k examples."""

    def __init__(self, blender, indices, targets):
        self.blender = blender
        self.local_sel, self.root_sel = blender.chain_blend.gather(indices)
        self.targets = targets[:, None, :]      # (T, 1, D): broadcast over the B weight rows
        self.scales = blender.scales
        self.tolerance = blender.tolerance

    def residuals(self, weights, rows=None):
        return self.evaluate(weights, rows)[0]

    def evaluate(self, weights, rows=None):
        """Residuals (T', B, m) of weights (T', B, k) and their world vectors (the state a
        later solve continues from: residuals for another target need no new blend)."""
        if rows is None:
            ls, rs, tg = self.local_sel, self.root_sel, self.targets
        else:
            ls, rs, tg = self.local_sel[rows], self.root_sel[rows], self.targets[rows]
        world = self.blender.chain_blend.world(ls, rs, weights)
        return self.blender.constraints.residuals(world, tg, self.scales), world

    def errors(self, residuals):
        return self.blender.constraints.errors_from_residuals(residuals, self.scales)

    def satisfied(self, residuals):
        limits = self.blender.residual_limits
        if limits.size == 1:
            return (residuals * residuals).sum(axis=-1) <= limits[0]
        return (self.errors(residuals) <= self.tolerance).all(axis=-1)


def _positive(name, value):
    """`value` as a float > 0, else a SolverError naming the parameter."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise SolverError(f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(number) and number > 0.0):
        raise SolverError(f"{name} must be a positive number, got {value!r}")
    return number


def _positive_or_none(name, value):
    return None if value is None else _positive(name, value)


@functools.lru_cache(maxsize=None)
def _parameters(optimizer):
    """The keyword names an optimizer takes (its signature is read once: solves pass options often)."""
    return tuple(inspect.signature(optimizer).parameters)


def _method_options(method, options):
    """`options` as a dict of keyword arguments `method`'s optimizer accepts, else a SolverError."""
    if options is None:
        return {}
    if not isinstance(options, dict) or not all(isinstance(key, str) for key in options):
        raise SolverError(f"method_options must be a dict of keyword arguments, got {options!r}")
    if method == "rbf":
        if options:
            raise SolverError("method 'rbf' takes no method_options")
        return {}
    accepted = _parameters(get_optimizer(method))
    unknown = sorted(key for key in options if key in ("problem", "start") or key not in accepted)
    if unknown:
        choices = ", ".join(name for name in accepted if name not in ("problem", "start"))
        raise SolverError(f"optimizer '{method}' has no option {', '.join(unknown)}; it takes: {choices}")
    return dict(options)


def _count(name, value, minimum=0):
    """`value` as an int >= minimum (an integer-valued number), else a SolverError naming it."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise SolverError(f"{name} must be a whole number, got {value!r}") from None
    if not np.isfinite(number) or number != int(number):
        raise SolverError(f"{name} must be a whole number, got {value!r}")
    if number < minimum:
        raise SolverError(f"{name} must be at least {minimum}, got {value!r}")
    return int(number)


class _PerTuple(dict):
    """What is built once per chosen example tuple (k,), in order (a target moving over the
    cover keeps choosing the same few tuples); bounded: full, it starts over."""

    SIZE = 4096

    def get_or_build(self, indices, build):
        key = indices.tobytes()
        value = self.get(key)
        if value is None:
            if len(self) >= self.SIZE:
                self.clear()
            value = self[key] = build(indices)
        return value


class InverseBlender:
    """Inverse blending of one cluster toward one set of constraints.

    cluster: a `Cluster` (or a sequence of MotionClips, wrapped). constraints: a Constraint
    or a sequence of them (eq. 3). k: examples blended per solve (default min(8, cluster
    size)). method: the default optimizer ('lm', 'nelder_mead', 'hill_climbing',
    'gradient_descent', 'coordinate_search', or 'rbf' for RBF interpolation alone).
    sigma: RBF kernel width in normalised feature units (None = the k examples' mean
    nearest-neighbour spacing, see `rbf`). tolerance: per-constraint error (m / rad) at
    which a solve stops and counts as reached. restart: when LM stalls above tolerance,
    restart it from the best single example and keep the better. method_options: keyword
    arguments for the default optimizer (e.g. `{"delta": 0.0005, "max_sweeps": 200}` for
    the coordinate search, `{"stall_window": None}` for Nelder-Mead), checked against its
    signature here; a per-call `method=` other than the default runs with its defaults
    unless that call gives its own `method_options`.

    Constraints are bound to the cluster's rig here (a PointingConstraint without an axis
    takes its bone's direction, see there); `constraints` is the bound ConstraintSet.
    `example_world` {effector: (N, n_e, 3)}: each example's constraint vectors at its param
    frame, in armature space -- per effector, the world positions of its constraints'
    points and the world directions of their axes, in constraint order (position: [point];
    pointing: [ray origin, axis]; rotation: its 3 axes or 1); `example_poses()` gives whole
    poses.
    """

    def __init__(self, cluster, constraints, k=None, method="lm", sigma=None, tolerance=1e-4,
                 max_iterations=40, restart=True, method_options=None):
        if not isinstance(cluster, Cluster):
            cluster = Cluster(cluster)
        self.cluster = cluster
        self.constraints = ConstraintSet(constraints, cluster.skeleton)
        n = cluster.n_examples
        if k is None:
            k = min(8, n)
        k = _count("k", k, minimum=1)
        if k > n:
            raise SolverError(
                f"k = {k} is larger than the cluster ({n} example{'s' if n != 1 else ''}); "
                f"lower k or record more examples")
        self.k = k
        for effector in self.constraints.effectors:
            cluster.skeleton.index(effector)  # raises "joint '...' is not in the skeleton"
        if method != "rbf":
            get_optimizer(method)
        self.method = method
        self.method_options = _method_options(method, method_options)
        self.sigma = _positive_or_none("sigma", sigma)
        self.tolerance = _positive("tolerance", tolerance)
        self.max_iterations = _count("max_iterations", max_iterations)
        self.restart = bool(restart)
        self.chain_blend = ChainBlend(cluster, self.constraints)
        self._prepare_examples()

    def _prepare_examples(self):
        """Everything per example: world vectors, normalisations, features, the cover."""
        # Each example alone, once: its world vectors give features and normalisations.
        cb = self.chain_blend
        eye = np.eye(self.cluster.n_examples)
        self.example_world = {e: v for e, v in cb.world(cb.local_flat, cb.root_positions, eye).items()}
        self.normalizations = self.constraints.normalizations(self.example_world)
        self.priorities = np.array([c.priority for c in self.constraints.constraints])
        self.scales = np.sqrt(self.priorities * self.normalizations)
        self.feature_weights = np.concatenate([
            np.full(s.stop - s.start, sc) for s, sc in zip(self.constraints.feature_slices, self.scales)])
        self.example_features = self.constraints.features(self.example_world) * self.feature_weights
        # |sqrt(c n) r|^2 at the tolerance, per constraint: the single-constraint stop test.
        self.residual_limits = (self.tolerance * self.scales) ** 2
        self.cover = Cover(self.constraints, self.example_world)
        self._kernels = _PerTuple()  # factorised RBF kernel per chosen example tuple (`_rbf_start`)

    def subset(self, indices, k=None, name=None):
        """An InverseBlender of some of the cluster's examples, from what this one prepared.

        indices: example indices (cluster order); k: default min(this k, len(indices)).
        The per-example data are selected, not recomputed; the normalisations, features and
        cover are the subset's own (as a rebuild would make them). Same constraints,
        optimizer, sigma and tolerance. For coverage maps per cluster variant.
        """
        cluster = self.cluster.subset(indices, name)
        n = cluster.n_examples
        k = min(self.k, n) if k is None else _count("k", k, minimum=1)
        if k > n:
            raise SolverError(f"k = {k} is larger than the subset ({n} examples)")
        out = object.__new__(InverseBlender)
        out.__dict__.update(self.__dict__)
        out.cluster = cluster
        out.k = k
        out.chain_blend = self.chain_blend.subset(self.cluster._indices(indices))
        out._prepare_examples()
        return out

    # -- steps of a solve ------------------------------------------------------------

    def _targets(self, targets, batch):
        targets = self.constraints.pack_targets(targets)
        if not batch:
            if targets.ndim != 1:
                raise SolverError(f"solve() takes one target; use solve_batch for shape {targets.shape}")
            targets = targets[None]
        elif targets.ndim != 2:
            raise SolverError(f"solve_batch takes targets of shape (n, {self.constraints.target_size}), got {targets.shape}")
        return targets

    def _exclusion(self, exclude, n_targets):
        """`exclude` as a (T, N) bool mask, or None; SolverError when it leaves fewer than k."""
        if exclude is None:
            return None
        n = self.cluster.n_examples
        mask = np.zeros((n_targets, n), dtype=bool)
        if isinstance(exclude, np.ndarray) and exclude.dtype == bool:
            if exclude.shape != (n_targets, n):
                raise SolverError(f"exclude mask must have shape ({n_targets}, {n}), got {exclude.shape}")
            mask[:] = exclude
        else:
            if len(exclude) != n_targets:
                raise SolverError(f"exclude has {len(exclude)} entries for {n_targets} targets")
            for t, entry in enumerate(exclude):
                if entry is None:
                    continue
                idx = np.atleast_1d(np.asarray(entry, dtype=np.int64))
                if np.any(idx < 0) or np.any(idx >= n):
                    raise SolverError(f"exclude: example indices must lie in 0..{n - 1}, got {idx.tolist()}")
                mask[t, idx] = True
        left = n - int(mask.sum(axis=1).max(initial=0))
        if left < self.k:
            raise SolverError(f"exclude leaves {left} examples for a target, fewer than k = {self.k}")
        return mask

    def nearest(self, targets, exclude=None):
        """Indices (T, k) of the k examples nearest each target in feature space, nearest first.

        exclude: optional (T, N) bool mask of examples a target may not use.
        """
        tf = self.constraints.target_features(targets, self.example_world) * self.feature_weights
        d2 = ((tf[:, None, :] - self.example_features[None]) ** 2).sum(axis=-1)
        if exclude is not None:
            d2 = np.where(exclude, np.inf, d2)
        # Clusters are small (tens of examples): a full stable sort is cheapest and deterministic.
        return d2.argsort(axis=1, kind="stable")[:, :self.k], tf

    def _rbf_start(self, indices, target_features):
        """Projected RBF weights (T, k) of the chosen examples `indices` (T, k) at the targets."""
        if len(indices) == 1:
            # The kernel (sigma included) depends only on which examples, in which order, were
            # chosen: factorised once per tuple, a query costs its kernel row and one solve
            # (the floats of `rbf_weights`).
            kernel = self._kernels.get_or_build(
                indices[0], lambda chosen: RbfKernel(self.example_features[chosen], self.sigma))
            return project_weights(kernel.weights(target_features[0]))[None]
        return project_weights(rbf_weights(self.example_features[indices], target_features, self.sigma))

    def _warm_weights(self, indices, warm_starts):
        """Warm-start weights mapped onto `indices` (T, k); rows without overlap are NaN."""
        out = np.full(indices.shape, np.nan)
        for t, warm in enumerate(warm_starts):
            if warm is None:
                continue
            w_idx, w_w = (warm.indices, warm.weights) if hasattr(warm, "weights") else warm
            w_idx, w_w = np.asarray(w_idx).reshape(-1), np.asarray(w_w, dtype=float).reshape(-1)
            if w_idx.shape != w_w.shape:
                raise SolverError(f"warm start: {w_idx.size} example indices but {w_w.size} weights")
            # Each chosen example's warm weight (0 when the warm start does not have it).
            mapped = np.where(indices[t][:, None] == w_idx, w_w, 0.0).sum(axis=1)
            total = mapped.sum()
            if total > 1e-12 and (mapped >= 0.0).all():
                out[t] = mapped / total
        return out

    # -- solving ---------------------------------------------------------------------

    def solve(self, target, warm_start=None, method=None, exclude=None, method_options=None):
        """Solve one target: the flat target vector (or one target per constraint).

        warm_start: a previous SolveResult (or (indices, weights)); used as the start when it
        is better than the RBF start on this target (interactive re-solving). A reached
        result of this blender whose examples are chosen again is *continued*: its blended
        poses give this target's residuals and Jacobian without blending anything, so LM
        steps from it at once (a target following a moving Empty costs one or two blends).
        exclude: example indices (cluster order) this solve may not use.
        method / method_options: this solve's optimizer and its keyword arguments (default:
        the blender's own).
        """
        t0 = time.perf_counter()
        targets = self._targets(target, batch=False)
        mask = None if exclude is None else self._exclusion([exclude], 1)
        method, options = self._method(method, method_options)
        if method == "lm":
            result = self._solve_one_lm(targets, warm_start, options, mask)
        else:
            result = self._solve(targets, None if warm_start is None else [warm_start], method, options, mask).result(0)
        result.time_s = time.perf_counter() - t0
        return result

    def solve_batch(self, targets, warm_starts=None, method=None, exclude=None, method_options=None):
        """Solve many targets (n, target_size) at once, vectorised across targets.

        warm_starts: None or a sequence (one per target, entries may be None).
        exclude: None, or per target the example(s) it may not use -- a sequence of an index,
        a list of indices or None per target, or a (n, N) bool mask. A leave-one-out sweep:
        `solve_batch(example_targets(), exclude=range(N))`.
        """
        t0 = time.perf_counter()
        targets = self._targets(targets, batch=True)
        if warm_starts is not None and len(warm_starts) != len(targets):
            raise SolverError(f"{len(warm_starts)} warm starts for {len(targets)} targets")
        mask = self._exclusion(exclude, len(targets))
        batch = self._solve(targets, warm_starts, *self._method(method, method_options), mask)
        batch.time_s = time.perf_counter() - t0
        return batch

    def _method(self, method, method_options):
        """This solve's optimizer name and its keyword arguments (default: the blender's own)."""
        method = self.method if method is None else method
        if method_options is not None:
            return method, _method_options(method, method_options)
        if method == self.method:
            return method, self.method_options
        if method != "rbf":
            get_optimizer(method)  # an unknown name fails here, before any work
        return method, {}

    def _solve(self, targets, warm_starts, method, options, exclude=None):
        if method == "lm" and warm_starts is not None and any(
                getattr(getattr(w, "continuation", None), "blender", None) is self for w in warm_starts):
            # Continued warm starts (see `solve`) cost a blend or two each: one by one, as
            # `solve` takes them.
            return BatchResult.of([
                self._solve_one_lm(targets[t:t + 1], warm_starts[t], options,
                                   None if exclude is None else exclude[t:t + 1])
                for t in range(len(targets))], method)
        indices, tf = self.nearest(targets, exclude)
        rbf_w = self._rbf_start(indices, tf)
        problem = _Problem(self, indices, targets)
        n_targets, k = indices.shape
        rbf_r = None
        use_warm = np.zeros(n_targets, dtype=bool)
        if warm_starts is not None:
            warm = self._warm_weights(indices, warm_starts)
            has_warm = ~np.isnan(warm[:, 0])
            candidates = np.stack((rbf_w, np.where(has_warm[:, None], warm, rbf_w)), axis=1)
            r_both = problem.residuals(candidates)
            f_both = (r_both ** 2).sum(axis=-1)
            rbf_r = r_both[:, 0]
            use_warm = has_warm & (f_both[:, 1] < f_both[:, 0])
            start = np.where(use_warm[:, None], warm, rbf_w)
        else:
            start = rbf_w
            if method != "lm":
                rbf_r = problem.residuals(rbf_w[:, None, :])[:, 0]
        if method == "rbf":
            return self._result(problem, targets, indices, rbf_w, rbf_r, rbf_w, rbf_r,
                                np.zeros(n_targets, dtype=np.int64), np.ones(n_targets, dtype=np.int64), method,
                                np.zeros(n_targets, dtype=bool))
        optimizer = get_optimizer(method)
        if optimizer is levenberg_marquardt:
            out = levenberg_marquardt(problem, start, **{"max_iterations": self.max_iterations, **options})
        else:
            out = optimizer(problem, start, **options)
        if rbf_r is None:
            rbf_r = out.start_residuals  # LM evaluated the RBF start first anyway
        return self._improved_result(problem, targets, indices, rbf_w, rbf_r, out, method, use_warm)

    def _solve_one_lm(self, targets, warm_start, options, exclude=None):
        """`_solve` for one target (1, D) and LM, without the batch machinery: a SolveResult.

        The same steps and floats; with a warm start, the RBF and warm candidates and the
        first LM evaluation of one of them are one batch (rows [RBF, warm, LM rows]: two
        rows and then k + 1, laid out as `_solve`'s two separate batches, so that BLAS
        rounds every row as there), and LM goes on from it when that start won. A continued
        warm start (see `solve`) needs no evaluation before LM, and the RBF start is worked
        out only when read or when the target is missed.
        """
        indices, tf = self.nearest(targets, exclude)
        problem = _Problem(self, indices, targets)
        lm = {"max_iterations": self.max_iterations, **options}
        step = lm.get("step", FD_STEP)
        continued = self._continued(warm_start, indices[0], problem.targets, step)
        if continued is not None:
            start_w, start_rows, start_world = continued
            out = levenberg_marquardt_one(problem, start_w, start_rows=start_rows, start_state=start_world,
                                          start_evaluations=0, measure_curvature=True,
                                          first_curvature=warm_start.continuation.predicted_curvature(targets[0]),
                                          **lm)
            return self._one_result(problem, targets, indices, RbfStart(self, problem, indices, tf), out, True, step,
                                    warm_start.continuation)
        rbf_w = self._rbf_start(indices, tf)
        warm = None if warm_start is None else self._warm_weights(indices, (warm_start,))[0]
        if warm is not None and not np.isnan(warm[0]):
            # Which start wins is known only after this batch; a target moving smoothly
            # keeps the winner of its previous solve (9 times in 10), so that start's LM
            # rows come with it, and only a wrong guess costs LM its own first evaluation.
            guess_warm = getattr(warm_start, "warm_started", True)
            guess = warm if guess_warm else rbf_w[0]
            rows = np.concatenate((rbf_w, warm[None], jacobian_rows(guess, step)))
            r_all, world = problem.evaluate(rows[None])
            r_all = r_all[0]
            rbf_r = r_all[0]
            f_both = (r_all[:2] ** 2).sum(axis=-1)
            use_warm = bool(f_both[1] < f_both[0])
            if use_warm == guess_warm:
                out = levenberg_marquardt_one(problem, warm if use_warm else rbf_w[0], start_rows=r_all[2:],
                                              start_state={e: v[:, 2:] for e, v in world.items()}, **lm)
            else:
                out = levenberg_marquardt_one(problem, warm if use_warm else rbf_w[0], **lm)
        else:
            use_warm = False
            out = levenberg_marquardt_one(problem, rbf_w[0], **lm)
            rbf_r = out.start_residuals[0]
        rbf = RbfStart(self, problem, indices, tf, rbf_w[0], rbf_r)
        return self._one_result(problem, targets, indices, rbf, out, use_warm, step)

    def _continued(self, warm_start, indices, target, step):
        """(weights (k,), residuals (k+1, m), world) to continue LM from `warm_start` for one
        target (1, 1, D) over the chosen `indices` (k,), or None: only a reached SolveResult
        of this blender over the same examples (in any order) and LM step continues."""
        cont = getattr(warm_start, "continuation", None)
        if cont is None or cont.blender is not self or cont.step != step or cont.indices.shape != indices.shape:
            return None
        weights, world = cont.weights, cont.world
        chosen, before = indices.tolist(), cont.indices.tolist()
        if chosen != before:
            where = {j: i for i, j in enumerate(before)}
            order = [where.get(j) for j in chosen]
            if None in order:
                return None
            order = np.array(order)
            weights = weights[order]
            rows = np.concatenate(([0], order + 1))  # row 1 + j raises weight j
            world = {e: v[:, rows] for e, v in world.items()}
        return weights, self.constraints.residuals(world, target, self.scales)[0], world

    def _one_result(self, problem, targets, indices, rbf, out, warm_started, step, continued=None):
        """`_improved_result` + `_result` for one target: a SolveResult, continuable when
        reached (`continued`: the continuation this solve went on from)."""
        w, r = out.weights, out.residuals
        iterations, evaluations = out.iterations, out.evaluations
        if not problem.satisfied(r[0]):
            if self.restart:
                w, r, iterations, evaluations = self._restart(problem, w, r, iterations, evaluations)
            missed = not problem.satisfied(r[0])
            if missed and float(r[0] @ r[0]) > float(rbf.residuals @ rbf.residuals):  # never worse than RBF
                w, r = rbf.weights[None], rbf.residuals[None]
        errors = problem.errors(r[0])
        reached = bool((errors <= self.tolerance).all())
        continuation = None
        if reached and getattr(out, "state", None) is not None and w is out.weights:
            if continued is None:
                continuation = Continuation(self, indices[0], w[0], out.state, step, targets[0])
            else:
                continuation = Continuation(self, indices[0], w[0], out.state, step, targets[0],
                                             targets[0] - continued.target, out.first_curvature)
        return SolveResult(w[0], indices[0], errors, float((r[0] ** 2).sum()), reached, int(iterations[0]),
                           int(evaluations[0]), 0.0, "lm", bool(warm_started),
                           CoverHint(self.cover, targets[0], errors, reached, self.tolerance), rbf, continuation)

    def _improved_result(self, problem, targets, indices, rbf_w, rbf_r, out, method, warm_started):
        """An optimizer's outcome, restarted (LM) and never worse than the RBF start, as a result."""
        outcome_w, outcome_r = out.weights, out.residuals
        iterations, evaluations = out.iterations, out.evaluations
        if self.restart and method == "lm":
            outcome_w, outcome_r, iterations, evaluations = self._restart(
                problem, outcome_w, outcome_r, iterations, evaluations)
        # A missed target is never worse than its RBF start (non-monotone optimizers, and
        # continued warm starts, which do not compare with it first).
        f_out = (outcome_r ** 2).sum(axis=-1)
        f_rbf = (rbf_r ** 2).sum(axis=-1)
        worse = (f_out > f_rbf) & ~problem.satisfied(outcome_r)
        if worse.any():
            outcome_w = np.where(worse[:, None], rbf_w, outcome_w)
            outcome_r = np.where(worse[:, None], rbf_r, outcome_r)
        return self._result(problem, targets, indices, outcome_w, outcome_r, rbf_w, rbf_r,
                            iterations, evaluations, method, warm_started)

    def _result(self, problem, targets, indices, w, r, rbf_w, rbf_r, iterations, evaluations, method,
                warm_started):
        rbf_err = problem.errors(rbf_r)
        errors = problem.errors(r)
        objective = (r ** 2).sum(axis=-1)
        reached = (errors <= self.tolerance).all(axis=-1)
        hints = tuple(CoverHint(self.cover, targets[t], errors[t], reached[t], self.tolerance)
                      for t in range(len(targets)))
        return BatchResult(w, indices, errors, objective, reached, rbf_w, rbf_err,
                           iterations, evaluations, 0.0, method, warm_started, hints)

    def _restart(self, problem, w, r, iterations, evaluations):
        """Rerun LM for the targets it left above tolerance, from other starts.

        A stall is a local minimum of a non-convex problem, usually with weights pinned
        at zero. First from the uniform blend (the simplex's centre); then, unless that
        met the constraints or came back to the same objective (a target out of reach: its
        closest blend, found a second time), from the best single example (a vertex). The
        best result wins. Many targets run each stage as one vectorised batch.
        """
        satisfied = problem.satisfied(r)
        if satisfied.all():
            return w, r, iterations, evaluations
        stalled = np.flatnonzero(~satisfied)
        k = w.shape[1]
        n = stalled.size
        sub = _SubProblem(problem, stalled)
        f_first = np.sum(r[stalled] ** 2, axis=-1)
        centre = levenberg_marquardt(sub, np.full((n, k), 1.0 / k), self.max_iterations)
        best_w, best_r = centre.weights, centre.residuals
        its, evals = centre.iterations.copy(), centre.evaluations.copy()
        again = ~(problem.satisfied(centre.residuals) | (np.abs(centre.objective - f_first) <= 1e-3 * f_first))
        if again.any():
            rows = np.flatnonzero(again)
            sub_v = _SubProblem(problem, stalled[rows])
            singles = sub_v.residuals(np.broadcast_to(np.eye(k), (rows.size, k, k)))
            vertex = levenberg_marquardt(
                sub_v, np.eye(k)[np.argmin(np.sum(singles ** 2, axis=-1), axis=1)], self.max_iterations)
            take = vertex.objective < centre.objective[rows]
            best_w, best_r = best_w.copy(), best_r.copy()
            best_w[rows[take]] = vertex.weights[take]
            best_r[rows[take]] = vertex.residuals[take]
            its[rows] += vertex.iterations
            evals[rows] += vertex.evaluations + k
        better = np.sum(best_r ** 2, axis=-1) < f_first
        w, r = w.copy(), r.copy()
        w[stalled[better]] = best_w[better]
        r[stalled[better]] = best_r[better]
        iterations = iterations.copy()
        evaluations = evaluations.copy()
        iterations[stalled] += its
        evaluations[stalled] += evals
        return w, r, iterations, evaluations

    # -- results to motion -----------------------------------------------------------

    def rbf(self, target):
        """RBF interpolation alone (no optimisation) for one target."""
        return self.solve(target, method="rbf")

    def blend_param_pose(self, result):
        """Local rotations (J, 4) and root translation (3,) of a result at the param frame."""
        return self.cluster.blend_param_pose(result.indices, result.weights)

    def blend_motion(self, result, fps=None, name="blend", frame_start=1):
        """The whole time-aligned motion of a result, as a MotionClip (for baking).

        Its first sample is Blender frame `frame_start`; `param_frame` is the frame number
        of its parameterization frame (`param_index` the row).
        """
        return self.cluster.blend_motion(result.indices, result.weights, fps, name, frame_start)

    # -- results to armature-space poses ---------------------------------------------

    def world_pose(self, result, frame=None, frame_start=1):
        """Armature-space joint transforms of a result (a SolveResult, or (indices, weights)).

        frame None: at the parameterization frame, a WorldPose (J, ...). Else the blended
        motion (`blend_motion(result, frame_start=frame_start)`) at Blender frame number(s)
        `frame` (a number or an array, leading axes follow). E.g.
        `world_pose(result).point("hand.R", offset)` is where a position constraint's point is.
        """
        indices, weights = (result.indices, result.weights) if hasattr(result, "weights") else result
        if frame is None:
            return self.cluster.blend_world(indices, weights)
        return self.cluster.blend_motion(indices, weights, frame_start=frame_start).world(frame)

    def example_poses(self):
        """Every example at its parameterization frame: a WorldPose (N, J, ...), cluster order."""
        return self.cluster.example_poses()

    def effector_vectors(self, pose):
        """{effector: (..., n_e, 3)} constraint vectors (as `example_world`) of a WorldPose."""
        out = {}
        for effector in self.constraints.effectors:
            local = self.constraints.local_vectors[effector]
            is_point = self.constraints.is_point[effector]
            rotation = pose.rotation(effector)[..., None, :]
            out[effector] = (quat.rotate(rotation, local)
                             + is_point[:, None] * pose.position(effector)[..., None, :])
        return out

    def pose_errors(self, pose, target):
        """Unweighted error per constraint (..., n_constraints) of a WorldPose against a target.

        The pose can come from anywhere with this skeleton -- `world_pose`, or Blender's
        evaluated armature (`WorldPose(skeleton, positions, rotations)` of PoseBone.matrix).
        """
        target = self.constraints.pack_targets(target)
        residuals = self.constraints.residuals(self.effector_vectors(pose), target, self.scales)
        return self.constraints.errors_from_residuals(residuals, self.scales)

    def example_targets(self, point_distance=1.0):
        """(N, target_size): per example, the target it meets exactly at its param frame.

        Position / planar: its point; pointing: `point_distance` along its ray; height
        range: its height mid-range; rotation: its effector's orientation. With
        `solve_batch(..., exclude=range(N))`, a leave-one-out sweep.
        """
        pose = self.example_poses()
        parts = [c.target_met_by(pose.position(c.effector), pose.rotation(c.effector), point_distance)
                 for c in self.constraints.constraints]
        return np.concatenate(parts, axis=-1)


class _SubProblem:
    """A _Problem restricted to some of its targets (for restarts)."""

    def __init__(self, problem, rows):
        self.problem = problem
        self.rows = rows

    def residuals(self, weights, rows=None):
        return self.problem.residuals(weights, self.rows if rows is None else self.rows[rows])

    def evaluate(self, weights, rows=None):
        return self.problem.evaluate(weights, self.rows if rows is None else self.rows[rows])

    def satisfied(self, residuals):
        return self.problem.satisfied(residuals)

    def errors(self, residuals):
        return self.problem.errors(residuals)
