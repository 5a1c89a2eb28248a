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
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import SolverError
from promplan.solvers.constrained.clearance import PointClearance
from promplan.solvers.constrained.problem import ConstrainedProblem
from promplan.validation import FloatArray

_EXPAND = True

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


def _ipopt(nlp: dict[str, Any], x0: FloatArray, lbg: FloatArray, ubg: FloatArray,
           max_iter: int, tol: float, lbfgs: bool = False,
           timing: list[float] | None = None) -> tuple[str, FloatArray, int]:
    import casadi as ca

    opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "expand": _EXPAND,
                            "ipopt.max_iter": max_iter, "ipopt.tol": tol, "ipopt.sb": "yes"}
    if lbfgs:
        opts["ipopt.hessian_approximation"] = "limited-memory"
    try:
        t0 = time.perf_counter()
        solver = ca.nlpsol("solver", "ipopt", nlp, opts)
        t1 = time.perf_counter()
        sol = solver(x0=x0, lbg=lbg, ubg=ubg)
        if timing is not None:
            timing[:] = [t1 - t0, time.perf_counter() - t1]
    except RuntimeError as exc:
        raise SolverError(f"IPOPT failed: {exc}") from exc
    stats = solver.stats()
    status = "solved" if stats.get("success") else str(stats.get("return_status"))
    return status, np.asarray(sol["x"]).ravel(), int(stats.get("iter_count", 0))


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
                max_iter: int = 500, tol: float = 1e-10) -> IpoptResult:
    """Solve the SQP's problem (fixed covariance) with IPOPT.

    Parameters
    ----------
    problem : ConstrainedProblem
        Linear blocks plus :class:`PointClearance` nonlinear constraints (others are
        not expressible here and raise SolverError).
    z0 : (M,) array, optional
        Whitened start point (default 0, the conditioned mean).
    max_iter, tol : IPOPT settings.
    """
    import casadi as ca

    t0 = time.perf_counter()
    M = problem.n_whitened
    L, mu, kappa = problem.factor, problem.mean, problem.kappa
    z = ca.SX.sym("z", M)
    v = mu + ca.mtimes(ca.DM(L), z)
    A, lo, hi, ch = _linear_rows(problem)
    g, lbg, ubg = [], [], []
    if A.shape[0]:
        norms = np.sqrt(np.einsum("ij,ij->i", A @ L, A @ L))
        # Rows z cannot move (exact via-points) hold already; IPOPT needs independent rows.
        movable = norms > 1e-6 * norms.max(initial=0.0)
        A, lo, hi, ch, norms = A[movable], lo[movable], hi[movable], ch[movable], norms[movable]
        sig = norms * kappa * ch
        g.append(ca.mtimes(ca.DM(A), v))
        lbg.append(np.where(np.isfinite(lo), lo + sig, -np.inf))
        ubg.append(np.where(np.isfinite(hi), hi - sig, np.inf))
    for nl in problem.nonlinear:
        if not isinstance(nl, PointClearance):
            raise SolverError(f"solve_ipopt handles PointClearance only, got {type(nl)}")
        n_steps = nl._H.shape[0]
        for t in range(n_steps):
            Ht = ca.DM(nl._H[t])
            y = ca.mtimes(Ht, v) + ca.DM(nl._c[t])
            HL = ca.DM(nl._H[t] @ L)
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
    x0 = np.zeros(M) if z0 is None else np.asarray(z0, float)
    status, zs, iters = _ipopt(nlp, x0, np.concatenate(lbg) if lbg else np.zeros(0),
                               np.concatenate(ubg) if ubg else np.zeros(0), max_iter, tol)
    return IpoptResult(status, mu + L @ zs, zs, iters, time.perf_counter() - t0)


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

    Returns
    -------
    FrankResult
    """
    import casadi as ca
    from scipy.stats import norm

    from promplan.solvers.linalg import cholesky, gaussian_kl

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
                               max_iter, tol, lbfgs=not exact_hessian, timing=timing)
    mean = xs[:M]
    Ls = np.zeros((M, M))
    Ls[rows, cols] = xs[M:]
    cov = Ls @ Ls.T
    total = time.perf_counter() - t0
    return FrankResult(status, mean, cov, gaussian_kl(mean, cov, prior_mean, prior_cov),
                       iters, timing[1], total - timing[1])
