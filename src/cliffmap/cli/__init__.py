"""The ``cliffmap`` command line (:mod:`~cliffmap.cli.commands`)."""

from cliffmap.cli.commands import cli, main

__all__ = ["cli", "main"]
