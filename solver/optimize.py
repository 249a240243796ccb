"""Optimizers of blend weights for inverse blending, behind one interface.

Every optimizer minimises the same objective, eq. 3 of the paper written as a sum of
squares: e(w) = |r(w)|^2 with r the stacked weighted constraint residuals of the blend of
the k chosen examples with normalised weights w / sum(w). They all take a `problem`:

    problem.residuals(weights, rows=None) -> (T', B, m)
        weighted residuals of B weight vectors (T', B, k) (rows already normalised) for
        the targets `rows` (all T targets when None);
    problem.satisfied(residuals) -> (...) bool
        every constraint within the tolerance (the optimizers stop there);
    problem.evaluate(weights) -> (residuals, state)
        (one-target LM) the residuals of B weight vectors (1, B, k) and the problem's own
        state of them (the blended world vectors), handed back with the final weights;

and start weights (T, k) on the simplex (w >= 0, sum w = 1). They return an
`OptimizeOutcome` with the final weights, residuals, iterations and objective evaluations
(each counts one blended pose); the per-target searches stop early when stalled (see
SEARCH_STALL). The blend is invariant to the scale of w, so searching the
simplex is the same problem as the paper's w in [0, 1]^k, minus a flat direction.

`levenberg_marquardt` is the default: vectorised over targets, one batched evaluation of
the k+1 poses of a forward-difference Jacobian per iteration, the simplex handled by an
active set (weights at zero stay fixed until their multiplier says releasing them helps;
weights the linearised step would drive negative are pinned at zero and the step solved
again, at no extra evaluation), monotone step acceptance. (Clipping the step instead
stalls centimetres short: the clipped step is not a descent step for the constrained
problem.) Restarts from other starts live in `inverse_blend`. The others are
per target: `nelder_mead` (scipy, the paper's choice), `hill_climbing` (steepest ascent),
`gradient_descent` (projected, Armijo backtracking) and `coordinate_search` (SmartBody's:
+-0.01 steps per weight, renormalised to sum one, at most 80 sweeps).
"""

import bisect
from dataclasses import dataclass

import numpy as np

from ._linalg import solve_small
from .errors import SolverError

FD_STEP = 1e-6
# LM stops at a stationary point (the linear model predicts less than this share of the
# objective still to gain) or when an accepted step gains less than STALL of it: both mean
# an unreachable target's closest blend, known to within a few parts per million.
STATIONARY = 1e-6
STALL = 1e-4
ZERO_WEIGHT = 1e-12  # a weight below this (of a blend summing to one) is zero
# The per-target searches (Nelder-Mead, gradient descent) stop when stalled: when their best
# objective has fallen by less than SEARCH_STALL of itself over the latest half of the run,
# but at least SEARCH_WINDOW and at most SEARCH_WINDOW_MAX times (k + 1) evaluations --
# relative to the error at hand, so an unreachable target's closest blend costs a small
# multiple of what LM spends on it, not the whole budget chasing digits nobody uses. Half
# the run rather than a fixed window: Nelder-Mead crosses plateaus of a few hundred
# evaluations on its way to a reachable target.
SEARCH_STALL = 1e-2
SEARCH_WINDOW = 10
SEARCH_WINDOW_MAX = 40


@dataclass
class OptimizeOutcome:
    """Per target: weights (T, k), residuals (T, m), iterations (T,), evaluations (T,)."""

    weights: np.ndarray
    residuals: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    start_residuals: np.ndarray = None  # residuals at the start weights, when computed anyway

    @property
    def objective(self):
        return np.sum(self.residuals ** 2, axis=-1)


def _jacobian_batch(w, step):
    """The k+1 weight rows (T, k+1, k): w, then each weight raised by `step`, normalised."""
    k = w.shape[-1]
    rows = np.empty(w.shape[:-1] + (k + 1, k))
    rows[..., 0, :] = w
    rows[..., 1:, :] = (w[..., None, :] + step * np.eye(k)) / (1.0 + step)
    return rows


def _evaluate_with_jacobian(problem, w, rows, step):
    r_all = problem.residuals(_jacobian_batch(w, step), rows)
    r0 = r_all[:, 0]
    jac = np.swapaxes(r_all[:, 1:] - r0[:, None, :], -1, -2) / step  # (T, m, k)
    return r0, jac


