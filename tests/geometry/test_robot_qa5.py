"""QA 5b findings on robot loading: inverted limits, same-name frames, the MJCF's contact
filtering, mesh links (checked against MuJoCo itself and analytic values)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import trimesh

from promplan.errors import InvalidInputError, ModelError
from promplan.geometry.clik import solve_clik
from promplan.geometry.collision import check_trajectory
from promplan.geometry.kinematics import frame_jacobians, frame_poses, frame_positions
from promplan.geometry.robot import load_robot_from_file
from promplan.geometry.robot_geometry import mujoco_geom_ids
from promplan.geometry.scene import Obstacle, Scene, pose_from_position_quaternion
from promplan.geometry.validation import build_simulation_model

INERTIAL = ('<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" '
            'ixz="0" iyz="0"/></inertial>')


def _urdf(limits: list[tuple[float, float]]) -> str:
    links = ['<link name="base"/>'] + [f'<link name="l{i}">{INERTIAL}</link>'
                                       for i in range(1, len(limits) + 1)]
    parents = ["base"] + [f"l{i}" for i in range(1, len(limits))]
    joints = [f'<joint name="j{i}" type="revolute"><parent link="{parents[i - 1]}"/>'
              f'<child link="l{i}"/><axis xyz="0 0 1"/><limit lower="{lo}" upper="{hi}" '
              'velocity="1" effort="1"/></joint>' for i, (lo, hi) in enumerate(limits, 1)]
    return '<robot name="u">' + "".join(links + joints) + "</robot>"


# --- #8: inverted limits ---------------------------------------------------------------

def test_inverted_urdf_limits_are_a_model_error_naming_the_joint(tmp_path: Path) -> None:
    path = tmp_path / "inv.urdf"
    path.write_text(_urdf([(-1.0, 1.0), (1.5, -0.5)]))
    with pytest.raises(ModelError, match=r"joint 'j2': lower 1.5 > upper -0.5") as err:
        load_robot_from_file(path)
    assert "'j1'" not in str(err.value)


def test_equal_urdf_limits_load_and_sample_within_them(tmp_path: Path) -> None:
    path = tmp_path / "locked.urdf"
    path.write_text(_urdf([(-1.0, 1.0), (0.25, 0.25)]))
    robot = load_robot_from_file(path)
    np.testing.assert_array_equal(robot.q_min, [-1.0, 0.25])
    np.testing.assert_array_equal(robot.q_max, [1.0, 0.25])
    Q = robot.random_configurations(50, np.random.default_rng(0))
    assert np.all(Q[:, 1] == 0.25) and np.all(np.abs(Q[:, 0]) <= 1.0)


def test_inverted_mjcf_range_is_a_model_error(tmp_path: Path) -> None:
    path = tmp_path / "inv.xml"
    path.write_text('<mujoco><worldbody><body name="b"><body name="c"><joint name="j" '
                    'axis="0 0 1" range="1 -1" limited="true"/><geom size="0.1"/></body>'
                    '</body></worldbody></mujoco>')
    with pytest.raises(ModelError, match="range"):
        load_robot_from_file(path)


# --- #4: a body and a joint (and a site) with the same name --------------------------

SAME_NAMES = """<mujoco model="dup"><worldbody><body name="base"><geom type="sphere" size="0.05"/>
 <body name="shoulder" pos="0 0 0.1">
  <joint name="shoulder" pos="0.05 0 0.02" axis="0 0 1" range="-90 90"/>
  <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.04" mass="1"/>
  <site name="shoulder" pos="0.1 0.02 0"/>
  <body name="wrist" pos="0.3 0 0">
   <joint name="wrist" pos="0.02 0 0" axis="0 1 0" range="-90 90"/>
   <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="1"/>
  </body>
 </body></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def same_names(tmp_path_factory: pytest.TempPathFactory) -> object:
    path = tmp_path_factory.mktemp("dup") / "dup.xml"
    path.write_text(SAME_NAMES)
    return load_robot_from_file(path)


def _mujoco_at(robot: object, q: np.ndarray) -> tuple[object, object]:
    mj = robot.mujoco_model()
    d = mujoco.MjData(mj)
    d.qpos[:] = q
    mujoco.mj_kinematics(mj, d)
    return mj, d


