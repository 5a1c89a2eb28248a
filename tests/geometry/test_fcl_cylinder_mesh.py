"""A robot cylinder against a non-convex mesh on the fcl backend (QA: 1 of 48 penetrating
entries was -1.8e308, coal's GJK/EPA failure value).

coal 3.0.3's cylinder-vs-triangle EPA fails (``-DBL_MAX``) or overstates the depth on a
few percent of penetrating poses; the fcl backend takes coal's triangle and computes
the cylinder-triangle depth itself (``cylinder_triangle_distance``). The references
here are independent of that computation: a brute-force minimisation of the overlap
over directions (``-min_u h(u)``, a Fibonacci sphere then Nelder-Mead), coal's GJK
distance after translating the cylinder out along the returned normal, and the coal
backend wherever its own depth is right.
"""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from promplan.geometry.collision import CollisionChecker
from promplan.geometry.collision.coal_backend import distance_request
from promplan.geometry.collision.fcl_backend import cylinder_triangle_distance
from promplan.geometry.collision.shapes import coal_geometry
from promplan.geometry.robot import load_robot_from_file
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion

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

GEOMS = {"cylinder": f'type="cylinder" size="{RADIUS} {HALF}"',
         "capsule": f'type="capsule" size="{RADIUS} {HALF}"',
         "box": 'type="box" size="0.05 0.06 0.15"'}


@pytest.fixture(scope="module")
def probes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    folder = tmp_path_factory.mktemp("probes")
    out = {}
    for name, geom in GEOMS.items():
        path = folder / f"{name}.xml"
        path.write_text(probe_xml(geom))
        out[name] = load_robot_from_file(Path(path))
    return out


TORUS = trimesh.creation.torus(0.4, 0.15)  # closed and non-convex (a BVH surface)


def _torus_scene() -> Scene:
    return Scene((Obstacle.mesh("torus", TORUS.vertices, TORUS.faces),))


def _poses(n: int, seed: int) -> np.ndarray:
    """Probe configurations over the torus' bounding box (most cross its surface)."""
    rng = np.random.default_rng(seed)
    Q = np.zeros((n, 6))
    Q[:, :3] = rng.uniform(TORUS.bounds[0] - 0.1, TORUS.bounds[1] + 0.1, size=(n, 3))
    Q[:, 3:] = rng.uniform(-3, 3, size=(n, 3))
    return Q


def _triangle_bvh(triangle: np.ndarray) -> coal.BVHModelOBBRSS:
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(1, 3)
    bvh.addVertices(np.ascontiguousarray(triangle, dtype=float))
    bvh.addTriangles(np.array([[0, 1, 2]], dtype=np.int32))
    bvh.endModel()
    return bvh


DIRECTIONS = fibonacci(20000)


def _brute_force(centre: np.ndarray, axis: np.ndarray, triangle: np.ndarray,
                 radius: float = RADIUS, half: float = HALF) -> float:
    """Reference signed distance of a cylinder and a triangle: ``-min_u`` of the overlap
    along u (the cylinder's support value minus the triangle's lowest vertex)."""
    def overlap(U: np.ndarray) -> np.ndarray:
        ua = U @ axis
        return (U @ centre + half * np.abs(ua) + radius * np.sqrt(np.clip(1 - ua ** 2, 0, 1))
                - np.min(U @ triangle.T, axis=-1))

    return minimise_overlap(overlap, DIRECTIONS)


def _separated_after_shift(centre: np.ndarray, R: np.ndarray, triangle: np.ndarray,
                           distance: float, normal: np.ndarray, eps: float) -> float:
    """coal's GJK distance between the cylinder moved by ``(-distance + eps) normal``
    and the triangle (positive: the returned depth is a real way out)."""
    cylinder = coal.Cylinder(RADIUS, 2 * HALF)
    return float(fresh_coal(cylinder, R, centre + (-distance + eps) * normal,
                             _triangle_bvh(triangle)).min_distance)


