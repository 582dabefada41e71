"""Reading a file as text: gzip, UTF-8 and operating-system errors as :class:`InputError`."""

from __future__ import annotations

import gzip
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from cliffmap.errors import InputError

__all__ = ["read_bytes", "read_text"]

GZIP_MAGIC = b"\x1f\x8b"


def read_bytes(path: str | Path, limit: int | None = None) -> bytes:
    """The content of ``path`` (decompressed if it is gzip), at most ``limit`` bytes.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (gzip is recognised by its magic bytes).
    limit : int, optional
        Read at most this many bytes; default all.

    Raises
    ------
    InputError
        The file does not exist, is a directory, cannot be read, or is a
        corrupt gzip file.
    """
    try:
        with open(path, "rb") as stream:
            gzipped = stream.read(2) == GZIP_MAGIC
            stream.seek(0)
            if not gzipped:
                return stream.read(-1 if limit is None else limit)
            with gzip.GzipFile(fileobj=stream) as unzipped:
                return unzipped.read(-1 if limit is None else limit)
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
    data = read_bytes(path)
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
