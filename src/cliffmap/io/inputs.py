"""Several observation files read as one table: the inputs of a build, an update, a prediction.

:func:`read_inputs` reads each file with its reader (:func:`cliffmap.io.read`),
passing each option only to the readers that take it, and joins the sessions
(:func:`cliffmap.observations.concatenate`).  What a reader left out, and which
files' clocks were moved to follow the others, are told through ``note``.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from cliffmap.errors import InputError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["moved_clocks_note", "read_inputs", "read_like_map", "reader_options"]

Note = Callable[[str], None]


def reader_options(
    fmt: str, path: str, given: dict[str, Any], explicit: dict[str, Any]
) -> dict[str, Any]:
    """The options for the reader of ``fmt`` (or of the format detected for ``path``).

    Parameters
    ----------
    fmt : str
        A name of :data:`cliffmap.io.FORMAT_NAMES` (``"auto"``: detected).
    path : str
        The file.
    given : dict
        Common options (``frame_rate``, ``dequantize``, ``random_state``),
        passed where the reader takes them; None values are left out.
    explicit : dict
        The user's own options (``--option KEY=VALUE``), which must all be
        known to the reader.

    Raises
    ------
    InputError
        An explicit option the reader does not take, or a frame rate for a
        format whose times are seconds.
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
    paths: Sequence[str],
    fmt: str = "auto",
    explicit: dict[str, Any] | None = None,
    *,
    note: Note | None = None,
    **given: Any,
) -> pd.DataFrame:
    """Read and concatenate every input file (sessions joined by ``concatenate``).

    Parameters
    ----------
    paths : sequence of str
        The files, in order.
    fmt : str
        Their format (``"auto"``: detected per file).
    explicit : dict, optional
        Options every file's reader must take (:func:`reader_options`).
    note : callable, optional
        Called with one line per file a reader left rows out of, and one
        naming the files whose times were shifted to follow the inputs before
        them (files with Unix epoch times keep them).
    **given
        Common options, passed where a reader takes them.

    Returns
    -------
    pandas.DataFrame
        The observations table (:mod:`cliffmap.observations`).
    """
    from cliffmap.io import read
    from cliffmap.observations import concatenate

    explicit = explicit or {}
    frames = [read(p, format=fmt, **reader_options(fmt, p, given, explicit)) for p in paths]
    for path, frame in zip(paths, frames, strict=True):
        left_out = {k: v for k, v in frame.attrs.get("dropped", {}).items() if v}
        if left_out and note is not None:
            note(f"{path}: left out " + ", ".join(f"{v} {k}" for k, v in left_out.items()))
    observations = concatenate(frames)
    if len(frames) > 1 and note is not None:
        moved = moved_clocks_note(paths, observations.attrs["shifts"])
        if moved:
            note(moved)
    return observations


def moved_clocks_note(paths: Sequence[str], shifts: Sequence[float]) -> str | None:
    """The line naming the inputs whose times were shifted, or None if none was.

    Parameters
    ----------
    paths : sequence of str
        The input files, in order.
    shifts : sequence of float
        The shift of each file's times, s
        (:func:`cliffmap.observations.session_shifts`).
    """
    moved = [str(p) for p, shift in zip(paths, shifts, strict=True) if shift]
    if not moved:
        return None
    return (
        f"{', '.join(moved)}: times are not Unix epoch times; shifted to "
        "follow the other inputs (each starting one period after the latest end before it)"
    )


def read_like_map(
    attrs: dict[str, Any], paths: Sequence[str], fmt: str | None = None, *, note: Note | None = None
) -> pd.DataFrame:
    """Observation files read as a map's inputs were: with its recorded format and options.

    A map never makes cliffmap open a file: its ``source`` attribute is a name
    for people, not a path to follow.

    Parameters
    ----------
    attrs : dict
        The map's attributes (``input_format``, ``reader_options``).
    paths : sequence of str
        The files to read.
    fmt : str, optional
        Their format; given, the recorded format and options are not used.
    note : callable, optional
        As for :func:`read_inputs`.
    """
    from cliffmap.io import FORMAT_NAMES

    if fmt is not None:
        return read_inputs(paths, fmt, note=note)
    built_with = str(attrs.get("input_format") or "auto")
    try:
        options = json.loads(str(attrs.get("reader_options", "{}")))
    except json.JSONDecodeError:
        options = None
    if not isinstance(options, dict) or built_with not in FORMAT_NAMES:
        return read_inputs(paths, "auto", note=note)
    # the reader accepted these when the map was built; pass each where it is taken
    return read_inputs(paths, built_with, note=note, **options)
