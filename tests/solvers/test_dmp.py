from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan import InvalidInputError
from promplan.solvers.dmp import DMP, expm2


def rest_to_rest(n: int = 200, tau: float = 1.0):
    t = np.linspace(0.0, tau, n)
    u = t / tau
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    y = np.stack([mj + 0.3 * np.sin(np.pi * u) ** 2,
                  -0.5 * mj + 0.2 * np.sin(2 * np.pi * u) * np.sin(np.pi * u) ** 2], 1)
    return t, y


def test_dmp_reproduces_its_demonstration_and_reaches_goal() -> None:
    t, y = rest_to_rest(200, tau=2.0)
    dmp = DMP.fit(y, t, 30)
    assert dmp.tau == pytest.approx(2.0)
    np.testing.assert_array_equal(dmp.y0, y[0])
    np.testing.assert_array_equal(dmp.goal, y[-1])
    r = dmp.rollout(n_steps=200)
    np.testing.assert_allclose(r.t, t, atol=1e-12)
    assert np.abs(r.y - y).max() < 1e-3
    # the velocity and acceleration of the roll-out are consistent with its positions
    np.testing.assert_allclose(np.gradient(r.y, r.t, axis=0)[1:-1], r.yd[1:-1], atol=2e-3)
    np.testing.assert_allclose(np.gradient(r.yd, r.t, axis=0)[2:-2], r.ydd[2:-2], atol=2e-2)
    # held longer, it settles on a new goal
    goal = np.array([2.0, -1.0])
    r = dmp.rollout(dt=0.01, goal=goal, tau=2.0, n_steps=601)
    np.testing.assert_allclose(r.y[-1], goal, atol=1e-4)
    np.testing.assert_allclose(r.yd[-1], 0.0, atol=1e-3)
    np.testing.assert_allclose(r.phase, np.exp(-dmp.alpha_x * r.t / 2.0))


def test_integration_is_accurate_against_fine_rk4() -> None:
    t, y = rest_to_rest(100)
    dmp = DMP.fit(y, t, 20)
    coarse = dmp.rollout(n_steps=101, goal=[0.5, 0.5], y0=[0.1, 0.0], yd0=[1.0, -1.0])
    # the callable-coupling path is RK4; zero coupling on a fine grid is the reference
    fine = dmp.rollout(n_steps=4001, goal=[0.5, 0.5], y0=[0.1, 0.0], yd0=[1.0, -1.0],
                       coupling=lambda t, y, yd: np.zeros(2))
    np.testing.assert_allclose(coarse.y, fine.y[::40], atol=1e-6)
    np.testing.assert_allclose(coarse.yd, fine.yd[::40], atol=1e-5)


def test_expm2_matches_series() -> None:
    rng = np.random.default_rng(0)
    for m in [np.array([[0.0, 1.0], [-156.25, -25.0]]) * 0.01,   # critically damped
              np.array([[0.0, 1.0], [-400.0, -25.0]]) * 0.01,    # under-damped
              np.array([[0.0, 1.0], [-50.0, -25.0]]) * 0.01,     # over-damped
              rng.standard_normal((2, 2))]:
        ref = np.eye(2)
        term = np.eye(2)
        for k in range(1, 30):
            term = term @ m / k
            ref = ref + term
        np.testing.assert_allclose(expm2(m), ref, atol=1e-13)


def test_temporal_scaling_keeps_the_shape() -> None:
    t, y = rest_to_rest(100)
    dmp = DMP.fit(y, t, 20)
    a = dmp.rollout(n_steps=100)
    b = dmp.rollout(n_steps=100, tau=3.0)
    np.testing.assert_allclose(b.t, 3.0 * a.t)
    np.testing.assert_allclose(b.y, a.y, atol=1e-9)
    np.testing.assert_allclose(b.yd, a.yd / 3.0, atol=1e-9)


def test_goal_moved_closer_does_not_overshoot() -> None:
    t, y = rest_to_rest(200)
    dmp = DMP.fit(y[:, :1], t, 25)  # 0 -> 1 with a 0.3 bump
    for goal in (0.5, 0.1, 0.01, 0.0):
        r = dmp.rollout(n_steps=200, goal=[goal])
        demo_excursion = y[:, 0].max() - y[0, 0]
        # the shape scales with the amplitude (ratio rule), up to the regularised ratio
        assert r.y.max() <= max(goal, 0.0) + (goal + 0.15) * demo_excursion
        assert r.y.min() >= -0.05
        assert abs(r.y[-1, 0] - goal) < 1e-2