def test_same_name_frames_resolve_site_then_body_then_joint(same_names) -> None:
    robot = same_names
    q = np.array([0.7, -0.4])
    mj, d = _mujoco_at(robot, q)
    obj = mujoco.mjtObj
    # "shoulder" is a site, a body and a joint: the site wins; "wrist" is a body and a joint
    site = mujoco.mj_name2id(mj, obj.mjOBJ_SITE, "shoulder")
    np.testing.assert_allclose(frame_poses(robot, q[None], "shoulder")[0, :3, 3],
                               d.site_xpos[site], atol=1e-12)
    body = mujoco.mj_name2id(mj, obj.mjOBJ_BODY, "wrist")
    T = frame_poses(robot, q[None], "wrist")[0]
    np.testing.assert_allclose(T[:3, 3], d.xpos[body], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], d.xmat[body].reshape(3, 3), atol=1e-12)
    # an explicit kind reaches the others: the joint frame sits at MuJoCo's joint anchor
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    for name in ("shoulder", "wrist"):
        joint = mujoco.mj_name2id(mj, obj.mjOBJ_JOINT, name)
        fid = robot.frame_id(name, kind="joint")
        np.testing.assert_allclose(data.oMf[fid].translation, d.xanchor[joint], atol=1e-12)
        b = mujoco.mj_name2id(mj, obj.mjOBJ_BODY, name)
        np.testing.assert_allclose(data.oMf[robot.frame_id(name, kind="body")].translation,
                                   d.xpos[b], atol=1e-12)


def test_same_name_default_end_effector_and_clik(same_names) -> None:
    robot = same_names
    assert robot.end_effector == "wrist"  # the last frame: the wrist body
    q = np.array([0.3, 0.5])
    mj, d = _mujoco_at(robot, q)
    body = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, "wrist")
    np.testing.assert_allclose(frame_positions(robot, q[None])[0], d.xpos[body], atol=1e-12)
    assert frame_jacobians(robot, q[None], "shoulder").shape == (1, 6, 2)
    target = d.xpos[body].copy()
    result = solve_clik(robot, target, frame="wrist", q0=np.zeros(2))
    assert result.success
    _, d2 = _mujoco_at(robot, result.q)
    np.testing.assert_allclose(d2.xpos[body], target, atol=1e-4)


def test_frame_id_errors_name_the_choices(same_names) -> None:
    with pytest.raises(InvalidInputError) as err:
        same_names.frame_id("elbow")
    assert err.value.argument == "frame" and "'wrist'" in err.value.expected
    assert err.value.expected.count("'wrist'") == 1
    with pytest.raises(InvalidInputError) as err:
        same_names.frame_id("wrist", kind="site")
    assert err.value.argument == "kind" and "body" in err.value.expected
    with pytest.raises(InvalidInputError, match="fixed_joint"):
        same_names.frame_id("wrist", kind="link")


