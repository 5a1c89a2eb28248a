"""Property tests (hypothesis) over shapes, random SPD covariances and observations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from promplan.solvers.promp import Observation, ProMP

from .promp_helpers import design_rows, random_promp

SETTINGS = settings(max_examples=25, deadline=None)


@st.composite
def promp_and_observations(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    d = draw(st.integers(1, 4))
    nf = draw(st.integers(2, 8))
    reduced = draw(st.booleans())
    m = draw(st.integers(1, d * nf)) if reduced else None
    duration = draw(st.floats(0.2, 5.0))
    p = random_promp(rng, d, nf, m, duration)
    n_obs = draw(st.integers(1, 3))
    obs = []
    for _ in range(n_obs):
        k = draw(st.integers(1, d))
        dofs = tuple(int(j) for j in rng.permutation(d)[:k])
        noise = draw(st.sampled_from([None, 0.0, 1e-2, "matrix"]))
        if noise == "matrix":
            a = rng.standard_normal((k, k))
            noise = a @ a.T / k + 1e-3 * np.eye(k)
        obs.append(Observation(float(rng.uniform(0, 1)), rng.standard_normal(k), dofs=dofs,
                               derivative=int(rng.integers(0, 3)), noise=noise))
    return p, obs


def _stacked(p: ProMP, obs: list[Observation]):
    rows, ys, blocks = [], [], []
    for o in obs:
        h = design_rows(p.basis, p.n_dofs, o.phase, o.derivative, p.duration)[list(o.dofs)]
        rows.append(h)
        ys.append(o.value)
        blocks.append(o.noise_matrix())
    hw = np.vstack(rows)
    y = np.concatenate(ys)
    r = np.zeros((len(y), len(y)))
    i = 0
    for b in blocks:
        r[i:i + len(b), i:i + len(b)] = b
        i += len(b)
    return hw, y, r


@SETTINGS
@given(promp_and_observations())
def test_conditioning_equals_closed_form_in_weight_space(case) -> None:
    p, obs = case
    hw, y, r = _stacked(p, obs)
    om = np.eye(p.n_weights) if p.projection is None else p.projection
    b = np.zeros(p.n_weights) if p.offset is None else p.offset
    h = hw @ om
    s = h @ p.cov @ h.T + r
    # only test where the closed form is well posed (S well conditioned)
    if np.linalg.cond(s) > 1e8:
        return
    k = p.cov @ h.T @ np.linalg.inv(s)
    mu = p.mean + k @ (y - hw @ b - h @ p.mean)
    cov = p.cov - k @ h @ p.cov
    res = p.condition(obs)
    scale = 1.0 + np.abs(mu).max()
    np.testing.assert_allclose(res.promp.mean, mu, atol=1e-7 * scale)
    np.testing.assert_allclose(res.promp.cov, cov, atol=1e-7 * (1 + np.abs(p.cov).max()))
    # posterior PSD and the observed quantities' variance never grows
    assert np.linalg.eigvalsh(res.promp.cov).min() > -1e-8 * np.abs(p.cov).max()
    for o, resid in zip(obs, res.residuals, strict=True):
        pred = res.promp.mean_trajectory([o.phase], o.derivative)[0, list(o.dofs)]
        np.testing.assert_allclose(resid, o.value - pred, atol=1e-7 * scale)
        if o.noise is None or (isinstance(o.noise, float) and o.noise == 0.0):
            assert np.abs(resid).max() < 1e-8 * scale
        v0 = p.var_trajectory([o.phase], o.derivative, include_noise=False)[0, list(o.dofs)]
        v1 = res.promp.var_trajectory([o.phase], o.derivative,
                                      include_noise=False)[0, list(o.dofs)]
        assert np.all(v1 <= v0 * (1 + 1e-8) + 1e-10)


@SETTINGS
@given(promp_and_observations(), st.integers(1, 30))
def test_trajectory_moments_equal_full_gaussian_and_round_trip(case, n_phases: int) -> None:
    p, _ = case
    x = np.linspace(0, 1, n_phases)
    full = ProMP(p.basis, p.n_dofs, p.weight_mean(), p.weight_cov(), p.noise_cov,
                 duration=p.duration)
    for r in (0, 1):
        np.testing.assert_allclose(p.mean_trajectory(x, r), full.mean_trajectory(x, r),
                                   atol=1e-9 * (1 + np.abs(full.mean_trajectory(x, r)).max()))
        c = full.cov_trajectory(x, r)
        np.testing.assert_allclose(p.cov_trajectory(x, r), c, atol=1e-9 * (1 + np.abs(c).max()))
        np.testing.assert_allclose(np.diagonal(c, axis1=1, axis2=2), full.var_trajectory(x, r),
                                   atol=1e-9 * (1 + np.abs(c).max()))
    q = ProMP.from_dict(p.to_dict())
    np.testing.assert_array_equal(q.mean_trajectory(x), p.mean_trajectory(x))
    s = p.sample(4, x, np.random.default_rng(0))
    assert s.shape == (4, n_phases, p.n_dofs) and np.isfinite(s).all()