def test_ratio_rule_is_robust_when_demo_returns_near_its_start() -> None:
    t = np.linspace(0, 1, 200)
    y = (0.5 * np.sin(np.pi * t) ** 2 + 1e-3 * (10 * t**3 - 15 * t**4 + 6 * t**5))[:, None]
    robust = DMP.fit(y, t, 25)
    classic = DMP.fit(y, t, 25, goal_scaling="classic")
    none = DMP.fit(y, t, 25, goal_scaling="none")
    goal = [0.3]
    r_c = classic.rollout(n_steps=200, goal=goal)
    r_r = robust.rollout(n_steps=200, goal=goal)
    r_n = none.rollout(n_steps=200, goal=goal)
    # classic (g - y0) scaling multiplies the bump by 300: wild overshoot
    assert np.abs(r_c.y).max() > 10.0
    # the regularised ratio tends to 1: the bump is replayed, bounded by demo + goal shift
    assert np.abs(r_r.y).max() < 0.5 + 0.3 + 0.1
    assert abs(float(robust.goal_scale(goal=goal)[0]) - 1.0) < 0.15
    np.testing.assert_allclose(robust.goal_scale(), 1.0)
    assert np.abs(r_n.y).max() < 1.0
    for r in (r_r, r_n):
        assert abs(r.y[-1, 0] - 0.3) < 1e-2
    # at the reference goal all rules reproduce the demo
    for d in (robust, classic, none):
        assert np.abs(d.rollout(n_steps=200).y - y).max() < 1e-3


def test_coupling_array_and_callable_agree_and_shift_the_equilibrium() -> None:
    t, y = rest_to_rest(100)
    dmp = DMP.fit(y, t, 20)
    c = np.array([5.0, -2.0])
    n = 301
    arr = dmp.rollout(n_steps=n, tau=1.0, dt=0.01, coupling=np.tile(c, (n, 1)))
    fun = dmp.rollout(n_steps=n, tau=1.0, dt=0.01, coupling=lambda t, y, yd: c)
    np.testing.assert_allclose(arr.y, fun.y, atol=2e-6)  # RK4 error at h = 0.01
    # steady state: alpha_z (beta_z (g - y) - 0) + c = 0
    np.testing.assert_allclose(arr.y[-1], dmp.goal + c / (dmp.alpha_z * dmp.beta_z), atol=1e-4)
    # a state-dependent coupling (extra damping) is integrated too
    damp = dmp.rollout(n_steps=n, dt=0.01, coupling=lambda t, y, yd: -5.0 * yd)
    assert np.isfinite(damp.y).all() and np.abs(damp.y[-1] - dmp.goal).max() < 1e-2


def test_forcing_features_are_consistent_with_the_fit() -> None:
    t, y = rest_to_rest(150)
    dmp = DMP.fit(y, t, 30)
    phase, f = dmp.compute_forcing_term(t, y)
    np.testing.assert_allclose(phase, np.exp(-dmp.alpha_x * t / dmp.tau))
    a = dmp.forcing_features(phase)
    assert a.shape == (150, 30)
    w = dmp.weights.reshape(2, 30)
    # the weights are the least-squares solution of f ~ W a
    lsq = np.linalg.lstsq(a, f, rcond=None)[0].T
    np.testing.assert_allclose(a @ w.T, a @ lsq.T, atol=1e-3 * np.abs(f).max())
    # the roll-out's acceleration satisfies the transformation system with f = W a
    r = dmp.rollout(n_steps=150)
    f_roll = (dmp.tau**2 * r.ydd
              - dmp.alpha_z * (dmp.beta_z * (dmp.goal - r.y) - dmp.tau * r.yd))
    np.testing.assert_allclose(f_roll, dmp.forcing_features(r.phase) @ w.T, atol=1e-8)
    # with_weights replaces the weights only
    z = dmp.with_weights(np.zeros(60))
    np.testing.assert_allclose(z.rollout(n_steps=50).y[-1], dmp.goal, atol=0.05)
    assert z.tau == dmp.tau and z is not dmp


def test_serialisation_round_trip() -> None:
    t, y = rest_to_rest(80)
    dmp = DMP.fit(y, t, 12, goal_scaling="none")
    q = DMP.from_dict(json.loads(json.dumps(dmp.to_dict())))
    np.testing.assert_array_equal(q.weights, dmp.weights)
    assert q.goal_scaling == "none" and q.alpha_x == dmp.alpha_x
    np.testing.assert_array_equal(q.rollout(n_steps=30).y, dmp.rollout(n_steps=30).y)
    with pytest.raises(InvalidInputError, match="data"):
        DMP.from_dict({"n_dofs": 2})


