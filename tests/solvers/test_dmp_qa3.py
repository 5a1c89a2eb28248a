"""QA3 F4: the DMP roll-out stays exact as dt shrinks.

The step recursion ``s_{k+1} = E s_k + c_k`` ran as an AR(2) filter whose critically
damped double root splits by sqrt(eps): the pure spring-damper lost 1.1e-8 at
dt = 5e-6 and 7e-7 at dt = 5e-7. It now runs as two first-order recursions in a
unitary (Schur) basis of E, as accurate as iterating E.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from promplan.solvers.basis import GaussianBasis
from promplan.solvers.dmp import DMP, _integrate_linear, _system, expm2


def spring(alpha_z: float = 25.0, beta_z: float | None = None, n_dofs: int = 1) -> DMP:
    bz = alpha_z / 4 if beta_z is None else beta_z
    return DMP(n_dofs, GaussianBasis(5), np.zeros(5 * n_dofs), np.zeros(n_dofs),
               np.ones(n_dofs), alpha_z=alpha_z, beta_z=bz, tau=1.0)


def test_qa_critically_damped_spring_is_exact_at_tiny_dt() -> None:
    d0 = spring()
    a = d0.alpha_z / 2
    for n in (20001, 200001):  # dt = 5e-5, 5e-6 (before: errors 1.5e-10, 1.1e-8)
        r = d0.rollout(n_steps=n)
        exact = 1 - (1 + a * r.t) * np.exp(-a * r.t)
        exact_v = a * a * r.t * np.exp(-a * r.t)
        assert np.abs(r.y[:, 0] - exact).max() < 1e-11
        assert np.abs(r.yd[:, 0] - exact_v).max() < 1e-10


@pytest.mark.parametrize(("alpha_z", "beta_z"), [(25.0, 2.0), (25.0, 30.0), (10.0, 2.5)])
def test_under_and_over_damped_springs_match_the_matrix_exponential(alpha_z: float,
                                                                    beta_z: float) -> None:
    d0 = spring(alpha_z, beta_z, n_dofs=2)
    r = d0.rollout(n_steps=100001)
    a = _system(1.0, alpha_z, beta_z)
    idx = np.linspace(0, 100000, 11).astype(int)
    e0 = np.array([-1.0, 0.0])  # (e = y - g, z) at t = 0
    exact = np.stack([sla.expm(a * r.t[k]) @ e0 for k in idx])
    np.testing.assert_allclose(r.y[idx, 0] - 1.0, exact[:, 0], rtol=0, atol=1e-11)
    np.testing.assert_allclose(r.yd[idx, 1], exact[:, 1], rtol=0, atol=1e-10)


@pytest.mark.parametrize(("alpha_z", "beta_z"), [(25.0, 6.25), (25.0, 1.0), (25.0, 40.0)])
def test_propagation_equals_the_direct_state_recursion(alpha_z: float, beta_z: float) -> None:
    rng = np.random.default_rng(0)
    n, d, h, tau = 3000, 3, 1e-3, 2.0
    u, u_mid = rng.standard_normal((n, d)), rng.standard_normal((n - 1, d))
    s0 = rng.standard_normal((2, d))
    got = _integrate_linear(s0, u, u_mid, h, tau, alpha_z, beta_z)
    # reference: the same step map iterated directly
    e_full = expm2(_system(tau, alpha_z, beta_z) * h)
    e_half = expm2(_system(tau, alpha_z, beta_z) * (0.5 * h))
    s = s0.copy()
    ref = [s]
    for k in range(n - 1):
        drive = (h / 6.0) * (np.outer(e_full[:, 1], u[k]) + 4.0 * np.outer(e_half[:, 1],
                                                                             u_mid[k])) / tau
        drive[1] += (h / 6.0) * u[k + 1] / tau
        s = e_full @ s + drive
        ref.append(s)
    np.testing.assert_allclose(got, np.array(ref), rtol=0,
                               atol=1e-12 * np.abs(np.array(ref)).max())
