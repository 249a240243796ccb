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
cannot reach within the tolerance comes back with `reached = False` and its residual.
"""

import time
from dataclasses import dataclass

import numpy as np

from . import quat
from .blend import Cluster
from .constraints import ConstraintSet
from .errors import SolverError
from .optimize import get_optimizer, levenberg_marquardt
from .rbf import project_weights, rbf_weights

# Coefficients of the rotation matrix (row-major, 9) in the 16 products q_a q_b of an
# unnormalised quaternion (w, x, y, z); dividing by |q|^2 makes it exact for any length,
# which is how the blend's normalisation enters without a separate step.
_W, _X, _Y, _Z = range(4)
_QUAD = np.zeros((16, 9))
for _entry, _terms in enumerate([
    [(_W, _W, 1), (_X, _X, 1), (_Y, _Y, -1), (_Z, _Z, -1)],
    [(_X, _Y, 2), (_W, _Z, -2)],
    [(_X, _Z, 2), (_W, _Y, 2)],
    [(_X, _Y, 2), (_W, _Z, 2)],
    [(_W, _W, 1), (_X, _X, -1), (_Y, _Y, 1), (_Z, _Z, -1)],
    [(_Y, _Z, 2), (_W, _X, -2)],
    [(_X, _Z, 2), (_W, _Y, -2)],
    [(_Y, _Z, 2), (_W, _X, 2)],
    [(_W, _W, 1), (_X, _X, -1), (_Y, _Y, -1), (_Z, _Z, 1)],
]):
    for _a, _b, _c in _terms:
        _QUAD[_a * 4 + _b, _entry] += _c
# Column 9: |q|^2, so one matrix product gives the unnormalised matrix and its scale.
_QUAD = np.hstack((_QUAD, np.zeros((16, 1))))
_QUAD[[0, 5, 10, 15], 9] = 1.0


class ChainBlend:
    """Blend + forward kinematics of the effector chains at the param frame, precomputed.

    Per effector, its chain (root .. effector) is reduced once to the joints whose
    rotation differs between examples ("segments"): a joint every example holds the same
    (a hips or clavicle the examples never turn, the effector itself when only its head
    is constrained) is folded into the next segment's offset and rotations, exactly,
    because the blend is linear in the quaternions. A segment stores, per example, its
    local rotation premultiplied by the rest rotation and by the folded constants
    (N, 4), and its offset in the previous segment's frame. The world vectors of a blend
    then cost one small matrix product per segment.
    """

    def __init__(self, cluster, constraint_set):
        sk = cluster.skeleton
        n = cluster.n_examples
        root = 0
        root_rest = sk.rest_translations[root] + quat.rotate(sk.rest_rotations[root], cluster.param_root_translation)
        self.root_positions = np.broadcast_to(root_rest, (n, 3)).copy()  # (N, 3), joint 0
        self.effectors = list(constraint_set.effectors)
        self.is_point = {e: constraint_set.is_point[e] for e in self.effectors}
        blocks, layout = [], {}
        offset_count = 0
        for effector in self.effectors:
            chain = sk.chain(effector)
            vectors = constraint_set.local_vectors[effector]
            is_point = constraint_set.is_point[effector]
            head_only = bool(np.all(is_point == 1.0) and np.all(np.abs(vectors) < 1e-15))
            local = quat.multiply(sk.rest_rotations[chain], cluster.param_rotations[:, chain])  # (N, C, 4)
            root_here = chain[0] == root
            pending_offset = np.zeros(3) if root_here else sk.rest_translations[chain[0]].copy()
            pending_rot = quat.IDENTITY.copy()
            segments = []
            for i, joint in enumerate(chain):
                if i > 0:
                    pending_offset = pending_offset + quat.rotate(pending_rot, sk.rest_translations[joint])
                q = quat.multiply(pending_rot, local[:, i])
                constant = np.max(np.abs(q - q[:1])) < 1e-12
                if i == len(chain) - 1 and head_only:
                    constant = True  # the effector's own rotation does not move its head
                if constant:
                    pending_rot = quat.normalize(q[0])
                else:
                    segments.append((pending_offset, q))
                    pending_offset = np.zeros(3)
                    pending_rot = quat.IDENTITY.copy()
            end_vectors = quat.rotate(pending_rot, vectors) + is_point[:, None] * pending_offset
            offsets = [s[0] for s in segments]
            layout[effector] = {
                "first": offset_count,
                "count": len(segments),
                "offsets": offsets,
                "end": end_vectors.T.copy(),          # (3, n_e) in the last segment's frame
                "root": root_here,
            }
            offset_count += len(segments)
            blocks += [s[1] for s in segments]
        self.n_segments = offset_count
        self.layout = layout
        # Per effector: (name, first segment, count, end vectors, offsets * is_point per
        # segment (3, n), is_point, chain starts at joint 0) -- what world() loops over.
        self._plan = [
            (e, lay["first"], lay["count"], lay["end"],
             [o[:, None] * self.is_point[e] for o in lay["offsets"]], self.is_point[e], lay["root"])
            for e, lay in layout.items()]
        if blocks:
            self.local_flat = np.stack(blocks, axis=1).reshape(n, -1)  # (N, S*4)
        else:
            self.local_flat = np.zeros((n, 0))

    def gather(self, indices):
        """Per-target example data (T, k, ...) for chosen example indices (T, k)."""
        return self.local_flat[indices], self.root_positions[indices]

    def world(self, local_sel, root_sel, weights):
        """World vectors {effector: (..., B, n_e, 3)} of blends weights (..., B, k).

        local_sel (..., k, S*4), root_sel (..., k, 3) from `gather`; weights normalised.
        """
        root = np.matmul(weights, root_sel)                        # (..., B, 3)
        if self.n_segments:
            q = np.matmul(weights, local_sel)                      # (..., B, S*4)
            q = q.reshape(q.shape[:-1] + (self.n_segments, 4))
            products = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
            rot = products @ _QUAD
            rot = (rot[..., :9] / rot[..., 9:]).reshape(rot.shape[:-1] + (3, 3))  # (..., B, S, 3, 3)
        out = {}
        for effector, first, count, end, lifted, h, has_root in self._plan:
            if count:
                v = rot[..., first + count - 1, :, :] @ end                  # (..., B, 3, n)
                for s in range(count - 1, 0, -1):
                    v = rot[..., first + s - 1, :, :] @ (v + lifted[s])
                v = v + lifted[0]
            else:
                v = np.broadcast_to(end, root.shape[:-1] + end.shape)
            if has_root:
                v = v + root[..., :, None] * h
            out[effector] = np.swapaxes(v, -1, -2)
        return out


class _Problem:
    """The optimizers' view of T targets: residuals of blends of each target's k examples."""

    def __init__(self, blender, indices, targets):
        self.blender = blender
        self.local_sel, self.root_sel = blender.chain_blend.gather(indices)
        self.targets = targets[:, None, :]      # (T, 1, D): broadcast over the B weight rows
        self.scales = blender.scales
        self.tolerance = blender.tolerance

    def residuals(self, weights, rows=None):
        if rows is None:
            ls, rs, tg = self.local_sel, self.root_sel, self.targets
        else:
            ls, rs, tg = self.local_sel[rows], self.root_sel[rows], self.targets[rows]
        world = self.blender.chain_blend.world(ls, rs, weights)
        return self.blender.constraints.residuals(world, tg, self.scales)

    def errors(self, residuals):
        return self.blender.constraints.errors_from_residuals(residuals, self.scales)

    def satisfied(self, residuals):
        limits = self.blender.residual_limits
        if limits.size == 1:
            return np.sum(residuals * residuals, axis=-1) <= limits[0]
        return np.all(self.errors(residuals) <= self.tolerance, axis=-1)


@dataclass
class SolveResult:
    """One solved target.

    weights (k,) sum to one over `indices` (k,), the chosen cluster examples (nearest first);
    errors (n_constraints,) unweighted |r_i| per constraint (m or chordal rad); objective
    eq. 3; reached: every error within the tolerance (False = the cluster cannot reach the
    target: this is the closest blend found, never worse than `rbf_weights`);
    iterations, evaluations (blended poses), time_s, method.
    """

    weights: np.ndarray
    indices: np.ndarray
    errors: np.ndarray
    objective: float
    reached: bool
    rbf_weights: np.ndarray
    rbf_errors: np.ndarray
    iterations: int
    evaluations: int
    time_s: float
    method: str

    @property
    def unreachable(self):
        return not self.reached

    @property
    def error(self):
        """The largest constraint error."""
        return float(np.max(self.errors))


@dataclass
class BatchResult:
    """Many targets solved together: the SolveResult fields with a leading target axis.

    time_s is the whole batch; `result(i)` gives target i as a SolveResult.
    """

    weights: np.ndarray
    indices: np.ndarray
    errors: np.ndarray
    objective: np.ndarray
    reached: np.ndarray
    rbf_weights: np.ndarray
    rbf_errors: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    time_s: float
    method: str

    def __len__(self):
        return len(self.weights)

    def result(self, i):
        return SolveResult(self.weights[i], self.indices[i], self.errors[i], float(self.objective[i]),
                           bool(self.reached[i]), self.rbf_weights[i], self.rbf_errors[i],
                           int(self.iterations[i]), int(self.evaluations[i]), self.time_s / len(self),
                           self.method)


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


class InverseBlender:
    """Inverse blending of one cluster toward one set of constraints.

    cluster: a `Cluster` (or a sequence of MotionClips, wrapped). constraints: a Constraint
    or a sequence of them (eq. 3). k: examples blended per solve (default min(8, cluster
    size)). method: the default optimizer ('lm', 'nelder_mead', 'hill_climbing',
    'gradient_descent', 'coordinate_search', or 'rbf' for RBF interpolation alone).
    sigma: RBF kernel width in normalised feature units (None = the k examples' mean
    nearest-neighbour spacing, see `rbf`). tolerance: per-constraint error (m / rad) at
    which a solve stops and counts as reached. restart: when LM stalls above tolerance,
    restart it from the best single example and keep the better.
    """

    def __init__(self, cluster, constraints, k=None, method="lm", sigma=None, tolerance=1e-4,
                 max_iterations=40, restart=True):
        if not isinstance(cluster, Cluster):
            cluster = Cluster(cluster)
        self.cluster = cluster
        self.constraints = constraints if isinstance(constraints, ConstraintSet) else ConstraintSet(constraints)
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
        self.sigma = _positive_or_none("sigma", sigma)
        self.tolerance = _positive("tolerance", tolerance)
        self.max_iterations = _count("max_iterations", max_iterations)
        self.restart = bool(restart)
        self.chain_blend = ChainBlend(cluster, self.constraints)
        # Each example alone, once: its world vectors give features and normalisations.
        cb = self.chain_blend
        eye = np.eye(n)
        self.example_world = {e: v for e, v in cb.world(cb.local_flat, cb.root_positions, eye).items()}
        self.normalizations = self.constraints.normalizations(self.example_world)
        self.priorities = np.array([c.priority for c in self.constraints.constraints])
        self.scales = np.sqrt(self.priorities * self.normalizations)
        self.feature_weights = np.concatenate([
            np.full(s.stop - s.start, sc) for s, sc in zip(self.constraints.feature_slices, self.scales)])
        self.example_features = self.constraints.features(self.example_world) * self.feature_weights
        # |sqrt(c n) r|^2 at the tolerance, per constraint: the single-constraint stop test.
        self.residual_limits = (self.tolerance * self.scales) ** 2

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

    def nearest(self, targets):
        """Indices (T, k) of the k examples nearest each target in feature space, nearest first."""
        tf = self.constraints.target_features(targets, self.example_world) * self.feature_weights
        d2 = np.sum((tf[:, None, :] - self.example_features[None]) ** 2, axis=-1)
        # Clusters are small (tens of examples): a full stable sort is cheapest and deterministic.
        return np.argsort(d2, axis=1, kind="stable")[:, :self.k], tf

    def _rbf_start(self, indices, target_features):
        raw = rbf_weights(self.example_features[indices], target_features, self.sigma)
        return project_weights(raw)

    def _warm_weights(self, indices, warm_starts):
        """Warm-start weights mapped onto `indices` (T, k); rows without overlap are NaN."""
        out = np.full(indices.shape, np.nan)
        for t, warm in enumerate(warm_starts):
            if warm is None:
                continue
            w_idx, w_w = (warm.indices, warm.weights) if hasattr(warm, "weights") else warm
            lookup = dict(zip(np.asarray(w_idx).tolist(), np.asarray(w_w, dtype=float).tolist()))
            mapped = np.array([lookup.get(i, 0.0) for i in indices[t].tolist()])
            if mapped.sum() > 1e-12 and np.all(mapped >= 0.0):
                out[t] = mapped / mapped.sum()
        return out

    # -- solving ---------------------------------------------------------------------

    def solve(self, target, warm_start=None, method=None):
        """Solve one target: the flat target vector (or one target per constraint).

        warm_start: a previous SolveResult (or (indices, weights)); used as the start when it
        is better than the RBF start on this target (interactive re-solving).
        """
        t0 = time.perf_counter()
        targets = self._targets(target, batch=False)
        batch = self._solve(targets, None if warm_start is None else [warm_start], method)
        batch.time_s = time.perf_counter() - t0
        return batch.result(0)

    def solve_batch(self, targets, warm_starts=None, method=None):
        """Solve many targets (n, target_size) at once, vectorised across targets.

        warm_starts: None or a sequence (one per target, entries may be None).
        """
        t0 = time.perf_counter()
        targets = self._targets(targets, batch=True)
        if warm_starts is not None and len(warm_starts) != len(targets):
            raise SolverError(f"{len(warm_starts)} warm starts for {len(targets)} targets")
        batch = self._solve(targets, warm_starts, method)
        batch.time_s = time.perf_counter() - t0
        return batch

    def _solve(self, targets, warm_starts, method):
        method = self.method if method is None else method
        indices, tf = self.nearest(targets)
        rbf_w = self._rbf_start(indices, tf)
        problem = _Problem(self, indices, targets)
        n_targets, k = indices.shape
        rbf_r = None
        if warm_starts is not None:
            warm = self._warm_weights(indices, warm_starts)
            has_warm = ~np.isnan(warm[:, 0])
            candidates = np.stack((rbf_w, np.where(has_warm[:, None], warm, rbf_w)), axis=1)
            r_both = problem.residuals(candidates)
            f_both = np.sum(r_both ** 2, axis=-1)
            rbf_r = r_both[:, 0]
            use_warm = has_warm & (f_both[:, 1] < f_both[:, 0])
            start = np.where(use_warm[:, None], warm, rbf_w)
        else:
            start = rbf_w
            if method != "lm":
                rbf_r = problem.residuals(rbf_w[:, None, :])[:, 0]
        if method == "rbf":
            outcome_w, outcome_r = rbf_w, rbf_r
            iterations = np.zeros(n_targets, dtype=np.int64)
            evaluations = np.ones(n_targets, dtype=np.int64)
        else:
            optimizer = get_optimizer(method)
            if optimizer is levenberg_marquardt:
                out = levenberg_marquardt(problem, start, self.max_iterations)
            else:
                out = optimizer(problem, start)
            outcome_w, outcome_r = out.weights, out.residuals
            iterations, evaluations = out.iterations, out.evaluations
            if rbf_r is None:
                rbf_r = out.start_residuals  # LM evaluated the RBF start first anyway
            if self.restart and optimizer is levenberg_marquardt:
                outcome_w, outcome_r, iterations, evaluations = self._restart(
                    problem, outcome_w, outcome_r, iterations, evaluations)
            # Never worse than the RBF start (non-monotone optimizers included).
            f_out = np.sum(outcome_r ** 2, axis=-1)
            f_rbf = np.sum(rbf_r ** 2, axis=-1)
            worse = f_out > f_rbf
            outcome_w = np.where(worse[:, None], rbf_w, outcome_w)
            outcome_r = np.where(worse[:, None], rbf_r, outcome_r)
        rbf_err = problem.errors(rbf_r)
        errors = problem.errors(outcome_r)
        objective = np.sum(outcome_r ** 2, axis=-1)
        reached = np.all(errors <= self.tolerance, axis=-1)
        return BatchResult(outcome_w, indices, errors, objective, reached, rbf_w, rbf_err,
                           iterations, evaluations, 0.0, method)

    def _restart(self, problem, w, r, iterations, evaluations):
        """Rerun LM for the targets it left above tolerance, from other starts.

        A stall is a local minimum of a non-convex problem, usually with weights pinned
        at zero. First from the uniform blend (the simplex's centre); then, unless that
        met the constraints or came back to the same objective (a target out of reach: its
        closest blend, found a second time), from the best single example (a vertex). The
        best result wins. Many targets run each stage as one vectorised batch.
        """
        stalled = np.flatnonzero(~problem.satisfied(r))
        if stalled.size == 0:
            return w, r, iterations, evaluations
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

    def blend_motion(self, result, fps=None, name="blend"):
        """The whole time-aligned motion of a result, as a MotionClip (for baking)."""
        return self.cluster.blend_motion(result.indices, result.weights, fps, name)


class _SubProblem:
    """A _Problem restricted to some of its targets (for restarts)."""

    def __init__(self, problem, rows):
        self.problem = problem
        self.rows = rows

    def residuals(self, weights, rows=None):
        return self.problem.residuals(weights, self.rows if rows is None else self.rows[rows])

    def satisfied(self, residuals):
        return self.problem.satisfied(residuals)

    def errors(self, residuals):
        return self.problem.errors(residuals)
