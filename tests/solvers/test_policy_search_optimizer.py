"""The ask/tell optimiser: learning tests that must converge, history, collapse detection."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.solvers.policy_search import (
    EntropyCollapseError,
    EntropyCollapseWarning,
    PolicySearchOptimizer,
)

M = 10
_RNG = np.random.default_rng(42)
TARGET = _RNG.uniform(-2, 2, size=M)
CURV = np.linspace(0.5, 2.0, M)
OPTIMUM = 10.0


def quadratic(theta: np.ndarray) -> np.ndarray:
    d = theta - TARGET
    return OPTIMUM - np.sum(CURV * d * d, axis=1)


def test_reps_kl_bounded_reaches_one_percent_of_optimum_in_10d() -> None:
    opt = PolicySearchOptimizer(np.zeros(M), np.eye(M), method="reps", update="kl_bounded",
                                epsilon=1.0, kl_bound=0.5, n_samples=60, seed=0)
    hist = opt.run(quadratic, 40)
    final = quadratic(opt.mean[None])[0]
    start = quadratic(np.zeros((1, M)))[0]
    assert OPTIMUM - start > 100 * 0.01 * OPTIMUM      # starts 100x further off
    assert final >= 0.99 * OPTIMUM
    assert all(h.gaussian_kl <= 0.5 + 1e-6 for h in hist)
    assert all(abs(h.sample_kl - 1.0) < 1e-6 for h in hist if h.status == "optimal")


def test_pi2_cma_cuts_the_regret_tenfold_in_10d() -> None:
    # PI2-CMA has no step-size control: it may stall short of 1% (docs/policy_search.md)
    opt = PolicySearchOptimizer(np.zeros(M), np.eye(M), method="pi2_cma", h=10.0,
                                n_samples=60, seed=1, on_collapse="ignore")
    opt.run(quadratic, 40)
    start = OPTIMUM - quadratic(np.zeros((1, M)))[0]
    assert OPTIMUM - quadratic(opt.mean[None])[0] <= 0.1 * start


def test_seeded_runs_are_reproducible_and_history_is_complete() -> None:
    runs = []
    for _ in range(2):
        opt = PolicySearchOptimizer(np.zeros(M), np.eye(M), epsilon=0.5, n_samples=20, seed=7)
        runs.append(opt.run(quadratic, 5))
    assert runs[0] == runs[1]
    hist = runs[0]
    assert [h.iteration for h in hist] == [1, 2, 3, 4, 5]
    best = -np.inf
    for h in hist:
        best = max(best, h.max_return)
        assert h.best_return == best
        assert h.n_rollouts == 20 and h.eta > 0
        assert np.isfinite(h.gaussian_kl) and np.isfinite(h.entropy)


def test_plain_ml_update_collapses_and_is_reported() -> None:
    opt = PolicySearchOptimizer(np.zeros(M), np.eye(M), epsilon=1.0, n_samples=15, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        opt.run(quadratic, 40)
    assert opt.collapsed
    assert any(issubclass(w.category, EntropyCollapseWarning) for w in caught)
    assert opt.history[-1].collapsed
    assert opt.history[-1].entropy < opt.history[0].entropy
    strict = PolicySearchOptimizer(np.zeros(M), np.eye(M), epsilon=1.0, n_samples=15, seed=0,
                                   on_collapse="raise")
    with pytest.raises(EntropyCollapseError):
        strict.run(quadratic, 40)


def test_latent_space_with_projection_and_reuse() -> None:
    rng = np.random.default_rng(3)
    omega = np.linalg.qr(rng.normal(size=(M, 3)))[0]
    offset = 0.1 * rng.normal(size=M)
    opt = PolicySearchOptimizer(np.zeros(3), np.eye(3), projection=omega, offset=offset,
                                update="kl_bounded", reuse=3, n_samples=12, seed=2)
    v = opt.ask()
    np.testing.assert_allclose(opt.to_weights(v), v @ omega.T + offset)
    for _ in range(15):
        v = opt.ask()
        opt.tell(v, quadratic(opt.to_weights(v)))
    assert opt.history[-1].n_rollouts == 36
    # the best reachable point in the subspace (least squares in the CURV metric)
    a = omega * np.sqrt(CURV)[:, None]
    v_star = np.linalg.lstsq(a, np.sqrt(CURV) * (TARGET - offset), rcond=None)[0]
    best = quadratic(opt.to_weights(v_star[None]))[0]
    assert quadratic(opt.to_weights(opt.mean[None]))[0] > best - 0.1 * (best - quadratic(
        opt.to_weights(np.zeros((1, 3))))[0])


@pytest.mark.parametrize("method", ["dual_reps", "pi2"])
def test_other_methods_improve(method: str) -> None:
    opt = PolicySearchOptimizer(np.zeros(M), np.eye(M), method=method, n_samples=30, seed=4,
                                good_fraction=0.2 if method == "dual_reps" else None,
                                epsilon_good=2.0, on_collapse="ignore")
    hist = opt.run(quadratic, 10)
    assert hist[-1].mean_return > hist[0].mean_return + 10


def test_optimizer_validation() -> None:
    with pytest.raises(InvalidInputError, match="method"):
        PolicySearchOptimizer(np.zeros(2), np.eye(2), method="cma")
    with pytest.raises(InvalidInputError, match="cov"):
        PolicySearchOptimizer(np.zeros(2), np.eye(3))
    opt = PolicySearchOptimizer(np.zeros(2), np.eye(2), seed=0)
    with pytest.raises(InvalidInputError, match="returns"):
        opt.tell(opt.ask(4), [1.0, np.nan, 0.0, 1.0])


def test_contextual_optimizer_learns_a_linear_context_map() -> None:
    from promplan.solvers.policy_search import ContextualPolicySearchOptimizer

    gain_true = np.array([[1.0, -0.5], [0.3, 0.8], [0.0, 1.2]])       # (M=3, n_s=2)
    bias = np.array([0.5, -0.2, 0.1])

    def ret(s: np.ndarray, th: np.ndarray) -> np.ndarray:
        return -np.sum((th - (s @ gain_true.T + bias)) ** 2, axis=1)

    rng = np.random.default_rng(1)
    opt = ContextualPolicySearchOptimizer(np.zeros(3), np.eye(3), n_contexts=2, epsilon=0.5,
                                          seed=1, on_collapse="ignore")
    test_s = rng.uniform(-1, 1, size=(200, 2))
    start = float(np.mean(ret(test_s, opt.mean(test_s))))
    for _ in range(60):
        s = rng.uniform(-1, 1, size=(40, 2))
        theta = opt.ask(s)
        rec = opt.tell(s, theta, ret(s, theta))
        assert rec.sample_kl == pytest.approx(0.5, abs=1e-6) and np.isfinite(rec.gaussian_kl)
    assert start < -1.0
    assert float(np.mean(ret(test_s, opt.mean(test_s)))) > -1e-3
    np.testing.assert_allclose(opt.policy.gain, np.vstack([bias, gain_true.T]), atol=0.05)
    with pytest.raises(InvalidInputError, match="gain"):
        ContextualPolicySearchOptimizer(np.zeros(3), np.eye(3), n_contexts=2,
                                        features=lambda s: s)
