"""The reference a controller tracks: a planned joint trajectory resampled at the sim step.

A plan comes as waypoints ``Q (N, n)`` [rad] at times ``t (N,)`` [s] (or spread evenly
over a ``duration``), optionally with velocities ``Qd`` and accelerations ``Qdd``. It is
interpolated by the lowest-order spline that honours what was given:

- positions only: a not-a-knot cubic spline (C2; exact for cubic motions);
- positions + velocities: a cubic Hermite spline (C1, matches ``Qd`` at the waypoints);
- positions + velocities + accelerations: a quintic Hermite spline (C2, matches all).

Velocities and accelerations of the reference are the spline's derivatives, so the
feed-forward ``qdd`` is consistent with ``q`` (no finite differences of noisy samples).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from scipy.interpolate import BPoly, CubicHermiteSpline, CubicSpline

from promplan.errors import InvalidInputError
from promplan.geometry.validation.arguments import check_real, check_real_array
from promplan.validation import FloatArray, freeze

__all__ = ["Reference", "resample_reference", "waypoint_times"]


class Reference(NamedTuple):
    """A joint reference sampled at the simulation step.

    Attributes
    ----------
    t : (K+1,) [s]
        Sample times ``k * sim_dt`` from 0; ``K = max(1, round(duration / sim_dt))``, so
        the last one is the duration rounded to the step.
    q, qd, qdd : (K+1, n) [rad, rad/s, rad/s^2]
        Positions, velocities and accelerations of the interpolating spline.
    """

    t: FloatArray
    q: FloatArray
    qd: FloatArray
    qdd: FloatArray


def waypoint_times(n_waypoints: int, duration: Any = None, t: Any = None) -> FloatArray:
    """Times (N,) [s] of the waypoints, starting at 0.

    Exactly one of ``duration`` (evenly spread: ``linspace(0, duration, N)``) and ``t``
    (strictly increasing, shifted to start at 0) must be given.

    Raises
    ------
    InvalidInputError
        Both or neither given, non-positive duration, ``t`` of the wrong length, not
        strictly increasing or not finite.
    """
    if (duration is None) == (t is None):
        raise InvalidInputError("duration / t", "exactly one of duration [s] or t (N,) [s]",
                                f"duration={duration!r}, t={'None' if t is None else '...'}")
    if duration is not None:
        T = check_real("duration", duration, 0.0, low_open=True)
        times: FloatArray = np.linspace(0.0, T, n_waypoints)
        return times
    times = check_real_array("t", t, (n_waypoints,))
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        k = int(np.argmax(steps <= 0.0))
        raise InvalidInputError("t", "strictly increasing times [s]",
                                f"t[{k + 1}] = {times[k + 1]!r} <= t[{k}] = {times[k]!r}")
    shifted: FloatArray = times - times[0]
    return shifted


def resample_reference(t: FloatArray, Q: FloatArray, sim_dt: float, *,
                       Qd: FloatArray | None = None,
                       Qdd: FloatArray | None = None) -> Reference:
    """Interpolate waypoints and sample the spline every ``sim_dt``.

    Parameters
    ----------
    t : (N,) [s]
        Waypoint times from 0, strictly increasing (see :func:`waypoint_times`).
    Q : (N, n) [rad]
        Waypoint positions, N >= 2.
    sim_dt : float
        Simulation step [s].
    Qd : (N, n) [rad/s], optional
        Waypoint velocities (cubic Hermite, or quintic with ``Qdd``).
    Qdd : (N, n) [rad/s^2], optional
        Waypoint accelerations; needs ``Qd``.

    Returns
    -------
    Reference
        ``K + 1`` samples, ``K = max(1, round(t[-1] / sim_dt))``; read-only arrays.
    """
    if Qdd is not None and Qd is None:
        raise InvalidInputError("Qdd", "accelerations together with velocities Qd",
                                "Qdd without Qd")
    sim_dt = check_real("sim_dt", sim_dt, 0.0, low_open=True)
    T = float(t[-1])
    K = max(1, round(T / sim_dt))
    # The step need not divide the duration: the last sample is within half a step of
    # it, and the splines extend smoothly over that half step.
    ts = np.arange(K + 1) * sim_dt
    if Qdd is not None and Qd is not None:
        spline = BPoly.from_derivatives(t, np.stack([Q, Qd, Qdd], axis=1))
        q, qd, qdd = spline(ts), spline.derivative(1)(ts), spline.derivative(2)(ts)
    elif Qd is not None:
        hermite = CubicHermiteSpline(t, Q, Qd, axis=0)
        q, qd, qdd = hermite(ts), hermite(ts, 1), hermite(ts, 2)
    else:
        cubic = CubicSpline(t, Q, axis=0, bc_type="not-a-knot")
        q, qd, qdd = cubic(ts), cubic(ts, 1), cubic(ts, 2)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (ts, q, qd, qdd)]
    freeze(*arrays)
    return Reference(*arrays)
