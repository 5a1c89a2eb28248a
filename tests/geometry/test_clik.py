"""CLIK: pseudoinverses, the filter's claimed properties, convergence, limits, singularity."""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError
from promplan.geometry.clik import (
    METHODS,
    CLIKOptions,
    CLIKSolver,
    compute_pseudoinverse,
    filter_singular_values,
    solve_clik,
    solve_clik_trajectory,
)
from promplan.geometry.kinematics import frame_jacobians, frame_poses, frame_positions
from promplan.geometry.robot import load_robot

ARM = load_robot("arm7")
BIMANUAL = load_robot("bimanual14")


# --- the singular-value filter of math.md ------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(sigma0=st.floats(1e-4, 1.0), nu=st.floats(-2.8, 50.0))
def test_filter_claimed_properties(sigma0: float, nu: float) -> None:
    sigma = np.concatenate(([0.0], np.logspace(-8, 3, 400)))
    hat = filter_singular_values(sigma, sigma0, nu)
    # the closed rational form of the same filter
    rational = (sigma**3 + nu * sigma**2 + 2 * sigma + 2 * sigma0) / (sigma**2 + nu * sigma + 2)
    np.testing.assert_allclose(hat, rational, rtol=1e-9, atol=1e-12)
    assert hat[0] == pytest.approx(sigma0)  # sigma_hat(0) = sigma_0
    assert np.all(hat >= sigma)  # never below sigma
    assert hat[-1] - sigma[-1] < 2 * sigma0 / 1e5  # fades away from singularities
    # bounded condition number: sigma_hat stays away from 0 for every sigma >= 0
    assert hat.min() > 0
    assert hat.min() >= min(sigma0, 1e-3 * sigma0 * 2 / (2 + abs(nu)))


def _monotone_bound(nu: float) -> float:
    """Largest sigma_0 with an increasing filter: min (s^2 + nu s + 2)^2 / (2 (2 s + nu))
    over s >= 0, 2 s + nu > 0 (at s = 0 for nu >= sqrt 2, else at the root s*)."""
    if nu >= np.sqrt(2.0):
        return 2.0 / nu
    s = (np.sqrt(24.0 - 3.0 * nu * nu) - 3.0 * nu) / 6.0
    return float((s * s + nu * s + 2.0) ** 2 / (2.0 * (2.0 * s + nu)))


@settings(max_examples=60, deadline=None)
@given(nu=st.floats(-2.5, 12.0), ratio=st.floats(0.2, 5.0))
def test_filter_is_increasing_exactly_below_its_bound(nu: float, ratio: float) -> None:
    bound = _monotone_bound(nu)
    sigma0 = ratio * bound
    sigma = np.linspace(0.0, 20.0, 200_001)
    rising = bool(np.all(np.diff(filter_singular_values(sigma, sigma0, nu)) >= -1e-15))
    if abs(ratio - 1.0) > 0.02:  # (the grid cannot resolve the boundary itself)
        assert rising == (ratio < 1.0), (nu, sigma0, bound)


def test_filter_monotone_for_small_nu_sigma0() -> None:
    sigma = np.linspace(0, 5, 5001)
    for sigma0, nu in [(0.005, 10.0), (0.05, 10.0), (0.1, 1.5), (0.5, 3.9)]:
        assert nu * sigma0 < 2 and nu >= np.sqrt(2)
        assert np.all(np.diff(filter_singular_values(sigma, sigma0, nu)) > 0)
    # not monotone when nu sigma_0 > 2 (a dip right after 0), nor for nu = 0, sigma_0 = 3
    # although nu sigma_0 = 0 < 2 (the QA's counterexample: it dips to 2.91)
    assert np.any(np.diff(filter_singular_values(sigma, 0.5, 10.0)) < 0)
    hat = filter_singular_values(sigma, 3.0, 0.0)
    assert hat.min() < 2.92 and hat.min() < 3.0


