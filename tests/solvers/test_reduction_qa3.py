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


# ----------------------------------------------------------------------------- F5
def sine_demo(n_steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    ts = np.linspace(0.0, 1.0, n_steps)
    y = np.stack([np.sin(2 * np.pi * (1 + 0.25 * k) * ts + 0.3 * k) + 0.1 * k
                  for k in range(6)], 1)
    return ts, y


@pytest.mark.parametrize(("amp", "const"), [(1.0, 100.0), (1e-3, 100.0), (1e-3, 1e4)])
def test_qa_constant_dof_does_not_raise_the_dmp_pca_rank(amp: float, const: float) -> None:
    # QA F5: np.gradient leaves 2e-10 (at 100) / 1.5e-7 (at 1e4) of forcing on a constant
    # DoF; next to 1e-3-sized DoFs the rank rose from 59 to 61 / 64
    from promplan.solvers.dmp import DMP
    from promplan.solvers.reduction import fit_dmp_pca
    ts, y = sine_demo()
    base = fit_dmp_pca(DMP.fit(amp * y, ts, 20), ts, amp * y, 1).rank
    yy = np.c_[amp * y, np.full(200, const)]
    dmp = DMP.fit(yy, ts, 20)
    _, f = dmp.compute_forcing_term(ts, yy)
    assert 0.0 < np.abs(f[:, 6]).max() <= dmp.forcing_roundoff(ts, yy)[6]  # round-off only
    res = fit_dmp_pca(dmp, ts, yy, 3)
    assert res.rank == base
    # the constant DoF gets no forcing: the reduced DMP keeps it exactly still
    np.testing.assert_array_equal(res.reduced.dmp.weights.reshape(7, 20)[6], 0.0)
    np.testing.assert_allclose(res.reduced.rollout(n_steps=200).y[:, 6], const, rtol=1e-15)


def test_qa_all_constant_demo_has_rank_zero() -> None:
    # QA F5: rank 10 from singular values of 4e-11, so no LatentSizeError for M_f = 5
    from promplan.solvers.dmp import DMP
    from promplan.solvers.reduction import LatentSizeError, fit_dmp_pca
    y1, t1 = np.ones((50, 2)), np.linspace(0, 1, 50)
    with pytest.raises(LatentSizeError) as info:
        fit_dmp_pca(DMP.fit(y1, t1, 10), t1, y1, 1)
    assert info.value.limit == 0


def test_moving_dofs_keep_their_rank_and_fit() -> None:
    # the round-off rule leaves genuine forcing alone (however small its amplitude)
    from promplan.solvers.dmp import DMP
    from promplan.solvers.reduction import fit_dmp_pca
    from promplan.solvers.reduction.dmp_pca import FEATURE_CUTOFF, per_step_weights
    ts, y = sine_demo()
    for amp in (1.0, 1e-6):
        dmp = DMP.fit(amp * y, ts, 20)
        res = fit_dmp_pca(dmp, ts, amp * y, 10)
        phase, f = dmp.compute_forcing_term(ts, amp * y)
        a = dmp.forcing_features(phase)
        norm2 = np.sum(a * a, axis=1)
        keep = norm2 > FEATURE_CUTOFF * norm2.max()
        assert res.rank == np.linalg.matrix_rank(per_step_weights(a[keep], f[keep])) > 10


@pytest.mark.parametrize("kind", ["parameter", "joint"])
@pytest.mark.parametrize("offset", [1.0, 100.0])
def test_offset_data_fit_without_a_collapsing_gauge(kind: str, offset: float) -> None:
    # a floor of Sigma_v in the metric of Omega fed back through the Omega step (an unused
    # direction's column shrank to 1e-12 while its variance grew) until the E-step's
    # factorisation failed at iteration 215 for an offset of 1 (M = 6): floor in v instead
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 100)
    demos = [np.stack([0.05 * np.sin(2 * np.pi * t + 0.3 * rng.normal()),
                       0.03 * t * (1 + 0.2 * rng.normal())], 1)
             + 2e-5 * rng.standard_normal((100, 2)) + offset for _ in range(25)]
    res = (fit_reduced_promp(demos, 6, basis=10) if kind == "parameter"
           else fit_joint_space_promp(demos, 2, basis=10))
    assert np.all(np.isfinite(res.log_likelihood))
    np.linalg.cholesky(res.promp.cov)
    np.linalg.cholesky(res.promp.noise_cov)
    # the mean follows the demos' mean (to a tenth of the 0.05 amplitude)
    np.testing.assert_allclose(res.promp.mean_trajectory(t), np.mean(demos, axis=0),
                               rtol=0, atol=5e-3)
