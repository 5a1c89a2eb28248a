"""The reduction EMs are equivariant to the data's units and invariant to the weights' scale.

Fitting ``c Y`` gives the fit of ``Y`` with mu_v times c, Sigma_v and Sigma_y times c^2
(Omega unchanged), ``L(c Y) = L(Y) - n_obs log c`` and the same iterations; scaling
every weight d_j by any factor changes nothing but L (times the factor): the floors
are relative to the data's mean square and the stopping rule works per weighted
observed value (before, ``|dL| <= tol max(|L|, 1)`` stopped weights of 1e-12 after
one iteration and an absolute 1e-12 noise floor swamped data of RMS 1e-6).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.reduction import ReducedFit, fit_joint_space_promp, fit_reduced_promp

from .test_promp_scale_invariance import MANTISSA, n_observed, smooth_demos

SETTINGS = settings(max_examples=10, deadline=None)
REL = 1e-9  # observed: <= 2e-12
KIND = st.sampled_from(["parameter", "joint"])


#: Tolerances at which both EMs converge on smooth_demos within 80 iterations.
TOL = {"parameter": 1e-6, "joint": 1e-4}


def qa_demos() -> list[np.ndarray]:
    """The QA scripts' data: 6 noisy 2-DoF demos of 50 steps (RMS about 0.5)."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 50)
    return [np.stack([(1 + 0.1 * rng.standard_normal()) * np.sin(np.pi * t),
                      t**2 * (1 + 0.1 * rng.standard_normal())], 1)
            + 0.01 * rng.standard_normal((50, 2)) for _ in range(6)]


def fit(kind: str, demos: list[np.ndarray], **kwargs) -> ReducedFit:
    kwargs.setdefault("tol", TOL[kind])
    kwargs.setdefault("max_iter", 80)
    if kind == "parameter":
        return fit_reduced_promp(demos, 3, basis=6, **kwargs)
    return fit_joint_space_promp(demos, 1, basis=6, **kwargs)


def assert_same_fit(a: ReducedFit, b: ReducedFit, c: float = 1.0) -> None:
    """b is a's fit of the data times c (same iterations, Omega, scaled moments)."""
    assert (b.n_iter, b.converged) == (a.n_iter, a.converged)
    pairs = ((b.promp.mean, a.promp.mean, 1), (b.promp.cov, a.promp.cov, 2),
             (b.promp.noise_cov, a.promp.noise_cov, 2), (b.omega, a.omega, 0),
             (b.latents, a.latents, 1))
    for got, ref, power in pairs:
        np.testing.assert_allclose(got / c**power, ref, rtol=REL, atol=REL * np.abs(ref).max())


@SETTINGS
@given(exponent=st.integers(-8, 7), mantissa=MANTISSA, kind=KIND, weighted=st.booleans(),
       seed=st.integers(0, 2**16))
def test_fit_of_scaled_data_is_the_scaled_fit(exponent: int, mantissa: float, kind: str,
                                              weighted: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    demos = smooth_demos(rng)
    w = rng.uniform(0.2, 2.0, len(demos)) if weighted else np.ones(len(demos))
    c = mantissa * 10.0**exponent
    a = fit(kind, demos, weights=w)
    b = fit(kind, [c * y for y in demos], weights=w)
    assert a.converged
    assert_same_fit(a, b, c)
    np.testing.assert_allclose(b.log_likelihood + n_observed(demos, w) * np.log(c),
                               a.log_likelihood, rtol=0, atol=REL * n_observed(demos, w))


def test_warm_start_from_a_scaled_promp_is_the_scaled_fit() -> None:
    rng = np.random.default_rng(3)
    demos = smooth_demos(rng)
    start = fit_reduced_promp(demos, 3, basis=6, max_iter=3).promp
    c = 3e-7
    scaled = start.with_params(c * start.mean, c**2 * start.cov)
    scaled = type(start)(scaled.basis, 2, scaled.mean, scaled.cov, c**2 * start.noise_cov,
                         projection=start.projection)
    a = fit_reduced_promp(demos, 3, basis=6, init=start)
    b = fit_reduced_promp([c * y for y in demos], 3, basis=6, init=scaled)
    assert a.converged
    assert_same_fit(a, b, c)


@pytest.mark.parametrize("c", [1e-4, 1e-6, 1e-8])
def test_qa_small_units_keep_the_relative_noise(c: float) -> None:
    # the QA's case: at 1e-6 the absolute noise floor gave a noise std equal to the
    # signal's (noise std / c = 1 instead of 0.01)
    demos = qa_demos()
    a = fit_reduced_promp(demos, 2, basis=8)
    b = fit_reduced_promp([c * y for y in demos], 2, basis=8)
    assert a.converged
    assert_same_fit(a, b, c)
    np.testing.assert_allclose(np.sqrt(np.diag(b.promp.noise_cov)) / c, 0.01, rtol=0.1)


@SETTINGS
@given(exponent=st.integers(-12, 11), mantissa=MANTISSA, kind=KIND, seed=st.integers(0, 2**16))
def test_scaled_weights_stop_at_the_same_iteration(exponent: int, mantissa: float, kind: str,
                                                   seed: int) -> None:
    rng = np.random.default_rng(seed)
    demos = smooth_demos(rng)
    w = rng.uniform(0.2, 2.0, len(demos))
    scale = mantissa * 10.0**exponent
    a = fit(kind, demos, weights=w)
    b = fit(kind, demos, weights=scale * w)
    assert a.converged and a.n_iter > 1
    assert_same_fit(a, b)
    np.testing.assert_allclose(b.log_likelihood / scale, a.log_likelihood, rtol=1e-10)


def test_qa_tiny_weights_run_the_same_em() -> None:
    # the QA's case: weights of 1e-12 stopped after 1 iteration (mean moved 8.3e-4)
    demos = qa_demos()
    ref = fit_reduced_promp(demos, 2, basis=8, weights=np.ones(6))
    assert ref.converged and ref.n_iter > 1
    for c in (1e-12, 1e-6, 1e-3, 1e6, 1e12):
        assert_same_fit(ref, fit_reduced_promp(demos, 2, basis=8, weights=np.full(6, c)))


@pytest.mark.parametrize("kind", ["parameter", "joint"])
def test_all_zero_demos_give_a_positive_definite_model(kind: str) -> None:
    res = fit(kind, [np.zeros((30, 2))] * 4)
    assert res.converged and np.all(np.isfinite(res.log_likelihood))
    np.linalg.cholesky(res.promp.cov)
    np.linalg.cholesky(res.promp.noise_cov)
    np.testing.assert_array_equal(res.promp.mean, 0.0)
    # the data scale is 0: the floors fall back to 1 unit^2 (the documented guard)
    np.testing.assert_allclose(np.linalg.eigvalsh(res.promp.noise_cov), 1e-8, rtol=1e-6)
    assert np.linalg.eigvalsh(res.promp.cov).min() >= 0.99e-10


@pytest.mark.parametrize("kind", ["parameter", "joint"])
def test_identical_demos_keep_a_data_relative_latent_floor(kind: str) -> None:
    rng = np.random.default_rng(5)
    one = smooth_demos(rng, 1)[0]
    for c in (1.0, 1e-6):
        res = fit(kind, [c * one] * 4)
        assert res.converged
        scale = np.mean((c * one) ** 2)
        assert np.linalg.eigvalsh(res.promp.cov).min() >= 0.99e-10 * scale
        np.linalg.cholesky(res.promp.noise_cov)
