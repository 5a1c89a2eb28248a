"""Policy-search benchmarks: workload R1 of workloads.md, side by side with mushroom-rl.

R1: theta ~ N(mu, sigma^2 I), returns J = -|theta - theta*|^2 + small noise, epsilon =
0.5, at (d=10, n=50) and (d=140, n=300). Timed: the REPS dual alone, the whole update
(dual + weighted ML), the KL-bounded update (dual + M-step holding the Gaussian KL
at epsilon), and the same for mushroom-rl's REPS and ConstrainedREPS when its
separate venv exists (``/work/peers/mushroom``, it pins numpy 1.24; set
``PROMPLAN_MUSHROOM_PYTHON`` to point elsewhere). mushroom runs in a subprocess of
this run on the same data and the same environment (thread settings included); its
resulting distributions come back and their Gaussian KLs are computed here.
Also: numeric vs CasADi/IPOPT on the three duals (time and agreement), the basis of
the default ``solver="numeric"``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import median_time, print_table, ratio
from promplan.solvers.linalg import gaussian_kl
from promplan.solvers.policy_search import (
    dual_reps_log_ratios,
    kl_bounded_update,
    solve_contextual_reps,
    solve_dual_reps,
    solve_reps,
    weighted_ml_update,
)

EPS = 0.5
SIZES = ((10, 50), (140, 300))
MUSHROOM_PY = Path(os.environ.get("PROMPLAN_MUSHROOM_PYTHON",
                                  "/work/peers/mushroom/bin/python"))

_PEER_SCRIPT = textwrap.dedent('''
    import json, sys, time, statistics
    import numpy as np
    from scipy.optimize import minimize
    from mushroom_rl.algorithms.policy_search import REPS, ConstrainedREPS
    from mushroom_rl.distributions import GaussianCholeskyDistribution
    from mushroom_rl.utils.parameters import to_parameter

    data = np.load(sys.argv[1])
    repeat, eps, out = int(sys.argv[2]), float(sys.argv[3]), {}

    def timed(make, call):
        make_call = [make() for _ in range(repeat + 1)]
        call(make_call[0])
        ts = []
        for obj in make_call[1:]:
            t0 = time.perf_counter(); call(obj); ts.append(time.perf_counter() - t0)
        return statistics.median(ts), make_call[-1]

    for key in sorted({k.split("_")[0] for k in data.files}):
        theta, J, mu, cov = (data[key + s] for s in ("_theta", "_J", "_mu", "_cov"))
        def agent(cls, **kw):
            a = cls.__new__(cls)
            a._eps = to_parameter(eps)
            for k, v in kw.items():
                setattr(a, k, to_parameter(v))
            a.distribution = GaussianCholeskyDistribution(mu.copy(), cov.copy())
            return a
        def dual(_):
            return minimize(REPS._dual_function, np.ones(1), jac=REPS._dual_function_diff,
                            bounds=((np.finfo(np.float32).eps, np.inf),),
                            args=(eps, J.copy(), theta))
        t_dual, _ = timed(lambda: None, dual)
        res = dual(None)
        eta = float(res.x.item())
        d = np.exp((J - J.max()) / eta); p = d / d.sum()
        kl_sample = float(np.sum(p * np.log(len(p) * p)))
        t_upd, a = timed(lambda: agent(REPS), lambda a: a._update(J.copy(), theta))
        rec = {"dual": t_dual, "update": t_upd, "eta": eta, "sample_kl": kl_sample,
               "mu": a.distribution._mu.tolist(),
               "cov": (a.distribution._chol_sigma @ a.distribution._chol_sigma.T).tolist()}
        reps_c = max(1, repeat // 3) if theta.shape[1] > 50 else repeat
        saved = repeat
        repeat = reps_c
        t_con, c = timed(lambda: agent(ConstrainedREPS, _kappa=1e3),
                         lambda a: a._update(J.copy(), theta))
        repeat = saved
        rec.update({"con_update": t_con, "con_mu": c.distribution._mu.tolist(),
                    "con_cov": (c.distribution._chol_sigma @ c.distribution._chol_sigma.T
                                ).tolist()})
        out[key] = rec
    print(json.dumps(out))
''')


def r1_problem(d: int, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Workload R1: ``theta (n, d)``, returns ``J (n,)``, the old ``mu (d,)``, ``cov``."""
    rng = np.random.default_rng(seed)
    mu = np.zeros(d)
    sigma = 1.0
    theta = mu + sigma * rng.normal(size=(n, d))
    target = np.full(d, 1.0)
    j = -np.sum((theta - target) ** 2, axis=1) + 0.01 * rng.normal(size=n)
    return {"theta": theta, "J": j, "mu": mu, "cov": sigma**2 * np.eye(d)}


