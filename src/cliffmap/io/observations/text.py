"""Reading a file as text: gzip, UTF-8 and operating-system errors as :class:`InputError`.

What a reader holds is bounded while it is read: at most
:data:`~cliffmap.limits.MAX_INPUT_BYTES` of (decompressed) content and lines of
at most :data:`~cliffmap.limits.MAX_LINE_BYTES`, so
that a small gzip file expanding to gigabytes, or a file that is one huge
line, is a one-line error rather than memory exhausted.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NoReturn

from cliffmap import limits
from cliffmap.errors import InputError

__all__ = ["read_bytes", "read_lines", "read_text"]

GZIP_MAGIC = b"\x1f\x8b"

_CHUNK = 2**20
"""Bytes read at a time (or the line limit, if smaller: see :func:`_bounded`)."""


@contextlib.contextmanager
def _opened(path: str | Path) -> Iterator[io.BufferedIOBase]:
    """``path`` opened for reading bytes, gzip decompressed; its errors as :class:`InputError`."""
    try:
        with open(path, "rb") as stream:
            gzipped = stream.read(2) == GZIP_MAGIC
            stream.seek(0)
            if not gzipped:
                yield stream
                return
            with gzip.GzipFile(fileobj=stream) as unzipped:
                yield unzipped
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except IsADirectoryError:
        raise InputError("is a directory, not a file", path) from None
    except PermissionError:
        raise InputError("permission denied", path) from None
    except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
        raise InputError(f"corrupt gzip file ({exc})", path) from None
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror or exc})", path) from None


def _too_long(row: int, path: object) -> InputError:
    return InputError(
        f"line longer than {limits.mebibytes(limits.MAX_LINE_BYTES)}: not a text file of "
        "observations",
        path,
        row,
    )


def _bounded(stream: io.BufferedIOBase, path: object) -> bytearray:
    """All of ``stream``; InputError past the size or the line limit (:mod:`cliffmap.limits`).

    A line within one chunk is shorter than the chunk, so only the line running
    across chunks (``line``: its bytes so far) needs counting.
    """
    data = bytearray()
    line = 0
    size = max(1, min(_CHUNK, limits.MAX_LINE_BYTES))
    while chunk := stream.read(size):
        first = chunk.find(b"\n")
        if line + (len(chunk) if first < 0 else first) > limits.MAX_LINE_BYTES:
            raise _too_long(data.count(b"\n") + 1, path)
        line = line + len(chunk) if first < 0 else len(chunk) - chunk.rfind(b"\n") - 1
        data += chunk
        if len(data) > limits.MAX_INPUT_BYTES:
            raise InputError(
                f"more than {limits.mebibytes(limits.MAX_INPUT_BYTES)} of text (decompressed): "
                "too large to read whole; `cliffmap ingest` reads large files in chunks, "
                "or raise CLIFFMAP_MAX_INPUT_MB",
                path,
            )
    return data


def read_bytes(path: str | Path, limit: int | None = None) -> bytes:
    """The content of ``path`` (decompressed if it is gzip), at most ``limit`` bytes.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (gzip is recognised by its magic bytes).
    limit : int, optional
        Read at most this many bytes (a head: no limit is checked); default
        all of it, within the limits of :mod:`cliffmap.limits`.

    Raises
    ------
    InputError
        The file does not exist, is a directory, cannot be read, is a corrupt
        gzip file, or is larger than :data:`~cliffmap.limits.MAX_INPUT_BYTES`
        (decompressed) or has a line longer than
        :data:`~cliffmap.limits.MAX_LINE_BYTES`.
    """
    with _opened(path) as stream:
        return stream.read(limit) if limit is not None else bytes(_bounded(stream, path))


def read_lines(stream: io.BufferedIOBase, path: object) -> Iterator[bytes]:
    """The lines of ``stream`` (each with its newline), each within the line limit.

    Parameters
    ----------
    stream : binary file
        Open for reading.
    path : str or os.PathLike
        Its file, for errors.

    Raises
    ------
    InputError
        A line longer than :data:`~cliffmap.limits.MAX_LINE_BYTES`, naming its row.
    """
    row = 0
    while line := stream.readline(limits.MAX_LINE_BYTES + 1):
        row += 1
        if len(line) > limits.MAX_LINE_BYTES:
            raise _too_long(row, path)
        yield line


def read_text(path: str | Path, column_at: Callable[[str], str] | None = None) -> str:
    """The content of ``path`` as UTF-8 text (gzip decompressed, BOM dropped, CRLF to LF).

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    column_at : callable, optional
        Names the column of an undecodable byte: called with all the text
        before it (so it can see the header and the start of the line).
        Default: the character position in the line.

    Raises
    ------
    InputError
        As :func:`read_bytes`, or a byte that is not UTF-8 or a carriage
        return that does not end a line (which would make line numbers
        ambiguous), naming its row and column.
    """
    with _opened(path) as stream:
        data = _bounded(stream, path)
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        before = data[: exc.start].decode("utf-8")
        _raise_at(before, f"byte 0x{data[exc.start]:02x} is not UTF-8 text", path, column_at)
    if "\r" in text:
        text = text.replace("\r\n", "\n")
        if "\r" in text:
            before = text[: text.index("\r")]
            _raise_at(before, "carriage return (\\r) inside a line", path, column_at)
    return text


def _raise_at(
    before: str, message: str, path: object, column_at: Callable[[str], str] | None
) -> NoReturn:
    """Raise ``InputError(message)`` at the character after the text ``before``."""
    line = before[before.rfind("\n") + 1 :]
    column = column_at(before) if column_at else f"character {len(line) + 1}"
    raise InputError(message, path, before.count("\n") + 1, column)