def test_pseudoinverses_match_their_definitions() -> None:
    rng = np.random.default_rng(3)
    J = rng.normal(size=(3, 7))
    plain = compute_pseudoinverse(J, "pinv")
    np.testing.assert_allclose(plain.matrix, np.linalg.pinv(J), atol=1e-12)
    lam = 0.1
    dls = compute_pseudoinverse(J, "dls", damping=lam)
    np.testing.assert_allclose(dls.matrix, J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(3),
                                                                  np.eye(3)), atol=1e-12)
    filt = compute_pseudoinverse(J, "filtered", sigma0=0.2, nu=1.0)
    u, s, vt = np.linalg.svd(J, full_matrices=False)
    np.testing.assert_allclose(filt.matrix, vt.T @ np.diag(1 / filter_singular_values(s, 0.2, 1.0))
                               @ u.T, atol=1e-12)
    for inv in (plain, dls, filt):
        N = inv.null_projector
        np.testing.assert_allclose(J @ N, 0, atol=1e-12)
        np.testing.assert_allclose(N @ N, N, atol=1e-12)
        np.testing.assert_allclose(N, N.T, atol=1e-12)
        assert np.linalg.matrix_rank(N) == 4
    with pytest.raises(InvalidInputError, match="'filtered'"):
        compute_pseudoinverse(J, "svd")


# --- behaviour at a singularity ----------------------------------------------------------------

def _stretched(elbow: float) -> np.ndarray:
    q = np.zeros(7)
    q[3] = elbow
    return q


def test_filtered_condition_bounded_at_singularity_plain_blows_up() -> None:
    """Arm stretched straight up: the radial direction is lost as the elbow angle -> 0."""
    bound = None
    plain_cond, filt_cond, filt_gain = [], [], []
    for elbow in (1e-1, 1e-3, 1e-5, 1e-7, 0.0):
        J = frame_jacobians(ARM, _stretched(elbow)[None])[0, :3]
        sigma = np.linalg.svd(J, compute_uv=False)
        plain_cond.append(compute_pseudoinverse(J, "pinv").condition)
        filt = compute_pseudoinverse(J, "filtered")
        filt_cond.append(filt.condition)
        filt_gain.append(np.linalg.norm(filt.matrix, 2))
        bound = filter_singular_values(sigma[:1])[0] / filter_singular_values(
            np.linspace(0, sigma[0], 10001)).min()
    assert plain_cond[-2] > 1e6 and plain_cond[-1] == np.inf
    assert all(b > a for a, b in itertools.pairwise(plain_cond))
    assert bound is not None and max(filt_cond) <= bound * (1 + 1e-9)
    assert max(filt_gain) <= 1 / 0.005 + 1e-9  # ||J^#|| <= 1 / min sigma_hat


# The filter is increasing for the defaults (sigma0 = 0.005, nu = 10), so min sigma_hat = sigma0,
# and sigma_max <= ||J||_F <= sqrt(7) * 0.955 m (the longest lever arm from the shoulder):
# the condition number of the filtered inverse can never exceed this, singular or not.
FILTER_BOUND = (np.sqrt(7) * 0.955 + 0.005) / 0.005


def test_clik_target_beyond_reach_filtered_stays_bounded() -> None:
    """Pulling straight up past the reach drives the arm into the stretched singularity."""
    reach = frame_positions(ARM, np.zeros((1, 7)))[0, 2]
    target = np.array([0.0, 0.0, reach + 0.05])
    start = np.array([0.0, 0.3, 0.0, -0.6, 0.0, 0.3, 0.0])
    opts = CLIKOptions(method="filtered", max_step=1e9, restarts=0, secondary="none",
                       stall_window=100)
    filt = solve_clik(ARM, target, q0=start, options=opts)
    assert not filt.success
    assert filt.position_error == pytest.approx(0.05, abs=2e-3)
    assert filt.inverse_condition <= FILTER_BOUND
    assert filt.condition > 50  # the best iterate sits near the singularity


