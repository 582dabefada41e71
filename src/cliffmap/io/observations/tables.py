"""Delimited text tables with exact line numbers, shared by the CSV-like readers.

The fast path is one :func:`pandas.read_csv` over the whole text.  Only when it
fails, or finds a missing or non-finite number or a short line, is the text
parsed again line by line, which reports the first bad line and column
precisely (or returns the table, e.g. when the fast path only tripped over a
whitespace-only line).  Blank lines are skipped but counted, so the ``row``
index is the line number in the file (a quoted field spanning lines is not
supported).
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pandas as pd

from cliffmap.errors import InputError

__all__ = [
    "column_namer",
    "first_line",
    "pick_layout",
    "read_table",
    "require",
    "sniff_delimiter",
    "split_line",
    "whole_numbers",
]

SNIFFED_DELIMITERS = ",;\t|"


def split_line(line: str, delimiter: str | None) -> list[str]:
    """The fields of one line; ``delimiter=None`` splits at runs of whitespace.

    Parameters
    ----------
    line : str
        One line.
    delimiter : str or None
        The field separator (None: runs of whitespace).
    """
    if delimiter is None:
        return line.split()
    try:
        return next(csv.reader([line], delimiter=delimiter), [])
    except csv.Error:  # e.g. a field above csv.field_size_limit()
        return line.split(delimiter)


def field_column(line_prefix: str, names: Sequence[str], delimiter: str | None) -> str:
    """Name of the field in which the text ``line_prefix`` (start of a line) ends."""
    if delimiter is None:
        index = len(line_prefix.split()) - (0 if line_prefix[-1:].isspace() else 1)
    else:
        index = line_prefix.count(delimiter)
    index = max(index, 0)
    return names[index] if index < len(names) else str(index + 1)


def sniff_delimiter(text: str) -> str:
    """The field separator of ``text``, one of ``, ; <tab> |``.

    :class:`csv.Sniffer` on the first 20 lines; when it cannot decide (it
    needs consistent lines), the candidate most frequent in the first line,
    else ``,``.

    Parameters
    ----------
    text : str
        The start of the file.
    """
    sample = "\n".join(text.split("\n", 20)[:20])
    try:
        return csv.Sniffer().sniff(sample, delimiters=SNIFFED_DELIMITERS).delimiter
    except csv.Error:
        header = first_line(text)
        return max(SNIFFED_DELIMITERS, key=lambda c: (header.count(c), c == ","))


def first_line(text: str) -> str:
    """The first non-blank line of ``text`` (empty if there is none).

    Parameters
    ----------
    text : str
        The file's text.
    """
    match = re.search(r"^[ \t]*\S.*$", text, re.MULTILINE)
    return "" if match is None else match[0]


def pick_layout(
    line: str, layouts: Sequence[Sequence[str]], delimiter: str | None
) -> Sequence[str]:
    """The layout (field names) with as many fields as ``line``, else the first one.

    Parameters
    ----------
    line : str
        A data line.
    layouts : sequence of sequence of str
        Candidate field names per layout.
    delimiter : str or None
        The field separator (None: runs of whitespace).
    """
    count = len(split_line(line, delimiter))
    return next((names for names in layouts if len(names) == count), layouts[0])


def column_namer(
    delimiter: str | None, layouts: Sequence[Sequence[str]] | None = None
) -> Callable[[str], str]:
    """A ``column_at`` for :func:`~cliffmap.io.observations.text.read_text`.

    It names the field in which the text before an undecodable byte ends,
    by ``layouts`` (see :func:`pick_layout`) or, when None, by the header
    (line 1).

    Parameters
    ----------
    delimiter : str or None
        The field separator (None: runs of whitespace).
    layouts : sequence of sequence of str, optional
        Candidate field names per layout; default the header.
    """

    def column_at(before: str) -> str:
        if layouts is None:
            header = before.partition("\n")[0]
            names: Sequence[str] = [name.strip() for name in split_line(header, delimiter)]
        else:
            names = pick_layout(first_line(before), layouts, delimiter)
        return field_column(before[before.rfind("\n") + 1 :], names, delimiter)

    return column_at


def _lines(
    text: str, path: object, delimiter: str | None, first: int
) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of every line from line ``first`` on (1-based)."""
    if delimiter is None:
        for number, line in enumerate(text.split("\n")[first - 1 :], first):
            yield number, line.split()
        return
    reader = csv.reader(io.StringIO(text), delimiter=delimiter)
    try:
        for fields in reader:
            if reader.line_num >= first:
                yield reader.line_num, fields
    except csv.Error as exc:
        raise InputError(f"malformed line ({exc})", path, reader.line_num) from None


def _number(token: str) -> tuple[float, str | None]:
    """The value of ``token`` and why it is not a finite number (None if it is)."""
    token = token.strip()
    try:
        value = float(token)
    except ValueError:
        return math.nan, (f"{token!r} is not a number" if token else "value is missing")
    return value, (None if math.isfinite(value) else f"value {token!r} is not finite")


