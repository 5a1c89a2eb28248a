"""The tracked reference: splines through the plan's waypoints, sampled at the sim step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import InvalidInputError
from promplan.geometry.validation import resample_reference, waypoint_times

coefficients = st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4)


def poly(c: list[float], t: np.ndarray, derivative: int = 0) -> np.ndarray:
    p = np.polynomial.Polynomial(c)
    return p.deriv(derivative)(t) if derivative else p(t)


@settings(max_examples=20, deadline=None)
@given(c=coefficients, duration=st.floats(0.2, 3.0), n=st.integers(4, 30))
def test_cubic_spline_reproduces_a_cubic_motion(c, duration, n) -> None:
    t = waypoint_times(n, duration)
    Q = poly(c, t)[:, None] * np.array([1.0, -0.5])
    ref = resample_reference(t, Q, 0.001)
    scale = np.array([1.0, -0.5])
    for k, q in enumerate((ref.q, ref.qd, ref.qdd)):
        exact = poly(c, ref.t, k)[:, None] * scale
        assert np.allclose(q, exact, atol=1e-8 * (1 + np.abs(exact).max()))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12))
def test_hermite_splines_honour_given_derivatives(seed, n) -> None:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.3, n))
    t = t - t[0]
    Q, Qd, Qdd = (rng.normal(size=(n, 3)) for _ in range(3))
    dt = 0.001
    on_grid = np.round(t / dt) * dt  # move waypoints onto the sample grid
    for with_acc in (False, True):
        ref = resample_reference(on_grid, Q, dt, Qd=Qd, Qdd=Qdd if with_acc else None)
        idx = np.round(on_grid / dt).astype(int)
        assert np.allclose(ref.q[idx], Q, atol=1e-9)
        assert np.allclose(ref.qd[idx], Qd, atol=1e-8)
        if with_acc:
            assert np.allclose(ref.qdd[idx], Qdd, atol=1e-6)


def test_samples_cover_the_duration_at_the_step() -> None:
    t = waypoint_times(5, 0.5)
    ref = resample_reference(t, np.zeros((5, 2)), 0.002)
    assert ref.t.shape == (251,) and ref.q.shape == (251, 2)
    assert ref.t[-1] == pytest.approx(0.5) and np.allclose(np.diff(ref.t), 0.002)
    assert not ref.q.flags.writeable


def test_waypoint_times_validation() -> None:
    assert np.allclose(waypoint_times(3, t=[1.0, 1.5, 3.0]), [0.0, 0.5, 2.0])
    with pytest.raises(InvalidInputError, match="exactly one"):
        waypoint_times(3)
    with pytest.raises(InvalidInputError, match=r"shape \(3,\)"):
        waypoint_times(3, t=[0.0, 1.0])
    with pytest.raises(InvalidInputError, match="finite"):
        waypoint_times(3, t=[0.0, np.nan, 1.0])
    with pytest.raises(InvalidInputError, match="duration"):
        waypoint_times(3, 0.0)