def test_clik_started_at_the_singularity() -> None:
    """At q = 0 the arm is a straight line: only x motion of the tip is possible (rank 1).

    Moving the tip inward lies in the lost directions: the plain and damped inverses give
    exactly no motion there (stuck), the filtered inverse keeps a bounded gain 1/sigma0 and
    moves out of the singularity. With the default restarts all three then succeed.
    """
    target = np.array([0.0, 0.0, 1.0])
    q0 = np.zeros(7)
    start_error = np.linalg.norm(frame_positions(ARM, q0[None])[0] - target)
    stuck = {"restarts": 0, "secondary": "none"}
    for method in ("pinv", "dls"):
        r = solve_clik(ARM, target, q0=q0, options=CLIKOptions(method=method, **stuck))
        assert r.position_error == pytest.approx(start_error, abs=1e-12)
        np.testing.assert_allclose(r.q, q0, atol=1e-12)
        assert r.inverse_condition == np.inf
    r = solve_clik(ARM, target, q0=q0, options=CLIKOptions(method="filtered", **stuck))
    assert r.position_error < start_error - 0.05
    assert r.inverse_condition <= FILTER_BOUND
    for method in METHODS:
        r = solve_clik(ARM, target, q0=q0, options=CLIKOptions(method=method))
        assert r.success
        if method == "filtered":
            assert r.inverse_condition <= FILTER_BOUND


def test_regularisation_fade_restores_fast_final_convergence_near_singularity() -> None:
    """A target near the stretched singularity: fixed damping crawls, faded damping does not."""
    q_target = np.array([0.3, 0.2, 0.0, 0.01, 0.0, 0.0, 0.0])
    p = frame_positions(ARM, q_target[None])[0]
    q0 = q_target + np.array([0.05, -0.05, 0.05, 0.04, 0.05, 0.05, 0.0])
    slow = {"restarts": 0, "max_iterations": 200, "stall_window": 300, "secondary": "none"}
    for method in ("dls", "filtered"):
        fixed = solve_clik(ARM, p, q0=q0, options=CLIKOptions(
            method=method, regularisation_fade=0.0, **slow))
        faded = solve_clik(ARM, p, q0=q0, options=CLIKOptions(method=method, **slow))
        assert fixed.success and faded.success
        assert faded.iterations < fixed.iterations
        assert faded.condition > 100  # it really is near the singularity


# --- convergence ----------------------------------------------------------------------------

TARGET_Q = ARM.random_configurations(60, np.random.default_rng(11))
TARGETS = frame_poses(ARM, TARGET_Q)


@pytest.mark.parametrize("method", METHODS)
def test_clik_reaches_random_reachable_positions(method: str) -> None:
    solver = CLIKSolver(ARM, options=CLIKOptions(method=method))
    results = [solver.solve(T[:3, 3]) for T in TARGETS]
    successes = sum(r.success for r in results)
    assert successes >= 58  # >= 96 % of the seeded set
    Q = np.array([r.q for r in results])
    assert np.all(ARM.q_min <= Q) and np.all(ARM.q_max >= Q)
    err = np.linalg.norm(frame_positions(ARM, Q) - TARGETS[:, :3, 3], axis=1)
    ok = np.array([r.success for r in results])
    assert np.all(err[ok] <= 1e-6)
    np.testing.assert_allclose(err, [r.position_error for r in results], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), method=st.sampled_from(METHODS),
       with_orientation=st.booleans())
def test_clik_property_reachable_targets_are_reached(seed: int, method: str,
                                                     with_orientation: bool) -> None:
    rng = np.random.default_rng(seed)
    goal = frame_poses(ARM, ARM.random_configurations(1, rng))[0]
    q0 = ARM.random_configurations(1, rng)[0]
    r = solve_clik(ARM, goal[:3, 3], goal[:3, :3] if with_orientation else None, q0=q0,
                   options=CLIKOptions(method=method, restarts=20, seed=seed % 1000))
    assert r.success
    assert np.all(r.q >= ARM.q_min) and np.all(r.q <= ARM.q_max)
    reached = frame_poses(ARM, np.asarray(r.q)[None])[0]
    assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) <= 1e-6
    if with_orientation:
        assert np.linalg.norm(pin.log3(goal[:3, :3] @ reached[:3, :3].T)) <= 1e-6


