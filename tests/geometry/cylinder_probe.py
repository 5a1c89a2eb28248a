"""Shared by the cylinder-depth tests of both collision backends: a 6-DoF probe robot
carrying one geometry, fresh coal queries, and an independent reference depth (the
least support-function overlap over unit directions, by brute force)."""

from __future__ import annotations

from typing import Any

import coal
import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from promplan.geometry.collision.coal_backend import distance_request

__all__ = ["FAILED", "HALF", "RADIUS", "check_jacobians", "fibonacci", "fresh_coal",
           "minimise_overlap", "placement", "probe_xml"]

RADIUS, HALF = 0.05, 0.15  # the probe cylinder [m] (MuJoCo size: radius, half length)
FAILED = -1e300  # below: coal's failure sentinel (-DBL_MAX)


def probe_xml(geom: str, asset: str = "") -> str:
    """A 6-DoF probe: x, y, z slides, then hinges about z, y, x, carrying one geom
    (``asset``: the MJCF's asset elements)."""
    joints = [("slide", "1 0 0"), ("slide", "0 1 0"), ("slide", "0 0 1"),
              ("hinge", "0 0 1"), ("hinge", "0 1 0"), ("hinge", "1 0 0")]
    body = f'<geom name="probe" {geom}/>'
    for k, (kind, axis) in reversed(list(enumerate(joints))):
        body = (f'<body name="b{k}"><joint name="j{k}" type="{kind}" axis="{axis}" '
                'range="-4 4"/><inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
                f"{body}</body>")
    return f'<mujoco model="probe"><asset>{asset}</asset><worldbody>{body}</worldbody></mujoco>'


def placement(robot: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotation and translation of the probe's geometry at q."""
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata)
    M = gdata.oMg[0]
    return np.array(M.rotation), np.array(M.translation)


def fresh_coal(geometry: Any, R: np.ndarray, t: np.ndarray, other: Any) -> Any:
    """A fresh coal distance query of ``geometry`` at (R, t) against ``other`` at the
    origin (the query the backends made before the fix)."""
    res = coal.DistanceResult()
    coal.distance(geometry, coal.Transform3s(R, t), other, coal.Transform3s(),
                  distance_request(), res)
    return res


def fibonacci(n: int) -> np.ndarray:
    """``n`` unit directions (n, 3) spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)


def minimise_overlap(overlap: Any, directions: np.ndarray) -> float:
    """``-min_u overlap(u)`` over unit u (``overlap``: (M, 3) -> (M,)): the best of
    ``directions``, then Nelder-Mead from its four best."""
    values = overlap(directions)
    best = float(values.min())
    for k in np.argsort(values)[:4]:
        u0 = directions[k]
        t1 = np.cross(u0, [1.0, 0, 0] if abs(u0[0]) < 0.9 else [0, 1.0, 0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(u0, t1)

        def along(x: np.ndarray, u0: np.ndarray = u0, t1: np.ndarray = t1,
                  t2: np.ndarray = t2) -> float:
            u = u0 + x[0] * t1 + x[1] * t2
            return float(overlap((u / np.linalg.norm(u))[None])[0])

        res = minimize(along, np.zeros(2), method="Nelder-Mead",
                       options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 3000})
        best = min(best, float(res.fun))
    return -best


def check_jacobians(checker: Any, Q: np.ndarray, rows: np.ndarray) -> int:
    """Check ``d distance / dq = normal^T J(p_robot)`` of the probe's pair 0 at the
    configurations ``Q[rows]`` against central differences along a random direction,
    where the distance is locally smooth (steps of 1e-6 and 2e-6 give the same slope);
    returns how many were smooth (and checked)."""
    jac = checker.distance_jacobians(Q[rows], select="all").jacobian[:, 0]
    rng = np.random.default_rng(4)
    checked = 0
    for row, i in enumerate(rows):
        v = rng.normal(size=Q.shape[1])
        v /= np.linalg.norm(v)
        slopes = []
        for h in (1e-6, 2e-6):
            ends = checker.check(np.array([Q[i] + h * v, Q[i] - h * v]), witnesses=False)
            slopes.append((ends.distance[0, 0] - ends.distance[1, 0]) / (2 * h))
        if abs(slopes[0] - slopes[1]) < 1e-6:
            checked += 1
            assert jac[row] @ v == pytest.approx(slopes[0], abs=1e-5), i
    return checked
