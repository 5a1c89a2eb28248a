"""fit_promp is equivariant to the data's units and invariant to the weights' scale.

Fitting ``c Y`` must give the fit of ``Y`` with means times c, covariances times c^2,
``L(c Y) = L(Y) - n_obs log c`` (``n_obs = d sum_j d_j n_j``, the change of the density's
units) and the same EM iterations: every floor is relative to the data's mean
square and the stopping rule works per observed value. Scaling every weight d_j
changes nothing but L (times the factor). Degenerate data (one demo, identical or
all-zero demos) give positive-definite models.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.promp import FitResult, Observation, fit_promp

SETTINGS = settings(max_examples=12, deadline=None)
REL = 1e-9  # observed: <= 2e-11 after 100 EM iterations
#: c = mantissa * 10**exponent: log-uniform-ish factors (hypothesis' floats favour 0)
MANTISSA = st.floats(1.0, 9.99)


def smooth_demos(rng: np.random.Generator, n_demos: int = 6, lengths=(25, 40, 33),
                 n_dofs: int = 2, noise: float = 0.01) -> list[np.ndarray]:
    """Noisy phase-shifted sines of unequal lengths, offset per DoF."""
    out = []
    for j in range(n_demos):
        n = lengths[j % len(lengths)]
        t = np.linspace(0.0, 1.0, n)
        amp = 1.0 + 0.1 * rng.standard_normal(n_dofs)
        shift = 0.2 * rng.standard_normal(n_dofs)
        y = np.stack([amp[k] * np.sin(np.pi * (k + 1) * t + shift[k]) + 0.3 * k
                      for k in range(n_dofs)], axis=1)
        out.append(y + noise * rng.standard_normal(y.shape))
    return out


def n_observed(demos: list[np.ndarray], weights: np.ndarray) -> float:
    return demos[0].shape[1] * float(weights @ np.array([len(y) for y in demos]))


def assert_scaled(a: FitResult, b: FitResult, c: float, n_obs: float) -> None:
    """b is the fit of the data times c, a the fit of the data."""
    assert (b.n_iter, b.converged) == (a.n_iter, a.converged)
    pa, pb = a.promp, b.promp
    for got, ref, power in ((pb.mean, pa.mean, 1), (pb.cov, pa.cov, 2),
                            (pb.noise_cov, pa.noise_cov, 2), (b.demo_weights, a.demo_weights, 1)):
        np.testing.assert_allclose(got / c**power, ref, rtol=REL, atol=REL * np.abs(ref).max())
    shifted = np.array(b.log_likelihood) + n_obs * np.log(c)
    np.testing.assert_allclose(shifted, a.log_likelihood, rtol=0, atol=REL * n_obs)


@SETTINGS
@given(exponent=st.integers(-8, 7), mantissa=MANTISSA, method=st.sampled_from(["ridge", "em"]),
       weighted=st.booleans(), seed=st.integers(0, 2**16))
def test_fit_of_scaled_data_is_the_scaled_fit(exponent: int, mantissa: float, method: str,
                                              weighted: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    demos = smooth_demos(rng)
    w = rng.uniform(0.2, 2.0, len(demos)) if weighted else np.ones(len(demos))
    c = mantissa * 10.0**exponent
    kw = {"method": method, "weights": w, "tol": 1e-5, "max_iter": 60}
    a = fit_promp(demos, 6, **kw)
    b = fit_promp([c * y for y in demos], 6, **kw)
    assert a.converged
    assert_scaled(a, b, c, n_observed(demos, w))


@pytest.mark.parametrize("c", [1e-4, 1e-8, 1e8])
def test_qa_small_units_keep_the_relative_noise(c: float) -> None:
    # the QA's case: at 1e-4 the absolute floors gave a noise std 10x too large
    # (relative), at 1e-8 1000x the signal, and EM ran to max_iter
    rng = np.random.default_rng(0)
    un = [np.stack([np.sin(np.pi * np.linspace(0, 1, n)) * (1 + 0.1 * rng.standard_normal()),
                    np.linspace(0, 1, n)], 1) + 0.01 * rng.standard_normal((n, 2))
          for n in (20, 50, 200, 80, 60)]
    a = fit_promp(un, 10, method="em", max_iter=400)
    b = fit_promp([c * y for y in un], 10, method="em", max_iter=400)
    assert a.converged and a.n_iter < 400
    assert_scaled(a, b, c, n_observed(un, np.ones(5)))
    np.testing.assert_allclose(np.sqrt(np.diag(b.promp.noise_cov)) / c, 0.01, rtol=0.1)
    np.testing.assert_allclose(b.promp.std_trajectory([0.5]) / c,
                               a.promp.std_trajectory([0.5]), rtol=1e-9)


@SETTINGS
@given(exponent=st.integers(-12, 11), mantissa=MANTISSA, seed=st.integers(0, 2**16))
def test_em_stops_at_the_same_iteration_for_scaled_weights(exponent: int, mantissa: float,
                                                           seed: int) -> None:
    rng = np.random.default_rng(seed)
    demos = smooth_demos(rng)
    w = rng.uniform(0.2, 2.0, len(demos))
    scale = mantissa * 10.0**exponent
    a = fit_promp(demos, 6, method="em", weights=w, tol=1e-5, max_iter=60)
    b = fit_promp(demos, 6, method="em", weights=scale * w, tol=1e-5, max_iter=60)
    assert a.n_iter < 60 and (b.n_iter, b.converged) == (a.n_iter, a.converged)
    np.testing.assert_allclose(np.array(b.log_likelihood) / scale, a.log_likelihood, rtol=1e-10)
    for name in ("mean", "cov", "noise_cov"):
        ref = getattr(a.promp, name)
        np.testing.assert_allclose(getattr(b.promp, name), ref, rtol=REL,
                                   atol=REL * np.abs(ref).max())


def assert_valid(res: FitResult) -> None:
    p = res.promp
    np.linalg.cholesky(p.cov)
    np.linalg.cholesky(p.noise_cov)
    assert np.all(np.isfinite(res.log_likelihood)) and res.converged
    # noise-free data put Sigma_y at its floor (1e-10 of the mean square), where L's
    # quadratic term computed from sufficient statistics has a round-off of about
    # eps / 1e-10 = 1e-6 per value: over the EM iterates L may only drop by that much
    # (the last entry is the returned model's L, after the covariance floor)
    iterates = np.array(res.log_likelihood[:-1])  # (empty for ridge: one entry)
    assert np.all(np.diff(iterates) >= -1e-6 * np.abs(iterates[1:]))


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_all_zero_demos_give_a_positive_definite_model(method: str) -> None:
    res = fit_promp([np.zeros((30, 2))] * 4, 6, method=method)
    assert_valid(res)
    np.testing.assert_array_equal(res.promp.mean, 0.0)
    # the data scale is 0: the floors fall back to 1 unit^2 (the documented guard)
    np.testing.assert_allclose(np.linalg.eigvalsh(res.promp.noise_cov), 1e-10, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.eigvalsh(res.promp.cov), 1e-10, rtol=1e-6)


@pytest.mark.parametrize("method", ["ridge", "em"])
@pytest.mark.parametrize("case", ["one demo", "identical demos", "constant demos",
                                  "unequal lengths"])
def test_degenerate_demonstrations_give_valid_models(method: str, case: str) -> None:
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 50)
    base = np.stack([np.sin(np.pi * t), t], 1)
    demos = {"one demo": [base],
             "identical demos": [base] * 5,
             "constant demos": [np.full((40, 2), 3.0)] * 3,
             "unequal lengths": smooth_demos(rng, 5, (7, 50, 200))}[case]
    # (the EM creeps along the unidentified directions of 5 demos x 20 weights towards
    # the per-DoF floor: about 140 iterations for "unequal lengths")
    res = fit_promp(demos, 10, method=method, max_iter=300)
    assert_valid(res)
    p = res.promp
    # the weight covariance is floored relative to each DoF's variance over all
    # samples (its mean square when no DoF varies), in per-DoF-normalised coordinates
    samples = np.concatenate(demos)
    scale = np.var(samples, axis=0)
    if not scale.max() > 0:
        scale = np.mean(samples**2, axis=0)
    root = np.repeat(np.sqrt(scale), 10)
    assert np.linalg.eigvalsh(p.cov / np.outer(root, root)).min() >= 0.99e-10
    if case != "unequal lengths":  # every demo is the mean: no spread to learn
        np.testing.assert_allclose(res.demo_weights, res.demo_weights[:1].repeat(len(demos), 0),
                                   rtol=1e-12)
        np.testing.assert_allclose(p.mean, res.demo_weights[0], atol=1e-6)
        assert np.trace(p.cov) < 1e-6 * scale.mean() * p.n_params
    if case == "constant demos":
        np.testing.assert_allclose(p.mean_trajectory(np.linspace(0, 1, 7)), 3.0, rtol=1e-6)
    hit = p.condition(Observation(0.5, [2.0, 0.0])).promp
    np.testing.assert_allclose(hit.mean_trajectory([0.5])[0], [2.0, 0.0], atol=1e-6)
