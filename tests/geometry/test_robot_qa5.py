"""QA 5b findings on robot loading: inverted limits, same-name frames, the MJCF's contact
filtering, mesh links (checked against MuJoCo itself and analytic values)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from promplan.errors import ModelError
from promplan.geometry.robot import load_robot_from_file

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
