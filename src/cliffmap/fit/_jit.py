"""Compiling the kernels with Numba, cached on disk where a cache can be written.

Numba caches a compiled function beside its source (``__pycache__``), else in
the user's cache folder; where neither is writable (a system or read-only
install, a locked-down home) ``cache=True`` fails with "cannot cache function
... no locator available".  :func:`njit` then caches in a folder of the
system's temporary directory, or compiles without caching, and says so once
on stderr.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba

__all__ = ["njit"]

_said: list[str] = []


def _fallback_folder() -> str | None:
    """A writable cache folder of this user in the temporary directory, or None."""
    folder = Path(tempfile.gettempdir()) / f"cliffmap-numba-{os.getuid()}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return None
    return str(folder) if os.access(folder, os.W_OK) else None


def _say_once(message: str) -> None:
    if not _said:
        print(f"cliffmap: note: {message}", file=sys.stderr)
    _said.append(message)


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(cache=True, **options)``, falling back where no cache can be written.

    Parameters
    ----------
    **options
        Numba's options (``parallel``, ``fastmath``).
    """

    def decorate(function: Callable[..., Any]) -> Any:
        try:
            return numba.njit(cache=True, **options)(function)
        except RuntimeError as exc:
            if "cannot cache" not in str(exc):
                raise
        folder = _fallback_folder()
        if folder is not None:
            # Numba's own NUMBA_CACHE_DIR, read for each function it caches
            numba.config.CACHE_DIR = folder  # type: ignore[attr-defined]
            try:
                compiled = numba.njit(cache=True, **options)(function)
            except RuntimeError:
                pass
            else:
                _say_once(
                    f"the package folder is not writable; compiled kernels cached in {folder}"
                )
                return compiled
        _say_once("no writable cache folder; the kernels are compiled again in every process")
        return numba.njit(**options)(function)

    return decorate
