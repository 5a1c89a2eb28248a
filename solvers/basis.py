"""Normalised Gaussian basis functions on a phase, with their derivatives.

The basis is shared by ProMPs and DMPs. For a phase ``x`` (ProMP: ``x = t / T`` in
[0, 1]; DMP: the canonical system's decaying phase) the unnormalised bumps are

    b_i(x) = exp(-(x - c_i)^2 / (2 h_i^2)),

and the normalised basis is ``g_i(x) = b_i(x) / sum_k b_k(x)`` (math.md, notation:
``g(x)`` sums to 1). Derivatives are taken with respect to the phase; a trajectory's
time derivatives follow by the chain rule (``d/dt = (dx/dt) d/dx``; for a ProMP of
duration T, ``dx/dt = 1 / T``).

Weight layout (used everywhere in promplan): the weight vector of a d-DoF primitive
is DoF-major, ``w = [w_dof0 (N_f); w_dof1 (N_f); ...]``, so that
``Phi_t^T = I_d kron g(x_t)^T`` and ``y_t = W g(x_t)`` with ``W = w.reshape(d, N_f)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from promplan.errors import InvalidInputError
from promplan.validation import FloatArray, as_array, check_int, check_range, describe, freeze

__all__ = ["GaussianBasis", "block_basis"]


@dataclass(frozen=True)
class GaussianBasis:
    """Normalised Gaussian basis on a phase.

    Parameters
    ----------
    n_basis : int
        Number of basis functions N_f (>= 1).
    width : float, optional
        Standard deviation h of every bump in phase units. Default: the spacing of
        the centres (``1 / (N_f - 1)`` for the default centres), times ``width_factor``.
    centers : (N_f,) array, optional
        Centres c_i in phase units. Default: ``linspace(-margin, 1 + margin, N_f)``.
    margin : float
        Extension of the default centres beyond [0, 1] (reduces boundary effects).
    width_factor : float
        Multiplies the default width.

    Examples
    --------
    >>> b = GaussianBasis(20)
    >>> G = b(np.linspace(0, 1, 100))          # (100, 20), rows sum to 1
    >>> dG = b(np.linspace(0, 1, 100), order=1)  # d g / d x
    """

    n_basis: int
    width: float | None = None
    centers: FloatArray | None = None
    margin: float = 0.0
    width_factor: float = 1.0
    _c: FloatArray = field(init=False, repr=False, compare=False)
    _h: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = check_int("n_basis", self.n_basis, low=1)
        check_range("margin", self.margin, low=0.0)
        check_range("width_factor", self.width_factor, low=0.0, low_open=True)
        if self.centers is None:
            c = np.linspace(-self.margin, 1.0 + self.margin, n) if n > 1 else np.array([0.5])
        else:
            c = as_array("centers", self.centers, (n,), copy=True)
        if self.width is None:
            spacing = float(np.mean(np.diff(np.sort(c)))) if n > 1 else 1.0
            h = np.full(n, spacing * self.width_factor)
        else:
            check_range("width", self.width, low=0.0, low_open=True)
            h = np.full(n, float(self.width))
        freeze(c, h)
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_h", h)
        if self.centers is not None:
            object.__setattr__(self, "centers", c)

    @property
    def center_values(self) -> FloatArray:
        """Centres c_i, shape (N_f,) (read-only)."""
        return self._c

    @property
    def widths(self) -> FloatArray:
        """Standard deviations h_i, shape (N_f,) (read-only)."""
        return self._h

    def __call__(self, phase: Any, order: int = 0, *, check: bool = True) -> FloatArray:
        """Evaluate the normalised basis or its phase derivatives.

        Parameters
        ----------
        phase : (n,) array_like or float
            Phases; must lie in [0, 1] when ``check`` is true.
        order : {0, 1, 2}
            Derivative order with respect to the phase.
        check : bool
            Validate the phases (turn off for internal calls on trusted grids or for
            DMP phases, which are also in [0, 1]).

        Returns
        -------
        G : (n, N_f) array
            ``G[k, i] = d^order g_i / dx^order at phase[k]``.
        """
        x = np.atleast_1d(np.asarray(phase, dtype=float))
        if check:
            x = as_array("phase", x, (None,))
            if x.size and (x.min() < 0.0 or x.max() > 1.0):
                raise InvalidInputError(
                    "phase", "values in [0, 1]", f"range [{x.min():.6g}, {x.max():.6g}]"
                )
        if order not in (0, 1, 2):
            raise InvalidInputError("order", "one of 0, 1, 2", repr(order))
        u = (x[:, None] - self._c[None, :]) / self._h[None, :]
        # Subtract the per-row max exponent for stability far from all centres.
        e = -0.5 * u * u
        e -= e.max(axis=1, keepdims=True)
        b = np.exp(e)
        s = b.sum(axis=1, keepdims=True)
        g = b / s
        if order == 0:
            return g
        db = -(u / self._h[None, :]) * b
        ds = db.sum(axis=1, keepdims=True)
        dg = db / s - g * (ds / s)
        if order == 1:
            return dg
        ddb = (u * u - 1.0) / (self._h[None, :] ** 2) * b
        dds = ddb.sum(axis=1, keepdims=True)
        # g'' = b''/s - 2 b' s'/s^2 - b s''/s^2 + 2 b s'^2/s^3
        return ddb / s - 2.0 * db * ds / s**2 - g * dds / s + 2.0 * g * (ds / s) ** 2

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-safe)."""
        return {
            "n_basis": self.n_basis,
            "centers": self._c.tolist(),
            "width": float(self._h[0]),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GaussianBasis:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise InvalidInputError("basis", "a dict (GaussianBasis.to_dict form)",
                                    describe(data))
        missing = [k for k in ("n_basis", "centers", "width") if k not in data]
        if missing:
            raise InvalidInputError(f"basis.{missing[0]}", "keys n_basis, centers, width",
                                    repr(sorted(data)))
        n_basis = check_int("basis.n_basis", data["n_basis"], low=1)
        width = check_range("basis.width", data["width"], low=0.0, low_open=True)
        centers = as_array("basis.centers", data["centers"], (n_basis,))  # (one per basis)
        return cls(n_basis, width=width, centers=centers)


def block_basis(g: FloatArray, n_dofs: int) -> FloatArray:
    """Dense ``Phi^T`` rows for a few phases: ``I_d kron g^T`` stacked over phases.

    Parameters
    ----------
    g : (n, N_f) array
        Basis values (or derivatives) at n phases.
    n_dofs : int
        Number of DoFs d.

    Returns
    -------
    H : (n * d, d * N_f) array
        Row ``k * d + j`` maps the DoF-major weight vector to DoF j at phase k.
        Use only for a few phases (observations); for whole trajectories work with
        ``W @ g.T`` instead.
    """
    n, nf = g.shape
    eye = np.eye(n_dofs)
    return np.einsum("ab,kf->kabf", eye, g).reshape(n * n_dofs, n_dofs * nf)
