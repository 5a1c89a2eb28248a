"""The ProMP value type: a Gaussian over primitive parameters and its trajectory.

A ProMP (math.md, "ProMP") is ``w ~ N(mu_w, Sigma_w)``, ``y_t = Phi_t^T w + eps``,
``eps ~ N(0, Sigma_y)`` with ``Phi_t^T = I_d kron g(x_t)^T`` (weights DoF-major).
Here the Gaussian is over parameters ``v ~ N(mean, cov)`` that map to the weights
through ``w = Omega v + b`` (``projection`` Omega, ``offset`` b); a full ProMP has
Omega = I, b = 0, and a reduced ProMP (math.md, "Dimensionality reduction") is the
same type with a tall Omega. Every operation goes through that linear map:

- trajectory mean ``E[y_t] = W_mean g(x_t)`` with ``W_mean = (Omega mu + b).reshape(d, N_f)``;
- trajectory covariance ``Phi_t^T Omega Sigma Omega^T Phi_t (+ Sigma_y)`` (A.5 corrected),
  computed by contractions over the basis axis, never with a (d N_t x d N_t) matrix;
- conditioning on :class:`Observation` records with ``H = H_w Omega`` and
  ``y* - H_w b`` through :func:`promplan.solvers.gaussian.condition_gaussian`.

Time derivatives use the chain rule ``d/dt = (1 / T) d/dx`` with T = ``duration``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis, block_basis
from promplan.solvers.gaussian import condition_gaussian
from promplan.solvers.linalg import cholesky
from promplan.solvers.promp.observation import Observation, stack_observations
from promplan.solvers.records import check_record
from promplan.validation import FloatArray, as_array, check_int, check_range, describe, freeze

__all__ = ["FORMAT", "ConditionResult", "ProMP"]

#: ``type`` tag of the serialised form (see :meth:`ProMP.to_dict`).
FORMAT = "promplan.promp"
_VERSION = 1
#: Phases processed at once by the covariance contractions (bounds temporary memory).
_CHUNK = 256


class ConditionResult(NamedTuple):
    """Result of :meth:`ProMP.condition`.

    Attributes
    ----------
    promp : ProMP
        The conditioned ProMP (a new object).
    residuals : tuple of (k,) arrays
        ``value - E'[observed quantity]`` per observation under the posterior mean
        (~0 for exact conditioning that the prior can explain; a miss is reported
        here, never silent).
    jitter : float
        Jitter that had to be added to the innovation covariance (0 if none).
    """

    promp: ProMP
    residuals: tuple[FloatArray, ...]
    jitter: float


def _owned(name: str, value: Any, shape: tuple[Any, ...]) -> FloatArray:
    """Validated read-only array; frozen float64 inputs are shared, anything else copied."""
    shared = isinstance(value, np.ndarray) and value.dtype == np.float64
    base: Any = value
    while shared and isinstance(base, np.ndarray):  # the whole view chain is read-only
        shared = not base.flags.writeable
        base = base.base
    arr = as_array(name, value, shape, copy=not shared)
    freeze(arr)
    return arr


def _symmetric(name: str, a: FloatArray) -> None:
    scale = float(np.abs(a).max()) if a.size else 0.0
    if a.size and float(np.abs(a - a.T).max()) > 1e-8 * (scale + 1e-300):
        raise InvalidInputError(name, "a symmetric matrix", "an asymmetric matrix")
    if a.size and float(np.diag(a).min()) < -1e-9 * scale:  # (round-off of a posterior)
        raise InvalidInputError(
            name, "a covariance (non-negative diagonal)", f"min diagonal {np.diag(a).min():.3g}"
        )


@dataclass(frozen=True, eq=False)
class ProMP:
    """Probabilistic movement primitive ``v ~ N(mean, cov)``, ``w = Omega v + b``.

    Parameters
    ----------
    basis : GaussianBasis
        N_f normalised Gaussian basis functions on the phase x in [0, 1].
    n_dofs : int
        Number of DoFs d.
    mean : (M,) array
        Parameter mean mu (M = d N_f for a full ProMP).
    cov : (M, M) array
        Parameter covariance Sigma (symmetric PSD).
    noise_cov : (d, d) array
        Observation noise Sigma_y [DoF units^2].
    projection : (d N_f, M) array, optional
        Omega; ``None`` means identity (a full-weight ProMP).
    offset : (d N_f,) array, optional
        b in ``w = Omega v + b``; ``None`` means 0.
    duration : float
        Movement duration T [s] (phase x = t / T); scales velocities (1/T) and
        accelerations (1/T^2).

    Notes
    -----
    Arrays are copied and made read-only (read-only float64 arrays are shared, so
    derived ProMPs share their basis, projection and noise arrays). Construction validates shapes,
    finiteness, symmetry and non-negative diagonals, not full PSD-ness: an indefinite
    ``cov`` with a positive diagonal is accepted, and :meth:`sample_params` then factors
    ``cov + jitter I`` with the least jitter of the library's rule
    (:func:`~promplan.solvers.linalg.cholesky`), i.e. draws from a wider Gaussian. No
    scale-free check can tell such a matrix from a legitimate one: the posterior of
    exact conditioning on as many values as parameters is round-off throughout, with
    eigenvalues down to -1.5 times its mean diagonal (and -2e-7 times it for 5 of 12
    values observed), so refusing matrices whose Cholesky factorisation needs a
    relative jitter would refuse those records. Pass PSD covariances.
    """

    basis: GaussianBasis
    n_dofs: int
    mean: FloatArray
    cov: FloatArray
    noise_cov: FloatArray
    projection: FloatArray | None = None
    offset: FloatArray | None = None
    duration: float = 1.0
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.basis, GaussianBasis):
            raise InvalidInputError("basis", "a GaussianBasis", describe(self.basis))
        d = check_int("n_dofs", self.n_dofs, low=1)
        nw = d * self.basis.n_basis
        proj = None
        if self.projection is not None:
            proj = _owned("projection", self.projection, (nw, None))
            if proj.shape[1] < 1:
                raise InvalidInputError("projection", f"shape ({nw}, M) with M >= 1",
                                        f"shape {proj.shape}")
        m = nw if proj is None else proj.shape[1]
        mean = _owned("mean", self.mean, (m,))
        cov = _owned("cov", self.cov, (m, m))
        _symmetric("cov", cov)
        noise = _owned("noise_cov", self.noise_cov, (d, d))
        _symmetric("noise_cov", noise)
        off = None if self.offset is None else _owned("offset", self.offset, (nw,))
        duration = check_range("duration", self.duration, low=0.0, low_open=True)
        for name, value in (("n_dofs", d), ("mean", mean), ("cov", cov), ("noise_cov", noise),
                            ("projection", proj), ("offset", off), ("duration", duration)):
            object.__setattr__(self, name, value)

    # ----------------------------------------------------------------- construction
    @classmethod
    def _trusted(cls, basis: GaussianBasis, n_dofs: int, mean: FloatArray, cov: FloatArray,
                 noise_cov: FloatArray, projection: FloatArray | None,
                 offset: FloatArray | None, duration: float) -> ProMP:
        """Build without validation from arrays the caller owns (internal fast path)."""
        self = object.__new__(cls)
        freeze(mean, cov)
        for name, value in (("basis", basis), ("n_dofs", n_dofs), ("mean", mean), ("cov", cov),
                            ("noise_cov", noise_cov), ("projection", projection),
                            ("offset", offset), ("duration", duration), ("_cache", {})):
            object.__setattr__(self, name, value)
        return self

    def with_params(self, mean: Any, cov: Any) -> ProMP:
        """A new ProMP with parameter mean (M,) and covariance (M, M); the rest is kept."""
        return ProMP(self.basis, self.n_dofs, mean, cov, self.noise_cov, self.projection,
                     self.offset, self.duration)

    # ------------------------------------------------------------------- properties
    @property
    def n_params(self) -> int:
        """M, the dimension of the parameter vector v."""
        return int(self.mean.shape[0])

    @property
    def n_weights(self) -> int:
        """d N_f, the dimension of the weight vector w."""
        return self.n_dofs * self.basis.n_basis

    def weight_mean(self) -> FloatArray:
        """``Omega mu + b``, shape (d N_f,) (read-only)."""
        if "w_mean" not in self._cache:
            w = self.mean.copy() if self.projection is None else self.projection @ self.mean
            if self.offset is not None:
                w = w + self.offset
            freeze(w)
            self._cache["w_mean"] = w
        out: FloatArray = self._cache["w_mean"]
        return out

    def weight_cov(self) -> FloatArray:
        """``Omega Sigma Omega^T``, shape (d N_f, d N_f) (read-only)."""
        if "w_cov" not in self._cache:
            if self.projection is None:
                c = self.cov
            else:
                p = self.projection
                c = p @ self.cov @ p.T
                c = 0.5 * (c + c.T)
                freeze(c)
            self._cache["w_cov"] = c
        out: FloatArray = self._cache["w_cov"]
        return out

    def _param_factor(self) -> FloatArray:
        """Lower factor L with ``L L^T = cov`` (+ the least jitter), cached."""
        if "chol" not in self._cache:
            self._cache["chol"] = cholesky(self.cov, max_tries=14).L
        out: FloatArray = self._cache["chol"]
        return out

    def _noise_factor(self) -> FloatArray:
        if "noise_chol" not in self._cache:
            self._cache["noise_chol"] = (
                cholesky(self.noise_cov, max_tries=14).L
                if np.any(self.noise_cov) else np.zeros_like(self.noise_cov)
            )
        out: FloatArray = self._cache["noise_chol"]
        return out

    # ------------------------------------------------------------------ trajectories
    def _basis(self, phase: Any, derivative: int) -> FloatArray:
        """Validated basis rows ``g^{(r)}(x) / T^r``, shape (n, N_f)."""
        r = check_int("derivative", derivative, 0, 2)
        x = as_array("phase", np.atleast_1d(np.asarray(phase, dtype=float)), (None,))
        if x.size and (x.min() < 0.0 or x.max() > 1.0):
            raise InvalidInputError(
                "phase", "values in [0, 1]", f"range [{x.min():.6g}, {x.max():.6g}]"
            )
        g = self.basis(x, r, check=False)
        return g / self.duration**r if r else g

    def design(self, phase: Any, derivative: int = 0) -> FloatArray:
        """Dense design matrix from parameters to the trajectory.

        Parameters
        ----------
        phase : (n,) array_like
            Phases in [0, 1].
        derivative : {0, 1, 2}
            Position, velocity [1/s] or acceleration [1/s^2].

        Returns
        -------
        H : (n d, M) array
            Row ``k d + j`` maps v to DoF j at ``phase[k]`` (excluding the offset
            term ``H_w b``). Only for few phases or moderate n.
        """
        h = block_basis(self._basis(phase, derivative), self.n_dofs)
        return h if self.projection is None else h @ self.projection

    def mean_trajectory(self, phase: Any, derivative: int = 0) -> FloatArray:
        """Mean ``E[y(x)]`` (or its time derivative), shape (n, d)."""
        g = self._basis(phase, derivative)
        # The offset is part of the weights: basis derivatives act on it as well.
        w = self.weight_mean().reshape(self.n_dofs, -1)
        return g @ w.T

    def cov_trajectory(self, phase: Any, derivative: int = 0,
                       include_noise: bool = True) -> FloatArray:
        """Covariance ``Phi_t^T Omega Sigma Omega^T Phi_t (+ Sigma_y)``, shape (n, d, d).

        ``include_noise`` adds Sigma_y (only for positions, ``derivative=0``: the
        observation noise is not differentiated).
        """
        g = self._basis(phase, derivative)
        d, nf = self.n_dofs, self.basis.n_basis
        sw = self.weight_cov().reshape(d * nf * d, nf)
        out = np.empty((g.shape[0], d, d))
        for s in range(0, g.shape[0], _CHUNK):
            gc = g[s:s + _CHUNK]
            # a[i, f, j, k] = sum_g Sigma[i f, j g] g_k[g]
            a = (sw @ gc.T).reshape(d, nf, d, gc.shape[0])
            out[s:s + _CHUNK] = np.einsum("ifjk,kf->kij", a, gc, optimize=True)
        out = 0.5 * (out + out.transpose(0, 2, 1))
        if include_noise and derivative == 0:
            out += self.noise_cov
        return out

    def var_trajectory(self, phase: Any, derivative: int = 0,
                       include_noise: bool = True) -> FloatArray:
        """Per-DoF variance (the diagonal of :meth:`cov_trajectory`), shape (n, d)."""
        g = self._basis(phase, derivative)
        d, nf = self.n_dofs, self.basis.n_basis
        sw = self.weight_cov().reshape(d, nf, d, nf)
        blocks = sw[np.arange(d), :, np.arange(d), :]  # (d, N_f, N_f) diagonal blocks
        t = g @ blocks  # (d, n, N_f)
        var = np.einsum("ikf,kf->ki", t, g)
        if include_noise and derivative == 0:
            var = var + np.diag(self.noise_cov)
        return np.maximum(var, 0.0)

    def std_trajectory(self, phase: Any, derivative: int = 0,
                       include_noise: bool = True) -> FloatArray:
        """Per-DoF standard deviation, shape (n, d)."""
        return np.sqrt(self.var_trajectory(phase, derivative, include_noise))

    # ---------------------------------------------------------------------- sampling
    def sample_params(self, n_samples: int, rng: np.random.Generator) -> FloatArray:
        """Draw parameter vectors v ~ N(mean, cov), shape (n_samples, M) (n_samples >= 0)."""
        n = check_int("n_samples", n_samples, low=0)
        if not isinstance(rng, np.random.Generator):
            raise InvalidInputError("rng", "a numpy.random.Generator", describe(rng))
        z = rng.standard_normal((n, self.n_params))
        return self.mean + z @ self._param_factor().T

    def sample(self, n_samples: int, phase: Any, rng: np.random.Generator,
               derivative: int = 0, include_noise: bool = False) -> FloatArray:
        """Sample trajectories, shape (n_samples, n, d).

        Parameters
        ----------
        n_samples : int
            >= 0 (0 gives an empty (0, n, d) array, like :meth:`sample_params`).
        phase : (n,) array_like
            Phases in [0, 1].
        rng : numpy.random.Generator
        derivative : {0, 1, 2}
        include_noise : bool
            Add eps ~ N(0, Sigma_y) per step (positions only). Off by default: the
            samples are of the weight distribution, so their covariance converges to
            ``cov_trajectory(phase, include_noise=False)`` (:meth:`cov_trajectory` and
            :meth:`std_trajectory` include Sigma_y by default).
        """
        g = self._basis(phase, derivative)
        v = self.sample_params(n_samples, rng)
        w = v if self.projection is None else v @ self.projection.T
        if self.offset is not None:
            w = w + self.offset
        # y[s, k, i] = sum_f g[k, f] W_s[i, f] (one BLAS contraction, output (S, n, d))
        # explicit N_f (not -1): n_samples = 0 gives an empty (0, n, d) array
        wmat = w.reshape(v.shape[0], self.n_dofs, self.basis.n_basis)
        y = np.einsum("kf,sif->ski", g, wmat, optimize=True)
        if include_noise and derivative == 0:
            y = y + rng.standard_normal(y.shape) @ self._noise_factor().T
        out: FloatArray = y
        return out

    # ------------------------------------------------------------------ conditioning
    def condition(self, observations: Observation | Sequence[Observation]) -> ConditionResult:
        """Condition on observations (math.md, Gaussian conditioning).

        Parameters
        ----------
        observations : Observation or sequence of Observation
            Several are conditioned on jointly. Their noise is the observation
            noise Sigma* (the ProMP's own Sigma_y is not added: None/0 means the
            trajectory passes exactly through the value).

        Returns
        -------
        ConditionResult
            ``(promp, residuals, jitter)``; ``self`` is unchanged.

        Raises
        ------
        InvalidInputError
            Empty observations, an unknown DoF, a value of the wrong length.
        """
        st = stack_observations(observations, self.basis, self.n_dofs, self.duration)
        h = st.H if self.projection is None else st.H @ self.projection
        y = st.y if self.offset is None else st.y - st.H @ self.offset
        post = condition_gaussian(self.mean, self.cov, h, y, st.noise)
        promp = ProMP._trusted(self.basis, self.n_dofs, post.mean, post.cov, self.noise_cov,
                               self.projection, self.offset, self.duration)
        residuals = tuple(post.residual[s].copy() for s in st.slices)
        freeze(*residuals)
        return ConditionResult(promp, residuals, float(post.jitter))

    # ----------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict.

        Keys: ``type`` ("promplan.promp"), ``version`` (1), ``basis``
        (:meth:`GaussianBasis.to_dict`: n_basis, centers, width), ``n_dofs``,
        ``mean`` (M floats), ``cov`` (M lists of M floats), ``noise_cov`` (d x d),
        ``projection`` (d N_f lists of M floats, or null), ``offset`` (d N_f floats
        or null), ``duration`` (seconds).
        """
        return {
            "type": FORMAT,
            "version": _VERSION,
            "basis": self.basis.to_dict(),
            "n_dofs": self.n_dofs,
            "mean": self.mean.tolist(),
            "cov": self.cov.tolist(),
            "noise_cov": self.noise_cov.tolist(),
            "projection": None if self.projection is None else self.projection.tolist(),
            "offset": None if self.offset is None else self.offset.tolist(),
            "duration": self.duration,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProMP:
        """Inverse of :meth:`to_dict` (validates everything)."""
        check_record(data, FORMAT, ("basis", "n_dofs", "mean", "cov", "noise_cov"), "ProMP")
        basis = GaussianBasis.from_dict(data["basis"])
        return cls(basis, data["n_dofs"], data["mean"], data["cov"], data["noise_cov"],
                   data.get("projection"), data.get("offset"), data.get("duration", 1.0))
