"""What one ``tell`` does at the edges: all weight on one rollout, an entropy collapse
raised (the optimizer unchanged, the step kept in the error), and the sample KL of the
weights actually used with reuse."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.solvers.policy_search import (
    ContextualPolicySearchOptimizer,
    ContextualUpdateRecord,
    EntropyCollapseError,
    GaussianUpdate,
    LinearGaussianPolicy,
    PolicySearchOptimizer,
    UpdateRecord,
    kl_bounded_update,
    pi2_weights,
    solve_reps,
    weighted_ml_update,
)
from promplan.solvers.policy_search.importance import RolloutBuffer
from promplan.solvers.policy_search.updates import gaussian_entropy


def _quadratic(theta: np.ndarray) -> np.ndarray:
    return -np.sum((theta - 1.0) ** 2, axis=1)


# ------------------------------------------------------ all weight on one rollout
@pytest.mark.parametrize("update", ["ml", "kl_bounded"])
def test_greedy_reps_step_is_skipped_and_said(update: str) -> None:
    # QA: epsilon = 3 > log 14 made tell raise "invalid weights" (none were passed)
    opt = PolicySearchOptimizer(np.zeros(3), np.eye(3), epsilon=3.0, update=update, seed=0)
    theta = opt.ask()
    assert opt.n_samples == 14 and np.log(14) < 3.0
    rec = opt.tell(theta, _quadratic(theta))
    assert rec.status == "skipped_single_weight"
    np.testing.assert_array_equal(opt.mean, np.zeros(3))
    np.testing.assert_array_equal(opt.cov, np.eye(3))
    assert rec.gaussian_kl == 0.0 and rec.gaussian_kl_reverse == 0.0
    assert rec.effective_sample_size == 1.0 and rec.eta == 0.0
    assert rec.entropy == pytest.approx(gaussian_entropy(np.eye(3)))
    assert rec.sample_kl == pytest.approx(np.log(14))
    assert opt.best_params is not None and len(opt.history) == 1
    # the contextual optimizer says the same for the same situation
    copt = ContextualPolicySearchOptimizer(np.zeros(3), np.eye(3), n_contexts=1, epsilon=3.0,
                                           seed=0)
    s = np.full((14, 1), 0.5)
    crec = copt.tell(s, theta, _quadratic(theta))
    assert crec.status == rec.status


def test_reverse_kl_bounded_update_accepts_one_rollout() -> None:
    rng = np.random.default_rng(0)
    mu0 = np.array([0.5, -1.0, 0.0])
    a = rng.normal(size=(3, 3))
    s0 = a @ a.T + 0.5 * np.eye(3)
    theta = rng.multivariate_normal(mu0, s0, size=14)
    p = solve_reps(_quadratic(theta), 3.0).weights
    assert np.count_nonzero(p) == 1
    up = kl_bounded_update(theta, p, mu0, s0, 0.5, divergence="reverse")
    best = theta[np.argmax(p)]
    nu = up.nu
    delta = best - mu0
    assert nu > 0 and up.kl_reverse == pytest.approx(0.5, rel=1e-8)
    np.testing.assert_allclose(up.mean, (best + nu * mu0) / (1 + nu), rtol=1e-12)
    np.testing.assert_allclose(
        up.cov, (nu * s0 + nu / (1 + nu) * np.outer(delta, delta)) / (1 + nu), rtol=1e-10)
    assert np.linalg.eigvalsh(up.cov).min() > 0
    # it is the limit of two-rollout weights putting vanishing mass on a second one
    q = p.copy()
    q[np.argmin(p)] = 1e-9
    near = kl_bounded_update(theta, q, mu0, s0, 0.5, divergence="reverse")
    np.testing.assert_allclose(near.mean, up.mean, atol=1e-6)
    np.testing.assert_allclose(near.cov, up.cov, atol=1e-6)
    # the forward surrogate and the plain ML update need two rollouts: the caller's weights
    for f in (lambda: kl_bounded_update(theta, p, mu0, s0, 0.5),
              lambda: weighted_ml_update(theta, p)):
        with pytest.raises(InvalidInputError, match=r"weights.*reverse"):
            f()


# --------------------------------------------------------- atomic entropy collapse
def _state(opt: PolicySearchOptimizer) -> tuple:  # type: ignore[type-arg]
    return (opt.mean.copy(), opt.cov.copy(), opt.history, opt.collapsed,
            None if opt.best_params is None else opt.best_params.copy(),
            opt._buffer)


def test_raised_entropy_collapse_leaves_the_optimizer_unchanged() -> None:
    # QA: mean/cov were replaced and no record appended before the raise
    kw = {"epsilon": 1.0, "n_samples": 8, "collapse_ratio": 0.5}
    opt = PolicySearchOptimizer(np.zeros(3), np.eye(3), seed=0, on_collapse="raise", **kw)
    twin = PolicySearchOptimizer(np.zeros(3), np.eye(3), seed=0, on_collapse="ignore", **kw)
    theta = opt.ask()
    twin.ask()
    before = _state(opt)
    with pytest.raises(EntropyCollapseError) as info:
        opt.tell(theta, _quadratic(theta))
    after = _state(opt)
    for b, a in zip(before[:2], after[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    assert after[2:5] == (before[2], before[3], None) and after[5] is before[5]
    # the error keeps the proposed step: what the non-raising twin applies
    rec = twin.tell(theta, _quadratic(theta))
    assert isinstance(info.value.update, GaussianUpdate)
    assert isinstance(info.value.record, UpdateRecord)
    np.testing.assert_array_equal(info.value.update.mean, twin.mean)
    np.testing.assert_array_equal(info.value.update.cov, twin.cov)
    assert info.value.record == rec and rec.collapsed
    # the caller may go on: the same data raises again, other options apply it
    with pytest.raises(EntropyCollapseError):
        opt.tell(theta, _quadratic(theta))
    assert len(opt.history) == 0


def test_contextual_raised_collapse_keeps_the_policy() -> None:
    copt = ContextualPolicySearchOptimizer(np.zeros(2), np.eye(2), n_contexts=1, epsilon=1.0,
                                           seed=0, on_collapse="raise", collapse_ratio=0.9)
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, size=(8, 1))
    theta = copt.ask(s)
    policy = copt.policy
    with pytest.raises(EntropyCollapseError) as info:
        copt.tell(s, theta, _quadratic(theta))
    assert copt.policy is policy and copt.history == () and not copt.collapsed
    assert info.value.record.collapsed
    assert info.value.update.cov.shape == (2, 2)
    # docs/policy_search.md: the contextual optimizer's rejected step is a policy
    assert isinstance(info.value.update, LinearGaussianPolicy)
    assert isinstance(info.value.record, ContextualUpdateRecord)


def test_warned_collapse_still_applies_the_step() -> None:
    opt = PolicySearchOptimizer(np.zeros(3), np.eye(3), epsilon=1.0, n_samples=8, seed=0,
                                collapse_ratio=0.5)
    theta = opt.ask()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = opt.tell(theta, _quadratic(theta))
    assert rec.collapsed and opt.collapsed and len(opt.history) == 1 and caught
    assert caught[0].filename == __file__                 # points at the caller's tell


# ------------------------------------------------------------- sample KL with reuse
@pytest.mark.parametrize("method", ["pi2", "pi2_cma", "reps"])
def test_record_sample_kl_is_that_of_the_weights_used(method: str) -> None:
    # QA: PI2 with reuse reported KL(PI2 weights || uniform), 0.2725 against 0.1793
    opt = PolicySearchOptimizer(np.zeros(3), np.eye(3), method=method, reuse=3, seed=0,
                                n_samples=15, on_collapse="ignore")
    buffer = RolloutBuffer(3)
    for _ in range(3):
        m0, c0 = opt.mean, opt.cov
        th = opt.ask()
        f = -np.sum((th - 0.5) ** 2, axis=1)
        rec = opt.tell(th, f)
        buffer = buffer.add(th, f, m0, c0)
    iw = np.array(buffer.importance_weights(m0, c0).weights)
    q = iw / iw.sum()
    if method == "reps":
        p = np.array(solve_reps(buffer.returns, 0.5, importance_weights=iw).weights)
    else:
        w = np.array(pi2_weights(-buffer.returns).weights)
        p = w * iw / np.sum(w * iw)
    m = p > 0
    assert rec.n_rollouts == 45
    assert rec.sample_kl == pytest.approx(float(np.sum(p[m] * np.log(p[m] / q[m]))),
                                          rel=1e-9)
