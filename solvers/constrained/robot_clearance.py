"""Robot obstacle clearance for the SQP: the collision module's distances and Jacobians.

For a joint-space ProMP of a robot, ``q_t = H_t v + c_t`` (design rows at phase x_t, the
constant from the offset; for a reduced ProMP ``H_t`` includes Omega). The collision
module (:func:`promplan.geometry.collision.distance_jacobians`) gives, per waypoint and
(link, obstacle) pair, the signed distance ``d`` and ``dd/dq = n^T (J_p,robot -
J_p,obstacle)`` at the witness points; the chain rule makes the clearance row

    d(q_t(v_k)) + (dd/dq) H_t (v - v_k) >= d_safe      (math.md, obstacle clearance).

The rows are enforced on a phase grid; ``linearize`` keeps the pairs closer than
``d_safe + activation`` and ``evaluate`` checks every pair at every phase.
``check_between`` checks the path between the grid phases (exact distances at
sub-phases and a certified Lipschitz bound, :mod:`~promplan.solvers.constrained.swept`)
and ``with_phases`` adds phases to the grid where it dips below ``d_safe`` (the local
refinement of :mod:`~promplan.solvers.constrained.refinement`).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.constrained.problem import Linearization, pinned_phases
from promplan.solvers.constrained.swept import SweptCheck, certify_between
from promplan.validation import FloatArray, as_array, check_range

__all__ = ["RobotClearance"]


class RobotClearance:
    """Signed distance of every robot link to every obstacle (and, with
    ``self_collision``, to every other link it may collide with) >= ``d_safe``.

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
        ``linearize`` keeps pairs with distance below ``d_safe + activation`` [m]; > 0
        (the QPs must see the rows about to become active).
    backend : str
        Collision backend ("coal" default).
    chance : bool
        Tighten by ``kappa |J L|`` under an alpha.
    chance_margin : float
        Pairs farther than ``d_safe + activation + chance_margin`` [m] get no Jacobian
        (their chance tightening is taken as 0: keep the margin above kappa times the
        largest standard deviation of a link's motion).
    swept_tolerance : float
        Between grid phases the mean's clearance may dip at most this far below
        ``d_safe`` [m] (``check_between``; > 0). The check trusts the backend's
        distances: with ``backend="fcl"`` (GJK errors up to ~2e-3 m) use a larger one.
    swept_step : float
        Initial motion bound between the sub-phases sampled by ``check_between`` [m]
        (segments are bisected near the obstacles until the bound is settled).
    self_collision : bool
        Also keep the robot's own non-adjacent link pairs ``d_safe`` apart (the
        collision module's self pairs: both links move, ``dd/dq`` is the difference of
        their witness-point Jacobians).

    Notes
    -----
    The object caches its last evaluation (the SQP evaluates and then linearises at
    the same iterate); it is not thread-safe.
    """

    name = "clearance"

    def __init__(self, promp: Any, robot: Any, scene: Any, phase: Any, d_safe: float = 0.02,
                 *, activation: float = 0.1, backend: str = "coal",
                 chance: bool = True, chance_margin: float = 0.3,
                 swept_tolerance: float = 1e-3, swept_step: float = 0.05,
                 self_collision: bool = False) -> None:
        from promplan.geometry.collision import CollisionChecker

        if promp.n_dofs != robot.n_dofs:
            raise InvalidInputError("promp.n_dofs", f"{robot.n_dofs} (the robot's joints)",
                                    str(promp.n_dofs))
        self.d_safe = check_range("clearance.d_safe", d_safe, low=0.0)
        # > 0: with no band the QPs see a row only once it is violated, and the SQP
        # zig-zags across d_safe (QA6a: 0 ended not_converged where 1e-4 solved in 21)
        self.activation = check_range("clearance.activation", activation, low=0.0,
                                      low_open=True)
        self.chance = bool(chance)
        self.phase = np.asarray(phase, dtype=float)
        self.checker = CollisionChecker(robot, scene, backend=backend,
                                        self_collision=bool(self_collision))
        n, d = self.phase.shape[0], promp.n_dofs
        self._H = promp.design(self.phase, 0).reshape(n, d, -1)
        self._c = promp.mean_trajectory(self.phase, 0) - self._H @ promp.mean
        self.pair_names = self.checker.pairs.names
        self.chance_margin = check_range("clearance.chance_margin", chance_margin, low=0.0)
        self.swept_tolerance = check_range("clearance.swept_tolerance", swept_tolerance,
                                           low=0.0, low_open=True)
        self.swept_step = check_range("clearance.swept_step", swept_step, low=0.0,
                                      low_open=True)
        self._promp = promp
        self._tightening: tuple[float, FloatArray] | None = None  # (kappa, T), see below
        self._margin: FloatArray | None = None
        self._tightened: RobotClearance | None = None  # the last with_tightening result
        self._rate: FloatArray | None = None
        self._last: tuple[FloatArray, Linearization, FloatArray] | None = None
        self._last_check: tuple[FloatArray, SweptCheck] | None = None
        self._subs: dict[tuple[int, ...], tuple[Any, np.ndarray]] = {}

    def joints(self, v: FloatArray) -> FloatArray:
        """Joint trajectory (n, d) on the clearance grid for parameters v."""
        return np.asarray(self._H @ v + self._c)

    def _rows(self, v: FloatArray) -> Linearization:
        """Every (phase, pair) row at v; Jacobians only where the distance is below
        ``d_safe + activation + chance_margin`` (zero elsewhere). Cached for the last v."""
        return self._evaluated(v)[0]

    def _evaluated(self, v: FloatArray) -> tuple[Linearization, FloatArray]:
        """:meth:`_rows` and the distances' joint-space gradients ``dd/dq`` (n, P, d)."""
        # Same iterate up to round-off (a warm-started request re-evaluating its start):
        # distances move by less than 1e-12 m, reuse them.
        if (self._last is not None and self._last[0].shape == v.shape
                and np.max(np.abs(self._last[0] - v), initial=0.0) <= 1e-13):
            return self._last[1], self._last[2]
        Q = self.joints(v)
        dist = np.array(self.checker.check(Q, witnesses=False).distance)  # (n, P)
        n, P = dist.shape
        dq = np.zeros((n, P, Q.shape[1]))
        near = dist <= self.d_safe + self.activation + self._jacobian_margin()
        steps = np.flatnonzero(near.any(axis=1))
        if steps.size:  # Jacobians of the near (phase, pair) entries only (0 elsewhere)
            d_near, j_near, computed = self._selected_jacobians(Q[steps], near[steps])
            part = dist[steps]
            part[:, computed] = d_near[:, computed]
            dist[steps] = part
            dq[steps] = j_near
        # dd/dv = dd/dq H_t for the rows with a gradient (far pairs have none: with 300
        # far spheres the dense product was 1.1 s of a 1.7 s solve)
        flat = dq.reshape(n * P, -1)
        rows = np.flatnonzero(np.any(flat != 0.0, axis=1))
        jac = np.zeros((n * P, self._H.shape[2]))
        jac[rows] = np.einsum("kd,kdm->km", flat[rows], self._H[rows // P])
        lin = Linearization(dist.ravel(), jac,
                            np.full(n * P, self.d_safe), np.repeat(self.phase, P),
                            np.tile(np.arange(P, dtype=np.int64), n))
        self._last = (v.copy(), lin, dq)
        return lin, dq

    def _selected_jacobians(self, Q: FloatArray, select: np.ndarray
                            ) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """Distances ``(N, P)`` and ``dd/dq`` ``(N, P, d)`` of the selected (waypoint,
        pair) entries of ``Q`` (Jacobians 0 elsewhere), and the ``(P,)`` mask of the
        pairs whose distances were computed (the others NaN).

        When the selected pairs involve at most half of the scene's obstacles, by a
        checker of the robot against those only (:meth:`_sub_checker`): far obstacles
        then cost no distance query at all (QA8: 200 far obstacles took a chance-
        tightened request from 0.24 s to 11.4 s, most of it in the queries of the
        shifted configurations of :meth:`linearize_tightened`)."""
        pairs = self.checker.pairs
        P = len(self.pair_names)
        wanted = np.flatnonzero(select.any(axis=0))
        obstacle_cols = wanted[~pairs.is_self[wanted]]
        obstacles = np.unique(pairs.second[obstacle_cols] - pairs.n_robot_geoms)
        if 2 * obstacles.size > len(self.checker.scene.obstacles):
            dj = self.checker.distance_jacobians(Q, select=select)
            return np.asarray(dj.distance), np.asarray(dj.jacobian), np.ones(P, bool)
        sub, cols = self._sub_checker(tuple(int(o) for o in obstacles))
        dj = sub.distance_jacobians(Q, select=select[:, cols])
        dist = np.full((Q.shape[0], P), np.nan)
        jac = np.zeros((Q.shape[0], P, Q.shape[1]))
        dist[:, cols] = dj.distance
        jac[:, cols] = dj.jacobian
        computed = np.zeros(P, bool)
        computed[cols] = True
        return dist, jac, computed

    def _sub_checker(self, obstacles: tuple[int, ...]) -> tuple[Any, np.ndarray]:
        """A checker of the robot against the scene's ``obstacles`` (indices; the same
        backend and self pairs) and the column in this clearance's pairs of each of its
        pairs; the last few kept (shared by this clearance's copies)."""
        from promplan.geometry.collision import CollisionChecker
        from promplan.geometry.scene import Scene

        cached = self._subs.get(obstacles)
        if cached is None:
            full = self.checker
            scene = Scene(tuple(full.scene.obstacles[i] for i in obstacles))
            sub = CollisionChecker(full.robot, scene, backend=full.backend_name,
                                   self_collision=full.self_collision)

            def keys(pairs: Any, obstacle_of: Any) -> list[tuple[Any, ...]]:
                G = pairs.n_robot_geoms
                return [("self", int(a), int(b)) if is_self else
                        ("obstacle", int(a), obstacle_of(int(b) - G))
                        for a, b, is_self in zip(pairs.first, pairs.second, pairs.is_self,
                                                 strict=True)]

            column = {k: j for j, k in enumerate(keys(full.pairs, lambda o: o))}
            cols = np.array([column[k] for k in keys(sub.pairs, lambda o: obstacles[o])],
                            dtype=np.int64)
            if len(self._subs) >= 8:
                self._subs.clear()
            cached = self._subs[obstacles] = (sub, cols)
        return cached

    def _pair_rates(self) -> FloatArray | None:
        """(P, d) bound on ``|dd/dq_j|`` per pair and joint [m/rad] (lever arms) at every
        configuration within the joint limits; None when that is unbounded (a prismatic
        joint without a finite limit below a revolute one)."""
        from promplan.errors import ModelError
        from promplan.geometry.collision.swept import motion_bound_matrix

        if self._rate is None:
            try:
                self._rate = self._rates_of(motion_bound_matrix(self.checker.robot))
            except ModelError:
                self._rate = np.full((len(self.pair_names), self.checker.robot.n_dofs),
                                     np.inf)
        return self._rate if np.all(np.isfinite(self._rate)) else None

    def _path_rates(self, v: FloatArray) -> FloatArray:
        """:meth:`_pair_rates`, or where the joint limits bound no lever arm, the bound
        along the mean path of parameters v: the basis is normalised, so ``|q_j(x)| <=
        max_i |W_ji|`` at every phase."""
        from promplan.geometry.collision.swept import motion_bound_matrix

        rates = self._pair_rates()
        if rates is not None:
            return rates
        extent = np.abs(self._weights(v)).max(axis=1)  # (d,) bound on |q_j| on the path
        return self._rates_of(motion_bound_matrix(self.checker.robot, extent[None]))

    def _rates_of(self, levers: FloatArray) -> FloatArray:
        """Pair rates (P, d) of geometry lever arms ``(G, d)`` (a mimic joint's primary
        counts for both geometries of a self pair)."""
        from promplan.geometry.collision.swept import coupled_columns, pair_rate_matrix

        pairs = self.checker.pairs
        return np.asarray(pair_rate_matrix(levers, pairs.first, pairs.second,
                                           pairs.is_self, pairs.n_robot_geoms,
                                           coupled_columns(self.checker.robot)))

    def with_tightening(self, kappa: float, factor: FloatArray) -> RobotClearance:
        """The same clearance, told the chance tightening ``kappa |(dd/dq) H_t T|`` it
        will be judged with (``T = factor``; the SQP's problem calls it).

        A pair needs a distance Jacobian only if it can enter the QP: closer than
        ``d_safe + activation`` plus what the tightening can subtract. That is bounded
        by ``kappa sum_j R_pj s_tj`` (``R_pj`` the pair's lever-arm bound on
        ``|dd/dq_j|``, ``s_tj`` the standard deviation of joint j at phase t under T),
        capped by ``chance_margin``; 0 without tightening (``kappa = 0`` or
        ``chance=False``). Without this call the margin is ``chance_margin`` everywhere
        (QA: with ``self_collision`` all 21 self pairs of arm7 are within 0.42 m, so
        every phase computed every pair's Jacobian: 1.34 s of 1.64 s).
        """
        kappa, T = float(kappa), np.asarray(factor, dtype=float)
        last = self._tightened
        if last is not None and last._tightening is not None and (
                last._tightening[0] == kappa and last._tightening[1].shape == T.shape
                and np.array_equal(last._tightening[1], T)):
            return last  # the same request again (a warm start): keep its caches
        out = copy.copy(self)
        out._tightening = (kappa, T)
        out._margin = None
        out._tightened = None
        out._last = out._last_check = None
        self._tightened = out
        return out

    def _jacobian_margin(self) -> FloatArray | float:
        """Distance beyond ``d_safe + activation`` within which pairs get Jacobians:
        (n, P) per phase and pair after :meth:`with_tightening`, else ``chance_margin``."""
        if self._tightening is None:
            return self.chance_margin
        if self._margin is not None and self._margin.shape[0] == self.phase.size:
            return self._margin
        kappa, T = self._tightening
        P = len(self.pair_names)
        if kappa <= 0 or not self.chance:
            self._margin = np.zeros((self.phase.size, P))
            return self._margin
        HT = self._H @ T  # (n, d, r)
        std = np.sqrt(np.einsum("ndr,ndr->nd", HT, HT))  # (n, d) joint std [rad]
        rates = self._pair_rates()
        if rates is None:  # (unbounded lever arms: the cap, chance_margin, everywhere)
            self._margin = np.full((self.phase.size, P), self.chance_margin)
            return self._margin
        bound = kappa * std @ rates.T  # (n, P) [m]
        self._margin = np.minimum(bound, self.chance_margin)
        return self._margin

    def _band_rows(self, lin: Linearization, dq: FloatArray, kappa: float,
                   factor: FloatArray | None) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """Rows of :meth:`evaluate` whose *tightened* value ``d - kappa sigma`` is within
        ``d_safe + activation``, with their ``J T`` (k, s) and ``sigma`` (k,).

        The tightening can exceed the activation (QA: alpha 0.05 on the arm, kappa
        sigma > 0.1 m): rows left out of the QP by their untightened distance were
        violated by every step, and the SQP stalled at 4.41 where IPOPT has 4.37.
        Without a tightening (``kappa = 0`` or no factor) the band is on ``d``.
        """
        P = dq.shape[1]
        band = self.d_safe + self.activation
        if kappa <= 0 or factor is None or not self.chance:
            keep = np.flatnonzero(lin.values <= band)
            return keep, np.zeros((keep.size, 0)), np.zeros(keep.size)
        margin = self._jacobian_margin()
        flat = margin.ravel() if isinstance(margin, np.ndarray) else margin
        near = np.flatnonzero(lin.values <= band + flat)
        B = (np.einsum("kd,kdm->km", dq[near // P, near % P], self._H[near // P]) @ factor)
        sigma = np.sqrt(np.einsum("ks,ks->k", B, B))
        inside = lin.values[near] - kappa * sigma <= band
        return near[inside], B[inside], sigma[inside]

    def linearize_tightened(self, v: FloatArray, factor: FloatArray,
                            kappa: float) -> Linearization:
        """Rows of ``d(q_t) - kappa sigma(v) >= d_safe`` linearised at v, the rows of
        :meth:`linearize`, ``sigma(v) = |(dd/dq) H_t T|`` (T = ``factor``) with its
        gradient ``H_t^T (d^2 d / dq^2) u``, ``u = H_t T T^T H_t^T (dd/dq)^T / sigma``.

        The collision module gives first derivatives only: the Hessian-vector product
        is a central difference of ``dd/dq`` along u (``|h u| = 1e-5`` rad), one batched
        distance-Jacobian call for all active rows. Without the gradient (sigma frozen at
        the iterate) the SQP stops short of the tightened problem's optimum.
        """
        lin, dq = self._evaluated(v)
        P = dq.shape[1]
        keep, B, sigma = self._band_rows(lin, dq, kappa, factor)
        step, pair = keep // P, keep % P
        H = self._H[step]  # (k, d, M)
        dsig = np.zeros((keep.size, H.shape[2]))
        live = np.flatnonzero(sigma > 0)
        if live.size:
            u = np.einsum("kdm,km->kd", H[live] @ factor,
                          B[live]) / sigma[live, None]  # (k, d) [rad per unit]
            h = 1e-5 / np.maximum(np.linalg.norm(u, axis=1), 1e-300)
            Q = self.joints(v)[step[live]]
            shifted = np.vstack([Q + h[:, None] * u, Q - h[:, None] * u])
            m = live.size
            rows = np.arange(m)
            wanted = np.zeros((2 * m, P), bool)  # each shifted q: its own row's pair only
            wanted[np.concatenate([rows, m + rows]), np.tile(pair[live], 2)] = True
            jac_w = self._selected_jacobians(shifted, wanted)[1]
            plus, minus = jac_w[rows, pair[live]], jac_w[m + rows, pair[live]]
            Hu = (plus - minus) / (2.0 * h[:, None])  # (k, d): Hessian of d times u
            dsig[live] = np.einsum("kd,kdm->km", Hu, H[live])
        return Linearization(lin.values[keep] - kappa * sigma,
                             lin.jacobian[keep] - kappa * dsig, lin.lower[keep],
                             lin.phase[keep], lin.item[keep])

    def linearize(self, v: FloatArray) -> Linearization:
        """Rows of the pairs closer than ``d_safe + activation`` at v (their tightened
        distance, after :meth:`with_tightening`)."""
        lin, dq = self._evaluated(v)
        kappa, T = self._tightening if self._tightening is not None else (0.0, None)
        keep = self._band_rows(lin, dq, kappa, T)[0]  # (the tightening it is judged with)
        return Linearization(lin.values[keep], lin.jacobian[keep], lin.lower[keep],
                             lin.phase[keep], lin.item[keep])

    def evaluate(self, v: FloatArray) -> Linearization:
        """Every pair at every phase (the final, exhaustive check)."""
        return self._rows(v)

    def pinned_rows(self, factor: FloatArray) -> np.ndarray:
        """Rows of :meth:`evaluate` (n P,) at phases whose configuration ``L`` cannot move."""
        return np.repeat(pinned_phases(self._H, factor), len(self.pair_names))

    def with_phases(self, phases: Any) -> RobotClearance:
        """The same clearance with ``phases`` added to its grid (shares the checker).

        Parameters
        ----------
        phases : (k,) array
            Phases in [0, 1]; those already on the grid are ignored.
        """
        x = as_array("phases", np.atleast_1d(phases), (None,))
        if x.size and (x.min() < 0 or x.max() > 1):
            raise InvalidInputError("phases", "phases in [0, 1]", repr(x))
        x = np.setdiff1d(x, self.phase)
        out = copy.copy(self)
        if x.size:
            d = self._promp.n_dofs
            H = self._promp.design(x, 0).reshape(x.size, d, -1)
            c = self._promp.mean_trajectory(x, 0) - H @ self._promp.mean
            out.phase = np.concatenate([self.phase, x])
            out._H = np.concatenate([self._H, H])
            out._c = np.concatenate([self._c, c])
        out._tightened = None  # (its grid differs: its own tightened copies)
        out._last = out._last_check = None
        out._margin = None
        return out

    def _weights(self, v: FloatArray) -> FloatArray:
        """Basis weights ``(d, N_f)`` of parameters v (``Omega v + b`` for a reduced ProMP)."""
        p = self._promp
        w = v if p.projection is None else p.projection @ v
        if p.offset is not None:
            w = w + p.offset
        out: FloatArray = np.reshape(w, (p.n_dofs, -1))
        return out

    def check_between(self, v: FloatArray) -> SweptCheck:
        """Clearance of the mean path between the grid phases (:func:`certify_between`).

        Exact signed distances at sub-phases with a certified Lipschitz lower bound in
        between; phases where the distance falls below ``d_safe - swept_tolerance`` are
        in ``violations``. The check is on the mean (no chance tightening). Cached for
        the last v.
        """
        if (self._last_check is not None and self._last_check[0].shape == v.shape
                and np.array_equal(self._last_check[0], v)):
            return self._last_check[1]
        rate = self._path_rates(v)

        def distances(Q: FloatArray) -> FloatArray:
            return np.asarray(self.checker.check(Q, witnesses=False).distance)

        W = self._weights(v)
        basis = self._promp.basis  # phase derivatives: q(x) = g(x) W^T, q'' per unit phase^2

        def positions(x: FloatArray) -> FloatArray:
            return np.asarray(basis(x, 0, check=False) @ W.T)

        def curvature(x: FloatArray) -> FloatArray:
            return np.abs(basis(x, 2, check=False) @ W.T)

        grid, first = np.unique(self.phase, return_index=True)
        known = self._rows(v).values.reshape(self.phase.size, -1)[first]  # cached at v
        check = certify_between(grid, positions, curvature, distances, rate,
                                self.d_safe, self.swept_tolerance, self.swept_step,
                                grid_distances=known)
        self._last_check = (v.copy(), check)
        return check

    def pair_name(self, item: int) -> str:
        """``"link/obstacle"`` name of a pair index (Conflict.item of a clearance row)."""
        a, b = self.pair_names[item]
        return f"{a}/{b}"
