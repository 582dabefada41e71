"""Ingest: observation files of any size to an observation store, in bounded memory.

:func:`ingest` writes the observations table that
:func:`cliffmap.io.inputs.read_inputs` would make of the same files — the same
rows, values and order, the same ``attrs`` — as an
:class:`~cliffmap.io.store.ObservationStore`, without ever holding it whole.

* Formats whose every line is one velocity (:data:`ROW_WISE`: the ATC and
  THÖR files carry their own speed and angle) are read ``chunk_rows`` lines
  at a time by the format's own reader, so memory is bounded by the chunk.
* Formats whose velocities are differences of consecutive detections of a
  track (Edinburgh, THÖR-MAGNI), or whose dithering draws one random stream
  over a file (Edinburgh, stations), or whose frame rate is inferred from a
  whole file (ETH/UCY), are read one whole file at a time: cutting them would
  split tracks or change the random numbers.  Memory is then bounded by the
  largest file, not by the collection.

What a build needs from the whole input is computed exactly on the way, so
that the plan costs no pass over the data: the extent, the first and last
time, and the sensor period, the median positive time step within each track
(:func:`~cliffmap.observations.estimate_period`).  The median of a stream is
exact because it is kept as counts of distinct step values (time steps of a
recording take few distinct values), with each track's last time carried from
one chunk to the next.
"""

from __future__ import annotations

import contextlib
import gzip
import itertools
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cliffmap.errors import InputError
from cliffmap.io import detect_format, read
from cliffmap.io.observations.text import GZIP_MAGIC, read_lines
from cliffmap.io.store import CELLS, METADATA, STORE_FORMAT, ObservationStore, cell_name
from cliffmap.observations import OPTIONAL_COLUMNS, session_shifts

__all__ = ["DEFAULT_CELL", "DEFAULT_CHUNK_ROWS", "ROW_WISE", "StepMedian", "ingest"]

#: Formats read in chunks of lines: every line is one velocity observation.
ROW_WISE = frozenset({"atc", "thor", "lhmp"})

#: Lines per chunk of a row-wise file (about 100 MB of table).
DEFAULT_CHUNK_ROWS = 1_000_000

#: Side of the square cells the store is partitioned into, m.
DEFAULT_CELL = 10.0


