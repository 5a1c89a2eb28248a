"""Obstacle clearance for a robot whose unlimited slide sits below a revolute joint: the
lever arms have no bound over the joint limits, so the clearance takes them along the
mean path (before: a ModelError at the first check)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from promplan.geometry.collision import check_trajectory
from promplan.geometry.robot import load_robot_from_file
from promplan.geometry.scene import Obstacle, Scene
from promplan.solvers.constrained import JointLimits, condition_constrained
from promplan.solvers.constrained.robot_clearance import RobotClearance
from promplan.solvers.promp import Observation, fit_promp

TELESCOPE = """<mujoco model="tele"><compiler angle="radian" autolimits="true"/>
<worldbody><body name="base">
 <body name="turn"><joint name="yaw" type="hinge" axis="0 0 1" range="-3 3"/>
  <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
  <body name="ext"><joint name="reach" type="slide" axis="1 0 0"/>
   <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
   <geom name="tip" type="sphere" size="0.05"/><site name="ee"/>
  </body></body></body></worldbody></mujoco>"""

STEPS = 50
D_SAFE = 0.02


def test_clearance_with_an_unlimited_slide_below_a_hinge(tmp_path: Path) -> None:
    path = tmp_path / "tele.xml"
    path.write_text(TELESCOPE)
    robot = load_robot_from_file(path)
    assert not np.isfinite(robot.q_max[1])
    t = np.linspace(0, 1, 60)
    bump = np.sin(np.pi * t)  # demos extend or retract the slide on the way
    demos = [np.stack([-1.0 + 2.0 * t + 0.02 * k, 2.0 + 0.1 * k * bump], 1)
             for k in range(-3, 4)]
    promp = fit_promp(demos, n_basis=8).promp
    pose = np.eye(4)
    pose[:3, 3] = [2.06, 0.02, 0.0]  # on the prior's arc (the tip at reach 2, yaw 0)
    scene = Scene((Obstacle.sphere("ball", 0.1, pose),))
    phase = np.linspace(0, 1, STEPS)
    assert check_trajectory(robot, scene, promp.mean_trajectory(phase)).distance.min() < 0
    cl = RobotClearance(promp, robot, scene, phase, d_safe=D_SAFE)
    goal = Observation(1.0, np.array([1.0, 2.0]))
    r = condition_constrained(promp, via_points=[goal], limits=JointLimits.from_robot(robot),
                              clearance=cl, steps=STEPS)
    assert r.status == "solved", (r.status, r.message)
    dense = r.promp.mean_trajectory(np.linspace(0, 1, 20_001))
    clearance = check_trajectory(robot, scene, dense).distance.min()
    assert clearance >= D_SAFE - cl.swept_tolerance
    np.testing.assert_allclose(dense[-1], [1.0, 2.0], atol=1e-9)
    # the chance-tightened request too (its Jacobian margin is the cap there)
    tight = condition_constrained(promp, via_points=[goal],
                                  limits=JointLimits.from_robot(robot), clearance=cl,
                                  steps=STEPS, alpha=0.1)
    assert tight.status == "solved", (tight.status, tight.message)
    assert check_trajectory(robot, scene, tight.promp.mean_trajectory(
        np.linspace(0, 1, 20_001))).distance.min() >= D_SAFE - cl.swept_tolerance