# -- the backend --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def torus_reports(probes: dict[str, object]) -> dict[str, object]:
    """fcl and coal reports of the cylinder probe over torus poses, with coal's triangle
    and the fresh coal query's own distance (the old fcl answer) per pose: every pose of
    1500 where that query fails, then the first others (150 in all)."""
    robot, scene, candidates = probes["cylinder"], _torus_scene(), _poses(1500, seed=1)
    bvh = coal_geometry(scene.obstacles[0])
    cylinder = robot.collision_model.geometryObjects[0].geometry
    fresh = np.empty(len(candidates))
    triangle = np.empty(len(candidates), dtype=int)
    placements = []
    for i, q in enumerate(candidates):
        R, t = placement(robot, q)
        res = fresh_coal(cylinder, R, t, bvh)
        fresh[i], triangle[i] = res.min_distance, res.b1
        placements.append((R, t))
    failing = np.flatnonzero(fresh < FAILED)
    keep = np.concatenate([failing, np.setdiff1d(np.arange(len(candidates)),
                                                 failing)[:150 - len(failing)]])
    Q = candidates[keep]
    checker = CollisionChecker(robot, scene, backend="fcl")
    return {"Q": Q, "fcl": checker.check(Q),
            "coal": CollisionChecker(robot, scene, backend="coal").check(Q),
            "fresh": fresh[keep], "triangle": triangle[keep],
            "placements": [placements[i] for i in keep], "checker": checker}


def _crossing(data: dict) -> np.ndarray:
    """Poses where the cylinder crosses the torus surface (coal's BVH query <= 0; the
    others are apart or wholly inside, the containment module's case)."""
    return np.flatnonzero(data["fresh"] <= 0.0)


def test_every_cylinder_distance_is_finite_with_a_unit_normal(torus_reports) -> None:
    """Before the fix the fcl backend returned coal's -1.8e308 on the poses where the
    fresh coal query fails (this scene has such poses: asserted)."""
    fcl_rep, fresh = torus_reports["fcl"], torus_reports["fresh"]
    failing = fresh < FAILED
    assert failing.sum() >= 10, "coal no longer fails here: the scene tests nothing"
    d = fcl_rep.distance[:, 0]
    assert np.all(np.isfinite(d)) and np.all(d > -2 * (RADIUS + HALF))
    pen = d < 0
    assert pen.sum() >= 60 and np.all(pen[failing])
    normal = fcl_rep.normal[pen, 0]
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(fcl_rep.point_other[pen, 0], fcl_rep.point_robot[pen, 0]
                               - d[pen, None] * normal, atol=1e-12)


def test_crossing_depths_are_exact_for_coals_triangle(torus_reports) -> None:
    """The depth is the brute-force minimum for coal's triangle (1e-8 m), the witness
    witnesses are on the cylinder's surface and on the triangle, and moving the
    cylinder out along the normal by the depth + 1e-6 m separates it from the triangle,
    1e-5 m short of it does not (coal's GJK distance; near contact with the cylinder's
    curved side it was off by up to 1e-7 m)."""
    fcl_rep = torus_reports["fcl"]
    crossing = _crossing(torus_reports)
    assert len(crossing) >= 60
    for i in crossing:
        R, t = torus_reports["placements"][i]
        triangle = TORUS.vertices[TORUS.faces[torus_reports["triangle"][i]]]
        d = float(fcl_rep.distance[i, 0])
        assert d == pytest.approx(_brute_force(t, R[:, 2], triangle), abs=1e-8), i
        local = R.T @ (fcl_rep.point_robot[i, 0] - t)  # the witness on the cylinder
        assert abs(local[2]) <= HALF + 1e-9 and np.hypot(*local[:2]) <= RADIUS + 1e-9
        assert max(abs(local[2]) - HALF, np.hypot(*local[:2]) - RADIUS) > -1e-9
        on_triangle = trimesh.triangles.closest_point(triangle[None],
                                                      fcl_rep.point_other[i, 0][None])[0]
        assert np.linalg.norm(on_triangle - fcl_rep.point_other[i, 0]) < 1e-8, i
        normal = fcl_rep.normal[i, 0]
        assert _separated_after_shift(t, R, triangle, d, normal, 1e-6) > 0.0, i
        assert _separated_after_shift(t, R, triangle, d, normal, -1e-5) < 0.0, i


