"""DMP parameter-space PCA (seed A.1 to A.3, math.md "DMPs")."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from promplan.errors import InvalidInputError, PromplanError
from promplan.solvers.basis import block_basis
from promplan.solvers.dmp import DMP
from promplan.solvers.reduction import (
    LatentSizeError,
    ReducedDMP,
    fit_dmp_pca,
    select_latent_size_pca,
)
from promplan.solvers.reduction.dmp_pca import per_step_weights


@pytest.fixture(scope="module")
def demo() -> tuple[np.ndarray, np.ndarray, DMP]:
    t = np.linspace(0.0, 1.0, 200)
    y = np.stack([np.sin(2 * np.pi * (1 + 0.25 * k) * t + 0.3 * k) + 0.1 * k
                  for k in range(7)], axis=1)
    return t, y, DMP.fit(y, t, 20)


def test_per_step_weights_are_the_pseudoinverse_solution() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0.0, 1.0, (6, 5))
    f = rng.standard_normal((6, 3))
    w = per_step_weights(a, f)
    for t in range(6):
        phi_t = np.kron(np.eye(3), a[t][None])  # Phi_t^T (d, d N_f)
        np.testing.assert_allclose(w[:, t], np.linalg.pinv(phi_t) @ f[t], atol=1e-12)


def test_rank_is_reported_and_below_the_weight_count(demo) -> None:
    t, y, dmp = demo
    res = fit_dmp_pca(dmp, t, y, 3)
    phase, f = dmp.compute_forcing_term(t, y)
    w = per_step_weights(dmp.forcing_features(phase), f)
    assert res.rank == np.linalg.matrix_rank(w)
    assert 3 <= res.rank < dmp.n_weights  # a smooth forcing term: rank(W) << d N_f
    np.testing.assert_allclose(res.singular_values, np.linalg.svd(w, compute_uv=False),
                               rtol=1e-10, atol=1e-12 * res.singular_values[0])
    assert res.explained_variance.sum() == pytest.approx(1.0)
    with pytest.raises(LatentSizeError, match=f"rank\\(W\\) = {res.rank}") as info:
        fit_dmp_pca(dmp, t, y, res.rank + 1)
    assert isinstance(info.value, PromplanError) and info.value.limit == res.rank


@pytest.mark.parametrize("center", [False, True])
def test_latent_is_the_omega_restricted_least_squares(demo, center: bool) -> None:
    t, y, dmp = demo
    res = fit_dmp_pca(dmp, t, y, 6, center=center)
    red = res.reduced
    omega = red.projection
    np.testing.assert_allclose(omega.T @ omega, np.eye(6), atol=1e-10)
    phase, f = dmp.compute_forcing_term(t, y)
    a = dmp.forcing_features(phase)
    design = block_basis(a, 7)  # stacked Phi_t^T, rows (t, dof)
    off = np.zeros(140) if red.offset is None else red.offset
    target = f.reshape(-1) - design @ off
    v_ref = np.linalg.lstsq(design @ omega, target, rcond=None)[0]
    np.testing.assert_allclose(red.latent, v_ref, rtol=1e-7, atol=1e-9 * np.abs(v_ref).max())
    np.testing.assert_allclose(red.dmp.weights, omega @ red.latent + off, atol=1e-9)
    if center:
        full = per_step_weights(a, f)
        np.testing.assert_allclose(red.offset, full.mean(axis=1))
    resid = f - a @ red.dmp.weights.reshape(7, 20).T
    assert res.residual_rms == pytest.approx(float(np.sqrt(np.mean(resid**2))))


def test_more_latent_dimensions_fit_better_and_one_demo_direction_is_exact(demo) -> None:
    t, y, dmp = demo
    errs = [fit_dmp_pca(dmp, t, y, m).residual_rms for m in (1, 5, 20, 40)]
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(errs))
    # math.md: with Omega = w*/|w*| (one direction) the restricted fit is the LS fit
    w_star = dmp.weights
    red = ReducedDMP(dmp, (w_star / np.linalg.norm(w_star))[:, None],
                     np.array([np.linalg.norm(w_star)]))
    np.testing.assert_allclose(red.dmp.weights, w_star, atol=1e-12)


def test_reduced_dmp_rolls_out_like_a_dmp_and_exposes_the_latent(demo) -> None:
    t, y, dmp = demo
    red = fit_dmp_pca(dmp, t, y, 5).reduced
    plain = dmp.with_weights(red.dmp.weights)
    a, b = red.rollout(n_steps=100), plain.rollout(n_steps=100)
    np.testing.assert_allclose(a.y, b.y)
    goal = y[-1] + 0.2
    np.testing.assert_allclose(red.rollout(goal=goal).y, plain.rollout(goal=goal).y)
    other = red.with_latent(red.latent + np.array([1.0, 0, 0, 0, 0]))
    assert other.n_latent == 5 and other.latent[0] == pytest.approx(red.latent[0] + 1.0)
    np.testing.assert_allclose(other.dmp.weights - red.dmp.weights, red.projection[:, 0],
                               atol=1e-10)
    batch = red.weights_from_latent(np.stack([red.latent, other.latent]))
    np.testing.assert_allclose(batch, np.stack([red.dmp.weights, other.dmp.weights]))
    assert not red.latent.flags.writeable
    with pytest.raises(InvalidInputError, match="latent"):
        red.with_latent(np.ones(4))


def test_explained_variance_selects_the_size_from_its_table(demo) -> None:
    t, y, dmp = demo
    res = fit_dmp_pca(dmp, t, y, 1)
    choice = select_latent_size_pca(res.singular_values[: res.rank], threshold=0.99)
    cum = np.array([r.cumulative for r in choice.rows])
    assert cum[choice.n_latent - 1] >= 0.99 > (cum[choice.n_latent - 2] if choice.n_latent > 1
                                                 else -1)
    assert len(choice.rows) == res.rank and choice.criterion == "explained_variance"
    assert fit_dmp_pca(dmp, t, y, choice.n_latent).reduced.n_latent == choice.n_latent
    with pytest.raises(InvalidInputError, match="threshold"):
        select_latent_size_pca(res.singular_values, threshold=1.5)


def test_bad_dmp_input(demo) -> None:
    t, y, dmp = demo
    with pytest.raises(InvalidInputError, match="n_latent"):
        fit_dmp_pca(dmp, t, y, 0)
    bad = y.copy()
    bad[5, 2] = np.nan
    with pytest.raises(InvalidInputError):
        fit_dmp_pca(dmp, t, bad, 2)
    with pytest.raises(InvalidInputError, match="dmp"):
        fit_dmp_pca("not a dmp", t, y, 2)  # type: ignore[arg-type]
