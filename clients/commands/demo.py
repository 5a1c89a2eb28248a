"""``promplan demo``: the main job, end to end on the embedded default."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from promplan.clients.commands.arguments import int_at_least

HELP = ("the end-to-end demo: an in-process server and a client that fits, reduces, "
        "conditions around an obstacle, improves by REPS and validates in MuJoCo")


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the demo's arguments."""
    parser.add_argument("--out", type=Path, default=Path("promplan-demo"),
                        help="output folder for report.json and the PNGs")
    parser.add_argument("--iterations", type=int_at_least(1), default=8,
                        help="REPS updates (default 8)")
    parser.add_argument("--rollouts", type=int_at_least(2), default=24,
                        help="rollouts per update, >= 2 (default 24)")
    parser.add_argument("--workers", type=int_at_least(1), default=2,
                        help="server worker processes (default 2)")
    parser.add_argument("--no-render", action="store_true", help="skip the MuJoCo frames")


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit 0 when the final plan is collision-free and validated."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from promplan.clients.demo.pipeline import run_demo

    report = run_demo(args.out, iterations=args.iterations, n_rollouts=args.rollouts,
                      workers=args.workers, render=not args.no_render)
    final = report["final"]
    ok = bool(final["collision_free"] and final["mujoco_success"])
    print(f"demo {'succeeded' if ok else 'finished with problems'}: "
          f"collision-free={final['collision_free']}, MuJoCo success={final['mujoco_success']}")
    return 0 if ok else 1
