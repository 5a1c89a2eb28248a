"""Headless pictures of a plan: robot configurations in the scene rendered to PNG files.

Rendering needs an OpenGL context without a display. The backend is the one named by
``MUJOCO_GL`` (``egl``, ``osmesa`` or ``glfw``) or, when unset, EGL (works on the CPU
with Mesa's llvmpipe) and then OSMesa; if none can create a context,
:class:`RenderError` lists what each backend said and how to fix it. The context is
created here (not through ``mujoco.Renderer``, whose backend is fixed when ``mujoco`` is
imported), so the fallback works even when ``MUJOCO_GL`` was unset at import time.
Note that PyOpenGL binds one platform per process: after EGL was imported but failed,
OSMesa can only be used from a fresh process started with ``MUJOCO_GL=osmesa``.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from promplan.errors import InvalidInputError, SolverError
from promplan.geometry.robot import Robot
from promplan.geometry.scene import Scene
from promplan.geometry.validation.arguments import check_real, check_real_array
from promplan.geometry.validation.scene_model import (
    OBSTACLE_PREFIX,
    spec_from_robot_and_scene,
)
from promplan.validation import check_int

__all__ = ["GL_BACKENDS", "RenderError", "render_frames", "save_png"]

GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
"""Headless backends tried in order when ``MUJOCO_GL`` does not name one."""


class RenderError(SolverError):
    """No OpenGL backend could render (the message lists each backend's failure)."""


def _open_gl_context(width: int, height: int) -> tuple[Any, str]:
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    candidates = (requested,) if requested in (*GL_BACKENDS, "glfw") else GL_BACKENDS
    failures = []
    for name in candidates:
        try:
            module = importlib.import_module(f"mujoco.{name}")
            context = module.GLContext(width, height)
            context.make_current()
        except Exception as exc:  # backends fail with ImportError, OSError, EGL/GL errors
            failures.append(f"{name}: {type(exc).__name__}: {exc}")
            continue
        return context, name
    raise RenderError(
        "no OpenGL backend could create a headless context ("
        + "; ".join(failures)
        + "). Install EGL (e.g. libegl1 with Mesa) or OSMesa (libosmesa6), or start Python "
        "with MUJOCO_GL set to a backend that works here (egl, osmesa, glfw with a display)"
    )


def save_png(path: str | Path, image: npt.NDArray[np.uint8]) -> Path:
    """Write an ``(H, W, 3)`` uint8 RGB image as PNG; returns the path."""
    from matplotlib.image import imsave

    target = Path(path)
    imsave(target, np.ascontiguousarray(image), format="png")
    return target


def _configurations(trajectory: Any, n: int) -> Any:
    """(M, n) finite configurations of an array, a report or a trace (rows after a
    divergence, NaN, dropped)."""
    trace = getattr(trajectory, "trace", trajectory)
    if trace is None:
        raise InvalidInputError("trajectory", "a report validated with keep_trace=True (or "
                                "a SimulationTrace or an (M, n) array)",
                                "a report without trace")
    Q = check_real_array("trajectory", getattr(trace, "q", trajectory), (None, n),
                         finite=False)
    Q = Q[np.all(np.isfinite(Q), axis=1)]
    if len(Q) == 0:
        raise InvalidInputError("trajectory", "at least one finite configuration",
                                "none (empty, or NaN throughout)")
    return Q


def _picture_model(robot: Robot, scene: Scene | None, width: int, height: int
                   ) -> tuple[Any, npt.NDArray[np.int64]]:
    """Robot + scene with a key light, finite floor tiles and a big enough offscreen buffer."""
    spec, _ = spec_from_robot_and_scene(robot, scene)
    light = spec.worldbody.add_light()
    light.name = f"{OBSTACLE_PREFIX}key_light"
    light.pos = [1.0, -1.0, 3.0]
    light.dir = [-0.3, 0.3, -1.0]
    for geom in spec.worldbody.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            geom.size = [2.0, 2.0, 0.1]  # rendering extent only: planes collide infinitely
    spec.visual.global_.offwidth = max(width, int(spec.visual.global_.offwidth))
    spec.visual.global_.offheight = max(height, int(spec.visual.global_.offheight))
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    try:
        m = spec.compile()
    except ValueError as exc:
        raise SolverError(f"MuJoCo could not compile the picture model: {exc}") from exc
    qpos_index = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
                           for j in robot.joint_names], dtype=np.int64)
    return m, qpos_index


