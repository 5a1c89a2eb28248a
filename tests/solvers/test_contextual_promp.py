from __future__ import annotations

import json

import numpy as np
import pytest

from promplan import InvalidInputError
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.contextual_promp import ContextualProMP, fit_contextual_promp
from promplan.solvers.promp import ProMP

from .promp_helpers import random_spd


def linear_context_demos(rng: np.random.Generator, n: int = 60):
    """Demos whose weights depend linearly on a 2-D context: w = a + B s + noise."""
    basis = GaussianBasis(6)
    a = rng.standard_normal(12)
    b = rng.standard_normal((12, 2))
    s = rng.uniform(-1, 1, size=(n, 2))
    w = a + s @ b.T + 0.01 * rng.standard_normal((n, 12))
    x = np.linspace(0, 1, 40)
    g = basis(x)
    demos = np.stack([g @ wj.reshape(2, 6).T for wj in w])
    return basis, a, b, s, demos, x


def test_conditioning_on_a_context_recovers_the_linear_map() -> None:
    rng = np.random.default_rng(0)
    basis, a, b, s, demos, x = linear_context_demos(rng)
    res = fit_contextual_promp(demos, s, basis=basis)
    m = res.model
    assert m.n_context == 2 and res.contexts.shape == (60, 2)
    np.testing.assert_allclose(m.gain(), b, atol=0.02)
    for ctx in ([0.3, -0.5], [0.0, 0.9]):
        p = m.condition_context(ctx)
        assert isinstance(p, ProMP)
        np.testing.assert_allclose(p.mean, a + b @ np.asarray(ctx), atol=0.02)
        truth = basis(x) @ (a + b @ np.asarray(ctx)).reshape(2, 6).T
        np.testing.assert_allclose(p.mean_trajectory(x), truth, atol=0.03)
        # the conditional spread is the residual spread, far below the marginal one
        assert p.std_trajectory(x, include_noise=False).max() < 0.1 * m.promp.std_trajectory(
            x, include_noise=False).max()


def test_condition_context_matches_gaussian_closed_form() -> None:
    rng = np.random.default_rng(1)
    basis = GaussianBasis(4)
    joint = random_spd(rng, 8 + 3)
    mean = rng.standard_normal(11)
    p = ProMP(basis, 2, mean[:8], joint[:8, :8], 1e-4 * np.eye(2))
    m = ContextualProMP(p, mean[8:], joint[8:, 8:], joint[:8, 8:])
    s = rng.standard_normal(3)
    k = joint[:8, 8:] @ np.linalg.inv(joint[8:, 8:])
    q = m.condition_context(s)
    np.testing.assert_allclose(q.mean, mean[:8] + k @ (s - mean[8:]), atol=1e-10)
    np.testing.assert_allclose(q.cov, joint[:8, :8] - k @ joint[8:, :8], atol=1e-10)
    np.testing.assert_array_equal(q.noise_cov, p.noise_cov)


def test_contextual_with_projected_marginal_keeps_projection() -> None:
    rng = np.random.default_rng(2)
    basis = GaussianBasis(5)
    joint = random_spd(rng, 4 + 1)
    om = rng.standard_normal((10, 4))
    p = ProMP(basis, 2, np.zeros(4), joint[:4, :4], 1e-4 * np.eye(2), projection=om,
              offset=np.ones(10))
    m = ContextualProMP(p, [0.0], joint[4:, 4:], joint[:4, 4:])
    q = m.condition_context(0.7)
    assert q.projection is p.projection and q.n_params == 4
    assert np.abs(q.mean - 0.7 * joint[:4, 4] / joint[4, 4]).max() < 1e-10


def test_scalar_contexts_weights_and_round_trip() -> None:
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 30)
    s = rng.uniform(0, 1, 25)
    demos = [np.stack([c * np.sin(np.pi * t), t], 1) + 1e-3 * rng.standard_normal((30, 2))
             for c in s]
    res = fit_contextual_promp(demos, s, 8, weights=np.full(25, 3.0))
    same = fit_contextual_promp(demos, s, 8)
    np.testing.assert_allclose(res.model.cross_cov, same.model.cross_cov, atol=1e-12)
    p = res.model.condition_context(0.5)
    np.testing.assert_allclose(p.mean_trajectory([0.5])[0], [0.5, 0.5], atol=0.01)
    m2 = ContextualProMP.from_dict(json.loads(json.dumps(res.model.to_dict())))
    np.testing.assert_array_equal(m2.condition_context(0.2).mean,
                                  res.model.condition_context(0.2).mean)


def test_bad_contextual_input_is_rejected() -> None:
    rng = np.random.default_rng(4)
    demos = rng.standard_normal((5, 20, 2))
    with pytest.raises(InvalidInputError, match="contexts"):
        fit_contextual_promp(demos, np.zeros((4, 1)), 5)
    with pytest.raises(InvalidInputError, match="contexts"):
        fit_contextual_promp(demos, np.full(5, np.nan), 5)
    with pytest.raises(InvalidInputError, match="demos"):
        fit_contextual_promp([], np.zeros((0, 1)), 5)
    for bad_demos in (5, None, "abc"):  # raw TypeErrors / a 3-demo string before
        with pytest.raises(InvalidInputError, match="demos: expected a sequence"):
            fit_contextual_promp(bad_demos, [1.0], 5)
    for bad_contexts, got in (("x", "got 'x'"), (None, "got None")):
        with pytest.raises(InvalidInputError, match=f"contexts: expected a numeric .*{got}"):
            fit_contextual_promp(demos, bad_contexts, 5)
    with pytest.raises(InvalidInputError, match="context_reg"):
        fit_contextual_promp(demos, np.zeros(5), 5, context_reg=-1.0)
    m = fit_contextual_promp(demos, rng.standard_normal((5, 2)), 5).model
    with pytest.raises(InvalidInputError, match="context"):
        m.condition_context([1.0])
    with pytest.raises(InvalidInputError, match="context_cov"):
        ContextualProMP(m.promp, [0.0], [[-1.0]], np.zeros((10, 1)))
    with pytest.raises(InvalidInputError, match="cross_cov"):
        ContextualProMP(m.promp, [0.0], [[1.0]], np.zeros((9, 1)))
    with pytest.raises(InvalidInputError, match="data"):
        ContextualProMP.from_dict({"promp": {}})


