"""check_limits: the limits of a ProMP's mean between sampled phases (QA finding 2:
plan enforced them on 5 phases and returned 2.28 v_max between them)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.constrained import JointLimits
from promplan.solvers.constrained.limits import LIMIT_TOLERANCE, check_limits
from promplan.solvers.constrained.scenarios import point_demos
from promplan.solvers.promp import ProMP, fit_promp

DENSE = np.linspace(0, 1, 40_001)


@pytest.fixture(scope="module")
def promp() -> ProMP:
    return fit_promp(point_demos(n_demos=10, n_steps=50), 8, duration=0.7).promp


def _dense_excess(promp: ProMP, limits: JointLimits, kappa: float = 0.0) -> float:
    """Brute force: the largest relative excess on a very fine grid."""
    worst = -np.inf
    lo, hi = limits.position_bounds(promp.n_dofs)
    for r, low, high in ((0, lo, hi), (1, -limits.velocity_max, limits.velocity_max)):
        y = promp.mean_trajectory(DENSE, r)
        s = kappa * promp.std_trajectory(DENSE, r, include_noise=False)
        with np.errstate(invalid="ignore"):
            up = (y + s - high) / np.maximum(1, np.abs(high))
            down = (low - y + s) / np.maximum(1, np.abs(low))
        for excess in (up, down):
            finite = np.isfinite(excess)
            if finite.any():
                worst = max(worst, float(excess[finite].max()))
    return worst


@settings(max_examples=10, deadline=None)
@given(frac=st.floats(0.3, 0.95), n=st.integers(3, 12), kappa=st.sampled_from([0.0, 1.3]))
def test_the_peak_between_coarse_samples_is_found(promp: ProMP, frac: float, n: int,
                                                  kappa: float) -> None:
    peak_v = np.abs(promp.mean_trajectory(DENSE, 1)).max(0)
    peak_q = np.abs(promp.mean_trajectory(DENSE)).max(0)
    limits = JointLimits(-frac * peak_q, frac * peak_q, frac * peak_v).validated(2)
    check = check_limits(promp, limits, np.linspace(0, 1, 40 * n), kappa=kappa)
    truth = _dense_excess(promp, limits, kappa)
    assert truth > 0
    np.testing.assert_allclose(check.excess, truth, rtol=1e-6, atol=1e-9)
    assert not check.ok and check.phases.size >= 1


def test_within_the_limits_is_ok_and_the_margin_is_reported(promp: ProMP) -> None:
    peak_v = np.abs(promp.mean_trajectory(DENSE, 1)).max(0)
    limits = JointLimits(velocity_max=2 * peak_v).validated(2)
    check = check_limits(promp, limits, np.linspace(0, 1, 500))
    assert check.ok and check.phases.size == 0
    # (maxima far inside, here half the bound, are sampled, not refined)
    np.testing.assert_allclose(check.excess, _dense_excess(promp, limits), atol=1e-4)
    assert check.excess < -LIMIT_TOLERANCE


def test_five_samples_alone_miss_the_peak_that_the_check_finds(promp: ProMP) -> None:
    # what plan did with n_steps=5: the samples hold, the movement between them not
    peak_v = np.abs(promp.mean_trajectory(DENSE, 1)).max(0)
    coarse = np.linspace(0, 1, 5)
    at_samples = np.abs(promp.mean_trajectory(coarse, 1)).max(0)
    limits = JointLimits(velocity_max=np.maximum(at_samples, 0.7 * peak_v)).validated(2)
    check = check_limits(promp, limits, np.union1d(coarse, np.linspace(0, 1, 2000)))
    assert not check.ok and "velocity_limit" in check.worst
    np.testing.assert_allclose(check.excess, _dense_excess(promp, limits), rtol=1e-6)
