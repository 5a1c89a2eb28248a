"""Pairs with a cylinder on the coal backend (the default), and the support-function
distances of ``promplan.geometry.collision.cylinder_depth``.

coal 3.0.3's GJK/EPA for a cylinder in penetration sometimes fails (the distance
``-DBL_MAX`` = -1.8e308, NaN witnesses) or overstates the depth; the coal backend now
redoes every penetrating pair with a cylinder from support functions. The references
here are independent of that computation: a brute-force minimisation of the overlap
``S_A(u) + S_B(-u)`` over directions (a Fibonacci sphere, then Nelder-Mead), coal's GJK
distance after translating the robot geometry out along the returned normal, the fcl
backend, and coal's own answer where it is right (apart, and pairs without a cylinder).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh

from promplan.errors import SolverError
from promplan.geometry.collision import (
    CollisionChecker,
    fcl_backend,  # noqa: F401  (registers 'fcl')
)
from promplan.geometry.collision.coal_backend import request_contacts
from promplan.geometry.collision.cylinder_depth import (
    cylinder_cylinder_distance,
    cylinder_polytope_distance,
    polytope_features,
)
from promplan.geometry.collision.shapes import coal_geometry
from promplan.geometry.robot import load_robot_from_file
from promplan.geometry.scene import Obstacle, Scene

from .cylinder_probe import (
    FAILED,
    HALF,
    RADIUS,
    check_jacobians,
    fibonacci,
    fresh_coal,
    minimise_overlap,
    placement,
    probe_xml,
)

LINK = trimesh.creation.box(extents=[0.3, 0.05, 0.05])  # the mesh link (its hull)
HULL = trimesh.creation.icosphere(subdivisions=1, radius=0.12)  # a convex mesh obstacle
TORUS = trimesh.creation.torus(0.4, 0.15)  # closed and non-convex (a BVH surface)
GEOMS = {"cylinder": f'type="cylinder" size="{RADIUS} {HALF}"',
         "capsule": f'type="capsule" size="{RADIUS} {HALF}"',
         "box": 'type="box" size="0.05 0.06 0.15"',
         "sphere": 'type="sphere" size="0.08"',
         "mesh": 'type="mesh" mesh="link"'}
OBSTACLES = {
    "box": Obstacle.box("box", [0.1, 0.07, 0.12]),
    "sphere": Obstacle.sphere("sphere", 0.1),
    "capsule": Obstacle.capsule("capsule", 0.06, 0.25),
    "cylinder": Obstacle.cylinder("cylinder", 0.07, 0.2),
    "convex": Obstacle.mesh("convex", HULL.vertices, HULL.faces, convex=True),
    "torus": Obstacle.mesh("torus", TORUS.vertices, TORUS.faces),
}
CASES = [("cylinder", ob) for ob in OBSTACLES] + [
    (link, "cylinder") for link in ("box", "capsule", "sphere", "mesh")]


@pytest.fixture(scope="module")
def probes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("probes")
    LINK.export(folder / "link.stl")
    asset = f'<mesh name="link" file="{folder / "link.stl"}"/>'
    out = {}
    for name, geom in GEOMS.items():
        path = folder / f"{name}.xml"
        path.write_text(probe_xml(geom, asset if name == "mesh" else ""))
        out[name] = load_robot_from_file(Path(path))
    return out


# -- independent references: support functions of the placed shapes -----------------------

def _support(kind: str, R: np.ndarray, t: np.ndarray) -> Any:
    """The support function ``S(U) (M,)`` of a shape placed at (R, t), for unit
    ``U (M, 3)`` (written out here, not taken from the module under test)."""
    def radial(U: np.ndarray) -> np.ndarray:
        return np.sqrt(np.clip(1.0 - (U @ R[:, 2]) ** 2, 0.0, 1.0))

    if kind == "cylinder-probe":
        return lambda U: U @ t + HALF * np.abs(U @ R[:, 2]) + RADIUS * radial(U)
    if kind == "capsule-probe":
        return lambda U: U @ t + HALF * np.abs(U @ R[:, 2]) + RADIUS
    if kind == "sphere-probe":
        return lambda U: U @ t + 0.08
    if kind == "box-probe":
        return lambda U: U @ t + np.abs(U @ R) @ np.array([0.05, 0.06, 0.15])
    if kind == "mesh-probe":  # the hull coal loaded (float32 STL vertices)
        V = MESH_POINTS @ R.T + t
        return lambda U: np.max(U @ V.T, axis=-1)
    ob = OBSTACLES[kind]
    if kind == "box":
        return lambda U: np.abs(U) @ np.asarray(ob.half_extents)
    if kind == "sphere":
        return lambda U: np.full(len(U), 0.1)
    if kind == "capsule":
        return lambda U: 0.125 * np.abs(U[:, 2]) + 0.06
    if kind == "cylinder":
        return lambda U: 0.1 * np.abs(U[:, 2]) + 0.07 * np.sqrt(np.clip(1 - U[:, 2] ** 2, 0, 1))
    if kind == "convex":
        return lambda U: np.max(U @ np.asarray(HULL.vertices).T, axis=-1)
    raise ValueError(kind)


DIRECTIONS = fibonacci(8000)


def _brute_force(link: str, obstacle: str, R: np.ndarray, t: np.ndarray) -> float:
    """Reference signed distance of the probe ``link`` at (R, t) and ``obstacle``."""
    return _minimise(_support(f"{link}-probe", R, t), _support(obstacle, R, t))


def _minimise(s_first: Any, s_second: Any) -> float:
    """``-min_u`` of ``S_first(u) + S_second(-u)`` over unit u."""
    return minimise_overlap(lambda U: s_first(U) + s_second(-U), DIRECTIONS)


def _candidates(n: int, seed: int, obstacle: str) -> np.ndarray:
    """Probe configurations around the obstacle (most of them penetrating)."""
    rng = np.random.default_rng(seed)
    Q = np.zeros((n, 6))
    reach = 0.6 if obstacle == "torus" else 0.25
    Q[:, :3] = rng.uniform(-reach, reach, size=(n, 3))
    Q[:, 3:] = rng.uniform(-3, 3, size=(n, 3))
    return Q


def _raw_coal(robot: Any, obstacle: str, Q: np.ndarray) -> np.ndarray:
    """coal's own signed distance (a fresh query) of the probe at each configuration."""
    geometry = robot.collision_model.geometryObjects[0].geometry
    other = coal_geometry(OBSTACLES[obstacle])
    return np.array([fresh_coal(geometry, *placement(robot, q), other).min_distance
                     for q in Q])


