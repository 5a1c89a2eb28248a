"""Generate the shipped MJCF models ``arm7.xml`` and ``bimanual14.xml``.

The two XML files beside this module are the single source of each robot for both
Pinocchio and MuJoCo; this script writes them from one arm description so the bimanual
model's arms are exactly the 7-DoF arm. Run ``python -m promplan.geometry.models._generate``
after editing the tables below; a test checks that the shipped files are up to date.

Conventions (Pinocchio's MJCF reader constraints, architecture.md): one top-level body under
``<worldbody>``, no ``<frame>`` / ``<replicate>``, unit joint axes only, rotations as unit
quaternions. Velocity limits live in ``<custom><numeric name="velocity_limit/<joint>">``,
torque limits in the ``ctrlrange`` of one ``<motor>`` actuator per joint (gear 1: ctrl is the
joint torque in N m). Adjacent links are excluded from MuJoCo contacts with ``<contact>
<exclude>``; Pinocchio ignores those, so :mod:`promplan.geometry.robot` derives the same
pairs from the kinematic tree.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

__all__ = ["ARM_LINKS", "LinkSpec", "arm7_xml", "bimanual14_xml", "write_models"]


class LinkSpec(NamedTuple):
    """One moving link of the arm (a body with one hinge joint)."""

    offset: float  # [m] position of the joint along the parent's z axis
    axis: str  # "z" or "y": the hinge axis in the link frame
    q_min: float  # [rad]
    q_max: float  # [rad]
    v_max: float  # [rad/s]
    tau_max: float  # [N m]
    length: float  # [m] capsule segment along z from the joint to the next joint
    radius: float  # [m] capsule radius
    mass: float  # [kg]
    com: tuple[float, float, float]  # [m] in the link frame


# iiwa-like alternating axes; shoulder-elbow 0.4 m, elbow-wrist 0.39 m, wrist-flange 0.16 m.
BASE_LENGTH = 0.1575
BASE_RADIUS = 0.07
BASE_MASS = 4.0
ARM_LINKS: tuple[LinkSpec, ...] = (
    LinkSpec(BASE_LENGTH, "z", -2.9, 2.9, 1.71, 176.0, 0.1825, 0.065, 3.5, (0.0, -0.01, 0.09)),
    LinkSpec(0.1825, "y", -2.0, 2.0, 1.71, 176.0, 0.2, 0.06, 3.5, (0.0, 0.01, 0.10)),
    LinkSpec(0.2, "z", -2.9, 2.9, 1.75, 110.0, 0.2, 0.055, 3.0, (0.0, 0.01, 0.10)),
    LinkSpec(0.2, "y", -2.6, 0.3, 2.27, 110.0, 0.2, 0.05, 2.7, (0.0, -0.01, 0.10)),
    LinkSpec(0.2, "z", -2.9, 2.9, 2.44, 110.0, 0.19, 0.045, 1.7, (0.0, 0.01, 0.09)),
    LinkSpec(0.19, "y", -2.0, 2.0, 3.14, 40.0, 0.11, 0.04, 1.8, (0.0, 0.005, 0.04)),
    LinkSpec(0.11, "z", -3.0, 3.0, 3.14, 40.0, 0.05, 0.035, 0.6, (0.0, 0.0, 0.025)),
)
FLANGE = 0.05  # [m] end-effector site along link7's z axis
AXES = {"z": "0 0 1", "y": "0 1 0"}


def _f(x: float) -> str:
    return f"{x:.10g}"


def _vec(v: tuple[float, ...]) -> str:
    return " ".join(_f(x) for x in v)


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Diagonal inertia [kg m^2] of a solid cylinder along z (about its centre of mass)."""
    i_xy = mass * (3.0 * radius**2 + length**2) / 12.0
    return (i_xy, 1.02 * i_xy, 0.5 * mass * radius**2)


def _capsule(name: str, length: float, radius: float, rgba: str) -> str:
    return (
        f'<geom name="{name}" type="capsule" fromto="0 0 0 0 0 {_f(length)}" '
        f'size="{_f(radius)}" rgba="{rgba}"/>'
    )


def _inertial(mass: float, com: tuple[float, float, float], radius: float, length: float) -> str:
    return (
        f'<inertial pos="{_vec(com)}" mass="{_f(mass)}" '
        f'diaginertia="{_vec(_cylinder_inertia(mass, radius, length))}"/>'
    )


