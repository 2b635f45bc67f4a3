"""Subcommands of the ``omniadrc`` program, one module each.

Every module defines ``NAME`` (the subcommand), ``HELP`` (one line for ``omniadrc --help``),
``add_arguments(parser)`` and ``run(args) -> int``.
"""
