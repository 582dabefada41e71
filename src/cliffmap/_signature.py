"""One parameter list for a function that hands all its arguments on to another.

>>> import math
>>> def logpdf(x, scale=1.0):
...     return -x / scale
>>> @same_parameters_as(logpdf)
... def pdf(*args, **kwargs):
...     return math.exp(logpdf(*args, **kwargs))
>>> import inspect
>>> str(inspect.signature(pdf)), pdf(2.0, scale=2.0) == math.exp(-1.0)
('(x, scale=1.0)', True)
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

__all__ = ["same_parameters_as"]

P = ParamSpec("P")
R = TypeVar("R")


def same_parameters_as(original: Callable[P, Any]) -> Callable[[Callable[..., R]], Callable[P, R]]:
    """Declare that the decorated function takes exactly the parameters of ``original``.

    For a function whose ``*args, **kwargs`` all go to ``original`` (``pdf``
    as ``exp`` of ``logpdf``, a method as the module function it calls with
    ``self`` first): type checkers and :func:`inspect.signature` (so the API
    reference) see ``original``'s parameters, with the decorated function's
    own return annotation, so the parameter list is written once.  A method
    (first parameter ``self``) keeps ``self`` in place of ``original``'s first
    parameter.

    Parameters
    ----------
    original : callable
        The function whose parameters the decorated one takes.

    Returns
    -------
    callable
        The decorator; it returns the function it decorates, its
        ``__signature__`` set.
    """

    def decorate(func: Callable[..., R]) -> Callable[P, R]:
        own = inspect.signature(func)
        parameters = list(inspect.signature(original).parameters.values())
        if parameters and next(iter(own.parameters), None) == "self":
            parameters[0] = own.parameters["self"]
        func.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
            parameters, return_annotation=own.return_annotation
        )
        return func

    return decorate