def run_mushroom(problems: dict[str, dict[str, np.ndarray]], repeat: int
                 ) -> tuple[dict[str, Any] | None, str]:
    """Time mushroom-rl on the same data in its own venv; (results, reason if absent)."""
    if not MUSHROOM_PY.exists():
        return None, f"mushroom-rl venv not found at {MUSHROOM_PY}"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r1.npz"
        flat = {f"{k}_{f}": v for k, pr in problems.items() for f, v in pr.items()}
        np.savez(path, **flat)  # type: ignore[arg-type]
        script = Path(tmp) / "peer.py"
        script.write_text(_PEER_SCRIPT)
        try:
            proc = subprocess.run(
                [str(MUSHROOM_PY), str(script), str(path), str(repeat), str(EPS)],
                capture_output=True, text=True, timeout=600, check=False,
                env={**os.environ, "PYTHONPATH": ""})
        except (OSError, subprocess.TimeoutExpired) as exc:
            return None, f"mushroom-rl run failed: {exc}"
    if proc.returncode != 0:
        return None, "mushroom-rl run failed: " + proc.stderr.strip().splitlines()[-1]
    return json.loads(proc.stdout.strip().splitlines()[-1]), ""


def _ms(t: float | None) -> str:
    return "-" if t is None else f"{1e3 * t:.3f}"


def _reps_ml_update(theta: np.ndarray, j: np.ndarray, mu: np.ndarray | None = None,
                    cov: np.ndarray | None = None) -> Any:
    return weighted_ml_update(theta, solve_reps(j, EPS).weights, mu, cov)


