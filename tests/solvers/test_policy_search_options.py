"""Option validation of the policy-search API: every bad option raises
InvalidInputError naming it (never a raw numpy/scipy error, NaN or a silent result)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.solvers.policy_search import (
    PolicySearchOptimizer,
    fit_linear_gaussian_policy,
    kl_bounded_update,
    pi2_cma_update,
    reps_dual,
    reps_weights,
    solve_contextual_reps,
    solve_dual_reps,
    solve_reps,
    weighted_ml_update,
)

R = np.array([0.0, 1.0, 2.0])
TH = np.random.default_rng(1).normal(size=(20, 2))
W = np.ones(20)


def _opt(**kw: Any) -> PolicySearchOptimizer:
    return PolicySearchOptimizer(np.zeros(2), np.eye(2), **kw)


BAD: list[tuple[str, Callable[[], object]]] = [
    ("eta", lambda: reps_weights(R, -1.0)),
    ("eta", lambda: reps_weights(R, 0.0)),
    ("eta", lambda: reps_weights(R, float("nan"))),
    ("eta", lambda: reps_dual(0.0, R, 0.5)),
    ("eta", lambda: reps_dual(-2.0, R, 0.5)),
    ("max_iter", lambda: solve_reps(R, 0.5, max_iter=0)),
    ("max_iter", lambda: solve_reps(R, 0.5, max_iter="a")),
    ("tol", lambda: solve_reps(R, 0.5, tol=float("nan"))),
    ("tol", lambda: solve_reps(R, 0.5, tol=0.0)),
    ("tol", lambda: solve_contextual_reps(R, np.c_[R], 0.5, tol=-1.0)),
    ("max_iter", lambda: solve_contextual_reps(R, np.c_[R], 0.5, max_iter=0)),
    ("max_iter", lambda: solve_dual_reps(R, 0.5, np.zeros(3), 0.0, max_iter=1.5)),
    ("tol", lambda: solve_dual_reps(R, 0.5, np.zeros(3), 0.0, tol=float("inf"))),
    ("rtol", lambda: kl_bounded_update(TH, W, np.zeros(2), np.eye(2), 0.01, rtol=0)),
    ("floor", lambda: kl_bounded_update(TH, W, np.zeros(2), np.eye(2), 0.01, floor=0.0)),
    ("floor", lambda: weighted_ml_update(TH, W, floor=0.0)),
    ("floor", lambda: pi2_cma_update(TH, W, np.zeros(2), floor=-1.0)),
    ("floor", lambda: pi2_cma_update(TH, W, np.zeros(2), floor=0.0)),
    ("floor", lambda: fit_linear_gaussian_policy(np.ones((20, 1)), TH, W, floor=-1.0)),
    ("floor", lambda: fit_linear_gaussian_policy(np.ones((20, 1)), TH, W, floor=2.0)),
    ("bad_fraction", lambda: _opt(bad_fraction=2.0)),
    ("bad_fraction", lambda: _opt(bad_fraction=0.0)),
    ("good_fraction", lambda: _opt(good_fraction=1.0, epsilon_good=0.5)),
    ("epsilon_good", lambda: _opt(good_fraction=0.2)),
    ("epsilon_good", lambda: _opt(good_fraction=0.2, epsilon_good=-1.0)),
]


@pytest.mark.parametrize(("argument", "call"), BAD, ids=[f"{a}-{i}" for i, (a, _) in
                                                          enumerate(BAD)])
def test_bad_option_names_itself(argument: str, call: Callable[[], object]) -> None:
    with pytest.raises(InvalidInputError) as info:
        call()
    assert info.value.argument == argument


def test_reps_weights_boundary_values() -> None:
    np.testing.assert_allclose(reps_weights(R, np.inf), 1.0 / 3.0)   # RepsResult of flat R
    res = solve_reps(R, 0.5)
    np.testing.assert_allclose(reps_weights(R, res.eta), res.weights, rtol=1e-12)
    big = reps_weights(np.array([-1e308, 0.0, 1e308]), 1e300)      # no overflow
    assert np.all(np.isfinite(big)) and big[2] == big.max()


def test_floor_rule_is_the_same_for_every_update() -> None:
    # (0, 1]: 0 would allow a singular result; both ends behave alike everywhere
    for floor in (1e-12, 1.0):
        weighted_ml_update(TH, W, floor=floor)
        kl_bounded_update(TH, W, np.zeros(2), np.eye(2), 0.01, floor=floor)
        pi2_cma_update(TH, W, np.zeros(2), floor=floor)
        fit_linear_gaussian_policy(np.ones((20, 1)), TH, W, floor=floor)


def test_valid_dual_reps_options_are_accepted_at_construction() -> None:
    opt = _opt(method="dual_reps", good_fraction=0.2, epsilon_good=0.5, bad_fraction=0.3,
               n_samples=20, seed=0)
    th = opt.ask()
    rec = opt.tell(th, -np.sum(th**2, axis=1))
    assert rec.iteration == 1
    assert _opt(epsilon_good=0.5).epsilon_good == 0.5     # unused without good_fraction
