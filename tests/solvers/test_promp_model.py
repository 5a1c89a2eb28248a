from __future__ import annotations

import json

import numpy as np
import pytest

from promplan import InvalidInputError, PromplanError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.promp import Observation, ProMP

from .promp_helpers import design_rows, random_promp, random_spd


def closed_form(mean, cov, H, y, R):
    """math.md: S = H Sigma H^T + R, K = Sigma H^T S^-1 (explicit inverse, reference only)."""
    S = H @ cov @ H.T + R
    K = cov @ H.T @ np.linalg.inv(S)
    return mean + K @ (y - H @ mean), cov - K @ H @ cov


def test_condition_matches_closed_form_position_and_velocity() -> None:
    rng = np.random.default_rng(1)
    p = random_promp(rng, n_dofs=3, n_basis=6, duration=2.0)
    noise = random_spd(rng, 3, 0.01)
    obs = [Observation(0.3, [0.1, -0.2, 0.4], noise=noise),
           Observation(0.7, [1.0, -0.5], dofs=(2, 0), derivative=1, noise=0.02)]
    H = np.vstack([design_rows(p.basis, 3, 0.3),
                   design_rows(p.basis, 3, 0.7, 1, 2.0)[[2, 0]]])
    R = np.zeros((5, 5))
    R[:3, :3] = noise
    R[3:, 3:] = 0.02 * np.eye(2)
    y = np.array([0.1, -0.2, 0.4, 1.0, -0.5])
    mu, cov = closed_form(p.mean, p.cov, H, y, R)
    res = p.condition(obs)
    np.testing.assert_allclose(res.promp.mean, mu, atol=1e-10)
    np.testing.assert_allclose(res.promp.cov, cov, atol=1e-10)
    np.testing.assert_allclose(np.concatenate(res.residuals), y - H @ mu, atol=1e-10)
    assert res.jitter == 0.0


def test_exact_conditioning_hits_values_and_velocity_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    T = 3.0
    p = random_promp(rng, n_dofs=2, n_basis=8, duration=T)
    obs = [Observation(0.0, [0.5, -1.0]), Observation(0.5, [2.0], dofs=(1,), derivative=1),
           Observation(1.0, [3.0, 1.0])]
    q = p.condition(obs).promp
    np.testing.assert_allclose(q.mean_trajectory([0.0, 1.0]), [[0.5, -1.0], [3.0, 1.0]],
                               atol=1e-8)
    np.testing.assert_allclose(q.mean_trajectory([0.5], derivative=1)[0, 1], 2.0, atol=1e-8)
    h = 1e-5
    y = q.mean_trajectory([0.5 - h, 0.5 + h])
    fd = (y[1] - y[0]) / (2 * h * T)  # d/dt = (1/T) d/dx
    np.testing.assert_allclose(fd[1], 2.0, atol=1e-5)
    # acceleration as the derivative of the velocity
    v = q.mean_trajectory([0.3 - h, 0.3 + h], derivative=1)
    np.testing.assert_allclose(q.mean_trajectory([0.3], 2)[0], (v[1] - v[0]) / (2 * h * T),
                               rtol=1e-5, atol=1e-6)
    # the trajectory variance vanishes where conditioned exactly
    assert q.var_trajectory([0.0, 1.0], include_noise=False).max() < 1e-8