def render_frames(
    robot: Robot,
    scene: Scene | None,
    trajectory: Any,
    out_dir: str | Path,
    *,
    n_frames: int = 8,
    width: int = 320,
    height: int = 240,
    azimuth: float = 135.0,
    elevation: float = -25.0,
    distance: float | None = None,
    lookat: Any = None,
    prefix: str = "frame",
) -> tuple[Path, ...]:
    """Render ``n_frames`` evenly spaced configurations of a trajectory to PNG files.

    Parameters
    ----------
    robot : Robot
        With an MJCF model.
    scene : Scene or None
        Obstacles drawn with the robot.
    trajectory : (M, n) [rad] array, ValidationReport or SimulationTrace
        Configurations; for a report or trace, the executed ones.
    out_dir : str or Path
        Created if missing; files ``{prefix}_{i:03d}.png``.
    n_frames : int
        Number of pictures (at most M), first and last configuration included.
    width, height : int
        Image size [pixels].
    azimuth, elevation : float
        Camera angles [deg].
    distance : float, optional
        Camera distance [m] (default: 2.2 times the model's extent).
    lookat : (3,) [m], optional
        Point looked at (default: the robot's centre at the first frame).

    Returns
    -------
    tuple of Path
        The files written, in time order.

    Raises
    ------
    InvalidInputError
        A report without trace (validate with ``keep_trace=True``), no finite
        configuration, bad sizes or camera values.
    RenderError
        No OpenGL backend works on this machine.
    """
    n_frames = check_int("n_frames", n_frames, low=1)
    width = check_int("width", width, low=16, high=4096)
    height = check_int("height", height, low=16, high=4096)
    Q = _configurations(trajectory, len(robot.joint_names))
    rows = np.unique(np.linspace(0, len(Q) - 1, min(n_frames, len(Q))).round().astype(int))
    m, qpos_index = _picture_model(robot, scene, width, height)
    d = mujoco.MjData(m)
    d.qpos[qpos_index] = Q[0]
    mujoco.mj_forward(m, d)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.azimuth = check_real("azimuth", azimuth)
    camera.elevation = check_real("elevation", elevation)
    centre = d.xpos[1:].mean(axis=0) if m.nbody > 1 else m.stat.center
    camera.lookat[:] = centre if lookat is None else check_real_array("lookat", lookat, (3,))
    camera.distance = (2.2 * float(m.stat.extent) if distance is None
                       else check_real("distance", distance, 0.0, low_open=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    context, _ = _open_gl_context(width, height)
    try:
        mjr = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, mjr)
        vscene = mujoco.MjvScene(m, maxgeom=max(1000, 4 * m.ngeom))
        option = mujoco.MjvOption()
        viewport = mujoco.MjrRect(0, 0, width, height)
        rgb = np.zeros((height, width, 3), dtype=np.uint8)
        paths = []
        for i, row in enumerate(rows):
            d.qpos[qpos_index] = Q[row]
            mujoco.mj_kinematics(m, d)
            mujoco.mjv_updateScene(m, d, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL,
                                   vscene)
            mujoco.mjr_render(viewport, vscene, mjr)
            mujoco.mjr_readPixels(rgb, None, viewport, mjr)
            paths.append(save_png(out / f"{prefix}_{i:03d}.png", np.flipud(rgb)))
        mjr.free()
    finally:
        context.free()
    return tuple(paths)
