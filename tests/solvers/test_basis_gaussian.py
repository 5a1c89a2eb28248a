from __future__ import annotations

import numpy as np
import pytest

from promplan import InvalidInputError
from promplan.solvers.basis import GaussianBasis, block_basis
from promplan.solvers.gaussian import condition_gaussian


def test_basis_is_normalised_and_derivatives_match_finite_differences() -> None:
    b = GaussianBasis(12, margin=0.1)
    x = np.linspace(0.05, 0.95, 37)
    g = b(x)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, atol=1e-12)
    h = 1e-5
    fd1 = (b(x + h) - b(x - h)) / (2 * h)
    np.testing.assert_allclose(b(x, order=1), fd1, atol=1e-6 * np.abs(fd1).max())
    fd2 = (b(x + h, 1) - b(x - h, 1)) / (2 * h)
    np.testing.assert_allclose(b(x, order=2), fd2, atol=1e-5 * np.abs(fd2).max())
    # Normalised: the derivatives of the sum vanish.
    np.testing.assert_allclose(b(x, 1).sum(axis=1), 0.0, atol=1e-9)


def test_basis_rejects_phase_outside_unit_interval() -> None:
    with pytest.raises(InvalidInputError, match="phase"):
        GaussianBasis(5)(np.array([0.2, 1.5]))
    with pytest.raises(InvalidInputError, match="n_basis"):
        GaussianBasis(0)


def test_block_basis_matches_kronecker() -> None:
    g = GaussianBasis(4)(np.array([0.3, 0.7]))
    H = block_basis(g, 3)
    expect = np.vstack([np.kron(np.eye(3), g[k][None, :]) for k in range(2)])
    np.testing.assert_array_equal(H, expect)


def test_exact_conditioning_hits_the_value_and_matches_closed_form() -> None:
    rng = np.random.default_rng(0)
    n, m = 8, 3
    a = rng.standard_normal((n, n))
    cov = a @ a.T + 0.1 * np.eye(n)
    mean = rng.standard_normal(n)
    H = rng.standard_normal((m, n))
    y = rng.standard_normal(m)
    post = condition_gaussian(mean, cov, H, y, np.zeros((m, m)))
    np.testing.assert_allclose(H @ post.mean, y, atol=1e-10)
    assert np.abs(post.residual).max() < 1e-10 and post.jitter == 0.0
    noise = 0.3 * np.eye(m)
    post = condition_gaussian(mean, cov, H, y, noise)
    s_inv = np.linalg.inv(H @ cov @ H.T + noise)
    k = cov @ H.T @ s_inv
    np.testing.assert_allclose(post.mean, mean + k @ (y - H @ mean), rtol=1e-10)
    np.testing.assert_allclose(post.cov, cov - k @ H @ cov, atol=1e-12)
