"""``distance_jacobians(Q, select=mask)``: Jacobians of the masked (waypoint, pair) entries
only, bitwise those of ``select="all"``, exactly 0 elsewhere; distances of every pair."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.deadline import Deadline
from promplan.errors import InvalidInputError
from promplan.geometry.collision import (
    CollisionChecker,
    DistanceJacobians,
    distance_jacobians,
)
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

SCENE = Scene((
    Obstacle.sphere("s", 0.08, pose_from_position_quaternion([0.35, 0.1, 0.7])),
    Obstacle.box("b", [0.1, 0.15, 0.05], pose_from_position_quaternion(
        [0.3, -0.2, 0.8], [0.8, 0.1, -0.3, 0.2])),
    Obstacle.capsule("c", 0.03, 0.4, pose_from_position_quaternion(
        [-0.3, 0.3, 0.5], [0.9, 0.3, 0.2, 0.1])),
    Obstacle.sphere("inside", 0.1, pose_from_position_quaternion([0.05, 0.0, 0.45])),
))
N = 12
_CHECKERS: dict[tuple[str, str], tuple[CollisionChecker, np.ndarray]] = {}


def _checker(robot: str, backend: str) -> tuple[CollisionChecker, np.ndarray]:
    """A checker with obstacle and self pairs and N seeded configurations."""
    key = (robot, backend)
    if key not in _CHECKERS:
        model = load_robot(robot)
        checker = CollisionChecker(model, SCENE, backend=backend, self_collision=True)
        _CHECKERS[key] = checker, model.random_configurations(N, np.random.default_rng(7))
    return _CHECKERS[key]


def _jacobians(checker: CollisionChecker, Q: np.ndarray, select: object,
               **kwargs: object) -> DistanceJacobians:
    """``distance_jacobians`` after the same preceding query (coal's GJK warm-starts from
    the pair's previous query: its witness points and normals, hence the Jacobians,
    depend on it at round-off, masked or not; RobotClearance also queries Q first)."""
    checker.check(Q, witnesses=False)
    return checker.distance_jacobians(Q, select=select, **kwargs)  # type: ignore[arg-type]


def _assert_masked_equals_all(checker: CollisionChecker, Q: np.ndarray,
                              mask: np.ndarray) -> None:
    full = _jacobians(checker, Q, "all")
    got = _jacobians(checker, Q, mask)
    P = len(checker.pairs)
    assert got.distance.shape == (len(Q), P) and got.jacobian.shape == (len(Q), P, Q.shape[1])
    assert np.array_equal(got.distance, full.distance)
    assert np.array_equal(got.jacobian[mask], full.jacobian[mask])  # bitwise
    assert not got.jacobian[~mask].any()  # exactly 0 where not selected
    assert np.array_equal(got.pair_index, full.pair_index)
    assert got.pairs is checker.pairs


@pytest.mark.parametrize("backend", ["coal", "fcl"])
@pytest.mark.parametrize("robot", ["arm7", "bimanual14"])
def test_masked_entries_equal_the_unmasked_computation(robot: str, backend: str) -> None:
    checker, Q = _checker(robot, backend)
    pairs = checker.pairs
    assert pairs.n_obstacle_pairs > 0 and bool(pairs.is_self.any())  # both kinds present
    P = len(pairs)
    rng = np.random.default_rng(11)
    full = _jacobians(checker, Q, "all")
    if robot == "arm7":
        assert (full.distance < 0).any()  # penetrating entries are compared too
    masks = [rng.random((N, P)) < p for p in (0.05, 0.3, 0.7)]
    masks.append(np.zeros((N, P), bool))
    masks.append(np.ones((N, P), bool))
    masks.append(np.broadcast_to(pairs.is_self, (N, P)).copy())  # self pairs only
    masks.append(np.broadcast_to(~pairs.is_self, (N, P)).copy())  # obstacle pairs only
    single = np.zeros((N, P), bool)
    single[N - 1, int(np.flatnonzero(pairs.is_self)[-1])] = True
    masks.append(single)
    for mask in masks:
        _assert_masked_equals_all(checker, Q, mask)
    ones = _jacobians(checker, Q, np.ones((N, P), bool))
    assert np.array_equal(ones.jacobian, full.jacobian)
    assert np.abs(full.jacobian[masks[0]]).max() > 0.0  # the compared entries are not 0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), density=st.floats(0.0, 1.0),
       robot=st.sampled_from(["arm7", "bimanual14"]))
def test_random_masks_property(seed: int, density: float, robot: str) -> None:
    checker, Q = _checker(robot, "coal")
    rng = np.random.default_rng(seed)
    rows = rng.permutation(N)[: int(rng.integers(1, N + 1))]  # a subset, any order
    mask = rng.random((rows.size, len(checker.pairs))) < density
    _assert_masked_equals_all(checker, Q[rows], mask)


def test_named_selections_are_the_all_entries() -> None:
    """'closest' and 'per_geometry' are entries of 'all', bitwise (same per-entry code)."""
    checker, Q = _checker("bimanual14", "coal")
    full = _jacobians(checker, Q, "all")
    for select in ("closest", "per_geometry"):
        part = _jacobians(checker, Q, select)
        idx = part.pair_index[..., None]
        assert np.array_equal(part.distance, np.take_along_axis(full.distance,
                                                                part.pair_index, axis=1))
        assert np.array_equal(part.jacobian, np.take_along_axis(full.jacobian, idx, axis=1))


def test_mask_follows_the_chunks_of_a_deadline() -> None:
    """With a deadline the waypoints go in chunks of 256: each chunk gets its rows."""
    arm = load_robot("arm7")
    checker = CollisionChecker(arm, SCENE, self_collision=True)
    q0, q1 = arm.random_configurations(2, np.random.default_rng(3))
    Q = q0 + np.linspace(0, 1, 300)[:, None] * (q1 - q0)
    mask = np.random.default_rng(4).random((300, len(checker.pairs))) < 0.2
    plain = _jacobians(checker, Q, mask)
    timed = _jacobians(checker, Q, mask, deadline=Deadline.after(600.0))
    assert np.array_equal(plain.distance, timed.distance)
    assert not timed.jacobian[~mask].any()
    full = _jacobians(checker, Q, "all", deadline=Deadline.after(600.0))
    assert np.array_equal(timed.jacobian[mask], full.jacobian[mask])
    assert np.abs(timed.jacobian[256:][mask[256:]]).max() > 0  # the second chunk's rows


def test_single_configuration_and_the_module_function() -> None:
    arm = load_robot("arm7")
    q = arm.random_configurations(1, np.random.default_rng(5))[0]
    checker = CollisionChecker(arm, SCENE)
    P = len(checker.pairs)
    mask = np.arange(P) % 3 == 0
    one = _jacobians(checker, q, mask)  # (n,) Q with a (P,) mask
    full = _jacobians(checker, q, "all")
    assert one.jacobian.shape == (1, P, 7)
    assert np.array_equal(one.jacobian[0, mask], full.jacobian[0, mask])
    assert not one.jacobian[0, ~mask].any()
    # its own (cached) checker: another GJK/EPA warm start, equal up to round-off
    fn = distance_jacobians(arm, SCENE, q[None], select=mask[None])
    assert np.allclose(fn.distance, full.distance, rtol=0, atol=1e-12)
    assert np.allclose(fn.jacobian[0, mask], full.jacobian[0, mask], rtol=0, atol=1e-12)
    assert not fn.jacobian[0, ~mask].any()


@pytest.mark.parametrize(("select", "got"), [
    (np.ones((2, 3), bool), "shape (2, 3)"),
    (np.ones((3, 4), dtype=int), "dtype int"),
    (3, "int"),
    ("nearest", "'nearest'"),
])
def test_bad_selections_are_refused(select: object, got: str) -> None:
    arm = load_robot("arm7")
    checker = CollisionChecker(arm, SCENE)
    Q = arm.random_configurations(3, np.random.default_rng(6))
    with pytest.raises(InvalidInputError, match="select") as info:
        checker.distance_jacobians(Q, select=select)
    message = str(info.value)
    assert "'closest'" in message and "'all'" in message and got in message
    if not isinstance(select, str):
        assert f"(3, {len(checker.pairs)})" in message


def test_mask_as_nested_lists() -> None:
    arm = load_robot("arm7")
    checker = CollisionChecker(arm, SCENE)
    Q = arm.random_configurations(2, np.random.default_rng(8))
    mask = [[k % 2 == 0 for k in range(len(checker.pairs))]] * 2
    got = _jacobians(checker, Q, mask)
    full = _jacobians(checker, Q, "all")
    m = np.array(mask)
    assert np.array_equal(got.jacobian[m], full.jacobian[m]) and not got.jacobian[~m].any()
