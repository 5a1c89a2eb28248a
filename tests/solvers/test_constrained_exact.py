"""Many exact via-points: the conditioned covariance has only the fit's floor left and
round-off elsewhere; the constrained answer without binding constraints is the
conditioned ProMP itself (objective 0), whatever the QP backend (QA finding 1)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.solvers.constrained import JointLimits, QPOptions, SQPOptions, condition_constrained
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.scenarios import reaching_demos
from promplan.solvers.promp import Observation, ProMP, fit_promp

PHASE = np.linspace(0, 1, 60)


@pytest.fixture(scope="module")
def arm_promp() -> ProMP:
    return fit_promp(reaching_demos(n_steps=60), 10, duration=2.0).promp


def _vias(promp: ProMP, k: int) -> list[Observation]:
    return [Observation(x, promp.mean_trajectory([x])[0] + 0.02) for x in np.linspace(0.1, 0.9, k)]


@pytest.mark.parametrize("solver", ["ldp", "clarabel"])
def test_seven_exact_via_points_one_dof(solver: str) -> None:
    promp = fit_promp(reaching_demos(n_steps=60)[:, :, :1], 10).promp
    vps = _vias(promp, 7)
    cond = promp.condition(vps).promp
    r = condition_constrained(promp, via_points=vps,
                              options=SQPOptions(qp=QPOptions(solver=solver)))
    assert r.status == "solved", r.message
    assert r.objective <= 1e-12
    assert np.abs(r.promp.mean_trajectory(PHASE) - cond.mean_trajectory(PHASE)).max() <= 1e-9
    assert r.residuals.equality <= 1e-8


@pytest.mark.parametrize("k", [5, 7, 9, 10])
@pytest.mark.parametrize("limited", [False, True])
def test_many_full_via_points_arm(arm_promp: ProMP, k: int, limited: bool) -> None:
    """k full 7-DoF via-points on 10 basis functions (k = 10: no variance left at all),
    limits far from the plan: the conditioned mean, objective 0."""
    vps = _vias(arm_promp, k)
    cond = arm_promp.condition(vps).promp
    limits = JointLimits(np.full(7, -2.5), np.full(7, 2.5)) if limited else None
    r = condition_constrained(arm_promp, via_points=vps, limits=limits, steps=60)
    assert r.status == "solved", r.message
    assert r.objective <= 1e-12
    assert np.abs(r.promp.mean - cond.mean).max() <= 1e-9 * (1 + np.abs(cond.mean).max())
    assert r.residuals.equality <= 1e-8


def test_via_point_outside_limit_after_many_via_points(arm_promp: ProMP) -> None:
    """Seven via-points, one of them outside a position limit: infeasible, and the
    conflict names that via-point and the limit (not a solver failure)."""
    vps = _vias(arm_promp, 7)
    q = np.array(vps[3].value, dtype=float)
    q[2] = 2.8
    vps[3] = Observation(vps[3].phase, q)
    limits = JointLimits(np.full(7, -2.5), np.full(7, 2.5))
    r = condition_constrained(arm_promp, via_points=vps, limits=limits, steps=60)
    assert r.status == "infeasible", r.message
    names = {(c.name, c.item) for c in r.conflicts}
    assert ("via_point[3]", 2) in names and ("position_limit", 2) in names


def test_whitening_factor_drops_round_off_relative_to_reference() -> None:
    """Eigenvalues at the prior's round-off level are dropped even when they are far
    above a millionth of a millionth of what is left (the fit's floor)."""
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    vals = np.array([1e-16, 5e-16, 1e-15, 1e-8, 2e-8, 3e-8])
    cov = (Q * vals) @ Q.T
    L_own = whitening_factor(cov)
    L_ref = whitening_factor(cov, reference=0.1)
    assert L_own.shape[1] == 6
    assert L_ref.shape[1] == 3
    np.testing.assert_allclose(L_ref @ L_ref.T, (Q[:, 3:] * vals[3:]) @ Q[:, 3:].T,
                               atol=1e-20)
