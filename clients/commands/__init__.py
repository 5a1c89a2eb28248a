"""Subcommands of the ``promplan`` command line, one module each.

A subcommand module defines ``HELP: str``, ``configure(parser)`` to add its
arguments, and ``run(args) -> int`` returning the exit code.
"""
