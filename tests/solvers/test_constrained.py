"""Constrained conditioning in weight space: via-points, limits, chance constraints,
2D clearance, infeasibility, bad input, IPOPT cross-check (no robot needed)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm

from promplan.errors import InvalidInputError
from promplan.solvers.constrained import (
    STATUSES,
    ConstrainedProblem,
    JointLimits,
    PointClearance,
    QPOptions,
    SQPOptions,
    Wall,
    condition_constrained,
    kappa_from_alpha,
)
from promplan.solvers.constrained.evaluation import estimate_violation_rate
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import wall_blocks
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.scenarios import frank_2d, reaching_demos
from promplan.solvers.constrained.viapoints import via_point_blocks
from promplan.solvers.promp import Observation, ProMP, fit_promp

STEPS = 60


@pytest.fixture(scope="module")
def arm_promp() -> ProMP:
    return fit_promp(reaching_demos(n_demos=20, n_steps=60), 10, duration=2.0).promp


@pytest.fixture(scope="module")
def plane() -> tuple:
    return frank_2d(1)


def _limits(promp: ProMP, shrink: float = 0.2) -> JointLimits:
    """Velocity limits below the prior's peak speeds (active mid-movement) and position
    limits around the prior's range."""
    phase = np.linspace(0, 1, STEPS)
    m = promp.mean_trajectory(phase)
    vel = np.abs(promp.mean_trajectory(phase, 1)).max(axis=0)
    sd = promp.std_trajectory(phase, 1, include_noise=False).max(axis=0)
    # Joints whose speed is small against its spread get no binding limit (a chance
    # constraint could not hold there with the kept covariance).
    vmax = np.where((1 - shrink) * vel > 3 * sd, (1 - shrink) * vel, 10 * vel + 10 * sd)
    return JointLimits(m.min(axis=0) - 0.2, m.max(axis=0) + 0.2, vmax)


def test_via_points_hit_exactly(arm_promp: ProMP) -> None:
    end = arm_promp.mean_trajectory([1.0])[0]
    vias = [Observation(0.3, np.array([0.1, -0.5]), dofs=(0, 2)),
            Observation(1.0, end + 0.05)]
    lim = JointLimits(np.full(7, -3.0), np.full(7, 3.0), np.full(7, 1.5))
    r = condition_constrained(arm_promp, via_points=vias, limits=lim, steps=STEPS)
    assert r.status == "solved" and r.ok
    assert r.status in STATUSES
    got = r.promp.mean_trajectory([0.3, 1.0])
    np.testing.assert_allclose(got[0, [0, 2]], [0.1, -0.5], atol=1e-9)
    np.testing.assert_allclose(got[1], end + 0.05, atol=1e-9)
    assert r.residuals.equality < 1e-9
    # The covariance is the conditioned one: no variance left at the via-points.
    sd = r.promp.std_trajectory([1.0], include_noise=False)[0]
    assert sd.max() < 1e-4


def test_every_limit_holds_at_every_step(arm_promp: ProMP) -> None:
    phase = np.linspace(0, 1, STEPS)
    # A via-point pulls joint 0 up mid-way; the position limit just above it cuts the
    # conditioned mean's overshoot; velocity and acceleration limits cut the peaks.
    m05 = arm_promp.mean_trajectory([0.5])[0]
    via = Observation(0.5, np.array([m05[0] + 0.3]), dofs=(0,))
    lim = _limits(arm_promp)
    q_max = np.array(lim.position_max)
    q_max[0] = m05[0] + 0.31
    acc_prior = np.abs(arm_promp.mean_trajectory(phase, 2)).max(axis=0)
    lim = lim._replace(position_max=q_max, acceleration_max=0.9 * acc_prior)
    cond = arm_promp.condition([via]).promp
    assert np.any(cond.mean_trajectory(phase) > q_max)  # the test can fail
    # (limits_along=False: the grid's semantics, the limits active at grid phases)
    r = condition_constrained(arm_promp, via_points=[via], limits=lim, steps=STEPS,
                              limits_along=False)
    assert r.status == "solved"
    q = r.promp.mean_trajectory(phase)
    qd = r.promp.mean_trajectory(phase, 1)
    qdd = r.promp.mean_trajectory(phase, 2)
    tol = 1e-7
    assert np.all(q <= lim.position_max + tol) and np.all(q >= lim.position_min - tol)
    assert np.all(np.abs(qd) <= lim.velocity_max + tol)
    assert np.all(np.abs(qdd) <= lim.acceleration_max + tol)
    # Active (the solution sits on the limits, not strictly inside).
    assert np.isclose(q[:, 0].max(), q_max[0], atol=1e-6)
    assert np.isclose(np.abs(qd).max(axis=0), lim.velocity_max, atol=1e-6).any()


