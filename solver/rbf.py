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

from ._linalg import solve_small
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
    above one away from the examples (see `project_weights`).
    """
    features = np.asarray(features, dtype=float)
    query = np.asarray(query, dtype=float)
    if features.ndim < 2 or features.shape[-2] < 1:
        raise SolverError("RBF interpolation needs at least one example")
    if not np.all(np.isfinite(query)):
        raise SolverError("RBF query contains NaN or infinite values")
    d2 = _sq_distances(features, features)
    if sigma is None:
        sigma = _sigma_from_sq_distances(d2)
    sigma2 = (np.asarray(sigma, dtype=float) ** 2)[..., None, None]
    k = features.shape[-2]
    kernel = np.exp(-d2 / sigma2)
    kernel += ridge * _identity(k)
    at_query = np.exp(-_sq_distances(query[..., None, :], features)[..., 0, :] / sigma2[..., 0])
    # K is symmetric: w = A^T k(q) = K^-1 k(q).
    if kernel.ndim == 3 and kernel.shape[0] == 1:
        return solve_small(kernel[0], at_query[0])[None]  # one target: skip numpy's batched wrapper
    return np.linalg.solve(kernel, at_query[..., None])[..., 0]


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
