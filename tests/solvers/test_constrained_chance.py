"""Chance-tightened clearance ``d(v) - kappa sigma(v) >= d_safe``: the SQP linearises
sigma(v) = |J(v) L| with its gradient and reaches the tightened problem's optimum, the
one IPOPT (which differentiates sigma symbolically) reaches (QA finding 6)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.geometry.kinematics import frame_positions
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import (
    ConstrainedProblem,
    JointLimits,
    PointClearance,
    condition_constrained,
    kappa_from_alpha,
)
from promplan.solvers.constrained.conditioning import phase_grid
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import limit_blocks, wall_blocks
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import ArmReaching, arm_reaching, frank_2d
from promplan.solvers.constrained.viapoints import via_point_blocks


def _factor(promp, cond) -> np.ndarray:
    return whitening_factor(cond.cov, reference=float(np.linalg.eigvalsh(promp.cov)[-1]))


@pytest.fixture(scope="module")
def arm() -> ArmReaching:
    return arm_reaching(1, n_steps=40, n_basis=10)


@pytest.mark.parametrize("alpha", [0.2, 0.1, 0.05])
def test_sqp_and_ipopt_agree_with_chance_clearance(alpha: float) -> None:
    """The docs' first example (a circle on the prior's mean path, a via-point, a wall),
    alpha > 0: the same objective as IPOPT (QA: 23.8323 against 23.7300 at alpha 0.1,
    29.634 against 29.453 at 0.05)."""
    s = frank_2d(1)
    phase = np.linspace(0, 1, s.steps)
    center = s.promp.mean_trajectory([0.5])[0]
    clear = PointClearance(s.promp, center[None], [0.4], phase, d_safe=0.05)
    r = condition_constrained(s.promp, via_points=s.via_points, walls=s.walls,
                              clearance=clear, alpha=alpha, steps=s.steps)
    assert r.status == "solved", r.message
    cond = s.promp.condition(s.via_points).promp
    grid = np.union1d(phase, [vp.phase for vp in s.via_points])
    prob = ConstrainedProblem(np.array(cond.mean), _factor(s.promp, cond),
                              (*via_point_blocks(s.promp, s.via_points),
                               *wall_blocks(s.promp, s.walls, grid)),
                              (clear,), kappa_from_alpha(alpha))
    ip = solve_ipopt(prob, z0=r.warm_start.z)
    assert ip.status == "solved"
    assert r.objective == pytest.approx(float(ip.z @ ip.z), rel=1e-6)
    # (The weights are less sharply determined than the objective: compare the paths.)
    np.testing.assert_allclose(r.promp.mean_trajectory(phase),
                               s.promp.with_params(ip.v, s.promp.cov).mean_trajectory(phase),
                               atol=1e-3)


@pytest.mark.parametrize(("alpha", "on_prior_path"), [(0.1, False), (0.05, True),
                                                     (0.03, True)])
def test_sqp_and_ipopt_agree_with_chance_clearance_on_the_arm(
        arm: ArmReaching, alpha: float, on_prior_path: bool) -> None:
    """The 6 cm ball on the prior's path (C1) at alpha 0.05 / 0.03 stalled
    "not_converged" at 4.379 / 5.369 (IPOPT 4.335 / 5.329, QA): rows whose tightening
    kappa sigma exceeds the activation band were left out of the QP, and every step
    violated them."""
    cond = arm.promp.condition([arm.goal]).promp
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, cond.mean_trajectory([0.7]))[0]
    scene = arm.scene if on_prior_path else Scene((Obstacle.sphere("ball", 0.05, pose),))
    clear = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, 40), d_safe=0.02)
    limits = JointLimits.from_robot(arm.robot)
    r = condition_constrained(arm.promp, via_points=[arm.goal], limits=limits,
                              clearance=clear, alpha=alpha, steps=40)
    assert r.status == "solved", r.message
    refined = r.warm_start.active.get("refined_phases", {}).get(0)
    grid = clear if refined is None else clear.with_phases(refined)
    blocks = (*via_point_blocks(arm.promp, [arm.goal]),
              *limit_blocks(arm.promp, limits.validated(7),
                            np.union1d(phase_grid(40), [arm.goal.phase])))
    prob = ConstrainedProblem(np.array(cond.mean), _factor(arm.promp, cond), blocks, (grid,),
                              kappa_from_alpha(alpha))
    ip = solve_ipopt(prob, z0=r.warm_start.z)
    assert ip.status == "solved"
    assert r.objective == pytest.approx(float(ip.z @ ip.z), rel=1e-4)


def _check_gradient(nl, v: np.ndarray, L: np.ndarray, kappa: float) -> None:
    lin = nl.linearize_tightened(v, L, kappa)
    assert lin.values.size > 0
    rng = np.random.default_rng(3)
    dv = L @ rng.standard_normal(L.shape[1])
    dv *= 1e-4 / np.abs(dv).max()
    up = nl.linearize_tightened(v + dv, L, kappa)
    down = nl.linearize_tightened(v - dv, L, kappa)
    assert up.values.size == down.values.size == lin.values.size
    fd = (up.values - down.values) / 2
    np.testing.assert_allclose(lin.jacobian @ dv, fd, atol=1e-3 * np.abs(fd).max() + 1e-12)
    # The tightened values are the distance minus kappa times its linearised std (on
    # every row of the exhaustive evaluation that the tightened band keeps).
    plain = nl.evaluate(v)
    row = {(float(p), int(i)): k
           for k, (p, i) in enumerate(zip(plain.phase, plain.item, strict=True))}
    at = np.array([row[(float(p), int(i))]
                   for p, i in zip(lin.phase, lin.item, strict=True)])
    sigma = np.linalg.norm(plain.jacobian[at] @ L, axis=1)
    np.testing.assert_allclose(lin.values, plain.values[at] - kappa * sigma, atol=1e-12)
    # and the band is on the tightened value: no row outside it is within the band
    tight = plain.values - kappa * np.linalg.norm(plain.jacobian @ L, axis=1)
    outside = np.setdiff1d(np.arange(plain.values.size), at)
    if nl.activation is not None:
        assert np.all(tight[outside] > nl.d_safe + nl.activation - 1e-12)


def test_point_clearance_tightened_gradient() -> None:
    s = frank_2d(1)
    phase = np.linspace(0, 1, s.steps)
    center = s.promp.mean_trajectory([0.5])[0] + np.array([0.0, 0.5])
    clear = PointClearance(s.promp, center[None], [0.3], phase, d_safe=0.05)
    cond = s.promp.condition(s.via_points).promp
    _check_gradient(clear, np.array(cond.mean), _factor(s.promp, cond), 1.3)


def test_robot_clearance_tightened_gradient(arm: ArmReaching) -> None:
    cond = arm.promp.condition([arm.goal]).promp
    clear = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 40),
                           d_safe=0.02, activation=0.3)
    _check_gradient(clear, np.array(cond.mean), _factor(arm.promp, cond), 1.3)


def test_contextual_chance_clearance_converges() -> None:
    """QA's contextual set (context: the path's height at phase 0.5; a circle on or
    next to the conditioned path): 6 of the 12 alpha = 0.1 cases were not_converged."""
    from promplan.solvers.constrained import condition_contextual_constrained
    from promplan.solvers.constrained.scenarios import point_demos
    from promplan.solvers.contextual_promp import fit_contextual_promp

    demos = point_demos(40, 101, seed=3)
    phase = np.linspace(0, 1, 101)
    model = fit_contextual_promp(demos, demos[:, 50, 1:2], 10).model
    for sv in (-0.2, 0.0, 0.2):
        y = model.condition_context([sv]).mean_trajectory(phase)
        for off in (0.0, 0.1):
            for radius in (0.2, 0.3):
                c = y[50] + [0.0, off]
                r = condition_contextual_constrained(
                    model, [sv], alpha=0.1, steps=101,
                    clearance=lambda pr, s, c=c, radius=radius: PointClearance(
                        pr, c[None], [radius], phase, d_safe=0.05))
                assert r.status == "solved", (sv, off, radius, r.message)
                assert r.residuals.clearance <= 1e-6


def test_clearance_activation_must_be_positive() -> None:
    # (QA6a #7: with no band the SQP only sees violated rows and zig-zags)
    from promplan.errors import InvalidInputError
    from promplan.solvers.constrained import PointClearance
    from promplan.solvers.constrained.scenarios import point_demos
    from promplan.solvers.promp import fit_promp

    prior = fit_promp(point_demos(n_demos=10, n_steps=40), 8).promp
    with pytest.raises(InvalidInputError, match="activation"):
        PointClearance(prior, [[0.5, 0.5]], [0.1], np.linspace(0, 1, 20), 0.02,
                       activation=0.0)