class StepMedian:
    """The median positive time step within tracks, over a stream of chunks.

    Equal to :func:`~cliffmap.observations.estimate_period` of the
    concatenated chunks when every track's rows come in time order across
    chunks (within a chunk, any order): the steps are those between
    consecutive times of a track, the last time of every track being carried
    to the next chunk, and the median is taken over counts of distinct step
    values, so memory grows with the number of tracks and of distinct steps,
    not of rows.
    """

    def __init__(self) -> None:
        self._last: dict[Any, float] = {}
        self._values = np.empty(0)
        self._counts = np.empty(0)

    def add(self, time: np.ndarray, track: np.ndarray, path: object, rows: np.ndarray) -> None:
        """Take a chunk's times and track ids (``rows``: source lines, for errors).

        Parameters
        ----------
        time : ndarray
            The chunk's times, s.
        track : ndarray
            Their track (or station) ids.
        path : str or os.PathLike
            The source file, for errors.
        rows : ndarray of int
            Their source lines, for errors.

        Raises
        ------
        InputError
            A track's rows go back in time across chunks.
        """
        codes, tracks = pd.factorize(track)
        last_here = pd.Series(time).groupby(codes).max().to_numpy()
        before = pd.Series(tracks).map(self._last).to_numpy(dtype=float)
        earlier = np.flatnonzero(time < before[codes])
        if earlier.size:
            raise InputError(
                f"track {tracks[codes[earlier[0]]]} goes back in time across chunks; ingest needs "
                "each track's rows in time order (sort the file, or a larger --chunk-rows)",
                path,
                int(rows[earlier[0]]),
                "time",
            )
        known = np.flatnonzero(np.isfinite(before))
        t = np.concatenate([before[known], time])
        g = np.concatenate([known, codes])
        order = np.lexsort((t, g))
        t, g = t[order], g[order]
        steps = np.diff(t)[g[1:] == g[:-1]]
        values, counts = np.unique(steps[steps > 0], return_counts=True)
        merged, inverse = np.unique(np.concatenate([self._values, values]), return_inverse=True)
        weights = np.concatenate([self._counts, counts])
        self._values = merged
        self._counts = np.bincount(inverse, weights=weights).astype(float, copy=False)
        self._last.update(zip(tracks, last_here, strict=True))

    def median(self) -> float:
        """The median step, s (``1.0`` without any positive step, as ``estimate_period``)."""
        n = int(self._counts.sum())
        if n == 0:
            return 1.0
        cumulative = np.cumsum(self._counts)

        def kth(k: int) -> float:
            return float(self._values[np.searchsorted(cumulative, k, side="right")])

        if n % 2:
            return kth(n // 2)
        return (kth(n // 2 - 1) + kth(n // 2)) / 2


def _line_chunks(path: Path, chunk_rows: int) -> Iterator[tuple[int, bytes]]:
    """``(lines before, text)`` of each run of ``chunk_rows`` lines (gzip decompressed)."""
    with open(path, "rb") as raw:
        gzipped = raw.read(2) == GZIP_MAGIC
        raw.seek(0)
        stream = gzip.GzipFile(fileobj=raw) if gzipped else raw
        lines = read_lines(stream, path)
        before = 0
        while chunk := list(itertools.islice(lines, chunk_rows)):
            yield before, b"".join(chunk)
            before += len(chunk)


def _chunk_tables(
    path: Path, fmt: str, options: dict[str, Any], chunk_rows: int, scratch: Path
) -> Iterator[pd.DataFrame]:
    """The observations of one file, as tables of at most ``chunk_rows`` source lines.

    A row-wise file is cut into runs of lines, each read by the format's reader
    from a scratch file; errors and rows name the original file and line.
    """
    if fmt not in ROW_WISE:
        yield read(path, format=fmt, **options)
        return
    part = scratch / "chunk.txt"
    for before, text in _line_chunks(path, chunk_rows):
        part.write_bytes(text)
        try:
            table = read(part, format=fmt, **options)
        except InputError as exc:
            if exc.message == "no observations" and exc.row is None:
                continue  # every line of this chunk was left out; the file may have more
            row = None if exc.row is None else exc.row + before
            raise InputError(exc.message, path, row, exc.column) from None
        table.index = pd.Index(table.index.to_numpy() + before, name="row")
        yield table


class _Cells:
    """One Parquet writer per cell of the store, opened on first use.

    Rows are buffered until ``flush_rows`` of them wait (small input files
    would otherwise give tiny row groups), then written cell by cell.
    """

    def __init__(self, folder: Path, size: float, flush_rows: int) -> None:
        self.folder, self.size, self.flush_rows = folder, size, flush_rows
        self.writers: dict[tuple[int, int], Any] = {}
        self.pending: list[pd.DataFrame] = []
        self.buffered = 0

    def write(self, frame: pd.DataFrame) -> None:
        self.pending.append(frame)
        self.buffered += len(frame)
        if self.buffered >= self.flush_rows:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self.pending:
            return
        frame = pd.concat(self.pending, ignore_index=True)
        self.pending, self.buffered = [], 0
        i = np.floor(frame["x"].to_numpy() / self.size).astype(np.int64)
        j = np.floor(frame["y"].to_numpy() / self.size).astype(np.int64)
        codes, cells = pd.factorize(pd.MultiIndex.from_arrays([i, j]))
        order = np.argsort(codes, kind="stable")
        bounds = np.searchsorted(codes[order], np.arange(len(cells) + 1))
        for c, cell in enumerate(cells):
            part = pa.Table.from_pandas(
                frame.iloc[order[bounds[c] : bounds[c + 1]]], preserve_index=False
            )
            writer = self.writers.get(cell)
            if writer is None:
                writer = pq.ParquetWriter(self.folder / cell_name(*cell), part.schema)
                self.writers[cell] = writer
            try:
                writer.write_table(part.cast(writer.schema))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError, ValueError) as exc:
                raise InputError(f"columns change type between inputs ({exc})") from None

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


def _replace_folder(staging: Path, output: Path) -> None:
    """Move the finished ``staging`` folder onto ``output`` (an older store is replaced)."""
    if output.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{output.name}.", suffix=".old", dir=output.parent))
        os.replace(output, old / output.name)
        os.replace(staging, output)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, output)


def ingest(
    paths: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    format: str = "auto",
    options: Sequence[dict[str, Any]] | None = None,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    cell: float = DEFAULT_CELL,
    progress: bool = False,
    reader_options: str = "{}",
) -> ObservationStore:
    """Convert observation files to an observation store.

    Parameters
    ----------
    paths : sequence of path
        Input files, as for :func:`cliffmap.io.inputs.read_inputs` (several files
        are sessions joined as :func:`~cliffmap.observations.concatenate`
        joins them).
    output : path
        The store folder; written beside it and renamed into place when
        complete, so an interrupted ingest leaves no half store (an older
        store there is replaced).
    format : str
        Input format (:data:`cliffmap.io.FORMATS`), ``"auto"`` per file.
    options : sequence of dict, optional
        Reader options of each file.
    chunk_rows : int
        Lines per chunk of a :data:`ROW_WISE` file.
    cell : float
        Side of the store's square cells, m.
    progress : bool
        Show a progress bar on stderr.
    reader_options : str
        The reader options as the command line records them in a map
        (JSON), kept in the metadata for the maps built from the store.

    Returns
    -------
    ObservationStore
        The store; ``metadata["sessions"]`` says per file what was left out.

    Raises
    ------
    InputError
        Any problem of an input file (naming file, row and column), inputs of
        different sensors, a track going back in time across chunks, or bad
        ``chunk_rows`` / ``cell``.
    """
    from tqdm.auto import tqdm

    if chunk_rows < 1:
        raise InputError(f"chunk_rows must be a positive number of lines, not {chunk_rows}")
    if not (math.isfinite(cell) and cell > 0):
        raise InputError(f"cell must be a positive size in m, not {cell}")
    files = [Path(p) for p in paths]
    options = list(options) if options is not None else [{}] * len(files)
    output = Path(output)
    parent = output.parent if str(output.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("output directory does not exist", parent)
    if output.exists() and not (output / METADATA).is_file():
        raise InputError("output exists and is not an observation store; not replacing it", output)
    staging = Path(tempfile.mkdtemp(prefix=f".{output.name}.", suffix=".tmp", dir=parent))
    scratch = Path(tempfile.mkdtemp(prefix=f".{output.name}.", suffix=".scratch", dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(staging, 0o777 & ~umask)  # mkdtemp makes it private; give it normal permissions
    (staging / CELLS).mkdir()
    cells = _Cells(staging / CELLS, float(cell), chunk_rows)
    sessions: list[dict[str, Any]] = []
    id_columns: list[str] = []
    seq = 0
    try:
        bar = tqdm(desc="ingesting", unit="obs", disable=not progress, leave=False)
        with bar, contextlib.ExitStack() as stack:
            stack.callback(cells.close)
            for k, (path, opts) in enumerate(zip(files, options, strict=True)):
                fmt = detect_format(path) if format == "auto" else format
                session = _ingest_session(
                    path, fmt, opts, chunk_rows, scratch, cells, (k, len(files) > 1, seq), bar
                )
                seq += session["rows"]
                sessions.append(session)
                id_columns = session["id_columns"]
            cells.flush()
        metadata = _metadata(sessions, id_columns, float(cell), sorted(cells.writers))
        metadata["reader_options"] = reader_options
        (staging / METADATA).write_text(json.dumps(metadata, indent=1))
        _replace_folder(staging, output)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        shutil.rmtree(staging, ignore_errors=True)
    return ObservationStore.open(output)


def _ingest_session(
    path: Path,
    fmt: str,
    options: dict[str, Any],
    chunk_rows: int,
    scratch: Path,
    cells: _Cells,
    place: tuple[int, bool, int],
    bar: Any,
) -> dict[str, Any]:
    """Write one input file's observations; return its facts for the metadata.

    ``place`` is the session number, whether ids get its prefix (several
    inputs), and the number of rows before it.
    """
    k, prefix, seq = place
    steps = StepMedian()
    source = str(path.resolve())  # as the readers record it
    facts: dict[str, Any] = {"source": source, "format": fmt, "rows": 0, "dropped": {}}
    lows, highs = [], []
    for table in _chunk_tables(path, fmt, options, chunk_rows, scratch):
        ids = [c for c in OPTIONAL_COLUMNS if c in table]
        if fmt in ROW_WISE:
            steps.add(table["time"].to_numpy(), table[ids[0]].to_numpy(), path, table.index)
        else:
            facts["period"] = float(table.attrs["period"])
        for key, count in table.attrs.get("dropped", {}).items():
            facts["dropped"][key] = facts["dropped"].get(key, 0) + int(count)
        facts.update(
            sensor=table.attrs["sensor"],
            dequantized=bool(table.attrs.get("dequantized", False)),
            id_columns=ids,
        )
        values = table[["time", "x", "y"]].to_numpy()
        lows.append(values.min(axis=0))
        highs.append(values.max(axis=0))
        frame = table.reset_index()
        if prefix:  # ids made distinct per session, as concatenate does
            for column in ids:
                frame[column] = f"{k}:" + frame[column].astype(str)
        frame["session"] = np.int32(k)
        frame["seq"] = seq + facts["rows"] + np.arange(len(frame), dtype=np.int64)
        cells.write(frame)
        facts["rows"] += len(frame)
        bar.update(len(frame))
    if facts["rows"] == 0:
        raise InputError("no observations", path)
    if fmt in ROW_WISE:
        facts["period"] = steps.median()
    low, high = np.min(lows, axis=0), np.max(highs, axis=0)
    facts.update(time=[low[0], high[0]], x=[low[1], high[1]], y=[low[2], high[2]])
    return facts


def _metadata(
    sessions: list[dict[str, Any]], id_columns: list[str], cell: float, cells: list
) -> dict[str, Any]:
    """The store's metadata: the sessions and what :func:`concatenate` makes of them.

    As :func:`~cliffmap.observations.concatenate`: sessions with Unix epoch
    times keep them, the others are shifted to start one of their periods
    after the sessions before them end
    (:func:`~cliffmap.observations.session_shifts`); the period is the
    smallest session's.
    """
    sensors = {s["sensor"] for s in sessions}
    if len(sensors) > 1:
        raise InputError(f"cannot combine inputs of different sensors: {sorted(sensors)}")
    shifts = session_shifts([tuple(s["time"]) for s in sessions], [s["period"] for s in sessions])
    return {
        "format": STORE_FORMAT,
        "rows": sum(s["rows"] for s in sessions),
        "sensor": sessions[0]["sensor"],
        "period": min(s["period"] for s in sessions),
        "dequantized": all(s["dequantized"] for s in sessions),
        "source": ";".join(s["source"] for s in sessions),
        "input_format": sessions[0]["format"],
        "extent": [
            min(s["x"][0] for s in sessions),
            max(s["x"][1] for s in sessions),
            min(s["y"][0] for s in sessions),
            max(s["y"][1] for s in sessions),
        ],
        "span": [
            min(s["time"][0] + d for s, d in zip(sessions, shifts, strict=True)),
            max(s["time"][1] + d for s, d in zip(sessions, shifts, strict=True)),
        ],
        "shifts": shifts,
        "id_columns": id_columns,
        "cell": cell,
        "cells": [[int(i), int(j)] for i, j in cells],
        "sessions": sessions,
    }