MESH_POINTS = np.zeros((0, 3))  # set by the probes fixture (the mesh link's coal hull)


@pytest.fixture(scope="module", autouse=True)
def _mesh_points(probes: dict[str, Any]) -> None:
    global MESH_POINTS
    MESH_POINTS = np.asarray(
        probes["mesh"].collision_model.geometryObjects[0].geometry.points(), dtype=float)


def _shifted_distance(robot: Any, obstacle: str, q: np.ndarray, distance: float,
                      normal: np.ndarray, eps: float) -> float:
    """coal's GJK distance after moving the probe by ``(-distance + eps) normal`` (the
    normal points from the obstacle to the probe: positive = the depth is a way out)."""
    R, t = placement(robot, q)
    geometry = robot.collision_model.geometryObjects[0].geometry
    return float(fresh_coal(geometry, R, t + (-distance + eps) * normal,
                             coal_geometry(OBSTACLES[obstacle])).min_distance)


@pytest.fixture(scope="module")
def case_reports(probes: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    """Per case: 300 seeded candidate poses, coal's raw distance on each, and the coal
    backend's report on the poses where raw coal fails, 15 other penetrating ones and
    5 apart."""
    out = {}
    for seed, (link, obstacle) in enumerate(CASES):
        if obstacle == "torus":
            continue
        robot = probes[link]
        candidates = _candidates(300, seed, obstacle)
        raw = _raw_coal(robot, obstacle, candidates)
        failing = np.flatnonzero(~(raw > FAILED))
        keep = np.concatenate([failing, np.flatnonzero((raw > FAILED) & (raw <= 0))[:15],
                               np.flatnonzero(raw > 0)[:5]])
        Q = candidates[keep]
        checker = CollisionChecker(robot, Scene((OBSTACLES[obstacle],)), backend="coal")
        out[link, obstacle] = {"robot": robot, "Q": Q, "raw": raw[keep],
                               "failing": len(failing), "checker": checker,
                               "report": checker.check(Q)}
    return out


def test_raw_coal_fails_on_cylinder_pairs(case_reports) -> None:
    """The poses kept are ones where coal's own query returns -1.8e308 (its EPA failure
    value): the tests below include them."""
    failing = {case: data["failing"] for case, data in case_reports.items()}
    assert sum(failing.values()) >= 10, failing
    assert sum(n > 0 for n in failing.values()) >= 4, failing


@pytest.mark.parametrize("case", [c for c in CASES if c[1] != "torus"],
                         ids=lambda c: f"{c[0]}-{c[1]}")
def test_cylinder_pair_depths_are_the_brute_force_ones(case_reports, case) -> None:
    """Every distance finite; penetrating ones equal the brute-force minimum (1e-8 m;
    the reference's sqrt(1 - (u.a)^2) loses about 1e-9 m near the axis); moving the
    probe out along the normal by the depth + 1e-6 m separates it, 1e-5 m short does
    not; apart the distance is coal's own (exact there)."""
    data = case_reports[case]
    link, obstacle = case
    robot, Q, raw, rep = data["robot"], data["Q"], data["raw"], data["report"]
    d = rep.distance[:, 0]
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(rep.normal[d < 0]))
    apart = raw > 0
    np.testing.assert_allclose(d[apart], raw[apart], rtol=0, atol=1e-9)  # (warm start)
    pen = np.flatnonzero(d < 0)
    assert len(pen) >= 12
    normal = rep.normal[pen, 0]
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(rep.point_other[pen, 0], rep.point_robot[pen, 0]
                               - d[pen, None] * normal, atol=1e-12)
    for i in pen:
        R, t = placement(robot, Q[i])
        assert d[i] == pytest.approx(_brute_force(link, obstacle, R, t), abs=1e-8), i
        n = rep.normal[i, 0]
        assert _shifted_distance(robot, obstacle, Q[i], d[i], n, 1e-6) > 0.0, i
        assert _shifted_distance(robot, obstacle, Q[i], d[i], n, -1e-5) < 0.0, i


