"""Plot the planned against the executed joint trajectory of a validation, per joint, to PNG.

Uses matplotlib's non-interactive Agg canvas directly (no pyplot, no display, no global
figure state), so it is safe in servers and threads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.geometry.validation.report import ValidationReport
from promplan.validation import check_int

__all__ = ["plot_tracking"]


def plot_tracking(
    report: ValidationReport,
    path: str | Path,
    *,
    q_min: Any = None,
    q_max: Any = None,
    columns: int = 2,
    dpi: int = 100,
) -> Path:
    """Planned (dashed) and executed (solid) position of every joint against time.

    Parameters
    ----------
    report : ValidationReport
        Validated with ``keep_trace=True``.
    path : str or Path
        PNG file to write (folders created).
    q_min, q_max : (n,) [rad], optional
        Joint limits drawn as horizontal lines (e.g. ``robot.q_min``); infinite ones skipped.
    columns : int
        Subplot columns.
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The file written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trace = report.trace
    if trace is None:
        raise InvalidInputError("report", "a report validated with keep_trace=True",
                                "a report without trace")
    columns = check_int("columns", columns, low=1)
    dpi = check_int("dpi", dpi, low=10, high=600)
    n = len(report.joint_names)
    rows = -(-n // columns)
    lower = None if q_min is None else np.broadcast_to(np.asarray(q_min, float), (n,))
    upper = None if q_max is None else np.broadcast_to(np.asarray(q_max, float), (n,))
    fig = Figure(figsize=(4.0 * columns, 1.9 * rows + 0.6), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True)
    for j, name in enumerate(report.joint_names):
        ax = axes[j // columns][j % columns]
        ax.plot(trace.t, trace.q_ref[:, j], "--", color="0.35", lw=1.2, label="planned")
        ax.plot(trace.t, trace.q[:, j], "-", color="tab:orange", lw=1.0, label="executed")
        for bound in (lower, upper):
            if bound is not None and np.isfinite(bound[j]):
                ax.axhline(bound[j], color="tab:red", lw=0.8, alpha=0.6)
        ax.set_title(f"{name}  (max err {report.tracking.max[j]:.2g} rad)", fontsize=9)
        ax.set_ylabel("rad", fontsize=8)
        ax.tick_params(labelsize=7)
    for k in range(n, rows * columns):
        axes[k // columns][k % columns].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    axes[0][0].legend(fontsize=7, loc="best")
    status = "success" if report.success else f"failed ({len(report.reasons)} reasons)"
    fig.suptitle(f"{report.robot}, {report.controller}: {status}", fontsize=10)
    fig.tight_layout()
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, format="png")
    return target
