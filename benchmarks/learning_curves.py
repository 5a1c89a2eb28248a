"""Learning curves of the re-weighting methods (mean and spread over 10 seeds).

Run: ``cd /work/main && PYTHONPATH=. .venv/bin/python -m benchmarks.learning_curves``
(``--quick`` for 3 seeds). Writes ``out/policy_search/learning_curves.png`` and
``out/policy_search/learning_curves.md`` (the tables, also printed).

Task 1, 2D multimodal reward (the Dual REPS paper's setting): start N(0, I); a local
mode near the start and the best mode further away,

    R(theta) = 0.6 exp(-|theta - b|^2 / 0.5) + 1.0 exp(-|theta - a|^2 / 0.5),
    b = (-1.0, -0.5) (local), a = (1.8, 1.4) (best);

REPS (plain and KL-bounded M-step) vs Dual REPS (one bad Gaussian, or three k-means
clusters of bad rollouts) vs PI2 (PI2-CMA), 20 rollouts per update: rollouts until the
search mean is within 0.25 of the best mode (and how many seeds get there).

Task 2, via-points for a 7-DoF kinematic ProMP: a ProMP (20 basis per joint) fitted
with ``promplan.solvers.promp.fit_promp`` to the synthetic demos of workload W1; the
reward of a parameter sample is minus the squared joint-space distance of its mean
trajectory to three via-points (taken from a new movement of the same family with a
larger amplitude and a phase shift). Full weights (140 dims, search covariance the
ProMP's) vs latent spaces of 3, 5 and 10 dims from the weighted EM of
``promplan.solvers.reduction`` (``fit_reduced_promp``), all with REPS and the
KL-bounded M-step (the full space has fewer rollouts than dimensions), 30 rollouts per
update: rollouts until the normalised progress ``(R - R_0) / (R_best - R_0)`` of the
search mean reaches 95%, with R_0 the prior mean's return and R_best the best mean
return reached by any space and seed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import w1_demos
from promplan.solvers.policy_search import EntropyCollapseWarning, PolicySearchOptimizer

OUT = Path("out/policy_search")
A_BEST = np.array([1.8, 1.4])
B_LOCAL = np.array([-1.0, -0.5])


def multimodal(theta: np.ndarray) -> np.ndarray:
    """Task-1 reward ``(n,)`` of parameters ``(n, 2)``."""
    da = np.sum((theta - A_BEST) ** 2, axis=1)
    db = np.sum((theta - B_LOCAL) ** 2, axis=1)
    return 1.0 * np.exp(-da / 0.5) + 0.6 * np.exp(-db / 0.5)


def _run(opt: PolicySearchOptimizer, reward: Callable[[np.ndarray], np.ndarray],
         score: Callable[[np.ndarray], float], n_iter: int) -> tuple[np.ndarray, int]:
    """Scores of the search mean before and after every update ``(n_iter + 1,)``, and
    the number of updates whose dual fell back (Dual REPS without a KKT point)."""
    out = [score(opt.mean)]
    fallbacks = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EntropyCollapseWarning)
        for _ in range(n_iter):
            theta = opt.ask()
            rec = opt.tell(theta, reward(theta))
            fallbacks += rec.status == "fallback_reps"
            out.append(score(opt.mean))
    return np.array(out), fallbacks


def task1(seeds: int) -> tuple[dict[str, np.ndarray], int, list[list[Any]]]:
    """Distances of the mean to the best mode per method ``(seeds, n_iter + 1)``."""
    n, n_iter = 20, 40
    configs: dict[str, dict[str, Any]] = {
        "REPS": {"method": "reps", "epsilon": 0.5},
        "REPS + KL-bounded": {"method": "reps", "epsilon": 0.5, "update": "kl_bounded"},
        "Dual REPS": {"method": "dual_reps", "epsilon": 0.5, "xi": 1.0,
                      "bad_fraction": 0.3},
        "Dual REPS, 3 bad clusters": {"method": "dual_reps", "epsilon": 0.5, "xi": 1.0,
                                      "bad_fraction": 0.45, "n_clusters": 3},
        "PI2 (PI2-CMA)": {"method": "pi2_cma", "h": 10.0},
    }
    curves: dict[str, np.ndarray] = {}
    rows: list[list[Any]] = []
    for name, cfg in configs.items():
        runs, falls, at_local = [], 0, 0
        for seed in range(seeds):
            opt = PolicySearchOptimizer(np.zeros(2), np.eye(2), n_samples=n, seed=seed,
                                        on_collapse="ignore", **cfg)
            run, fb = _run(opt, multimodal, lambda m: float(np.linalg.norm(m - A_BEST)),
                           n_iter)
            runs.append(run)
            falls += fb
            at_local += bool(np.linalg.norm(opt.mean - B_LOCAL) < 0.25)
        curves[name] = np.array(runs)
        hit = [int(np.argmax(r <= 0.25)) * n if np.any(r <= 0.25) else None for r in runs]
        ok = [h for h in hit if h is not None]
        rows.append([name, f"{len(ok)}/{seeds}",
                     f"{np.median(ok):.0f}" if ok else "-",
                     f"{np.min(ok)}-{np.max(ok)}" if ok else "-", f"{at_local}/{seeds}",
                     f"{falls}/{seeds * n_iter}" if cfg["method"] == "dual_reps" else "-"])
    return curves, n, rows


def _via_task() -> tuple[Any, np.ndarray, np.ndarray]:
    """(the fitted full ProMP, via phases (3,), via-points (3, 7)) for task 2."""
    from promplan.solvers.promp import fit_promp

    _, y = w1_demos()
    promp = fit_promp(list(y), n_basis=20).promp
    phases = np.array([0.3, 0.6, 0.9])
    via = np.empty((3, 7))
    for d in range(7):
        f = 1.0 + 0.25 * d
        via[:, d] = 1.15 * np.sin(2 * np.pi * f * phases + 0.25) + 0.1 * d
    return promp, phases, via


def _via_reward(design: np.ndarray, target: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Minus the squared via-point error ``(n,)`` of parameters ``(n, M)`` [rad^2]."""
    err = v @ design.T - target
    return -np.sum(err * err, axis=1)