def test_chance_constraints_empirical_rate(arm_promp: ProMP) -> None:
    alpha = 0.1
    lim = _limits(arm_promp, 0.15)
    r = condition_constrained(arm_promp, limits=lim, alpha=alpha, steps=STEPS)
    assert r.status == "solved"
    phase = np.linspace(0, 1, STEPS)
    # Exact statement: |mean| + kappa sigma within the limits at every step.
    kappa = norm.ppf(1 - alpha)
    m = r.promp.mean_trajectory(phase, 1)
    sd = r.promp.std_trajectory(phase, 1, include_noise=False)
    assert np.all(np.abs(m) + kappa * sd <= lim.velocity_max + 1e-7)
    rep = estimate_violation_rate(r.promp, limits=lim, steps=STEPS, n_samples=4000,
                                  rng=np.random.default_rng(1))
    rate = rep.families["velocity_limit"][0]
    assert rate <= alpha + 4 * rep.standard_error(alpha)
    # ... and not trivially zero: the constraint is active, rates near alpha occur.
    assert rate > alpha / 4


def test_obstacle_on_mean_path_is_cleared_2d(plane: tuple) -> None:
    s = plane
    phase = np.linspace(0, 1, s.steps)
    center = s.promp.mean_trajectory([0.5])[0]  # on the prior's mean path
    d_safe = 0.05
    cl = PointClearance(s.promp, center[None], [0.4], phase, d_safe=d_safe)
    r = condition_constrained(s.promp, via_points=s.via_points, walls=s.walls, clearance=cl,
                              steps=s.steps)
    assert r.status == "solved"
    y = r.promp.mean_trajectory(phase)
    assert np.linalg.norm(y - center, axis=1).min() - 0.4 >= d_safe - 1e-6
    # Between steps (10x denser) the smooth path stays clear within a small margin.
    yd = r.promp.mean_trajectory(np.linspace(0, 1, 10 * s.steps))
    assert np.linalg.norm(yd - center, axis=1).min() - 0.4 >= d_safe - 2e-3
    assert np.all(y[:, 1] <= 1.2 + 1e-9)  # the wall


def test_chance_clearance_rate_2d(plane: tuple) -> None:
    s = plane
    alpha = 0.1
    phase = np.linspace(0, 1, s.steps)
    cl = PointClearance(s.promp, s.centers, s.radii, phase, d_safe=0.05)
    r = condition_constrained(s.promp, via_points=s.via_points, walls=s.walls, clearance=cl,
                              alpha=alpha, steps=s.steps)
    assert r.status == "solved"
    rep = estimate_violation_rate(r.promp, walls=s.walls, clearance=[cl], steps=s.steps,
                                  n_samples=4000, rng=np.random.default_rng(2))
    assert rep.families["clearance"][0] <= alpha + 4 * rep.standard_error(alpha)
    assert rep.families["wall"][0] <= alpha + 4 * rep.standard_error(alpha)
    # The unconstrained conditioned prior violates far more often.
    base = estimate_violation_rate(s.promp.condition(s.via_points).promp, clearance=[cl],
                                   steps=s.steps, n_samples=2000)
    assert base.families["clearance"][0] > 3 * alpha


def _problem_2d(s: tuple, alpha: float | None) -> tuple[ConstrainedProblem, PointClearance]:
    phase = np.linspace(0, 1, s.steps)
    cl = PointClearance(s.promp, s.centers, s.radii, phase, d_safe=0.05, chance=False)
    cond = s.promp.condition(s.via_points).promp
    blocks = (*via_point_blocks(s.promp, s.via_points), *wall_blocks(s.promp, s.walls, phase))
    prob = ConstrainedProblem(np.array(cond.mean), whitening_factor(cond.cov), blocks,
                              (cl,), kappa_from_alpha(alpha))
    return prob, cl


