"""What every command shares: one-line user errors, output checks, small parsers.

Every user error (bad file, bad value, bad option) is one line on stderr,
``cliffmap: error: <file>, row <r>, column <c>: <what>``, and exit status 2;
no output file is written then (all writers are atomic).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

from cliffmap.cli import INTERRUPTED
from cliffmap.errors import InputError

FIGURE_TYPES = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "tif", "tiff", "webp")


class MapFile(click.Path):
    """A map file argument that must exist: checked before any heavy import, so that a
    mistyped name is a quick one-line error."""

    def __init__(self) -> None:
        super().__init__(dir_okay=False)

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        if not Path(value).is_file():
            self.fail(f"{value}: no such map file", param, ctx)
        return super().convert(value, param, ctx)


def fail(message: str) -> None:
    click.echo(f"cliffmap: error: {message}", err=True)
    sys.exit(2)


def interrupted() -> None:
    """Leave after Ctrl-C: nothing was written; a hint the command left (:func:`on_interrupt`)."""
    click.echo(INTERRUPTED, err=True)
    ctx = click.get_current_context(silent=True)
    hint = ctx.meta.get(_ON_INTERRUPT) if ctx is not None else None
    said = hint() if hint is not None else None
    if said:
        click.echo(f"cliffmap: {said}", err=True)
    sys.exit(130)


_ON_INTERRUPT = "cliffmap.on_interrupt"


def on_interrupt(hint: Callable[[], str | None]) -> None:
    """What to add if the running command is interrupted: ``hint()``, a line (or None)."""
    click.get_current_context().meta[_ON_INTERRUPT] = hint


def _quiet_exit_on_closed_pipe() -> None:
    """Leave without a message when stdout's reader has gone (Python docs, "Note on SIGPIPE")."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    sys.exit(141)  # 128 + SIGPIPE, as a program killed by it


def _from_interrupt(exc: BaseException) -> bool:
    """Whether Ctrl-C caused ``exc``: inside a compiled (Numba) loop it surfaces as a
    chain of ``SystemError``s ending in the ``KeyboardInterrupt``."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def user_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Turn library errors a user caused into one line and exit status 2."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except InputError as exc:
            fail(str(exc))
        except BrokenPipeError:  # `cliffmap info map.nc | head`: the reader stopped reading
            _quiet_exit_on_closed_pipe()
        except OSError as exc:  # a file the user named cannot be read or written
            where = f"{exc.filename}: " if exc.filename else ""
            fail(f"{where}{exc.strerror or exc}")
        except KeyboardInterrupt:
            interrupted()
        except SystemError as exc:
            if _from_interrupt(exc):
                interrupted()
            raise
        return None

    return wrapper


def output_path(path: str, inputs: Sequence[str] = ()) -> Path:
    """Check, before any work, that an output file can be created there.

    An output that is one of the command's ``inputs`` (the same file, by any
    path) is refused: writing it would replace what is being read.
    """
    out = Path(path)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("output directory does not exist", parent)
    if out.is_dir():
        raise InputError("output path is a directory", out)
    if out.exists():
        for given in inputs:
            source = Path(given)
            if source.exists() and out.samefile(source):
                raise InputError("the output is an input file: it would be replaced", out)
    return out


def figure_path(path: str) -> Path:
    """An output path for a figure: checked like any output, of a type matplotlib writes.

    Also selects matplotlib's file-only backend (no display is needed or used).
    """
    import matplotlib

    matplotlib.use("Agg")
    out = output_path(path)
    if out.suffix.lower().lstrip(".") not in FIGURE_TYPES:
        raise InputError(f"figure type must be one of {', '.join(FIGURE_TYPES)}", out)
    return out


def numbers(text: str) -> tuple[float, ...]:
    """The comma-separated numbers of an option's value (none if one is not a number)."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        return ()


def parse_bounds(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    values = numbers(text)
    if len(values) != 4:
        raise InputError(f"--bounds must be x_min,x_max,y_min,y_max in metres, got {text!r}")
    return values


def note(message: str) -> None:
    """One ``cliffmap: note: ...`` line on stderr (what the library tells, e.g. rows left out)."""
    click.echo(f"cliffmap: note: {message}", err=True)


def parse_reader_options(pairs: tuple[str, ...]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs of ``--option``; numbers become floats."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise InputError(f"--option must be KEY=VALUE, got {pair!r}")
        try:
            options[key.strip().replace("-", "_")] = float(value)
        except ValueError:
            options[key.strip().replace("-", "_")] = value
    return options


def read_occupancy(path: str | None) -> Any:
    """The occupancy grid of ``--occupancy`` (None without it)."""
    from cliffmap.occupancy import OccupancyGrid

    return None if path is None else OccupancyGrid.from_yaml(path)
