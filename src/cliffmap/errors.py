"""User-facing errors.

Every problem with a user's input (a file, a value, an option) is raised as
:class:`InputError`, which carries where the problem is: the file, the 1-based
row (line of the file, header included) and the column.  The command line
prints it as one line and exits with status 2; the library lets it propagate
so that callers can catch it.
"""

from __future__ import annotations

__all__ = ["ConvergenceWarning", "InputError", "MapFormatError", "reason"]


class InputError(ValueError):
    """A problem in user input, located by file, row and column.

    Parameters
    ----------
    message : str
        What is wrong, in words a user understands.
    path : str or os.PathLike, optional
        The file the problem is in.
    row : int, optional
        1-based line number in the file (the header, if any, is line 1).
    column : str, optional
        Column name (or 1-based column number as a string).
    """

    def __init__(
        self,
        message: str,
        path: object | None = None,
        row: int | None = None,
        column: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.row = row
        self.column = column
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.column is not None:
            where.append(f"column {self.column}")
        prefix = ", ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class MapFormatError(InputError):
    """A map file that cannot be read: unknown version, corrupt, or malformed.

    Parameters
    ----------
    message : str
        What is wrong with the file.
    path : str or os.PathLike, optional
        The map file.
    row : int, optional
        1-based line number, for text formats.
    column : str, optional
        Field or column name.
    """


def reason(exc: BaseException) -> str:
    """What a library's exception says, on one line: ``"KeyError: 'op'"``.

    For the message of an :class:`InputError` translating an error raised
    inside a library (a corrupt file's many exception types).

    Parameters
    ----------
    exc : BaseException
        The exception.
    """
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class ConvergenceWarning(UserWarning):
    """EM stopped at ``max_iter`` before meeting ``tol`` (scikit-learn's warning of that name)."""
