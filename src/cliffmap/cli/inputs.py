"""Reading the observation files a command names (``INPUTS``, ``--data``)."""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import click

from cliffmap.errors import InputError

if TYPE_CHECKING:
    import pandas as pd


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


def reader_options_for(
    fmt: str, path: str, given: dict[str, Any], explicit: dict[str, Any]
) -> dict[str, Any]:
    """The options for the reader of ``fmt`` (or of the detected format).

    ``given`` are the common command-line options, passed where the reader
    takes them; ``explicit`` are the user's ``--option KEY=VALUE``, which must
    all be known to the reader.
    """
    from cliffmap.io import FORMATS, detect_format

    name = detect_format(path) if fmt == "auto" else fmt
    accepted = inspect.signature(FORMATS[name]).parameters
    unknown = sorted(set(explicit) - set(accepted))
    if unknown:
        known = ", ".join(p for p in accepted if p != "path") or "none"
        raise InputError(f"the {name} reader has no option {', '.join(unknown)} (options: {known})")
    if given.get("frame_rate") is not None and "frame_rate" not in accepted:
        raise InputError(
            f"--frame-rate does not apply to the {name} format (its times are seconds)"
        )
    options = {k: v for k, v in given.items() if v is not None and k in accepted}
    options.update(explicit)
    return options


def read_inputs(
    paths: tuple[str, ...], fmt: str, explicit: dict[str, Any] | None = None, **given: Any
) -> pd.DataFrame:
    """Read and concatenate every input file (sessions joined by ``concatenate``).

    Files with Unix epoch times keep them; a note on stderr names the files
    whose clock was moved to follow the inputs before them.
    """
    from cliffmap.io import read
    from cliffmap.observations import concatenate

    explicit = explicit or {}
    frames = [read(p, format=fmt, **reader_options_for(fmt, p, given, explicit)) for p in paths]
    for path, frame in zip(paths, frames, strict=True):
        left_out = {k: v for k, v in frame.attrs.get("dropped", {}).items() if v}
        if left_out:
            what = ", ".join(f"{v} {k}" for k, v in left_out.items())
            click.echo(f"cliffmap: note: {path}: left out {what}", err=True)
    observations = concatenate(frames)
    if len(frames) > 1:
        note_moved_clocks(paths, observations.attrs["shifts"])
    return observations


def note_moved_clocks(paths: Sequence[str], shifts: Sequence[float]) -> None:
    """One line on stderr naming the inputs whose times were shifted, if any.

    Parameters
    ----------
    paths : sequence of str
        The input files, in order.
    shifts : sequence of float
        The shift of each file's times, s
        (:func:`cliffmap.observations.session_shifts`).
    """
    moved = [str(p) for p, shift in zip(paths, shifts, strict=True) if shift]
    if moved:
        click.echo(
            f"cliffmap: note: {', '.join(moved)}: times are not Unix epoch times; shifted to "
            "follow the other inputs (each starting one period after the latest end before it)",
            err=True,
        )
