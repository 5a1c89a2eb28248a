"""``info``: what this server offers (version, operations, robots, limits)."""

from __future__ import annotations

import functools
import importlib

from promplan import __version__
from promplan.service.codec import BINARY_ENCODING, JSON_ENCODING
from promplan.service.operations import Context, Limits, Operation, registry, unavailable
from promplan.service.schemas import SCHEMA_VERSION, SUPPORTED_VERSIONS, Flag, Model

__all__ = ["InfoReply", "InfoRequest", "OperationInfo", "info"]


class InfoRequest(Model):
    """``info`` takes no parameters."""


class OperationInfo(Model):
    """One registered operation."""

    name: str
    summary: str
    idempotent: Flag


class InfoReply(Model):
    """What the server offers.

    ``unavailable`` maps capability modules that are not registered to the reason
    (their library is missing). ``limits`` are the server's enforced limits.
    """

    version: str
    schema_versions: list[int]
    server: str
    operations: list[OperationInfo]
    unavailable: dict[str, str]
    robots: list[str]
    encodings: list[str]
    limits: dict[str, int | float]


@functools.lru_cache(maxsize=1)
def _robots() -> tuple[str, ...]:
    try:
        robot = importlib.import_module("promplan.geometry.robot")
    except ImportError:
        return ()
    available = getattr(robot, "available_robots", None)
    return tuple(sorted(available())) if callable(available) else ()


def info(request: InfoRequest, context: Context) -> InfoReply:
    """Describe the serving server (or the embedded library when called in-process)."""
    del request
    return _describe(context.server_id, context.limits)


@functools.lru_cache(maxsize=16)
def _describe(server_id: str, limits: Limits) -> InfoReply:
    ops = registry()
    return InfoReply(
        version=__version__,
        schema_versions=sorted(SUPPORTED_VERSIONS | {SCHEMA_VERSION}),
        server=server_id,
        operations=[OperationInfo(name=o.name, summary=o.summary, idempotent=o.idempotent)
                    for o in ops.values()],
        unavailable=dict(unavailable()),
        robots=list(_robots()),
        encodings=[JSON_ENCODING, BINARY_ENCODING],
        limits={
            "max_request_bytes": limits.max_request_bytes,
            "max_array_elements": limits.max_array_elements,
            "max_queue": limits.max_queue,
            "workers": limits.workers,
            "default_deadline_ms": limits.default_deadline_ms,
            "max_deadline_ms": limits.max_deadline_ms,
            "inline_bytes": limits.inline_bytes,
            "inline_cost": limits.inline_cost,
        },
    )


OPERATIONS = (
    Operation("info", "version, operations, robots and limits of this server",
              InfoRequest, InfoReply, info, inline=True, constant=True),
)
