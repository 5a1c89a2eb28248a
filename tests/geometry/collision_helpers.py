"""Shared helpers of the collision tests: analytic distances and robot capsule segments."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
from scipy.optimize import minimize_scalar


def capsule_segments(robot: Any, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """World axis segment (a, b) and radius of every robot capsule at configuration q."""
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata)
    out = {}
    for i, obj in enumerate(robot.collision_model.geometryObjects):
        M = gdata.oMg[i]
        h = float(obj.geometry.halfLength)
        axis = M.rotation[:, 2]
        out[obj.name] = (M.translation - h * axis, M.translation + h * axis,
                         float(obj.geometry.radius))
    return out


def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Distance from p to segment ab and the closest point."""
    ab = b - a
    t = float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    c = a + t * ab
    return float(np.linalg.norm(p - c)), c


def segment_segment(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Distance between segments (Ericson, Real-Time Collision Detection 5.1.9)."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    denom = a * e - b * b
    s = float(np.clip((b * f - c * e) / denom, 0, 1)) if denom > 1e-14 else 0.0
    t = (b * s + f) / e
    if t < 0:
        t, s = 0.0, float(np.clip(-c / a, 0, 1))
    elif t > 1:
        t, s = 1.0, float(np.clip((b - c) / a, 0, 1))
    return float(np.linalg.norm((a0 + s * d1) - (b0 + t * d2)))


def point_box(p_local: np.ndarray, half: np.ndarray) -> float:
    """Distance from a point (box frame) to an axis-aligned box (0 inside)."""
    return float(np.linalg.norm(np.maximum(np.abs(p_local) - half, 0.0)))


def segment_box(a: np.ndarray, b: np.ndarray, pose: np.ndarray, half: np.ndarray) -> float:
    """Distance from a world segment to a posed box (convex in the segment parameter)."""
    R, t = pose[:3, :3], pose[:3, 3]
    al, bl = R.T @ (a - t), R.T @ (b - t)
    res = minimize_scalar(lambda s: point_box(al + s * (bl - al), half), bounds=(0, 1),
                          method="bounded", options={"xatol": 1e-12})
    return float(min(res.fun, point_box(al, half), point_box(bl, half)))