@pytest.mark.parametrize(("a", "c"), [(1.0, 1e-8), (1.0, 1e8), (1e-6, 1e-6), (1e5, 1.0)])
def test_the_fit_of_scaled_demos_and_contexts_is_the_scaled_fit(a: float, c: float) -> None:
    """Demos scaled by ``a`` and contexts by ``c``: means scale by a (weights) and c
    (contexts), covariances by a^2, c^2 and a c, the gain by a / c (no absolute floor)."""
    rng = np.random.default_rng(3)
    basis, _, _, s, demos, _ = linear_context_demos(rng, n=8)  # fewer demos than weights
    ref = fit_contextual_promp(demos, s, basis=basis).model
    got = fit_contextual_promp(a * demos, c * s, basis=basis).model
    np.testing.assert_allclose(got.context_mean, c * ref.context_mean, rtol=1e-9)
    np.testing.assert_allclose(got.context_cov, c * c * ref.context_cov, rtol=1e-8)
    np.testing.assert_allclose(got.cross_cov, a * c * ref.cross_cov, rtol=1e-7,
                               atol=1e-9 * a * c * np.abs(ref.cross_cov).max())
    np.testing.assert_allclose(got.gain(), (a / c) * ref.gain(), rtol=1e-6,
                               atol=1e-8 * (a / c) * np.abs(ref.gain()).max())
    np.testing.assert_allclose(got.promp.mean, a * ref.promp.mean, rtol=1e-8,
                               atol=1e-10 * a * np.abs(ref.promp.mean).max())


def test_a_cross_cov_that_makes_the_joint_indefinite_is_refused() -> None:
    """QA C t26: cov = I3, context_cov = [[1]], cross_cov = 3 (joint min eigenvalue -4.2)
    was accepted and conditioning returned a covariance with eigenvalues [-18, 9, 9]."""
    p = ProMP(GaussianBasis(3), 1, np.zeros(3), np.eye(3), 1e-4 * np.eye(1))
    with pytest.raises(InvalidInputError, match="cross_cov") as info:
        ContextualProMP(p, [0.0], [[1.0]], np.full((3, 1), 3.0))
    assert info.value.argument == "cross_cov" and "-26" in str(info.value)
    ContextualProMP(p, [0.0], [[1.0]], np.full((3, 1), 0.5))
    # S_vv - S_vs S_ss^-1 S_sv = I - 3 c^2 / 3 ones: PSD for c <= 1/sqrt(3), singular at it
    for ss in (1.0, 1e-8, 1e8):   # judged per context dimension: any context unit
        edge = ContextualProMP(p, [0.0], [[ss]], np.full((3, 1), np.sqrt(ss / 3.0)))
        cond = edge.condition_context([0.3 * np.sqrt(ss)])
        assert np.linalg.eigvalsh(cond.cov).min() > -1e-12
        with pytest.raises(InvalidInputError, match="cross_cov"):
            ContextualProMP(p, [0.0], [[ss]], np.full((3, 1), np.sqrt(ss / 3.0) * 1.001))
    # an indefinite parameter block is named as such (no cross_cov can fix it)
    indefinite = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    bad = ProMP(GaussianBasis(3), 1, np.zeros(3), indefinite, 1e-4 * np.eye(1))
    with pytest.raises(InvalidInputError, match=r"promp\.cov") as info:
        ContextualProMP(bad, [0.0], [[1.0]], np.zeros((3, 1)))
    assert info.value.argument == "promp.cov"


def test_fitted_and_exactly_conditioned_joints_keep_loading() -> None:
    """The joint check accepts what the library produces: fits (few demos, a constant
    or a duplicated context dimension; their JSON round trip) and joints conditioned
    exactly on some or all parameter directions (round-off eigenvalues)."""
    from promplan.solvers.gaussian import condition_gaussian

    rng = np.random.default_rng(7)
    for n, tweak in ((8, None), (60, None), (8, "constant"), (30, "duplicate")):
        basis, _, _, s, demos, _ = linear_context_demos(rng, n)
        s = np.array(s)
        if tweak == "constant":
            s[:, 1] = 3.0
        elif tweak == "duplicate":
            s[:, 1] = s[:, 0]
        model = fit_contextual_promp(demos, s, basis=basis).model
        back = ContextualProMP.from_dict(json.loads(json.dumps(model.to_dict())))
        m = model.promp.n_params
        mean, cov = model._joint()
        for k in (3, m):   # exact observations of k parameter directions
            h = np.zeros((k, m + 2))
            h[:, :m] = rng.standard_normal((k, m)) if k < m else np.eye(m)
            y = h @ mean + 0.1 * rng.standard_normal(k)
            post = condition_gaussian(mean, cov, h, y, np.zeros((k, k)))
            sub = ContextualProMP(back.promp.with_params(post.mean[:m], post.cov[:m, :m]),
                                  post.mean[m:], post.cov[m:, m:], post.cov[:m, m:])
            q = sub.condition_context(post.mean[m:] + 0.1)
            np.testing.assert_allclose(h[:, :m] @ q.mean, y, atol=1e-6 * np.abs(y).max())
