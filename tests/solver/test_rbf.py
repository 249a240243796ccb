"""Gaussian RBF weights: the paper's kernel exp(-|e|^2 / sigma^2), checked against weights
computed by hand; they reproduce the examples at their own parameters."""

import math

import numpy as np
import pytest

import solver
from solver.rbf import RbfKernel, default_sigma, project_weights, rbf_weights


def test_rbf_weights_of_two_examples_match_the_hand_solved_gaussian_system():
    # K = [[1, a], [a, 1]] with a = exp(-1^2 / sigma^2), k(q) = (b0, b1) with b_j =
    # exp(-|q - e_j|^2 / sigma^2); w = K^-1 k solved by hand.
    sigma, q = 0.9, 0.3
    a = math.exp(-1.0 / sigma ** 2)
    b0, b1 = math.exp(-(q ** 2) / sigma ** 2), math.exp(-((1.0 - q) ** 2) / sigma ** 2)
    expected = np.array([b0 - a * b1, b1 - a * b0]) / (1.0 - a * a)
    w = rbf_weights(np.array([[0.0], [1.0]]), np.array([q]), sigma)
    assert np.allclose(w, expected, rtol=0.0, atol=1e-9)


def test_rbf_weights_of_three_examples_match_precomputed_gaussian_weights():
    # exp(-|e|^2 / 1.2^2) over the examples (0, 0), (1, 0), (0, 2) at query (0.4, 0.5),
    # solved by Cramer's rule. Other kernels give other weights: exp(-|e| / sigma)
    # (Laplacian) 0.4218, 0.3157, 0.1456; exp(-|e|^2 / (2 sigma^2)) 0.5327, 0.3920, 0.2312.
    features = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    w = rbf_weights(features, np.array([0.4, 0.5]), 1.2)
    assert np.allclose(w, [0.557800102435, 0.371751498356, 0.141344313921], rtol=0.0, atol=1e-9)


def test_rbf_reproduces_each_example_at_its_own_features():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(8, 3))
    for j in range(8):
        w = rbf_weights(features, features[j])
        assert np.allclose(w, np.eye(8)[j], atol=1e-6)


def test_rbf_batches_over_targets_and_matches_single_queries():
    rng = np.random.default_rng(1)
    features = rng.normal(size=(5, 8, 2))
    queries = rng.normal(size=(5, 2))
    batch = rbf_weights(features, queries)
    for t in range(5):
        assert np.allclose(batch[t], rbf_weights(features[t], queries[t]))


def test_default_sigma_is_the_mean_nearest_neighbour_spacing():
    features = np.array([[0.0], [1.0], [3.0]])
    # nearest distances: 1, 1, 2 -> mean 4/3
    assert np.isclose(default_sigma(features), 4.0 / 3.0)
    assert default_sigma(np.zeros((1, 3))) == 1.0


def test_rbf_weights_are_smooth_and_symmetric():
    features = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    w = rbf_weights(features, np.array([0.5, 0.5]))
    assert np.allclose(w, w[0], atol=1e-9)  # symmetric point, symmetric weights
    assert 0.5 < w.sum() < 1.5  # Gaussian RBF weights sum to about one between examples
    a = rbf_weights(features, np.array([0.3, 0.2]))
    b = rbf_weights(features, np.array([0.3 + 1e-6, 0.2]))
    assert np.max(np.abs(a - b)) < 1e-4


def test_projected_weights_are_a_valid_blend():
    raw = np.array([[0.7, -0.2, 0.5], [-1.0, -2.0, -0.5]])
    w = project_weights(raw)
    assert np.allclose(w.sum(axis=-1), 1.0) and np.all(w >= 0.0)
    assert np.allclose(w[0], [0.7 / 1.2, 0.0, 0.5 / 1.2])
    assert np.allclose(w[1], [0.0, 0.0, 1.0])


def test_rbf_rejects_nan_queries():
    with pytest.raises(solver.SolverError, match="NaN"):
        rbf_weights(np.zeros((3, 2)) + np.arange(3)[:, None], np.array([np.nan, 0.0]))


def test_a_factorised_kernel_gives_the_floats_of_rbf_weights():
    # The per-tuple kernel factorisation + per-query solve is how a solve computes its RBF
    # start; cold solves keep their floats only if it equals the one-call path exactly.
    rng = np.random.default_rng(2)
    for sigma in (None, 0.7):
        features = rng.normal(size=(8, 3))
        kernel = RbfKernel(features, sigma)
        assert kernel.sigma == pytest.approx(default_sigma(features) if sigma is None else sigma)
        for query in rng.normal(size=(20, 3)):
            assert np.array_equal(kernel.weights(query), rbf_weights(features[None], query[None], sigma)[0])
    # two coinciding examples: the ridge keeps the kernel solvable, as in rbf_weights
    twins = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    assert np.allclose(RbfKernel(twins).weights(np.array([0.5, 0.0])), rbf_weights(twins, np.array([0.5, 0.0])))
    with pytest.raises(solver.SolverError, match="NaN"):
        kernel.weights(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(solver.SolverError, match="at least one example"):
        RbfKernel(np.zeros((0, 3)))
