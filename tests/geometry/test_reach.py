"""The reach ball of a frame (compute_reach) against sampled configurations."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from promplan.geometry.kinematics import compute_reach, frame_positions
from promplan.geometry.robot import load_robot, load_robot_from_file


@pytest.mark.parametrize(("name", "frames"), [("arm7", (None, "joint7", "link7")),
                                              ("bimanual14", ("left_ee", "right_ee"))])
def test_reach_holds_every_configuration_and_is_tight(name: str, frames: tuple) -> None:
    robot = load_robot(name)
    Q = robot.random_configurations(4000, np.random.default_rng(0))
    for frame in frames:
        reach = compute_reach(robot, frame)
        d = np.linalg.norm(frame_positions(robot, Q, frame) - reach.center, axis=1)
        assert d.max() <= reach.radius + 1e-12
        assert d.max() >= 0.99 * reach.radius  # (the stretched arm attains it)
        above = reach.center + np.array([0.0, 0.0, reach.radius + 0.1])
        assert reach.excess(above) == pytest.approx(0.1)


def test_arm_reach_is_the_shoulder_ball() -> None:
    robot = load_robot("arm7")
    reach = compute_reach(robot)
    # joint 2 sits on joint 1's axis: the ball is about the shoulder, radius the rest
    p = frame_positions(robot, np.zeros((1, 7)))[0]
    np.testing.assert_allclose(reach.center, [0.0, 0.0, 0.34], atol=1e-12)
    assert reach.radius == pytest.approx(p[2] - 0.34, abs=1e-12)


PRISMATIC = """
<robot name="slider">
  <link name="base"/>
  <link name="carriage"/>
  <link name="arm"/>
  <link name="tip"/>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="carriage"/><origin xyz="0.1 0 0.2"/>
    <axis xyz="1 0 0"/><limit lower="-0.3" upper="{upper}" velocity="1" effort="10"/>
  </joint>
  <joint name="turn" type="revolute">
    <parent link="carriage"/><child link="arm"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="10"/>
  </joint>
  <joint name="fix" type="fixed"><parent link="arm"/><child link="tip"/>
    <origin xyz="0.25 0 0"/></joint>
</robot>
"""


def test_prismatic_joints_add_their_stroke(tmp_path: Path) -> None:
    path = tmp_path / "slider.urdf"
    path.write_text(textwrap.dedent(PRISMATIC.format(upper="0.5")))
    robot = load_robot_from_file(path)
    reach = compute_reach(robot, "tip")
    np.testing.assert_allclose(reach.center, [0.1, 0.0, 0.2], atol=1e-12)
    assert reach.radius == pytest.approx(0.5 + 0.05 + 0.25)
    Q = robot.random_configurations(2000, np.random.default_rng(1))
    d = np.linalg.norm(frame_positions(robot, Q, "tip") - reach.center, axis=1)
    assert d.max() <= reach.radius + 1e-12


def test_frames_on_the_world_do_not_move() -> None:
    robot = load_robot("arm7")
    reach = compute_reach(robot, "link0")
    assert reach.radius == 0.0
    np.testing.assert_allclose(reach.center, frame_positions(robot, np.zeros((1, 7)),
                                                             "link0")[0])