def test_flags_and_depths_agree_with_the_coal_backend_where_coal_is_right(
        torus_reports) -> None:
    """Flags agree everywhere; the crossing depths agree with the coal backend to 1e-8 m
    wherever coal's own depth is right (most poses); elsewhere coal's is its failure
    value or deeper than a real way out (coal_backend, not changed here)."""
    fcl_rep, coal_rep = torus_reports["fcl"], torus_reports["coal"]
    assert np.array_equal(fcl_rep.pair_collision, coal_rep.pair_collision)
    assert np.array_equal(fcl_rep.in_collision, coal_rep.in_collision)
    assert np.array_equal(torus_reports["checker"].waypoint_collisions(torus_reports["Q"]),
                          fcl_rep.in_collision)
    crossing = _crossing(torus_reports)
    df, dc = fcl_rep.distance[crossing, 0], coal_rep.distance[crossing, 0]
    agree = np.abs(df - dc) <= 1e-8
    assert agree.mean() > 0.85
    assert np.all((dc[~agree] < FAILED) | (dc[~agree] < df[~agree] - 1e-6))


def test_jacobians_match_central_differences(torus_reports) -> None:
    """d distance / dq = normal^T J(p_robot) for crossing poses where the distance is
    locally smooth (two step sizes give the same slope)."""
    crossing = _crossing(torus_reports)[:30]
    checked = check_jacobians(torus_reports["checker"], torus_reports["Q"], crossing)
    assert checked >= 20


def test_arm7_with_cylinder_links_in_two_closed_meshes(tmp_path: Path) -> None:
    """QA's setting: arm7 with cylinder links among a box mesh and a torus. Every
    distance finite, flags and depths equal to the coal backend's (now fixed too: it
    takes the same exact depth), and the depths the brute-force ones for coal's
    triangle (before the fix: 2 of 369 penetrating entries were -1.8e308 on fcl, and
    coal's differed from the exact depth)."""
    import promplan.geometry.models as models

    source = Path(models.__file__).with_name("arm7.xml").read_text()
    path = tmp_path / "arm7_cylinders.xml"
    path.write_text(source.replace('type="capsule"', 'type="cylinder"'))
    robot = load_robot_from_file(path)
    box = trimesh.creation.box(extents=[0.6, 0.5, 0.4])
    torus = trimesh.creation.torus(0.3, 0.1)
    obstacles = (Obstacle.mesh("box", box.vertices, box.faces, pose_from_position_quaternion(
                     [0.5, 0.1, 0.5], [0.9, 0.1, 0.2, 0.3])),
                 Obstacle.mesh("torus", torus.vertices, torus.faces,
                               pose_from_position_quaternion([-0.3, 0.3, 0.6], [1, 0, 0, 0])))
    scene = Scene(obstacles)
    Q = robot.random_configurations(200, np.random.default_rng(1))
    fcl_rep = CollisionChecker(robot, scene, backend="fcl").check(Q)
    coal_rep = CollisionChecker(robot, scene, backend="coal").check(Q)
    assert np.all(np.isfinite(fcl_rep.distance)) and np.all(fcl_rep.distance > -1.0)
    assert np.array_equal(fcl_rep.pair_collision, coal_rep.pair_collision)
    pen = fcl_rep.distance < 0
    assert pen.sum() > 300 and np.all(np.isfinite(fcl_rep.normal[pen]))
    names = [obj.name for obj in robot.collision_model.geometryObjects]
    differ = np.argwhere(pen & (np.abs(fcl_rep.distance - coal_rep.distance) > 1e-8))
    assert len(differ) == 0
    cylinders = [isinstance(obj.geometry, coal.Cylinder)
                 for obj in robot.collision_model.geometryObjects]
    checked = 0
    for i, k in np.argwhere(pen):
        robot_name, other = fcl_rep.pair_names[k]
        if not cylinders[names.index(robot_name)] or checked >= 40:
            continue
        mesh = next(ob for ob in obstacles if other in (ob.name, f"obstacle/{ob.name}"))
        g = names.index(robot_name)
        data = robot.model.createData()
        gdata = pin.GeometryData(robot.collision_model)
        pin.forwardKinematics(robot.model, data, Q[i])
        pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata)
        M = gdata.oMg[g]
        geometry = robot.collision_model.geometryObjects[g].geometry
        res = coal.DistanceResult()
        coal.distance(geometry, coal.Transform3s(M.rotation, M.translation), coal_geometry(mesh),
                      coal.Transform3s(mesh.pose[:3, :3], mesh.pose[:3, 3]), distance_request(),
                      res)
        if res.min_distance > 0:  # wholly inside the closed mesh: the containment depth
            continue
        checked += 1
        world = mesh.vertices @ mesh.pose[:3, :3].T + mesh.pose[:3, 3]
        triangle = world[mesh.faces[res.b1]]
        exact = _brute_force(M.translation, M.rotation[:, 2], triangle,
                             float(geometry.radius), float(geometry.halfLength))
        assert fcl_rep.distance[i, k] == pytest.approx(exact, abs=1e-8)
        assert coal_rep.distance[i, k] == pytest.approx(exact, abs=1e-8)
    assert checked == 40