def _on_cylinder(point: np.ndarray, R: np.ndarray, t: np.ndarray, radius: float,
                 half: float) -> bool:
    """Whether ``point`` is on the surface of the cylinder placed at (R, t) (1e-9 m)."""
    local = R.T @ (point - t)
    radial, along = float(np.hypot(*local[:2])), abs(float(local[2]))
    return bool(radial <= radius + 1e-9 and along <= half + 1e-9
                and max(radial - radius, along - half) > -1e-9)


@pytest.mark.parametrize("case", [("cylinder", "box"), ("cylinder", "cylinder"),
                                  ("box", "cylinder"), ("cylinder", "convex")],
                         ids=lambda c: f"{c[0]}-{c[1]}")
def test_witnesses_are_on_the_cylinders(case_reports, case) -> None:
    """The witness on each cylinder (the probe's, the obstacle's) is on its surface."""
    data = case_reports[case]
    rep = data["report"]
    for i in np.flatnonzero(rep.distance[:, 0] < 0):
        R, t = placement(data["robot"], data["Q"][i])
        if case[0] == "cylinder":
            assert _on_cylinder(rep.point_robot[i, 0], R, t, RADIUS, HALF), i
        if case[1] == "cylinder":
            assert _on_cylinder(rep.point_other[i, 0], np.eye(3), np.zeros(3), 0.07, 0.1), i


def test_flags_agree_with_the_distances(case_reports) -> None:
    """The yes/no paths give the flags of the signed distance (d <= 0)."""
    for case, data in case_reports.items():
        rep, checker = data["report"], data["checker"]
        assert np.array_equal(rep.pair_collision[:, 0], rep.distance[:, 0] <= 0.0), case
        assert np.array_equal(checker.waypoint_collisions(data["Q"]),
                              rep.distance[:, 0] <= 0.0), case


