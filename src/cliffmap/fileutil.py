"""Writing files safely: a complete new file or the old one, never half of one."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from cliffmap.errors import InputError

__all__ = ["atomic_path"]


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success.

    A symbolic link is followed (the file it points to is replaced); a target
    that exists but is not a regular file (a device such as ``/dev/null``, a
    FIFO, a directory) is refused with :class:`~cliffmap.errors.InputError`.
    The temporary file lives in the same directory, so the final
    :func:`os.replace` is atomic on POSIX and Windows: readers see either the
    previous file or the complete new one.  On any exception (including
    ``KeyboardInterrupt``) the temporary file is removed and ``target`` is
    left untouched; an :class:`OSError` of the writing (a full disk, say) is
    raised as :class:`~cliffmap.errors.InputError` naming ``target``.

    Parameters
    ----------
    target : str or os.PathLike
        The file to write.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "out.txt") as tmp:
    ...     _ = tmp.write_text("complete")
    >>> (d / "out.txt").read_text()
    'complete'
    """
    target = Path(target)
    if target.is_symlink():
        target = target.resolve()  # write the file the link points to; keep the link
    if target.exists() and not target.is_file():
        raise InputError("output exists and is not a regular file; refusing to replace it", target)
    directory = target.parent if str(target.parent) else Path(".")
    prefix = f".{target.name[:200]}."
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=directory)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it normal permissions
        os.replace(tmp, target)
    except OSError as exc:
        raise InputError(f"cannot write the file ({exc.strerror or exc})", target) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
