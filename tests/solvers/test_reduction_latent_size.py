"""Latent-size selection for the reduction EM (BIC and held-out log-likelihood)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.reduction import (
    compute_log_likelihood,
    fit_reduced_promp,
    select_latent_size_em,
)
from promplan.solvers.reduction.latent_size import count_free_parameters

from .test_reduction_em import random_model, sample_demos


@pytest.fixture(scope="module")
def planted() -> tuple[GaussianBasis, list[np.ndarray]]:
    rng = np.random.default_rng(21)
    basis = GaussianBasis(6)
    truth = random_model(rng, 3, 6, 2)
    truth = truth._replace(noise_cov=0.1 * truth.noise_cov)
    return basis, sample_demos(rng, basis, truth, [25] * 60)


def test_bic_picks_the_planted_size_and_returns_its_table(planted) -> None:
    basis, demos = planted
    choice = select_latent_size_em(demos, [1, 2, 3, 4], basis=basis, tol=1e-9, max_iter=2000)
    assert choice.n_latent == 2 and choice.criterion == "bic"
    assert [r.n_latent for r in choice.rows] == [1, 2, 3, 4]
    for row in choice.rows:
        fit = fit_reduced_promp(demos, row.n_latent, basis=basis, tol=1e-9, max_iter=2000)
        assert row.log_likelihood == pytest.approx(fit.log_likelihood[-1], rel=1e-12)
        k = count_free_parameters("parameter", row.n_latent, 3, 6)
        assert row.n_free_params == k
        assert row.bic == pytest.approx(-2 * row.log_likelihood + k * np.log(60))
        assert np.isnan(row.heldout)
    # training L grows with the size; BIC pays for it
    lls = [r.log_likelihood for r in choice.rows]
    assert lls[1] > lls[0] and lls[3] >= lls[2] - 1e-6 * abs(lls[2])
    # rescaling every weight changes nothing
    again = select_latent_size_em(demos, [1, 2, 3], basis=basis, weights=np.full(60, 3.0),
                                  tol=1e-9, max_iter=2000)
    for a, b in zip(again.rows, choice.rows[:3], strict=True):
        assert a.bic == pytest.approx(b.bic, rel=1e-8)


def test_heldout_log_likelihood_is_cross_validated(planted) -> None:
    basis, demos = planted
    choice = select_latent_size_em(demos, [1, 2, 3], criterion="heldout", basis=basis,
                                   n_folds=3, seed=1, tol=1e-8)
    held = {r.n_latent: r.heldout for r in choice.rows}
    assert choice.n_latent == max(held, key=held.__getitem__)
    assert held[2] > held[1] + 1.0  # the second latent dimension is real
    assert choice.n_latent >= 2
    # recompute the 3 folds by hand for size 2
    perm = np.random.default_rng(1).permutation(60)
    total = 0.0
    for test in np.array_split(perm, 3):
        train = np.setdiff1d(np.arange(60), test)
        fit = fit_reduced_promp([demos[i] for i in train], 2, basis=basis, tol=1e-8)
        total += compute_log_likelihood(fit.promp, [demos[i] for i in np.sort(test)]).sum()
    assert held[2] == pytest.approx(total / 60, rel=1e-10)


def test_joint_kind_and_bad_arguments(planted) -> None:
    basis, demos = planted
    joint = select_latent_size_em(demos, [1, 3], kind="joint", basis=basis, max_iter=50)
    assert {r.n_latent for r in joint.rows} == {1, 3}
    assert joint.rows[0].n_free_params == count_free_parameters("joint", 1, 3, 6)
    with pytest.raises(InvalidInputError, match="criterion"):
        select_latent_size_em(demos, [1], criterion="aic", basis=basis)
    with pytest.raises(InvalidInputError, match="kind"):
        select_latent_size_em(demos, [1], kind="task", basis=basis)
    with pytest.raises(InvalidInputError, match="sizes"):
        select_latent_size_em(demos, [], basis=basis)
    with pytest.raises(InvalidInputError, match="n_folds"):
        select_latent_size_em(demos, [1], criterion="heldout", n_folds=1, basis=basis)


@pytest.mark.parametrize("kind, sizes, limit", [("parameter", [2, 50], 10), ("joint", [1, 3], 2)])
def test_every_candidate_size_is_checked_before_any_fit(kind: str, sizes: list[int],
                                                        limit: int) -> None:
    """QA C t30: the error named n_latent (not an argument here), after fitting the
    earlier sizes; a deadline that has already passed shows that no fit runs first."""
    from promplan.deadline import Deadline
    from promplan.solvers.reduction import LatentSizeError

    rng = np.random.default_rng(1)
    demos = [np.sin(np.linspace(0, 3, 20))[:, None] * (1 + 0.1 * rng.standard_normal(2))
             for _ in range(5)]
    with pytest.raises(LatentSizeError, match=r"sizes\[1\]") as info:
        select_latent_size_em(demos, sizes, kind=kind, basis=5, max_iter=5,
                              deadline=Deadline.after(-1.0))
    assert info.value.argument == "sizes[1]"
    assert (info.value.requested, info.value.limit) == (sizes[1], limit)
    assert f"[1, {limit}]" in str(info.value)