def test_conditioning_never_mutates_and_results_are_read_only() -> None:
    rng = np.random.default_rng(3)
    p = random_promp(rng)
    mean0, cov0 = p.mean.copy(), p.cov.copy()
    q = p.condition(Observation(0.4, np.ones(3))).promp
    np.testing.assert_array_equal(p.mean, mean0)
    np.testing.assert_array_equal(p.cov, cov0)
    assert q is not p
    with pytest.raises(ValueError, match="read-only"):
        q.mean[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        p.weight_cov()[0, 0] = 1.0


def test_trajectory_cov_and_var_match_dense_design() -> None:
    rng = np.random.default_rng(4)
    p = random_promp(rng, n_dofs=3, n_basis=5, duration=1.5)
    x = np.array([0.0, 0.2, 0.65, 1.0])
    for r in (0, 1, 2):
        H = p.design(x, r)
        mean = (H @ p.mean).reshape(len(x), 3)
        np.testing.assert_allclose(p.mean_trajectory(x, r), mean, atol=1e-10)
        cov = np.stack([H[3 * k:3 * k + 3] @ p.cov @ H[3 * k:3 * k + 3].T for k in range(4)])
        np.testing.assert_allclose(p.cov_trajectory(x, r, include_noise=False), cov,
                                   atol=1e-10)
        var = np.diagonal(cov, axis1=1, axis2=2)
        np.testing.assert_allclose(p.var_trajectory(x, r, include_noise=False), var,
                                   atol=1e-10)
    np.testing.assert_allclose(p.cov_trajectory(x) - p.cov_trajectory(x, include_noise=False),
                               np.broadcast_to(p.noise_cov, (4, 3, 3)), atol=1e-14)
    np.testing.assert_allclose(p.std_trajectory(x) ** 2, p.var_trajectory(x), atol=1e-12)


def test_sample_moments_converge_to_model() -> None:
    rng = np.random.default_rng(5)
    p = random_promp(rng, n_dofs=2, n_basis=5, noise=0.05)
    x = np.array([0.1, 0.5, 0.9])
    n = 40000
    s = p.sample(n, x, np.random.default_rng(6), include_noise=True)
    assert s.shape == (n, 3, 2)
    mean, cov = p.mean_trajectory(x), p.cov_trajectory(x)
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    assert np.all(np.abs(s.mean(0) - mean) < 5 * sd / np.sqrt(n))
    emp = np.einsum("ski,skj->kij", s - s.mean(0), s - s.mean(0)) / (n - 1)
    np.testing.assert_allclose(emp, cov, atol=0.05 * np.abs(cov).max())
    # parameters
    v = p.sample_params(n, np.random.default_rng(7))
    np.testing.assert_allclose(np.cov(v.T), p.cov, atol=0.05 * np.abs(p.cov).max())
    # seeded: same generator state, same draw
    a = p.sample(3, x, np.random.default_rng(8))
    b = p.sample(3, x, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("reduced", [False, True])
@pytest.mark.parametrize("n_phases", [0, 1, 4])
@pytest.mark.parametrize("derivative", [0, 1])
@pytest.mark.parametrize("include_noise", [False, True])
def test_zero_samples_and_zero_phases_give_empty_arrays(reduced: bool, n_phases: int,
                                                        derivative: int,
                                                        include_noise: bool) -> None:
    p = random_promp(np.random.default_rng(9), n_dofs=2, n_basis=5,
                     n_params=3 if reduced else None)
    x = np.linspace(0.0, 1.0, n_phases)
    kw = {"derivative": derivative, "include_noise": include_noise}
    out = p.sample(0, x, np.random.default_rng(0), **kw)
    assert out.shape == (0, n_phases, 2) and out.dtype == np.float64
    assert p.sample_params(0, np.random.default_rng(0)).shape == (0, p.n_params)
    assert p.sample(3, x, np.random.default_rng(0), **kw).shape == (3, n_phases, 2)
    with pytest.raises(InvalidInputError, match="n_samples"):
        p.sample(-1, x, np.random.default_rng(0))


def test_projected_promp_equals_equivalent_full_gaussian() -> None:
    rng = np.random.default_rng(9)
    red = random_promp(rng, n_dofs=3, n_basis=6, n_params=7, duration=2.0)
    om, b = red.projection, red.offset
    full = ProMP(red.basis, 3, om @ red.mean + b, om @ red.cov @ om.T, red.noise_cov,
                 duration=2.0)
    assert red.n_params == 7 and red.n_weights == 18
    np.testing.assert_allclose(red.weight_mean(), full.mean, atol=1e-12)
    np.testing.assert_allclose(red.weight_cov(), full.cov, atol=1e-10)
    x = np.linspace(0, 1, 9)
    for r in (0, 1):
        np.testing.assert_allclose(red.mean_trajectory(x, r), full.mean_trajectory(x, r),
                                   atol=1e-10)
        np.testing.assert_allclose(red.cov_trajectory(x, r), full.cov_trajectory(x, r),
                                   atol=1e-9)
        np.testing.assert_allclose(red.std_trajectory(x, r), full.std_trajectory(x, r),
                                   atol=1e-9)
    # design excludes the offset: design @ mean + H_w b = mean trajectory
    Hw = full.design(x)
    np.testing.assert_allclose(red.design(x) @ red.mean + Hw @ b,
                               red.mean_trajectory(x).ravel(), atol=1e-10)
    # conditioning commutes with the linear map (noisy observations)
    obs = [Observation(0.25, [0.3, 0.1, -0.2], noise=1e-2),
           Observation(0.8, [0.5], dofs=(1,), derivative=1, noise=1e-2)]
    rr, rf = red.condition(obs), full.condition(obs)
    np.testing.assert_allclose(rr.promp.mean_trajectory(x), rf.promp.mean_trajectory(x),
                               atol=1e-8)
    np.testing.assert_allclose(rr.promp.cov_trajectory(x), rf.promp.cov_trajectory(x),
                               atol=1e-8)
    for a, c in zip(rr.residuals, rf.residuals, strict=True):
        np.testing.assert_allclose(a, c, atol=1e-8)
    assert rr.promp.projection is red.projection
    # samples of the reduced ProMP have the full model's moments
    s = red.sample(20000, x[[2, 6]], np.random.default_rng(10))
    np.testing.assert_allclose(s.mean(0), full.mean_trajectory(x[[2, 6]]),
                               atol=5 * full.std_trajectory(x[[2, 6]]).max() / np.sqrt(2e4))


def test_exact_conditioning_through_projection_hits_value() -> None:
    rng = np.random.default_rng(11)
    red = random_promp(rng, n_dofs=2, n_basis=6, n_params=5)
    res = red.condition([Observation(0.5, [1.0, -1.0]), Observation(0.9, [2.0], dofs=(0,))])
    np.testing.assert_allclose(res.promp.mean_trajectory([0.5])[0], [1.0, -1.0], atol=1e-8)
    np.testing.assert_allclose(res.promp.mean_trajectory([0.9])[0, 0], 2.0, atol=1e-8)
    assert max(np.abs(r).max() for r in res.residuals) < 1e-8


def test_serialisation_round_trip_through_json() -> None:
    rng = np.random.default_rng(12)
    for p in (random_promp(rng, duration=2.5), random_promp(rng, n_params=4)):
        text = json.dumps(p.to_dict())
        q = ProMP.from_dict(json.loads(text))
        for name in ("mean", "cov", "noise_cov"):
            np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
        assert q.duration == p.duration and q.n_dofs == p.n_dofs
        assert (q.projection is None) == (p.projection is None)
        x = np.linspace(0, 1, 5)
        np.testing.assert_array_equal(q.mean_trajectory(x), p.mean_trajectory(x))
    with pytest.raises(InvalidInputError, match="data"):
        ProMP.from_dict({"type": "promplan.promp", "n_dofs": 2})
    with pytest.raises(InvalidInputError, match=r"data\.type"):
        ProMP.from_dict({**p.to_dict(), "type": "something"})
    bad = p.to_dict()
    bad["mean"] = bad["mean"][:-1]
    with pytest.raises(InvalidInputError, match="mean"):
        ProMP.from_dict(bad)


def test_observation_round_trip() -> None:
    o = Observation(0.2, [1.0, 2.0], dofs=(3, 1), derivative=1, noise=[[0.1, 0], [0, 0.2]])
    q = Observation.from_dict(json.loads(json.dumps(o.to_dict())))
    assert q.dofs == (3, 1) and q.derivative == 1
    np.testing.assert_array_equal(q.noise_matrix(), o.noise_matrix())


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"phase": 1.5, "value": [1.0]}, "phase"),
        ({"phase": -0.1, "value": [1.0]}, "phase"),
        ({"phase": float("nan"), "value": [1.0]}, "phase"),
        ({"phase": 0.5, "value": [np.nan]}, "value"),
        ({"phase": 0.5, "value": [np.inf, 1.0]}, "value"),
        ({"phase": 0.5, "value": []}, "value"),
        ({"phase": 0.5, "value": [1.0], "noise": -1.0}, "noise"),
        ({"phase": 0.5, "value": [1.0, 2.0], "noise": [[1.0, 0.0], [0.0, -1.0]]}, "noise"),
        ({"phase": 0.5, "value": [1.0, 2.0], "noise": np.eye(3)}, "noise"),
        ({"phase": 0.5, "value": [1.0, 2.0], "dofs": (0,)}, "value"),
        ({"phase": 0.5, "value": [1.0, 2.0], "dofs": (1, 1)}, "dofs"),
        ({"phase": 0.5, "value": [1.0], "dofs": (-1,)}, "dofs"),
        ({"phase": 0.5, "value": [1.0], "derivative": 3}, "derivative"),
    ],
)
def test_bad_observation_is_rejected(kwargs: dict, field: str) -> None:
    with pytest.raises(InvalidInputError, match=field):
        Observation(**kwargs)


