"""The demo pipeline: an in-process server and this module as its client.

Stages (each a service operation unless noted):

1. demonstrations on the shipped 7-DoF arm (task-space reaches through CLIK; library);
2. ``fit_promp`` (EM) and ``fit_reduced_promp`` (the latent-space ProMP of the seed);
3. ``condition_constrained`` on the new goal (end-effector position turned into joint
   space by CLIK), the start and the joint limits, then
   ``check_collision`` of that plan against a sphere placed on its path (it collides);
4. ``condition_constrained`` again with the robot-obstacle clearance: the plan clears;
5. REPS in the latent space: rollouts sampled from the plan's distribution, each
   evaluated by ``check_collision`` plus its goal error and effort, re-weighted by the
   ``reps`` dual, refitted by weighted maximum likelihood (library);
6. ``validate``: the improved mean in MuJoCo (computed-torque tracking, contacts, limits);
7. the report (JSON) and pictures (PNG).
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from promplan.clients.client import Client
from promplan.clients.demo.scenario import DemoTask, make_demonstrations, rollout_cost
from promplan.geometry.clik import solve_clik
from promplan.geometry.kinematics import frame_positions
from promplan.geometry.robot import Robot, load_robot
from promplan.service.config import server_config
from promplan.service.operations.promp import model_from_promp, promp_from_model
from promplan.service.server import serve
from promplan.solvers.policy_search import weighted_ml_update
from promplan.solvers.promp import ProMP
from promplan.validation import FloatArray

__all__ = ["free_endpoint", "run_demo", "running_server"]


def free_endpoint() -> str:
    """A free loopback TCP endpoint for the demo's in-process server."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def running_server(workers: int) -> Iterator[str]:
    """Serve promplan in this process (peer mode, loopback, scouting off); yield its
    endpoint. A free port is used so that a ``promplan serve`` already running on the
    default endpoint does not clash with the demo."""
    endpoint = free_endpoint()
    server = serve(server_config(listen=[endpoint]), workers=workers)
    try:
        yield endpoint
    finally:
        server.close()


def _trajectory(promp: ProMP, v: FloatArray, phase: FloatArray, derivative: int = 0
                ) -> FloatArray:
    """Mean trajectories (n_samples, n, d) of ``promp`` for parameter samples ``v``."""
    n, d = phase.shape[0], promp.n_dofs
    H = promp.design(phase, derivative).reshape(n, d, -1)
    base = promp.mean_trajectory(phase, derivative) - H @ promp.mean
    return np.asarray(np.einsum("ndm,sm->snd", H, v) + base[None])


def _min_distance(client: Client, scene: dict[str, Any], Q: FloatArray) -> FloatArray:
    reply: Any = client.request("check_collision", {"robot": "arm7", "scene": scene, "Q": Q})
    return np.asarray(reply.min_distance, dtype=float)


