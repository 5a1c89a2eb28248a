"""A point path through a circle: which side it passes on (QA finding 9). The
linearisation pushes the steps inside to the side the path lies on; when a wall closes
that side, the SQP compares both sides (least-norm plans of the linearisation) and
keeps the clearly better one instead of wandering (objective 950 times IPOPT's when a
wall was relaxed, or "not_converged" after the restoration change)."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.solvers.constrained import (
    ConstrainedProblem,
    PointClearance,
    Wall,
    condition_constrained,
)
from promplan.solvers.constrained.ipopt import solve_ipopt
from promplan.solvers.constrained.limits import wall_blocks
from promplan.solvers.constrained.problem import whitening_factor
from promplan.solvers.constrained.scenarios import frank_2d

PHASE = np.linspace(0, 1, 101)


@pytest.mark.parametrize("top", [0.1, 0.2])
@pytest.mark.parametrize("dy", [0.0, -0.02, -0.1])
def test_path_through_a_circle_under_a_ceiling(dy: float, top: float) -> None:
    """Circle (r 0.3, d_safe 0.05) at or just below the prior's mean path, a ceiling
    ``y <= c_y + top`` that closes the upper side: the plan passes below, at the
    objective of an independent solver (IPOPT from a start below the circle)."""
    s = frank_2d(1)
    p = s.promp
    c = p.mean_trajectory([0.5])[0] + np.array([0.0, dy])
    clear = PointClearance(p, c[None], [0.3], PHASE, d_safe=0.05)
    walls = [Wall(np.array([0.0, 1.0]), float(c[1] + top), "ceiling")]
    r = condition_constrained(p, clearance=clear, walls=walls, steps=101)
    assert r.status == "solved", r.message
    y = r.promp.mean_trajectory(PHASE)
    assert (np.linalg.norm(y - c, axis=1) - 0.3).min() >= 0.05 - 1e-6
    assert y[:, 1].max() <= c[1] + top + 1e-6
    assert y[50, 1] < c[1]  # below
    # IPOPT started below the circle (the prior path shifted down by 0.5).
    prob = ConstrainedProblem(np.array(p.mean), whitening_factor(p.cov),
                              tuple(wall_blocks(p, tuple(walls), PHASE)), (clear,))
    H = p.design(PHASE, 0)
    shift = np.tile([0.0, -0.5], PHASE.size)
    z0 = prob.whitened_from_params(p.mean + np.linalg.lstsq(H, shift, rcond=None)[0])
    ip = solve_ipopt(prob, z0=z0)
    assert ip.status == "solved"
    assert r.objective <= float(ip.z @ ip.z) * (1 + 1e-5)


def test_relaxing_a_wall_does_not_make_the_plan_worse() -> None:
    """QA: top 0.1 gave 5.279, top 0.2 gave 5029.4 (both "solved")."""
    s = frank_2d(1)
    p = s.promp
    c = p.mean_trajectory([0.5])[0] - np.array([0.0, 0.02])
    clear = PointClearance(p, c[None], [0.3], PHASE, d_safe=0.05)
    obj = []
    for top in (0.1, 0.2, 0.3):
        walls = [Wall(np.array([0.0, 1.0]), float(c[1] + top), "ceiling")]
        r = condition_constrained(p, clearance=clear, walls=walls, steps=101)
        assert r.status == "solved", r.message
        obj.append(r.objective)
    assert obj[1] <= obj[0] * (1 + 1e-6) and obj[2] <= obj[1] * (1 + 1e-6)


def test_with_sides_flips_only_the_inside_rows() -> None:
    s = frank_2d(1)
    p = s.promp
    c = p.mean_trajectory([0.5])[0] - np.array([0.0, 0.02])
    clear = PointClearance(p, np.vstack([c, c + np.array([0.0, 5.0])]), [0.3, 0.3], PHASE)
    v = np.array(p.mean)
    assert list(clear.inside_obstacles(v)) == [0]
    flipped = clear.with_sides(np.array([True, False]))
    a, b = clear.evaluate(v), flipped.evaluate(v)
    inside = a.values < 0
    assert inside.any() and not clear.flipped.any()
    np.testing.assert_allclose(a.values[~inside], b.values[~inside])
    np.testing.assert_allclose(a.jacobian[inside], -b.jacobian[inside])
