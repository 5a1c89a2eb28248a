"""Fitting ProMPs from demonstrations: per-demo ridge + weighted ML, and EM.

Both fits work on per-demonstration sufficient statistics (math.md, "ProMP" and the
E/M-steps with Omega = I): for demo j on its phase grid with basis matrix
``G_j (n_j, N_f)`` and positions ``Y_j (n_j, d)``,

    G_j^T G_j (N_f, N_f),  G_j^T Y_j (N_f, d),  Y_j^T Y_j (d, d),  n_j.

Because ``Phi_t = I_d kron g_t``, every trajectory-sized product reduces to these:
``Psi_j^T R^-1 Psi_j = Sigma_y^-1 kron G_j^T G_j`` and
``Psi_j^T R^-1 Y^j = vec(Sigma_y^-1 Y_j^T G_j)`` (DoF-major). So an EM iteration
costs O(groups (d N_f)^3 + N (d N_f)^2), independent of the number of steps N_t.
Demos sharing one phase grid share G_j and thus one posterior covariance.

Weighted ML (ridge): ``w_j = (G_j^T G_j + lambda I)^-1 G_j^T Y_j`` per DoF,
``mu = sum d_j w_j / D``, ``Sigma = sum d_j (w_j - mu)(w_j - mu)^T / D``; Sigma_y is
the weighted residual covariance.

EM (estimating Sigma_y): the information-form E-step
``Sigma_post = (Sigma^-1 + Sigma_y^-1 kron G^T G)^-1``,
``mu_j = Sigma_post (Sigma^-1 mu + vec(Sigma_y^-1 Y_j^T G_j))``, evaluated without
Sigma^-1 through a square-root factor ``Sigma = L L^T`` (see :func:`_e_step`: exact for a
singular Sigma, e.g. fewer demos than weights with the floors off); weighted M-step
``mu = sum d_j mu_j / D``, ``Sigma = sum d_j [Sigma_post + (mu_j - mu)(mu_j - mu)^T] / D``,
``Sigma_y = sum_j d_j sum_t [r r^T + Phi_t^T Sigma_post Phi_t] / sum_j d_j n_j``
(A.11 with unequal lengths). The objective, logged every iteration, is the weighted
marginal log-likelihood ``L = sum_j d_j log N(Y^j | Psi mu, Psi Sigma Psi^T + R)``
by Woodbury and the determinant lemma on ``Psi L``; it never decreases.

The data are centred first: with the per-DoF weighted mean
``m = sum_j d_j sum_t y_t / sum_j d_j n_j`` (d,), the fit of ``Y_j - m`` plus
``repeat(m, N_f)`` on the weights is the fit of ``Y_j`` (the basis sums to 1), so the
statistics carry no offset round-off and the ridge does not shrink the mean.
Floors, all relative to the per-DoF scales ``s_a`` [units_a^2]
(:func:`promplan.solvers.promp.floors.dof_scales`: DoF a's weighted variance, the
others' mean scale for a constant, zero or round-off DoF, the mean squares when no DoF
varies, 1 for all-zero data, the only absolute guard), are applied
in per-DoF-normalised coordinates (``S = diag(s) kron I_{N_f}``), so that the fit is
equivariant under per-DoF units (``y -> D y`` gives ``w -> (D kron I) w``, the other
DoFs unchanged) and fitting ``c Y`` gives means times c, covariances times c^2 (same
iterations): the returned weight covariance has the eigenvalues of
``S^-1/2 Sigma S^-1/2`` lifted (once, at the end of every fit) to
``max(cov_floor * trace / (d N_f), cov_floor_abs)``, so a rank-deficient prior (fewer
demos than weights) stays positive definite and exact conditioning can hit any value;
``noise_cov`` has the eigenvalues of ``diag(s)^-1/2 Sigma_y diag(s)^-1/2`` lifted (every
iteration) to ``max(1e-9 trace / d, noise_floor)``. The floors are relative to the
variance, so an offset changes nothing (QA D1: mean-square-relative floors lifted the
noise std of a 0.05-sized motion to 1e-3 at an offset of 100, 40x its true value). The
prior of a DoF with a small spread is then stiff, as its demonstrations say; the
planner's self-collision re-conditioning starts from its first plan, which keeps that
fast (it stalled from the prior's mean).

EM stopping rule: stop when ``L_k - L_{k-1} < tol * n_obs`` with
``n_obs = d sum_j d_j n_j`` the weighted number of observed values, i.e. when the
mean log-likelihood per observed value improves by less than ``tol`` nats. Scaling
the data adds a constant to L and scaling the weights multiplies L and n_obs alike,
so the rule (and the iteration count) is invariant to both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from promplan.deadline import Deadline, check_deadline
from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.linalg import cholesky, solve_normal_equations, symmetrize
from promplan.solvers.promp.floors import dof_scales, floor_cov_scaled, weighted_mean_square
from promplan.solvers.promp.model import ProMP
from promplan.validation import (
    FloatArray,
    as_array,
    check_choice,
    check_int,
    check_magnitude,
    check_range,
    freeze,
)

__all__ = [
    "DemoStatistics",
    "FitResult",
    "data_scale",
    "demo_statistics",
    "fit_promp",
    "log_likelihood",
]

_LOG_2PI = float(np.log(2.0 * np.pi))


class FitResult(NamedTuple):
    """Result of :func:`fit_promp`.

    Attributes
    ----------
    promp : ProMP
        The fitted full-weight ProMP.
    demo_weights : (N, d N_f) array
        Per-demo weight estimates (ridge: w_j; EM: posterior means mu_j).
    log_likelihood : tuple of float
        EM: the objective L before each update, the last entry the L of the
        returned model (after its covariance floor, which can lower it a little:
        13.5 of 15,312 nats for 30 demos of 2 DoFs x 50 steps and 10 basis
        functions; ``cov_floor=0`` leaves it unchanged) (nats); ridge: L of the
        returned model (one entry).
    n_iter : int
        EM iterations run (0 for ridge).
    converged : bool
        Whether EM met its tolerance (True for ridge).
    """

    promp: ProMP
    demo_weights: FloatArray
    log_likelihood: tuple[float, ...]
    n_iter: int
    converged: bool


class DemoStatistics(NamedTuple):
    """Sufficient statistics of demonstrations grouped by phase grid.

    Attributes
    ----------
    gtg : tuple of (N_f, N_f) arrays
        ``G^T G`` per group.
    members : tuple of (N_g,) int arrays
        Demo indices of each group.
    gty : (N, N_f, d) array
        ``G_j^T Y_j``.
    yty : (N, d, d) array
        ``Y_j^T Y_j``.
    n_steps : (N,) array
        n_j.
    weights : (N,) array
        d_j (non-negative, positive sum).
    """

    gtg: tuple[FloatArray, ...]
    members: tuple[Any, ...]
    gty: FloatArray
    yty: FloatArray
    n_steps: FloatArray
    weights: FloatArray


def _validate_demos(demos: Any, phases: Any) -> tuple[list[FloatArray], list[FloatArray]]:
    if isinstance(demos, np.ndarray) and demos.ndim == 3:
        demos = list(demos)
    if isinstance(demos, (str, bytes)) or not isinstance(demos, (Sequence, np.ndarray)):
        raise InvalidInputError("demos", "a sequence of (n_j, d) arrays", type(demos).__name__)
    if len(demos) == 0:
        raise InvalidInputError("demos", "at least one demonstration", "zero demonstrations")
    sizes: dict[str, int] = {}
    ys = [as_array(f"demos[{j}]", y, (None, "d"), sizes=sizes) for j, y in enumerate(demos)]
    for j, y in enumerate(ys):
        check_magnitude(f"demos[{j}]", y)
    if sizes["d"] < 1:
        raise InvalidInputError("demos[0]", "shape (n_j, d) with d >= 1", f"shape {ys[0].shape}")
    xs: list[FloatArray]
    if phases is None:
        for j, y in enumerate(ys):
            if y.shape[0] < 2:
                raise InvalidInputError(f"demos[{j}]", "at least 2 steps", f"shape {y.shape}")
        xs = [np.linspace(0.0, 1.0, y.shape[0]) for y in ys]
    else:
        if len(phases) != len(ys):
            raise InvalidInputError("phases", f"{len(ys)} phase arrays (one per demo)",
                                    f"{len(phases)}")
        xs = []
        for j, (x, y) in enumerate(zip(phases, ys, strict=True)):
            xj = as_array(f"phases[{j}]", x, (y.shape[0],))
            if xj.size and (xj.min() < 0.0 or xj.max() > 1.0):
                raise InvalidInputError(f"phases[{j}]", "values in [0, 1]",
                                        f"range [{xj.min():.6g}, {xj.max():.6g}]")
            if y.shape[0] < 1:
                raise InvalidInputError(f"demos[{j}]", "at least 1 step", f"shape {y.shape}")
            xs.append(xj)
    return ys, xs


def _validate_weights(weights: Any, n: int) -> FloatArray:
    if weights is None:
        return np.ones(n)
    dj = as_array("weights", weights, (n,))
    if dj.min() < 0.0 or dj.sum() <= 0.0:
        raise InvalidInputError("weights", f"{n} non-negative values with a positive sum",
                                f"min {dj.min():.3g}, sum {dj.sum():.3g}")
    return dj


def demo_statistics(
    demos: Sequence[Any] | FloatArray,
    basis: GaussianBasis,
    phases: Sequence[Any] | None = None,
    weights: Any = None,
) -> DemoStatistics:
    """Validate demonstrations and reduce them to sufficient statistics.

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays, or a (N, n, d) array
        Positions [DoF units]; demo j lies on ``phases[j]`` or ``linspace(0, 1, n_j)``.
    basis : GaussianBasis
    phases : sequence of (n_j,) arrays in [0, 1], optional
    weights : (N,) array_like, optional
        d_j >= 0 with a positive sum (default all 1).
    """
    ys, xs = _validate_demos(demos, phases)
    return _statistics(ys, xs, basis, _validate_weights(weights, len(ys)))


def _statistics(ys: list[FloatArray], xs: list[FloatArray], basis: GaussianBasis,
                dj: FloatArray, offset: FloatArray | None = None) -> DemoStatistics:
    """:class:`DemoStatistics` of validated demos (of ``Y_j - offset`` if given, (d,))."""
    groups: dict[bytes, list[int]] = {}
    for j, x in enumerate(xs):
        groups.setdefault(x.tobytes(), []).append(j)
    n, d, nf = len(ys), ys[0].shape[1], basis.n_basis
    gty = np.empty((n, nf, d))
    yty = np.empty((n, d, d))
    gtgs, members = [], []
    for idx in groups.values():
        g = basis(xs[idx[0]], check=False)
        stack = np.stack([ys[j] for j in idx])  # (N_g, n, d)
        if offset is not None:
            stack -= offset
        gty[idx] = np.matmul(g.T, stack)
        yty[idx] = np.matmul(stack.transpose(0, 2, 1), stack)
        gtgs.append(g.T @ g)
        members.append(np.asarray(idx))
    steps = np.array([y.shape[0] for y in ys], dtype=float)
    return DemoStatistics(tuple(gtgs), tuple(members), gty, yty, steps, dj)


def _residual_scatter(st: DemoStatistics, idx: Any, gtg: FloatArray,
                      wmat: FloatArray) -> FloatArray:
    """``sum_t (y_t - W g_t)(y_t - W g_t)^T`` per demo, shape (N_g, d, d); W (N_g, d, N_f)."""
    cross = np.matmul(wmat, st.gty[idx])  # W G^T Y  (N_g, d, d)
    return st.yty[idx] - cross - cross.transpose(0, 2, 1) + wmat @ gtg @ wmat.transpose(0, 2, 1)


def _weighted_moments(w: FloatArray, dj: FloatArray) -> tuple[FloatArray, FloatArray]:
    total = dj.sum()
    mu = dj @ w / total
    c = w - mu
    return mu, symmetrize((c * dj[:, None]).T @ c / total)


def log_likelihood(st: DemoStatistics, mean: FloatArray, cov: FloatArray,
                   noise_cov: FloatArray) -> float:
    """Weighted marginal log-likelihood L of demos under a full ProMP [nats].

    ``L = sum_j d_j log N(Y^j | Psi_j mu, Psi_j Sigma Psi_j^T + I kron Sigma_y)``
    computed by Woodbury and the matrix determinant lemma from sufficient statistics.
    """
    return _e_step(st, mean, cov, noise_cov)[2]


def _sqrt_factor(cov: FloatArray) -> FloatArray:
    """A square-root factor ``L (M, M)`` with ``L L^T = cov``, exact for a singular
    covariance (which a Cholesky factor or an inverse of it is not).

    ``cov = D C D`` with ``D = diag(sqrt(diag cov))`` and C its correlation matrix, and
    ``L = D chol(C)`` (no jitter: backward stable, ``L L^T = cov`` to round-off even when
    nearly singular) or, when that Cholesky breaks down (singular to round-off),
    ``L = D V sqrt(Lambda)`` from the eigendecomposition of C (round-off negative
    eigenvalues clipped to 0). Equilibrating first keeps the factor equivariant to the
    units of each DoF (factoring cov itself would mix a DoF of 1e-3 with one of 1e4 at
    the round-off of the larger).
    """
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sd = np.where(sd > 0.0, sd, 1.0)
    corr = symmetrize(cov / np.outer(sd, sd))
    try:
        root = np.linalg.cholesky(corr)
    except np.linalg.LinAlgError:
        lam, vec = np.linalg.eigh(corr)
        root = vec * np.sqrt(np.clip(lam, 0.0, None))
    out: FloatArray = sd[:, None] * root
    return out


def _e_step(st: DemoStatistics, mean: FloatArray, cov: FloatArray, noise_cov: FloatArray,
            ) -> tuple[FloatArray, list[FloatArray], float]:
    """Posterior means (N, M), posterior covariances per group, and L (current params).

    Never inverts Sigma_w (ill-conditioned, or singular with the floors off, although
    the marginal covariance ``Psi Sigma_w Psi^T + R`` is well conditioned): with
    ``Sigma_w = L L^T`` (:func:`_sqrt_factor`), ``F = Psi^T R^-1 Psi =
    Sigma_y^-1 kron G^T G`` and ``P = I + L^T F L`` (eigenvalues >= 1),

        posterior  mean mu + L P^-1 L^T b_j,   cov L P^-1 L^T,   b_j = Psi^T R^-1 (Y^j - Psi mu)
        L_j = -1/2 [n_j d log 2 pi + n_j log|Sigma_y| + log|P|
                    + e_j^T R^-1 e_j - (L^T b_j)^T P^-1 (L^T b_j)],   e_j = Y^j - Psi mu

    (Woodbury and the determinant lemma on ``Psi L``: the same values as math.md's
    information form, which needs ``Sigma_w^-1``).
    """
    d = noise_cov.shape[0]
    nf = st.gty.shape[1]
    lf = _sqrt_factor(cov)
    cy = cholesky(noise_cov, max_tries=14)
    sy_inv = cy.solve(np.eye(d))
    m0 = mean.reshape(d, nf)
    means = np.empty((st.gty.shape[0], d * nf))
    posts: list[FloatArray] = []
    total = 0.0
    eye = np.eye(d * nf)
    lf_blocks = lf.reshape(d, nf, -1)                   # DoF-major rows of L
    for gtg, idx in zip(st.gtg, st.members, strict=True):
        # F L = (Sigma_y^-1 kron G^T G) L without forming the kron: d (N_f^2 M) work
        flf = np.einsum("ab,bfm->afm", sy_inv, np.matmul(gtg, lf_blocks)).reshape(d * nf, -1)
        cp = cholesky(eye + lf.T @ flf, max_tries=14)
        # b_j = Psi^T R^-1 (Y^j - Psi mu), DoF-major: Sigma_y^-1 (Y - G M0^T)^T G flattened
        info = np.matmul(sy_inv, st.gty[idx].transpose(0, 2, 1)).reshape(len(idx), -1)
        b = info - (sy_inv @ m0 @ gtg).reshape(-1)
        lb = b @ lf                                     # (N_g, M): (L^T b_j)^T
        z = cp.solve(lb.T)                              # P^-1 L^T b_j  (M, N_g)
        means[idx] = mean + (lf @ z).T
        half = cp.solve_lower(lf.T)                     # C^-1 L^T, P = C C^T
        posts.append(symmetrize(half.T @ half))
        # log-likelihood of the current parameters
        rr = _residual_scatter(st, idx, gtg, np.broadcast_to(m0, (len(idx), d, nf)))
        q1 = np.einsum("ab,jba->j", sy_inv, rr)
        q2 = np.einsum("ja,aj->j", lb, z)
        nj = st.n_steps[idx]
        logdet = nj * cy.logdet() + cp.logdet()
        lj = -0.5 * (nj * d * _LOG_2PI + logdet + q1 - q2)
        total += float(st.weights[idx] @ lj)
    return means, posts, total


def data_scale(st: DemoStatistics) -> float:
    """The data's weighted mean square averaged over DoFs [units^2].

    ``s = sum_j d_j tr(Y_j^T Y_j) / (d sum_j d_j n_j)``; 1.0 when it is zero (all-zero
    demos). (A summary only: the fit's floors use the per-DoF scales of the
    centred data, module docstring.)
    """
    return weighted_mean_square(st.weights, st.yty, st.n_steps)


def _dof_mean(ys: list[FloatArray], dj: FloatArray) -> FloatArray:
    """Per-DoF weighted mean over every sample, ``sum_j d_j sum_t y_t / sum_j d_j n_j``, (d,)."""
    sums = np.stack([y.sum(axis=0) for y in ys])  # (N, d)
    lengths = np.array([y.shape[0] for y in ys], dtype=float)
    out: FloatArray = dj @ sums / float(dj @ lengths)
    return out


def _floor_noise(noise: FloatArray, scales: FloatArray, level: float) -> FloatArray:
    return floor_cov_scaled(noise, scales, 1e-9, level)


def _fit_ridge(st: DemoStatistics, ridge: float, scales: FloatArray, noise_level: float,
               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    n, nf, d = st.gty.shape
    w = np.empty((n, d * nf))
    scatter = np.zeros((d, d))
    for gtg, idx in zip(st.gtg, st.members, strict=True):
        sol = solve_normal_equations(  # (N_f, N_g d); ridge 0: least-norm if singular
            gtg + ridge * np.eye(nf), st.gty[idx].transpose(1, 0, 2).reshape(nf, -1))
        wmat = sol.reshape(nf, len(idx), d).transpose(1, 2, 0)  # (N_g, d, N_f)
        w[idx] = wmat.reshape(len(idx), -1)
        rr = _residual_scatter(st, idx, gtg, wmat)
        scatter += np.einsum("j,jab->ab", st.weights[idx], rr)
    mu, cov = _weighted_moments(w, st.weights)
    noise = _floor_noise(scatter / float(st.weights @ st.n_steps), scales, noise_level)
    return w, mu, cov, noise


def fit_promp(
    demos: Sequence[Any] | FloatArray,
    n_basis: int = 20,
    *,
    method: str = "ridge",
    weights: Any = None,
    phases: Sequence[Any] | None = None,
    basis: GaussianBasis | None = None,
    duration: float = 1.0,
    ridge: float = 1e-8,
    cov_floor: float = 1e-6,
    cov_floor_abs: float = 1e-10,
    noise_floor: float = 1e-10,
    max_iter: int = 100,
    tol: float = 1e-7,
    deadline: Deadline | None = None,
) -> FitResult:
    """Fit a full-weight ProMP to demonstrations.

    Parameters
    ----------
    demos : sequence of (n_j, d) arrays or a (N, n, d) array
        Demonstrated positions [DoF units], possibly of different lengths.
    n_basis : int
        N_f basis functions per DoF (ignored when ``basis`` is given).
    method : {"ridge", "em"}
        Per-demo ridge + weighted ML, or EM that also estimates Sigma_y (started
        from the ridge fit).
    weights : (N,) array_like, optional
        Per-demo weights d_j >= 0 (policy search passes them); default 1.
    phases : sequence of (n_j,) arrays, optional
        Phase of every sample in [0, 1]; default ``linspace(0, 1, n_j)``.
    basis : GaussianBasis, optional
        Basis to use (default ``GaussianBasis(n_basis)``).
    duration : float
        Duration T [s] stored in the ProMP (for velocities).
    ridge : float
        lambda of the per-demo ridge regression (>= 0) of the centred data (module
        docstring: the per-DoF mean is not shrunk); 0 with fewer samples than basis
        functions gives the least-norm weights of the centred data
        (``pinv(G) (Y - m) + repeat(m, N_f)``).
    cov_floor, cov_floor_abs : float
        Eigenvalue floor of the returned weight covariance, in per-DoF-normalised
        coordinates, relative to its mean eigenvalue / absolute (i.e. relative to each
        DoF's scale :func:`~promplan.solvers.promp.floors.dof_scales`, module
        docstring); the second keeps a zero covariance (one demo, identical demos)
        positive definite.
    noise_floor : float
        Eigenvalue floor of Sigma_y relative to each DoF's scale (its variance)
        (> 0; the default 1e-10 is a noise std of 1e-5 of each DoF's standard
        deviation).
    max_iter : int
        EM iteration limit.
    tol : float
        EM stops when L improves by less than ``tol * d sum_j d_j n_j``: the mean
        log-likelihood per observed value by less than ``tol`` nats (module docstring).
    deadline : Deadline, optional
        Wall-clock budget (:class:`promplan.deadline.Deadline`, absolute ``time.time()``
        [s]); EM checks it before every iteration (one clock read each). Ridge is one
        closed-form solve and does not check it. None (default): no budget.

    Returns
    -------
    FitResult

    Raises
    ------
    InvalidInputError
        Zero demos, wrong shapes, NaN/inf, mismatched DoF counts, negative weights
        or regularisers, phases outside [0, 1], an unknown method.
    DeadlineReached
        EM with ``deadline`` passed before an iteration (stage ``"EM iteration k"``).
    """
    method = check_choice("method", method, ("ridge", "em"))
    if basis is None:
        basis = GaussianBasis(check_int("n_basis", n_basis, low=1))
    elif not isinstance(basis, GaussianBasis):
        raise InvalidInputError("basis", "a GaussianBasis", type(basis).__name__)
    ridge = check_range("ridge", ridge, low=0.0)
    cov_floor = check_range("cov_floor", cov_floor, low=0.0)
    cov_floor_abs = check_range("cov_floor_abs", cov_floor_abs, low=0.0)
    noise_floor = check_range("noise_floor", noise_floor, low=0.0, low_open=True)
    max_iter = check_int("max_iter", max_iter, low=1)
    tol = check_range("tol", tol, low=0.0)
    duration = check_range("duration", duration, low=0.0, low_open=True)
    ys, xs = _validate_demos(demos, phases)
    dj = _validate_weights(weights, len(ys))
    # fit the centred data (exact: the basis sums to 1, so w + repeat(m, N_f) fits Y + m),
    # with every floor relative to the per-DoF scales (module docstring)
    offset = _dof_mean(ys, dj)
    st = _statistics(ys, xs, basis, dj, offset)
    d, nf = st.gty.shape[2], basis.n_basis
    scales = dof_scales(st.weights, st.yty, st.n_steps, offset)
    wscales = np.repeat(scales, nf)
    w_offset = np.repeat(offset, nf)

    def floor(c: FloatArray) -> FloatArray:
        return floor_cov_scaled(c, wscales, cov_floor, max(cov_floor_abs, 1e-300))

    w, mu, cov, noise = _fit_ridge(st, ridge, scales, noise_floor)
    if method == "ridge":
        cov = floor(cov)
        ll = log_likelihood(st, mu, cov, noise)
        mu, w = mu + w_offset, w + w_offset
        promp = ProMP._trusted(basis, d, mu, cov, _freeze_copy(noise), None, None, duration)
        freeze(w)
        return FitResult(promp, w, (ll,), 0, True)

    cov = floor(cov)
    history: list[float] = []
    converged = False
    dsum = float(st.weights.sum())
    n_obs = d * float(st.weights @ st.n_steps)  # weighted number of observed values
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        check_deadline(deadline, f"EM iteration {n_iter}")
        means, posts, ll = _e_step(st, mu, cov, noise)
        history.append(ll)
        w = means
        if len(history) > 1 and history[-1] - history[-2] < tol * n_obs:
            converged = True
            n_iter -= 1
            break
        mu_new, spread = _weighted_moments(means, st.weights)
        cov_new = spread.copy()
        scatter = np.zeros((d, d))
        for gtg, idx, post in zip(st.gtg, st.members, posts, strict=True):
            dg = float(st.weights[idx].sum())
            cov_new += post * (dg / dsum)
            wmat = means[idx].reshape(len(idx), d, -1)
            rr = _residual_scatter(st, idx, gtg, wmat)
            nf = gtg.shape[0]
            # sum_t Phi_t^T Sigma_post Phi_t = [tr(Sigma_post[i, k blocks] G^T G)]_ik
            spread_t = (post.reshape(d, nf, d, nf) * gtg[None, :, None, :]).sum(axis=(1, 3))
            scatter += np.einsum("j,jab->ab", st.weights[idx], rr)
            scatter += spread_t * dg
        mu = mu_new
        # spread + posterior covariances: PD by construction; the data-relative floor
        # stops the endless shrinking towards 0 of a degenerate spread (one demo,
        # identical demos), where L would creep up for ever
        cov = floor_cov_scaled(cov_new, wscales, 0.0, cov_floor_abs)
        noise = _floor_noise(scatter / float(st.weights @ st.n_steps), scales, noise_floor)
    else:
        history.append(0.0)  # (replaced below: L of the returned parameters)
    # the returned model has the floored covariance: its posteriors and its L (the floor
    # can lower L a little: it is the price of a prior exact conditioning can use)
    cov = floor(cov)
    w, _, history[-1] = _e_step(st, mu, cov, noise)
    mu, w = mu + w_offset, w + w_offset
    promp = ProMP._trusted(basis, d, mu, cov, _freeze_copy(noise), None, None, duration)
    freeze(w)
    return FitResult(promp, w, tuple(history), n_iter, converged)


def _freeze_copy(a: FloatArray) -> FloatArray:
    """A read-only copy of ``a``."""
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out
