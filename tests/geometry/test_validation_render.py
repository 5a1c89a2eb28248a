"""Pictures of a validation: headless MuJoCo frames and the planned-vs-executed plot."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import (
    RenderError,
    plot_tracking,
    render_frames,
    validate_trajectory,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def report_and_scene() -> tuple[object, object, Scene]:
    robot = load_robot("arm7")
    s = np.linspace(0.0, 1.0, 21)[:, None]
    qa = np.array([0.0, 0.3, 0.0, -1.5, 0.0, 1.2, 0.0])
    qb = np.array([1.0, -0.3, 0.5, -1.0, 0.5, 0.6, 1.0])
    Q = qa + (qb - qa) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    T = np.eye(4)
    T[:3, 3] = [0.4, 0.4, 0.5]
    scene = Scene((Obstacle.sphere("ball", 0.1, T), Obstacle.halfspace("floor")))
    return robot, validate_trajectory(robot, scene, Q, 0.5), scene


def test_render_frames_writes_valid_pngs(report_and_scene, tmp_path) -> None:
    robot, report, scene = report_and_scene
    try:
        paths = render_frames(robot, scene, report, tmp_path / "frames", n_frames=3,
                              width=160, height=120)
    except RenderError as exc:  # only when no OpenGL backend works on this machine
        pytest.skip(f"no headless OpenGL backend (EGL/OSMesa) works here: {exc}")
    assert [p.name for p in paths] == ["frame_000.png", "frame_001.png", "frame_002.png"]
    images = []
    for p in paths:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
        img = imread(p)
        assert img.shape[:2] == (120, 160)
        assert img[..., :3].std() > 0.02  # not a blank picture
        images.append(img)
    assert not np.array_equal(images[0], images[-1])  # the arm moved


def test_render_an_array_of_configurations(report_and_scene, tmp_path) -> None:
    robot, _, _ = report_and_scene
    try:
        paths = render_frames(robot, None, np.zeros((1, 7)), tmp_path, n_frames=5,
                              width=64, height=48, prefix="still")
    except RenderError as exc:
        pytest.skip(f"no headless OpenGL backend (EGL/OSMesa) works here: {exc}")
    assert [p.name for p in paths] == ["still_000.png"]


def test_plot_tracking_writes_a_png(report_and_scene, tmp_path) -> None:
    robot, report, _ = report_and_scene
    path = plot_tracking(report, tmp_path / "plots" / "tracking.png", q_min=robot.q_min,
                         q_max=robot.q_max)
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    img = imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 400


def test_no_working_backend_is_a_clear_error(report_and_scene, tmp_path, monkeypatch) -> None:
    from promplan.geometry.validation import render

    tried = []

    def broken(name: str) -> object:
        tried.append(name)
        raise ImportError(f"no {name} here")

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render.importlib, "import_module", broken)
    robot, report, scene = report_and_scene
    with pytest.raises(RenderError) as err:
        render_frames(robot, scene, report, tmp_path, n_frames=1)
    assert tried == ["mujoco.egl", "mujoco.osmesa"]
    message = str(err.value)
    assert "egl: ImportError: no mujoco.egl here" in message
    assert "osmesa: ImportError" in message and "MUJOCO_GL" in message


def test_missing_trace_or_frames_are_input_errors(report_and_scene, tmp_path) -> None:
    """A report validated with keep_trace=False is the caller's mistake (InvalidInputError,
    as plot_tracking says), not a backend failure (SolverError/RenderError)."""
    import dataclasses

    from promplan.errors import InvalidInputError

    robot, report, scene = report_and_scene
    bare = dataclasses.replace(report, trace=None)
    for picture in (lambda: render_frames(robot, scene, bare, tmp_path, n_frames=1),
                    lambda: plot_tracking(bare, tmp_path / "p.png")):
        with pytest.raises(InvalidInputError, match="keep_trace=True") as err:
            picture()
        assert not isinstance(err.value, RenderError)
    with pytest.raises(InvalidInputError, match="finite configuration") as err:
        render_frames(robot, scene, np.full((3, 7), np.nan), tmp_path)
    assert err.value.argument == "trajectory"
    with pytest.raises(InvalidInputError, match="not a bool"):
        render_frames(robot, scene, report, tmp_path, azimuth=True)
    with pytest.raises(InvalidInputError, match="not bools"):
        render_frames(robot, scene, np.zeros((2, 7), dtype=bool), tmp_path)
