"""Movement-primitive benchmarks on workload W1, side by side with movement_primitives.

Run: ``PYTHONPATH=. .venv/bin/python -m benchmarks primitives`` (``--quick`` for fewer
sizes). On a shared, loaded machine prefix ``OMP_NUM_THREADS=1`` (the peer subprocess
inherits the environment, so both sides run alike). The peer column comes from
``movement_primitives`` when it is importable here, otherwise from the separate
environment ``/work/peers/mp`` (override with the
``PROMPLAN_MP_PYTHON`` environment variable) through a subprocess that times the same
operations on the same W1 data with the same median-of-runs protocol; the column is
skipped when neither exists.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import have, median_time, print_table, ratio, w1_demos
from promplan.solvers.dmp import DMP
from promplan.solvers.promp import Observation, ProMP, fit_promp

__all__ = ["main"]

PEER_PYTHON = Path(os.environ.get("PROMPLAN_MP_PYTHON", "/work/peers/mp/bin/python"))

#: The peer's side: W1 with movement_primitives 0.9.1, printed as JSON {op: seconds}.
_PEER_SCRIPT = textwrap.dedent(
    """
    import json, statistics, sys, time
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from benchmarks.common import w1_demos
    from movement_primitives.promp import ProMP
    from movement_primitives.dmp import DMP

    def median_time(fn, repeat=7, number=1):
        fn()
        s = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            s.append((time.perf_counter() - t0) / number)
        return statistics.median(s)

    quick = sys.argv[2] == "1"
    t, Y = w1_demos()
    n_demos, n_steps, d = Y.shape
    Ts = np.tile(t, (n_demos, 1))
    out = {}
    def em():
        ProMP(d, 20).imitate(Ts, Y)
    out["em"] = median_time(em, repeat=3 if quick else 7)
    p = ProMP(d, 20)
    def ridge():
        W = np.array([p.weights(t, y) for y in Y])
        p.from_weight_distribution(W.mean(axis=0), np.cov(W.T))
    out["ridge"] = median_time(ridge)
    ridge()
    via = Y[:, [20, 50, 80]].mean(axis=0)
    out["cond1"] = median_time(lambda: p.condition_position(via[1], t=0.5), number=20)
    def cond3():
        q = p
        for k, tk in enumerate((0.2, 0.5, 0.8)):
            q = q.condition_position(via[k], t=tk)
    out["cond3"] = median_time(cond3, number=10)
    rs = np.random.RandomState(0)
    out["sample100"] = median_time(lambda: p.sample_trajectories(t, 100, rs), number=5)
    out["meanvar"] = median_time(lambda: (p.mean_trajectory(t), p.var_trajectory(t)),
                                 number=5)
    dmp = DMP(d, execution_time=1.0, dt=0.01, n_weights_per_dim=20)
    out["dmp_fit"] = median_time(lambda: dmp.imitate(t, Y[0]), number=5)
    dmp.imitate(t, Y[0])
    dmp.configure(start_y=Y[0, 0], goal_y=Y[0, -1])
    out["dmp_rollout"] = median_time(lambda: dmp.open_loop(), number=5)
    def new_goal():
        dmp.configure(goal_y=Y[0, -1] + 0.5)
        dmp.open_loop()
    out["dmp_goal"] = median_time(new_goal, number=5)
    print(json.dumps(out))
    """
)


def _peer_in_process(quick: bool) -> dict[str, float] | None:
    """Run the peer script here (movement_primitives importable in this venv)."""
    import contextlib
    import io

    buf = io.StringIO()
    argv = sys.argv
    try:
        sys.argv = ["peer", str(Path(__file__).resolve().parent.parent), "1" if quick else "0"]
        with contextlib.redirect_stdout(buf):
            exec(compile(_PEER_SCRIPT, "peer_primitives", "exec"), {"__name__": "peer"})
    finally:
        sys.argv = argv
    result: dict[str, float] = json.loads(buf.getvalue().strip().splitlines()[-1])
    return result


def peer_timings(quick: bool = False) -> tuple[dict[str, float] | None, str]:
    """movement_primitives timings on W1 (seconds per op) and where they came from."""
    root = str(Path(__file__).resolve().parent.parent)
    if have("movement_primitives"):
        return _peer_in_process(quick), "movement_primitives (this venv)"
    if PEER_PYTHON.exists():
        try:
            proc = subprocess.run(
                [str(PEER_PYTHON), "-c", _PEER_SCRIPT, root, "1" if quick else "0"],
                capture_output=True, text=True, timeout=300, check=True,
            )
            data: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
            return data, f"movement_primitives ({PEER_PYTHON})"
        except (subprocess.SubprocessError, OSError, ValueError, IndexError) as exc:
            return None, f"peer run failed: {exc}"
    return None, "movement_primitives not installed (column skipped)"


def _ours(t: np.ndarray, y: np.ndarray, quick: bool) -> dict[str, tuple[float, str]]:
    """Our timings on W1: {op: (seconds, note)}."""
    n_steps = y.shape[1]
    x = np.linspace(0.0, 1.0, n_steps)
    rng = np.random.default_rng(0)
    out: dict[str, tuple[float, str]] = {}
    em = fit_promp(y, 20, method="em")
    out["em"] = (median_time(lambda: fit_promp(y, 20, method="em"), repeat=7),
                 f"{em.n_iter} iterations to tol 1e-7 nats per observed value")
    em50 = fit_promp(y, 20, method="em", tol=0.0, max_iter=50)
    out["em50"] = (median_time(lambda: fit_promp(y, 20, method="em", tol=0.0, max_iter=50),
                               repeat=3 if quick else 7), f"{em50.n_iter} iterations")
    out["ridge"] = (median_time(lambda: fit_promp(y, 20), number=5), "")
    p: ProMP = fit_promp(y, 20).promp
    via = y[:, [20, 50, 80]].mean(axis=0)
    one = [Observation(0.5, via[1])]
    three = [Observation(float(x[k]), via[i]) for i, k in enumerate((20, 50, 80))]
    out["cond1"] = (median_time(lambda: p.condition(one), number=50), "")
    out["cond3"] = (median_time(lambda: p.condition(three), number=50),
                    "jointly, one 21x21 solve")
    out["sample100"] = (median_time(lambda: p.sample(100, x, rng), number=10), "")
    out["meanvar"] = (median_time(lambda: (p.mean_trajectory(x), p.var_trajectory(x)),
                                  number=20), "")
    out["meancov"] = (median_time(lambda: (p.mean_trajectory(x), p.cov_trajectory(x)),
                                  number=20), "full (n, d, d) covariances")
    out["dmp_fit"] = (median_time(lambda: DMP.fit(y[0], t, 20), number=20), "")
    dmp = DMP.fit(y[0], t, 20)
    out["dmp_rollout"] = (median_time(lambda: dmp.rollout(n_steps=n_steps), number=20),
                          "exact + Simpson, 100 steps")
    goal = y[0, -1] + 0.5
    out["dmp_goal"] = (median_time(lambda: dmp.rollout(n_steps=n_steps, goal=goal),
                                   number=20), "")
    return out


_LABELS = [
    ("em", "EM fit (W1)", 10.0),
    ("em50", "EM fit, 50 iterations", None),
    ("ridge", "ridge fit + ML mean/cov", 5.0),
    ("cond1", "condition on 1 via-point (7 DoF)", 2.0),
    ("cond3", "condition on 3 via-points", 2.0),
    ("sample100", "sample 100 trajectories", 5.0),
    ("meanvar", "mean + variance trajectory", 5.0),
    ("meancov", "mean + full covariance trajectory", None),
    ("dmp_fit", "DMP fit (demo 0)", None),
    ("dmp_rollout", "DMP roll-out, 100 steps", 1.0),
    ("dmp_goal", "DMP roll-out, new goal", 1.0),
]


def _mean_and_var(p: ProMP, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return p.mean_trajectory(x), p.var_trajectory(x)


def _scaling(quick: bool) -> list[list[Any]]:
    steps_list = [100, 10000] if quick else [100, 1000, 10000]
    dofs_list = [1, 7] if quick else [1, 7, 14]
    rows: list[list[Any]] = []
    for d in dofs_list:
        for n in steps_list:
            t, y = w1_demos(20, d, n)
            x = np.linspace(0.0, 1.0, n)
            rng = np.random.default_rng(0)
            p = fit_promp(y, 20).promp
            dmp = DMP.fit(y[0], t, 20)
            rep = 3 if (quick or n >= 3000) else 7
            obs = [Observation(0.5, np.zeros(d))]
            ops: list[Callable[[], Any]] = [
                partial(fit_promp, y, 20),
                partial(fit_promp, y, 20, method="em", tol=0.0, max_iter=3),
                partial(p.condition, obs),
                partial(p.sample, 100, x, rng),
                partial(_mean_and_var, p, x),
                partial(dmp.rollout, n_steps=n),
            ]
            rows.append([d, n, *(1e3 * median_time(op, repeat=rep) for op in ops)])
    return rows


def main(quick: bool = False) -> None:
    """Print the W1 table (ours, the peer, the ratio) and the scaling table."""
    t, y = w1_demos()
    ours = _ours(t, y, quick)
    peer, source = peer_timings(quick)
    rows = []
    for key, label, target in _LABELS:
        sec, note = ours[key]
        peer_s = None if peer is None else peer.get(key)
        tgt = "-" if target is None else (f">= {target:g}x" if target > 1 else "<= peer")
        rows.append([label, 1e3 * sec, "-" if peer_s is None else 1e3 * peer_s,
                     ratio(peer_s, sec), tgt, note])
    print_table(f"W1 (20 demos, 7 DoF, 100 steps, 20 basis/DoF); peer: {source}",
                ["operation", "ours [ms]", "movement_primitives [ms]", "speed-up", "target",
                 "note"], rows)
    print_table(
        "Scaling (20 demos, 20 basis/DoF) [ms]",
        ["DoF", "steps", "ridge fit", "EM 3 it.", "condition 1", "sample 100", "mean+var",
         "DMP roll-out"],
        _scaling(quick),
    )
