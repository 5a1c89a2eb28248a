"""Error replies of ``plan`` and ``condition_constrained`` name the request's own fields
(QA finding 7): not the library's argument names (``limits.position_min`` for a ProMP
of the wrong DoF count, ``clearance.centers``, ``task_via_point.position``, ``frame``)
nor plan's internal via-point indices for its ``start`` and ``goal``."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from promplan.clients.demo.scenario import DemoTask, make_demonstrations
from promplan.geometry.robot import load_robot
from promplan.service.dispatch import service_error_from
from promplan.service.operations import call
from promplan.solvers.constrained.scenarios import point_demos


@pytest.fixture(scope="module")
def models() -> dict[str, Any]:
    robot = load_robot("arm7")
    ds, _ = make_demonstrations(robot, DemoTask(n_demos=4))
    arm = call("fit_promp", {"demos": [d.tolist() for d in ds], "n_basis": 8,
                             "duration": 2.0}).promp.model_dump()
    point = call("fit_promp", {"demos": [d.tolist() for d in point_demos(n_demos=10,
                                                                          n_steps=40)],
                               "n_basis": 8}).promp.model_dump()
    return {"arm": arm, "point": point, "robot": robot}


def _error(operation: str, params: dict[str, Any]) -> Any:
    try:
        call(operation, params)
    except Exception as exc:  # the wire error the dispatcher would send
        return service_error_from(exc)
    pytest.fail(f"{operation} accepted {params!r}")


def test_plan_with_demos_of_another_dof_count_names_demos() -> None:
    err = _error("plan", {"demos": [np.zeros((20, 3)).tolist()], "n_steps": 30})
    assert (err.code, err.field) == ("invalid_request", "params.demos")
    assert "3 columns" in str(err) and "7 joints" in str(err)


def test_plan_with_a_promp_of_another_dof_count_names_promp_n_dofs(models: Any) -> None:
    err = _error("plan", {"promp": models["point"], "n_steps": 30})
    assert (err.code, err.field) == ("invalid_request", "params.promp.n_dofs")
    assert "2 DoFs" in str(err)


def test_robot_limits_on_a_promp_of_another_dof_count_name_promp_n_dofs(models: Any) -> None:
    err = _error("condition_constrained", {"promp": models["point"], "robot": "arm7",
                                           "robot_limits": True})
    assert (err.code, err.field) == ("invalid_request", "params.promp.n_dofs")


@pytest.mark.parametrize(("clearance", "field"), [
    ({"centers": [[1, 0, 0]], "radii": [0.1]}, "centers"),
    ({"centers": [[1, 0]], "radii": [0.1, 0.2]}, "radii"),
    ({"centers": [[1, 0]], "radii": [-0.1]}, "radii"),
    ({"centers": [[1, 0]], "radii": [0.1], "dofs": [0, 5]}, "dofs"),
])
def test_point_clearance_errors_name_point_clearance(models: Any, clearance: Any,
                                                      field: str) -> None:
    err = _error("condition_constrained", {"promp": models["point"],
                                           "point_clearance": clearance})
    assert (err.code, err.field) == ("invalid_request", f"params.point_clearance.{field}")
    assert f"point_clearance.{field}" in str(err)


@pytest.mark.parametrize(("point", "field"), [
    ({"phase": 0.5, "position": [0.0, 0.0]}, "position"),
    ({"phase": 0.5, "position": [0.3, 0.2, 0.4], "frame": "nope"}, "frame"),
])
def test_task_via_point_errors_name_the_list_entry(models: Any, point: Any,
                                                   field: str) -> None:
    good = {"phase": 0.3, "position": [0.3, 0.2, 0.4]}
    err = _error("condition_constrained", {"promp": models["arm"], "robot": "arm7",
                                           "task_via_points": [good, point]})
    assert (err.code, err.field) == ("invalid_request", f"params.task_via_points[1].{field}")
    if field == "frame":
        assert "'link7'" in str(err)  # the valid frames are listed


@pytest.mark.parametrize(("name", "phase"), [("goal", 1.0), ("start", 0.0)])
@pytest.mark.parametrize("n_via", [0, 1])
def test_an_infeasible_plan_names_its_goal_or_start(models: Any, name: str, phase: float,
                                                     n_via: int) -> None:
    robot = models["robot"]
    q = np.zeros(7)
    q[3] = robot.q_max[3] + 0.5  # beyond the joint's upper limit
    mid = np.asarray(call("plan", {"promp": models["arm"], "n_steps": 3}).Q)[1]
    via = [{"phase": 0.5, "value": mid.tolist()}][:n_via]
    err = _error("plan", {"promp": models["arm"], "n_steps": 30, name: q.tolist(),
                          "via_points": via})
    assert err.code == "infeasible"
    assert f"{name} (equal, item 3, phase {phase:.3g})" in str(err)
    assert "via_point[" not in str(err)


def test_a_clearance_conflict_names_its_link_pair(models: Any) -> None:
    # self-clearance beyond what link5/link7 can reach (0.03 m), the goal pinned
    goal = np.asarray(call("plan", {"promp": models["arm"], "n_steps": 2}).Q)[-1]
    params = {"promp": models["arm"], "robot": "arm7", "robot_limits": True,
              "via_points": [{"phase": 1.0, "value": goal.tolist()}],
              "clearance": {"self_collision": True, "d_safe": 0.05, "self_d_safe": 0.05,
                            "steps": 40}}
    err = _error("condition_constrained", params)
    assert err.code == "infeasible" and "[link5/link7]" in str(err)
    # by default the self pairs keep min(d_safe, 0.02 m): feasible
    del params["clearance"]["self_d_safe"]
    assert call("condition_constrained", params).status == "solved"


def test_condition_constrained_limits_hold_between_a_coarse_grid(models: Any) -> None:
    # steps=10: 1.3 % above the velocity limit between the grid phases (the library's
    # grid semantics); the operation refines the grid until they hold along the movement
    from promplan.service.operations.promp import ProMPModel, promp_from_model
    from promplan.solvers.constrained.limits import LIMIT_TOLERANCE

    prior = promp_from_model(ProMPModel.model_validate(models["arm"]))
    dense = np.linspace(0, 1, 20_001)
    vmax = 0.8 * np.abs(prior.mean_trajectory(dense, 1)).max(0)
    params = {"promp": models["arm"], "limits": {"velocity_max": vmax.tolist()},
              "steps": 10, "n_steps": 60}
    reply = call("condition_constrained", params)
    assert reply.status == "solved", reply.message
    v = promp_from_model(reply.promp).mean_trajectory(dense, 1)
    assert np.all(np.abs(v) <= vmax + LIMIT_TOLERANCE * np.maximum(1, vmax))
    assert reply.residuals["limit_excess"] <= LIMIT_TOLERANCE
    grid_only = call("condition_constrained", {**params, "limits_along": False})
    v = promp_from_model(grid_only.promp).mean_trajectory(dense, 1)
    assert np.max(np.abs(v) / vmax) > 1 + 1e-4  # what the grid alone gives


def test_a_clearance_option_the_backend_refuses_names_the_clearance_field(
        models: dict[str, Any]) -> None:
    # (QA6a #8: fcl has no half-space; the error named params.backend, no request field)
    scene = {"obstacles": [{"name": "floor", "shape": "halfspace",
                            "pose": {"position": [0.0, 0.0, 0.0]}}]}
    err = _error("condition_constrained", {"promp": models["arm"], "robot": "arm7",
                                           "scene": scene, "clearance": {"backend": "fcl"}})
    assert (err.code, err.field) == ("invalid_request", "params.clearance.backend")
    assert "halfspace" in str(err).lower() or "half-space" in str(err).lower()


@pytest.mark.parametrize("activation", [0.0, -0.1])
def test_a_clearance_without_an_activation_band_is_refused(
        models: dict[str, Any], activation: float) -> None:
    # (QA6a #7: 0 was accepted and ended not_converged on a problem 1e-4 m solves)
    scene = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05,
                            "pose": {"position": [0.4, 0.0, 0.6]}}]}
    err = _error("condition_constrained", {"promp": models["arm"], "robot": "arm7",
                                           "scene": scene,
                                           "clearance": {"activation": activation}})
    assert (err.code, err.field) == ("invalid_request", "params.clearance.activation")
