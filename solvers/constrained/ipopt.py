"""CasADi / IPOPT counterparts, for cross-checks and as the reference to beat.

Two nonlinear programs over a point ProMP among circular / spherical obstacles (the
setting of Frank et al.'s 2D experiments):

- :func:`solve_ipopt` is *the same problem* as the QP/SQP of
  :mod:`~promplan.solvers.constrained.sqp`: minimise ``|z|^2`` (``v = mu' + L z``,
  covariance fixed) under the linear rows and the exact nonlinear clearance
  ``|y_t(v) - c| - r - kappa sqrt(n(v)^T H_t Sigma' H_t^T n(v)) >= d_safe``
  (``n = (y - c) / |y - c|``, the linearised standard deviation of the distance, which
  is what the SQP tightens by at its solution). Both must agree where both converge.
- :func:`solve_frank` reimplements Frank et al.'s objective (Constrained ProMPs,
  T-RO 2022): optimise the mean **and** a Cholesky factor ``L`` of the covariance to
  minimise ``KL(N(mu, L L^T) || N(mu_0, Sigma_0))`` subject to chance constraints per
  step and constraint, ``P(violation) <= alpha``, evaluated as
  ``E[h] - z_{1-alpha} sqrt(Var[h]) >= 0`` with the moments of ``h(y_t(w))`` from the
  unscented transform of ``N(mu, L L^T)`` (2M + 1 sigma points in parameter space);
  linear constraints (walls) use the exact Gaussian quantile; via-points are
  equalities of the mean. Their code (L-BFGS inside an augmented-Lagrangian loop) is
  not available here, so IPOPT with exact derivatives solves the same objective.

:func:`solve_ipopt` also accepts a :class:`RobotClearance` whose scene holds only
spheres: the arm's forward kinematics (revolute joints of the Pinocchio model) and the
capsule-to-sphere signed distance ``|p_seg(q) - c| - r_link - r_sphere`` (closest point
of the link's segment) are written in CasADi and enforced exactly at the clearance's
phases, ``d(H_t v + c_t) >= d_safe`` (math.md, obstacle clearance: the constraint the
SQP linearises).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import DeadlineReached, InvalidInputError, SolverError
from promplan.solvers.constrained.clearance import PointClearance
from promplan.solvers.constrained.problem import ConstrainedProblem
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.validation import FloatArray

_EXPAND = True
#: IPOPT's return statuses for a time limit (``max_wall_time`` / ``max_cpu_time``, or the
#: deadline callback's stop).
_TIME_LIMIT = ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded", "User_Requested_Stop")

__all__ = ["FrankResult", "IpoptResult", "solve_frank", "solve_ipopt"]


class IpoptResult(NamedTuple):
    """Outcome of :func:`solve_ipopt`: status ("solved" or IPOPT's return status),
    parameters v (M,), whitened z (M,), iterations, wall time [s]."""

    status: str
    v: FloatArray
    z: FloatArray
    iterations: int
    time: float


class FrankResult(NamedTuple):
    """Outcome of :func:`solve_frank`: status, mean (M,), covariance (M, M), KL to the
    prior [nats], IPOPT iterations, solve time [s] and the CasADi symbolic build time [s]
    (graph expansion and derivatives, paid once per problem structure)."""

    status: str
    mean: FloatArray
    cov: FloatArray
    kl: float
    iterations: int
    time: float
    build_time: float = 0.0


def _deadline_callback(deadline: Deadline, n_x: int, n_g: int) -> Any:
    """A CasADi ``iteration_callback`` that stops IPOPT once ``deadline`` has passed.

    IPOPT's ``max_wall_time`` counts from the start of the solve, after the symbolic
    set-up, so it alone would overrun the deadline by the set-up time; this callback
    (one clock read per iteration) stops at the first iteration past the deadline.
    """
    import casadi as ca

    sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": 0}

    class _Stop(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.construct("deadline", {})

        def get_n_in(self) -> int:
            return int(ca.nlpsol_n_out())

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return str(ca.nlpsol_out(i))

        def get_name_out(self, i: int) -> str:
            return "stop"

        def get_sparsity_in(self, i: int) -> Any:
            return ca.Sparsity.dense(sizes[str(ca.nlpsol_out(i))], 1)

        def eval(self, arg: Any) -> list[int]:
            return [int(deadline.expired())]

    return _Stop()


def _ipopt(nlp: dict[str, Any], x0: FloatArray, lbg: FloatArray, ubg: FloatArray,
           max_iter: int, tol: float, lbfgs: bool = False,
           timing: list[float] | None = None, expand: bool = _EXPAND,
           deadline: Deadline | None = None) -> tuple[str, FloatArray, int]:
    """Build and run IPOPT.

    With a ``deadline``: IPOPT's ``max_wall_time`` is the time left [s] when the solver
    is built, an iteration callback stops it at the first iteration past the deadline
    (the set-up time counts too), and either exit raises DeadlineReached."""
    import casadi as ca

    opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "expand": expand,
                            "ipopt.max_iter": max_iter, "ipopt.tol": tol, "ipopt.sb": "yes"}
    if lbfgs:
        opts["ipopt.hessian_approximation"] = "limited-memory"
    if deadline is not None:
        check_deadline(deadline, "IPOPT set-up")
        opts["ipopt.max_wall_time"] = max(deadline.remaining(), 1e-6)
        opts["iteration_callback"] = _deadline_callback(
            deadline, int(nlp["x"].numel()), int(nlp["g"].numel()))
    try:
        t0 = time.perf_counter()
        solver = ca.nlpsol("solver", "ipopt", nlp, opts)
        t1 = time.perf_counter()
        check_deadline(deadline, "IPOPT set-up")
        sol = solver(x0=x0, lbg=lbg, ubg=ubg)
        if timing is not None:
            timing[:] = [t1 - t0, time.perf_counter() - t1]
    except RuntimeError as exc:
        raise SolverError(f"IPOPT failed: {exc}") from exc
    stats = solver.stats()
    iterations = int(stats.get("iter_count", 0))
    status = "solved" if stats.get("success") else str(stats.get("return_status"))
    if deadline is not None and status in _TIME_LIMIT and deadline.expired():
        raise DeadlineReached(f"IPOPT iteration {iterations} ({status})",
                              -deadline.remaining())
    return status, np.asarray(sol["x"]).ravel(), iterations


def _linear_rows(problem: ConstrainedProblem) -> tuple[FloatArray, FloatArray, FloatArray,
                                                      FloatArray]:
    """Stacked linear rows A (m, M), bounds and chance flags of the problem's blocks."""
    M = problem.n_params
    if not problem.blocks:
        return np.zeros((0, M)), np.zeros(0), np.zeros(0), np.zeros(0, bool)
    A = np.vstack([b.A for b in problem.blocks])
    lo = np.concatenate([b.lower for b in problem.blocks])
    hi = np.concatenate([b.upper for b in problem.blocks])
    ch = np.concatenate([np.full(b.n_rows, b.chance) for b in problem.blocks])
    return A, lo, hi, ch


def solve_ipopt(problem: ConstrainedProblem, *, z0: FloatArray | None = None,
                max_iter: int = 500, tol: float = 1e-10,
                deadline: Deadline | None = None) -> IpoptResult:
    """Solve the SQP's problem (fixed covariance) with IPOPT.

    Parameters
    ----------
    problem : ConstrainedProblem
        Linear blocks plus :class:`PointClearance` and :class:`RobotClearance` (capsule
        links, sphere obstacles only) nonlinear constraints; others raise
        InvalidInputError.
    z0 : (M,) array, optional
        Whitened start point (default ``problem.start``, or 0: the conditioned mean).
    max_iter, tol : IPOPT settings.
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`): checked before and
        after the symbolic set-up; IPOPT's ``max_wall_time`` is set to the time left
        [s] and an iteration callback stops IPOPT at the first iteration past the
        deadline; either exit raises :class:`~promplan.errors.DeadlineReached` (stage
        ``"IPOPT iteration k (<IPOPT status>)"``). None: no budget.
    """
    import casadi as ca

    check_deadline(deadline, "IPOPT problem build")
    t0 = time.perf_counter()
    M = problem.n_whitened
    L, mu, kappa = problem.factor, problem.mean, problem.kappa
    T = problem.tightening_factor  # the chance constraints' covariance factor
    # The arm's clearance is one kinematics function mapped over the phases: an MX graph
    # keeps it (and its derivatives) a single function instead of expanding every phase
    # (~0.1 s instead of ~4 s of symbolic set-up for 40 phases).
    robot = any(isinstance(nl, RobotClearance) for nl in problem.nonlinear)
    z = (ca.MX if robot else ca.SX).sym("z", M)
    v = mu + ca.mtimes(ca.DM(L), z)
    A, lo, hi, ch = _linear_rows(problem)
    g, lbg, ubg = [], [], []
    if A.shape[0]:
        norms = np.sqrt(np.einsum("ij,ij->i", A @ L, A @ L))
        # Rows z cannot move (exact via-points) hold already; IPOPT needs independent rows.
        movable = norms > 1e-6 * norms.max(initial=0.0)
        A, lo, hi, ch = A[movable], lo[movable], hi[movable], ch[movable]
        sig = np.sqrt(np.einsum("ij,ij->i", A @ T, A @ T)) * kappa * ch
        g.append(ca.mtimes(ca.DM(A), v))
        lbg.append(np.where(np.isfinite(lo), lo + sig, -np.inf))
        ubg.append(np.where(np.isfinite(hi), hi - sig, np.inf))
    for nl in problem.nonlinear:
        if isinstance(nl, RobotClearance):
            g_r, lb_r = _robot_clearance(nl, v, T, kappa)
            g.append(g_r)
            lbg.append(lb_r)
            ubg.append(np.full(lb_r.size, np.inf))
            continue
        if not isinstance(nl, PointClearance):
            raise InvalidInputError("problem.nonlinear", "PointClearance or RobotClearance "
                                    "(sphere obstacles) constraints", type(nl).__name__)
        n_steps = nl._H.shape[0]
        for t in range(n_steps):
            Ht = ca.DM(nl._H[t])
            y = ca.mtimes(Ht, v) + ca.DM(nl._c[t])
            HL = ca.DM(nl._H[t] @ T)
            for k in range(nl.radii.size):
                diff = y - ca.DM(nl.centers[k])
                dist = ca.sqrt(ca.sumsqr(diff) + 1e-12)
                val = dist - nl.radii[k]
                if kappa > 0 and nl.chance:
                    n = diff / dist
                    val = val - kappa * ca.sqrt(ca.sumsqr(ca.mtimes(HL.T, n)) + 1e-16)
                g.append(val)
                lbg.append(np.array([nl.d_safe]))
                ubg.append(np.array([np.inf]))
    nlp = {"x": z, "f": ca.sumsqr(z), "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
    x0 = (np.zeros(M) if problem.start is None else np.array(problem.start)) if z0 is None \
        else np.asarray(z0, float)
    status, zs, iters = _ipopt(nlp, x0, np.concatenate(lbg) if lbg else np.zeros(0),
                               np.concatenate(ubg) if ubg else np.zeros(0), max_iter, tol,
                               expand=_EXPAND and not robot, deadline=deadline)
    return IpoptResult(status, mu + L @ zs, zs, iters, time.perf_counter() - t0)


_AXES = {"RX": (1.0, 0.0, 0.0), "RY": (0.0, 1.0, 0.0), "RZ": (0.0, 0.0, 1.0)}


def _joint_axis(joint: Any, index: int) -> tuple[float, ...]:
    """Unit axis of a revolute joint of a Pinocchio model (RX/RY/RZ or unaligned)."""
    short = joint.shortname()
    kind = short.removeprefix("JointModel")
    if kind in _AXES:
        return _AXES[kind]
    if kind == "RevoluteUnaligned":
        a = np.asarray(joint.axis, float)
        return tuple(float(x) for x in a / np.linalg.norm(a))
    raise InvalidInputError(f"robot.model.joints[{index}]", "a revolute joint (RX, RY, RZ, "
                            "RevoluteUnaligned) for the IPOPT robot clearance", short)


def _rotation(axis: tuple[float, ...], angle: Any) -> Any:
    """Rodrigues rotation (3, 3) about a unit axis by a symbolic angle [rad]."""
    import casadi as ca

    x, y, zz = axis
    K = ca.DM([[0.0, -zz, y], [zz, 0.0, -x], [-y, x, 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * ca.mtimes(K, K)


def _capsule_sphere_function(clearance: RobotClearance, kappa: float = 0.0,
                             n_whitened: int = 0) -> Any:
    """CasADi function ``(q (d,), B (d r,)) -> distances (P,)`` [m] of the clearance's
    pairs, tightened by ``kappa |(dd/dq) B|`` (``B = H_t L`` column-major; with
    ``kappa = 0`` B is ignored).

    Forward kinematics ``oMi = oMi[parent] jointPlacement_i R(axis_i, q_i)`` of the
    Pinocchio model; a capsule (radius r, half length h along its local z) placed by
    ``oMi[parentJoint] placement``, against a sphere (centre c, radius R):
    ``d = |a + s (b - a) - c| - r - R``, ``s = clip((c - a).(b - a) / |b - a|^2, 0, 1)``.
    """
    import casadi as ca

    checker = clearance.checker
    robot, scene, pairs = checker.robot, checker.scene, checker.pairs
    shapes = sorted({o.shape for o in scene.obstacles})
    if shapes != ["sphere"] or np.any(pairs.is_self):
        raise InvalidInputError("clearance", "a RobotClearance whose scene has only sphere "
                                "obstacles and no self-collision pairs (supported: capsule "
                                "links vs spheres)", f"obstacle shapes {shapes}, "
                                f"{int(np.sum(pairs.is_self))} self pairs")
    model = robot.model
    q = ca.SX.sym("q", model.nq)
    rot: list[Any] = [ca.DM.eye(3)]
    pos: list[Any] = [ca.DM.zeros(3)]
    for i in range(1, model.njoints):
        parent, X = model.parents[i], model.jointPlacements[i]
        R = ca.mtimes(rot[parent], ca.DM(X.rotation))
        pos.append(pos[parent] + ca.mtimes(rot[parent], ca.DM(X.translation)))
        rot.append(ca.mtimes(R, _rotation(_joint_axis(model.joints[i], i),
                                          q[model.idx_qs[i]])))
    geoms = robot.collision_model.geometryObjects
    out = []
    for first, second in zip(pairs.first, pairs.second, strict=True):
        geom = geoms[int(first)]
        if type(geom.geometry).__name__ != "Capsule":
            raise InvalidInputError(f"robot.collision_model[{geom.name}]", "a Capsule link "
                                    "for the IPOPT robot clearance",
                                    type(geom.geometry).__name__)
        obstacle = scene.obstacles[int(second) - pairs.n_robot_geoms]
        j = geom.parentJoint
        centre = ca.mtimes(rot[j], ca.DM(geom.placement.translation)) + pos[j]
        half = ca.mtimes(ca.mtimes(rot[j], ca.DM(geom.placement.rotation)),
                         ca.DM([0.0, 0.0, float(geom.geometry.halfLength)]))
        a, ab = centre - half, 2 * half
        c = ca.DM(np.asarray(obstacle.pose)[:3, 3])
        s = ca.fmin(ca.fmax(ca.dot(c - a, ab) / ca.sumsqr(ab), 0.0), 1.0)
        out.append(ca.sqrt(ca.sumsqr(a + s * ab - c) + 1e-12)
                   - float(geom.geometry.radius) - float(obstacle.radius or 0.0))
    dist = ca.vertcat(*out)
    B = ca.SX.sym("B", model.nq * n_whitened)
    if kappa > 0:
        JB = ca.mtimes(ca.jacobian(dist, q), ca.reshape(B, model.nq, -1))
        dist = dist - kappa * ca.sqrt(ca.sum2(JB * JB) + 1e-16)
    return ca.Function("capsule_sphere", [q, B], [dist])


def _robot_clearance(clearance: RobotClearance, v: Any, L: FloatArray,
                     kappa: float) -> tuple[Any, FloatArray]:
    """Clearance rows ``d(H_t v + c_t) - kappa |(dd/dq) H_t L| >= d_safe`` (n P,), bounds.

    The tightening is the linearised standard deviation of the distance under
    ``Sigma' = L L^T`` (what the SQP tightens by at its solution)."""
    import casadi as ca

    kappa = kappa if clearance.chance else 0.0
    f = _capsule_sphere_function(clearance, kappa, L.shape[1])
    n, d, M = clearance._H.shape
    q_all = ca.mtimes(ca.DM(clearance._H.reshape(n * d, M)), v) + ca.DM(clearance._c.ravel())
    # B_t = H_t L column-major, one column per phase: (d r, n).
    HL = np.einsum("tdm,mr->trd", clearance._H, L).reshape(n, -1).T
    dist = ca.vec(f.map(n)(ca.reshape(q_all, d, n), ca.DM(HL)))  # (P n,), phase-major
    return dist, np.full(dist.shape[0], clearance.d_safe)


def _tril(M: int) -> tuple[np.ndarray, np.ndarray]:
    return np.tril_indices(M)


def solve_frank(
    prior_mean: FloatArray,
    prior_cov: FloatArray,
    clearance: Sequence[PointClearance],
    *,
    linear: Sequence[tuple[FloatArray, FloatArray]] = (),
    equalities: Sequence[tuple[FloatArray, FloatArray]] = (),
    alpha: float = 0.05,
    max_iter: int = 500,
    tol: float = 1e-8,
    exact_hessian: bool = False,
    deadline: Deadline | None = None,
) -> FrankResult:
    """Frank et al.'s KL objective over mean and Cholesky factor, solved by IPOPT.

    Parameters
    ----------
    prior_mean : (M,) array
    prior_cov : (M, M) array
    clearance : sequence of PointClearance
        Chance constraints ``P(|y_t - c| - r < d_safe) <= alpha`` per step and obstacle
        (unscented transform in parameter space).
    linear : sequence of (A (m, M), b (m,))
        Chance constraints ``P(A v > b) <= alpha`` per row (walls, limits), exact.
    equalities : sequence of (H (m, M), y (m,))
        Via-points on the mean.
    alpha : float
    max_iter, tol : IPOPT settings (500 iterations: Frank et al.'s L-BFGS budget).
    exact_hessian : bool
        IPOPT's exact Hessian instead of the limited-memory (L-BFGS) one (converges in
        fewer iterations at a much higher symbolic set-up cost).
    deadline : Deadline, optional
        As for :func:`solve_ipopt` (IPOPT's ``max_wall_time`` from the time left, and
        a per-iteration deadline callback).

    Returns
    -------
    FrankResult

    Raises
    ------
    DeadlineReached
        ``deadline`` passed during the set-up or IPOPT's time limit was hit.
    """
    import casadi as ca
    from scipy.stats import norm

    from promplan.solvers.linalg import cholesky, gaussian_kl

    check_deadline(deadline, "IPOPT problem build")
    t0 = time.perf_counter()
    M = prior_mean.shape[0]
    kappa = float(norm.ppf(1 - alpha))
    L0 = cholesky(prior_cov, max_tries=14).L
    L0inv = np.linalg.solve(L0, np.eye(M))  # small (M x M), for the KL's trace term
    rows, cols = _tril(M)
    mu = ca.MX.sym("mu", M)
    lv = ca.MX.sym("l", rows.size)
    # vec(L) (column-major) from the lower-triangular entries, through an SX function.
    l_in = ca.SX.sym("l_in", rows.size)
    l_mat = ca.SX.zeros(M, M)
    for i, (r, c) in enumerate(zip(rows, cols, strict=True)):
        l_mat[int(r), int(c)] = l_in[i]
    Lm = ca.Function("tril", [l_in], [l_mat])(lv)
    dm = ca.mtimes(ca.DM(L0inv), mu - ca.DM(prior_mean))
    B = ca.mtimes(ca.DM(L0inv), Lm)
    logdet = 2 * ca.sum1(ca.log(ca.fabs(ca.diag(Lm)) + 1e-300))
    kl = 0.5 * (ca.sumsqr(B) + ca.sumsqr(dm) - M + 2 * float(np.sum(np.log(np.diag(L0))))
                - logdet)
    g, lbg, ubg = [], [], []
    mu_s = ca.SX.sym("mu_s", M)
    l_s = ca.SX.sym("l_s", M, M)
    a_s = ca.SX.sym("a_s", M)
    f_lin = ca.Function("lin", [mu_s, l_s, a_s], [
        ca.dot(a_s, mu_s) + kappa * ca.sqrt(ca.sumsqr(ca.mtimes(l_s.T, a_s)) + 1e-16)])
    for A, b in linear:
        g.append(ca.vec(f_lin.map(A.shape[0])(mu, Lm, ca.DM(A.T))))
        lbg.extend([-np.inf] * A.shape[0])
        ubg.extend(np.asarray(b, float).tolist())
    for H, y in equalities:
        g.append(ca.mtimes(ca.DM(H), mu))
        lbg.extend(np.asarray(y, float).tolist())
        ubg.extend(np.asarray(y, float).tolist())
    # Unscented transform in parameter space: 2M sigma points, weights 1/(2M); one
    # CasADi function per (step, obstacle), mapped over all of them.
    for nl in clearance:
        n_steps, p, _ = nl._H.shape
        h_s = ca.SX.sym("h_s", p * M)
        c_s = ca.SX.sym("c_s", p)
        sig = ca.horzcat(mu_s + np.sqrt(M) * l_s, mu_s - np.sqrt(M) * l_s)  # (M, 2M)
        ys = ca.mtimes(ca.reshape(h_s, p, M), sig) + ca.repmat(c_s, 1, 2 * M)
        d = ca.sqrt(ca.sum1(ys ** 2) + 1e-12)
        m_h = ca.sum2(d) / (2 * M)
        v_h = ca.sum2((d - m_h) ** 2) / (2 * M)
        f_ut = ca.Function("ut", [mu_s, l_s, h_s, c_s], [m_h - kappa * ca.sqrt(v_h + 1e-16)])
        K = nl.radii.size
        # Column (t, k): vec(H_t) column-major and c_t - centre_k.
        Hs = np.repeat(nl._H.transpose(0, 2, 1).reshape(n_steps, p * M), K, axis=0).T
        cs = (nl._c[:, None, :] - nl.centers[None, :, :]).reshape(n_steps * K, p).T
        vals = f_ut.map(n_steps * K)(mu, Lm, ca.DM(Hs), ca.DM(cs))
        g.append(ca.vec(vals) - np.tile(nl.radii, n_steps))
        lbg.extend([nl.d_safe] * (n_steps * K))
        ubg.extend([np.inf] * (n_steps * K))
    x = ca.vertcat(mu, lv)
    nlp = {"x": x, "f": kl, "g": ca.vertcat(*g)}
    x0 = np.concatenate([prior_mean, L0[rows, cols]])
    timing = [0.0, 0.0]
    status, xs, iters = _ipopt(nlp, x0, np.asarray(lbg, float), np.asarray(ubg, float),
                               max_iter, tol, lbfgs=not exact_hessian, timing=timing,
                               deadline=deadline)
    mean = xs[:M]
    Ls = np.zeros((M, M))
    Ls[rows, cols] = xs[M:]
    cov = Ls @ Ls.T
    total = time.perf_counter() - t0
    return FrankResult(status, mean, cov, gaussian_kl(mean, cov, prior_mean, prior_cov),
                       iters, timing[1], total - timing[1])
