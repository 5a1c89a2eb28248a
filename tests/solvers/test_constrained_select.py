"""RobotClearance asks the collision module for the Jacobians of its near (phase, pair)
entries only: those equal the unmasked computation, the rest are 0, and the SQP's rows
and solution are the ones the all-pairs Jacobians give."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from promplan.solvers.constrained import JointLimits, condition_constrained
from promplan.solvers.constrained.conditioning import kappa_from_alpha
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching

STEPS = 40
ALPHA = 0.05


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=STEPS, n_basis=10)


def _clearance(arm: ArmReaching) -> RobotClearance:
    return RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, STEPS),
                          d_safe=0.02, self_collision=True)


def _factor(arm: ArmReaching) -> np.ndarray:
    cov = arm.promp.cov
    out: np.ndarray = np.linalg.cholesky(cov + 1e-10 * np.trace(cov) * np.eye(len(cov)))
    return out


@pytest.mark.parametrize("kappa", [0.0, kappa_from_alpha(ALPHA)])
def test_only_near_entries_get_jacobians_equal_to_the_unmasked_ones(
        arm: ArmReaching, kappa: float) -> None:
    cl = _clearance(arm).with_tightening(kappa, _factor(arm))
    v = np.asarray(arm.promp.mean, dtype=float)
    lin, dq = cl._evaluated(v)
    Q = cl.joints(v)
    # the reference: the same query history (check, then Jacobians of those phases)
    dist = np.asarray(cl.checker.check(Q, witnesses=False).distance)
    near = dist <= cl.d_safe + cl.activation + cl._jacobian_margin()
    steps = np.flatnonzero(near.any(axis=1))
    assert steps.size == STEPS  # self pairs: neighbouring links are near at every phase
    partial = near[steps].any(axis=1) & ~near[steps].all(axis=1)
    assert partial.any()  # phases with near and far pairs: the mask matters there
    full = cl.checker.distance_jacobians(Q[steps], select="all")
    P = dist.shape[1]
    np.testing.assert_array_equal(lin.values, dist.ravel())
    np.testing.assert_array_equal(dq[steps][near[steps]], full.jacobian[near[steps]])
    assert not dq[~near].any()  # far entries: exactly 0
    assert np.abs(full.jacobian[~near[steps]]).max() > 0  # (they were computed before)
    # The QP rows: those of the all-pairs Jacobians (every kept row is a near entry).
    ref = np.einsum("npd,ndk->npk", full.jacobian, cl._H[steps])
    ref = ref.reshape(-1, lin.jacobian.shape[1])
    rows = cl.linearize(v)
    flat = np.ravel_multi_index((np.searchsorted(cl.phase, rows.phase), rows.item),
                                (STEPS, P))
    assert near.ravel()[flat].all() and flat.size > 0
    np.testing.assert_array_equal(rows.jacobian, ref[flat])
    np.testing.assert_array_equal(rows.values, dist.ravel()[flat])


def _solve(arm: ArmReaching, cl: RobotClearance) -> Any:
    return condition_constrained(arm.promp, via_points=[arm.goal], clearance=cl,
                                 limits=JointLimits.from_robot(arm.robot), alpha=ALPHA,
                                 steps=STEPS)


def test_solution_equals_the_all_pairs_jacobians_one(arm: ArmReaching,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The chance-tightened self-clearance solve gives the solution it gave with every
    pair's Jacobian at every near phase (the checker told to ignore the mask)."""
    masked = _solve(arm, _clearance(arm))
    assert masked.status == "solved", masked.message
    cl = _clearance(arm)
    plain = cl.checker.distance_jacobians

    def unmasked(Q: Any, *, select: Any = "closest", deadline: Any = None) -> Any:
        return plain(Q, select="all", deadline=deadline)

    monkeypatch.setattr(cl.checker, "distance_jacobians", unmasked)
    every = _solve(arm, cl)
    assert every.status == masked.status and every.iterations == masked.iterations
    np.testing.assert_allclose(masked.promp.mean, every.promp.mean, rtol=0, atol=1e-9)
    assert masked.residuals.clearance <= 1e-6
    np.testing.assert_allclose(masked.residuals.clearance, every.residuals.clearance,
                               rtol=0, atol=1e-9)
