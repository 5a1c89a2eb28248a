"""Observation records for ProMP conditioning and their stacked linear form.

An :class:`Observation` says "at phase x, these DoFs (or their velocity /
acceleration) equal this value, up to this noise". :func:`stack_observations`
turns several of them into the linear-Gaussian form ``y* = H_w w + e``,
``e ~ N(0, Sigma*)`` that :func:`promplan.solvers.gaussian.condition_gaussian`
consumes (math.md, "Conditioning on observations").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from promplan.errors import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.validation import FloatArray, as_array, check_int, check_range, describe, freeze

__all__ = ["Observation", "StackedObservations", "stack_observations"]


@dataclass(frozen=True, eq=False)
class Observation:
    """One observation of a trajectory at one phase.

    Parameters
    ----------
    phase : float
        Phase x in [0, 1] (``t / duration``).
    value : (k,) array_like
        Observed values [DoF units; per second for ``derivative=1``, per second^2
        for ``derivative=2``].
    dofs : tuple of int, optional
        Which DoFs ``value`` refers to (distinct, in any order). ``None`` means all
        d DoFs (then k = d).
    derivative : {0, 1, 2}
        0 position, 1 velocity, 2 acceleration (time derivatives; the ProMP's
        ``duration`` converts phase derivatives to time derivatives).
    noise : float or (k, k) array_like, optional
        Observation noise covariance Sigma* (a float is a variance times I_k).
        ``None`` or 0 means exact conditioning.

    Raises
    ------
    InvalidInputError
        For a phase outside [0, 1], non-finite values, repeated or negative DoF
        indices, a wrong noise shape, or a negative / non-symmetric noise.
    """

    phase: float
    value: FloatArray
    dofs: tuple[int, ...] | None = None
    derivative: int = 0
    noise: FloatArray | float | None = None

    def __post_init__(self) -> None:
        phase = check_range("observation.phase", self.phase, 0.0, 1.0)
        value = as_array("observation.value", np.atleast_1d(self.value), (None,), copy=True)
        k = value.shape[0]
        if k == 0:
            raise InvalidInputError("observation.value", "at least one value", "an empty array")
        dofs: tuple[int, ...] | None = None
        if self.dofs is not None:
            raw = np.atleast_1d(np.asarray(self.dofs))
            if raw.ndim != 1 or not np.issubdtype(raw.dtype, np.integer):
                raise InvalidInputError(
                    "observation.dofs", "a tuple of non-negative ints", describe(self.dofs)
                )
            dofs = tuple(int(j) for j in raw)
            if any(j < 0 for j in dofs) or len(set(dofs)) != len(dofs):
                raise InvalidInputError(
                    "observation.dofs", "distinct non-negative DoF indices", repr(dofs)
                )
            if len(dofs) != k:
                raise InvalidInputError(
                    "observation.value", f"shape ({len(dofs)},) to match dofs={dofs}",
                    f"shape {value.shape}",
                )
        derivative = check_int("observation.derivative", self.derivative, 0, 2)
        noise: FloatArray | float | None
        if self.noise is None:
            noise = None
        elif np.ndim(self.noise) == 0:
            noise = check_range("observation.noise", self.noise, low=0.0)
        else:
            mat = as_array("observation.noise", self.noise, (k, k), copy=True)
            if not np.allclose(mat, mat.T, rtol=1e-10, atol=1e-12 * (np.abs(mat).max() + 1.0)):
                raise InvalidInputError("observation.noise", "a symmetric matrix", "asymmetric")
            lo = float(np.linalg.eigvalsh(mat).min())
            if lo < -1e-12 * max(float(np.trace(mat)), 1e-300):
                raise InvalidInputError(
                    "observation.noise", "a positive semi-definite covariance",
                    f"min eigenvalue {lo:.3g}",
                )
            freeze(mat)
            noise = mat
        freeze(value)
        object.__setattr__(self, "phase", phase)
        object.__setattr__(self, "value", value)
        object.__setattr__(self, "dofs", dofs)
        object.__setattr__(self, "derivative", derivative)
        object.__setattr__(self, "noise", noise)

    @property
    def size(self) -> int:
        """Number k of observed scalars."""
        return int(self.value.shape[0])

    def noise_matrix(self) -> FloatArray:
        """Sigma* as a (k, k) array (zeros for exact conditioning)."""
        k = self.size
        if self.noise is None:
            return np.zeros((k, k))
        if isinstance(self.noise, float):
            return self.noise * np.eye(k)
        return np.asarray(self.noise)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe form (keys phase, value, dofs, derivative, noise)."""
        noise: Any = self.noise
        if isinstance(noise, np.ndarray):
            noise = noise.tolist()
        return {
            "phase": self.phase,
            "value": self.value.tolist(),
            "dofs": None if self.dofs is None else list(self.dofs),
            "derivative": self.derivative,
            "noise": noise,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Observation:
        """Inverse of :meth:`to_dict` (missing optional keys take their defaults)."""
        if "phase" not in data or "value" not in data:
            raise InvalidInputError("observation", "keys phase and value", repr(sorted(data)))
        dofs = data.get("dofs")
        return cls(
            data["phase"],
            np.asarray(data["value"], dtype=float),
            None if dofs is None else tuple(dofs),
            data.get("derivative", 0),
            data.get("noise"),
        )


class StackedObservations(NamedTuple):
    """Several observations as one linear-Gaussian measurement of the weights w.

    Attributes
    ----------
    H : (m, d N_f) array
        Rows map the DoF-major weight vector w to the observed scalars.
    y : (m,) array
        Stacked values.
    noise : (m, m) array
        Block-diagonal noise covariance.
    slices : tuple of slice
        Rows belonging to each observation, in input order.
    """

    H: FloatArray
    y: FloatArray
    noise: FloatArray
    slices: tuple[slice, ...]


def as_observations(observations: Observation | Sequence[Observation]) -> tuple[Observation, ...]:
    """Validate a single observation or a non-empty sequence of them."""
    if isinstance(observations, Observation):
        return (observations,)
    if isinstance(observations, (str, bytes)) or not isinstance(observations, Sequence):
        raise InvalidInputError(
            "observations", "an Observation or a sequence of Observation", describe(observations)
        )
    obs = tuple(observations)
    if not obs:
        raise InvalidInputError("observations", "at least one Observation", "an empty sequence")
    for i, o in enumerate(obs):
        if not isinstance(o, Observation):
            raise InvalidInputError(f"observations[{i}]", "an Observation", describe(o))
    return obs


def stack_observations(
    observations: Observation | Sequence[Observation],
    basis: GaussianBasis,
    n_dofs: int,
    duration: float = 1.0,
) -> StackedObservations:
    """Stack observations into ``y* = H w + e`` for a d-DoF primitive on ``basis``.

    Parameters
    ----------
    observations : Observation or sequence of Observation
    basis : GaussianBasis
        The primitive's basis (N_f functions on the phase).
    n_dofs : int
        Number of DoFs d; every observed DoF index must be < d.
    duration : float
        Movement duration T [s]; the rows of a derivative-r observation are
        ``g^{(r)}(x) / T^r`` (chain rule, d/dt = (1/T) d/dx).

    Returns
    -------
    StackedObservations

    Raises
    ------
    InvalidInputError
        Unknown DoF index, or a value whose length does not match the DoFs.
    """
    obs = as_observations(observations)
    nf = basis.n_basis
    sizes = []
    for i, o in enumerate(obs):
        if o.dofs is None:
            if o.size != n_dofs:
                raise InvalidInputError(
                    f"observations[{i}].value", f"shape ({n_dofs},) (all DoFs)",
                    f"shape ({o.size},)",
                )
        elif max(o.dofs) >= n_dofs:
            raise InvalidInputError(
                f"observations[{i}].dofs", f"DoF indices in [0, {n_dofs - 1}]", repr(o.dofs)
            )
        sizes.append(o.size)
    m = int(sum(sizes))
    # basis rows g^{(r)}(x) / T^r, one evaluation per derivative order
    orders = [o.derivative for o in obs]
    if min(orders) == max(orders):  # the common case: one basis evaluation
        r = orders[0]
        rows = basis(np.array([o.phase for o in obs]), r, check=False)
        if r:
            rows = rows / duration**r
    else:
        rows = np.empty((len(obs), nf))
        for r in set(orders):
            idx = [i for i, o in enumerate(orders) if o == r]
            rows[idx] = basis(np.array([obs[i].phase for i in idx]), r,
                              check=False) / duration**r
    H = np.zeros((m, n_dofs * nf))
    y = np.empty(m)
    noise = np.zeros((m, m))
    slices = []
    row = 0
    for i, (o, k) in enumerate(zip(obs, sizes, strict=True)):
        dofs = range(n_dofs) if o.dofs is None else o.dofs
        g = rows[i]
        for r, j in enumerate(dofs):
            H[row + r, j * nf:(j + 1) * nf] = g
        y[row:row + k] = o.value
        if o.noise is not None:
            noise[row:row + k, row:row + k] = o.noise_matrix()
        slices.append(slice(row, row + k))
        row += k
    return StackedObservations(H, y, noise, tuple(slices))
