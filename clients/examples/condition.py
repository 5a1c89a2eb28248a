"""The typed Python client: fit a ProMP to demonstrations on a server, condition it on a
new goal, print where the conditioned mean ends.

``python -m promplan.clients.examples.condition [--connect tcp/10.0.0.2:7447] --goal 0.4``
"""

from __future__ import annotations

import numpy as np
import zenoh

from promplan.clients.client import Client


def main(config: zenoh.Config, goal: float = 0.4, n_basis: int = 8,
         timeout: float = 30.0) -> float:
    """Fit 2-DoF demonstrations (a sine and its lifted copy), condition DoF 0 on ``goal``
    [rad] at the end; returns the conditioned mean's final value of DoF 0."""
    t = np.linspace(0.0, 1.0, 50)
    demos = [np.stack([np.sin(np.pi * t / 2) * (1 + 0.05 * k), 0.1 * k + t], axis=1)
             for k in range(6)]
    with Client(config, timeout=timeout) as client:
        fit = client.fit_promp(demos=demos, n_basis=n_basis)
        post = client.condition_promp(promp=fit.promp, n_steps=11, observations=[
            {"phase": 1.0, "value": [goal], "dofs": [0]}])
        if post.mean is None or post.std is None:  # (asked for with n_steps=11)
            raise RuntimeError("the reply holds no trajectory")
        end = float(post.mean[-1, 0])
        print(f"fitted {fit.promp.mean.shape[0]} weights on {client.servers()[0][:8]}; "
              f"conditioned mean ends at {end:.4f} (goal {goal}), "
              f"std there {float(post.std[-1, 0]):.2e}")
    return end


if __name__ == "__main__":
    import sys

    from promplan.clients.examples._args import config_from_args, parser, run

    p = parser("fit a ProMP and condition it on a new goal through the service")
    p.add_argument("--goal", type=float, default=0.4)
    args = p.parse_args()
    sys.exit(run("condition", lambda: main(config_from_args(args), args.goal)))
