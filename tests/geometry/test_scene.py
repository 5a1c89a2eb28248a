"""Scenes: constructors, JSON round trip, field-path errors, mesh files (STL/OBJ/PLY)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.errors import SceneError
from promplan.geometry.scene import (
    SHAPES,
    Obstacle,
    Scene,
    pose_from_position_quaternion,
    position_quaternion_from_pose,
)


def _scene_dict() -> dict:
    return {
        "format": "promplan.scene",
        "version": 1,
        "obstacles": [
            {"name": "table", "shape": "box", "half_extents": [0.4, 0.3, 0.02],
             "pose": {"position": [0.6, 0.0, 0.3], "quaternion": [1, 0, 0, 0]}},
            {"name": "ball", "shape": "sphere", "radius": 0.1,
             "pose": {"matrix": [[0, -1, 0, 0.5], [1, 0, 0, 0], [0, 0, 1, 0.8], [0, 0, 0, 1]]}},
            {"name": "post", "shape": "capsule", "radius": 0.05, "length": 0.6,
             "pose": {"position": [0.3, 0.3, 0.3], "quaternion": [0.7071, 0.7071, 0, 0]}},
            {"name": "can", "shape": "cylinder", "radius": 0.04, "length": 0.2},
            {"name": "floor", "shape": "halfspace"},
            {"name": "tri", "shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
             "faces": [[0, 1, 2]]},
        ],
    }


@st.composite
def quaternions(draw: st.DrawFn) -> np.ndarray:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    return q


@settings(max_examples=60, deadline=None)
@given(quaternions(), st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_pose_quaternion_round_trip(q: np.ndarray, p: list[float]) -> None:
    T = pose_from_position_quaternion(p, q)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    p2, q2 = position_quaternion_from_pose(T)
    assert np.allclose(p2, p)
    qn = q / np.linalg.norm(q)
    assert np.isclose(abs(float(q2 @ qn)), 1.0, atol=1e-9)  # same rotation up to sign
    assert np.allclose(pose_from_position_quaternion(p2, q2), T, atol=1e-12)


def test_quaternion_is_scalar_first() -> None:
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45)
    T = pose_from_position_quaternion([0, 0, 0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])


def test_from_dict_builds_every_shape() -> None:
    scene = Scene.from_dict(_scene_dict())
    assert scene.names == ("table", "ball", "post", "can", "floor", "tri")
    assert {o.shape for o in scene} == set(SHAPES)
    table = scene.obstacle("table")
    assert np.allclose(table.half_extents, [0.4, 0.3, 0.02])
    assert np.allclose(table.position, [0.6, 0.0, 0.3])
    ball = scene.obstacle("ball")
    assert np.allclose(ball.pose[:3, :3] @ [1, 0, 0], [0, 1, 0])
    post = scene.obstacle("post")
    assert np.allclose(post.pose[:3, :3] @ [0, 0, 1], [0, -1, 0], atol=1e-4)
    assert np.allclose(scene.obstacle("floor").pose, np.eye(4))
    bare = Scene.from_dict({"obstacles": [{"name": "b", "shape": "sphere", "radius": 0.1,
                                           "pose": ball.pose.tolist()}]})
    assert np.array_equal(bare.obstacle("b").pose, ball.pose)
    with pytest.raises(ValueError):
        table.pose[0, 0] = 2.0  # read-only


def test_dict_and_file_round_trip(tmp_path: Path) -> None:
    scene = Scene.from_dict(_scene_dict())
    assert Scene.from_dict(json.loads(json.dumps(scene.to_dict()))) == scene
    path = tmp_path / "scene.json"
    scene.save(path)
    assert Scene.load(path) == scene
    assert scene.without("ball") != scene
    assert len(scene.without("ball").with_obstacles(scene.obstacle("ball"))) == len(scene)


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
def test_mesh_files_load(tmp_path: Path, fmt: str) -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    mesh.export(tmp_path / f"ball.{fmt}")
    d = {"obstacles": [{"name": "m", "shape": "mesh", "file": f"ball.{fmt}", "scale": 0.5,
                        "pose": {"position": [1, 2, 3]}}]}
    (tmp_path / "scene.json").write_text(json.dumps(d))
    scene = Scene.load(tmp_path / "scene.json")
    ob = scene.obstacle("m")
    assert ob.faces.shape[1] == 3 and len(ob.faces) == len(mesh.faces)
    radii = np.linalg.norm(ob.vertices, axis=1)
    assert np.allclose(radii, 0.1, atol=1e-4)  # scale applied
    # saved by reference to the file, reloads identically
    scene.save(tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text())["obstacles"][0]["file"] == \
        f"ball.{fmt}"
    assert Scene.load(tmp_path / "again.json") == scene
    inline = Scene.from_dict(scene.to_dict(inline_meshes=True))
    assert np.allclose(inline.obstacle("m").vertices, ob.vertices)
    direct = Obstacle.mesh_file("m", tmp_path / f"ball.{fmt}", scale=0.5)
    assert np.allclose(direct.vertices, ob.vertices)


@pytest.mark.parametrize(
    ("mutate", "field", "words"),
    [
        (lambda d: d["obstacles"][1].update(radius=-1), "obstacles[1].radius", "> 0"),
        (lambda d: d["obstacles"][2].pop("length"), "obstacles[2].length", "missing"),
        (lambda d: d["obstacles"][0].update(shape="cone"), "obstacles[0].shape", "'capsule'"),
        (lambda d: d["obstacles"][0].update(half_extents=[1, 2]), "obstacles[0].half_extents",
         "shape"),
        (lambda d: d["obstacles"][3].update(colour="red"), "obstacles[3].colour", "'radius'"),
        (lambda d: d["obstacles"][0]["pose"].update(quaternion=[0, 0, 0, 0]),
         "obstacles[0].pose.quaternion", "non-zero"),
        (lambda d: d["obstacles"][1]["pose"]["matrix"][0].__setitem__(0, 3.0),
         "obstacles[1].pose.matrix", "orthonormal"),
        (lambda d: d["obstacles"][0]["pose"].update(position=[0, float("nan"), 0]),
         "obstacles[0].pose.position", "finite"),
        (lambda d: d["obstacles"][4].update(name="table"), "obstacles[4].name", "duplicate"),
        (lambda d: d["obstacles"][5].update(faces=[[0, 1, 7]]), "obstacles[5].faces", "[0, 2]"),
        (lambda d: d["obstacles"][5].pop("faces"), "obstacles[5].faces", "missing"),
        (lambda d: d["obstacles"][5].update(file="x.stl"), "obstacles[5]", "either"),
        (lambda d: d.update(obstacles={}), "obstacles", "list"),
        (lambda d: d.update(version=7), "version", "supported"),
        (lambda d: d["obstacles"].append(3), "obstacles[6]", "object"),
    ],
)
def test_errors_name_the_field(mutate, field: str, words: str) -> None:
    d = _scene_dict()
    mutate(d)
    with pytest.raises(SceneError) as info:
        Scene.from_dict(d)
    assert info.value.field == field
    assert words in str(info.value)


def test_unknown_shape_lists_choices() -> None:
    with pytest.raises(SceneError) as info:
        Scene.from_dict({"obstacles": [{"name": "c", "shape": "torus"}]})
    for shape in SHAPES:
        assert repr(shape) in str(info.value)


def test_malformed_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"obstacles": [ {"name": "a", ')
    with pytest.raises(SceneError, match="not valid JSON"):
        Scene.load(bad)
    with pytest.raises(SceneError, match="cannot read"):
        Scene.load(tmp_path / "nope.json")
    d = {"obstacles": [{"name": "m", "shape": "mesh", "file": "missing.stl"}]}
    with pytest.raises(SceneError) as info:
        Scene.from_dict(d, base_dir=tmp_path)
    assert info.value.field == "obstacles[0].file"
    (tmp_path / "m.dae").write_text("x")
    d = {"obstacles": [{"name": "m", "shape": "mesh", "file": "m.dae"}]}
    with pytest.raises(SceneError, match="'stl', 'obj', 'ply'"):
        Scene.from_dict(d, base_dir=tmp_path)
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01junk")
    with pytest.raises(SceneError) as info:
        Scene.from_dict({"obstacles": [{"name": "m", "shape": "mesh", "file": "junk.stl"}]},
                        base_dir=tmp_path)
    assert info.value.field == "obstacles[0].file"


def test_constructors_validate() -> None:
    with pytest.raises(SceneError, match="radius"):
        Obstacle.sphere("s", 0.0)
    with pytest.raises(SceneError, match="half_extents"):
        Obstacle.box("b", [0.1, np.nan, 0.1])
    with pytest.raises(SceneError, match="name"):
        Obstacle.sphere("", 0.1)
    with pytest.raises(SceneError, match="pose"):
        Obstacle.halfspace("h", np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(SceneError, match="duplicate"):
        Scene((Obstacle.sphere("a", 0.1), Obstacle.sphere("a", 0.2)))
    with pytest.raises(SceneError, match="'a'"):
        Scene((Obstacle.sphere("a", 0.1),)).obstacle("b")
    moved = Obstacle.sphere("a", 0.1).with_pose(pose_from_position_quaternion([1, 0, 0]))
    assert np.allclose(moved.position, [1, 0, 0])


@st.composite
def obstacles(draw: st.DrawFn, name: str) -> Obstacle:
    shape = draw(st.sampled_from(SHAPES))
    size = st.floats(0.01, 2.0)
    pose = pose_from_position_quaternion(
        draw(st.lists(st.floats(-3, 3), min_size=3, max_size=3)), draw(quaternions()))
    if shape == "box":
        return Obstacle.box(name, draw(st.lists(size, min_size=3, max_size=3)), pose)
    if shape == "sphere":
        return Obstacle.sphere(name, draw(size), pose)
    if shape in ("capsule", "cylinder"):
        make = Obstacle.capsule if shape == "capsule" else Obstacle.cylinder
        return make(name, draw(size), draw(size), pose)
    if shape == "halfspace":
        return Obstacle.halfspace(name, pose)
    V = np.array(draw(st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3),
                               min_size=3, max_size=8)))
    F = np.array([[0, 1, 2], [len(V) - 1, 0, 1]])
    centred = V - V.mean(axis=0)
    solid = len(V) >= 4 and np.linalg.svd(centred, compute_uv=False)[2] > 1e-6
    return Obstacle.mesh(name, V, F, pose, convex=bool(solid and draw(st.booleans())))


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_random_scenes_round_trip(data: st.DataObject) -> None:
    n = data.draw(st.integers(0, 5))
    scene = Scene(tuple(data.draw(obstacles(f"o{i}")) for i in range(n)))
    back = Scene.from_dict(json.loads(json.dumps(scene.to_dict())))
    assert back == scene
    for a, b in zip(scene, back, strict=True):
        assert np.allclose(a.pose, b.pose, atol=1e-12)


def test_direct_construction_is_validated() -> None:
    T = pose_from_position_quaternion([1, 2, 3])
    ball = Obstacle("ball", "sphere", radius=0.1, pose=T)
    assert ball == Obstacle.sphere("ball", 0.1, T)
    assert not ball.pose.flags.writeable
    assert np.allclose(Obstacle("floor", "halfspace").pose, np.eye(4))
    with pytest.raises(SceneError, match="required") as info:
        Obstacle("c", "capsule", radius=0.1)
    assert info.value.field == "length"
    with pytest.raises(SceneError, match="'radius'") as info:
        Obstacle("s", "sphere", radius=0.1, half_extents=[1, 1, 1])
    assert info.value.field == "half_extents"
    with pytest.raises(SceneError, match="valid choices"):
        Obstacle("x", "cone")
    with pytest.raises(SceneError) as info:
        Obstacle("m", "mesh", vertices=[[0, 0, 0], [1, 0, 0]], faces=[[0, 1, 1]])
    assert info.value.field == "vertices"


@pytest.mark.parametrize("vertices", [
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],   # a square: flat
    [[0, 0, 0], [1, 0, 0], [0, 1, 0]],              # a triangle
    [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]],   # collinear
])
def test_a_convex_mesh_without_volume_is_a_scene_error(vertices: list[list[float]]) -> None:
    """coal segfaulted and qhull raised on such hulls: refused when the scene is built."""
    from promplan.service.codec import decode, encode
    from promplan.service.dispatch import serve_request

    faces = [[0, 1, 2]] + ([[0, 2, 3]] if len(vertices) > 3 else [])
    obstacle = {"name": "flat", "shape": "mesh", "vertices": vertices, "faces": faces,
                "convex": True}
    with pytest.raises(SceneError, match="three dimensions"):
        Scene.from_dict({"obstacles": [obstacle]})
    reply = serve_request("check_collision", encode({"schema": 1, "params": {
        "robot": "arm7", "Q": np.zeros((2, 7)), "scene": {"obstacles": [obstacle]}}},
        "binary"), "binary")
    error = decode(reply.payload, "binary")["error"]
    assert error["code"] == "invalid_request", error
    assert error["field"] == "params.scene.obstacles[0].convex", error
    flat = Scene.from_dict({"obstacles": [{**obstacle, "convex": False}]})  # a flat sheet
    assert len(flat) == 1


def test_a_scene_with_mesh_files_round_trips_from_any_folder(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch
                                                             ) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b" / "c").mkdir(parents=True)
    trimesh.creation.icosphere(radius=0.2).export(tmp_path / "a" / "ball.stl")
    (tmp_path / "a" / "scene.json").write_text(json.dumps({"obstacles": [
        {"name": "m", "shape": "mesh", "file": "ball.stl"}]}))
    scene = Scene.load(tmp_path / "a" / "scene.json")
    scene.save(tmp_path / "b" / "c" / "copy.json")  # another folder
    saved = json.loads((tmp_path / "b" / "c" / "copy.json").read_text())
    assert saved["obstacles"][0]["file"] == str(Path("..") / ".." / "a" / "ball.stl")
    assert Scene.load(tmp_path / "b" / "c" / "copy.json") == scene
    monkeypatch.chdir(tmp_path / "b")  # to_dict / from_dict from another working dir
    assert Scene.from_dict(scene.to_dict()) == scene


@pytest.mark.parametrize("obstacle", [
    {"name": "big", "shape": "capsule", "radius": 1e200, "length": 1e300},
    {"name": "far", "shape": "sphere", "radius": 0.1, "pose": {"position": [1e300] * 3}},
    {"name": "mesh", "shape": "mesh", "vertices": [[1e300, 0, 0], [0, 1, 0], [0, 0, 1]],
     "faces": [[0, 1, 2]]},
])
def test_scenes_beyond_a_thousand_kilometres_are_refused(obstacle: dict) -> None:
    """QA: such sizes made the distances NaN (an internal error over the wire) or gave
    -1.8e308 for a triangle nowhere near the robot."""
    with pytest.raises(SceneError, match="1e\\+06"):
        Scene.from_dict({"obstacles": [obstacle]})
