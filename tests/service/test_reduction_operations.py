"""Service reduction operations (service/operations/reduction.py): the reply-size guard
(QA C finding 4) and the units of ``tol`` (finding 8)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import promplan.service.operations.reduction as reduction_ops
from promplan.service.codec import decode, encode
from promplan.service.dispatch import serve_request
from promplan.service.errors import InvalidRequest
from promplan.service.operations import call
from promplan.service.schemas import MAX_ARRAY_ELEMENTS
from promplan.solvers.reduction import fit_joint_space_promp, fit_reduced_promp


def demos(n_dofs: int, n_steps: int = 50, n_demos: int = 3) -> list[list[list[float]]]:
    t = np.linspace(0, 1, n_steps)
    return [np.stack([np.sin(2 * np.pi * t + k + 0.3 * a) * (1 + 0.1 * a)
                      for a in range(n_dofs)], 1).tolist() for k in range(n_demos)]


@pytest.fixture
def no_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The library fits must not run: the guard refuses before any work."""
    def refuse(*_: Any, **__: Any) -> Any:
        raise AssertionError("the fit ran")
    monkeypatch.setattr(reduction_ops, "fit_reduced_promp", refuse)
    monkeypatch.setattr(reduction_ops, "fit_joint_space_promp", refuse)


@pytest.mark.parametrize("op, d, n_basis, n_latent, array, field", [
    # QA C t23: 3 DoF, N_f = 700, r = 3: promp.cov (r N_f)^2 = 4.41e6 (ran 19.5 s, replied)
    ("fit_joint_space_promp", 3, 700, 3, "promp.cov", "n_latent"),
    # r = 1 already: the projection d N_f x N_f = 5e6 needs fewer basis functions
    ("fit_joint_space_promp", 5, 1000, 1, "promp.projection", "n_basis"),
    ("fit_reduced_promp", 3, 1000, 2001, "promp.cov", "n_latent"),      # M_f^2
    ("fit_reduced_promp", 1000, 1000, 5, "promp.projection", "n_latent"),  # d N_f x M_f
    ("fit_reduced_promp", 5000, 1000, 1, "promp.projection", "n_basis"),
])
def test_an_oversized_reply_is_refused_before_any_work(
        no_fit: None, op: str, d: int, n_basis: int, n_latent: int, array: str,
        field: str) -> None:
    params = {"demos": demos(d, n_steps=2 if d > 10 else 50), "n_basis": n_basis,
              "n_latent": n_latent, "max_iter": 1}
    with pytest.raises(InvalidRequest, match=f"reply's {array} would hold") as info:
        call(op, params)
    assert info.value.field == f"params.{field}"
    assert f"lower {field}" in str(info.value) and str(MAX_ARRAY_ELEMENTS) in str(info.value)


def test_a_parameter_space_fit_whose_start_is_oversized_is_refused_before_any_work(
        no_fit: None) -> None:
    # every reply array fits (M_f = 1: a 1x1 cov, a 4900-element projection), but the
    # PCA start's (d N_f)^2 = 4900^2 weight covariance would be 192 MB
    params = {"demos": demos(7, n_steps=20), "n_basis": 700, "n_latent": 1, "max_iter": 1}
    with pytest.raises(InvalidRequest, match=r"\(d N_f\)\^2 weight covariance") as info:
        call("fit_reduced_promp", params)
    assert info.value.field == "params.n_basis"


def test_the_wire_reply_names_the_field(no_fit: None) -> None:
    payload = encode({"schema": 1, "id": "q", "params": {
        "demos": demos(3), "n_basis": 700, "n_latent": 3, "max_iter": 1}}, "json")
    reply = serve_request("fit_joint_space_promp", payload, "json")
    doc = decode(reply.payload, "json")
    assert not reply.ok and doc["error"]["code"] == "invalid_request"
    assert doc["error"]["field"] == "params.n_latent" and len(reply.payload) < 2000


def test_every_reply_array_within_the_guard_matches_the_fit() -> None:
    """The sizes the guard predicts are those of the reply (a small fit of each kind)."""
    for op, kind, m in (("fit_reduced_promp", "parameter", 4), ("fit_joint_space_promp",
                                                                  "joint", 2)):
        rep: Any = call(op, {"demos": demos(3), "n_basis": 6, "n_latent": m, "max_iter": 3})
        sizes = dict(reduction_ops.reply_sizes(kind, 3, 6, m))
        assert sizes == {"promp.cov": rep.promp.cov.size,
                         "promp.projection": rep.promp.projection.size,
                         "omega": np.asarray(rep.omega).size}


def test_tol_is_in_nats_per_observed_value_not_relative() -> None:
    """tol was described as a relative tolerance capped below 1; the library's unit is
    nats per weighted observed value, where 2 (a coarse stop) and 0 (run max_iter) are
    meaningful: both were refused (lt=1, gt=0)."""
    description = reduction_ops.ReducedFitRequest.model_fields["tol"].description or ""
    assert "nats per weighted observed value" in description
    data = [np.asarray(y) for y in demos(3, n_demos=6)]
    for op, fit, m in (("fit_reduced_promp", fit_reduced_promp, 3),
                       ("fit_joint_space_promp", fit_joint_space_promp, 2)):
        for tol in (2.0, 0.0):
            rep: Any = call(op, {"demos": [y.tolist() for y in data], "n_basis": 6,
                                 "n_latent": m, "tol": tol, "max_iter": 7})
            ref = fit(data, m, basis=6, tol=tol, max_iter=7)
            assert rep.n_iter == ref.n_iter and (tol > 0 or rep.n_iter == 7)
            np.testing.assert_allclose(rep.log_likelihood, ref.log_likelihood, rtol=1e-12)
    with pytest.raises(ValueError, match="tol"):
        call("fit_reduced_promp", {"demos": demos(2), "n_latent": 1, "tol": -1e-3})
