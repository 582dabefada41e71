"""An observation store: an observations table as spatially partitioned Parquet.

Written by :func:`cliffmap.io.ingest.ingest`; read tile by tile by
:func:`cliffmap.build.driver.build_tiled`, so that a map can be built from more
observations than fit in memory.  A store is a folder::

    STORE/cliffmap-observations.json   what a plan needs, and where it came from
    STORE/cells/x<i>_y<j>.parquet      the observations in the square cell
                                       [i·cell, (i+1)·cell) × [j·cell, (j+1)·cell)

Each cell file holds the columns of an observations table
(:mod:`cliffmap.observations`: ``time, x, y, theta, speed`` and the id
column) plus ``row`` (source line), ``session`` (which input file) and
``seq`` (the row's place in the table :func:`cliffmap.io.inputs.read_inputs`
makes of the same files).  Times are stored as read; the clock shift that
places sessions without Unix epoch times after the others
(:func:`~cliffmap.observations.concatenate`) is in the metadata and applied
on reading, with the same floating-point operation.

The metadata hold the extent, the time span, the sensor and its period,
computed exactly over the whole input at ingest: a build's plan needs no pass
over the data.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cliffmap.build.tiles import Box
from cliffmap.errors import InputError

__all__ = ["METADATA", "STORE_FORMAT", "ObservationStore", "is_store"]

METADATA = "cliffmap-observations.json"
STORE_FORMAT = "cliffmap-observations-1"
CELLS = "cells"

_KINDS: tuple[tuple[str, type | tuple[type, ...], tuple[str, ...]], ...] = (
    ("an integer", int, ("rows",)),
    ("a number", (int, float), ("period", "cell")),
    ("a string", str, ("sensor", "source", "input_format")),
    ("true or false", bool, ("dequantized",)),
    ("a list", list, ("extent", "span", "shifts", "id_columns", "cells", "sessions")),
)
"""The metadata a store must have: what each kind is in words, its type, the keys of that kind."""

_LENGTHS = {"extent": 4, "span": 2}
"""The lists of numbers of a fixed length."""


def is_store(path: str | Path) -> bool:
    """Whether ``path`` is a folder written by :func:`cliffmap.io.ingest.ingest`.

    Parameters
    ----------
    path : str or pathlib.Path
        A file or folder.
    """
    return (Path(path) / METADATA).is_file()


@dataclass(frozen=True)
class ObservationStore:
    """A store opened for reading (picklable: it is its path and metadata).

    Attributes
    ----------
    path : pathlib.Path
    metadata : dict
        The content of ``cliffmap-observations.json``.
    """

    path: Path
    metadata: dict[str, Any]

    @classmethod
    def open(cls, path: str | Path) -> ObservationStore:
        """Open a store.

        Parameters
        ----------
        path : str or pathlib.Path
            The store's folder.

        Raises
        ------
        InputError
            Not a store, or one of an unknown format.
        """
        path = Path(path)
        try:
            metadata = json.loads((path / METADATA).read_text())
        except (OSError, ValueError):
            raise InputError(f"not an observation store (no readable {METADATA})", path) from None
        if not isinstance(metadata, dict) or metadata.get("format") != STORE_FORMAT:
            found = metadata.get("format") if isinstance(metadata, dict) else None
            raise InputError(f"unknown store format {found!r}", path)
        for what, kind, keys in _KINDS:
            for key in keys:
                length = _LENGTHS.get(key)
                if not isinstance(metadata.get(key), kind) or (
                    length is not None and len(metadata[key]) != length
                ):
                    expected = what if length is None else f"a list of {length} numbers"
                    raise InputError(f"{METADATA}: key {key!r} missing or not {expected}", path)
        return cls(path.resolve(), metadata)

    @property
    def attrs(self) -> dict[str, Any]:
        """The ``attrs`` the observations table of the same inputs would carry."""
        keys = ("sensor", "period", "dequantized", "source")
        return {
            **{key: self.metadata[key] for key in keys},
            "format": self.metadata["input_format"],
        }

    @property
    def extent(self) -> Box:
        """``(x_min, x_max, y_min, y_max)`` of all observations, m."""
        return tuple(self.metadata["extent"])

    @property
    def span(self) -> tuple[float, float]:
        """First and last time of all observations (sessions placed in order), s."""
        return tuple(self.metadata["span"])

    def __len__(self) -> int:
        return int(self.metadata["rows"])

    @property
    def id_columns(self) -> tuple[str, ...]:
        """The optional id columns (``track_id``, ``station_id``) the store holds."""
        return tuple(self.metadata["id_columns"])

    def read(self, box: Box | None = None, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """The observations inside ``box`` (default all), in table order.

        Only the cell files that meet the box are opened, and of them only
        the row groups whose x/y statistics meet it (Parquet predicate
        pushdown).  The result has the index ``row`` and the columns of the
        table :func:`cliffmap.io.inputs.read_inputs` makes of the same inputs, plus
        ``session``; or only ``columns`` of them (and no index).

        Parameters
        ----------
        box : (x_min, x_max, y_min, y_max), optional
            The region, m; default everything.
        columns : sequence of str, optional
            Only these columns.
        """
        import pyarrow as pa
        import pyarrow.dataset as ds

        files = self._cells(box)
        every = ["time", "x", "y", "theta", "speed", *self.metadata["id_columns"], "row"]
        wanted = every if columns is None else list(columns)
        columns = list(dict.fromkeys([*wanted, "session", "seq"]))
        if not files:
            frame = pd.DataFrame({c: np.empty(0) for c in columns})
        else:
            where = None
            if box is not None:
                x, y = ds.field("x"), ds.field("y")
                where = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
            try:
                dataset = ds.dataset(files, format="parquet")
                table = dataset.to_table(columns=columns, filter=where, use_threads=False)
            except (pa.ArrowException, OSError) as exc:
                raise _unreadable(files, exc) from None
            frame = table.to_pandas()
        frame = frame.iloc[np.argsort(frame["seq"].to_numpy(), kind="stable")]
        shifts = np.asarray(self.metadata["shifts"], dtype=float)
        session = frame["session"].to_numpy().astype(np.int64)
        frame["time"] = frame["time"].to_numpy() + shifts[session]
        out = frame.drop(columns="seq")
        out = out.set_index("row") if "row" in out else out[wanted].reset_index(drop=True)
        out.attrs = self.attrs
        return out

    def _cells(self, box: Box | None) -> list[str]:
        """The cell files meeting ``box``."""
        size = float(self.metadata["cell"])
        slack = 1e-6 * size  # floor(x / size) may put x a rounding error outside its cell
        files = []
        for i, j in self.metadata["cells"]:
            if box is None or (
                i * size - slack <= box[1]
                and (i + 1) * size + slack >= box[0]
                and j * size - slack <= box[3]
                and (j + 1) * size + slack >= box[2]
            ):
                files.append(str(self.path / CELLS / cell_name(i, j)))
        return files


def _unreadable(files: list[str], exc: Exception) -> InputError:
    """The error of a store whose cell files cannot be read: naming the first bad one."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for name in files:
        try:
            pq.read_metadata(name)
        except (pa.ArrowException, OSError) as bad:
            exc = bad
            break
    else:
        name = str(Path(files[0]).parent)
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return InputError(f"corrupt or truncated store cell ({reason})", name)


def cell_name(i: int, j: int) -> str:
    """File name of the cell ``(i, j)``."""
    return f"x{i}_y{j}.parquet"