@pytest.mark.parametrize("alpha", [None, 0.2])
def test_sqp_and_ipopt_agree(plane: tuple, alpha: float | None) -> None:
    """Same problem, two solvers. With an alpha the walls are chance constraints in
    both; the clearance is deterministic here (chance clearance against IPOPT:
    test_constrained_chance.py)."""
    s = plane
    prob, cl = _problem_2d(s, alpha)
    opts = SQPOptions(step_tolerance=1e-9, feasibility_tolerance=1e-9)
    r = condition_constrained(s.promp, via_points=s.via_points, walls=s.walls, clearance=cl,
                              alpha=alpha, steps=s.steps, options=opts)
    assert r.status == "solved"
    start = None
    if alpha is not None:  # start IPOPT from the deterministic optimum (outside the obstacle)
        det = condition_constrained(s.promp, via_points=s.via_points, walls=s.walls,
                                    clearance=cl, steps=s.steps)
        start = prob.whitened_from_params(det.promp.mean)
    ip = solve_ipopt(prob, z0=start)
    assert ip.status == "solved"
    np.testing.assert_allclose(ip.z @ ip.z, r.objective, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ip.v, r.promp.mean, atol=1e-4)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_qpsolvers_backends_agree_with_ldp(arm_promp: ProMP, solver: str) -> None:
    lim = _limits(arm_promp)
    vias = [Observation(1.0, arm_promp.mean_trajectory([1.0])[0] - 0.05)]
    ref = condition_constrained(arm_promp, via_points=vias, limits=lim, steps=STEPS)
    got = condition_constrained(arm_promp, via_points=vias, limits=lim, steps=STEPS,
                                options=SQPOptions(qp=QPOptions(solver=solver)))
    assert ref.status == got.status == "solved"
    np.testing.assert_allclose(got.objective, ref.objective, rtol=1e-5)
    np.testing.assert_allclose(got.promp.mean_trajectory([1.0]), ref.promp.mean_trajectory([1.0]),
                               atol=1e-8)


def test_via_point_outside_joint_limits_is_infeasible(arm_promp: ProMP) -> None:
    lim = JointLimits(np.full(7, -2.5), np.full(7, 2.5))
    via = Observation(0.5, np.array([2.8]), dofs=(3,))
    r = condition_constrained(arm_promp, via_points=[via], limits=lim, steps=STEPS)
    assert r.status == "infeasible" and not r.ok
    names = {c.name for c in r.conflicts}
    assert "position_limit" in names and "via_point[0]" in names
    lim_conf = [c for c in r.conflicts if c.name == "position_limit"]
    assert lim_conf[0].item == 3 and lim_conf[0].side == "upper"
    assert lim_conf[0].phases == (0.5,)
    assert "position_limit (upper, item 3" in str(lim_conf[0])


def test_goal_inside_obstacle_is_infeasible(plane: tuple) -> None:
    s = plane
    phase = np.linspace(0, 1, s.steps)
    goal = np.array([2.6, 0.1])
    cl = PointClearance(s.promp, goal[None], [0.3], phase, d_safe=0.05)
    r = condition_constrained(s.promp, via_points=[Observation(1.0, goal)], clearance=cl,
                              steps=s.steps)
    assert r.status == "infeasible"
    names = {c.name for c in r.conflicts}
    assert "clearance" in names and "via_point[0]" in names
    # Never a silently violating plan: the returned ProMP is the unconstrained one.
    np.testing.assert_allclose(r.promp.mean, s.promp.condition([Observation(1.0, goal)]).promp.mean)


def test_band_narrower_than_chance_margin_and_covariance_scaling(arm_promp: ProMP) -> None:
    phase = np.linspace(0, 1, STEPS)
    m = arm_promp.mean_trajectory(phase)
    sd = arm_promp.std_trajectory(phase, include_noise=False)
    j = int(np.argmax(sd.max(axis=0)))
    lo = np.full(7, -np.inf)
    hi = np.full(7, np.inf)
    k = int(np.argmax(sd[:, j]))
    # A band of +-1 sigma around the mean at the widest step cannot hold kappa=1.64 sigma.
    lo[j], hi[j] = m[k, j] - sd[k, j], m[k, j] + sd[k, j]
    lim = JointLimits(lo, hi)
    keep = condition_constrained(arm_promp, limits=lim, alpha=0.05, steps=STEPS)
    assert keep.status == "infeasible"
    assert any(c.name == "position_limit" and c.item == j for c in keep.conflicts)
    scaled = condition_constrained(arm_promp, limits=lim, alpha=0.05, steps=STEPS,
                                   covariance="scale")
    assert scaled.status == "solved" and 0 < scaled.cov_scale < 1
    kappa = norm.ppf(0.95)
    ms = scaled.promp.mean_trajectory(phase)[:, j]
    ss = scaled.promp.std_trajectory(phase, include_noise=False)[:, j]
    assert np.all(ms + kappa * ss <= hi[j] + 1e-7) and np.all(ms - kappa * ss >= lo[j] - 1e-7)