def test_clik_reaches_random_reachable_poses() -> None:
    solver = CLIKSolver(ARM, options=CLIKOptions(orientation_tolerance=1e-6))
    results = [solver.solve(T[:3, 3], T[:3, :3]) for T in TARGETS[:30]]
    assert sum(r.success for r in results) >= 28
    for r, T in zip(results, TARGETS[:30], strict=True):
        if r.success:
            reached = frame_poses(ARM, np.asarray(r.q)[None])[0]
            assert np.linalg.norm(pin.log3(T[:3, :3] @ reached[:3, :3].T)) <= 1e-6
            assert np.linalg.norm(T[:3, 3] - reached[:3, 3]) <= 1e-6


def test_targets_needing_a_joint_at_its_limit() -> None:
    """Limit-aware steps: joints clamp at the limit and the others finish the task."""
    rng = np.random.default_rng(5)
    Q = ARM.random_configurations(10, rng)
    Q[:, 3] = ARM.q_min[3]  # elbow folded to its limit
    Q[::2, 1] = ARM.q_max[1]
    T = frame_poses(ARM, Q)
    opts = CLIKOptions(secondary="none")
    results = [solve_clik(ARM, t[:3, 3], t[:3, :3], options=opts) for t in T]
    assert sum(r.success for r in results) >= 9
    for r in results:
        assert np.all(r.q >= ARM.q_min) and np.all(r.q <= ARM.q_max)


def test_secondary_tasks_act_in_the_null_space() -> None:
    q0 = ARM.q_mid + 0.3
    target = frame_positions(ARM, (q0 + 0.05)[None])[0]
    rest = ARM.q_mid - 0.4
    plain = solve_clik(ARM, target, q0=q0, options=CLIKOptions(secondary="none"))
    posture = solve_clik(ARM, target, q0=q0, options=CLIKOptions(
        secondary="posture", q_rest=tuple(rest), secondary_gain=0.3))
    limits = solve_clik(ARM, target, q0=q0, options=CLIKOptions(
        secondary="joint_limits", secondary_gain=0.3))
    assert plain.success and posture.success and limits.success
    assert np.linalg.norm(posture.q - rest) < np.linalg.norm(plain.q - rest) - 0.05
    half = 0.5 * (ARM.q_max - ARM.q_min)
    spread = lambda q: np.sum(((q - ARM.q_mid) / half) ** 2)  # noqa: E731
    assert spread(limits.q) < spread(plain.q)


def test_restarts_are_seeded_and_used_on_stall() -> None:
    reach = frame_positions(ARM, np.zeros((1, 7)))[0, 2]
    far = np.array([0.3, 0.2, reach])  # out of reach: every attempt stalls
    opts = CLIKOptions(restarts=3, seed=4)
    a = solve_clik(ARM, far, options=opts)
    b = solve_clik(ARM, far, options=opts)
    assert not a.success and a.restarts == 3
    np.testing.assert_array_equal(a.q, b.q)
    assert a.iterations == b.iterations
    solver = CLIKSolver(ARM, options=opts)  # a reused solver: same answer every time
    again = [solver.solve(far) for _ in range(2)]
    np.testing.assert_array_equal(again[0].q, a.q)
    np.testing.assert_array_equal(again[1].q, a.q)
    c = solve_clik(ARM, far, options=CLIKOptions(restarts=0))
    assert a.position_error <= c.position_error  # best over the attempts is kept


def test_bimanual_left_arm_only_moves_left_joints() -> None:
    target = frame_positions(BIMANUAL, (BIMANUAL.q_mid + 0.2)[None], "left_ee")[0]
    r = solve_clik(BIMANUAL, target, frame="left_ee", options=CLIKOptions(secondary="none"))
    assert r.success
    np.testing.assert_array_equal(r.q[7:], BIMANUAL.q_mid[7:])


def test_bimanual_both_hands_together() -> None:
    """Stacked tasks: both end effectors reach their poses at once (14 joints, 12 rows)."""
    hands = ("left_ee", "right_ee")
    Q = BIMANUAL.random_configurations(12, np.random.default_rng(8))
    left, right = (frame_poses(BIMANUAL, Q, h) for h in hands)
    solver = CLIKSolver(BIMANUAL, hands)
    ok = 0
    for L, R in zip(left, right, strict=True):
        targets = np.stack((L[:3, 3], R[:3, 3]))
        rotations = np.stack((L[:3, :3], R[:3, :3]))
        r = solver.solve(targets, rotations)
        ok += r.success
        if r.success:
            for hand, T in zip(hands, (L, R), strict=True):
                reached = frame_poses(BIMANUAL, np.asarray(r.q)[None], hand)[0]
                assert np.linalg.norm(reached[:3, 3] - T[:3, 3]) <= 1e-6
                assert np.linalg.norm(pin.log3(T[:3, :3] @ reached[:3, :3].T)) <= 1e-6
    assert ok >= 11
    with pytest.raises(InvalidInputError, match=r"\(2, 3\)"):
        solver.solve(np.zeros(3))
    with pytest.raises(InvalidInputError, match="frame"):
        CLIKSolver(BIMANUAL, ())


