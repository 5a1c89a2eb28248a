"""d distance / dq against central finite differences where the closest points move smoothly."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.geometry.collision import CollisionChecker, distance_jacobians
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

EPS = 1e-6


def _fd(checker: CollisionChecker, q: np.ndarray, eps: float) -> np.ndarray:
    """(P, n) central differences of all pair distances at q."""
    n = q.size
    Qp = q + eps * np.eye(n)
    Qm = q - eps * np.eye(n)
    dp = checker.check(Qp, witnesses=False).distance
    dm = checker.check(Qm, witnesses=False).distance
    out: np.ndarray = ((dp - dm) / (2 * eps)).T
    return out


@pytest.mark.parametrize("backend", ["coal", "fcl"])
def test_sphere_and_capsule_jacobians_match_finite_differences(backend: str) -> None:
    arm = load_robot("arm7")
    scene = Scene((
        Obstacle.sphere("s", 0.08, pose_from_position_quaternion([0.35, 0.1, 0.7])),
        Obstacle.capsule("c", 0.03, 0.4, pose_from_position_quaternion([-0.3, 0.3, 0.5],
                                                                       [0.9, 0.3, 0.2, 0.1])),
        Obstacle.sphere("inside", 0.1, pose_from_position_quaternion([0.05, 0.0, 0.45])),
    ))
    checker = CollisionChecker(arm, scene, backend="coal")
    Q = arm.random_configurations(4, np.random.default_rng(0))
    jac = CollisionChecker(arm, scene, backend=backend).distance_jacobians(Q, select="all")
    assert jac.jacobian.shape == (4, len(checker.pairs), arm.n_dofs)
    tol = 1e-6 if backend == "coal" else 5e-2  # fcl witness points carry GJK error
    for i, q in enumerate(Q):
        fd = _fd(checker, q, EPS)
        assert np.abs(jac.jacobian[i] - fd).max() < tol
    assert (jac.distance < 0).any()  # penetration gradients are checked too


def test_box_jacobian_where_smooth() -> None:
    arm = load_robot("arm7")
    box = Obstacle.box("b", [0.1, 0.15, 0.05], pose_from_position_quaternion(
        [0.3, -0.2, 0.8], [0.8, 0.1, -0.3, 0.2]))
    checker = CollisionChecker(arm, Scene((box,)))
    Q = arm.random_configurations(6, np.random.default_rng(1))
    jac = checker.distance_jacobians(Q, select="all").jacobian
    checked = 0
    for i, q in enumerate(Q):
        fd1, fd2 = _fd(checker, q, 1e-5), _fd(checker, q, 1e-6)
        smooth = np.abs(fd1 - fd2).max(axis=1) < 1e-7  # same slope at both scales
        checked += int(smooth.sum())
        assert np.abs(jac[i][smooth] - fd2[smooth]).max(initial=0.0) < 1e-5
    assert checked >= 10


def test_self_pair_jacobian() -> None:
    bim = load_robot("bimanual14")
    checker = CollisionChecker(bim, Scene(), self_collision=True)
    Q = bim.random_configurations(2, np.random.default_rng(2))
    jac = checker.distance_jacobians(Q, select="all")
    for i, q in enumerate(Q):
        fd = _fd(checker, q, EPS)
        assert np.abs(jac.jacobian[i] - fd).max() < 1e-5


def test_selections() -> None:
    arm = load_robot("arm7")
    scene = Scene((Obstacle.sphere("a", 0.05, pose_from_position_quaternion([0.4, 0, 0.6])),
                   Obstacle.sphere("b", 0.05, pose_from_position_quaternion([-0.4, 0, 0.6]))))
    Q = arm.random_configurations(5, np.random.default_rng(3))
    full = distance_jacobians(arm, scene, Q, select="all")
    closest = distance_jacobians(arm, scene, Q)
    assert closest.distance.shape == (5, 1) and closest.jacobian.shape == (5, 1, 7)
    assert np.array_equal(closest.pair_index[:, 0], np.argmin(full.distance, axis=1))
    assert np.allclose(closest.distance[:, 0], full.distance.min(axis=1))
    per = distance_jacobians(arm, scene, Q, select="per_geometry")
    assert per.distance.shape == (5, 7)  # seven moving links
    for c in range(7):
        assert {full.pairs.names[k][0] for k in per.pair_index[:, c]} == {f"link{c + 1}"}
    assert np.allclose(per.jacobian, np.take_along_axis(full.jacobian,
                                                        per.pair_index[..., None], axis=1))
    with pytest.raises(InvalidInputError, match="'per_geometry'"):
        distance_jacobians(arm, scene, Q, select="nearest")
