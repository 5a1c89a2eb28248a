"""promplan.clients: the Python client, batch runner and the ``promplan`` command line."""

from promplan.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "client": ("Client", "ClientError", "NoResponder", "Timeout"),
    "batch": ("BatchSummary", "run_batch"),
})