def test_warm_start_reproduces_solution(arm_promp: ProMP) -> None:
    lim = _limits(arm_promp)
    vias = [Observation(1.0, arm_promp.mean_trajectory([1.0])[0] + 0.03)]
    cold = condition_constrained(arm_promp, via_points=vias, limits=lim, steps=STEPS)
    warm = condition_constrained(arm_promp, via_points=vias, limits=lim, steps=STEPS,
                                 warm_start=cold.warm_start)
    assert warm.status == "solved"
    np.testing.assert_allclose(warm.promp.mean, cold.promp.mean, atol=1e-8)
    assert warm.qp_solves <= cold.qp_solves


def test_reduced_promp(arm_promp: ProMP) -> None:
    vals, vecs = np.linalg.eigh(arm_promp.weight_cov())
    # the directions the demos span (the rest is the fit's floor: which of those a
    # fixed count keeps is arbitrary)
    r_dim = int(np.sum(vals > 100 * vals.min()))
    assert 7 <= r_dim < vals.size
    omega = vecs[:, -r_dim:]
    reduced = ProMP(arm_promp.basis, 7, np.zeros(r_dim), np.diag(vals[-r_dim:]),
                    arm_promp.noise_cov, projection=omega, offset=arm_promp.weight_mean(),
                    duration=arm_promp.duration)
    m = reduced.mean_trajectory(np.linspace(0, 1, STEPS))
    lim = JointLimits(m.min(axis=0) - 0.05, m.max(axis=0) + 0.05)
    # goals for DoFs 0 and 1 that the kept directions reach: k std along the widest
    u = np.zeros(r_dim)
    u[-1] = np.sqrt(vals[-1])

    def goal(k: float) -> Observation:
        shift = (reduced.design([1.0]) @ (k * u))[:2]
        return Observation(1.0, reduced.mean_trajectory([1.0])[0][:2] + shift, dofs=(0, 1))

    # 2 std: the only plans of the kept directions through it leave the position range
    far = condition_constrained(reduced, via_points=[goal(2.0)], limits=lim, steps=STEPS)
    assert far.status == "infeasible"
    assert {c.name for c in far.conflicts} >= {"via_point[0]", "position_limit"}
    via = goal(1.0)
    r = condition_constrained(reduced, via_points=[via], limits=lim, steps=STEPS)
    assert r.status == "solved"
    assert r.promp.projection is not None and r.promp.n_params == r_dim
    np.testing.assert_allclose(r.promp.mean_trajectory([1.0])[0][:2], via.value, atol=1e-9)
    q = r.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    assert np.all(q <= lim.position_max + 1e-7) and np.all(q >= lim.position_min - 1e-7)


@settings(max_examples=8, deadline=None)
@given(st.lists(st.floats(-0.15, 0.15), min_size=7, max_size=7), st.floats(0.2, 0.9))
def test_property_goals_within_limits(arm_promp: ProMP, offset: list[float],
                                      phase: float) -> None:
    lim = JointLimits(np.full(7, -2.0), np.full(7, 0.9))
    target = np.clip(arm_promp.mean_trajectory([phase])[0] + np.array(offset), -1.9, 0.8)
    r = condition_constrained(arm_promp, via_points=[Observation(phase, target)], limits=lim,
                              steps=STEPS)
    if r.status == "infeasible":  # allowed only with a named conflict
        assert r.conflicts
        return
    assert r.status == "solved"
    np.testing.assert_allclose(r.promp.mean_trajectory([phase])[0], target, atol=1e-8)
    q = r.promp.mean_trajectory(np.linspace(0, 1, STEPS))
    assert np.all(q <= 0.9 + 1e-7) and np.all(q >= -2.0 - 1e-7)


def test_input_is_not_mutated_and_result_is_new(arm_promp: ProMP) -> None:
    before = arm_promp.mean.copy()
    r = condition_constrained(arm_promp, limits=_limits(arm_promp), steps=STEPS)
    assert r.promp is not arm_promp
    np.testing.assert_array_equal(arm_promp.mean, before)
    np.testing.assert_allclose(r.promp.cov, arm_promp.cov)
    assert r.objective > 0 and r.timings.total >= r.timings.solve


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), 0.5, 0.7, 0.99, "x"])
def test_alpha_outside_open_interval(arm_promp: ProMP, alpha: float) -> None:
    """alpha in (0, 0.5) only: above 0.5 the chance constraint is non-convex (QA: it
    was accepted and treated as 0.5)."""
    with pytest.raises(InvalidInputError, match=r"alpha.*\(0, 0\.5\)") as info:
        condition_constrained(arm_promp, alpha=alpha)
    assert info.value.argument == "alpha"
    if alpha in (0.5, 0.7, 0.99):
        assert "non-convex" in str(info.value)


