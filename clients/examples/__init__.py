"""Runnable examples, in zenoh-python's style: each module has ``main(config, ...)``
taking a ``zenoh.Config`` (opened with ``with zenoh.open(config)``) and returns what it
printed, and runs from the shell (``python -m promplan.clients.examples.<name> --help``).
``tests/clients/test_examples.py`` runs every one against a server on loopback.

- :mod:`~promplan.clients.examples.raw_get`: a plain Zenoh ``get`` (no promplan code).
- :mod:`~promplan.clients.examples.condition`: the typed Python client, a ProMP fitted
  and conditioned on a new goal.
- :mod:`~promplan.clients.examples.embedded`: a process that owns its Zenoh session and
  attaches the promplan queryables to it, then queries itself.
"""