def levenberg_marquardt(problem, start, max_iterations=40, step=FD_STEP, damping=1e-3):
    """Bound-constrained Levenberg-Marquardt on the simplex, vectorised over targets.

    Per iteration and target: one batched evaluation of the trial weights and their k
    forward-difference perturbations (the next Jacobian comes with the trial); the damped
    Gauss-Newton step solves the linearised problem on the simplex by a small active set
    (weights the step would drive negative are pinned at zero, no extra evaluations);
    a step is kept only if it lowers the objective (else more damping). A target stops
    when its constraints are met, at a stationary point (nothing left to gain: the closest
    blend of an unreachable target), or when the damping runs away.
    """
    w = np.array(start, dtype=float)
    n_targets, k = w.shape
    if n_targets == 1:
        return levenberg_marquardt_one(problem, w[0], max_iterations, step, damping)
    r, jac = _evaluate_with_jacobian(problem, w, None, step)
    start_r = r.copy()
    f = np.sum(r * r, axis=-1)
    lam = np.full(n_targets, float(damping))
    iterations = np.zeros(n_targets, dtype=np.int64)
    evaluations = np.full(n_targets, k + 1, dtype=np.int64)
    running = ~problem.satisfied(r)
    eye = np.eye(k)
    for _ in range(max_iterations):
        rows = np.flatnonzero(running)
        if rows.size == 0:
            break
        sub = None if rows.size == n_targets else rows
        wa, ra, ja, fa, la = w[rows], r[rows], jac[rows], f[rows], lam[rows]
        n = rows.size
        iterations[rows] += 1
        grad = np.einsum("tmk,tm->tk", ja, ra)
        hess = np.matmul(np.swapaxes(ja, -1, -2), ja)
        free = wa > 0.0
        nu = np.sum(np.where(free, grad, 0.0), axis=-1) / np.count_nonzero(free, axis=-1)
        scale = 1e-12 * (1.0 + np.max(np.abs(grad), axis=-1))
        free |= (grad - nu[:, None]) < -scale[:, None]
        diag = np.diagonal(hess, axis1=-2, axis2=-1)
        floor = 1e-9 * np.mean(diag, axis=-1) + 1e-30
        damped = hess + (la[:, None] * (diag + floor[:, None]))[:, :, None] * eye
        kkt = np.zeros((n, k + 1, k + 1))
        kkt[:, k, :k] = 1.0
        rhs = np.zeros((n, k + 1))
        first = None
        pinned = np.zeros(n, dtype=bool)
        for _pass in range(k):
            fm = free.astype(float)
            kkt[:, :k, :k] = damped * fm[:, :, None] + (1.0 - fm)[:, :, None] * eye
            kkt[:, :k, k] = fm
            rhs[:, :k] = np.where(free, -grad, -wa)
            d = np.linalg.solve(kkt, rhs[..., None])[:, :k, 0]
            if first is None:
                first = d
            negative = free & (wa + d < 0.0)
            if not negative.any():
                break
            pinned |= negative.any(axis=-1)
            free &= ~negative
        predicted = -2.0 * np.sum(grad * d, axis=-1) - np.einsum("tk,tkl,tl->t", d, hess, d)
        fallback = pinned & (predicted <= STATIONARY * fa + 1e-300)
        if fallback.any():
            # As in the one-target path: the first step, cut where a weight reaches zero.
            d = np.where(fallback[:, None], _cut_at_zero(wa, first), d)
            predicted = -2.0 * np.sum(grad * d, axis=-1) - np.einsum("tk,tkl,tl->t", d, hess, d)
        stationary = predicted <= STATIONARY * fa + 1e-300
        trial = _snap(wa + d)
        trial /= trial.sum(axis=-1, keepdims=True)
        if np.all(stationary):
            running[rows] = False
            break
        rt, jt = _evaluate_with_jacobian(problem, trial, sub, step)
        ft = np.sum(rt * rt, axis=-1)
        accept = (ft < fa) & ~stationary
        evaluations[rows] += np.where(stationary, 0, k + 1)
        w[rows] = np.where(accept[:, None], trial, wa)
        r[rows] = np.where(accept[:, None], rt, ra)
        jac[rows] = np.where(accept[:, None, None], jt, ja)
        f[rows] = np.where(accept, ft, fa)
        new_lam = np.where(accept, np.maximum(la * 0.2, 1e-12), la * 10.0)
        lam[rows] = new_lam
        stalling = accept & (fa - ft < STALL * fa)
        done = stationary | stalling | (accept & problem.satisfied(r[rows])) | (new_lam > 1e8)
        running[rows[done]] = False
    out = OptimizeOutcome(w, r, iterations, evaluations)
    out.start_residuals = start_r
    return out


