"""Boundary checks and immutability found missing by a second library QA pass: every
bad input is a promplan error naming its argument, every result array is read-only."""

from __future__ import annotations

import numpy as np
import pytest

from promplan.errors import InvalidInputError
from promplan.solvers.constrained import Wall, condition_constrained
from promplan.solvers.constrained.scenarios import frank_2d
from promplan.solvers.contextual_promp import fit_contextual_promp
from promplan.solvers.dmp import DMP
from promplan.solvers.policy_search import (
    ContextualPolicySearchOptimizer,
    PolicySearchOptimizer,
    kl_bounded_update,
    latent_em_update,
    weighted_ml_update,
)
from promplan.solvers.promp import Observation, ProMP, fit_promp

BAD_COVS = [(-np.eye(2), "negative variance"), (np.array([[1.0, 2.0], [2.0, 1.0]]), "indefinite"),
            (np.array([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
            (np.zeros((2, 2)), "positive definite")]


@pytest.mark.parametrize(("cov", "what"), BAD_COVS)
def test_policy_search_refuses_a_covariance_that_is_not_one(cov: np.ndarray, what: str) -> None:
    rng = np.random.default_rng(0)
    theta, w = rng.normal(size=(20, 2)), rng.uniform(0.1, 1.0, 20)
    for call in (lambda: kl_bounded_update(theta, w, np.zeros(2), cov, 0.5),
                 lambda: weighted_ml_update(theta, w, np.zeros(2), cov),
                 lambda: PolicySearchOptimizer(np.zeros(2), cov),
                 lambda: ContextualPolicySearchOptimizer(np.zeros(2), cov, n_contexts=1)):
        with pytest.raises(InvalidInputError, match=f"cov.*{what}"):
            call()


def test_constrained_conditioning_names_malformed_arguments() -> None:
    s = frank_2d(1)
    for kwargs, name in (({"limits": {"position_min": [0, 0]}}, "limits"),
                         ({"walls": [(np.array([0.0, 1.0]), 1.2)]}, r"walls\[0\]"),
                         ({"warm_start": "abc"}, "warm_start")):
        with pytest.raises(InvalidInputError, match=name):
            condition_constrained(s.promp, steps=21, **kwargs)
    one = condition_constrained(s.promp, steps=21, walls=Wall(np.array([0.0, 1.0]), 1.2))
    listed = condition_constrained(s.promp, steps=21, walls=[Wall(np.array([0.0, 1.0]), 1.2)])
    np.testing.assert_array_equal(one.promp.mean, listed.promp.mean)  # a lone Wall is one


def _promp() -> ProMP:
    t = np.linspace(0, 1, 30)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], axis=1)
             for k in range(5)]
    return fit_promp(demos, 6).promp


def test_records_refuse_bad_fields_and_unknown_versions() -> None:
    record = _promp().to_dict()
    with pytest.raises(InvalidInputError, match=r"basis\.n_basis"):
        ProMP.from_dict({**record, "basis": {**record["basis"], "n_basis": "a"}})
    with pytest.raises(InvalidInputError, match="version"):
        ProMP.from_dict({**record, "version": 99})
    with pytest.raises(InvalidInputError, match="model"):
        latent_em_update([np.zeros((10, 2))], [1.0], "x")


def test_result_arrays_are_read_only_and_never_the_callers() -> None:
    t = np.linspace(0, 1, 30)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], axis=1)
             for k in range(6)]
    fit = fit_promp(demos, 6)
    assert not fit.demo_weights.flags.writeable
    res = fit.promp.condition([Observation(1.0, np.array([0.1, 0.2]))])
    assert not any(r.flags.writeable for r in res.residuals)
    roll = DMP.fit(demos[0], t, 10).rollout()
    assert not any(a.flags.writeable for a in roll)
    contexts = np.linspace(0.0, 1.0, 6)[:, None]
    cfit = fit_contextual_promp(demos, contexts, 6)
    contexts[0, 0] = 99.0
    assert cfit.contexts[0, 0] == 0.0 and not cfit.contexts.flags.writeable