def test_bad_input_is_rejected() -> None:
    t, y = rest_to_rest(50)
    bad_y = y.copy()
    bad_y[3, 1] = np.nan
    cases = [
        (lambda: DMP.fit(bad_y, t), "y"),
        (lambda: DMP.fit(y, t[::-1]), "t"),
        (lambda: DMP.fit(y, t[:-1]), "t"),
        (lambda: DMP.fit(y[:2], t[:2]), "y"),
        (lambda: DMP.fit(y, -0.1), "dt"),
        (lambda: DMP.fit(y, t, 0), "n_basis"),
        (lambda: DMP.fit(y, t, alpha_z=-1.0), "alpha_z"),
        (lambda: DMP.fit(y, t, goal_scaling="linear"), "goal_scaling"),
    ]
    dmp = DMP.fit(y, t, 10)
    cases += [
        (lambda: dmp.rollout(goal=[1.0]), "goal"),
        (lambda: dmp.rollout(y0=[np.inf, 0.0]), "y0"),
        (lambda: dmp.rollout(n_steps=1), "n_steps"),
        (lambda: dmp.rollout(tau=0.0), "tau"),
        (lambda: dmp.rollout(dt=-0.01), "dt"),
        (lambda: dmp.rollout(n_steps=10, coupling=np.zeros((9, 2))), "coupling"),
        (lambda: dmp.rollout(n_steps=10, coupling=lambda t, y, yd: np.zeros(3)), "coupling"),
        (lambda: dmp.forcing_features([1.2]), "phase"),
        (lambda: dmp.compute_forcing_term(t, y[:, :1]), "y"),
        (lambda: dmp.with_weights(np.zeros(3)), "weights"),
    ]
    for fn, field in cases:
        with pytest.raises(InvalidInputError, match=field):
            fn()


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 4), st.floats(0.5, 3.0), st.integers(80, 300), st.integers(0, 2**31))
def test_fit_and_rollout_reproduce_random_rest_to_rest_demos(d: int, tau: float, n: int,
                                                             seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, tau, n)
    u = t / tau
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5
    start, goal = rng.uniform(-1, 1, d), rng.uniform(-1, 1, d)
    bump = rng.uniform(-0.5, 0.5, d)
    y = start + np.outer(mj, goal - start) + np.outer(np.sin(np.pi * u) ** 2, bump)
    dmp = DMP.fit(y, t, 30)
    r = dmp.rollout(n_steps=n)
    scale = 1.0 + np.abs(y).max()
    assert np.abs(r.y - y).max() < 3e-3 * scale
    # a new start and goal: it converges to the goal with the regularised ratio rule
    g2 = rng.uniform(-1, 1, d)
    r2 = dmp.rollout(n_steps=3 * n, dt=1.5 * tau / (n - 1), goal=g2, y0=start)
    np.testing.assert_allclose(r2.y[-1], g2, atol=1e-3 * scale)
    assert np.isfinite(r2.ydd).all()


def test_default_rollout_uses_the_demo_sampling() -> None:
    t, y = rest_to_rest(137, tau=2.0)
    dmp = DMP.fit(y, t, 25)
    r = dmp.rollout()
    assert dmp.n_steps == 137 and r.y.shape == (137, 2)
    np.testing.assert_allclose(r.t, t, atol=1e-12)
    assert DMP.from_dict(dmp.to_dict()).n_steps == 137


def test_ridge_zero_with_fewer_samples_than_basis_functions_gives_least_norm_weights() -> None:
    # ridge=0 is allowed; a singular Gram matrix used to raise numpy's LinAlgError
    t = np.linspace(0, 1, 5)
    y = np.random.default_rng(0).normal(size=(5, 1))
    dmp = DMP.fit(y, t, 30, ridge=0.0)
    phase, f = dmp.compute_forcing_term(t, y)
    a = dmp.forcing_features(phase)
    np.testing.assert_allclose(dmp.weights, np.linalg.lstsq(a, f, rcond=None)[0].T.ravel(),
                               rtol=1e-8, atol=1e-10 * np.abs(dmp.weights).max())
    np.testing.assert_allclose(a @ dmp.weights, f.ravel(), atol=1e-8 * np.abs(f).max())