def run_demo(
    out_dir: str | Path,
    *,
    task: DemoTask | None = None,
    iterations: int = 8,
    n_rollouts: int = 24,
    epsilon: float = 0.5,
    n_latent: int = 5,
    workers: int = 2,
    render: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the whole demo; write ``report.json`` and PNGs to ``out_dir``; return the report.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    task : DemoTask, optional
        The task settings (default :class:`DemoTask`).
    iterations, n_rollouts : int
        REPS updates and rollouts per update.
    epsilon : float
        REPS KL bound [nats].
    n_latent : int
        Latent dimensions M_f of the reduced ProMP.
    workers : int
        Worker processes of the in-process server.
    render : bool
        Render a frame of the final plan in MuJoCo (headless).
    log : callable
        Where the terminal summary goes.
    """
    from promplan.clients.demo.pictures import (
        plot_distributions,
        plot_learning_curve,
        render_plan,
    )

    task = task or DemoTask()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    t_lap = t_start

    def lap(stage: str) -> None:
        nonlocal t_lap
        now = time.perf_counter()
        timings[stage] = round(now - t_lap, 4)
        t_lap = now

    robot = load_robot("arm7")
    demos, q_start = make_demonstrations(robot, task)
    lap("demonstrations")
    log(f"[1/7] {len(demos)} demonstrations of {robot.name} ({robot.n_dofs} DoF, "
        f"{task.n_steps} steps, {task.duration} s) made by CLIK")
    report: dict[str, Any] = {"task": asdict(task), "robot": robot.name}
    with running_server(workers) as endpoint, Client(connect=[endpoint], timeout=60.0,
                                                     encoding="binary") as client:
        info: Any = client.request("info", {})
        report["service"] = {"endpoint": endpoint, "version": info.version,
                             "operations": [op.name for op in info.operations]}
        lap("server")
        log(f"      server on {endpoint}: {len(info.operations)} operations")
        report.update(_fit(client, demos, task, n_latent, log))
        lap("fit")
        prior = promp_from_model(report.pop("_prior"))
        report.pop("_reduced")
        planned = _plan(client, robot, prior, q_start, task, log)
        lap("constrained")
        report["conditioning"] = planned["summary"]
        plan_promp: ProMP = planned["promp"]
        scene: dict[str, Any] = planned["scene"]
        explore = exploration_promp(plan_promp, n_latent, task.exploration)
        improved_latent, history = _improve(client, robot, explore, scene, q_start, task,
                                            iterations, n_rollouts, epsilon, log)
        improved = improved_latent
        lap("reps")
        report["reps"] = history
        phase = np.linspace(0.0, 1.0, task.n_steps)
        Q_final = improved.mean_trajectory(phase)
        collision: Any = client.request("check_collision", {"robot": "arm7", "scene": scene,
                                                            "Q": Q_final})
        validation: Any = client.request("validate", {
            "robot": "arm7", "scene": scene, "Q": Q_final, "duration": task.duration})
        lap("validation")
        ee = frame_positions(robot, Q_final[-1:])[0]
        final_min = float(np.min(collision.min_distance))
        report["final"] = {
            "collision_free": bool(collision.collision_free),
            "min_clearance_m": final_min,
            "goal_error_m": float(np.linalg.norm(ee - np.asarray(task.new_goal))),
            "mujoco_success": bool(validation.success),
            "mujoco_reasons": list(validation.reasons),
            "mujoco": validation.report,
        }
        log(f"[6/7] MuJoCo: success={validation.success} "
            f"({'; '.join(validation.reasons) or 'no violation'}), tracking RMS "
            f"{_tracking_rms(validation.report):.4f} rad, collision-free="
            f"{collision.collision_free}, min clearance {final_min:.3f} m, goal error "
            f"{report['final']['goal_error_m']:.4f} m")
        report["scene"] = scene
        report["final_promp"] = model_from_promp(improved).model_dump(mode="json")
    pictures = [
        plot_distributions(out / "distributions.png", prior, improved, demos, phase,
                           task.duration),
        plot_learning_curve(out / "learning_curve.png", history),
    ]
    if render:
        pictures.extend(render_plan(robot, scene, Q_final, out))
    lap("pictures")
    report["pictures"] = [p.name for p in pictures]
    report["timings_s"] = timings
    report["total_s"] = round(time.perf_counter() - t_start, 3)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=_json_default))
    log(f"[7/7] report {out / 'report.json'}, pictures: {', '.join(report['pictures'])}")
    log(f"      total {report['total_s']:.1f} s")
    return report


def _json_default(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _tracking_rms(report: dict[str, Any]) -> float:
    tracking = report.get("tracking", {})
    rms = tracking.get("rms", tracking.get("rms_per_joint", [float("nan")]))
    return float(np.max(rms))


def _fit(client: Client, demos: list[FloatArray], task: DemoTask, n_latent: int,
         log: Callable[[str], None]) -> dict[str, Any]:
    full: Any = client.request("fit_promp", {"demos": demos, "n_basis": 10, "method": "em",
                                             "duration": task.duration, "cov_floor": 1e-4})
    reduced: Any = client.request("fit_reduced_promp", {
        "demos": demos, "n_latent": n_latent, "n_basis": 10, "duration": task.duration})
    log(f"[2/7] ProMP fitted by EM: {full.promp.mean.shape[0]} weights, "
        f"{full.n_iter} iterations; reduced ProMP: {n_latent} latent dims, "
        f"log-likelihood {reduced.log_likelihood[-1]:.1f} after {reduced.n_iter} iterations")
    return {
        "fit": {"weights": int(full.promp.mean.shape[0]), "em_iterations": int(full.n_iter),
                "log_likelihood": float(full.log_likelihood[-1])},
        "reduced_fit": {"n_latent": n_latent, "em_iterations": int(reduced.n_iter),
                        "log_likelihood": float(reduced.log_likelihood[-1])},
        "_prior": full.promp,
        "_reduced": reduced.promp,
    }


def exploration_promp(plan: ProMP, n_latent: int, scale: float) -> ProMP:
    """The latent search distribution of the policy search around the plan.

    ``w = w_plan + U v``, ``v ~ N(0, scale Lambda)``, with ``U (d N_f, M)`` and ``Lambda``
    the ``n_latent`` leading eigenvectors and eigenvalues of the plan's (conditioned)
    weight covariance: the directions the demonstrations vary in that keep the
    via-points (their variance is zero at the start and the goal). A ProMP with a
    projection and an offset, so every ProMP operation applies to it.
    """
    vals, vecs = np.linalg.eigh(plan.weight_cov())
    order = np.argsort(vals)[::-1][:n_latent]
    lam = np.maximum(vals[order], 1e-12 * max(float(vals.max()), 1e-300))
    return ProMP(basis=plan.basis, n_dofs=plan.n_dofs, mean=np.zeros(len(order)),
                 cov=np.diag(scale * lam), noise_cov=plan.noise_cov,
                 projection=vecs[:, order], offset=plan.weight_mean(),
                 duration=plan.duration)


def _plan(client: Client, robot: Robot, prior: ProMP, q_start: FloatArray,
          task: DemoTask, log: Callable[[str], None]) -> dict[str, Any]:
    # The new goal in joint space: CLIK from the prior's final configuration (the
    # redundancy resolved near the demonstrations).
    q_end = prior.mean_trajectory(np.array([1.0]))[0]
    ik = solve_clik(robot, np.asarray(task.new_goal), q0=q_end)
    base_request: dict[str, Any] = {
        "promp": model_from_promp(prior),
        "via_points": [{"phase": 0.0, "value": q_start}, {"phase": 1.0, "value": ik.q}],
        "robot": "arm7", "robot_limits": True, "steps": task.n_steps, "n_steps": task.n_steps,
    }
    first: Any = client.request("condition_constrained", base_request)
    Q_goal = np.asarray(first.mean)
    path = frame_positions(robot, Q_goal)
    # The obstacle: a sphere centred on the end-effector path, as near the middle as
    # possible while the start and goal configurations stay clear of it.
    for fraction in (0.5, 0.45, 0.55, 0.4, 0.6, 0.35, 0.65, 0.3, 0.7):
        centre = path[round(fraction * (len(path) - 1))]
        scene = {"obstacles": [{"name": "ball", "shape": "sphere",
                                "radius": task.obstacle_radius,
                                "pose": {"position": centre.tolist()}}]}
        hit: Any = client.request("check_collision", {"robot": "arm7", "scene": scene,
                                                      "Q": Q_goal})
        ends = np.asarray(hit.min_distance)[[0, -1]]
        if np.all(ends > 2 * task.d_safe):
            break
    log(f"[3/7] conditioned on the new goal {list(task.new_goal)} m: {first.status}; a "
        f"{task.obstacle_radius} m sphere on its path -> collision-free={hit.collision_free}"
        f" (min distance {float(np.min(hit.min_distance)):.3f} m)")
    clear_request = dict(base_request, scene=scene,
                         clearance={"d_safe": task.d_safe, "steps": 2 * task.n_steps})
    second: Any = client.request("condition_constrained", clear_request)
    Q_clear = np.asarray(second.mean)
    check: Any = client.request("check_collision", {"robot": "arm7", "scene": scene,
                                                    "Q": Q_clear})
    log(f"[4/7] with clearance >= {task.d_safe} m: {second.status} in {second.iterations} "
        f"SQP iterations; min distance {float(np.min(check.min_distance)):.3f} m")
    return {
        "promp": promp_from_model(second.promp),
        "scene": scene,
        "summary": {
            "goal_only": {"status": first.status, "collision_free": bool(hit.collision_free),
                          "min_distance_m": float(np.min(hit.min_distance))},
            "with_clearance": {"status": second.status, "iterations": int(second.iterations),
                               "collision_free": bool(check.collision_free),
                               "min_distance_m": float(np.min(check.min_distance)),
                               "residuals": second.residuals},
        },
    }


def _improve(client: Client, robot: Robot, promp: ProMP, scene: dict[str, Any],
             q_start: FloatArray, task: DemoTask, iterations: int, n_rollouts: int,
             epsilon: float, log: Callable[[str], None]
             ) -> tuple[ProMP, list[dict[str, Any]]]:
    rng = np.random.default_rng(task.seed)
    phase = np.linspace(0.0, 1.0, task.n_steps)
    dt = task.duration / (task.n_steps - 1)
    goal = np.asarray(task.new_goal)
    mean, cov = promp.mean.copy(), promp.cov.copy()

    def evaluate(v: FloatArray) -> FloatArray:
        Q = _trajectory(promp, v, phase)
        Qd = _trajectory(promp, v, phase, derivative=1)
        Qdd = _trajectory(promp, v, phase, derivative=2)
        ee = frame_positions(robot, Q[:, -1, :])
        dmin = np.stack([_min_distance(client, scene, q) for q in Q])
        start_error = np.sum((Q[:, 0, :] - q_start) ** 2, axis=1)
        return rollout_cost(ee, goal, Qdd, dmin, task.d_safe, task.d_prefer, dt,
                            q=Q, qd=Qd, q_min=robot.q_min, q_max=robot.q_max,
                            v_max=robot.v_max) + 1e3 * start_error

    history: list[dict[str, Any]] = []
    for it in range(iterations + 1):
        mean_cost = float(evaluate(mean[None])[0])
        if it == iterations:
            history.append({"iteration": it, "mean_cost": mean_cost})
            break
        v = rng.multivariate_normal(mean, cov, size=n_rollouts)
        costs = evaluate(v)
        reply: Any = client.request("reps", {"returns": -costs, "epsilon": epsilon})
        update = weighted_ml_update(v, np.asarray(reply.weights), mean, cov)
        history.append({"iteration": it, "mean_cost": mean_cost,
                        "rollout_cost_mean": float(costs.mean()),
                        "rollout_cost_min": float(costs.min()),
                        "eta": reply.eta, "sample_kl": float(reply.sample_kl),
                        "gaussian_kl": float(update.kl)})
        mean, cov = np.asarray(update.mean), np.asarray(update.cov)
    first, last = history[0]["mean_cost"], history[-1]["mean_cost"]
    log(f"[5/7] REPS in the {promp.n_params}-dim latent space: {iterations} updates x "
        f"{n_rollouts} rollouts; cost of the mean {first:.3f} -> {last:.3f}")
    return promp.with_params(mean, cov), history
