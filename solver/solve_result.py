"""What a solve returns: `SolveResult` (one target) and `BatchResult` (many), with the RBF
start worked out on demand (`RbfStart`) and what a later warm solve continues from
(`Continuation`, see `InverseBlender.solve`)."""

from dataclasses import dataclass, field

import numpy as np

from .cover import CoverHint

@dataclass
class SolveResult:
    """One solved target.

    weights (k,) sum to one over `indices` (k,), the chosen cluster examples (nearest first);
    errors (n_constraints,) unweighted |r_i| per constraint (m or chordal rad); objective
    eq. 3; reached: every error within the tolerance (False = the cluster cannot reach the
    target: this is the closest blend found, never worse than `rbf_weights`);
    iterations, evaluations (blended poses, a finite-difference Jacobian counting its k + 1),
    time_s, method; warm_started: the optimizer ran from the warm start (given, and better
    than the RBF start, or continued: see `InverseBlender.solve`). rbf_weights, rbf_errors:
    the RBF start and its errors (worked out when first read after a continued solve; a
    result from `solve` therefore keeps its blender alive, as its continuation does).

    Hints, worked out when first read (so solving never pays for them); all zero / False /
    "" when reached: cover_distances (n_constraints,) how far the target lies outside the
    examples' cover per constraint, in its units (see `cover`; `cover_distance` the
    largest); outside_cover: beyond the examples' spacing, i.e. the cluster does not cover
    the target (record an example there), as opposed to a target inside the cover that the
    solve missed; y_up_suspected: read as a Y-up point the target would be covered (wrong
    space); hint: all that as one sentence for the user.
    """

    weights: np.ndarray
    indices: np.ndarray
    errors: np.ndarray
    objective: float
    reached: bool
    iterations: int
    evaluations: int
    time_s: float
    method: str
    warm_started: bool = False
    cover_hint: CoverHint = field(default=None, repr=False, compare=False)
    rbf_start: "RbfStart" = field(default=None, repr=False, compare=False)
    continuation: "Continuation" = field(default=None, repr=False, compare=False)

    @property
    def rbf_weights(self):
        """(k,) the RBF start's weights over `indices`."""
        return self.rbf_start.weights

    @property
    def rbf_errors(self):
        """(n_constraints,) the RBF start's errors."""
        return self.rbf_start.errors

    def _hint(self, i):
        if self.cover_hint is None:
            return (False, np.zeros(len(self.errors)), False, "")[i]
        return self.cover_hint.value[i]

    @property
    def outside_cover(self):
        """True: the examples do not cover the target (not reached, beyond their spacing)."""
        return bool(self._hint(0))

    @property
    def cover_distances(self):
        """(n_constraints,) distance to the examples' cover per constraint (0 when reached)."""
        return self._hint(1)

    @property
    def cover_distance(self):
        """The largest of `cover_distances` (0 when reached)."""
        return float(np.max(self.cover_distances))

    @property
    def y_up_suspected(self):
        """True: read as a Y-up point, the target would be inside the cover."""
        return bool(self._hint(2))

    @property
    def hint(self):
        """One sentence for the user when not reached ("" when reached)."""
        return self._hint(3)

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
    warm_started: np.ndarray  # (T,) bool
    cover_hints: tuple = field(default=(), repr=False, compare=False)  # (T,) CoverHint

    @classmethod
    def of(cls, results, method):
        """The batch of SolveResults (time_s their sum)."""
        stack = lambda name: np.array([getattr(r, name) for r in results])  # noqa: E731
        return cls(stack("weights"), stack("indices"), stack("errors"), stack("objective"), stack("reached"),
                   stack("rbf_weights"), stack("rbf_errors"), stack("iterations"), stack("evaluations"),
                   float(sum(r.time_s for r in results)), method, stack("warm_started"),
                   tuple(r.cover_hint for r in results))

    def _hints(self, i):
        return [h.value[i] for h in self.cover_hints]

    @property
    def outside_cover(self):
        """(T,) bool, see SolveResult (worked out when first read, as there)."""
        return np.array(self._hints(0), dtype=bool)

    @property
    def cover_distances(self):
        """(T, n_constraints)."""
        return np.array(self._hints(1)).reshape(len(self), -1)

    @property
    def cover_distance(self):
        """(T,) the largest cover distance per target (0 when reached)."""
        return np.max(self.cover_distances, axis=-1)

    @property
    def y_up_suspected(self):
        """(T,) bool."""
        return np.array(self._hints(2), dtype=bool)

    @property
    def hints(self):
        """(T,) str."""
        return tuple(self._hints(3))

    def __len__(self):
        return len(self.weights)

    def result(self, i):
        return SolveResult(self.weights[i], self.indices[i], self.errors[i], float(self.objective[i]),
                           bool(self.reached[i]), int(self.iterations[i]), int(self.evaluations[i]),
                           self.time_s / len(self), self.method, bool(self.warm_started[i]), self.cover_hints[i],
                           RbfStart.known(self.rbf_weights[i], self.rbf_errors[i]))


class RbfStart:
    """The RBF start of one solved target: its weights (k,), residuals (m,) and errors
    (n_constraints,), given or worked out when first read."""

    __slots__ = ("_blender", "_problem", "_indices", "_features", "_weights", "_residuals", "_errors")

    def __init__(self, blender, problem, indices, features, weights=None, residuals=None):
        self._blender, self._problem = blender, problem
        self._indices, self._features = indices, features
        self._weights, self._residuals, self._errors = weights, residuals, None

    @classmethod
    def known(cls, weights, errors):
        out = cls(None, None, None, None, weights)
        out._errors = errors
        return out

    @property
    def weights(self):
        if self._weights is None:
            self._weights = self._blender._rbf_start(self._indices, self._features)[0]
        return self._weights

    @property
    def residuals(self):
        if self._residuals is None:
            self._residuals = self._problem.residuals(self.weights[None, None])[0, 0]
        return self._residuals

    @property
    def errors(self):
        if self._errors is None:
            self._errors = self._problem.errors(self.residuals)
        return self._errors


@dataclass(frozen=True)
class Continuation:
    """What a warm solve continues from (see `InverseBlender.solve`): the blender that
    solved, the chosen examples (k,), the final weights (k,), the world vectors
    {effector: (1, k + 1, n_e, 3)} of their LM rows (`jacobian_rows(weights, step)`), the
    target (D,); and when this solve itself continued one, how far the target had moved
    (D,) and the second-order term LM's first step met on the way (m,), to predict the next
    step's (a target gliding on keeps bending the same way)."""

    blender: object
    indices: np.ndarray
    weights: np.ndarray
    world: dict
    step: float
    target: np.ndarray
    target_step: np.ndarray = None
    curvature: np.ndarray = None

    def predicted_curvature(self, target):
        """The first step's second-order term for a move to `target` (D,): the last one,
        scaled with the square of the move, when the target goes on the same way (within
        about 25 degrees); else None."""
        if self.curvature is None:
            return None
        move = target - self.target
        along, last, now = float(move @ self.target_step), float(self.target_step @ self.target_step), \
            float(move @ move)
        if last <= 0.0 or along <= 0.9 * np.sqrt(now * last):
            return None
        return self.curvature * (now / last)
