"""Robot obstacle clearance for the SQP: the collision module's distances and Jacobians.

For a joint-space ProMP of a robot, ``q_t = H_t v + c_t`` (design rows at phase x_t, the
constant from the offset; for a reduced ProMP ``H_t`` includes Omega). The collision
module (:func:`promplan.geometry.collision.distance_jacobians`) gives, per waypoint and
(link, obstacle) pair, the signed distance ``d`` and ``dd/dq = n^T (J_p,robot -
J_p,obstacle)`` at the witness points; the chain rule makes the clearance row

    d(q_t(v_k)) + (dd/dq) H_t (v - v_k) >= d_safe      (math.md, obstacle clearance).

The rows are enforced on a phase grid (choose it denser than the execution steps so that
the clearance also holds between steps); ``linearize`` keeps the pairs closer than
``d_safe + activation`` and ``evaluate`` checks every pair at every phase.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.constrained.problem import Linearization
from promplan.validation import FloatArray, check_range

__all__ = ["RobotClearance"]


class RobotClearance:
    """Signed distance of every robot link to every obstacle >= ``d_safe``.

    Parameters
    ----------
    promp : ProMP
        Joint-space ProMP with ``n_dofs == robot.n_dofs`` (full or reduced).
    robot : promplan.geometry.robot.Robot
    scene : promplan.geometry.scene.Scene
    phase : (n,) array
        Phases where the clearance is enforced.
    d_safe : float
        Required clearance [m].
    activation : float
        ``linearize`` keeps pairs with distance below ``d_safe + activation`` [m].
    backend : str
        Collision backend ("coal" default).
    chance : bool
        Tighten by ``kappa |J L|`` under an alpha.
    chance_margin : float
        Pairs farther than ``d_safe + activation + chance_margin`` [m] get no Jacobian
        (their chance tightening is taken as 0: keep the margin above kappa times the
        largest standard deviation of a link's motion).

    Notes
    -----
    The object caches its last evaluation (the SQP evaluates and then linearises at
    the same iterate); it is not thread-safe.
    """

    name = "clearance"

    def __init__(self, promp: Any, robot: Any, scene: Any, phase: Any, d_safe: float = 0.02,
                 *, activation: float = 0.1, backend: str = "coal",
                 chance: bool = True, chance_margin: float = 0.3) -> None:
        from promplan.geometry.collision import CollisionChecker

        if promp.n_dofs != robot.n_dofs:
            raise InvalidInputError("promp.n_dofs", f"{robot.n_dofs} (the robot's joints)",
                                    str(promp.n_dofs))
        self.d_safe = check_range("clearance.d_safe", d_safe, low=0.0)
        self.activation = check_range("clearance.activation", activation, low=0.0)
        self.chance = bool(chance)
        self.phase = np.asarray(phase, dtype=float)
        self.checker = CollisionChecker(robot, scene, backend=backend)
        n, d = self.phase.shape[0], promp.n_dofs
        self._H = promp.design(self.phase, 0).reshape(n, d, -1)
        self._c = promp.mean_trajectory(self.phase, 0) - self._H @ promp.mean
        self.pair_names = self.checker.pairs.names
        self.chance_margin = check_range("clearance.chance_margin", chance_margin, low=0.0)
        self._last: tuple[FloatArray, Linearization] | None = None

    def joints(self, v: FloatArray) -> FloatArray:
        """Joint trajectory (n, d) on the clearance grid for parameters v."""
        return np.asarray(self._H @ v + self._c)

    def _rows(self, v: FloatArray) -> Linearization:
        """Every (phase, pair) row at v; Jacobians only where the distance is below
        ``d_safe + activation + chance_margin`` (zero elsewhere). Cached for the last v."""
        # Same iterate up to round-off (a warm-started request re-evaluating its start):
        # distances move by less than 1e-12 m, reuse them.
        if (self._last is not None and self._last[0].shape == v.shape
                and np.max(np.abs(self._last[0] - v), initial=0.0) <= 1e-13):
            return self._last[1]
        Q = self.joints(v)
        dist = np.array(self.checker.check(Q, witnesses=False).distance)  # (n, P)
        n, P = dist.shape
        jac = np.zeros((n, P, self._H.shape[2]))
        near = dist <= self.d_safe + self.activation + self.chance_margin
        steps = np.flatnonzero(near.any(axis=1))
        if steps.size:
            dj = self.checker.distance_jacobians(Q[steps], select="all")
            dist[steps] = dj.distance
            jac[steps] = np.einsum("spd,sdk->spk", dj.jacobian, self._H[steps])
        lin = Linearization(dist.ravel(), jac.reshape(n * P, -1),
                            np.full(n * P, self.d_safe), np.repeat(self.phase, P),
                            np.tile(np.arange(P, dtype=np.int64), n))
        self._last = (v.copy(), lin)
        return lin

    def linearize(self, v: FloatArray) -> Linearization:
        """Rows of the pairs closer than ``d_safe + activation`` at v."""
        lin = self._rows(v)
        keep = lin.values <= self.d_safe + self.activation
        return Linearization(lin.values[keep], lin.jacobian[keep], lin.lower[keep],
                             lin.phase[keep], lin.item[keep])

    def evaluate(self, v: FloatArray) -> Linearization:
        """Every pair at every phase (the final, exhaustive check)."""
        return self._rows(v)

    def pair_name(self, item: int) -> str:
        """``"link/obstacle"`` name of a pair index (Conflict.item of a clearance row)."""
        a, b = self.pair_names[item]
        return f"{a}/{b}"