def test_urdf_link_and_joint_with_one_name(tmp_path: Path) -> None:
    """URDF: the child link's frame is the joint frame; both resolve to the same pose."""
    text = _urdf([(-1.0, 1.0), (-1.0, 1.0)]).replace('name="l1"', 'name="j1"').replace(
        'link="l1"', 'link="j1"').replace('<child link="l2"/>',
                                          '<origin xyz="0.4 0 0"/><child link="l2"/>')
    path = tmp_path / "same.urdf"
    path.write_text(text)
    robot = load_robot_from_file(path)
    assert robot.end_effector == "l2"
    q = np.array([[0.5, 0.0]])
    np.testing.assert_allclose(frame_positions(robot, q, "j1")[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(frame_positions(robot, q)[0],
                               [0.4 * np.cos(0.5), 0.4 * np.sin(0.5), 0.0], atol=1e-12)


# --- #5: the MJCF's own contact filtering -----------------------------------------------

# At q = 0 every geom overlaps every other (spheres of 0.12 m at most 0.22 m apart). The
# author filtered: bodies a and c (<exclude>), g0 and gd1 by bits disjoint from all
# others, except the explicit <pair> gb-gd1; c's and d's second geom are unnamed.
FILTERS = """<mujoco model="filters"><worldbody>
 <body name="base"><geom name="g0" type="sphere" size="0.12" contype="4" conaffinity="4"/>
  <body name="a" pos="0 0 0.1"><joint name="ja" axis="0 0 1" range="-90 90"/>
   <geom name="ga" type="sphere" size="0.12" mass="1"/>
   <body name="b" pos="0.2 0 0"><joint name="jb" axis="0 1 0" range="-90 90"/>
    <geom name="gb" type="sphere" size="0.12" mass="1"/>
    <body name="c" pos="-0.2 0 0"><joint name="jc" axis="0 1 0" range="-90 90"/>
     <geom type="sphere" size="0.12" mass="1"/>
     <body name="d" pos="0.2 0 0"><joint name="jd" axis="0 1 0" range="-90 90"/>
      <geom name="gd1" type="sphere" size="0.12" contype="2" conaffinity="2" mass="1"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.05" size="0.1" mass="1"/>
      <site name="ee"/>
     </body></body></body></body></body></worldbody>
 <contact><exclude body1="a" body2="c"/><pair geom1="gb" geom2="gd1"/></contact>
</mujoco>"""


def _mujoco_contact_pairs(robot: object, sim: object, q: np.ndarray) -> set[frozenset[str]]:
    """Geometry-name pairs in contact in MuJoCo's validation model at ``q``."""
    m = sim.model
    d = mujoco.MjData(m)
    d.qpos[sim.qpos_index] = q
    mujoco.mj_forward(m, d)
    name_of = {}
    for name, g in zip(robot.link_names, mujoco_geom_ids(robot.model, robot.collision_model,
                                                         robot.mujoco_model()), strict=True):
        name_of[g] = name  # (the robot's geoms keep their ids in the validation model)
    return {frozenset((name_of[int(c.geom[0])], name_of[int(c.geom[1])]))
            for c in d.contact[:d.ncon] if c.dist < 0}


def test_checker_skips_exactly_the_pairs_the_mjcf_filters(tmp_path: Path) -> None:
    path = tmp_path / "filters.xml"
    path.write_text(FILTERS)
    robot = load_robot_from_file(path)
    assert robot.link_names == ("g0", "ga", "gb", "cGeom_0", "gd1", "dGeom_1")
    sim = build_simulation_model(robot, None)
    Q = np.vstack([np.zeros(4), robot.random_configurations(12, np.random.default_rng(3))])
    report = check_trajectory(robot, Scene(), Q, self_collision=True)
    for k, q in enumerate(Q):
        ours = {frozenset(p) for p, d in zip(report.pairs.names, report.distance[k],
                                             strict=True) if d < 0}
        assert ours == _mujoco_contact_pairs(robot, sim, q), k
    # at q = 0 every pair overlaps: MuJoCo collides only these three (not adjacent, not
    # filtered or explicitly paired), and they are all the checker checks
    assert {frozenset(p) for p in report.pairs.names} == {
        frozenset(p) for p in (("ga", "dGeom_1"), ("gb", "gd1"), ("gb", "dGeom_1"))}
    assert set(robot.filtered_pairs) <= set(robot.adjacent_pairs)
    assert ("gb", "gd1") not in robot.filtered_pairs


def test_bit_filtered_pair_adds_no_body_exclude_in_the_validation(tmp_path: Path) -> None:
    """Filtering gd1 by its bits must not hide d's other geom: the validation adds
    <exclude>s for adjacent pairs only (a guard on the fix: a body <exclude> for a
    bit-filtered pair would drop the contacts of the bodies' other geoms)."""
    path = tmp_path / "filters.xml"
    path.write_text(FILTERS)
    robot = load_robot_from_file(path)
    m = build_simulation_model(robot, None).model
    bodies = {frozenset((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s >> 16),
                         mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, s & 0xFFFF)))
              for s in m.exclude_signature}
    assert frozenset(("b", "d")) not in bodies and frozenset(("a", "d")) not in bodies
    assert frozenset(("a", "c")) in bodies and frozenset(("a", "b")) in bodies


def test_filters_on_a_geom_mujoco_fused_away_are_a_model_error(tmp_path: Path) -> None:
    """fusestatic moves an unnamed geom of a jointless body into its parent: which MuJoCo
    geom it is is unknown, so the filters cannot be applied (named geoms still match)."""
    tip = '<site name="ee"/><body name="tip" pos="0.1 0 0"><geom {} type="sphere" ' \
          'size="0.02" mass="0.1"/></body>'
    fused = FILTERS.replace('<mujoco model="filters">',
                            '<mujoco model="filters"><compiler fusestatic="true"/>')
    path = tmp_path / "fused.xml"
    path.write_text(fused.replace('<site name="ee"/>', tip.format("")))
    with pytest.raises(ModelError, match=r"\['tipGeom_0'\] matches no MuJoCo geom"):
        load_robot_from_file(path)
    path.write_text(fused.replace('<site name="ee"/>', tip.format('name="gt"')))
    robot = load_robot_from_file(path)
    mj = robot.mujoco_model()
    assert mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY,
                             mj.geom_bodyid[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM,
                                                              "gt")]) == "d"
    assert ("g0", "gt") in robot.filtered_pairs  # g0's bits
    assert ("gb", "gt") not in robot.adjacent_pairs


# --- #3: mesh links collide as their convex hull, as in MuJoCo ---------------------------

