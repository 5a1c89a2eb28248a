"""Benchmarks of the dimensionality reduction (issue 3): weighted EM and DMP PCA.

Tables:
1. W1 (20 demos, 7 DoF, 100 steps, 20 basis): one EM iteration and a full
   parameter-space fit at M_f in {3, 5, 10, 20}, against movement_primitives'
   full-space EM on the same data (846 ms, architecture.md; target: a tenth).
2. Per-iteration time against N_t (100 to 10,000) and N_d (20 to 2,000), M_f = 5:
   the sufficient statistics are computed once (linear in N_t N_d); an iteration
   is independent of N_t and linear in N_d.
3. Joint-space EM and DMP PCA on W1.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from benchmarks.common import median_time, print_table, w1_demos
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.dmp import DMP
from promplan.solvers.reduction import fit_dmp_pca, fit_joint_space_promp, fit_reduced_promp
from promplan.solvers.reduction.demos import DemoStats, compute_demo_stats
from promplan.solvers.reduction.estep import LatentModel, e_step
from promplan.solvers.reduction.mstep import (
    posterior_moments,
    update_latent_gaussian,
    update_noise,
    update_omega_parameter,
)
from promplan.solvers.reduction.weighted_em import initial_model

#: movement_primitives 0.9.1 full-space EM on W1 (architecture.md) [ms], used when the
#: peer cannot be run here.
PEER_EM_MS = 846.0


def peer_em_ms(quick: bool) -> tuple[float, str]:
    """movement_primitives' full-space EM on W1 [ms], measured in this run if possible."""
    try:
        from benchmarks.bench_primitives import peer_timings
    except ImportError:
        return PEER_EM_MS, "architecture.md"
    data, source = peer_timings(quick)
    if data is None or "em" not in data:
        return PEER_EM_MS, f"architecture.md ({source})"
    return 1e3 * float(data["em"]), f"measured now, {source}"


def em_iteration(stats: DemoStats, model: LatentModel, gram_pinv: Any) -> LatentModel:
    """One E-step (with L) and the three M-step blocks."""
    es = e_step(stats, model)
    mean, cov = update_latent_gaussian(stats, es)
    mom = posterior_moments(stats, es)
    omega = update_omega_parameter(stats, mom, gram_pinv)
    return LatentModel(omega, mean, cov, update_noise(stats, mom, omega))


def _iteration_time(stats: DemoStats, m: int, repeat: int) -> float:
    model = initial_model(stats, m)
    kp = np.linalg.pinv(stats.grams[0], hermitian=True)
    return median_time(lambda: em_iteration(stats, model, kp), repeat=repeat, number=5)


def bench_w1(quick: bool) -> None:
    _, y = w1_demos()
    demos = list(y)
    basis = GaussianBasis(20)
    stats = compute_demo_stats(demos, basis)
    repeat = 3 if quick else 7
    peer_ms, source = peer_em_ms(quick)
    rows = []
    for m in (3, 5, 10, 20):
        it = _iteration_time(stats, m, repeat)
        fit = fit_reduced_promp(demos, m, basis=basis)
        full = median_time(partial(fit_reduced_promp, demos, m, basis=basis), repeat=repeat)
        rows.append([m, f"{it * 1e3:.3f}", fit.n_iter, fit.converged, f"{full * 1e3:.1f}",
                     f"{peer_ms / (full * 1e3):.1f}x", f"{fit.log_likelihood[-1]:.1f}"])
    print_table(
        f"Parameter-space EM on W1 (tol 1e-7); peer: movement_primitives full-space EM "
        f"{peer_ms:.0f} ms ({source}), target {peer_ms / 10:.1f} ms",
        ["M_f", "1 iteration [ms]", "iterations", "converged", "full fit [ms]",
         "vs peer", "L [nats]"], rows)


def bench_scaling(quick: bool) -> None:
    basis = GaussianBasis(20)
    repeat = 3 if quick else 7
    rows = []
    steps = (100, 1000, 10_000) if quick else (100, 300, 1000, 3000, 10_000)
    demo_counts = (20, 200, 2000) if quick else (20, 60, 200, 600, 2000)
    sizes = [(n_t, 20) for n_t in steps] + [(100, n_d) for n_d in demo_counts]
    for n_t, n_d in sizes:
        _, y = w1_demos(n_d, 7, n_t)
        demos = list(y)
        pre = median_time(partial(compute_demo_stats, demos, basis), repeat=3)
        stats = compute_demo_stats(demos, basis)
        it = _iteration_time(stats, 5, repeat)
        rows.append([n_t, n_d, f"{pre * 1e3:.2f}", f"{it * 1e3:.3f}"])
    print_table("EM scaling, M_f = 5 (statistics once; then per iteration)",
                ["N_t", "N_d", "statistics [ms]", "1 iteration [ms]"], rows)


def bench_other(quick: bool) -> None:
    t, y = w1_demos()
    demos = list(y)
    repeat = 3 if quick else 7
    rows = []
    for r in (2, 3):
        fit = fit_joint_space_promp(demos, r, max_iter=100)
        dt = median_time(partial(fit_joint_space_promp, demos, r, max_iter=100),
                         repeat=repeat)
        rows.append([f"joint-space EM, r = {r} (100 iterations max)", f"{dt * 1e3:.1f}",
                     f"{fit.n_iter} iterations"])
    dmp = DMP.fit(y[0], t, 20)
    res = fit_dmp_pca(dmp, t, y[0], 5)
    dt = median_time(partial(fit_dmp_pca, dmp, t, y[0], 5), repeat=repeat, number=5)
    rows.append(["DMP PCA, M_f = 5 (demo 0)", f"{dt * 1e3:.2f}", f"rank(W) = {res.rank}"])
    print_table("Joint-space EM and DMP PCA on W1", ["operation", "time [ms]", "note"], rows)


def main(quick: bool = False) -> None:
    """Print the reduction tables (markdown)."""
    bench_w1(quick)
    bench_scaling(quick)
    bench_other(quick)


if __name__ == "__main__":
    main()
