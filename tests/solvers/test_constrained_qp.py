"""The pure weight-space pieces: the whitened QP (working set, LDP and qpsolvers
backends), Farkas conflicts, chance tightening, whitening factor."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.constrained import (
    ConstrainedProblem,
    ConstraintBlock,
    JointLimits,
    QPOptions,
    SQPOptions,
    condition_constrained,
)
from promplan.solvers.constrained.infeasibility import conflicts_from_rows, find_conflicting_rows
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.qp import WhitenedQP, solve_whitened_qp
from promplan.solvers.constrained.scenarios import reaching_demos
from promplan.solvers.constrained.sqp import solve_constrained_problem, whiten_blocks
from promplan.solvers.promp import Observation, fit_promp


def _random_qp(seed: int, n: int = 12, m: int = 60) -> WhitenedQP:
    rng = np.random.default_rng(seed)
    C = rng.standard_normal((m, n))
    # Feasible by construction: a random point inside every row's band.
    z0 = rng.standard_normal(n) * 2
    r = C @ z0
    lo = r - rng.uniform(0.1, 2.0, m)
    hi = r + rng.uniform(0.1, 2.0, m)
    lo[::3] = -np.inf
    return WhitenedQP.from_rows(C, lo, hi)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_working_set_projection_matches_full_clarabel(seed: int) -> None:
    qp = _random_qp(seed)
    ours = solve_whitened_qp(qp)
    full = solve_whitened_qp(qp, working=np.ones(qp.C.shape[0], bool),
                             options=QPOptions(solver="clarabel", margin=np.inf))
    assert ours.status == full.status == "solved"
    np.testing.assert_allclose(ours.z @ ours.z, full.z @ full.z, rtol=1e-6)
    np.testing.assert_allclose(ours.z, full.z, atol=1e-4)  # clarabel: interior-point accuracy
    assert qp.violation(ours.z).max() <= 1e-7
    # KKT of the projection: z is a combination of the active rows with multipliers of
    # the right sign.
    act = ours.active
    if act.any():
        lam, *_ = np.linalg.lstsq(qp.C[act].T, ours.z, rcond=None)
        np.testing.assert_allclose(qp.C[act].T @ lam, ours.z, atol=1e-6)
        at_hi = np.isclose(qp.C[act] @ ours.z, qp.hi[act], atol=1e-6)
        assert np.all(np.where(at_hi, lam <= 1e-6, lam >= -1e-6))  # z = -mu c at an upper bound
    else:
        np.testing.assert_allclose(ours.z, 0, atol=1e-9)


def test_farkas_names_exactly_the_conflicting_pair() -> None:
    C = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    lo = np.array([1.0, -np.inf, -5.0])
    hi = np.array([np.inf, -1.0, 5.0])  # x >= 1 and x <= -1 conflict; y is free
    qp = WhitenedQP.from_rows(C, lo, hi)
    sol = solve_whitened_qp(qp)
    assert sol.status == "infeasible"
    rows = find_conflicting_rows(qp)
    assert sorted((r, s) for r, s, _ in rows) == [(0, "lower"), (1, "upper")]
    blocks = [ConstraintBlock("a", C[:1], lo[:1], hi[:1], np.array([0.2]), np.array([4])),
              ConstraintBlock("b", C[1:], lo[1:], hi[1:], np.array([0.5, 0.6]),
                              np.array([1, 2]))]
    conf = conflicts_from_rows(rows, blocks)
    assert {(c.name, c.side, c.item) for c in conf} == {("a", "lower", 4), ("b", "upper", 1)}
    assert find_conflicting_rows(_random_qp(3)) == []  # feasible: no certificate


def test_chance_tightening_is_kappa_sigma() -> None:
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 4))
    S = np.cov(rng.standard_normal((4, 50)))
    L = whitening_factor(S)
    np.testing.assert_allclose(L @ L.T, S, atol=1e-12)
    mean = rng.standard_normal(4)
    hi = A @ mean + 3.0
    block = ConstraintBlock("lim", A, np.full(5, -np.inf), hi, np.zeros(5), np.arange(5))
    qp = whiten_blocks(mean, L, [block], kappa=1.5)
    sigma = np.sqrt(np.einsum("ij,jk,ik->i", A, S, A))
    # Normalised rows: bound = (3 - 1.5 sigma) / sigma.
    np.testing.assert_allclose(qp.hi, (3.0 - 1.5 * sigma) / sigma)
    np.testing.assert_allclose(qp.scale, sigma)


def test_whitening_drops_zero_variance_directions() -> None:
    S = np.diag([1.0, 4.0, 0.0])
    L = whitening_factor(S)
    assert L.shape == (3, 2)
    np.testing.assert_allclose(L @ L.T, S, atol=1e-14)


@pytest.mark.parametrize("solver", ["ldp", "osqp", "clarabel"])
def test_problem_with_equality_and_bounds(solver: str) -> None:
    # minimise |v - 0|^2 under Sigma = I, v0 + v1 = 2 (equality), v0 <= 0.5.
    A_eq = np.array([[1.0, 1.0, 0.0]])
    A_in = np.array([[1.0, 0.0, 0.0]])
    blocks = (ConstraintBlock("via", A_eq, np.array([2.0]), np.array([2.0]), np.zeros(1),
                              np.zeros(1, int), chance=False),
              ConstraintBlock("lim", A_in, np.array([-np.inf]), np.array([0.5]), np.zeros(1),
                              np.zeros(1, int)))
    prob = ConstrainedProblem(np.zeros(3), np.eye(3), blocks)
    from promplan.solvers.constrained import SQPOptions

    out = solve_constrained_problem(prob, options=SQPOptions(qp=QPOptions(solver=solver)))
    assert out.status == "solved"
    np.testing.assert_allclose(out.v, [0.5, 1.5, 0.0], atol=1e-8)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
@pytest.mark.parametrize("shrink", [0.97, 0.9])
def test_backends_agree_with_chance_velocity_limits(solver: str, shrink: float) -> None:
    """QA finding 7: velocity limits just below the goal-conditioned mean's peak speeds,
    alpha 0.3: OSQP stopped with rows violated by 1.6e-6 (> 1e-6), "not_converged",
    while LDP and clarabel were solved. Backend solutions are refined exactly on their
    working set."""
    promp = fit_promp(reaching_demos(n_steps=60), 10, duration=2.0).promp
    phase = np.linspace(0, 1, 60)
    goal = Observation(1.0, promp.mean_trajectory([1.0])[0] + 0.05)
    vel = np.abs(promp.condition([goal]).promp.mean_trajectory(phase, 1)).max(axis=0)
    lim = JointLimits(np.full(7, -2.5), np.full(7, 2.5), velocity_max=shrink * vel)
    # (limits_along=False: the backends on one QP, the grid's; a refined grid depends
    # on where each backend's plan peaks, to round-off)
    kw = dict(via_points=[goal], limits=lim, alpha=0.3, steps=60, limits_along=False)
    ref = condition_constrained(promp, **kw)
    got = condition_constrained(promp, options=SQPOptions(qp=QPOptions(solver=solver)), **kw)
    assert ref.status == got.status == "solved", got.message
    assert got.objective == pytest.approx(ref.objective, rel=1e-7)
    assert got.residuals.inequality <= 1e-6