def test_coal_and_fcl_backends_agree_on_cylinder_pairs(case_reports) -> None:
    """The fcl backend (python-fcl's signed distance for cylinder primitives and mesh
    links, the same support-function depth against meshes) gives the same flags and
    depths as the coal backend."""
    worst = {}
    for case, data in case_reports.items():
        robot = data["robot"]
        fcl_rep = CollisionChecker(robot, Scene((OBSTACLES[case[1]],)),
                                   backend="fcl").check(data["Q"])
        rep = data["report"]
        assert np.array_equal(fcl_rep.pair_collision, rep.pair_collision), case
        worst[case] = float(np.max(np.abs(fcl_rep.distance - rep.distance)))
    assert max(worst.values()) < FCL_AGREEMENT, worst


FCL_AGREEMENT = 5e-5
"""Largest coal-fcl difference [m] on the cylinder pairs (measured 1.4e-5: python-fcl's
GJK/EPA; the coal backend's depths are the brute-force ones to 1e-8 m, above)."""


# -- a cylinder against a non-convex mesh (coal's triangle) -------------------------------

def test_torus_depths_are_those_of_coals_triangle(probes) -> None:
    """Against a torus: every distance finite (raw coal fails on some of these seeded
    poses: asserted), each penetrating one the brute-force depth of coal's triangle."""
    robot = probes["cylinder"]
    candidates = _candidates(1500, 1, "torus")
    geometry = robot.collision_model.geometryObjects[0].geometry
    bvh = coal_geometry(OBSTACLES["torus"])
    fresh = [fresh_coal(geometry, *placement(robot, q), bvh) for q in candidates]
    raw = np.array([r.min_distance for r in fresh])
    failing = np.flatnonzero(~(raw > FAILED))
    assert len(failing) >= 3, "coal no longer fails here: the test tests nothing"
    keep = np.concatenate([failing, np.flatnonzero((raw > FAILED) & (raw <= 0))[:25]])
    rep = CollisionChecker(robot, Scene((OBSTACLES["torus"],)), backend="coal").check(
        candidates[keep])
    d = rep.distance[:, 0]
    assert np.all(np.isfinite(d)) and np.all(d <= 0.0)
    for row, i in enumerate(keep):
        R, t = placement(robot, candidates[i])
        triangle = TORUS.vertices[TORUS.faces[fresh[i].b1]]
        reference = _minimise(_support("cylinder-probe", R, t),
                              lambda U, T=triangle: np.max(U @ T.T, axis=-1))
        assert d[row] == pytest.approx(min(reference, 0.0), abs=1e-8), i


# -- pairs without a cylinder: unchanged -----------------------------------------------------

@pytest.mark.parametrize("link", ["capsule", "box", "sphere"])
def test_pairs_without_a_cylinder_are_bitwise_coals(probes, link: str) -> None:
    """Capsule, box and sphere probes against box, sphere and capsule obstacles: the
    distances, witnesses and normals are bitwise those of Pinocchio's pair loop (coal's
    answer, as before)."""
    scene = Scene((OBSTACLES["box"], OBSTACLES["sphere"], OBSTACLES["capsule"]))
    backend = CollisionChecker(probes[link], scene, backend="coal").backend
    Q = _candidates(40, 7, "box")
    arrays = backend.distances(Q)
    robot, data = backend.robot, backend.robot.model.createData()
    gdata = pin.GeometryData(backend.geometry_model)
    request_contacts(gdata)
    assert np.any(arrays.distance < 0) and np.any(arrays.distance > 0)
    for i, q in enumerate(Q):
        pin.computeDistances(robot.model, data, backend.geometry_model, gdata, q)
        for k, res in enumerate(gdata.distanceResults):
            assert arrays.distance[i, k] == res.min_distance
            assert np.array_equal(arrays.point_robot[i, k], res.getNearestPoint1())
            assert np.array_equal(arrays.normal[i, k], -np.asarray(res.normal))


# -- Jacobians -------------------------------------------------------------------------------

