"""Gaussian RBF interpolation of blend weights (the inverse-blending start, paper §5).

For examples with features phi_1..phi_k (what the constraints measure, in normalised units)
the weight of example j at a query phi is

    w_j(phi) = sum_i A_ij exp(-|phi - phi_i|^2 / sigma^2),   A = K^-1,  K_il = exp(-|phi_i - phi_l|^2 / sigma^2),

so at an example's own features the weights are exactly that example (w = e_j).

Default sigma (the examples' spacing): the mean, over the examples, of the distance to
their nearest other example. Smaller kernels would interpolate only next to examples;
larger ones make K ill-conditioned; the mean nearest-neighbour spacing sits between.
A tiny ridge (1e-10 relative) keeps K invertible when two examples coincide.
"""

import numpy as np

from ._linalg import factor_small, solve_factored, solve_small
from .errors import SolverError


def default_sigma(features):
    """Mean nearest-neighbour distance among features (..., k, d); 1 when undefined."""
    features = np.asarray(features, dtype=float)
    return _sigma_from_sq_distances(_sq_distances(features, features))


def _sigma_from_sq_distances(d2):
    k = d2.shape[-1]
    if k < 2:
        return np.ones(d2.shape[:-2])
    mask = _DIAGONAL_INF.get(k)
    if mask is None:
        mask = _diagonal_inf(k)
    d2 = d2 + mask  # an example is not its own neighbour
    sigma = np.sqrt(np.min(d2, axis=-1)).mean(axis=-1)
    return np.where(sigma > 1e-12, sigma, 1.0)


_DIAGONAL_INF = {}
_IDENTITY = {}


def _identity(k):
    eye = _IDENTITY.get(k)
    if eye is None:
        eye = _IDENTITY[k] = np.eye(k)
    return eye


def _diagonal_inf(k):
    m = np.where(np.eye(k, dtype=bool), np.inf, 0.0)
    _DIAGONAL_INF[k] = m
    return m


def _sq_distances(a, b):
    diff = a[..., :, None, :] - b[..., None, :, :]
    return np.sum(diff * diff, axis=-1)


def rbf_weights(features, query, sigma=None, ridge=1e-10):
    """Interpolated weights (..., k) of the k examples' features (..., k, d) at query (..., d).

    Batched over leading dimensions; sigma scalar or (...,), default `default_sigma`. The
    weights are raw interpolation weights: they sum to about one but may be negative or
    above one away from the examples (see `project_weights`). Many queries of one set of
    examples: `RbfKernel`.
    """
    features = np.asarray(features, dtype=float)
    query = np.asarray(query, dtype=float)
    _check_features(features)
    _check_query(query)
    kernel, sigma2 = _kernel(features, sigma, ridge)
    at_query = _at_query(features, query, sigma2)
    # K is symmetric: w = A^T k(q) = K^-1 k(q).
    if kernel.ndim == 3 and kernel.shape[0] == 1:
        return solve_small(kernel[0], at_query[0])[None]  # one target: skip numpy's batched wrapper
    return np.linalg.solve(kernel, at_query[..., None])[..., 0]


class RbfKernel:
    """`rbf_weights` of one set of k examples split in two: the kernel, factorised once here,
    and a per-query solve (`weights`), with the same floats as `rbf_weights` gives.

    features (k, d); sigma None = `default_sigma`. Worth it when the same examples are
    queried again and again (a target moving over the cover keeps choosing them).
    """

    __slots__ = ("features", "sigma", "_sigma2", "_factor")

    def __init__(self, features, sigma=None, ridge=1e-10):
        self.features = np.asarray(features, dtype=float)
        _check_features(self.features)
        kernel, self._sigma2 = _kernel(self.features, sigma, ridge)
        self.sigma = float(np.sqrt(self._sigma2[0, 0]))
        self._factor = factor_small(kernel)

    def weights(self, query):
        """Raw weights (k,) at one query (d,) (see `rbf_weights`)."""
        query = np.asarray(query, dtype=float)
        _check_query(query)
        return solve_factored(self._factor, _at_query(self.features, query, self._sigma2))


def _check_features(features):
    if features.ndim < 2 or features.shape[-2] < 1:
        raise SolverError("RBF interpolation needs at least one example")


def _check_query(query):
    if not np.all(np.isfinite(query)):
        raise SolverError("RBF query contains NaN or infinite values")


def _kernel(features, sigma, ridge):
    """The ridged kernel matrix (..., k, k) of features (..., k, d) and sigma^2 (..., 1, 1)."""
    d2 = _sq_distances(features, features)
    if sigma is None:
        sigma = _sigma_from_sq_distances(d2)
    sigma2 = (np.asarray(sigma, dtype=float) ** 2)[..., None, None]
    kernel = np.exp(-d2 / sigma2)
    kernel += ridge * _identity(features.shape[-2])
    return kernel, sigma2


def _at_query(features, query, sigma2):
    """The kernel row (..., k) of query (..., d) against features (..., k, d)."""
    return np.exp(-_sq_distances(query[..., None, :], features)[..., 0, :] / sigma2[..., 0])


def project_weights(weights):
    """Raw weights (..., k) made a valid blend: negatives to zero, then summing to one.

    A row with no positive weight becomes its largest entry alone.
    """
    weights = np.asarray(weights, dtype=float)
    w = np.maximum(weights, 0.0)
    total = w.sum(axis=-1, keepdims=True)
    if np.all(total > 1e-12):
        return w / total
    fallback = np.zeros_like(w)
    np.put_along_axis(fallback, np.argmax(weights, axis=-1)[..., None], 1.0, axis=-1)
    return np.where(total > 1e-12, w / np.where(total > 1e-12, total, 1.0), fallback)
