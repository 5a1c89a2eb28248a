"""promplan.clients: the Python client, batch runner and the ``promplan`` command line."""