def _snap(w):
    """Trial weights (..., k) clipped at zero, dust below ZERO_WEIGHT counted as zero.

    A pinned weight's step is d = -w, so w + d is zero only up to rounding; left as 1e-17
    it would count as free in the next active set, and whether it does would depend on
    the rounding of the path (one target or a batch) rather than on the problem.
    """
    return np.where(w > ZERO_WEIGHT, w, 0.0)


def _cut_at_zero(w, d):
    """The step d (..., k) scaled down so that no weight of w goes below zero."""
    shrinking = (d < 0.0) & (w > 0.0)
    ratio = np.where(shrinking, w / np.where(shrinking, -d, 1.0), np.inf)
    alpha = np.minimum(1.0, np.min(ratio, axis=-1, keepdims=True))
    return np.where((w <= 0.0) & (d < 0.0), 0.0, alpha * d)


_PERTURBATIONS = {}


def _perturbation(k, step):
    """(k+1, k) offsets, (k+1, 1) scales (rows (w + offset) * scale: w, then each w + step e_j
    normalised) and the (k, k) identity, cached per k."""
    key = (k, step)
    p = _PERTURBATIONS.get(key)
    if p is None:
        offsets = np.vstack((np.zeros(k), step * np.eye(k)))
        scales = np.full((k + 1, 1), 1.0 / (1.0 + step))
        scales[0] = 1.0
        p = _PERTURBATIONS[key] = (offsets, scales, np.eye(k))
    return p


def jacobian_rows(w, step=FD_STEP):
    """The k+1 weight rows (k+1, k) one LM evaluation of weights w (k,) blends: w, then each
    weight raised by `step`, normalised (what `levenberg_marquardt_one` evaluates)."""
    offsets, scales, _ = _perturbation(w.shape[0], step)
    return (w + offsets) * scales


