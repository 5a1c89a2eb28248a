"""QA3 regressions of the ProMP fit and conditioning.

- F1: the fit is equivariant under per-DoF units, ``y -> D y`` gives
  ``w -> (D kron I) w``, ``Sigma_y -> D Sigma_y D``: the floors act in per-DoF-normalised
  coordinates (an isotropic floor let a DoF in a small unit set every DoF's floor:
  the other DoFs' trajectory std grew 8x at a factor of 1e4).
- D1: the fit is translation-equivariant: ``Y + c`` gives the mean plus c and the same
  covariances (floors relative to the raw mean square clamped Sigma_y's std to 1e-5 of
  the offset).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.promp import FitResult, Observation, fit_promp

SETTINGS = settings(max_examples=10, deadline=None)
EXPONENT = st.floats(-3.0, 4.0)  # unit factors 1e-3 .. 1e4 per DoF


def w1_like(rng: np.random.Generator, n_demos: int = 8, n_dofs: int = 3,
            n_steps: int = 40) -> list[np.ndarray]:
    t = np.linspace(0, 1, n_steps)
    return [np.stack([(1 + 0.05 * rng.normal()) * np.sin(2 * np.pi * (1 + 0.25 * k) * t
                                                          + 0.1 * rng.normal()) + 0.1 * k
                      for k in range(n_dofs)], 1) + 0.01 * rng.standard_normal((n_steps, n_dofs))
            for _ in range(n_demos)]


def assert_unit_equivariant(a: FitResult, b: FitResult, factors: np.ndarray,
                            rel: float) -> None:
    """b is the fit of the demos with DoF a multiplied by factors[a]."""
    nf = a.promp.basis.n_basis
    dw = np.repeat(factors, nf)
    pa, pb = a.promp, b.promp
    assert (b.n_iter, b.converged) == (a.n_iter, a.converged)
    for got, ref in ((pb.mean / dw, pa.mean), (b.demo_weights / dw, a.demo_weights),
                     (pb.cov / np.outer(dw, dw), pa.cov),
                     (pb.noise_cov / np.outer(factors, factors), pa.noise_cov)):
        np.testing.assert_allclose(got, ref, rtol=rel, atol=rel * np.abs(ref).max())
    x = np.linspace(0, 1, 23)
    np.testing.assert_allclose(pb.std_trajectory(x) / factors, pa.std_trajectory(x), rtol=rel)


@SETTINGS
@given(exponents=st.lists(EXPONENT, min_size=3, max_size=3),
       method=st.sampled_from(["ridge", "em"]), n_demos=st.sampled_from([3, 8]),
       weighted=st.booleans(), seed=st.integers(0, 2**16))
def test_fit_is_equivariant_under_per_dof_units(exponents: list[float], method: str,
                                                n_demos: int, weighted: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    demos = w1_like(rng, n_demos)
    demos[0] = demos[0][:25]  # unequal lengths: two phase grids
    factors = 10.0 ** np.array(exponents)
    w = rng.uniform(0.2, 2.0, n_demos) if weighted else None
    kw = {"method": method, "max_iter": 40, "weights": w}
    a = fit_promp(demos, 12, **kw)
    b = fit_promp([y * factors for y in demos], 12, **kw)
    assert_unit_equivariant(a, b, factors, 1e-8)


@pytest.mark.parametrize("method", ["ridge", "em"])
@pytest.mark.parametrize("factor", [1e-3, 57.29578, 1e4])
def test_qa_one_dof_unit_leaves_the_other_dofs(method: str, factor: float) -> None:
    # QA F1 (7 DoFs, 20 demos): DoF 6 x1e4 grew the other DoFs' std 8x, Sigma_y std 4x,
    # and moved their conditioned mean by 0.16
    demos = w1_like(np.random.default_rng(0), 20, 7, 100)
    conv = np.ones(7)
    conv[6] = factor
    a = fit_promp(demos, 20, method=method)
    b = fit_promp([y * conv for y in demos], 20, method=method)
    assert_unit_equivariant(a, b, conv, 1e-8)
    via = Observation(0.5, a.promp.mean_trajectory([0.5])[0][:6] + 0.1, dofs=tuple(range(6)))
    x = np.linspace(0, 1, 51)
    ma = a.promp.condition(via).promp.mean_trajectory(x)
    mb = b.promp.condition(via).promp.mean_trajectory(x) / conv
    np.testing.assert_allclose(mb, ma, rtol=0, atol=1e-9)


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_fit_centres_the_data_exactly(method: str) -> None:
    # the statistics are of the centred data: an offset moves the mean by exactly that
    # much and leaves the covariances
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 100)
    demos = [np.stack([0.05 * np.sin(2 * np.pi * t + 0.3 * rng.normal()),
                       0.03 * t * (1 + 0.2 * rng.normal())], 1)
             + 2e-5 * rng.standard_normal((100, 2)) for _ in range(25)]
    a = fit_promp(demos, 10, method=method)
    for c in ([0.3, -0.2], [-1.0, 0.5]):
        b = fit_promp([y + np.array(c) for y in demos], 10, method=method)
        assert b.n_iter == a.n_iter
        np.testing.assert_allclose(b.promp.mean - np.repeat(c, 10), a.promp.mean,
                                   rtol=0, atol=1e-12 if method == "ridge" else 1e-9)
        if method == "ridge":  # (EM's absolute floor of the spread moves with the offset)
            for got, ref in ((b.promp.cov, a.promp.cov),
                             (b.promp.noise_cov, a.promp.noise_cov)):
                np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_floors_do_not_grow_with_an_offset(method: str) -> None:
    """QA D1: floors relative to the mean square lifted the noise std of a 0.05-sized
    motion with 2.4e-5 noise to 1e-3 at an offset of 100 (40x) and 0.01 at 1000 (the
    trajectory std +41 %); relative to the variance, offsets change nothing."""
    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 100)
    demos = [np.stack([0.05 * np.sin(2 * np.pi * t + 0.3 * rng.normal()),
                       0.03 * t * (1 + 0.2 * rng.normal())], 1)
             + 2.4e-5 * rng.standard_normal((100, 2)) for _ in range(20)]
    ref = fit_promp(demos, 10, method=method).promp
    for offset in (100.0, 1000.0):
        got = fit_promp([y + offset for y in demos], 10, method=method).promp
        np.testing.assert_allclose(np.sqrt(np.diag(got.noise_cov)),
                                   np.sqrt(np.diag(ref.noise_cov)), rtol=1e-3)
        x = np.linspace(0, 1, 11)
        np.testing.assert_allclose(got.std_trajectory(x), ref.std_trajectory(x), rtol=1e-3)


def test_constant_dof_keeps_a_floor_relative_to_its_magnitude() -> None:
    # a constant DoF has no variance: it takes the mean scale of the others (a positive
    # definite model)
    rng = np.random.default_rng(3)
    demos = [np.c_[y[:, :2], np.full(40, 0.3)] for y in w1_like(rng, 6)]
    res = fit_promp(demos, 8, method="em")
    np.linalg.cholesky(res.promp.cov)
    np.linalg.cholesky(res.promp.noise_cov)
    std = res.promp.std_trajectory(np.linspace(0, 1, 9))[:, 2]
    assert np.all(std > 1e-6 * 0.3) and np.all(std < 1e-3 * 0.3)
    np.testing.assert_allclose(res.promp.mean_trajectory(np.linspace(0, 1, 9))[:, 2], 0.3,
                               rtol=1e-9)


# ----------------------------------------------------------------------------- F3
def many_viapoint_case(n_via: int, seed: int = 8) -> tuple:
    from promplan.solvers.promp import stack_observations
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 100)
    demos = [np.stack([np.sin((2 + 0.1 * k) * np.pi * t + 0.1 * rng.normal()) for k in range(7)],
                      1) for _ in range(3)]
    p = fit_promp(demos, 20).promp  # 3 demos, 140 weights: rank-deficient prior, floored
    ph = np.linspace(0.0, 1.0, n_via)
    obs = [Observation(float(x), p.mean_trajectory([x])[0] + rng.normal(scale=0.3, size=7))
           for x in ph]
    return p, obs, stack_observations(obs, p.basis, p.n_dofs, p.duration)


@pytest.mark.parametrize("n_via", [10, 15, 18])
def test_qa_many_exact_viapoints_are_hit_to_round_off(n_via: int) -> None:
    # QA F3: cond(S) 1e9-1e11; the miss was 7e-9 (10), 7e-8 (15), 1.2e-6 (18 via-points),
    # above the documented 1e-8; one refinement step brings it to round-off
    p, obs, st_ = many_viapoint_case(n_via)
    r = p.condition(obs)
    assert r.jitter == 0.0
    assert max(np.abs(q).max() for q in r.residuals) < 1e-11
    post = r.promp.mean_trajectory(np.array([o.phase for o in obs]))
    np.testing.assert_allclose(post, np.array([o.value for o in obs]), rtol=0, atol=1e-11)
    # the covariance is the posterior's: the observed rows are (almost) certain
    hsh = st_.H @ r.promp.cov @ st_.H.T
    assert np.abs(hsh).max() < 1e-9 * np.abs(st_.H @ p.cov @ st_.H.T).max()


def test_noisy_conditioning_keeps_the_closed_form() -> None:
    # refinement solves the same system (S = H Sigma H^T + Sigma*): noisy results unchanged
    p, obs, st_ = many_viapoint_case(6)
    noisy = [Observation(o.phase, o.value, noise=1e-4 * np.eye(7)) for o in obs]
    r = p.condition(noisy)
    s = st_.H @ p.cov @ st_.H.T + 1e-4 * np.eye(st_.H.shape[0])
    gain = np.linalg.solve(s, st_.H @ p.cov).T
    ref_mean = p.mean + gain @ (st_.y - st_.H @ p.mean)
    np.testing.assert_allclose(r.promp.mean, ref_mean, rtol=0,
                               atol=1e-9 * np.abs(ref_mean).max())
    ref_cov = p.cov - gain @ st_.H @ p.cov
    np.testing.assert_allclose(r.promp.cov, ref_cov, rtol=0, atol=1e-9 * np.abs(p.cov).max())
    # the residual is what the noise leaves: Sigma* S^-1 (y - H mu)
    np.testing.assert_allclose(np.concatenate(r.residuals),
                               1e-4 * np.linalg.solve(s, st_.y - st_.H @ p.mean),
                               rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("method", ["ridge", "em"])
def test_round_off_dof_does_not_take_its_own_scale(method: str) -> None:
    # a joint that IK leaves at +-6e-17 (tests/service/test_plan.py's arm demos): with its
    # own scale (1e-34) as floor reference, its spurious correlations with the other
    # DoFs gave conditioning gains of 1e16 (velocities of 5e16 after a start via-point)
    rng = np.random.default_rng(7)
    demos = [np.c_[y, 6e-17 * rng.standard_normal(40)] for y in w1_like(rng, 6)]
    res = fit_promp(demos, 10, method=method)
    p = res.promp
    target = np.r_[p.mean_trajectory([0.0])[0][:3] + 0.1, -0.3]
    post = p.condition(Observation(0.0, target)).promp
    np.testing.assert_allclose(post.mean_trajectory([0.0])[0], target, atol=1e-9)
    vel = post.mean_trajectory(np.linspace(0, 1, 50), derivative=1)
    ref = p.condition(Observation(0.0, target[:3], dofs=(0, 1, 2))).promp
    ref_vel = ref.mean_trajectory(np.linspace(0, 1, 50), derivative=1)
    # the other DoFs move as if the round-off DoF were not observed
    np.testing.assert_allclose(vel[:, :3], ref_vel[:, :3], rtol=0, atol=1e-6)
    assert np.abs(vel[:, 3]).max() < 100.0
