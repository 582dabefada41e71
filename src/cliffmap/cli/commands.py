"""The ``cliffmap`` command line: a thin layer over the library.

The group is here; each command group lives in its own module (:mod:`~cliffmap.cli.build`:
build, ingest, update; :mod:`~cliffmap.cli.view`: info, plot, export;
:mod:`~cliffmap.cli.impute`; :mod:`~cliffmap.cli.predict`; :mod:`~cliffmap.cli.evaluate`:
evaluate, stability; :mod:`~cliffmap.cli.demo`), their shared options in
:mod:`~cliffmap.cli.options`.

Every user error (bad file, bad value, bad option) is one line on stderr,
``cliffmap: error: <file>, row <r>, column <c>: <what>``, and exit status 2;
no output file is written then (all writers are atomic).
"""

from __future__ import annotations

import gc
import importlib
import sys
from typing import Any

import click

from cliffmap._version import __version__
from cliffmap.cli._common import fail, interrupted
from cliffmap.cli.build import build, ingest, update
from cliffmap.cli.demo import demo
from cliffmap.cli.evaluate import evaluate, stability
from cliffmap.cli.impute import impute
from cliffmap.cli.predict import predict
from cliffmap.cli.view import export, info, plot

__all__ = ["cli", "main"]


class _Commands(click.Group):
    """A click group whose usage errors are one line and exit status 2, like ours."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        kwargs["standalone_mode"] = False
        try:
            code = super().main(*args, **kwargs)
        except click.ClickException as exc:
            fail(exc.format_message().replace("\n", " "))
        except click.Abort:  # an interrupt while click parses, before any command runs
            interrupted()
        if isinstance(code, int) and code:
            sys.exit(code)
        return code


@click.group(
    cls=_Commands,
    context_settings={"help_option_names": ["-h", "--help"]},
    invoke_without_command=True,
)
@click.version_option(__version__, prog_name="cliffmap")
@click.pass_context
def cli(ctx: click.Context) -> None:
    """CLiFF-map: probabilistic flow maps from people tracks and wind measurements.

    Build a map from observations, inspect it, draw it, export it.  Run
    `cliffmap demo` for a first map from the bundled example.
    """
    if ctx.invoked_subcommand is None:
        click.echo(ctx.get_help())


for _command in (
    build, demo, evaluate, export, impute, info, ingest, plot, predict, stability, update
):  # fmt: skip
    cli.add_command(_command)


def main() -> None:
    """Entry point of the ``cliffmap`` console script.

    When the command is done (click then exits), every object is frozen out
    of the garbage collector (:func:`gc.freeze`): the interpreter's last
    collections at exit would otherwise walk all objects of the 1,500-odd
    modules a build imports, 0.15-0.3 s of a day's ``cliffmap build`` (0.04 s
    frozen).  Nothing of ours needs them: files are closed and processes
    joined before a command returns, and ``atexit`` handlers still run.
    """
    try:
        cli(prog_name="cliffmap")
    finally:
        gc.freeze()


#: Library functions this module held before the split, now in the library (kept importable).
_MOVED = {
    "read_inputs": "cliffmap.io.inputs",
    "checkpoint_dir": "cliffmap.build.checkpoint",
    "describe": "cliffmap.use.describe",
    "describe_windows": "cliffmap.use.describe",
    "summary_line": "cliffmap.use.describe",
    "occupancy_note": "cliffmap.use.describe",
}


def __getattr__(name: str) -> Any:
    """The names :data:`_MOVED` lists, from their new module on first use (PEP 562)."""
    if name in _MOVED:
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