def test_a_mesh_link_against_a_cylinder_obstacle(tmp_path: Path) -> None:
    """A box mesh link (its hull, a coal Convex) against a cylinder obstacle: coal's EPA
    returns -1.8e308 on about 2% of the penetrating poses (the fcl backend's query for
    mesh links before; then a SolverError); python-fcl's signed distance is used now,
    equal to the brute-force depth (2e-6 m) on every penetrating pose, flags equal the
    coal backend's."""
    link = trimesh.creation.box(extents=[0.3, 0.05, 0.05])
    link.export(tmp_path / "link.stl")
    path = tmp_path / "mesh_probe.xml"
    path.write_text(probe_xml('type="mesh" mesh="link"',
                               f'<mesh name="link" file="{tmp_path / "link.stl"}"/>'))
    robot = load_robot_from_file(path)
    scene = Scene((Obstacle.cylinder("post", RADIUS, 2 * HALF),))
    rng = np.random.default_rng(0)
    candidates = np.zeros((1500, 6))
    candidates[:, :3] = rng.uniform(-0.2, 0.2, size=(1500, 3))
    candidates[:, 3:] = rng.uniform(-3, 3, size=(1500, 3))
    hull = robot.collision_model.geometryObjects[0].geometry
    post = coal.Cylinder(RADIUS, 2 * HALF)
    fresh = np.array([fresh_coal(hull, *placement(robot, q), post).min_distance
                      for q in candidates])
    failing = np.flatnonzero(fresh < FAILED)
    assert len(failing) >= 5, "coal no longer fails here: the test tests nothing"
    crossing = np.flatnonzero((fresh > FAILED) & (fresh < 0))[:30]
    Q = candidates[np.concatenate([failing, crossing, np.flatnonzero(fresh > 0)[:20]])]
    fcl_rep = CollisionChecker(robot, scene, backend="fcl").check(Q)
    coal_rep = CollisionChecker(robot, scene, backend="coal").check(Q)
    assert np.array_equal(fcl_rep.pair_collision, coal_rep.pair_collision)
    vertices = np.asarray(link.vertices, dtype=float)
    pen = np.flatnonzero(fcl_rep.distance[:, 0] < 0)
    assert len(pen) >= 25
    for i in pen:
        R, t = placement(robot, Q[i])
        exact = _brute_force_polytope(vertices @ R.T + t)
        assert fcl_rep.distance[i, 0] == pytest.approx(exact, abs=2e-6), i


def _brute_force_polytope(vertices: np.ndarray) -> float:
    """Reference signed distance of the convex hull of ``vertices (M, 3)`` and the
    probe-sized cylinder at the origin along z: ``-min_u`` of the overlap along u (the
    hull's support value plus the cylinder's along -u)."""
    def overlap(U: np.ndarray) -> np.ndarray:
        uz = U[:, 2]
        return (np.max(U @ vertices.T, axis=-1) + HALF * np.abs(uz)
                + RADIUS * np.sqrt(np.clip(1 - uz ** 2, 0, 1)))

    return minimise_overlap(overlap, DIRECTIONS)