def _arm_body(prefix: str, pos: tuple[float, float, float], quat: tuple[float, ...],
              indent: int) -> list[str]:
    """Nested bodies of one arm: fixed base ``<prefix>link0`` and links 1..7."""
    pad = "  " * indent
    lines = [
        f'{pad}<body name="{prefix}link0" pos="{_vec(pos)}" quat="{_vec(quat)}">',
        f"{pad}  " + _inertial(BASE_MASS, (0.0, 0.0, 0.06), BASE_RADIUS, BASE_LENGTH),
        f"{pad}  " + _capsule(f"{prefix}link0", BASE_LENGTH, BASE_RADIUS, "0.6 0.6 0.6 1"),
    ]
    depth = indent + 1
    for i, link in enumerate(ARM_LINKS, start=1):
        p = "  " * depth
        lines += [
            f'{p}<body name="{prefix}link{i}" pos="0 0 {_f(link.offset)}">',
            f'{p}  <joint name="{prefix}joint{i}" type="hinge" axis="{AXES[link.axis]}" '
            f'range="{_f(link.q_min)} {_f(link.q_max)}"/>',
            f"{p}  " + _inertial(link.mass, link.com, link.radius, link.length),
            f"{p}  " + _capsule(f"{prefix}link{i}", link.length, link.radius,
                                "1 0.5 0.1 1" if i % 2 else "0.9 0.9 0.9 1"),
        ]
        depth += 1
    p = "  " * depth
    lines.append(f'{p}<site name="{prefix}ee" pos="0 0 {_f(FLANGE)}" size="0.01"/>')
    for d in range(depth - 1, indent - 1, -1):
        lines.append("  " * d + "</body>")
    return lines


def _arm_extras(prefix: str) -> tuple[list[str], list[str], list[str]]:
    """(``<exclude>`` lines, ``<motor>`` lines, ``<numeric>`` lines) of one arm."""
    excludes = [
        f'    <exclude body1="{prefix}link{i}" body2="{prefix}link{i + 1}"/>'
        for i in range(len(ARM_LINKS))
    ]
    motors = [
        f'    <motor name="{prefix}motor{i}" joint="{prefix}joint{i}" gear="1" '
        f'ctrlrange="{_f(-link.tau_max)} {_f(link.tau_max)}"/>'
        for i, link in enumerate(ARM_LINKS, start=1)
    ]
    numerics = [
        f'    <numeric name="velocity_limit/{prefix}joint{i}" data="{_f(link.v_max)}"/>'
        for i, link in enumerate(ARM_LINKS, start=1)
    ]
    return excludes, motors, numerics


def _document(model: str, bodies: list[str], excludes: list[str], motors: list[str],
              numerics: list[str]) -> str:
    head = [
        f'<mujoco model="{model}">',
        "  <!-- Generated by promplan/geometry/models/_generate.py: edit that, not this. -->",
        '  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>',
        '  <option timestep="0.001" integrator="implicitfast"/>',
        "  <custom>",
        *numerics,
        "  </custom>",
        "  <worldbody>",
        *bodies,
        "  </worldbody>",
        "  <contact>",
        *excludes,
        "  </contact>",
        "  <actuator>",
        *motors,
        "  </actuator>",
        "</mujoco>",
        "",
    ]
    return "\n".join(head)


def arm7_xml() -> str:
    """MJCF text of the 7-DoF arm (single root body ``link0`` at the world origin)."""
    excludes, motors, numerics = _arm_extras("")
    bodies = _arm_body("", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 2)
    return _document("arm7", bodies, excludes, motors, numerics)


TORSO_HEIGHT = 0.8
TORSO_RADIUS = 0.12
SHOULDER = (0.0, 0.1, 0.95)  # [m] left arm base in the torso frame (right: y mirrored)


def bimanual14_xml() -> str:
    """MJCF text of two 7-DoF arms on a fixed torso (single root body ``torso``).

    The left arm's base z axis points along +y, the right arm's along -y (rotations of
    -/+ 90 degrees about x), both at shoulder height ``SHOULDER[2]``.
    """
    c, s = math.cos(math.pi / 4.0), math.sin(math.pi / 4.0)
    left = _arm_body("left_", SHOULDER, (c, -s, 0.0, 0.0), 3)
    right = _arm_body("right_", (SHOULDER[0], -SHOULDER[1], SHOULDER[2]), (c, s, 0.0, 0.0), 3)
    bodies = [
        '    <body name="torso" pos="0 0 0">',
        "      " + _inertial(20.0, (0.0, 0.0, 0.5), 0.15, 1.0),
        "      " + _capsule("torso", TORSO_HEIGHT, TORSO_RADIUS, "0.3 0.3 0.35 1"),
        *left,
        *right,
        "    </body>",
    ]
    ex_l, mo_l, nu_l = _arm_extras("left_")
    ex_r, mo_r, nu_r = _arm_extras("right_")
    # Bodies welded to the world are one rigid group; it is adjacent to both first links.
    welded = ("torso", "left_link0", "right_link0")
    group = [(a, b) for i, a in enumerate(welded) for b in welded[i + 1:]]
    group += [
        (a, f"{side}_link1")
        for a in welded
        for side in ("left", "right")
        if a != f"{side}_link0"  # that pair is in the arm's own chain
    ]
    base = [f'    <exclude body1="{a}" body2="{b}"/>' for a, b in group]
    return _document("bimanual14", bodies, base + ex_l + ex_r, mo_l + mo_r, nu_l + nu_r)


def write_models(folder: Path | None = None) -> list[Path]:
    """Write ``arm7.xml`` and ``bimanual14.xml`` into ``folder`` (default: this package)."""
    out = Path(__file__).parent if folder is None else Path(folder)
    paths = []
    for name, text in (("arm7", arm7_xml()), ("bimanual14", bimanual14_xml())):
        path = out / f"{name}.xml"
        path.write_text(text)
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_models():
        print(written)
