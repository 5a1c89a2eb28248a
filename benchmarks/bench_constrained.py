"""Constrained conditioning benchmarks.

1. Frank et al.'s 2D setups (2-DoF point ProMP, 101 steps, 10 basis, 1 to 3 circles of
   radius 0.3 to 0.6, a via-point, a wall), chance level alpha = 0.05: KL to the prior,
   violation rates from sampled paths, runtime; promplan's QP/SQP (kept and scaled
   covariance) against the CasADi reimplementation of Frank et al.'s objective (mean +
   Cholesky factor, unscented chance constraints, 500 L-BFGS iterations in IPOPT; their
   own code cannot run here), for the 1-obstacle setup (20 to 60 s per setup; the 2- and
   3-obstacle figures measured once are in docs/constrained.md). The CasADi symbolic
   build is timed separately.
2. Workload C1 (the arm7, 100 steps, 20 basis per joint, joint position and velocity
   limits, a new goal, 1 to 3 spheres on the prior mean path): time per constrained
   conditioning, cold and warm-started, and the QP backends.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from benchmarks.common import median_time, print_table


def _frank_rows(quick: bool) -> list[list[Any]]:
    from promplan.solvers.constrained import PointClearance, condition_constrained
    from promplan.solvers.constrained.evaluation import estimate_violation_rate
    from promplan.solvers.constrained.ipopt import solve_frank
    from promplan.solvers.constrained.limits import wall_blocks
    from promplan.solvers.constrained.scenarios import frank_2d
    from promplan.solvers.constrained.viapoints import via_point_blocks
    from promplan.solvers.linalg import gaussian_kl
    from promplan.solvers.promp import Observation

    alpha = 0.05
    n_samples = 10_000 if quick else 100_000
    rows: list[list[Any]] = []
    for k in ((1,) if quick else (1, 2, 3)):
        s = frank_2d(k)
        phase = np.linspace(0, 1, s.steps)
        # A soft via-point (std 0.01) keeps every covariance full rank, so that the KL
        # to the prior is finite for both methods.
        vias = [Observation(v.phase, v.value, noise=1e-4) for v in s.via_points]
        cl = PointClearance(s.promp, s.centers, s.radii, phase, d_safe=0.0)
        prior = s.promp

        def ours(cov: str, cl: Any = cl, vias: Any = vias, s: Any = s) -> Any:
            return condition_constrained(s.promp, via_points=vias, walls=s.walls,
                                         clearance=cl, alpha=alpha, steps=s.steps,
                                         covariance=cov)

        for cov in ("keep", "scale"):
            r = ours(cov)
            t = median_time(partial(ours, cov), repeat=3 if quick else 7)
            ev = estimate_violation_rate(r.promp, walls=s.walls, clearance=[cl],
                                         steps=s.steps, n_samples=n_samples)
            kl = gaussian_kl(r.promp.mean, r.promp.cov, prior.mean, prior.cov)
            rows.append([k, f"promplan SQP ({cov})", r.status, kl,
                         ev.families["clearance"][0], ev.path_rate, t * 1e3, ""])
        if k > 1:  # the reimplementation costs 20-60 s per setup: 1 obstacle only
            continue
        wb = wall_blocks(s.promp, s.walls, phase)[0]
        vb = via_point_blocks(s.promp, s.via_points)[0]
        fr = solve_frank(prior.mean, prior.cov, [cl], linear=[(wb.A, wb.upper)],
                         equalities=[(vb.A, vb.lower)], alpha=alpha, max_iter=500)
        frank = prior.with_params(fr.mean, fr.cov)
        ev = estimate_violation_rate(frank, walls=s.walls, clearance=[cl], steps=s.steps,
                                     n_samples=n_samples)
        rows.append([k, "Frank et al. objective (CasADi/IPOPT, 500 L-BFGS)", fr.status, fr.kl,
                     ev.families["clearance"][0], ev.path_rate, fr.time * 1e3,
                     f"{fr.iterations} it., +{fr.build_time:.1f} s symbolic build"])
    return rows


def _arm_rows(quick: bool) -> tuple[list[list[Any]], list[list[Any]]]:
    from promplan.geometry.collision import check_trajectory
    from promplan.solvers.constrained import (
        JointLimits,
        QPOptions,
        SQPOptions,
        condition_constrained,
    )
    from promplan.solvers.constrained.robot_clearance import RobotClearance
    from promplan.solvers.constrained.scenarios import arm_reaching

    rows: list[list[Any]] = []
    backend_rows: list[list[Any]] = []
    repeat = 3 if quick else 9
    for k in ((1, 3) if quick else (1, 2, 3)):
        a = arm_reaching(k)
        phase = np.linspace(0, 1, a.steps)
        cl = RobotClearance(a.promp, a.robot, a.scene, phase, d_safe=0.02)
        lim = JointLimits.from_robot(a.robot)

        def run(ws: Any = None, opts: Any = None, a: Any = a, cl: Any = cl,
                lim: Any = lim) -> Any:
            return condition_constrained(a.promp, via_points=[a.goal], limits=lim,
                                         clearance=cl, steps=a.steps, warm_start=ws,
                                         options=opts)

        r = run()
        cold = median_time(run, repeat=repeat)
        warm = median_time(partial(run, r.warm_start), repeat=repeat)
        rw = run(r.warm_start)
        dist = check_trajectory(a.robot, a.scene, r.promp.mean_trajectory(phase)).distance
        rows.append([k, r.status, r.iterations, rw.iterations, cold * 1e3, warm * 1e3,
                     float(np.min(np.asarray(dist)))])
        if k == 1:
            for solver in ("ldp", "clarabel", "osqp"):
                opts = SQPOptions(qp=QPOptions(solver=solver))
                rs = run(opts=opts)
                ts = median_time(partial(run, None, opts), repeat=1 if solver == "osqp" else 3)
                backend_rows.append([solver, rs.status, rs.iterations, ts * 1e3,
                                     rs.objective])
    return rows, backend_rows


def main(quick: bool = False) -> None:
    """Print the 2D (Frank et al.) and arm (C1) tables."""
    print_table(
        "Frank et al.'s 2D setups, alpha = 0.05 (violation rates from "
        f"{'1e4' if quick else '1e5'} sampled paths)",
        ["obstacles", "method", "status", "KL to prior [nats]", "max per-step violation",
         "path violation", "runtime [ms]", "note"],
        _frank_rows(quick))
    rows, backends = _arm_rows(quick)
    print_table(
        "C1: arm7, 100 steps, 20 basis/joint, position+velocity limits, goal via-point",
        ["spheres", "status", "SQP iterations", "warm iterations", "cold [ms]",
         "warm-started [ms]", "min clearance [m] (d_safe 0.02)"], rows)
    print_table("C1 with 1 sphere: QP backend", ["solver", "status", "SQP iterations",
                                                 "time [ms]", "objective |z|^2"], backends)


if __name__ == "__main__":
    main()
