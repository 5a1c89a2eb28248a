"""The reuse of validated request parts (promplan.service.reuse) and its use for wire
ProMPs: a prior sent again is validated once, and nothing that differs is ever reused."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import orjson
import pytest
from pydantic import ValidationError

from promplan.service.codec import encode_request
from promplan.service.dispatch import serve_request
from promplan.service.operations import call
from promplan.service.operations.promp import (
    _VALIDATED,
    ConditionPrompRequest,
    ProMPModel,
    _content_digest,
    _digest,
    model_from_promp,
)
from promplan.service.reuse import JSON_DECODED, ReuseCache, json_decoded
from promplan.solvers.promp import fit_promp


class Counting:
    """A handler counting its calls (building a fresh object each time)."""

    def __init__(self, fail: bool = False) -> None:
        self.calls = 0
        self.fail = fail

    def __call__(self, value: Any) -> dict[str, Any]:
        self.calls += 1
        if self.fail:
            raise ValueError("invalid")
        return {"built": value}


def cache(**kwargs: Any) -> ReuseCache[dict[str, Any]]:
    return ReuseCache(lambda v: v.get("a"), **kwargs)


def test_a_value_is_reused_from_its_third_appearance() -> None:
    c, h = cache(), Counting()
    first = c.validate({"a": 1.0, "b": [1.0, 2.0]}, h)
    second = c.validate({"a": 1.0, "b": [1.0, 2.0]}, h)
    third = c.validate({"a": 1.0, "b": [1.0, 2.0]}, h)
    assert h.calls == 2  # first: fingerprinted; second: keyed and kept
    assert third is second and third is not first
    assert third == {"built": {"a": 1.0, "b": [1.0, 2.0]}}


_BASE = {"a": 1.0, "b": [1.0, 2.0]}


@pytest.mark.parametrize("base, other", [
    (_BASE, {"a": 1.0, "b": [1.0, 2.0000000000000004]}),  # one ulp
    (_BASE, {"a": 1.0, "b": [1, 2.0]}),  # int for float
    (_BASE, {"a": 1.0, "b": [True, 2.0]}),  # bool for number
    ({"a": 1.0, "b": [0.0, 2.0]}, {"a": 1.0, "b": [-0.0, 2.0]}),
    ({"a": 1.0, "b": [None, 2.0]}, {"a": 1.0, "b": [math.nan, 2.0]}),
    (_BASE, {"a": 1.0, "b": [1.0, 2.0], "c": None}),
    (_BASE, {"b": [1.0, 2.0], "a": 1.0}),  # another key order: a miss, never a wrong hit
])
def test_any_difference_is_validated_again(base: dict[str, Any],
                                           other: dict[str, Any]) -> None:
    c, h = cache(), Counting()
    for _ in range(3):
        c.validate(base, h)
    calls = h.calls
    got = c.validate(other, h)
    assert h.calls == calls + 1
    assert got["built"] is other


def test_non_plain_values_and_failures_are_never_kept() -> None:
    c = cache()
    bad = Counting(fail=True)
    for _ in range(4):
        with pytest.raises(ValueError):
            c.validate({"a": 2.0}, bad)
    assert bad.calls == 4 and len(c) == 0
    odd = Counting()
    for _ in range(3):
        c.validate({"a": [1.0]}, odd)  # unhashable fingerprint
        c.validate([1.0], odd)  # not a dict
        c.validate({"a": 3.0, "b": object()}, odd)  # not marshal data
    assert odd.calls == 9


def test_size_and_key_bounds() -> None:
    c, h = cache(size=2), Counting()
    for a in (1.0, 2.0, 3.0):
        for _ in range(2):
            c.validate({"a": a}, h)
    assert len(c) == 2
    c.validate({"a": 1.0}, h)  # the oldest was dropped: built again
    assert h.calls == 7
    small, h2 = cache(max_key_bytes=64), Counting()
    for _ in range(3):
        small.validate({"a": 1.0, "b": [0.5] * 100}, h2)
    assert h2.calls == 3 and len(small) == 0


@pytest.fixture(scope="module")
def prior_doc() -> dict[str, Any]:
    t = np.linspace(0, 1, 40)
    demos = [np.stack([np.sin(2 * t + 0.1 * k), np.cos(t) + 0.05 * k], 1) for k in range(6)]
    model = model_from_promp(fit_promp(demos, 4).promp)
    doc: dict[str, Any] = orjson.loads(orjson.dumps(model.model_dump(mode="json")))
    return doc


def test_a_wire_prior_sent_again_is_the_same_model(prior_doc: dict[str, Any]) -> None:
    _VALIDATED.clear()
    obs = [{"phase": 1.0, "value": [0.3, 0.2]}]
    models = [ConditionPrompRequest.model_validate(
        {"promp": orjson.loads(orjson.dumps(prior_doc)), "observations": obs},
        context=JSON_DECODED).promp for _ in range(3)]
    assert models[2] is models[1] and models[1] is not models[0]
    fresh = ProMPModel.model_validate(prior_doc)
    for name in ("mean", "cov", "noise_cov"):
        np.testing.assert_array_equal(getattr(models[2], name), getattr(fresh, name))
    assert not models[2].cov.flags.writeable


def test_only_json_requests_are_reused(prior_doc: dict[str, Any]) -> None:
    """The server keys JSON requests' priors; binary ones (numpy arrays inside) and
    in-process calls are validated every time."""
    params = {"promp": prior_doc, "observations": [{"phase": 0.5, "value": [0.1, 0.4]}]}
    means = {}
    for fmt in ("binary", "json"):
        _VALIDATED.clear()
        for k in range(4):
            payload = encode_request({"schema": 1, "id": f"r{k}", "params": params}, fmt)
            reply = serve_request("condition_promp", payload, fmt)
            assert reply.ok
        means[fmt] = np.asarray(call("condition_promp", params).promp.mean)
        assert len(_VALIDATED) == (1 if fmt == "json" else 0)
    _VALIDATED.clear()
    for _ in range(3):
        call("condition_promp", params)
        ProMPModel.model_validate(prior_doc)
    assert len(_VALIDATED) == 0
    np.testing.assert_array_equal(means["json"], means["binary"])


def test_reused_priors_give_the_same_conditioning(prior_doc: dict[str, Any]) -> None:
    params = {"promp": prior_doc, "observations": [{"phase": 0.5, "value": [0.1, 0.4]}]}
    _VALIDATED.clear()
    replies = [orjson.loads(serve_request(
        "condition_promp", encode_request({"schema": 1, "params": params}, "json"),
        "json").payload) for _ in range(4)]
    assert len(_VALIDATED) == 1
    for r in replies[1:]:
        assert r["result"] == replies[0]["result"]


def test_the_json_context_is_recognised() -> None:
    assert json_decoded(JSON_DECODED)
    assert not json_decoded(None) and not json_decoded({"promplan.json_decoded": 1})


@pytest.mark.parametrize("field, bad", [
    ("projection", math.nan),  # NaN where null was: never the cached model
    ("n_dofs", True),  # true where 2 was
    ("duration", -1.0),
])
def test_an_invalid_prior_after_a_cached_one_is_refused(prior_doc: dict[str, Any], field: str,
                                                        bad: Any) -> None:
    _VALIDATED.clear()
    for _ in range(3):
        ProMPModel.model_validate(dict(prior_doc), context=JSON_DECODED)
    assert len(_VALIDATED) == 1
    doc = dict(prior_doc, **{field: bad})
    with pytest.raises(ValidationError) as err:
        ProMPModel.model_validate(doc, context=JSON_DECODED)
    assert err.value.errors()[0]["loc"][0] == field


def test_digests_are_memoised_per_model_and_equal_for_equal_content(
        prior_doc: dict[str, Any]) -> None:
    a = ProMPModel.model_validate(prior_doc)
    b = ProMPModel.model_validate(orjson.loads(orjson.dumps(prior_doc)))
    assert b is not a  # (a fresh cache: built again)
    assert _digest(a) == _content_digest(a) == _digest(a)
    assert _digest(b) == _digest(a)
    shifted = dict(prior_doc, mean=[*prior_doc["mean"][:-1], prior_doc["mean"][-1] + 1e-9])
    assert _digest(ProMPModel.model_validate(shifted)) != _digest(a)


def test_a_refused_prior_leaves_nothing_behind(prior_doc: dict[str, Any]) -> None:
    """Only the fingerprint's hash is kept: a 1 MB string where a number belongs is
    refused, and no reference to it stays in the cache (QA: 40 such requests kept
    +180 MB)."""
    import sys

    _VALIDATED.clear()
    big = "x" * 1_000_000
    before = sys.getrefcount(big)
    for _ in range(3):
        with pytest.raises(ValidationError):
            ProMPModel.model_validate(dict(prior_doc, n_dofs=big), context=JSON_DECODED)
    assert sys.getrefcount(big) == before
    assert len(_VALIDATED) == 0


def test_priors_over_the_key_limit_are_not_serialised(prior_doc: dict[str, Any]) -> None:
    """A prior whose key would exceed the limit is never keyed (its fingerprint is
    None), so it costs no serialisation; it is validated every time."""
    from promplan.service.operations.promp import _fingerprint
    from promplan.service.reuse import MAX_KEY_BYTES

    m = int((MAX_KEY_BYTES / 9) ** 0.5) + 1
    doc = dict(prior_doc, mean=[0.0] * m, cov=np.eye(m).tolist())
    assert _fingerprint(doc) is None
    assert _fingerprint(prior_doc) is not None
    _VALIDATED.clear()
    models = [ProMPModel.model_validate(doc, context=JSON_DECODED) for _ in range(3)]
    assert models[2] is not models[1] and len(_VALIDATED) == 0
