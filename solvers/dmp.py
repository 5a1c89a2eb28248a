"""Discrete dynamic movement primitives (DMP), the book's notation.

Transformation and canonical systems (math.md, "DMP"):

    tau z' = alpha_z (beta_z (g - y) - z) + f(x) + c(t),   tau y' = z,   tau x' = -alpha_x x,

with x(0) = 1, so ``x(t) = exp(-alpha_x t / tau)``, and the forcing term

    f(x) = s * W a(x),   a(x) = x g(u(x)),   u(x) = -ln(x) / alpha_x = t / tau (clipped to [0, 1]),

where ``g`` is the normalised Gaussian basis (:class:`~promplan.solvers.basis.GaussianBasis`,
centres uniform in normalised time u, which is exponential spacing in x, the usual
choice), ``W = weights.reshape(d, N_f)`` (DoF-major), ``c`` an optional coupling term
and ``s`` (d,) the goal-scaling factor.

Goal-scaling rule (``goal_scaling``), relative to the reference start/goal ``y0``,
``goal`` of the fitted demonstration (for which s = 1, so the weights are the plain
least-squares fit of the demo's forcing term):

- ``"ratio"`` (default, robust): a regularised ratio of the new and reference
  amplitudes, per DoF, with ``A = goal - y0`` (reference), ``A' = g' - y0'`` (new),
  ``e = amplitude_eps * span`` (span: the demo's range per DoF)::

      s = (A' A + e^2) / (A^2 + e^2),   clipped to [-max_goal_scale, max_goal_scale].

  For a clear reference amplitude (|A| >> e) this is ``A'/A``: the movement is scaled
  (a goal moved closer shrinks the whole shape, no overshoot); when the demo ends
  near where it started (A -> 0) it tends to 1 (the shape is replayed and the
  spring goes to the new goal) instead of dividing by ~0.
- ``"classic"``: ``s = A'/A`` (Ijspeert et al.): blows up when A -> 0 (kept for
  comparison; don't use it for demos that return near their start).
- ``"none"``: ``s = 1``.

Integration (:meth:`DMP.rollout`): the system is linear in (y, z) with a known input
f(t), so each step is advanced exactly for the homogeneous part (2 x 2 matrix
exponential shared by all DoFs) and by Simpson's rule for the input (4th order), the
step recursion ``s_{k+1} = E s_k + c_k`` run in C as two cascaded first-order filters
in the Schur basis of E (``scipy.signal.lfilter``; accurate for any dt);
a callable (state-dependent) coupling switches to classic RK4. Both cost O(N_t d).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.signal as sps

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.linalg import solve_normal_equations
from promplan.solvers.records import check_record
from promplan.validation import (
    FloatArray,
    as_array,
    check_choice,
    check_int,
    check_range,
    describe,
    freeze,
)

__all__ = ["ALPHA_X", "DMP", "FORMAT", "GOAL_SCALINGS", "Coupling", "DMPRollout"]

#: ``type`` tag of :meth:`DMP.to_dict`.
FORMAT = "promplan.dmp"
#: Default alpha_x: the canonical phase decays to x(tau) = 0.01 (keeps the weights O(f)).
ALPHA_X = float(np.log(100.0))
#: Valid goal-scaling rules (module docstring).
GOAL_SCALINGS = ("ratio", "classic", "none")

#: A coupling term: an array (n_steps, d) or ``c(t [s], y (d,), yd (d,)) -> (d,)``.
Coupling = FloatArray | Callable[[float, FloatArray, FloatArray], Any]


class DMPRollout(NamedTuple):
    """A DMP roll-out.

    Attributes
    ----------
    t : (n,) array  [s]
    y : (n, d) array  positions
    yd : (n, d) array  velocities [per s]
    ydd : (n, d) array  accelerations [per s^2]
    phase : (n,) array  canonical phase x(t) in (0, 1]
    """

    t: FloatArray
    y: FloatArray
    yd: FloatArray
    ydd: FloatArray
    phase: FloatArray


@dataclass(frozen=True, eq=False)
class DMP:
    """Discrete DMP (module docstring for the equations and the goal-scaling rule).

    Parameters
    ----------
    n_dofs : int
        d.
    basis : GaussianBasis
        N_f basis functions, evaluated at the normalised time ``u(x) = -ln(x)/alpha_x``.
    weights : (d N_f,) array
        Forcing-term weights, DoF-major.
    y0, goal : (d,) arrays
        Reference start and goal (those of the fitted demonstration).
    alpha_z, beta_z, alpha_x : float
        Gains (> 0); beta_z = alpha_z / 4 is critically damped.
    tau : float
        Duration [s] (the canonical phase reaches exp(-alpha_x) at t = tau).
    goal_scaling : {"ratio", "classic", "none"}
    span : (d,) array, optional
        Range of the demonstration per DoF (used by "ratio"); default |goal - y0|.
    amplitude_eps : float
        Relative regulariser e / span of the "ratio" rule.
    max_goal_scale : float
        Clip of the scale factor.
    n_steps : int
        Default number of roll-out samples (the demonstration's, set by :meth:`fit`).
    """

    n_dofs: int
    basis: GaussianBasis
    weights: FloatArray
    y0: FloatArray
    goal: FloatArray
    alpha_z: float = 25.0
    beta_z: float = 6.25
    alpha_x: float = ALPHA_X
    tau: float = 1.0
    goal_scaling: str = "ratio"
    span: FloatArray | None = None
    amplitude_eps: float = 0.1
    max_goal_scale: float = 5.0
    n_steps: int = 100

    def __post_init__(self) -> None:
        if not isinstance(self.basis, GaussianBasis):
            raise InvalidInputError("basis", "a GaussianBasis", describe(self.basis))
        d = check_int("n_dofs", self.n_dofs, low=1)
        nw = d * self.basis.n_basis
        w = as_array("weights", self.weights, (nw,), copy=True)
        y0 = as_array("y0", self.y0, (d,), copy=True)
        goal = as_array("goal", self.goal, (d,), copy=True)
        span = np.abs(goal - y0) if self.span is None else as_array("span", self.span, (d,),
                                                                     copy=True)
        if span.min() < 0.0:
            raise InvalidInputError("span", "non-negative values", f"min {span.min():.3g}")
        freeze(w, y0, goal, span)
        values = {
            "n_dofs": d, "weights": w, "y0": y0, "goal": goal, "span": span,
            "alpha_z": check_range("alpha_z", self.alpha_z, low=0.0, low_open=True),
            "beta_z": check_range("beta_z", self.beta_z, low=0.0, low_open=True),
            "alpha_x": check_range("alpha_x", self.alpha_x, low=0.0, low_open=True),
            "tau": check_range("tau", self.tau, low=0.0, low_open=True),
            "goal_scaling": check_choice("goal_scaling", self.goal_scaling, GOAL_SCALINGS),
            "amplitude_eps": check_range("amplitude_eps", self.amplitude_eps, low=0.0),
            "max_goal_scale": check_range("max_goal_scale", self.max_goal_scale, low=0.0,
                                          low_open=True),
            "n_steps": check_int("n_steps", self.n_steps, low=2),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    # ----------------------------------------------------------------- features
    @property
    def n_weights(self) -> int:
        """d N_f."""
        return self.n_dofs * self.basis.n_basis

    def phase_at(self, t: Any, tau: float | None = None) -> FloatArray:
        """Canonical phase ``x(t) = exp(-alpha_x t / tau)``, shape (n,)."""
        tau = self.tau if tau is None else tau
        return np.exp(-self.alpha_x * np.atleast_1d(np.asarray(t, dtype=float)) / tau)

    def _features(self, x: FloatArray) -> FloatArray:
        with np.errstate(divide="ignore"):
            u = np.clip(-np.log(np.maximum(x, 1e-300)) / self.alpha_x, 0.0, 1.0)
        return self.basis(u, check=False) * x[:, None]

    def forcing_features(self, phase: Any) -> FloatArray:
        """Features a(x) with f = s * W a(x) (s = 1 at the reference), shape (n, N_f).

        Parameters
        ----------
        phase : (n,) array_like
            Canonical phases x in [0, 1].
        """
        x = as_array("phase", np.atleast_1d(np.asarray(phase, dtype=float)), (None,))
        if x.size and (x.min() < 0.0 or x.max() > 1.0):
            raise InvalidInputError("phase", "canonical phases in [0, 1]",
                                    f"range [{x.min():.6g}, {x.max():.6g}]")
        return self._features(x)

    def goal_scale(self, y0: Any = None, goal: Any = None) -> FloatArray:
        """The goal-scaling factor s (d,) for a new start/goal (module docstring)."""
        y0n = self.y0 if y0 is None else as_array("y0", y0, (self.n_dofs,))
        gn = self.goal if goal is None else as_array("goal", goal, (self.n_dofs,))
        return self._scale(y0n, gn)

    def _scale(self, y0: FloatArray, goal: FloatArray) -> FloatArray:
        if self.goal_scaling == "none":
            return np.ones(self.n_dofs)
        ref = self.goal - self.y0
        new = goal - y0
        if self.goal_scaling == "classic":
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(ref != 0.0, new / np.where(ref != 0.0, ref, 1.0), 1.0)
            return np.asarray(s, dtype=float)
        span = np.abs(ref) if self.span is None else self.span
        e2 = (self.amplitude_eps * span) ** 2 + 1e-300
        s = (new * ref + e2) / (ref * ref + e2)
        return np.clip(s, -self.max_goal_scale, self.max_goal_scale)

    # ------------------------------------------------------------------- fitting
    def compute_forcing_term(self, t: Any, y: Any) -> tuple[FloatArray, FloatArray]:
        """Forcing-term targets of a demonstration under this DMP's gains.

        ``f_t = (tau^2 y'' - alpha_z (beta_z (g - y) - tau y')) / s`` with tau = t[-1] - t[0],
        g = y[-1], velocities/accelerations by second-order finite differences
        (``numpy.gradient``), s the goal scale of the demo's start/goal relative to
        this DMP's reference (1 for the demo it was fitted to).

        Parameters
        ----------
        t : (N_t,) array [s], strictly increasing, or a float dt [s]
        y : (N_t, d) array

        Returns
        -------
        phase : (N_t,) array
            Canonical phase x_t.
        f : (N_t, d) array
            Targets such that least squares of ``f_t ~ W a(x_t)`` gives the weights.
        """
        tt, yy = _check_demo(t, y, self.n_dofs)
        phase, f, _ = _forcing_targets(tt, yy, self.alpha_z, self.beta_z, self.alpha_x)
        s = self._scale(yy[0], yy[-1])
        return phase, f / np.where(s == 0.0, 1.0, s)

    def forcing_roundoff(self, t: Any, y: Any) -> FloatArray:
        """Round-off level of :meth:`compute_forcing_term`'s targets per DoF, shape (d,).

        The finite differences amplify the round-off ``eps |y|`` of the positions:
        ``r_a = eps max_t |y_a| (16 (tau / h)^2 + 4 alpha_z tau / h + alpha_z beta_z) / |s_a|``
        (h the smallest step; 4 and 16 bound the sums of ``numpy.gradient``'s second-order
        edge coefficients, once and twice applied). Targets of this size are round-off,
        not forcing: a constant DoF at 100 sampled on a float grid gives |f| ~ 2e-10.

        Parameters
        ----------
        t : (N_t,) array [s] or float dt [s]
        y : (N_t, d) array
        """
        tt, yy = _check_demo(t, y, self.n_dofs)
        ratio = float(tt[-1] / np.min(np.diff(tt)))
        az, bz = self.alpha_z, self.beta_z
        gain = 16.0 * ratio * ratio + 4.0 * az * ratio + az * bz
        s = np.abs(self._scale(yy[0], yy[-1]))
        out: FloatArray = (np.finfo(float).eps * gain * np.max(np.abs(yy), axis=0)
                           / np.where(s == 0.0, 1.0, s))
        return out

    @classmethod
    def fit(cls, y: Any, t: Any = None, n_basis: int = 20, *, alpha_z: float = 25.0,
            beta_z: float | None = None, alpha_x: float | None = None,
            ridge: float = 1e-10, goal_scaling: str = "ratio", amplitude_eps: float = 0.1,
            max_goal_scale: float = 5.0, basis: GaussianBasis | None = None) -> DMP:
        """Fit a DMP to one demonstration (positions only).

        Parameters
        ----------
        y : (N_t, d) array
            Demonstrated positions (N_t >= 3).
        t : (N_t,) array [s] or float dt [s], optional
            Sample times (strictly increasing) or the step; default dt = 1 / (N_t - 1).
        n_basis : int
            N_f (ignored if ``basis`` is given).
        alpha_z, beta_z, alpha_x : float
            Gains; defaults beta_z = alpha_z / 4 (critical damping) and
            alpha_x = ln(100) (the phase reaches 0.01 at t = tau).
        ridge : float
            Ridge regulariser of the least-squares weight fit (>= 0), relative to the
            mean diagonal of the features' Gram matrix; 0 is plain least squares (the
            least-norm solution when there are fewer samples than basis functions).
        goal_scaling, amplitude_eps, max_goal_scale
            See the module docstring.

        Returns
        -------
        DMP
            With y0 = y[0], goal = y[-1], tau = t[-1] - t[0].
        """
        y_arr = as_array("y", y, (None, None))
        if t is None:
            t = 1.0 / max(y_arr.shape[0] - 1, 1)
        tt, yy = _check_demo(t, y_arr, None)
        d = yy.shape[1]
        az = check_range("alpha_z", alpha_z, low=0.0, low_open=True)
        bz = az / 4.0 if beta_z is None else check_range("beta_z", beta_z, low=0.0,
                                                           low_open=True)
        ax = ALPHA_X if alpha_x is None else check_range("alpha_x", alpha_x, low=0.0,
                                                            low_open=True)
        ridge = check_range("ridge", ridge, low=0.0)
        if basis is None:
            basis = GaussianBasis(check_int("n_basis", n_basis, low=1))
        phase, f, tau = _forcing_targets(tt, yy, az, bz, ax)
        span = yy.max(axis=0) - yy.min(axis=0)
        proto = cls(d, basis, np.zeros(d * basis.n_basis), yy[0], yy[-1], az, bz, ax, tau,
                    goal_scaling, span, amplitude_eps, max_goal_scale, yy.shape[0])
        a = proto._features(phase)
        if ridge == 0.0:  # plain least squares, least-norm when underdetermined
            w = np.linalg.lstsq(a, f, rcond=None)[0]  # (N_f, d)
        else:
            gram = a.T @ a
            gram += (ridge * max(float(np.trace(gram)) / gram.shape[0], 1e-300)
                     ) * np.eye(len(gram))
            w = solve_normal_equations(gram, a.T @ f)  # (N_f, d)
        return proto.with_weights(w.T.reshape(-1))

    def with_weights(self, w: Any) -> DMP:
        """A copy with new forcing weights (d N_f,) (DoF-major)."""
        return DMP(self.n_dofs, self.basis, w, self.y0, self.goal, self.alpha_z, self.beta_z,
                   self.alpha_x, self.tau, self.goal_scaling, self.span, self.amplitude_eps,
                   self.max_goal_scale, self.n_steps)

    # ------------------------------------------------------------------ roll-out
    def rollout(self, *, n_steps: int | None = None, dt: float | None = None,
                y0: Any = None, goal: Any = None, tau: float | None = None,
                coupling: Coupling | None = None, yd0: Any = None) -> DMPRollout:
        """Integrate the DMP.

        Parameters
        ----------
        n_steps : int, optional
            Number of samples (>= 2), t = 0, dt, ..., (n_steps - 1) dt. Default
            ``round(tau / dt) + 1`` if dt is given, else :attr:`n_steps` (the
            demonstration's sample count after :meth:`fit`).
        dt : float, optional
            Step [s]; default ``tau / (n_steps - 1)``.
        y0, goal : (d,) array_like, optional
            New start and goal (default the reference ones).
        tau : float, optional
            New duration [s] (temporal scaling).
        coupling : (n_steps, d) array or callable, optional
            Additive coupling term c in the z equation (same units as f): an array
            sampled at the output times (linear in between) or
            ``c(t, y, yd) -> (d,)`` evaluated inside the integrator.
        yd0 : (d,) array_like, optional
            Initial velocity [per s] (default 0).

        Returns
        -------
        DMPRollout
        """
        d = self.n_dofs
        tau_r = self.tau if tau is None else check_range("tau", tau, low=0.0, low_open=True)
        if dt is not None:
            dt = check_range("dt", dt, low=0.0, low_open=True)
        if n_steps is None:
            n_steps = round(tau_r / dt) + 1 if dt is not None else self.n_steps
        n = check_int("n_steps", n_steps, low=2)
        h = tau_r / (n - 1) if dt is None else dt
        y_start = self.y0 if y0 is None else as_array("y0", y0, (d,))
        g = self.goal if goal is None else as_array("goal", goal, (d,))
        v0 = np.zeros(d) if yd0 is None else as_array("yd0", yd0, (d,))
        s = self._scale(y_start, g)
        wmat = self.weights.reshape(d, -1) * s[:, None]
        t = h * np.arange(n)
        t_mid = t[:-1] + 0.5 * h
        f: FloatArray = self._features(self.phase_at(t, tau_r)) @ wmat.T  # (n, d)
        f_mid: FloatArray = self._features(self.phase_at(t_mid, tau_r)) @ wmat.T
        az, bz = self.alpha_z, self.beta_z
        state0 = np.stack([y_start - g, tau_r * v0])  # (e = y - g, z)
        if coupling is None or not callable(coupling):
            if coupling is not None:
                c = as_array("coupling", coupling, (n, d))
                f = f + c
                f_mid = f_mid + 0.5 * (c[:-1] + c[1:])
            states = _integrate_linear(state0, f, f_mid, h, tau_r, az, bz)
            u = f
        else:
            states, u = _integrate_rk4(state0, f, f_mid, t, h, tau_r, az, bz, g, coupling)
        e, z = states[:, 0], states[:, 1]
        y_out = e + g
        yd = z / tau_r
        ydd = (az * (-bz * e - z) + u) / tau_r**2
        out = DMPRollout(np.array(t, dtype=float), y_out, yd, ydd,
                         np.array(self.phase_at(t, tau_r), dtype=float))
        freeze(*out)
        return out

    # ------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict: type, version, basis, n_dofs, weights, y0, goal, gains,
        tau, goal_scaling, span, amplitude_eps, max_goal_scale, n_steps."""
        return {
            "type": FORMAT, "version": 1, "basis": self.basis.to_dict(),
            "n_dofs": self.n_dofs, "weights": self.weights.tolist(), "y0": self.y0.tolist(),
            "goal": self.goal.tolist(), "alpha_z": self.alpha_z, "beta_z": self.beta_z,
            "alpha_x": self.alpha_x, "tau": self.tau, "goal_scaling": self.goal_scaling,
            "span": None if self.span is None else self.span.tolist(),
            "amplitude_eps": self.amplitude_eps, "max_goal_scale": self.max_goal_scale,
            "n_steps": self.n_steps,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DMP:
        """Inverse of :meth:`to_dict`."""
        check_record(data, FORMAT, ("basis", "n_dofs", "weights", "y0", "goal"), "DMP")
        return cls(data["n_dofs"], GaussianBasis.from_dict(data["basis"]), data["weights"],
                   data["y0"], data["goal"], data.get("alpha_z", 25.0),
                   data.get("beta_z", 6.25), data.get("alpha_x", ALPHA_X),
                   data.get("tau", 1.0), data.get("goal_scaling", "ratio"), data.get("span"),
                   data.get("amplitude_eps", 0.1), data.get("max_goal_scale", 5.0),
                   data.get("n_steps", 100))


# ---------------------------------------------------------------------- helpers
def _check_demo(t: Any, y: Any, n_dofs: int | None) -> tuple[FloatArray, FloatArray]:
    yy = as_array("y", y, (None, n_dofs))
    if yy.shape[0] < 3 or yy.shape[1] < 1:
        raise InvalidInputError("y", "shape (N_t, d) with N_t >= 3 and d >= 1",
                                f"shape {yy.shape}")
    if np.ndim(t) == 0:
        dt = check_range("dt", t, low=0.0, low_open=True)
        return dt * np.arange(yy.shape[0]), yy
    tt = as_array("t", t, (yy.shape[0],))
    if np.any(np.diff(tt) <= 0.0):
        raise InvalidInputError("t", "strictly increasing times", "non-increasing times")
    return tt - tt[0], yy


def _forcing_targets(t: FloatArray, y: FloatArray, az: float, bz: float,
                     ax: float) -> tuple[FloatArray, FloatArray, float]:
    """(phase, f, tau) of a demo: f = tau^2 y'' - az (bz (g - y) - tau y')."""
    tau = float(t[-1])
    yd = np.gradient(y, t, axis=0, edge_order=2)
    ydd = np.gradient(yd, t, axis=0, edge_order=2)
    f = tau**2 * ydd - az * (bz * (y[-1] - y) - tau * yd)
    return np.exp(-ax * t / tau), f, tau


def _system(tau: float, az: float, bz: float) -> FloatArray:
    """A of (e, z)' = A (e, z) + (0, u / tau)."""
    return np.array([[0.0, 1.0], [-az * bz, -az]]) / tau


def expm2(m: FloatArray) -> FloatArray:
    """Matrix exponential of a real 2 x 2 matrix in closed form.

    ``e^M = e^mu [cosh(q) I + sinh(q)/q (M - mu I)]`` with mu = tr(M)/2 and
    q^2 = -det(M - mu I) (q may be imaginary; the critically damped q = 0 gives
    ``e^mu (I + N)``).
    """
    mu = 0.5 * (m[0, 0] + m[1, 1])
    nmat = m - mu * np.eye(2)
    q2 = -(nmat[0, 0] * nmat[1, 1] - nmat[0, 1] * nmat[1, 0])
    if abs(q2) < 1e-8:
        ch, sh = 1.0 + q2 / 2.0 + q2 * q2 / 24.0, 1.0 + q2 / 6.0 + q2 * q2 / 120.0
    elif q2 > 0:
        q = np.sqrt(q2)
        ch, sh = np.cosh(q), np.sinh(q) / q
    else:
        q = np.sqrt(-q2)
        ch, sh = np.cos(q), np.sin(q) / q
    return np.exp(mu) * (ch * np.eye(2) + sh * nmat)


def _integrate_linear(state0: FloatArray, u: FloatArray, u_mid: FloatArray, h: float,
                      tau: float, az: float, bz: float) -> FloatArray:
    """Exact homogeneous propagation + Simpson for the known input; states (n, 2, d)."""
    a = _system(tau, az, bz)
    e_full = expm2(a * h)
    e_half = expm2(a * (0.5 * h))
    # B u = (0, u / tau): column 1 of each propagator acts on u / tau.
    b_full, b_half = e_full[:, 1] / tau, e_half[:, 1] / tau
    drive = (h / 6.0) * (b_full[None, :, None] * u[:-1, None, :]
                         + 4.0 * b_half[None, :, None] * u_mid[:, None, :])
    drive[:, 1, :] += (h / 6.0) * u[1:] / tau
    return _propagate(e_full, _schur_basis(tau, az, bz), state0, drive)


def _first_order(a: complex | float, x0: FloatArray, u: FloatArray) -> FloatArray:
    """``x_{k+1} = a x_k + u_k`` from x_0 (d,) for inputs u (K, d): x_1..x_K, shape (K, d)."""
    out, _ = sps.lfilter([1.0], [1.0, -a], u, axis=0, zi=(a * x0)[None])
    return np.asarray(out)


def _schur_basis(tau: float, az: float, bz: float) -> FloatArray:
    """Unitary Q (2, 2) whose first column is an eigenvector of A (and of every e^{A h}).

    A's eigenvalues are ``lambda = -az / (2 tau) +- sqrt(az^2 / 4 - az bz) / tau`` with the
    eigenvector ``(1, lambda tau)``, known in closed form (a numerical Schur form splits
    the critically damped double eigenvalue into a complex pair at round-off level).
    Q is real unless the system is underdamped (complex lambda).
    """
    q2 = 0.25 * az * az - az * bz
    root = np.sqrt(q2) if q2 >= 0.0 else 1j * np.sqrt(-q2)
    lam = (-0.5 * az + root) / tau
    v = np.array([1.0, lam * tau])
    v = v / np.linalg.norm(v)
    out: FloatArray = np.array([[v[0], -np.conj(v[1])], [v[1], np.conj(v[0])]])
    return out


def _propagate(e_full: FloatArray, q: FloatArray, state0: FloatArray,
               drive: FloatArray) -> FloatArray:
    """States of ``s_{k+1} = E s_k + c_k`` (s_0 (2, d), c (n - 1, 2, d)), shape (n, 2, d).

    In the Schur basis ``E = Q T Q^H`` (Q unitary from :func:`_schur_basis`, T upper
    triangular, its round-off-sized (2, 1) entry dropped; complex only for an
    underdamped system) the recursion is two cascaded first-order recursions, run in
    C by lfilter: ``w2' = t22 w2 + (Q^H c)_2``, ``w1' = t11 w1 + t12 w2 + (Q^H c)_1``. Q
    keeps the state's norm, so this is as accurate as iterating E itself (error
    ~ k eps). (The AR(2) form ``s_{k+2} = tr(E) s_{k+1} - det(E) s_k + ...`` it replaces
    carries the state in two consecutive samples, whose difference is O(h): at
    dt = 5e-7 its critically damped double root split by sqrt(eps) and the roll-out
    lost 1e-4.)
    """
    qh = q.conj().T
    tri = qh @ e_full @ q
    w0 = qh @ state0  # (2, d)
    c = np.matmul(qh, drive)  # (n - 1, 2, d)
    n = drive.shape[0] + 1
    w = np.empty((n, *state0.shape), dtype=np.result_type(tri, w0))
    w[0] = w0
    w[1:, 1] = _first_order(tri[1, 1], w0[1], c[:, 1])
    w[1:, 0] = _first_order(tri[0, 0], w0[0], tri[0, 1] * w[:-1, 1] + c[:, 0])
    out: FloatArray = np.matmul(q, w).real
    return out


def _integrate_rk4(state0: FloatArray, f: FloatArray, f_mid: FloatArray, t: FloatArray,
                   h: float, tau: float, az: float, bz: float, goal: FloatArray,
                   coupling: Callable[[float, FloatArray, FloatArray], Any],
                   ) -> tuple[FloatArray, FloatArray]:
    """Classic RK4 with a state-dependent coupling c(t, y, yd); returns states and f + c."""
    d = state0.shape[1]

    def coupled(tk: float, s: FloatArray) -> FloatArray:
        c = np.asarray(coupling(tk, s[0] + goal, s[1] / tau), dtype=float)
        if c.shape != (d,) or not np.all(np.isfinite(c)):
            raise InvalidInputError("coupling", f"a callable returning {d} finite values",
                                    describe(c))
        return c

    def deriv(s: FloatArray, u: FloatArray) -> FloatArray:
        return np.stack([s[1], az * (-bz * s[0] - s[1]) + u]) / tau

    n = f.shape[0]
    out = np.empty((n, 2, d))
    u_out = np.empty((n, d))
    s: FloatArray = state0
    out[0] = s
    for k in range(n - 1):
        tk = float(t[k])
        c1 = coupled(tk, s)
        k1 = deriv(s, f[k] + c1)
        s2 = s + 0.5 * h * k1
        k2 = deriv(s2, f_mid[k] + coupled(tk + 0.5 * h, s2))
        s3 = s + 0.5 * h * k2
        k3 = deriv(s3, f_mid[k] + coupled(tk + 0.5 * h, s3))
        s4 = s + h * k3
        k4 = deriv(s4, f[k + 1] + coupled(tk + h, s4))
        u_out[k] = f[k] + c1
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[k + 1] = s
    u_out[-1] = f[-1] + coupled(float(t[-1]), s)
    return out, u_out