@pytest.mark.parametrize("link", ["capsule", "box"])
def test_capsule_and_box_links_are_unchanged(probes, link: str) -> None:
    """The other link types keep coal's depth (which is right for them: checked against
    the translation-out test) and the coal backend's flags."""
    robot, scene, Q = probes[link], _torus_scene(), _poses(60, seed=2)
    fcl_rep = CollisionChecker(robot, scene, backend="fcl").check(Q)
    coal_rep = CollisionChecker(robot, scene, backend="coal").check(Q)
    assert np.array_equal(fcl_rep.pair_collision, coal_rep.pair_collision)
    bvh = coal_geometry(scene.obstacles[0])
    geometry = robot.collision_model.geometryObjects[0].geometry
    crossing = 0
    for i, q in enumerate(Q):
        R, t = placement(robot, q)
        if fresh_coal(geometry, R, t, bvh).min_distance > 0.0:
            continue
        crossing += 1
        assert fcl_rep.distance[i, 0] == pytest.approx(coal_rep.distance[i, 0], abs=1e-8)
    assert crossing >= 25


# -- the cylinder-triangle distance ---------------------------------------------------------

def _random_case(seed: int, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    axis = Rotation.random(random_state=seed).as_matrix()[:, 2]
    centre = rng.normal(size=3) * 0.05
    triangle = rng.normal(size=(3, 3)) * 0.15
    if kind == "axis along the normal":  # a cap parallel to the triangle
        axis, triangle[:, 2] = np.array([0.0, 0.0, 1.0]), 0.03
    elif kind == "axis in the plane":  # the side parallel to the triangle
        axis, triangle[:, 2], centre[2] = np.array([1.0, 0.0, 0.0]), 0.0, 0.02
    elif kind == "apart":
        triangle += 0.4 * rng.normal(size=3)
    return centre, axis, triangle


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000),
       kind=st.sampled_from(["general", "axis along the normal", "axis in the plane",
                             "apart"]))
def test_cylinder_triangle_distance_is_the_brute_force_minimum(seed: int, kind: str) -> None:
    """The signed distance equals the brute-force minimum (1e-8 m) in penetration and
    apart, the witnesses are on the two shapes' support planes along the normal, and
    ``p_triangle = p_cylinder - distance * normal``."""
    centre, axis, triangle = _random_case(seed, kind)
    d, p_cyl, p_tri, normal = cylinder_triangle_distance(centre, axis, RADIUS, HALF,
                                                         triangle)
    assert d == pytest.approx(_brute_force(centre, axis, triangle), abs=1e-8)
    assert np.linalg.norm(normal) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(p_tri, p_cyl - d * normal, atol=1e-12)
    u = -normal  # from the cylinder to the triangle
    ua = float(u @ axis)
    support = centre @ u + HALF * abs(ua) + RADIUS * np.sqrt(max(1 - ua ** 2, 0.0))
    assert float(p_cyl @ u) == pytest.approx(support, abs=1e-9)
    assert float(p_tri @ u) == pytest.approx(float(np.min(triangle @ u)), abs=1e-9)


def test_a_triangle_through_the_cylinders_middle() -> None:
    """A large triangle in the plane z = 0.04 through an upright cylinder: the way out
    is along z, 0.15 - 0.04 = 0.11 m (closed form)."""
    triangle = np.array([[-1.0, -1.0, 0.04], [2.0, -1.0, 0.04], [-1.0, 2.0, 0.04]])
    d, p_cyl, p_tri, normal = cylinder_triangle_distance(np.zeros(3), np.array([0, 0, 2.0]),
                                                         RADIUS, HALF, triangle)
    assert d == pytest.approx(-0.11, abs=1e-12)
    np.testing.assert_allclose(normal, [0.0, 0.0, -1.0], atol=1e-12)
    assert p_cyl[2] == pytest.approx(HALF) and p_tri[2] == pytest.approx(0.04)