def test_alpha_just_below_half_is_nearly_the_mean_constraint(arm_promp: ProMP) -> None:
    """alpha -> 0.5 is kappa -> 0: the objective approaches the alpha=None one from above."""
    lim = _limits(arm_promp)
    base = condition_constrained(arm_promp, limits=lim, steps=STEPS)
    near = condition_constrained(arm_promp, limits=lim, alpha=0.49, steps=STEPS)
    assert base.ok and near.ok
    assert base.objective <= near.objective <= 1.2 * base.objective


def test_problem_refuses_negative_kappa() -> None:
    with pytest.raises(InvalidInputError, match="kappa"):
        ConstrainedProblem(np.zeros(2), np.eye(2), kappa=-0.5)


def test_bad_input(arm_promp: ProMP) -> None:
    with pytest.raises(InvalidInputError, match="value"):
        condition_constrained(arm_promp, via_points=[Observation(0.5, [np.nan] * 7)])
    with pytest.raises(InvalidInputError, match="dofs"):
        condition_constrained(arm_promp, via_points=[Observation(0.5, [0.1], dofs=(9,))])
    with pytest.raises(InvalidInputError, match=r"via_points\[0\]\.value.*all DoFs"):
        condition_constrained(arm_promp, via_points=[Observation(0.5, [0.1, 0.2])])
    with pytest.raises(InvalidInputError, match="covariance"):
        condition_constrained(arm_promp, covariance="shrink-it")
    with pytest.raises(InvalidInputError, match="steps"):
        condition_constrained(arm_promp, steps=1)
    with pytest.raises(InvalidInputError, match="position_min"):
        condition_constrained(arm_promp, limits=JointLimits(np.zeros(3), np.ones(3)))
    with pytest.raises(InvalidInputError, match="position_max"):
        condition_constrained(arm_promp, limits=JointLimits(np.ones(7), np.zeros(7)))
    with pytest.raises(InvalidInputError, match="via_points"):
        condition_constrained(arm_promp, via_points=[np.zeros(7)])
    with pytest.raises(InvalidInputError, match="promp"):
        condition_constrained("not a promp")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="radii"):
        PointClearance(arm_promp, np.zeros((1, 7)), [-1.0], np.linspace(0, 1, 5))
    with pytest.raises(InvalidInputError, match="walls"):
        condition_constrained(arm_promp, walls=[Wall(np.ones(3), 1.0)])


def test_contextual_then_constrained_in_one_call() -> None:
    from promplan.solvers.constrained import condition_contextual_constrained
    from promplan.solvers.constrained.scenarios import point_demos
    from promplan.solvers.contextual_promp import fit_contextual_promp

    rng = np.random.default_rng(5)
    demos = point_demos(n_demos=40, n_steps=51, seed=5)
    goals = rng.uniform(-0.5, 0.5, 40)
    t = np.linspace(0, 1, 51)
    demos[:, :, 1] += goals[:, None] * t[None, :]  # the context: the final y
    model = fit_contextual_promp(demos, goals, 10).model
    phase = np.linspace(0, 1, 51)
    goal = 0.3
    cond = model.condition_context(np.array([goal]))
    center = cond.mean_trajectory([0.5])[0]
    cl = PointClearance(model.promp, center[None], [0.3], phase, d_safe=0.05)
    r = condition_contextual_constrained(model, [goal], clearance=cl, steps=51,
                                         walls=[Wall(np.array([0.0, 1.0]), 1.0)])
    assert r.status == "solved"
    y = r.promp.mean_trajectory(phase)
    assert abs(y[-1, 1] - goal) < 0.05  # the context moved the end point
    assert np.linalg.norm(y - center, axis=1).min() - 0.3 >= 0.05 - 1e-6
    # A callable builds the clearance per context (an obstacle pose in the context).
    r2 = condition_contextual_constrained(
        model, [goal], clearance=lambda p, s: PointClearance(p, center[None], [0.3], phase),
        steps=51)
    assert r2.status == "solved"
    with pytest.raises(InvalidInputError, match="context"):
        condition_contextual_constrained(model, [np.nan])
    with pytest.raises(InvalidInputError, match="model"):
        condition_contextual_constrained(cond, [goal])
