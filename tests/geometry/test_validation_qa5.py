"""QA 5b findings on the validation's boundary: the ``scene`` argument's type."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.geometry.robot import load_robot
from promplan.geometry.scene import Obstacle, Scene
from promplan.geometry.validation import (
    build_simulation_model,
    spec_from_robot_and_scene,
    validate_trajectory,
)


@pytest.fixture(scope="module")
def arm() -> object:
    return load_robot("arm7")


@pytest.mark.parametrize("bad", [[1, 2], "scene.json", Path("scene.json"), 3.0,
                                 (Obstacle.sphere("s", 0.1),)])
def test_a_scene_that_is_no_scene_dict_or_none_is_refused(arm, bad) -> None:
    for call in (lambda: validate_trajectory(arm, bad, np.zeros((2, 7)), 1.0),
                 lambda: build_simulation_model(arm, bad),
                 lambda: spec_from_robot_and_scene(arm, bad)):
        with pytest.raises(InvalidInputError) as err:
            call()
        assert err.value.argument == "scene"
        assert "Scene" in err.value.expected and "None" in err.value.expected
        assert type(bad).__name__ in err.value.got


def test_a_scene_dict_and_a_scene_validate_alike(arm) -> None:
    scene = Scene((Obstacle.sphere("ball", 0.05, np.array([[1, 0, 0, 0.6], [0, 1, 0, 0],
                                                           [0, 0, 1, 0.9], [0, 0, 0, 1.0]])),))
    Q = np.zeros((2, 7))
    a = validate_trajectory(arm, scene, Q, 0.05, keep_trace=False)
    b = validate_trajectory(arm, scene.to_dict(), Q, 0.05, keep_trace=False)
    assert a.success and b.success
    assert [c.obstacle for c in a.clearances] == [c.obstacle for c in b.clearances] != []
