"""Old keyword names kept working for one release (CHANGELOG.md).

>>> @renamed_keywords(n="n_samples")
... def draw(n_samples):
...     return n_samples
>>> draw(n_samples=3)
3
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["renamed_keywords"]

F = TypeVar("F", bound=Callable[..., Any])


def renamed_keywords(**renames: str) -> Callable[[F], F]:
    """Let a function take each keyword ``old`` of ``renames`` as its new name ``renames[old]``.

    The old name gives a :class:`DeprecationWarning` naming the new one; both
    together are a :class:`TypeError`.
    """

    def decorator(func: F) -> F:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            for old, new in renames.items():
                if old in kwargs:
                    if new in kwargs:
                        raise TypeError(
                            f"{func.__name__}() got {new}= and its old name {old}=; give {new}="
                        )
                    warnings.warn(
                        f"{func.__name__}({old}=...) is now {func.__name__}({new}=...); "
                        "the old name goes in the next release",
                        DeprecationWarning,
                        stacklevel=2,
                    )
                    kwargs[new] = kwargs.pop(old)
            return func(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorator
