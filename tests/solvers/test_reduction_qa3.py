"""QA3 regressions of the reduction fits.

- F1: parameter-space and joint-space reduced fits are equivariant under per-DoF units:
  the PCA start works on per-DoF-normalised weights and the floors of Sigma_v and
  Sigma_y act in per-DoF-normalised coordinates (before, one DoF in a unit 1e4 times
  smaller grew the other DoFs' trajectory std 9x and their Sigma_y std 33x).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.promp import ProMP
from promplan.solvers.reduction import ReducedFit, fit_joint_space_promp, fit_reduced_promp

SETTINGS = settings(max_examples=6, deadline=None)


def w1_like(rng: np.random.Generator, n_demos: int, n_dofs: int,
            n_steps: int) -> list[np.ndarray]:
    t = np.linspace(0, 1, n_steps)
    return [np.stack([(1 + 0.05 * rng.normal()) * np.sin(2 * np.pi * (1 + 0.25 * k) * t
                                                          + 0.1 * rng.normal()) + 0.1 * k
                      for k in range(n_dofs)], 1) + 0.01 * rng.standard_normal((n_steps, n_dofs))
            for _ in range(n_demos)]


def fit(kind: str, demos: list[np.ndarray], m: int) -> ReducedFit:
    if kind == "parameter":
        return fit_reduced_promp(demos, m, basis=10, max_iter=60)
    return fit_joint_space_promp(demos, m, basis=10, max_iter=60)


def assert_unit_equivariant(a: ProMP, b: ProMP, factors: np.ndarray, rel: float) -> None:
    """b is the fit of the demos with DoF k multiplied by factors[k] (gauge-free quantities)."""
    dw = np.repeat(factors, a.basis.n_basis)
    for got, ref in ((b.weight_mean() / dw, a.weight_mean()),
                     (b.weight_cov() / np.outer(dw, dw), a.weight_cov()),
                     (b.noise_cov / np.outer(factors, factors), a.noise_cov)):
        np.testing.assert_allclose(got, ref, rtol=rel, atol=rel * np.abs(ref).max())
    x = np.linspace(0, 1, 17)
    np.testing.assert_allclose(b.std_trajectory(x) / factors, a.std_trajectory(x), rtol=rel)


@SETTINGS
@given(exponents=st.lists(st.floats(-3.0, 4.0), min_size=3, max_size=3),
       kind=st.sampled_from(["parameter", "joint"]), seed=st.integers(0, 2**16))
def test_reduced_fits_are_equivariant_under_per_dof_units(exponents: list[float], kind: str,
                                                          seed: int) -> None:
    demos = w1_like(np.random.default_rng(seed), 8, 3, 30)
    factors = 10.0 ** np.array(exponents)
    m = 4 if kind == "parameter" else 2
    a = fit(kind, demos, m)
    b = fit(kind, [y * factors for y in demos], m)
    assert (a.n_iter, a.converged) == (b.n_iter, b.converged)
    assert_unit_equivariant(a.promp, b.promp, factors, 1e-8)
    np.testing.assert_allclose(b.log_likelihood + np.sum(np.log(factors)) * 8 * 30,
                               a.log_likelihood, rtol=1e-9)


@pytest.mark.parametrize("factor", [57.29578, 1e4])
def test_qa_one_dof_unit_leaves_the_other_dofs(factor: float) -> None:
    # QA F1: fit_reduced_promp(M=10) on 7 DoFs; DoF 6 x1e4: other DoFs' std x9, Sigma_y std x33
    demos = w1_like(np.random.default_rng(0), 20, 7, 100)
    conv = np.ones(7)
    conv[6] = factor
    a = fit_reduced_promp(demos, 10, basis=20)
    b = fit_reduced_promp([y * conv for y in demos], 10, basis=20)
    assert a.n_iter == b.n_iter
    assert_unit_equivariant(a.promp, b.promp, conv, 1e-8)