def _mesh_robot(tmp_path: Path, mesh: object, *, extra: str = "") -> object:
    """One hinge link (axis z through (0, 0, 0.1)) whose collision geometry is ``mesh``."""
    mesh.export(tmp_path / "link.stl")
    path = tmp_path / "meshbot.xml"
    path.write_text(f"""<mujoco model="meshbot"><asset><mesh name="lm" file="link.stl" {extra}/>
</asset><worldbody><body name="base"><geom type="sphere" size="0.05"/>
 <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" range="-3 3"/>
  <geom name="g1" type="mesh" mesh="lm" mass="1"/><site name="ee" pos="0.3 0 0"/></body>
</body></worldbody></mujoco>""")
    return load_robot_from_file(path)


def _checker_and_mujoco(robot: object, ball: object, q: np.ndarray) -> tuple[float, float]:
    """Signed distance link-ball from the collision checker and MuJoCo's mj_geomDistance."""
    scene = Scene((ball,))
    ours = float(check_trajectory(robot, scene, q[None]).distance[0, 0])
    sim = build_simulation_model(robot, scene)
    m = sim.model
    d = mujoco.MjData(m)
    d.qpos[sim.qpos_index] = q
    mujoco.mj_forward(m, d)
    link = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "g1")
    other = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "scene/" + ball.name)
    theirs = float(mujoco.mj_geomDistance(m, d, link, other, 1.0, None))
    return ours, theirs


def test_ball_inside_a_mesh_link_penetrates_as_in_mujoco(tmp_path: Path) -> None:
    """A 1 cm ball wholly inside a 0.3 x 0.05 x 0.05 box link: depth 0.025 + 0.01 m."""
    box = trimesh.creation.box(extents=[0.3, 0.05, 0.05]).apply_translation([0.15, 0, 0])
    robot = _mesh_robot(tmp_path, box)
    assert type(robot.collision_model.geometryObjects[1].geometry).__name__ == "Convex"
    for q, x in ((0.0, 0.2), (0.8, 0.1)):
        centre = [x * np.cos(q), x * np.sin(q), 0.1]
        pebble = Obstacle.sphere("pebble", 0.01, pose_from_position_quaternion(centre))
        ours, theirs = _checker_and_mujoco(robot, pebble, np.array([q]))
        assert ours == pytest.approx(-0.035, abs=1e-6)
        assert theirs == pytest.approx(-0.035, abs=1e-6)


def test_non_convex_mesh_link_is_its_hull_for_checker_and_mujoco(tmp_path: Path) -> None:
    """An L-shaped link: a ball in the notch of the L (outside the surface, inside the
    hull) penetrates the hull; a ball beyond the hull is at the hull distance, for both."""
    arm = trimesh.creation.box(extents=[0.3, 0.05, 0.05]).apply_translation([0.15, 0, 0])
    leg = trimesh.creation.box(extents=[0.05, 0.2, 0.05]).apply_translation([0.275, 0.125, 0])
    L = trimesh.util.concatenate([arm, leg])
    robot = _mesh_robot(tmp_path, L)
    q = np.array([0.0])
    # notch point (0.2, 0.06): 0.035 m from the arm's surface, inside the hull
    notch = Obstacle.sphere("notch", 0.005, pose_from_position_quaternion([0.2, 0.06, 0.1]))
    ours, theirs = _checker_and_mujoco(robot, notch, q)
    assert ours < 0 and theirs < 0
    assert ours == pytest.approx(theirs, abs=1e-6)
    # beyond the hull's top face z = 0.025 (link frame): 0.05 - 0.025 - 0.01 = 0.015
    above = Obstacle.sphere("above", 0.01, pose_from_position_quaternion([0.2, 0.06, 0.15]))
    ours, theirs = _checker_and_mujoco(robot, above, q)
    assert ours == pytest.approx(0.015, abs=1e-6) and theirs == pytest.approx(0.015, abs=1e-6)


