"""Settings of the CLIK solver (:mod:`promplan.geometry.clik.solver`), validated once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from promplan.geometry.clik.pseudoinverse import METHODS
from promplan.geometry.clik.secondary import SECONDARY_TASKS
from promplan.validation import check_choice, check_int, check_range

__all__ = ["CLIKOptions"]


@dataclass(frozen=True)
class CLIKOptions:
    """Settings of the CLIK solver (validated on construction).

    Attributes
    ----------
    method : {"pinv", "dls", "filtered"}
        Pseudoinverse (default: the singular-value filter).
    gain : float in (0, 1]
        alpha, the fraction of the error corrected per iteration.
    damping : float > 0
        lambda of damped least squares [m/rad].
    sigma0, nu : float
        Singular-value filter parameters (sigma_hat(0) = sigma0).
    position_tolerance : float > 0 [m]
    orientation_tolerance : float > 0 [rad]
    orientation_weight : float > 0 [m/rad]
        Weight ``w`` of the orientation error rows.
    max_iterations : int >= 1
        Iterations per attempt (the start and each restart).
    max_step : float > 0 [rad]
        Largest joint motion per iteration (infinity norm).
    secondary : {"joint_limits", "posture", "none"}
        Null-space task.
    secondary_gain : float >= 0
        k_0 of the null-space task [rad per iteration at a limit / per rad of posture error].
    secondary_fade : float > 0 [m]
        Below this task error the null-space motion scales with the error.
    regularisation_fade : float >= 0 [m]
        Below this task error the damping lambda (``"dls"``) and the filter's sigma_0
        (``"filtered"``) scale with the error (Levenberg-Marquardt style), so the last
        steps are Newton steps and converge fast even near a singularity; 0 keeps them
        fixed.
    q_rest : tuple of float, optional
        Posture of the ``"posture"`` task (default: mid-range).
    restarts : int >= 0
        Random restarts after a stall.
    stall_window : int >= 1
    stall_ratio : float in (0, 1)
        A stall: the error is above ``stall_ratio`` times its value ``stall_window``
        iterations before.
    seed : int
        Seed of the restart generator.
    """

    method: str = "filtered"
    gain: float = 1.0
    damping: float = 0.01
    sigma0: float = 0.005
    nu: float = 10.0
    position_tolerance: float = 1e-6
    orientation_tolerance: float = 1e-6
    orientation_weight: float = 0.5
    max_iterations: int = 60
    max_step: float = 0.5
    secondary: str = "joint_limits"
    secondary_gain: float = 0.05
    secondary_fade: float = 1e-3
    regularisation_fade: float = 1e-3
    q_rest: tuple[float, ...] | None = None
    restarts: int = 10
    stall_window: int = 15
    stall_ratio: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        check_choice("options.method", self.method, METHODS)
        check_choice("options.secondary", self.secondary, SECONDARY_TASKS)
        check_range("options.gain", self.gain, 0.0, 1.0, low_open=True)
        for field in ("damping", "sigma0", "position_tolerance", "orientation_tolerance",
                      "orientation_weight", "max_step", "secondary_fade"):
            check_range(f"options.{field}", getattr(self, field), 0.0, low_open=True)
        check_range("options.nu", self.nu, -2.0 * np.sqrt(2.0), low_open=True)
        check_range("options.secondary_gain", self.secondary_gain, 0.0)
        check_range("options.regularisation_fade", self.regularisation_fade, 0.0)
        check_range("options.stall_ratio", self.stall_ratio, 0.0, 1.0, low_open=True,
                    high_open=True)
        check_int("options.max_iterations", self.max_iterations, low=1)
        check_int("options.restarts", self.restarts, low=0)
        check_int("options.stall_window", self.stall_window, low=1)
        check_int("options.seed", self.seed, low=0)
