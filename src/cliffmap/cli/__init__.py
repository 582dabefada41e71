"""The ``cliffmap`` command line (:mod:`~cliffmap.cli.commands`).

This module imports nothing itself, so that the console script's entry point
(:func:`main`) is running before the command line's modules load: a Ctrl-C
while they do is the one-line interruption, not a traceback.
"""

from __future__ import annotations

import importlib
import sys

TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any

__all__ = ["INTERRUPTED", "cli", "main"]

#: The line a Ctrl-C leaves on stderr (then exit 130), here or in a command.
INTERRUPTED = "cliffmap: interrupted; no output written"


def main() -> None:
    """Entry point of the ``cliffmap`` console script (:func:`cliffmap.cli.commands.main`)."""
    try:
        from cliffmap.cli.commands import main as run
    except KeyboardInterrupt:
        sys.stderr.write(INTERRUPTED + "\n")
        sys.exit(130)
    run()


def __getattr__(name: str) -> Any:
    """``cli``, the click group, from :mod:`cliffmap.cli.commands` on first use (PEP 562)."""
    if name == "cli":
        return importlib.import_module("cliffmap.cli.commands").cli
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