def _reps_kl_update(theta: np.ndarray, j: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> Any:
    return kl_bounded_update(theta, solve_reps(j, EPS).weights, mu, cov, EPS)


def r1_rows(quick: bool) -> None:
    """Print the R1 table (ours vs mushroom-rl)."""
    repeat = 5 if quick else 15
    problems = {f"d{d}n{n}": r1_problem(d, n) for d, n in SIZES}
    peer, why = run_mushroom(problems, repeat)
    rows: list[list[Any]] = []
    for (d, n), (key, pr) in zip(SIZES, problems.items(), strict=True):
        th, j, mu, cov = pr["theta"], pr["J"], pr["mu"], pr["cov"]
        res = solve_reps(j, EPS)
        t_dual = median_time(partial(solve_reps, j, EPS), repeat=repeat, number=5)
        t_upd = median_time(partial(_reps_ml_update, th, j), repeat=repeat)
        t_kl = median_time(partial(_reps_kl_update, th, j, mu, cov), repeat=repeat)
        t_rep = median_time(partial(_reps_ml_update, th, j, mu, cov), repeat=repeat)
        ml = weighted_ml_update(th, res.weights, mu, cov)
        klb = kl_bounded_update(th, res.weights, mu, cov, EPS)
        pk = peer.get(key) if peer else None
        p_dual = pk["dual"] if pk else None
        p_upd = pk["update"] if pk else None
        p_con = pk["con_update"] if pk else None
        rows.append([d, n, "promplan REPS dual", _ms(t_dual), ratio(p_dual, t_dual),
                     f"{res.sample_kl:.4f}", "-", "-"])
        rows.append([d, n, "promplan REPS update (dual + weighted ML)", _ms(t_upd),
                     ratio(p_upd, t_upd), f"{res.sample_kl:.4f}", f"{ml.kl:.3f}",
                     f"{ml.kl_reverse:.3f}"])
        rows.append([d, n, "promplan REPS update + both Gaussian KLs reported", _ms(t_rep),
                     "-", f"{res.sample_kl:.4f}", f"{ml.kl:.3f}", f"{ml.kl_reverse:.3f}"])
        rows.append([d, n, "promplan KL-bounded update (dual + M-step at KL=eps)", _ms(t_kl),
                     ratio(p_con, t_kl), f"{res.sample_kl:.4f}", f"{klb.kl:.3f}",
                     f"{klb.kl_reverse:.3f}"])
        if pk:
            m_mu, m_cov = np.array(pk["mu"]), np.array(pk["cov"])
            c_mu, c_cov = np.array(pk["con_mu"]), np.array(pk["con_cov"])
            rows.append([d, n, "mushroom-rl REPS dual (scipy L-BFGS-B)", _ms(p_dual), "-",
                         f"{pk['sample_kl']:.4f}", "-", "-"])
            rows.append([d, n, "mushroom-rl REPS update", _ms(p_upd), "-",
                         f"{pk['sample_kl']:.4f}", f"{gaussian_kl(m_mu, m_cov, mu, cov):.3f}",
                         f"{gaussian_kl(mu, cov, m_mu, m_cov):.3f}"])
            rows.append([d, n, "mushroom-rl ConstrainedREPS update", _ms(p_con), "-",
                         f"{pk['sample_kl']:.4f}", f"{gaussian_kl(c_mu, c_cov, mu, cov):.3f}",
                         f"{gaussian_kl(mu, cov, c_mu, c_cov):.3f}"])
    print_table("R1: one REPS update, epsilon = 0.5 (times in ms; speed-up = peer / ours)",
                ["d", "n", "what", "ms", "speed-up vs peer", "sample KL",
                 "KL(new||old)", "KL(old||new)"], rows)
    if peer is None:
        print(f"\nmushroom-rl column skipped: {why}")
    else:
        print("\nPeers: the REPS update row is compared with mushroom-rl REPS._update, the "
              "KL-bounded row with ConstrainedREPS._update (its entropy bound kappa=1e3, "
              "inactive). Gaussian KLs computed here from the distributions each produced.")


def solver_rows(quick: bool) -> None:
    """numeric vs CasADi on the three duals: time and agreement."""
    repeat = 3 if quick else 7
    rng = np.random.default_rng(1)
    rows: list[list[Any]] = []
    for n in (50, 300):
        pr = r1_problem(10, n, 2)
        j = pr["J"]
        a, b = solve_reps(j, EPS), solve_reps(j, EPS, solver="casadi")
        rows.append(["episodic REPS", n,
                     _ms(median_time(partial(solve_reps, j, EPS), repeat=repeat)),
                     _ms(median_time(partial(solve_reps, j, EPS, solver="casadi"),
                                     repeat=repeat)),
                     f"{abs(a.eta - b.eta) / a.eta:.1e}",
                     f"{np.max(np.abs(a.weights - b.weights)):.1e}"])
        s = rng.uniform(-1, 1, size=(n, 2))
        r = j - 3.0 * s[:, 0] + s[:, 1] ** 2
        a2 = solve_contextual_reps(r, s, EPS, features="quadratic")
        b2 = solve_contextual_reps(r, s, EPS, features="quadratic", solver="casadi")
        rows.append(["contextual REPS (quadratic, k=6)", n,
                     _ms(median_time(partial(solve_contextual_reps, r, s, EPS,
                                             features="quadratic"), repeat=repeat)),
                     _ms(median_time(partial(solve_contextual_reps, r, s, EPS,
                                             features="quadratic", solver="casadi"),
                                     repeat=repeat)),
                     f"{abs(a2.eta - b2.eta) / a2.eta:.1e}",
                     f"{np.max(np.abs(a2.weights - b2.weights)):.1e}"])
        lb, _ = dual_reps_log_ratios(pr["theta"], j, pr["mu"], pr["cov"])
        xi = solve_dual_reps(j, EPS, lb, 0.0).kl_bad + 0.2     # make the repulsion active
        a3 = solve_dual_reps(j, EPS, lb, xi)
        b3 = solve_dual_reps(j, EPS, lb, xi, solver="casadi")
        rows.append([f"Dual REPS (active: {','.join(a3.active) or 'none'})", n,
                     _ms(median_time(partial(solve_dual_reps, j, EPS, lb, xi),
                                     repeat=repeat)),
                     _ms(median_time(partial(solve_dual_reps, j, EPS, lb, xi,
                                             solver="casadi"), repeat=repeat)),
                     f"{abs(a3.eta - b3.eta) / a3.eta:.1e}",
                     f"{np.max(np.abs(a3.weights - b3.weights)):.1e}"])
    print_table("Dual solvers: numeric (default) vs CasADi/IPOPT (ms; relative eta and "
                "max weight difference)", ["dual", "n", "numeric ms", "casadi ms",
                                           "|d eta|/eta", "max |d p|"], rows)


def main(quick: bool = False) -> None:
    """Print the policy-search tables.

    Runs in a child process with ``OPENBLAS_NUM_THREADS`` (and ``OMP_NUM_THREADS``) set
    to ``PROMPLAN_BENCH_BLAS_THREADS`` (default 1; "default" keeps the environment), the
    mushroom-rl subprocess inheriting the same: on this shared 2-core machine
    multi-threaded BLAS on 140 x 140 matrices was 10 to 100x slower for both sides.
    """
    threads = os.environ.get("PROMPLAN_BENCH_BLAS_THREADS", "1")
    if threads != "default" and os.environ.get("OPENBLAS_NUM_THREADS") != threads:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        args = [sys.executable, "-m", "benchmarks.bench_policy_search"]
        subprocess.run(args + (["--quick"] if quick else []), env=env, check=True)
        return
    print(f"\n(BLAS threads: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')})")
    r1_rows(quick)
    solver_rows(quick)


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
