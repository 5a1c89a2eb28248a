"""Second QA pass on the constrained SQP: far side-choice steps and the stopping test,
LDP accuracy far from the mean, restoration QPs never infeasible, NaN constraint
values, restoration progress, conflicts with self-collision."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from promplan.errors import SolverError
from promplan.geometry.robot import load_robot
from promplan.solvers.constrained import (
    ConstrainedProblem,
    JointLimits,
    Linearization,
    PointClearance,
    QPOptions,
    SQPOptions,
    condition_constrained,
)
from promplan.solvers.constrained.conditioning import phase_grid
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import limit_blocks
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.qp import WhitenedQP, solve_whitened_qp
from promplan.solvers.constrained.scenarios import frank_2d, point_demos, reaching_demos
from promplan.solvers.constrained.sqp import elastic_qp
from promplan.solvers.constrained.viapoints import via_point_blocks
from promplan.solvers.promp import Observation, fit_promp


def _far_qp(seed: int, distance: float, n: int = 30, m: int = 80) -> tuple[WhitenedQP, np.ndarray]:
    """Rows through a point ``distance`` from the origin, a band around it, and a box."""
    rng = np.random.default_rng(seed)
    centre = rng.standard_normal(n)
    centre *= distance / np.linalg.norm(centre)
    C = rng.standard_normal((m, n))
    r = C @ centre
    lo = r - rng.uniform(0.0, 1.0, m)
    hi = r + rng.uniform(0.0, 1.0, m)
    lo[m // 2:] = -np.inf
    return WhitenedQP.from_rows(C, lo, hi), centre


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ldp_is_exact_far_from_the_origin(seed: int) -> None:
    # The LDP's z = -r[:n] / r[n] loses its accuracy as |z| grows; the result must hold
    # every row (the working ones included) to the tolerance, as clarabel's does.
    qp, centre = _far_qp(seed, 2e4)
    box = (centre - 3.0, centre + 3.0)
    ldp = solve_whitened_qp(qp, z0=centre, box=box)
    ref = solve_whitened_qp(qp, z0=centre, box=box, options=QPOptions(solver="clarabel"))
    assert ldp.status == ref.status == "solved"
    assert qp.violation(ldp.z).max() <= 1e-9
    assert np.all(ldp.z >= box[0] - 1e-9) and np.all(ldp.z <= box[1] + 1e-9)
    np.testing.assert_allclose(ldp.z @ ldp.z, ref.z @ ref.z, rtol=1e-9)


def test_linear_request_far_from_the_mean_is_solved_by_ldp() -> None:
    # QA: a 7-DoF prior, a start via-point far from it, the robot's joint limits: LDP
    # was not_converged (1.8e-6 past a limit) where clarabel and OSQP solved.
    robot = load_robot("arm7")
    promp = fit_promp(reaching_demos(n_steps=60), 10, duration=3.0).promp
    start = Observation(0.0, [0.40380271, -0.36568227, 0.07959219, -1.89410856, 0.4372654,
                              1.78784763, 0.54051083])
    out = {}
    for solver in ("ldp", "clarabel"):
        out[solver] = condition_constrained(
            promp, via_points=[start], limits=JointLimits.from_robot(robot), steps=60,
            options=SQPOptions(qp=QPOptions(solver=solver)))
    assert out["ldp"].status == out["clarabel"].status == "solved"
    assert out["ldp"].residuals.inequality <= 1e-9
    np.testing.assert_allclose(out["ldp"].objective, out["clarabel"].objective, rtol=1e-9)


def test_restoration_qp_far_from_the_origin_is_never_infeasible() -> None:
    # The elastic QP is feasible at its start (z, t0) by construction; far from the
    # origin the LDP's residual test called it "primal infeasible (LDP residual 0)".
    qp, centre = _far_qp(3, 8e3)
    z = centre + 5.0 * np.sign(np.random.default_rng(4).standard_normal(centre.size))
    assert qp.violation(z).max() > 1e-3
    eqp, x0, box = elastic_qp(qp, z, radius=1.0)
    assert eqp.violation(x0).max() <= 1e-9
    sol = solve_whitened_qp(eqp, z0=x0, box=box, options=QPOptions(tolerance=1e-6))
    assert sol.status == "solved"
    assert eqp.violation(sol.z).max() <= 1e-6
    assert sol.z @ sol.z <= x0 @ x0 + 1e-6 * (x0 @ x0)


@pytest.fixture(scope="module")
def side_case() -> tuple:
    """QA's 2-D case (seed 53, alpha 0.1): the side choice's unboxed least-norm plan
    was taken as the step (|z|^2 = 5.6e9) and the stopping test, relative to |z|,
    called steps that still lowered the objective by 1e6 converged."""
    prior = fit_promp(point_demos(30, 101, seed=53), 8).promp
    ph = np.linspace(0, 1, 51)
    clear = PointClearance(prior, [[1.7959378806334505, 0.011110881375543766]],
                           [0.31943004927317387], ph, d_safe=0.05)
    vps = [Observation(0.85, [2.590157257294847, -0.0732966213722859])]
    lims = JointLimits([-np.inf, -0.6705719106882444], [np.inf, 0.6538861181501749])
    return prior, clear, vps, lims


def test_side_choice_result_is_a_local_optimum(side_case: tuple) -> None:
    prior, clear, vps, lims = side_case
    r = condition_constrained(prior, via_points=vps, limits=lims, clearance=clear,
                              alpha=0.1, steps=51)
    assert r.status == "solved"
    cond = prior.condition(vps).promp
    phase = r.grid  # (phase_grid(51), 0.85 and the phases limits_along added)
    assert set(np.union1d(phase_grid(51), [0.85])) <= set(phase)
    blocks = (*via_point_blocks(prior, vps), *limit_blocks(prior, lims.validated(2), phase))
    L = whitening_factor(cond.cov, reference=float(np.linalg.eigvalsh(prior.cov)[-1]))
    prob = ConstrainedProblem(np.array(cond.mean), L, blocks, (clear,),
                              kappa=float(norm.ppf(0.9)))
    # IPOPT started at the returned plan stays there (was: 5.6e9 -> 12018.5).
    ip = solve_ipopt(prob, z0=np.array(r.warm_start.z))
    assert ip.status == "solved"
    np.testing.assert_allclose(r.objective, float(ip.z @ ip.z), rtol=1e-5)
    assert r.objective < 2e4  # IPOPT cold: 8846.2; the other side: 10026.2


def test_nan_constraint_value_is_a_solver_error() -> None:
    # Python's max / min dropped NaN: a constraint evaluating to NaN was "solved".
    s = frank_2d(1)
    M = s.promp.mean.shape[0]

    class NanRow:
        name = "custom"
        chance = False

        def evaluate(self, v: np.ndarray) -> Linearization:
            return Linearization(np.array([np.nan, 1.0]), np.zeros((2, M)), np.zeros(2),
                                 np.array([0.5, 0.6]), np.zeros(2, int))

        linearize = evaluate

    with pytest.raises(SolverError, match=r"'custom'.*phase 0\.5"):
        condition_constrained(s.promp, clearance=NanRow(), steps=s.steps)


@pytest.mark.parametrize("seed", [34])
def test_restoration_through_overlapping_circles_reaches_a_local_optimum(seed: int) -> None:
    # QA: two overlapping circles on a 2-D path, alpha 0.1: "locally infeasible: the
    # constraint violation 0.329 cannot be reduced" although the merit fell along its
    # gradient and IPOPT solved it. The restoration merit measures the true distances
    # (evaluate's rows inside an obstacle share one normal) and falls back to a step
    # along the merit's gradient.
    prior = fit_promp(point_demos(30, 101, seed=seed), 8).promp
    ph = np.linspace(0, 1, 51)
    clear = PointClearance(prior, [[0.9823462384952559, 0.09677761918341105],
                                   [0.9157637307637582, -0.18121396559834327]],
                           [0.15713605575471923, 0.252977764054274], ph, d_safe=0.05)
    vps = [Observation(0.85, [2.6317545047906683, 0.04689762617799724])]
    lims = JointLimits([-np.inf, -0.657058823299757], [np.inf, 0.6484367176967522])
    r = condition_constrained(prior, via_points=vps, limits=lims, clearance=clear,
                              alpha=0.1, steps=51)
    assert r.status == "solved", r.message
    assert r.residuals.min_clearance >= -1e-6
    cond = prior.condition(vps).promp
    L = whitening_factor(cond.cov, reference=float(np.linalg.eigvalsh(prior.cov)[-1]))
    blocks = (*via_point_blocks(prior, vps),  # (on the grid solved on: r.grid)
              *limit_blocks(prior, lims.validated(2), r.grid))
    prob = ConstrainedProblem(np.array(cond.mean), L, blocks, (clear,),
                              kappa=float(norm.ppf(0.9)))
    ip = solve_ipopt(prob, z0=np.array(r.warm_start.z))
    assert ip.status == "solved"
    np.testing.assert_allclose(r.objective, float(ip.z @ ip.z), rtol=1e-4)


def test_self_collision_rows_keep_the_pinning_via_point_in_the_conflicts() -> None:
    # QA: a ball on the goal's hand; without self-collision the conflicts are the
    # clearance rows and the via-point that pins them, with it the clearance row alone
    # (self-pair rows of round-off size, 1e-17, at the pinned phase broke the LP).
    from promplan.geometry.kinematics import frame_positions
    from promplan.geometry.scene import Obstacle, Scene
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.constrained.scenarios import arm_reaching

    arm = arm_reaching(1, n_steps=40, n_basis=10)
    pose = np.eye(4)
    pose[:3, 3] = frame_positions(arm.robot, arm.goal.value[None])[0]
    scene = Scene((Obstacle.sphere("ball", 0.05, pose),))
    names = {}
    for self_collision in (False, True):
        clear = RobotClearance(arm.promp, arm.robot, scene, np.linspace(0, 1, 40),
                               d_safe=0.02, self_collision=self_collision)
        r = condition_constrained(arm.promp, via_points=[arm.goal],
                                  limits=JointLimits.from_robot(arm.robot),
                                  clearance=clear, steps=40)
        assert r.status == "infeasible"
        names[self_collision] = {(c.name, c.side, c.item, c.phases) for c in r.conflicts}
    assert any(n == "via_point[0]" for n, *_ in names[True])
    assert names[True] == names[False]


@pytest.mark.parametrize("self_collision", [False, True])
def test_told_the_tightening_robot_clearance_skips_jacobians_it_cannot_use(
        self_collision: bool) -> None:
    # QA (performance): every phase within d_safe + activation + chance_margin of a
    # pair got distance Jacobians. Told kappa and T, only phases with a pair that can
    # enter the QP get them (the collision module computes all pairs of a phase), and
    # the rows and tightened residuals are those of the full computation.
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.constrained.scenarios import arm_reaching
    from promplan.solvers.constrained.sqp import evaluate_residuals

    arm = arm_reaching(1, n_steps=30, n_basis=8)
    full = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 30),
                          d_safe=0.02, self_collision=self_collision)
    L = whitening_factor(np.asarray(arm.promp.cov))
    v = np.array(arm.promp.mean)
    base = full.evaluate(v)
    near = base.values <= full.d_safe + full.activation
    for kappa in (0.0, float(norm.ppf(0.9))):
        told = full.with_tightening(kappa, L)
        e = told.evaluate(v)
        np.testing.assert_allclose(e.values, base.values, atol=1e-12)
        # Every row that can enter the QP keeps its Jacobian.
        np.testing.assert_allclose(e.jacobian[near], base.jacobian[near], atol=1e-12)
        probs = [ConstrainedProblem(v, L, (), (c,), kappa=kappa) for c in (full, told)]
        r_full, r_told = (evaluate_residuals(p, np.zeros(L.shape[1])) for p in probs)
        assert r_told.clearance == pytest.approx(r_full.clearance, abs=1e-12)
        assert r_told.min_clearance == pytest.approx(r_full.min_clearance, abs=1e-12)
    if not self_collision:  # self pairs of neighbouring links are near at every phase
        e = full.with_tightening(0.0, L).evaluate(v)
        has = np.abs(e.jacobian).max(axis=1) > 0
        assert has.sum() < (np.abs(base.jacobian).max(axis=1) > 0).sum()


def test_the_same_tightening_reuses_its_clearance_and_its_caches() -> None:
    # condition_constrained tells the clearance its tightening on every call: a new copy
    # each time lost the evaluation cache a warm start reuses (warm-started C1 went from
    # 6 to 10-15 ms); the same request must get the same object back.
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.constrained.scenarios import arm_reaching

    arm = arm_reaching(1, n_steps=30, n_basis=8)
    cl = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 30), d_safe=0.02)
    L = whitening_factor(np.asarray(arm.promp.cov))
    a = cl.with_tightening(0.0, L)
    assert cl.with_tightening(0.0, L.copy()) is a  # equal request: same object
    b = cl.with_tightening(1.0, L)
    assert b is not a and cl.with_tightening(1.0, L) is b
    finer = cl.with_phases([0.515])  # another grid: never a stale tightened copy
    told = finer.with_tightening(1.0, L)
    assert told is not b and told.phase.size == 31
    v = np.array(arm.promp.mean)
    np.testing.assert_allclose(told.evaluate(v).values[:30 * len(cl.pair_names)],
                               b.evaluate(v).values, atol=1e-12)
