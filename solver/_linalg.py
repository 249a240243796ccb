"""One small dense linear solve, shared by the RBF start and the LM step.

For a single k x k system (k about 8) numpy's batched ``linalg.solve`` wrapper costs more
than the solve itself, so LAPACK's ``dgesv`` is called directly; a singular system falls
back to least squares.
"""

import numpy as np

try:
    from scipy.linalg.lapack import dgesv as _dgesv
except ImportError:  # pragma: no cover - scipy is a dependency; keep numpy working alone
    _dgesv = None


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
