"""Service contextual operations (service/operations/contextual.py): an inconsistent
contextual model is refused with the field it came in (QA C finding 2)."""

from __future__ import annotations

from typing import Any

import numpy as np

from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.service.operations import call
from promplan.service.operations.promp import model_from_promp
from promplan.solvers.basis import GaussianBasis
from promplan.solvers.contextual_promp import fit_contextual_promp
from promplan.solvers.promp import ProMP


def _model(cross: float) -> dict[str, Any]:
    p = ProMP(GaussianBasis(3), 1, np.zeros(3), np.eye(3), 1e-4 * np.eye(1))
    return {"promp": model_from_promp(p).model_dump(mode="json"), "context_mean": [0.0],
            "context_cov": [[1.0]], "cross_cov": np.full((3, 1), cross).tolist()}


def test_an_indefinite_joint_is_refused_naming_params_model_cross_cov() -> None:
    """cross_cov = 3 (joint min eigenvalue -4.2) was answered with a zero std and a
    covariance of eigenvalues [-18, 9, 9]."""
    params = {"model": _model(3.0), "context": [1.0], "n_steps": 3}
    reply = serve_request("condition_contextual_promp",
                          encode({"schema": 1, "id": "c", "params": params}, "json"), "json")
    doc = decode(reply.payload, "json")
    assert not reply.ok and doc["error"]["code"] == "invalid_request", doc
    assert doc["error"]["field"] == "params.model.cross_cov"
    assert "semi-definite" in doc["error"]["message"]
    ok = call("condition_contextual_promp", {"model": _model(0.5), "context": [1.0],
                                             "n_steps": 3})
    assert np.all(np.asarray(ok.std) > 0.1)  # type: ignore[attr-defined]


def test_a_fitted_model_from_the_service_conditions_back() -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 30)
    s = rng.uniform(-1, 1, 6)   # fewer demos than weights: the floors carry the joint
    demos = [np.stack([c * np.sin(np.pi * t), t], 1) + 1e-3 * rng.standard_normal((30, 2))
             for c in s]
    fitted = call("fit_contextual_promp", {"demos": [d.tolist() for d in demos],
                                           "contexts": (s + 1e6).tolist(), "n_basis": 8})
    model = fitted.model  # type: ignore[attr-defined]
    reply = call("condition_contextual_promp", {"model": model, "context": [1e6 + 0.5],
                                                "n_steps": 5})
    direct = fit_contextual_promp(demos, s, 8).model.condition_context(0.5)
    np.testing.assert_allclose(reply.mean, direct.mean_trajectory(np.linspace(0, 1, 5)),  # type: ignore[attr-defined]
                               atol=1e-6)