# --- trajectories ---------------------------------------------------------------------------

def test_trajectory_tracking_warm_started_and_velocity_limited() -> None:
    t = np.linspace(0, 1, 40)
    Q_ref = ARM.q_mid + 0.4 * np.sin(np.pi * t)[:, None] * np.linspace(0.3, 1.0, 7)
    T = frame_poses(ARM, Q_ref)
    dt = 0.05
    res = solve_clik_trajectory(ARM, T[:, :3, 3], T[:, :3, :3], q0=Q_ref[0], dt=dt)
    assert res.Q.shape == (40, 7) and res.success.shape == (40,)
    assert res.all_succeeded
    assert np.all(np.abs(np.diff(res.Q, axis=0)) <= ARM.v_max * dt + 1e-12)
    reached = frame_poses(ARM, res.Q)
    assert np.max(np.linalg.norm(reached[:, :3, 3] - T[:, :3, 3], axis=1)) <= 1e-6
    assert res.iterations[0] == 0  # q0 already solves the first waypoint
    assert np.all(np.isfinite(res.condition)) and np.all(res.inverse_condition > 0)
    assert not res.Q.flags.writeable
    positions_only = solve_clik_trajectory(ARM, T[:, :3, 3], q0=Q_ref[0])
    assert positions_only.all_succeeded
    assert np.all(positions_only.orientation_error == 0)


def test_bimanual_trajectory_two_frames() -> None:
    t = np.linspace(0, 1, 15)
    Q_ref = BIMANUAL.q_mid + 0.3 * np.sin(np.pi * t)[:, None]
    hands = ("left_ee", "right_ee")
    P = np.stack([frame_positions(BIMANUAL, Q_ref, h) for h in hands], axis=1)  # (15, 2, 3)
    res = solve_clik_trajectory(BIMANUAL, P, frame=hands, q0=Q_ref[0], dt=0.1)
    assert res.Q.shape == (15, 14) and res.all_succeeded
    for i, hand in enumerate(hands):
        assert np.max(np.linalg.norm(frame_positions(BIMANUAL, res.Q, hand) - P[:, i],
                                     axis=1)) <= 1e-6
    with pytest.raises(InvalidInputError, match="positions"):
        solve_clik_trajectory(BIMANUAL, P[:, 0], frame=hands)


# --- errors ---------------------------------------------------------------------------------

def test_clear_errors() -> None:
    p = TARGETS[0, :3, 3]
    q_nan = ARM.q_mid.copy()
    q_nan[2] = np.nan
    with pytest.raises(InvalidInputError, match="q0"):
        solve_clik(ARM, p, q0=q_nan)
    with pytest.raises(InvalidInputError, match="position"):
        solve_clik(ARM, [0.1, np.nan, 0.2])
    with pytest.raises(InvalidInputError, match=r"'link7'.*'ee'"):
        solve_clik(ARM, p, frame="tool0")
    with pytest.raises(InvalidInputError, match="rotation"):
        solve_clik(ARM, p, 2 * np.eye(3))
    with pytest.raises(InvalidInputError, match="'filtered'"):
        CLIKOptions(method="newton")
    with pytest.raises(InvalidInputError, match=r"options\.gain"):
        CLIKOptions(gain=0.0)
    with pytest.raises(InvalidInputError, match="positions"):
        solve_clik_trajectory(ARM, np.zeros((5, 2)))
    with pytest.raises(InvalidInputError, match="orientations"):
        solve_clik_trajectory(ARM, np.zeros((5, 3)), np.zeros((4, 3, 3)))