def levenberg_marquardt_one(problem, w, max_iterations=40, step=FD_STEP, damping=1e-3, start_rows=None,
                            start_state=None, start_evaluations=None, first_curvature=None, measure_curvature=False):
    """The same algorithm as `levenberg_marquardt` for one target, without the target axis.

    A solve is a handful of iterations on 8 weights, so the per-call overhead of numpy is
    what costs; this path keeps the operation count per iteration low (all weights free and
    the step keeping them positive, the common case, is one small solve). Evaluations go
    through `problem.evaluate(rows) -> (residuals, state)`, and the outcome's `state` is the
    problem's state of the final weights' rows (what a later solve continues from).
    start_rows: the residuals (k+1, m) of `jacobian_rows(w, step)` when the caller has them
    (evaluated with other rows in one batch, or from a previous solve's state), with their
    `start_state`; they are not evaluated again. start_evaluations: what they cost (default
    k + 1, one evaluation of the rows).

    first_curvature: a prediction (m,) of what the linear model misses on the first step
    (its second-order term, r(w + d) - r(w) - J d), which that step then solves for as
    well; a prediction that does not pay (the step is not kept) is dropped and the plain
    step taken. The outcome's `first_curvature` is that term measured on the first kept
    step when `measure_curvature` (else, or when no step was taken, None), for predicting
    the next solve's.
    """
    k = w.shape[0]
    offsets, scales, eye = _perturbation(k, step)
    kkt = np.zeros((k + 1, k + 1))
    kkt[k, :k] = 1.0
    kkt[:k, k] = 1.0
    rhs = np.zeros(k + 1)
    inner = kkt[:k, :k]
    diagonal = kkt.reshape(-1)[:k * (k + 2):k + 2]  # a view of the KKT block's diagonal
    damping_floor = 1e-9 / k

    def evaluate(weights):
        residuals, state = problem.evaluate(((weights + offsets) * scales)[None])  # `jacobian_rows`
        r_all = residuals[0]
        r0 = r_all[0]
        return r0, (r_all[1:] - r0) / step, state  # residual (m,), Jacobian transposed (k, m)

    if start_rows is None:
        r, jt, state = evaluate(w)
        evaluations = k + 1
    else:
        r, jt, state = start_rows[0], (start_rows[1:] - start_rows[0]) / step, start_state
        evaluations = k + 1 if start_evaluations is None else start_evaluations
    start_r = r[None].copy()
    f = float(r @ r)
    lam = damping
    iterations = 0
    predicted_curvature, measured_curvature = first_curvature, None
    if not problem.satisfied(r):
        while iterations < max_iterations:
            iterations += 1
            model_r = r if predicted_curvature is None else r + predicted_curvature
            grad = jt @ model_r
            hess = jt @ jt.T
            free = w > 0.0
            if not free.all():
                nu = np.dot(grad, free) / np.count_nonzero(free)
                free |= (grad - nu) < -1e-12 * (1.0 + np.abs(grad).max())
            d, first = _simplex_step(hess, grad, w, free, lam, damping_floor, kkt, rhs, inner, diagonal, eye)
            f_model = f if predicted_curvature is None else float(model_r @ model_r)
            predicted = -2.0 * float(grad @ d) - float(d @ hess @ d)
            if predicted <= STATIONARY * f_model + 1e-300 and d is not first:
                # Pinning made the model step useless: fall back to the first step, cut where
                # its first weight reaches zero (a descent step of the model, always).
                d = _cut_at_zero(w, first)
                predicted = -2.0 * float(grad @ d) - float(d @ hess @ d)
            if predicted <= STATIONARY * f_model + 1e-300:
                if predicted_curvature is not None:
                    predicted_curvature = None  # the prediction cancelled the step: go plain
                    iterations -= 1
                    continue
                break  # stationary: the closest blend of an unreachable target
            trial = _snap(w + d)
            trial /= trial.sum()
            rt, jtt, state_t = evaluate(trial)
            evaluations += k + 1
            ft = float(rt @ rt)
            if ft < f:
                if measured_curvature is None and measure_curvature:
                    measured_curvature = rt - r - (trial - w) @ jt
                stalling = f - ft < STALL * f
                w, r, jt, f, state = trial, rt, jtt, ft, state_t
                lam = max(lam * 0.2, 1e-12)
                predicted_curvature = None
                if stalling or problem.satisfied(r):
                    break
            elif predicted_curvature is not None:
                predicted_curvature = None  # the predicted step did not pay: the plain one
            else:
                lam *= 10.0
                if lam > 1e8:
                    break
    out = OptimizeOutcome(w[None], r[None], np.array([iterations]), np.array([evaluations]))
    out.start_residuals = start_r
    out.state = state
    out.first_curvature = measured_curvature
    return out


def _simplex_step(hess, grad, w, free, lam, damping_floor, kkt, rhs, inner, diagonal, eye):
    """The damped Gauss-Newton step d (k,) on the simplex (sum d = 0), and the first step
    tried. The linearised subproblem is solved by a small active set that costs no
    evaluations: a weight the step would drive below zero is pinned at zero (d_j = -w_j,
    its row of the system replaced by the identity's) and the KKT system solved again.
    kkt (k+1, k+1) and rhs (k+1,) are scratch arrays whose last row and column hold the
    sum constraint on entry and on return; inner and diagonal are views of kkt."""
    k = w.shape[0]
    hess_diagonal = hess.diagonal()
    damping = lam * (hess_diagonal + damping_floor * hess_diagonal.sum() + 1e-30)
    first = None
    for _pass in range(k):
        inner[:] = hess
        diagonal += damping  # = hess + (...) * eye
        if free.all():
            rhs[:k] = -grad
        else:
            pinned = ~free
            inner[pinned] = eye[pinned]
            kkt[:k, k] = free
            rhs[:k] = np.where(free, -grad, -w)
        d = solve_small(kkt, rhs)[:k]
        if first is None:
            first = d
        negative = free & (w + d < 0.0)
        if not negative.any():
            break
        free = free & ~negative
    kkt[:k, k] = 1.0
    return d, first


# -- per-target optimizers --------------------------------------------------------------


class _Satisfied(Exception):
    """Raised inside an objective to stop a scipy optimizer the moment the tolerance is met."""


class _Stalled(Exception):
    """Raised inside an objective when the search has stopped making relative progress."""