@pytest.mark.parametrize("case", [("cylinder", "box"), ("cylinder", "cylinder"),
                                  ("box", "cylinder"), ("cylinder", "capsule")],
                         ids=lambda c: f"{c[0]}-{c[1]}")
def test_jacobians_match_central_differences(case_reports, case) -> None:
    """d distance / dq = normal^T J(p_robot) for penetrating cylinder pairs where the
    distance is locally smooth (two step sizes give the same slope)."""
    data = case_reports[case]
    pen = np.flatnonzero(data["report"].distance[:, 0] < 0)
    checked = check_jacobians(data["checker"], data["Q"], pen)
    assert checked >= 0.6 * len(pen)


# -- the failure check -----------------------------------------------------------------------

def test_a_remaining_coal_failure_is_a_solver_error_naming_the_pair(probes) -> None:
    """A distance that is coal's -DBL_MAX or NaN is never returned (the check every
    distance batch passes)."""
    backend = CollisionChecker(probes["capsule"], Scene((OBSTACLES["box"],)),
                               backend="coal").backend
    for bad in (-np.finfo(float).max, np.nan):
        with pytest.raises(SolverError, match="'probe' and 'obstacle/box'"):
            backend._check_finite(np.array([[0.1], [bad]]))
    backend._check_finite(np.array([[0.1], [-0.2]]))


# -- the distance functions ------------------------------------------------------------------

def _random_frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix(), rng.uniform(-0.15, 0.15, 3)


def _cylinder_support(c: np.ndarray, a: np.ndarray, r: float, half: float) -> Any:
    return lambda U: (U @ c + half * np.abs(U @ a)
                      + r * np.sqrt(np.clip(1 - (U @ a) ** 2, 0, 1)))


