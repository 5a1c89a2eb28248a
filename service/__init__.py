"""promplan.service: the Zenoh-exposed planning service.

Modules
-------
operations
    The registry of operations (one module per capability; plain library calls, no
    Zenoh: ``operations.call("condition_promp", {...})``).
schemas, codec, errors
    Typed messages (schema version 1), JSON and binary encodings, the error codes.
dispatch, workers, worker_main
    One request bytes-in/bytes-out; the worker process pool.
server, router, config
    Queryables on ``promplan/v1/<operation>`` (+ worker-private keys and a liveliness
    token per server), ``attach(session)`` for embedding, the router, the configurations.

See docs/service.md.
"""

from promplan.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "server": ("Server", "attach", "serve"),
    "router": ("open_router",),
    "operations": ("Context", "Limits", "call", "get_operation", "registry"),
    "errors": ("ServiceError",),
    "schemas": ("SCHEMA_VERSION",),
})