class _Scalar:
    """The scalar objective of one target, counting evaluations and keeping the best point.

    stall_window: None, or (fewest, most) evaluations: a search whose best objective has not
    fallen by `stall` of itself over the latest half of its evaluations, clipped to that
    range, raises _Stalled.
    """

    def __init__(self, problem, row, stall_window=None, stall=SEARCH_STALL):
        self.problem = problem
        self.rows = np.array([row])
        self.evaluations = 0
        self.best_w = None
        self.best_r = None
        self.best_f = np.inf
        self.stall_window = stall_window
        self.stall = stall
        self.history_at = []       # evaluation counts at which the best objective fell ...
        self.history_f = []        # ... and the best objective from then on

    def batch(self, weights):
        """Residuals (B, m) and objectives (B,) of weight rows (B, k) (normalised here)."""
        weights = np.maximum(np.asarray(weights, dtype=float), 0.0)
        total = weights.sum(axis=-1, keepdims=True)
        weights = np.where(total > 1e-12, weights / np.where(total > 1e-12, total, 1.0), 1.0 / weights.shape[-1])
        r = self.problem.residuals(weights[None], self.rows)[0]
        f = np.sum(r * r, axis=-1)
        self.evaluations += len(weights)
        i = int(np.argmin(f))
        if f[i] < self.best_f:
            self.best_f, self.best_w, self.best_r = float(f[i]), weights[i].copy(), r[i].copy()
            if self.stall_window is not None:
                self.history_at.append(self.evaluations)
                self.history_f.append(self.best_f)
        if self.stall_window is not None and self._stalled():
            raise _Stalled
        return r, f, weights

    def _stalled(self):
        fewest, most = self.stall_window
        since = self.evaluations - min(max(fewest, self.evaluations // 2), most)
        if since <= 0:
            return False
        # The best objective as it stood `since` evaluations in.
        then = self.history_f[max(bisect.bisect_right(self.history_at, since) - 1, 0)]
        return self.best_f > then * (1.0 - self.stall)

    def __call__(self, w):
        _, f, _ = self.batch(np.asarray(w)[None])
        if self.problem.satisfied(self.best_r):
            raise _Satisfied
        return float(f[0])


def _per_target(problem, start, run, stall_window=None):
    start = np.asarray(start, dtype=float)
    n, k = start.shape
    weights = np.empty((n, k))
    residuals = None
    iterations = np.zeros(n, dtype=np.int64)
    evaluations = np.zeros(n, dtype=np.int64)
    for t in range(n):
        obj = _Scalar(problem, t, None if stall_window is None else
                      (stall_window * (k + 1), max(stall_window, SEARCH_WINDOW_MAX) * (k + 1)))
        obj.batch(start[t][None])
        it = 0
        if not problem.satisfied(obj.best_r):
            try:
                it = run(obj, start[t].copy())
            except (_Satisfied, _Stalled):
                it = getattr(obj, "iterations", 0)
        weights[t] = obj.best_w
        if residuals is None:
            residuals = np.empty((n, obj.best_r.shape[-1]))
        residuals[t] = obj.best_r
        iterations[t] = it
        evaluations[t] = obj.evaluations
    return OptimizeOutcome(weights, residuals, iterations, evaluations)


def nelder_mead(problem, start, max_evaluations=None, stall_window=SEARCH_WINDOW):
    """scipy's Nelder-Mead on w in [0, 1]^k (the paper's formulation), from `start`.

    Stops at the tolerance, when stalled (see SEARCH_STALL; stall_window None: never), or
    after max_evaluations (default 400 k). scipy's own absolute tests are off: on this
    objective they do not fire before the budget.
    """
    try:
        from scipy.optimize import minimize
    except ImportError:
        raise SolverError(
            "the Nelder-Mead optimizer needs scipy, which is not installed here (Blender does "
            "not bundle it); use the default optimizer 'lm'") from None

    def run(obj, w0):
        k = len(w0)
        limit = max_evaluations or 400 * k

        def counting(w):
            obj.iterations = getattr(obj, "iterations", 0)
            return obj(w)

        def callback(*_):
            obj.iterations = getattr(obj, "iterations", 0) + 1

        res = minimize(counting, w0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * k, callback=callback,
                       options={"maxfev": limit, "xatol": 1e-12, "fatol": 0.0, "adaptive": k > 4})
        return int(res.nit)

    return _per_target(problem, start, run, stall_window)


def hill_climbing(problem, start, initial_step=0.1, min_step=1e-7, max_iterations=400):
    """Steepest-ascent hill climbing: try +-step on each weight, take the best, else halve."""

    def run(obj, w):
        k = len(w)
        f = obj.best_f
        s = initial_step
        moves = np.concatenate((np.eye(k), -np.eye(k)))
        it = 0
        while it < max_iterations and s >= min_step:
            it += 1
            obj.iterations = it
            r, fs, cand = obj.batch(np.maximum(w + s * moves, 0.0))
            i = int(np.argmin(fs))
            if fs[i] < f:
                w, f = cand[i], fs[i]
                if obj.problem.satisfied(r[i]):
                    break
            else:
                s *= 0.5
        return it

    return _per_target(problem, start, run)


def _project_simplex(v):
    """Euclidean projection of rows v (..., k) onto the simplex."""
    u = -np.sort(-v, axis=-1)
    css = np.cumsum(u, axis=-1) - 1.0
    ind = np.arange(1, v.shape[-1] + 1)
    cond = u - css / ind > 0
    rho = np.count_nonzero(cond, axis=-1)
    theta = np.take_along_axis(css, (rho - 1)[..., None], axis=-1) / rho[..., None]
    return np.maximum(v - theta, 0.0)


def gradient_descent(problem, start, max_iterations=400, step=FD_STEP, stall_window=SEARCH_WINDOW):
    """Projected gradient descent on the simplex, forward-difference gradient, Armijo steps.

    Stops at the tolerance, when stalled (see SEARCH_STALL), or after max_iterations.
    """

    def run(obj, w):
        k = len(w)
        f = obj.best_f
        rate = 1.0
        it = 0
        while it < max_iterations:
            it += 1
            obj.iterations = it
            _, fs, _ = obj.batch(_jacobian_batch(w, step))
            grad = (fs[1:] - fs[0]) / step
            grad -= grad.mean()
            gnorm2 = float(grad @ grad)
            if gnorm2 < 1e-30:
                break
            improved = False
            for _ in range(30):
                trial = _project_simplex(w - rate * grad)
                r, ft, _ = obj.batch(trial[None])
                if ft[0] <= f - 1e-4 * float(grad @ (w - trial)):
                    w, f = trial, ft[0]
                    improved = True
                    rate = min(rate * 2.0, 1e8)  # grow back after short steps, never overflow
                    break
                rate *= 0.5
            if not improved or obj.problem.satisfied(r[0]):
                break
        return it

    return _per_target(problem, start, run, stall_window)


def coordinate_search(problem, start, delta=0.01, max_sweeps=80):
    """SmartBody's search: per weight try +-delta, keep sum one and [0, 1], <= 80 sweeps."""

    def run(obj, w):
        k = len(w)
        f = obj.best_f
        sweep = 0
        for sweep in range(1, max_sweeps + 1):
            obj.iterations = sweep
            improved = False
            for j in range(k):
                for sign in (1.0, -1.0):
                    new_j = min(max(w[j] + sign * delta, 0.0), 1.0)
                    if new_j == w[j]:
                        continue
                    trial = w.copy()
                    rest = 1.0 - w[j]
                    # The others share what is left so the weights keep summing to one.
                    if rest > 1e-12:
                        trial *= (1.0 - new_j) / rest
                    else:
                        trial[:] = (1.0 - new_j) / (k - 1)
                    trial[j] = new_j
                    r, ft, _ = obj.batch(trial[None])
                    if ft[0] < f:
                        w, f = trial, ft[0]
                        improved = True
                        if obj.problem.satisfied(r[0]):
                            return sweep
                        break
            if not improved:
                break
        return sweep

    return _per_target(problem, start, run)


OPTIMIZERS = {
    "lm": levenberg_marquardt,
    "nelder_mead": nelder_mead,
    "hill_climbing": hill_climbing,
    "gradient_descent": gradient_descent,
    "coordinate_search": coordinate_search,
}


def get_optimizer(method):
    try:
        return OPTIMIZERS[method]
    except KeyError:
        raise SolverError(
            f"unknown optimizer '{method}'; choose one of {', '.join(OPTIMIZERS)}") from None
