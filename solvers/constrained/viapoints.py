"""Via-points: joint-space equalities and task-space points through the kinematics.

Joint space: an exact :class:`~promplan.solvers.promp.Observation` (noise None / 0) is
first conditioned on (math.md, Gaussian conditioning: the conditioned mu', Sigma' of
the constrained QP) and then kept as equality rows ``H v = y* - H b`` so that the QP
moves the mean only along directions that keep it (block ``"via_point[i]"``, rows per
observed DoF). Noisy observations are conditioned on only (soft via-points).

Task space: :class:`TaskViaPoint` asks a robot frame to be at a position at a phase.
The map ``v -> p(q(v))`` is nonlinear; the prior is conditioned on its linearisation
``p(q_k) + J_p Phi^T Omega (v - v_k) = p*`` iterated at the posterior mean (Gauss-Newton
on the posterior mode, the iterated-Kalman form), and the SQP keeps the linearised
equality, re-linearised at each iterate (:class:`TaskViaPointConstraint`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError
from promplan.solvers.constrained.problem import ConstraintBlock, Linearization, pinned_phases
from promplan.solvers.constrained.result import Conflict
from promplan.solvers.gaussian import condition_gaussian
from promplan.validation import FloatArray, as_array, check_range, freeze

__all__ = ["TaskViaPoint", "TaskViaPointConstraint", "condition_task_via_points",
           "via_point_blocks"]


def via_point_blocks(promp: Any, observations: Sequence[Any]) -> list[ConstraintBlock]:
    """Equality rows of the exact joint-space observations (one block per observation).

    Parameters
    ----------
    promp : ProMP
    observations : sequence of Observation
        Already validated; noisy ones are skipped (soft via-points are conditioned on).

    The blocks are marked ``conditioned``: the ProMP they go with must be conditioned
    on the same observations (``promp.condition(observations)``), which leaves no
    variance along their rows, so the whitened QP keeps them as fixed rows.
    """
    from promplan.solvers.promp import stack_observations

    out = []
    for i, obs in enumerate(observations):
        if obs.noise is not None and np.any(obs.noise_matrix()):
            continue
        st = stack_observations(obs, promp.basis, promp.n_dofs, promp.duration)
        H = st.H if promp.projection is None else st.H @ promp.projection
        y = st.y if promp.offset is None else st.y - st.H @ promp.offset
        dofs = np.arange(promp.n_dofs) if obs.dofs is None else np.asarray(obs.dofs)
        out.append(ConstraintBlock(f"via_point[{i}]", H, y.copy(), y.copy(),
                                   np.full(y.shape[0], obs.phase), dofs, chance=False,
                                   conditioned=True))
    return out


@dataclass(frozen=True, eq=False)
class TaskViaPoint:
    """A robot frame position at one phase (exact).

    Parameters
    ----------
    phase : float
        In [0, 1].
    position : (3,) array  [m]
        World position of the frame.
    frame : str, optional
        Frame name (default: the robot's end effector).
    """

    phase: float
    position: FloatArray
    frame: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "phase", check_range("task_via_point.phase", self.phase,
                                                      0.0, 1.0))
        p = as_array("task_via_point.position", self.position, (3,), copy=True)
        freeze(p)
        object.__setattr__(self, "position", p)


class TaskViaPointConstraint:
    """Nonlinear equalities ``p_frame(q(v, x_i)) = p*_i`` for the SQP.

    Parameters
    ----------
    promp : ProMP
        Joint-space ProMP of the robot (``n_dofs == robot.n_dofs``).
    robot : Robot
    points : sequence of TaskViaPoint
    """

    chance = False

    def __init__(self, promp: Any, robot: Any, points: Sequence[TaskViaPoint],
                 name: str = "task_via_point") -> None:
        self.name = name
        self.robot = robot
        self.points = tuple(points)
        phases = np.array([p.phase for p in self.points])
        self._H = promp.design(phases, 0).reshape(len(self.points), promp.n_dofs, -1)
        self._c = (promp.mean_trajectory(phases, 0)
                   - np.einsum("kjm,m->kj", self._H, promp.mean))
        self._phase = np.repeat(phases, 3)
        self._target = np.concatenate([p.position for p in self.points])
        self._item = np.tile(np.arange(3), len(self.points))
        self._reach: list[Any] | None = None

    @property
    def design(self) -> FloatArray:
        """``(K, n, M)``: configuration at point k's phase = ``design[k] @ v`` + offset."""
        return self._H

    def joints(self, v: FloatArray) -> FloatArray:
        """Joint configurations (K, n) at the via-point phases for parameters v."""
        return np.asarray(np.einsum("kjm,m->kj", self._H, v) + self._c)

    def linearize(self, v: FloatArray) -> Linearization:
        """Positions and d p / d v (3K, M) at v."""
        from promplan.geometry.kinematics import frame_jacobians, frame_positions

        Q = self.joints(v)
        vals = np.empty((len(self.points), 3))
        jac = np.empty((len(self.points), 3, self._H.shape[2]))
        for k, pt in enumerate(self.points):
            vals[k] = frame_positions(self.robot, Q[k:k + 1], pt.frame)[0]
            J = frame_jacobians(self.robot, Q[k:k + 1], pt.frame)[0, :3]
            jac[k] = J @ self._H[k]
        return Linearization(vals.ravel(), jac.reshape(-1, self._H.shape[2]), self._target,
                             self._phase, self._item, equality=True)

    evaluate = linearize

    def curvature(self, v: FloatArray, multipliers: FloatArray) -> FloatArray:
        """``sum_i lambda_i d^2 g_i / dv^2`` (M, M): the rows' share of the Hessian of
        the Lagrangian at v, for the multipliers ``(3K,)`` of the rows of
        :meth:`linearize` (same order).

        ``d^2 p / dv^2 = H^T (d^2 p / dq^2) H`` per point (q = H v + c is linear in
        v); the frame's second derivatives in q are central differences of its
        Jacobian (step 1e-6 rad: error ~1e-12 relative, round-off ~1e-10).
        """
        from promplan.geometry.kinematics import frame_jacobians

        lam = np.asarray(multipliers, dtype=float).reshape(len(self.points), 3)
        Q = self.joints(v)
        n = Q.shape[1]
        h = 1e-6
        out = np.zeros((self._H.shape[2], self._H.shape[2]))
        for k, pt in enumerate(self.points):
            if not np.any(lam[k]):
                continue
            shifted = Q[k] + h * np.concatenate([np.eye(n), -np.eye(n)])
            J = frame_jacobians(self.robot, shifted, pt.frame)[:, :3]  # (2n, 3, n)
            d2 = (J[:n] - J[n:]) / (2 * h)  # d2[j, i, a] = d^2 p_i / dq_a dq_j
            K = np.einsum("i,jia->aj", lam[k], d2)
            K = 0.5 * (K + K.T)
            out += self._H[k].T @ K @ self._H[k]
        return out

    def proven_conflicts(self, tolerance: float) -> tuple[Conflict, ...]:
        """The points no configuration meets, ``item`` the point's index:

        - a point outside its frame's reach ball
          (:func:`~promplan.geometry.kinematics.compute_reach`) by more than
          ``tolerance`` [m], ``weight`` the excess [m];
        - two points of one frame at one phase more than ``2 tolerance`` apart (one
          configuration puts the frame at one place), ``weight`` their distance [m].
        """
        first = {c.item: c for c, _ in reversed(self._proven(tolerance))}
        return tuple(first[i] for i in sorted(first))

    def explain_proven(self, tolerance: float) -> str:
        """Why :meth:`proven_conflicts` holds, one clause a reason ("" if none)."""
        return "; ".join(dict.fromkeys(why for _, why in self._proven(tolerance)))

    def _proven(self, tolerance: float) -> list[tuple[Conflict, str]]:
        from promplan.geometry.kinematics import compute_reach

        if self._reach is None:  # (asked by the conditioning and by the SQP)
            self._reach = [compute_reach(self.robot, pt.frame) for pt in self.points]
        out = []
        for i, (pt, reach) in enumerate(zip(self.points, self._reach, strict=True)):
            excess = reach.excess(pt.position)
            if excess > tolerance:
                out.append((Conflict(self.name, "equal", i, (pt.phase,), excess),
                            f"point {i} beyond the robot's reach by {excess:.3g} m (farther "
                            "from the first fixed joint origin than the chain's link "
                            "lengths add up to)"))
        frames = [pt.frame or self.robot.end_effector for pt in self.points]
        for i, j in itertools.combinations(range(len(self.points)), 2):
            a, b = self.points[i], self.points[j]
            gap = float(np.linalg.norm(a.position - b.position))
            if a.phase == b.phase and frames[i] == frames[j] and gap > 2 * tolerance:
                why = (f"points {i} and {j} put frame {frames[i]!r} {gap:.3g} m apart at "
                       f"the same phase {a.phase:g}")
                out.extend((Conflict(self.name, "equal", k, (a.phase,), gap), why)
                           for k in (i, j))
        return out

    def pinned_rows(self, factor: FloatArray) -> np.ndarray:
        """Rows (3 K,) of points whose configuration ``L`` cannot move (e.g. an exact
        joint via-point at the same phase)."""
        return np.repeat(pinned_phases(self._H, factor), 3)


def condition_task_via_points(mean: FloatArray, cov: FloatArray,
                              constraint: TaskViaPointConstraint, *,
                              iterations: int = 20, tolerance: float = 1e-9,
                              start: FloatArray | None = None,
                              deadline: Deadline | None = None,
                              ) -> tuple[FloatArray, FloatArray, float]:
    """Condition N(mean, cov) on the task-space via-points, linearised and iterated.

    Each iteration conditions the *prior* on ``J (v - v_k) = p* - p(v_k)`` (the
    linearisation at the current posterior mean v_k), which converges to the mode of
    the posterior on the nonlinear constraint when the Gauss-Newton steps converge.
    The returned covariance is the prior conditioned on the linearisation at the
    returned mean (also when the first linearisation already holds the points).
    ``start`` (default ``mean``) is the first linearisation point: a point that holds
    the task points (``iterations=1``) gets its own linearisation's covariance.
    ``deadline`` (optional :class:`~promplan.deadline.Deadline`) is checked before every
    iteration (stage ``"task via-point iteration k"``).

    Returns
    -------
    mean : (M,) array
    cov : (M, M) array
    residual : float
        ``max |p(mean) - p*|`` [m] at the returned mean.
    """
    v = np.array(mean if start is None else start, dtype=float)
    post_cov = cov
    resid = np.inf
    for k in range(1, iterations + 1):
        check_deadline(deadline, f"task via-point iteration {k}")
        lin = constraint.linearize(v)
        resid = float(np.abs(lin.values - lin.lower).max())
        y = lin.lower - lin.values + lin.jacobian @ v
        post = condition_gaussian(mean, cov, lin.jacobian, y, np.zeros((y.size, y.size)))
        post_cov = post.cov
        if resid <= tolerance or k == iterations:
            break  # (v holds the points: its own linearisation's covariance)
        v = post.mean
    if not np.all(np.isfinite(v)):
        raise InvalidInputError("task_via_points", "reachable positions", "a diverging update")
    return v, post_cov, resid