def _scan(
    text: str,
    path: object,
    names: Sequence[str],
    numeric: Sequence[str],
    delimiter: str | None,
    first: int,
) -> pd.DataFrame:
    """The slow path: parse line by line, raising at the first bad line and column."""
    wanted = [(i, name) for i, name in enumerate(names) if name in numeric]
    shown = "whitespace" if delimiter is None else repr(delimiter)
    rows, records = [], []
    for number, fields in _lines(text, path, delimiter, first):
        if len(fields) <= 1 and not "".join(fields).strip():
            continue
        if len(fields) != len(names):
            hint = f" (is the delimiter {shown}?)" if len(fields) == 1 else ""
            column = names[len(fields)] if len(fields) < len(names) else str(len(names) + 1)
            found = f"{len(fields)} field" + ("" if len(fields) == 1 else "s")
            raise InputError(
                f"{found}, expected {len(names)} separated by {shown}{hint}",
                path,
                number,
                column,
            )
        record: list[object] = list(fields)
        for i, name in wanted:
            record[i], problem = _number(fields[i])
            if problem:
                raise InputError(problem, path, number, name)
        rows.append(number)
        records.append(record)
    frame = pd.DataFrame(records, columns=list(names), index=pd.Index(rows, name="row"))
    return frame.astype({name: (float if name in numeric else "str") for name in names})


def read_table(
    text: str,
    path: object,
    *,
    names: Sequence[str] | None = None,
    required: Sequence[str] = (),
    numeric: Sequence[str] | None = None,
    delimiter: str | None = ",",
) -> pd.DataFrame:
    """Parse a delimited table, indexed by the 1-based line number (``"row"``).

    Parameters
    ----------
    text : str
        The whole file.
    path : str
        The file, for error messages.
    names : sequence of str, optional
        Headerless table: the names of its fields, in order; every non-blank
        line must have exactly these fields.  Default: line 1 is a header.
    required : sequence of str
        With a header: the columns that must be present.
    numeric : sequence of str, optional
        Columns that must hold finite numbers (read as float64); the other
        columns are read as text.  Default: all of ``names``.
    delimiter : str or None
        Field separator; None for runs of whitespace.

    Returns
    -------
    pandas.DataFrame
        One row per non-blank data line, columns named by ``names`` or the
        header.

    Raises
    ------
    InputError
        Empty file, header without data, missing column, a line with the wrong
        number of fields, a missing, non-numeric or non-finite number; naming
        the file, line and column.
    """
    if not text.strip():
        raise InputError("file is empty", path)
    first = 1
    if names is None:
        header, _, body = text.partition("\n")
        names = [name.strip() for name in split_line(header, delimiter)]
        missing = [name for name in required if name not in names]
        if missing:
            raise InputError(
                f"missing column(s) {', '.join(map(repr, missing))}; the header has "
                f"{', '.join(map(repr, names))} (delimiter {delimiter!r})",
                path,
                1,
                missing[0],
            )
        if not body.strip():
            raise InputError("a header but no data rows", path, 2)
        first = 2
    numeric = list(names if numeric is None else numeric)
    frame = _parse(text, names, numeric, delimiter, first)
    if frame is not None:
        frame = _checked(frame, text, names, numeric, delimiter, first)
    if frame is None:
        return _scan(text, path, names, numeric, delimiter, first)
    return frame


def _checked(
    frame: pd.DataFrame,
    text: str,
    names: Sequence[str],
    numeric: list[str],
    delimiter: str | None,
    first: int,
) -> pd.DataFrame | None:
    """The fast path's table without blank lines, or None if the slow path must decide.

    None when a number is missing or not finite, or when a line may lack
    fields: pandas fills missing trailing fields with NaN, which only numeric
    columns reveal, so the delimiters are counted too (a quoted delimiter
    makes this fail safe).  Blank lines, all-NaN rows without delimiters, are
    dropped.
    """
    blank = frame.isna().all(axis=1).to_numpy()
    frame = frame.loc[~blank]
    if not np.isfinite(frame[numeric].to_numpy(dtype=float)).all():
        return None
    data = text if first == 1 else text.partition("\n")[2]
    if delimiter is not None and data.count(delimiter) != (len(names) - 1) * len(frame):
        return None
    return frame


def _parse(
    text: str, names: Sequence[str], numeric: list[str], delimiter: str | None, first: int
) -> pd.DataFrame | None:
    """The fast path: the table (blank lines give all-NaN rows), or None."""
    try:
        frame = pd.read_csv(
            io.StringIO(text),
            sep=r"\s+" if delimiter is None else delimiter,
            header=None,
            skiprows=first - 1,
            skip_blank_lines=False,
            index_col=False,
            dtype={i: (float if name in numeric else str) for i, name in enumerate(names)},
        )
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return None
    if frame.shape[1] != len(names):
        return None
    frame.columns = list(names)
    frame.index = pd.RangeIndex(first, first + len(frame), name="row")
    return frame


def require(ok: np.ndarray, frame: pd.DataFrame, path: object, column: str, message: str) -> None:
    """Raise ``InputError(message)`` at the first row of ``frame`` where ``ok`` is False.

    Parameters
    ----------
    ok : ndarray of bool
        Per row of ``frame``, whether it passes.
    frame : pandas.DataFrame
        The parsed rows (index: source line).
    path : str or os.PathLike
        The file, for the message.
    column : str
        The column checked, for the message.
    message : str
        What is wrong.
    """
    bad = np.flatnonzero(~np.asarray(ok, dtype=bool))
    if bad.size:
        raise InputError(message, path, int(frame.index[bad[0]]), column)


def whole_numbers(frame: pd.DataFrame, column: str, path: object) -> np.ndarray:
    """``frame[column]`` as int64, or InputError at the first value that is not an integer id.

    Parameters
    ----------
    frame : pandas.DataFrame
        The parsed rows (index: source line).
    column : str
        The id column.
    path : str or os.PathLike
        The file, for the message.
    """
    values = frame[column].to_numpy(dtype=float)
    whole = (values == np.round(values)) & (np.abs(values) <= 2**53)
    require(whole, frame, path, column, "not a whole number (an id)")
    return values.astype(np.int64)
