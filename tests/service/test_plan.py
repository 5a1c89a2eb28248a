"""``plan`` end to end in-process: it avoids the obstacles of its scene, checks
self-collision, and validates over the movement's own duration."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from promplan.clients.demo.scenario import DemoTask, make_demonstrations
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.robot import load_robot
from promplan.service.operations import call, registry


@pytest.fixture(scope="module")
def demos() -> tuple[list[list[Any]], np.ndarray]:
    if "plan" not in registry():
        pytest.fail("plan needs every capability (all are installed in CI)")
    robot = load_robot("arm7")
    ds, q0 = make_demonstrations(robot, DemoTask(n_demos=8))
    return [d.tolist() for d in ds], q0


def test_plan_keeps_every_link_clear_of_an_obstacle_on_its_path(demos: Any) -> None:
    ds, _ = demos
    free = call("plan", {"demos": ds, "duration": 3.0, "n_steps": 60})
    robot = load_robot("arm7")
    ball = frame_positions(robot, free.Q[30][None])[0]  # the free plan's hand at mid-way
    scene = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05,
                            "pose": {"position": ball.tolist()}}]}
    params = {"demos": ds, "duration": 3.0, "n_steps": 60, "scene": scene}
    checked_only = call("plan", {**params, "avoid_collisions": False})
    assert not checked_only.collision.collision_free and not checked_only.ok
    np.testing.assert_allclose(checked_only.Q, free.Q)
    avoided = call("plan", {**params, "clearance": {"d_safe": 0.03}})
    assert avoided.conditioning.status == "solved"
    assert avoided.collision.collision_free
    # coal's distances on the returned waypoints: every link at least d_safe from it
    assert min(avoided.collision.min_distance) >= 0.03 - 1e-4
    default = call("plan", params)  # obstacles in the scene: avoided by default (0.02 m)
    assert default.ok and min(default.collision.min_distance) >= 0.02 - 1e-4


def test_plan_avoids_a_self_collision_and_reports_it_when_only_checking(demos: Any) -> None:
    ds, q0 = demos
    params = {"demos": ds, "duration": 3.0, "start": q0.tolist()}
    checked = call("plan", {**params, "avoid_collisions": False, "n_steps": 200})
    check = call("check_collision", {"Q": checked.Q, "self_collision": True})
    assert not check.collision_free  # this start bends link2 into link4 at the end
    assert not checked.collision.collision_free and not checked.ok
    assert checked.collision.first_collision == check.first_collision
    assert frozenset({"link2", "link4"}) in {frozenset(p) for p in check.colliding_pairs}
    avoided = call("plan", params)  # conditioned again with a self-clearance of 0.02 m
    assert "condition with self-clearance" in avoided.timings_ms
    assert avoided.conditioning.status == "solved" and avoided.ok
    # warm-started from the first plan, which holds the limits already (from the
    # prior's mean the SQP restored them first: 96 iterations)
    assert avoided.conditioning.iterations <= 15
    again = call("check_collision", {"Q": avoided.Q, "self_collision": True})
    assert again.collision_free and min(again.min_distance) >= 0.02 - 1e-4
    np.testing.assert_allclose(avoided.Q[0], q0, atol=1e-6)  # the start still holds


def test_plan_validates_over_the_promp_duration_or_the_given_one(demos: Any) -> None:
    ds, _ = demos
    fitted = call("fit_promp", {"demos": ds, "n_basis": 10, "duration": 6.0}).promp
    base = {"promp": fitted.model_dump(), "goal": np.asarray(ds[0])[-1].tolist(),
            "n_steps": 40, "validate_in_mujoco": True}
    own = call("plan", base)
    assert own.validation is not None and own.validation.report["duration"] == 6.0
    assert own.conditioning.promp.duration == 6.0
    retimed = call("plan", {**base, "duration": 4.0})
    assert retimed.validation is not None and retimed.validation.report["duration"] == 4.0
    assert retimed.conditioning.promp.duration == 4.0


@pytest.mark.parametrize("n_steps", [5, 10])
def test_a_coarsely_sampled_plan_is_validated_as_the_movement_it_is(
        demos: Any, n_steps: int) -> None:
    # MuJoCo executed a spline through the few returned waypoints, which overshot the
    # velocity limit the plan holds (5 steps: by 1.64 rad/s): validation failed on a
    # valid plan; it executes the plan's mean at LIMIT_STEPS phases now
    from promplan.service.operations.constrained import LIMIT_STEPS
    from promplan.service.operations.plan import executed_path
    from promplan.service.operations.promp import promp_from_model

    ds, _ = demos
    reply = call("plan", {"demos": ds, "duration": 0.5, "n_steps": n_steps,
                          "validate_in_mujoco": True})
    assert reply.conditioning.status == "solved"
    assert reply.validation is not None
    assert reply.validation.success, reply.validation.reasons
    assert reply.ok
    path = executed_path(promp_from_model(reply.conditioning.promp), reply.Q)
    assert path.shape == (LIMIT_STEPS, reply.Q.shape[1])
    np.testing.assert_allclose(path[[0, -1]], reply.Q[[0, -1]], atol=1e-12)


@pytest.mark.parametrize("operation", ["plan", "condition_constrained"])
def test_a_chance_level_of_one_half_or_more_is_refused_on_params_alpha(
        operation: str) -> None:
    # above 0.5 the chance row would loosen the bound (kappa < 0: not convex)
    import promplan_op_examples

    from promplan.service.codec import decode_json, encode_json
    from promplan.service.dispatch import serve_request

    params = {**promplan_op_examples.examples()[operation], "alpha": 0.7}
    payload = encode_json({"schema": 1, "params": params})
    error = decode_json(serve_request(operation, payload, "json").payload)["error"]
    assert (error["code"], error["field"]) == ("invalid_request", "params.alpha")
    assert "0.5" in error["message"]


def test_a_validation_longer_than_the_step_limit_names_params_duration() -> None:
    from promplan.service.codec import decode_json, encode_json
    from promplan.service.dispatch import serve_request

    params = {"Q": np.zeros((2, 7)), "duration": 500.0}  # 500,000 steps of 1 ms
    payload = encode_json({"schema": 1, "params": params})
    error = decode_json(serve_request("validate", payload, "json").payload)["error"]
    assert (error["code"], error["field"]) == ("invalid_request", "params.duration")
    assert "200000 simulation steps" in error["message"] and "raise sim_dt" in error["message"]


def test_a_given_clearance_also_avoids_self_collision_when_needed(demos: Any) -> None:
    ds, q0 = demos
    far = {"obstacles": [{"name": "far", "shape": "sphere", "radius": 0.03,
                          "pose": {"position": [-0.6, -0.6, 1.6]}}]}
    params = {"demos": ds, "duration": 3.0, "start": q0.tolist(), "scene": far,
              "clearance": {"d_safe": 0.03}}
    reply = call("plan", params)  # the user's d_safe, the self pairs added on demand
    assert "condition with self-clearance" in reply.timings_ms and reply.ok
    check = call("check_collision", {"Q": reply.Q, "self_collision": True, "scene": far})
    # the self pairs at their own margin, min(d_safe, 0.02 m) by default
    assert check.collision_free and min(check.min_distance) >= 0.02 - 1e-4
    own = call("plan", {**params, "clearance": {"d_safe": 0.03, "self_d_safe": 0.03}})
    assert "condition with self-clearance" in own.timings_ms and own.ok
    check = call("check_collision", {"Q": own.Q, "self_collision": True, "scene": far})
    assert check.collision_free and min(check.min_distance) >= 0.03 - 1e-4
    never = call("plan", {**params, "clearance": {"d_safe": 0.03, "self_collision": False}})
    assert "condition with self-clearance" not in never.timings_ms and not never.ok


def test_links_closer_than_d_safe_at_the_start_give_a_plan_not_an_error(demos: Any) -> None:
    ds, _ = demos
    q = [-0.1851, 1.95, -1.6583, -2.4687, -0.166, 0.353, -0.3003]  # link2/link4 1.47 cm
    assert call("check_collision", {"Q": [q], "self_collision": True}).collision_free
    far = {"obstacles": [{"name": "far", "shape": "sphere", "radius": 0.03,
                          "pose": {"position": [-0.6, -0.6, 1.6]}}]}
    reply = call("plan", {"demos": ds, "duration": 3.0, "n_steps": 60, "start": q,
                          "scene": far})
    np.testing.assert_allclose(reply.Q[0], q, atol=1e-6)
    check = call("check_collision", {"Q": reply.Q, "self_collision": True, "scene": far})
    assert reply.collision.collision_free == check.collision_free
    assert reply.ok == (reply.conditioning.status == "solved" and check.collision_free)


@pytest.mark.parametrize(("duration", "n_steps"), [(0.5, 5), (0.5, 10), (0.5, 1000)])
def test_plan_limits_hold_along_the_movement_whatever_n_steps(
        demos: Any, duration: float, n_steps: int) -> None:
    # The limits were enforced on min(n_steps, 200) phases: n_steps=5 reached 2.28 v_max
    # between them (ok true), n_steps=1000 1.0008 v_max at the returned waypoints.
    from promplan.service.operations.promp import promp_from_model
    from promplan.solvers.constrained.limits import LIMIT_TOLERANCE

    ds, _ = demos
    robot = load_robot("arm7")
    reply = call("plan", {"demos": ds, "duration": duration, "n_steps": n_steps})
    assert reply.ok and reply.conditioning.status == "solved"
    promp = promp_from_model(reply.conditioning.promp)
    allowed = robot.v_max * (1 + LIMIT_TOLERANCE)
    waypoints = np.linspace(0, 1, n_steps)
    assert np.all(np.abs(promp.mean_trajectory(waypoints, 1)) <= allowed)
    dense = np.linspace(0, 1, 50_001)
    assert np.all(np.abs(promp.mean_trajectory(dense, 1)) <= allowed)
    Q = promp.mean_trajectory(dense)
    assert max(np.max(Q - robot.q_max), np.max(robot.q_min - Q)) <= LIMIT_TOLERANCE
    np.testing.assert_allclose(reply.Q, promp.mean_trajectory(waypoints), atol=1e-12)
    assert reply.conditioning.residuals["limit_excess"] <= LIMIT_TOLERANCE


def test_the_plan_does_not_depend_on_the_output_sampling(demos: Any) -> None:
    ds, _ = demos
    coarse, fine = (call("plan", {"demos": ds, "duration": 0.5, "n_steps": n})
                    for n in (5, 400))
    # (the same optimum up to the limit tolerance; this prior is far too fast for 0.5 s,
    # |z|^2 = 1.8e7, so the plans themselves agree to about 2e-3 rad only)
    np.testing.assert_allclose(coarse.conditioning.objective, fine.conditioning.objective,
                               rtol=1e-6)
    np.testing.assert_allclose(coarse.Q, np.asarray(fine.Q)[::99], atol=5e-3)


def test_plan_says_where_limits_are_exceeded_when_the_rounds_run_out(
        demos: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    import promplan.solvers.constrained.limits_along as limits_along

    monkeypatch.setattr(limits_along, "LIMIT_ROUNDS", 0)
    ds, _ = demos
    reply = call("plan", {"demos": ds, "duration": 0.5, "n_steps": 5})
    assert not reply.ok and reply.conditioning.status == "not_converged"
    assert "velocity_limit" in reply.conditioning.message
    assert reply.conditioning.residuals["limit_excess"] > 1e-6


def test_self_clearance_has_its_own_margin_below_a_large_d_safe(demos: Any) -> None:
    # d_safe 0.04 for the obstacles: the self-clearance re-conditioning used it for the
    # link pairs too, which arm7 can never meet (link5/link7 at most 0.03 m apart), and
    # the self-colliding first plan was kept silently (ok false, message '')
    ds, q0 = demos
    params = {"demos": ds, "duration": 3.0, "start": q0.tolist()}
    reply = call("plan", {**params, "clearance": {"d_safe": 0.04}})
    assert "condition with self-clearance" in reply.timings_ms
    assert reply.ok and reply.collision.collision_free
    check = call("check_collision", {"Q": reply.Q, "self_collision": True})
    assert min(check.min_distance) >= 0.02 - 1e-4  # min(d_safe, 0.02 m)


def test_an_infeasible_self_clearance_says_why(demos: Any) -> None:
    ds, q0 = demos
    params = {"demos": ds, "duration": 3.0, "start": q0.tolist(),
              "clearance": {"d_safe": 0.04, "self_d_safe": 0.04}}
    reply = call("plan", params)
    assert not reply.ok and not reply.collision.collision_free
    assert "condition with self-clearance" in reply.timings_ms
    assert reply.conditioning.message.startswith("condition with self-clearance")
    assert "link5/link7" in reply.conditioning.message and "start" in reply.conditioning.message


def test_a_task_goal_inside_an_obstacle_is_infeasible_naming_the_pair(demos: Any) -> None:
    """The hand cannot be at the centre of a ball that every link must clear: an
    ``infeasible`` error at once, naming the task point and the link/obstacle pair
    (before: the SQP's 100 iterations, then ``not_converged``)."""
    from promplan.service.errors import Infeasible

    ds, _ = demos
    free = call("plan", {"demos": ds, "duration": 3.0, "n_steps": 60})
    goal = frame_positions(load_robot("arm7"), free.Q[-1][None])[0]
    scene = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.05,
                            "pose": {"position": goal.tolist()}}]}
    with pytest.raises(Infeasible) as info:
        call("plan", {"demos": ds, "duration": 3.0, "n_steps": 60, "scene": scene,
                      "task_goal": goal.tolist()})
    text = str(info.value)
    assert "task_via_point" in text and "/ball" in text and "clearance" in text
