"""One small dense linear solve, shared by the RBF start and the LM step.

For a single k x k system (k about 8) numpy's batched ``linalg.solve`` wrapper costs more
than the solve itself, so LAPACK's ``dgesv`` is called directly; a singular system falls
back to least squares. A matrix solved against many right-hand sides (the RBF kernel of
one example tuple) is factorised once (``dgetrf``, `factor_small`) and each solve is
``dgetrs`` (`solve_factored`): the two halves of ``dgesv``, so the same floats.
"""

import numpy as np

try:
    from scipy.linalg.lapack import dgesv as _dgesv, dgetrf as _dgetrf, dgetrs as _dgetrs
except ImportError:  # pragma: no cover - scipy is a dependency; keep numpy working alone
    _dgesv = _dgetrf = _dgetrs = None


def solve_small(a, b):
    """x with a @ x = b for one small dense system (least squares when a is singular)."""
    if _dgesv is None:  # pragma: no cover
        try:
            return np.linalg.solve(a, b)
        except np.linalg.LinAlgError:
            return np.linalg.lstsq(a, b, rcond=None)[0]
    _, _, x, info = _dgesv(a, b)
    if info != 0:
        return np.linalg.lstsq(a, b, rcond=None)[0]
    return x


def factor_small(a):
    """The LU factorisation of one small dense matrix, for `solve_factored` (solves with it
    give the same floats as `solve_small(a, b)`: that is this factorisation and that solve)."""
    a = np.asarray(a, dtype=float)
    if _dgetrf is None:  # pragma: no cover
        return a, None, 1
    lu, piv, info = _dgetrf(a)
    return (a, None, info) if info != 0 else (lu, piv, 0)


def solve_factored(factor, b):
    """x with a @ x = b, a given as `factor_small(a)` (least squares when a is singular)."""
    lu, piv, info = factor
    if info != 0:
        return solve_small(lu, b)  # lu is `a` itself here
    return _dgetrs(lu, piv, b)[0]
