"""Small circular statistics on angles in radians.

Hand-written because ``scipy.stats.circmean`` takes no weights and the rest is
one line each; astropy's ``stats.circstats`` has them but costs ~60 MB for
three formulas.  References: Mardia & Jupp, *Directional Statistics*, 2000,
§2.2–2.3 (mean direction, mean resultant length, circular standard deviation).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "angle_difference",
    "circular_mean",
    "circular_std",
    "mean_resultant_length",
    "wrap_angle",
]

TWO_PI = 2.0 * np.pi


def wrap_angle(theta: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to ``[0, 2π)``.

    ``np.mod`` can return exactly ``2π`` for tiny negative inputs; those are
    mapped to 0 so that the interval is half-open as documented.

    Parameters
    ----------
    theta : array_like
        Angles, rad.
    """
    wrapped = np.mod(np.asarray(theta, dtype=float), TWO_PI)
    return np.where(wrapped >= TWO_PI, 0.0, wrapped)


def angle_difference(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Signed shortest difference ``a - b`` wrapped to ``[-π, π)``.

    Parameters
    ----------
    a, b : array_like
        Angles, rad (broadcast).
    """
    return np.mod(np.asarray(a, dtype=float) - np.asarray(b, dtype=float) + np.pi, TWO_PI) - np.pi


def _resultant(
    theta: ArrayLike, weights: ArrayLike | None, axis: int | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    theta = np.asarray(theta, dtype=float)
    w = np.ones_like(theta) if weights is None else np.broadcast_to(weights, theta.shape)
    total = np.sum(w, axis=axis)
    c = np.sum(w * np.cos(theta), axis=axis) / total
    s = np.sum(w * np.sin(theta), axis=axis) / total
    return c, s


def circular_mean(
    theta: ArrayLike, weights: ArrayLike | None = None, axis: int | None = None
) -> NDArray[np.float64]:
    r"""Weighted mean direction in ``[0, 2π)``.

    .. math:: \bar\theta = \operatorname{atan2}\Big(\sum_i w_i \sin\theta_i,
              \sum_i w_i \cos\theta_i\Big)

    (Mardia & Jupp 2000, eq. 2.2.4, with weights).

    Parameters
    ----------
    theta : array_like
        Angles, rad.
    weights : array_like, optional
        Non-negative weights, broadcast against ``theta``; default equal.
    axis : int, optional
        Axis to reduce; default all.
    """
    c, s = _resultant(theta, weights, axis)
    return wrap_angle(np.arctan2(s, c))


def mean_resultant_length(
    theta: ArrayLike, weights: ArrayLike | None = None, axis: int | None = None
) -> NDArray[np.float64]:
    r"""Weighted mean resultant length :math:`\bar R \in [0, 1]`.

    Parameters
    ----------
    theta, weights, axis
        As in :func:`circular_mean`.
    """
    c, s = _resultant(theta, weights, axis)
    return np.minimum(np.hypot(c, s), 1.0)


def circular_std(
    theta: ArrayLike, weights: ArrayLike | None = None, axis: int | None = None
) -> NDArray[np.float64]:
    r"""Circular standard deviation :math:`\sqrt{-2 \ln \bar R}`.

    For a wrapped normal distribution it equals the σ of the unwrapped normal
    (Mardia & Jupp 2000, eq. 2.3.11), which is why Silverman's rule uses it.
    Returns ``inf`` for a uniform sample (:math:`\bar R = 0`).

    Parameters
    ----------
    theta, weights, axis
        As in :func:`circular_mean`.
    """
    r = mean_resultant_length(theta, weights, axis)
    with np.errstate(divide="ignore"):
        return np.sqrt(-2.0 * np.log(r))