def test_bad_conditioning_and_query_input() -> None:
    rng = np.random.default_rng(13)
    p = random_promp(rng, n_dofs=3)
    with pytest.raises(InvalidInputError, match="dofs"):
        p.condition(Observation(0.5, [1.0], dofs=(3,)))
    with pytest.raises(InvalidInputError, match="value"):
        p.condition(Observation(0.5, [1.0, 2.0]))
    with pytest.raises(InvalidInputError, match="observations"):
        p.condition([])
    with pytest.raises(InvalidInputError, match="observations"):
        p.condition([Observation(0.5, np.ones(3)), "not an observation"])  # type: ignore[list-item]
    with pytest.raises(InvalidInputError, match="phase"):
        p.mean_trajectory([0.0, 1.2])
    with pytest.raises(InvalidInputError, match="phase"):
        p.cov_trajectory([np.nan])
    with pytest.raises(InvalidInputError, match="derivative"):
        p.mean_trajectory([0.5], derivative=3)
    with pytest.raises(InvalidInputError, match="rng"):
        p.sample(3, [0.5], np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="n_samples"):
        p.sample_params(-1, np.random.default_rng(0))


def test_bad_construction_is_rejected() -> None:
    b = GaussianBasis(4)
    good = {"basis": b, "n_dofs": 2, "mean": np.zeros(8), "cov": np.eye(8),
            "noise_cov": np.eye(2)}
    ProMP(**good)
    cases = [
        ({"mean": np.zeros(7)}, "mean"),
        ({"cov": np.eye(7)}, "cov"),
        ({"cov": np.eye(8) + np.triu(np.ones((8, 8)), 1)}, "cov"),
        ({"cov": -np.eye(8)}, "cov"),
        ({"noise_cov": np.eye(3)}, "noise_cov"),
        ({"noise_cov": -np.eye(2)}, "noise_cov"),
        ({"mean": np.full(8, np.nan)}, "mean"),
        ({"n_dofs": 0}, "n_dofs"),
        ({"duration": 0.0}, "duration"),
        ({"projection": np.zeros((7, 3))}, "projection"),
        ({"offset": np.zeros(3)}, "offset"),
        ({"basis": "gaussian"}, "basis"),
    ]
    for change, field in cases:
        with pytest.raises(InvalidInputError, match=field):
            ProMP(**{**good, **change})
    # with_params validates too
    with pytest.raises(PromplanError, match="cov"):
        ProMP(**good).with_params(np.zeros(8), np.eye(9))


def test_long_trajectories_are_chunked_consistently() -> None:
    p = random_promp(np.random.default_rng(14), n_dofs=2, n_basis=5)
    x = np.linspace(0, 1, 700)
    idx = [0, 255, 256, 511, 699]
    np.testing.assert_allclose(p.cov_trajectory(x)[idx], p.cov_trajectory(x[idx]), atol=1e-12)


def test_a_fully_observed_posterior_round_trips_and_has_no_negative_variance() -> None:
    """Conditioning on as many exact scalars as weights leaves a covariance that is
    round-off throughout: its variances are clipped at 0, so the record loads back."""
    from promplan.solvers.promp import Observation, ProMP, fit_promp

    t = np.linspace(0, 1, 30)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], axis=1)
             for k in range(5)]
    prior = fit_promp(demos, 6).promp
    obs = [Observation(float(p), np.array([0.1, 0.2])) for p in np.linspace(0, 1, 6)]
    post = prior.condition(obs).promp
    assert np.diag(post.cov).min() >= 0.0
    back = ProMP.from_dict(post.to_dict())
    np.testing.assert_array_equal(back.cov, post.cov)