def test_fcl_backend_checks_a_mesh_link_as_its_hull_like_coal(tmp_path: Path) -> None:
    """The 'fcl' backend takes a mesh link as the same convex hull (an ``fcl.Convex``):
    its distances and yes/no answers equal coal's, apart and in penetration (it refused
    mesh links before)."""
    arm = trimesh.creation.box(extents=[0.3, 0.05, 0.05]).apply_translation([0.15, 0, 0])
    leg = trimesh.creation.box(extents=[0.05, 0.2, 0.05]).apply_translation([0.275, 0.125, 0])
    robot = _mesh_robot(tmp_path, trimesh.util.concatenate([arm, leg]))
    balls = [Obstacle.sphere(f"b{i}", 0.01, pose_from_position_quaternion(c)) for i, c in
             enumerate(([0.2, 0.06, 0.1], [0.2, 0.06, 0.15], [0.1, 0.0, 0.1],
                        [0.5, 0.3, 0.1], [-0.2, 0.1, 0.12]))]
    box = Obstacle.box("box", [0.05, 0.05, 0.05], pose_from_position_quaternion([0.3, 0.2, 0.1]))
    scene = Scene((*balls, box))
    Q = np.linspace(-1.5, 1.5, 13)[:, None]
    coal_rep = check_trajectory(robot, scene, Q)
    fcl_rep = check_trajectory(robot, scene, Q, backend="fcl")
    assert (coal_rep.distance < 0).any() and (coal_rep.distance > 0).any()
    np.testing.assert_allclose(fcl_rep.distance, coal_rep.distance, atol=2e-3)
    np.testing.assert_array_equal(fcl_rep.in_collision, coal_rep.in_collision)


def test_mesh_hull_unlike_mujocos_is_a_model_error(tmp_path: Path) -> None:
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    assert len(_mesh_robot(tmp_path, ball).collision_model.geometryObjects[1].geometry
               .points()) == len(ball.vertices)  # a sphere's vertices are all on its hull
    with pytest.raises(ModelError, match="maxhullvert"):
        _mesh_robot(tmp_path, ball, extra='maxhullvert="8"')
    with pytest.raises(ModelError, match="refpos"):  # Pinocchio ignores it, MuJoCo not
        _mesh_robot(tmp_path, ball, extra='refpos="0.02 0 0"')


def _urdf_mesh_robot_file(tmp_path: Path, mesh: object) -> Path:
    """A one-revolute-joint URDF whose link l1 collides as ``mesh`` (an STL file)."""
    mesh.export(tmp_path / "link.stl")
    path = tmp_path / "mesh.urdf"
    path.write_text(_urdf([(-1.0, 1.0)]).replace(
        f'<link name="l1">{INERTIAL}</link>',
        f'<link name="l1">{INERTIAL}<collision><geometry><mesh filename="'
        f'{tmp_path / "link.stl"}"/></geometry></collision></link>'))
    return path


def test_urdf_mesh_link_is_its_convex_hull(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=[0.3, 0.05, 0.05]).apply_translation([0.15, 0, 0])
    robot = load_robot_from_file(_urdf_mesh_robot_file(tmp_path, box))
    assert type(robot.collision_model.geometryObjects[0].geometry).__name__ == "Convex"
    pebble = Obstacle.sphere("pebble", 0.01, pose_from_position_quaternion([0.0, 0.2, 0.0]))
    d = check_trajectory(robot, Scene((pebble,)), np.array([[np.pi / 2]])).distance[0, 0]
    assert d == pytest.approx(-0.035, abs=1e-6)


def test_flat_urdf_mesh_link_is_a_model_error(tmp_path: Path) -> None:
    sheet = trimesh.Trimesh([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0.2, 0.2, 0]],
                            [[0, 1, 2], [1, 3, 2]], process=False)
    with pytest.raises(ModelError, match="flat"):
        load_robot_from_file(_urdf_mesh_robot_file(tmp_path, sheet))


def test_an_explicit_pair_of_parent_and_child_bodies_is_checked(tmp_path: Path) -> None:
    """MuJoCo collides an explicit <pair> whatever the adjacency (its parent-child
    filter is for the automatic pairs): the checker checks it too, and its colliding
    pairs equal MuJoCo's contacts (before, ga-gb, parent and child, was skipped)."""
    path = tmp_path / "explicit.xml"
    path.write_text(FILTERS.replace('<pair geom1="gb" geom2="gd1"/>',
                                    '<pair geom1="gb" geom2="gd1"/><pair geom1="ga" '
                                    'geom2="gb"/>'))
    robot = load_robot_from_file(path)
    assert ("ga", "gb") not in robot.adjacent_pairs
    sim = build_simulation_model(robot, None)
    Q = np.vstack([np.zeros(4), robot.random_configurations(12, np.random.default_rng(3))])
    report = check_trajectory(robot, Scene(), Q, self_collision=True)
    assert frozenset(("ga", "gb")) in {frozenset(p) for p in report.pairs.names}
    for k, q in enumerate(Q):
        ours = {frozenset(p) for p, d in zip(report.pairs.names, report.distance[k],
                                             strict=True) if d < 0}
        assert ours == _mujoco_contact_pairs(robot, sim, q), k
    assert frozenset(("ga", "gb")) in _mujoco_contact_pairs(robot, sim, np.zeros(4))
