"""Results are new, immutable objects: the ProMP of an infeasible request without
via-points is not the input object, and warm starts are read-only (QA finding 4)."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pytest

from promplan.solvers.constrained import (
    JointLimits,
    PointClearance,
    WarmStart,
    condition_constrained,
)
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.constrained.scenarios import arm_reaching, frank_2d, reaching_demos
from promplan.solvers.promp import ProMP, fit_promp


@pytest.fixture(scope="module")
def arm_promp() -> ProMP:
    return fit_promp(reaching_demos(n_steps=60), 10, duration=2.0).promp


def _assert_frozen(value: object) -> None:
    if isinstance(value, np.ndarray):
        assert not value.flags.writeable
        with pytest.raises(ValueError):
            value[...] = 0
    elif isinstance(value, MappingProxyType):
        with pytest.raises(TypeError):
            value["x"] = 1  # type: ignore[index]
        for v in value.values():
            _assert_frozen(v)


def test_infeasible_without_via_points_returns_a_new_promp(arm_promp: ProMP) -> None:
    # A position band narrower than 2 kappa sigma_t of the prior: no chance-constrained plan.
    lim = JointLimits(np.full(7, -1e-3), np.full(7, 1e-3))
    before = arm_promp.mean.copy()
    r = condition_constrained(arm_promp, limits=lim, alpha=0.05, steps=60)
    assert r.status == "infeasible"
    assert r.promp is not arm_promp
    np.testing.assert_array_equal(r.promp.mean, arm_promp.mean)
    np.testing.assert_array_equal(r.promp.cov, arm_promp.cov)
    np.testing.assert_array_equal(arm_promp.mean, before)


def test_warm_start_is_read_only(arm_promp: ProMP) -> None:
    lim = JointLimits(np.full(7, -2.5), np.full(7, 2.5),
                      velocity_max=0.8 * np.abs(arm_promp.mean_trajectory(
                          np.linspace(0, 1, 60), 1)).max(axis=0) + 1e-3)
    r = condition_constrained(arm_promp, limits=lim, steps=60)
    assert r.ok and r.objective > 0
    ws = r.warm_start
    assert isinstance(ws, WarmStart) and isinstance(ws.active, MappingProxyType)
    _assert_frozen(ws.z)
    _assert_frozen(ws.active)
    assert ws.active["linear"].any()
    with pytest.raises(AttributeError):
        ws.z = np.zeros(3)  # type: ignore[misc]
    # ... and still works as a warm start.
    again = condition_constrained(arm_promp, limits=lim, steps=60, warm_start=ws)
    assert again.ok and abs(again.objective - r.objective) <= 1e-9 * r.objective


def test_warm_start_copies_what_it_is_given() -> None:
    z = np.ones(3)
    rows = np.array([True, False])
    ws = WarmStart(z, {"linear": rows, "refined_phases": {0: [0.1, 0.2]}})
    z[0] = 5.0
    rows[1] = True
    assert ws.z[0] == 1.0 and not ws.active["linear"][1]
    assert z.flags.writeable
    _assert_frozen(ws.active)
    assert ws.active["refined_phases"][0] == (0.1, 0.2)


def test_refined_warm_start_is_read_only() -> None:
    arm = arm_reaching(1, n_steps=40, n_basis=10)
    clear = RobotClearance(arm.promp, arm.robot, arm.scene, np.linspace(0, 1, 12),
                           d_safe=0.02)
    r = condition_constrained(arm.promp, via_points=[arm.goal], clearance=clear, steps=40)
    assert r.status in ("solved", "not_converged")
    _assert_frozen(r.warm_start.active)
    assert isinstance(r.warm_start.active["refined_phases"], MappingProxyType)


def test_point_clearance_result_arrays_read_only() -> None:
    s = frank_2d(1)
    phase = np.linspace(0, 1, s.steps)
    center = s.promp.mean_trajectory([0.5])[0]
    clear = PointClearance(s.promp, center[None], [0.3], phase, d_safe=0.05)
    r = condition_constrained(s.promp, via_points=s.via_points, clearance=clear, steps=s.steps)
    assert r.ok
    _assert_frozen(r.warm_start.z)