def _score_mean(reward: Callable[[np.ndarray], np.ndarray], mean: np.ndarray) -> float:
    return float(reward(mean[None])[0])


def task2(seeds: int) -> tuple[dict[str, np.ndarray], int, list[list[Any]], str]:
    """Returns of the search mean per space ``(seeds, n_iter + 1)``."""
    from promplan.solvers.reduction.weighted_em import fit_reduced_promp

    _, y = w1_demos()
    full, phases, via = _via_task()
    n, n_iter = 30, 150
    spaces: dict[str, Any] = {"full (140)": full}
    for m in (3, 5, 10):
        spaces[f"latent {m}"] = fit_reduced_promp(list(y), m, basis=full.basis,
                                                  max_iter=100).promp
    curves: dict[str, np.ndarray] = {}
    for name, pm in spaces.items():
        design = pm.design(phases)                      # (3 * 7, M): v -> via positions
        reward = partial(_via_reward, design, via.reshape(-1))

        runs = []
        for seed in range(seeds):
            cov = np.array(pm.cov) + 1e-6 * np.trace(pm.cov) / pm.n_params * np.eye(pm.n_params)
            opt = PolicySearchOptimizer(pm.mean, cov, method="reps", update="kl_bounded",
                                        epsilon=1.0, kl_bound=0.5, n_samples=n, seed=seed,
                                        on_collapse="ignore")
            runs.append(_run(opt, reward, partial(_score_mean, reward), n_iter)[0])
        curves[name] = np.array(runs)
    r0 = float(np.mean([c[:, 0].mean() for c in curves.values()]))
    r_best = max(float(c.max()) for c in curves.values())
    rows: list[list[Any]] = []
    for name, c in curves.items():
        prog = (c - c[:, :1]) / (r_best - c[:, :1])
        hit = [int(np.argmax(p >= 0.95)) * n if np.any(p >= 0.95) else None for p in prog]
        ok = [h for h in hit if h is not None]
        own = (c - c[:, :1]) / (c[:, -1:] - c[:, :1])          # progress to its own plateau
        own_hit = [int(np.argmax(p >= 0.95)) * n for p in own]
        rows.append([name, f"{c[:, 0].mean():.3f}", f"{c[:, -1].mean():.4f} +- "
                     f"{c[:, -1].std():.4f}", f"{len(ok)}/{seeds}",
                     f"{np.median(ok):.0f}" if ok else "-", f"{np.median(own_hit):.0f}"])
    note = f"R_0 (prior mean) = {r0:.3f}, R_best = {r_best:.4f}"
    return curves, n, rows, note


def _table(title: str, header: list[str], rows: list[list[Any]]) -> str:
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main(quick: bool = False) -> None:
    """Run both tasks, write the PNG and the tables."""
    threads = os.environ.get("PROMPLAN_BENCH_BLAS_THREADS", "1")
    if threads != "default" and os.environ.get("OPENBLAS_NUM_THREADS") != threads:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        subprocess.run([sys.executable, "-m", "benchmarks.learning_curves"]
                       + (["--quick"] if quick else []), env=env, check=True)
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = 3 if quick else 10
    c1, n1, rows1 = task1(seeds)
    c2, n2, rows2, note2 = task2(seeds)
    OUT.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, c in c1.items():
        x = np.arange(c.shape[1]) * n1
        ax[0].plot(x, np.median(c, axis=0), label=name)
        ax[0].fill_between(x, np.percentile(c, 25, axis=0), np.percentile(c, 75, axis=0),
                           alpha=0.2)
    ax[0].axhline(0.25, color="k", lw=0.5, ls="--")
    ax[0].set(xlabel="rollouts", ylabel="|mean - best mode|",
              title=f"2D multimodal ({seeds} seeds, median and IQR)")
    ax[0].legend()
    for name, c in c2.items():
        x = np.arange(c.shape[1]) * n2
        reg = -c
        ax[1].semilogy(x, np.median(reg, axis=0), label=name)
        ax[1].fill_between(x, np.percentile(reg, 25, axis=0), np.percentile(reg, 75, axis=0),
                           alpha=0.2)
    ax[1].set(xlabel="rollouts", ylabel="squared via-point error of the mean [rad^2]",
              title=f"7-DoF ProMP via-points ({seeds} seeds, median and IQR)")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(OUT / "learning_curves.png", dpi=110)
    text = _table(f"Task 1: 2D multimodal, 20 rollouts per update, {seeds} seeds",
                  ["method", "seeds reaching the best mode", "median rollouts",
                   "range", "seeds ending at the local mode",
                   "updates where Dual REPS found no feasible weights (REPS fallback)"], rows1)
    text += "\n" + _table(
        f"Task 2: 7-DoF ProMP via-points, REPS + KL-bounded M-step, 30 rollouts per update, "
        f"{seeds} seeds ({note2})",
        ["space", "prior mean return", "final mean return", "seeds reaching 95% of R_best",
         "median rollouts to 95% of R_best", "median rollouts to 95% of its own plateau"],
        rows2)
    (OUT / "learning_curves.md").write_text(text)
    print(text)
    print(f"wrote {OUT / 'learning_curves.png'} and {OUT / 'learning_curves.md'}")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
