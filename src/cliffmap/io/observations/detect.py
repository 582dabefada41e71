"""Telling the format of an observations file, and refusing map files."""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import numpy as np

from cliffmap.errors import InputError
from cliffmap.io.observations.rosbag import looks_like_rosbag
from cliffmap.io.observations.tables import sniff_delimiter, split_line
from cliffmap.io.observations.text import read_bytes

__all__ = ["detect_format", "refuse_map"]

HEAD_BYTES = 65536
SAMPLE_LINES = 200

_BINARY_MAPS = {
    b"CDF\x01": "netCDF",
    b"CDF\x02": "netCDF",
    b"\x89HDF\r\n\x1a\n": "netCDF-4/HDF5",
}
_EDINBURGH = re.compile(r"%?\s*(Total number of trajectories|Properties\.R\d|TRACK\.R\d)")
_MAGNI = re.compile(r"Time,ag_id,x,y,")
_MAP_COLUMNS = re.compile(r"cov|sigma|weight|mixing", re.IGNORECASE)
_EPOCH = 1e8
"""Times above this (s) are Unix epoch times (ATC); THÖR times count from the run start."""


def _head(path: str | Path) -> tuple[bytes, list[str]]:
    """The first bytes of the file and its first non-blank (complete) lines."""
    data = read_bytes(path, HEAD_BYTES)
    text = data.decode("utf-8", errors="replace").removeprefix("\ufeff")
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if len(data) == HEAD_BYTES:
        lines = lines[:-1]
    return data, [line for line in lines if line.strip()][:SAMPLE_LINES]


def refuse_map(path: str | Path) -> None:
    """InputError if ``path`` is a netCDF or XML file, i.e. a map rather than observations.

    Parameters
    ----------
    path : str or pathlib.Path
        The file given as observations.
    """
    if looks_like_rosbag(path):
        return
    _refuse_map(*_head(path), path)


def _refuse_map(data: bytes, lines: list[str], path: object) -> None:
    for magic, kind in _BINARY_MAPS.items():
        if data.startswith(magic):
            raise InputError(
                f"this is a {kind} file (a CLiFF-map?), not observations; "
                "load maps with the map functions",
                path,
            )
    if lines and lines[0].lstrip().startswith("<"):
        raise InputError(
            "this is an XML file (a CLiFF-map?), not observations; "
            "load maps with the map functions",
            path,
        )


def _undecided(path: object, why: str) -> InputError:
    from cliffmap.io.observations.readers import FORMATS  # the registry imports this module

    choices = ", ".join(name for name in FORMATS if name != "auto")
    return InputError(
        f"cannot tell the format of this file ({why}); give it with --format, one of {choices}",
        path,
    )


def _floats(fields: list[str]) -> list[float] | None:
    try:
        return [float(field) for field in fields]
    except ValueError:
        return None


def _numbers(lines: list[str], delimiter: str | None, path: object) -> np.ndarray | None:
    """The sample lines as a float matrix; None if the first line is not numbers (a header).

    Lines that are not numbers, or have another field count than the first
    line, are left out (the reader will report them precisely) unless they
    are the majority.
    """
    rows = [_floats(split_line(line, delimiter)) for line in lines]
    if rows[0] is None:
        return None
    table = [row for row in rows if row is not None and len(row) == len(rows[0])]
    if 2 * len(table) < len(rows):
        raise _undecided(path, "most of the first lines are not rows of numbers")
    return np.array(table)


def _integers(column: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(column)) and np.all(column == np.round(column)))


def _six_columns(table: np.ndarray, path: object) -> str:
    """atc / thor (integer id in column 2) or station (integer id in column 6)."""
    id_second, id_last = _integers(table[:, 1]), _integers(table[:, 5])
    speed_angle = np.all(table[:, 4] >= 0) and np.all(np.abs(table[:, 5]) <= 2 * np.pi)
    if id_second and not id_last and speed_angle:
        return "atc" if np.median(table[:, 0]) > _EPOCH else "thor"
    if id_last and not id_second:
        return "station"
    raise _undecided(path, "6 numeric columns, but no integer id in column 2 or 6 alone")


def detect_format(path: str | Path) -> str:
    """The format name of an observations file, for :func:`~cliffmap.io.read`.

    Decided by the file name (``tracks.*.txt``: Edinburgh, ``obsmat*.txt``:
    ETH/UCY), the first line (the Edinburgh header or ``TRACK``/``Properties``
    lines, the THÖR-MAGNI header, any other header with ``x`` and ``y``
    columns: generic ``csv``), else by the number of numeric columns of the
    first lines and which of them hold integers (a person id in column 2 for
    ATC and THÖR, a location id in column 6 for the wind stations; the ATC
    1 Hz and THÖR layouts are identical: ``"atc"`` is returned for Unix epoch
    times, ``"thor"`` otherwise — they parse the same).  A ``.gz`` suffix is
    ignored.  A ROS1 bag (``#ROSBAG V2.0``) or a ROS2 bag folder (or its
    ``.db3``/``.mcap`` file beside ``metadata.yaml``) is ``"rosbag"``.

    Parameters
    ----------
    path : str or pathlib.Path
        An observations file, or a ROS2 bag folder.

    Raises
    ------
    InputError
        The file is missing or empty, is a CLiFF-map (netCDF, XML, or the
        10/11-column map CSV), or its format cannot be told; the message lists
        the ``--format`` choices.
    """
    if looks_like_rosbag(path):
        return "rosbag"
    data, lines = _head(path)
    _refuse_map(data, lines, path)
    name = Path(path).name.lower().removesuffix(".gz")
    if fnmatch.fnmatch(name, "tracks.*.txt"):
        return "edinburgh"
    if fnmatch.fnmatch(name, "obsmat*.txt"):
        return "eth-ucy"
    if not lines:
        raise InputError("file is empty", path)
    first = lines[0].strip()
    if _EDINBURGH.match(first):
        return "edinburgh"
    if _MAGNI.match(first.replace(" ", "")):
        return "thor-magni"
    delimiter = "," if "," in first else None
    table = _numbers(lines, delimiter, path)
    if table is None:
        return _with_header(first, sniff_delimiter("\n".join(lines)), path)
    columns = table.shape[1]
    if columns in (10, 11) and delimiter == ",":
        raise InputError(
            f"{columns} numeric columns: this looks like a CLiFF-map CSV (one row per "
            "mixture component), not observations",
            path,
        )
    if columns == 8 and delimiter is None:
        return "eth-ucy"
    if columns == 8 and _integers(table[:, 1]):
        return "atc"
    if columns == 6 and delimiter == ",":
        return _six_columns(table, path)
    raise _undecided(path, f"{columns} numeric columns separated by {delimiter or 'whitespace'}")


def _with_header(first: str, delimiter: str, path: object) -> str:
    """Generic ``csv`` for a header naming x and y; a map header or anything else is refused."""
    names = [name.strip() for name in split_line(first, delimiter)]
    if any(_MAP_COLUMNS.search(name) for name in names):
        raise InputError(
            "the header names covariances or weights: this looks like a CLiFF-map CSV, "
            "not observations",
            path,
        )
    if {"x", "y"} <= set(names):
        return "csv"
    raise _undecided(path, "not numeric and no header with x and y columns")
