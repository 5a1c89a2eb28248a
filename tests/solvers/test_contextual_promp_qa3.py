"""QA3 F2: the contextual ProMP fit is equivariant under context units.

``s -> diag(k) s`` must give the same p(v | s) in the new units (gain ``K diag(k)^-1``):
the default context ridge was isotropic (``context_reg * trace(S_ss) / c * I``) and
shrank the gain of the dimension with the smaller spread (a context in km next to one
in m: the km gain fell to 0.68 of the m fit, the prediction moved by 0.48).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.contextual_promp import fit_contextual_promp


def planted(rng: np.random.Generator, n: int = 30, c: int = 3) -> tuple[list, np.ndarray]:
    ctx = rng.normal(size=(n, c))
    t = np.linspace(0, 1, 25)
    demos = [np.stack([s[0] * np.sin(np.pi * t) + s[1] * t, t + 0.3 * s[-1] * t**2], 1)
             + 0.02 * rng.standard_normal((25, 2)) for s in ctx]
    return demos, ctx


@settings(max_examples=10, deadline=None)
@given(exponents=st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3),
       seed=st.integers(0, 2**16), few=st.booleans())
def test_prediction_is_equivariant_under_context_units(exponents: list[float], seed: int,
                                                       few: bool) -> None:
    rng = np.random.default_rng(seed)
    demos, ctx = planted(rng, 8 if few else 30)  # 8 demos: fewer than weights + contexts
    k = 10.0 ** np.array(exponents)
    a = fit_contextual_promp(demos, ctx, 6).model
    b = fit_contextual_promp(demos, ctx * k, 6).model
    np.testing.assert_allclose(b.gain() * k, a.gain(), rtol=1e-7,
                               atol=1e-9 * np.abs(a.gain()).max())
    np.testing.assert_allclose(b.context_cov / np.outer(k, k), a.context_cov, rtol=1e-9)
    query = rng.normal(size=3)
    x = np.linspace(0, 1, 9)
    pa, pb = a.condition_context(query), b.condition_context(query * k)
    np.testing.assert_allclose(pb.mean_trajectory(x), pa.mean_trajectory(x), rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(pb.std_trajectory(x), pa.std_trajectory(x), rtol=1e-7)


@pytest.mark.parametrize("k", [1e3, 1e-3, 1e-4])
def test_qa_one_context_in_another_unit(k: float) -> None:
    # QA F2: context 1 in km (k = 1e-3) moved the prediction by 0.48, 1e-4 km by 1.5
    rng = np.random.default_rng(4)
    demos, ctx = planted(rng, 60, 2)
    scale = np.array([1.0, k])
    query = np.array([0.7, -1.5])
    x = np.linspace(0, 1, 9)
    ref = fit_contextual_promp(demos, ctx, 6).model.condition_context(query)
    got = fit_contextual_promp(demos, ctx * scale, 6).model.condition_context(query * scale)
    np.testing.assert_allclose(got.mean_trajectory(x), ref.mean_trajectory(x), atol=1e-9)


def test_constant_context_dimension_stays_positive_definite() -> None:
    rng = np.random.default_rng(1)
    demos, ctx = planted(rng, 20)
    ctx[:, 2] = 5.0  # no information in this dimension: its gain stays ~0
    m = fit_contextual_promp(demos, ctx, 6).model
    np.linalg.cholesky(m.context_cov)
    assert np.abs(m.gain()[:, 2]).max() < 1e-6 * np.abs(m.gain()[:, :2]).max()


@pytest.mark.parametrize("n", [8, 30])
@pytest.mark.parametrize("offset", [1e4, 1e6])
def test_shifting_the_contexts_changes_only_the_context_mean(n: int, offset: float) -> None:
    """QA C t12: the ridge context_reg_abs * mean square grew with a context offset (at
    1e6 on contexts spread +-1 the gain fell to 0.28, the conditioned mean moved by 0.52);
    relative to each dimension's variance a shift changes nothing."""
    rng = np.random.default_rng(5)
    demos, ctx = planted(rng, n)
    ctx = np.clip(ctx, -1.0, 1.0)
    shift = offset * np.array([1.0, -3.0, 0.5])
    a = fit_contextual_promp(demos, ctx, 6).model
    b = fit_contextual_promp(demos, ctx + shift, 6).model
    np.testing.assert_allclose(b.context_mean - shift, a.context_mean, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.gain(), a.gain(), rtol=1e-6, atol=1e-6 * np.abs(a.gain()).max())
    np.testing.assert_allclose(b.context_cov, a.context_cov, rtol=1e-6)
    np.testing.assert_allclose(b.cross_cov, a.cross_cov, rtol=1e-6,
                               atol=1e-6 * np.abs(a.cross_cov).max())
    x = np.linspace(0, 1, 9)
    for query in (np.array([0.7, -0.2, 0.4]), np.zeros(3)):
        pa, pb = a.condition_context(query), b.condition_context(query + shift)
        np.testing.assert_allclose(pb.mean, pa.mean, rtol=1e-6, atol=1e-6 * np.abs(pa.mean).max())
        np.testing.assert_allclose(pb.std_trajectory(x), pa.std_trajectory(x), rtol=1e-6)