@pytest.mark.parametrize("seed", range(12))
def test_cylinder_polytope_distance_is_the_brute_force_minimum(seed: int) -> None:
    """Random hulls (8 to 30 points) inflated by 0 to 0.05 m, penetrating or apart: the
    brute-force signed distance; the witnesses ``p_other = p_cyl - d normal``."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(int(rng.integers(8, 31)), 3)) * rng.uniform(0.03, 0.15, 3)
    R, t = _random_frame(rng)
    points = points @ R.T + t
    inflation = float(rng.choice([0.0, rng.uniform(0.0, 0.05)]))
    V, E, N = polytope_features(points)
    c, a = rng.uniform(-0.1, 0.1, 3), rng.normal(size=3)
    a /= np.linalg.norm(a)
    d, p_cyl, p_other, normal = cylinder_polytope_distance(c, a, RADIUS, HALF, V, E, N,
                                                           inflation)
    reference = _minimise(_cylinder_support(c, a, RADIUS, HALF),
                          lambda U: np.max(U @ points.T, axis=-1) + inflation)
    assert d == pytest.approx(reference, abs=1e-8)
    np.testing.assert_allclose(p_other, p_cyl - d * normal, atol=1e-14)
    assert np.linalg.norm(normal) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(12))
def test_cylinder_cylinder_distance_is_the_brute_force_minimum(seed: int) -> None:
    """Random cylinder pairs, penetrating or apart (every third one parallel or
    perpendicular): the brute-force signed distance, witnesses on both surfaces."""
    rng = np.random.default_rng(100 + seed)
    a1, a2 = (x / np.linalg.norm(x) for x in rng.normal(size=(2, 3)))
    if seed % 3 == 1:
        a2 = a1.copy()
    elif seed % 3 == 2:
        a2 = np.cross(a1, rng.normal(size=3))
        a2 /= np.linalg.norm(a2)
    c1, c2 = rng.uniform(-0.12, 0.12, size=(2, 3))
    r1, r2, h1, h2 = rng.uniform(0.02, 0.12, 4)
    d, p1, p2, normal = cylinder_cylinder_distance(c1, a1, r1, h1, c2, a2, r2, h2)
    reference = _minimise(_cylinder_support(c1, a1, r1, h1),
                          _cylinder_support(c2, a2, r2, h2))
    assert d == pytest.approx(reference, abs=1e-8)
    np.testing.assert_allclose(p2, p1 - d * normal, atol=1e-14)
    frame = [np.linalg.qr(np.column_stack([x, rng.normal(size=(3, 2))]))[0] for x in (a1, a2)]
    for p, F, c, r, h in ((p1, frame[0], c1, r1, h1), (p2, frame[1], c2, r2, h2)):
        R = np.roll(F, -1, axis=1) * np.sign(F[:, 0] @ (a1 if F is frame[0] else a2))
        assert _on_cylinder(p, R, c, r, h) or abs(d) < 1e-12


# -- arm7 with cylinder links ------------------------------------------------------------------

def _placed_support(geometry: Any, R: np.ndarray, t: np.ndarray) -> Any:
    """The support function of a coal cylinder or box placed at (R, t)."""
    if isinstance(geometry, coal.Cylinder):
        return _cylinder_support(t, R[:, 2], float(geometry.radius),
                                 float(geometry.halfLength))
    half = np.asarray(geometry.halfSide, dtype=float)
    return lambda U: U @ t + np.abs(U @ R) @ half


def test_arm7_with_cylinder_links_among_boxes_and_a_post(tmp_path: Path) -> None:
    """arm7 with cylinder links among two boxes and a cylinder post, 100 random
    waypoints: Pinocchio's pair loop (coal, as the backend was) returns -1.8e308 on
    some entries (asserted); the backend's distances are all finite, the flags are
    those of the distances, and the penetrating entries (every one where coal failed,
    and 25 more) are the brute-force depths."""
    import promplan.geometry.models as models
    from promplan.geometry.scene import pose_from_position_quaternion

    source = Path(models.__file__).with_name("arm7.xml").read_text()
    path = tmp_path / "arm7_cylinders.xml"
    path.write_text(source.replace('type="capsule"', 'type="cylinder"'))
    robot = load_robot_from_file(path)
    scene = Scene((
        Obstacle.box("table", [0.6, 0.6, 0.05],
                     pose_from_position_quaternion([0.5, 0, 0.3], [1, 0, 0, 0])),
        Obstacle.box("shelf", [0.1, 0.3, 0.3],
                     pose_from_position_quaternion([0.45, 0.2, 0.7], [0.9, 0.1, 0.2, 0.3])),
        Obstacle.cylinder("post", 0.05, 1.0,
                          pose_from_position_quaternion([0.3, -0.3, 0.5], [1, 0, 0, 0]))))
    Q = robot.random_configurations(100, np.random.default_rng(0))
    checker = CollisionChecker(robot, scene, backend="coal")
    backend = checker.backend
    gm, data = backend.geometry_model, robot.model.createData()
    gdata = pin.GeometryData(gm)
    request_contacts(gdata)
    raw = np.empty((len(Q), len(backend.pairs)))
    for i, q in enumerate(Q):
        pin.computeDistances(robot.model, data, gm, gdata, q)
        raw[i] = [r.min_distance for r in gdata.distanceResults]
    failing = np.argwhere(~(raw > FAILED))
    assert len(failing) >= 1, "coal no longer fails here: the test tests nothing"
    rep = checker.check(Q)
    assert np.all(np.isfinite(rep.distance))
    assert np.array_equal(rep.pair_collision, rep.distance <= 0.0)
    objects = list(gm.geometryObjects)
    cylinder_pair = np.array([isinstance(objects[int(i)].geometry, coal.Cylinder)
                              or isinstance(objects[int(j)].geometry, coal.Cylinder)
                              for i, j in zip(backend.pairs.first, backend.pairs.second,
                                              strict=True)])
    pen = np.argwhere((rep.distance < 0) & cylinder_pair[None])
    chosen = np.concatenate([failing, pen[np.random.default_rng(3).permutation(len(pen))[:25]]])
    for i, k in chosen:
        pin.updateGeometryPlacements(robot.model, data, gm, gdata, Q[i])
        a, b = int(backend.pairs.first[k]), int(backend.pairs.second[k])
        supports = [_placed_support(objects[g].geometry, np.array(gdata.oMg[g].rotation),
                                    np.array(gdata.oMg[g].translation)) for g in (a, b)]
        assert rep.distance[i, k] == pytest.approx(_minimise(*supports), abs=1e-8), (i, k)
