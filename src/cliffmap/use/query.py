r"""Questions a planner or a motion predictor asks a map, vectorised over points.

* :func:`nearest_location` — which location answers for a point;
* :func:`logpdf` — the density of velocities at points, from the nearest
  location, or from a kernel-weighted blend of the locations around them:
  :math:`p(V \mid x) = \sum_l w_l\, p_l(V) / \sum_l w_l` with
  :math:`w_l = \bar q_l\, \mathcal{N}(\lVert x - l \rVert; 0, \sigma)` over the
  fitted locations within :math:`3\sigma` (the weighting of Monte Carlo
  imputation, paper eq. 13);
* :func:`sample` — velocities drawn at a point;
* :func:`modes` and :func:`dominant_flow` — the components at a point;
* :func:`samples_at` — the moving observations a location was fitted to.

Points where no fitted location answers get NaN.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from cliffmap import swgmm
from cliffmap._compat import renamed_keywords
from cliffmap.swgmm import flow_weights, undirected

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = [
    "dominant_flow",
    "location_logpdf",
    "logpdf",
    "modes",
    "nearest_location",
    "sample",
    "samples_at",
]


def nearest_location(cliffmap: CliffMap, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
    """Index of the location nearest to each point (any shape; broadcast); -1 for NaN/inf points.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    x, y : array_like
        Points, m (broadcast together).
    """
    px, py = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    px, py = px.ravel(), py.ravel()
    finite = np.isfinite(px) & np.isfinite(py)
    index = np.full(px.size, -1, dtype=np.int64)
    from scipy.spatial import cKDTree  # on use: 0.1 s a grid build need not import

    tree = cKDTree(np.column_stack([cliffmap.x, cliffmap.y]))
    index[finite] = tree.query(np.column_stack([px[finite], py[finite]]))[1]
    return index.reshape(np.broadcast_shapes(np.shape(x), np.shape(y)))


def location_logpdf(
    cliffmap: CliffMap, location: NDArray[np.int64], X: NDArray[np.float64]
) -> NDArray[np.float64]:
    r""":math:`\log p_{l_i}(X_i)` for pairs ``(location[i], X[i])``, SWGMM by :func:`.swgmm.logpdf`.

    Parameters
    ----------
    cliffmap : CliffMap
    location : ndarray of int, shape (n,)
        Location indices; -1 for none.
    X : ndarray, shape (n, 2)
        Velocities (θ, ρ).

    Returns
    -------
    ndarray, shape (n,)
        NaN where the location has no mixture or is -1.
    """
    out = np.full(location.size, np.nan)
    order = np.argsort(location, kind="stable")
    order = order[location[order] >= 0]
    bounds = np.flatnonzero(np.diff(location[order])) + 1
    for group in np.split(order, bounds):
        if group.size == 0:
            continue
        weights, means, covs = cliffmap.mixture(int(location[group[0]]))
        if weights.size:
            out[group] = swgmm.logpdf(X[group], weights, means, covs)
    return out


def logpdf(
    cliffmap: CliffMap,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    speed: ArrayLike,
    interpolation: str = "nearest",
    bandwidth: float | None = None,
) -> NDArray[np.float64]:
    """Log-density of the velocity ``(theta, speed)`` at the point ``(x, y)``.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    x, y, theta, speed : array_like
        Broadcast against each other.
    interpolation : {"nearest", "kernel"}
        The nearest location's SWGMM — however far the point is from it, so
        check :func:`nearest_location` for points outside the map — or the
        kernel blend of the module docstring (NaN beyond 3σ of every fitted
        location).
    bandwidth : float, optional
        σ of the kernel, m; default the map's radius.

    Returns
    -------
    numpy.ndarray
        The broadcast shape; NaN where no fitted location answers.
    """
    px, py, t, s = (a.ravel() for a in np.broadcast_arrays(*map(np.asarray, (x, y, theta, speed))))
    shape = np.broadcast_shapes(*(np.shape(a) for a in (x, y, theta, speed)))
    X = np.column_stack([t.astype(float), s.astype(float)])
    if interpolation == "nearest":
        return location_logpdf(cliffmap, nearest_location(cliffmap, px, py), X).reshape(shape)
    if interpolation != "kernel":
        raise ValueError(f"interpolation must be 'nearest' or 'kernel', not {interpolation!r}")
    sigma = float(bandwidth if bandwidth is not None else cliffmap.dataset.attrs["radius"])
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"bandwidth must be positive, not {sigma}")
    finite = np.isfinite(px) & np.isfinite(py)
    px, py = np.where(finite, px, np.inf), np.where(finite, py, np.inf)
    fitted = np.flatnonzero(cliffmap.dataset["n_components"].to_numpy() > 0)
    from scipy.spatial import cKDTree  # on use: 0.1 s a grid build need not import

    tree = cKDTree(np.column_stack([cliffmap.x[fitted], cliffmap.y[fitted]]))
    hits = [
        tree.query_ball_point(point, 3.0 * sigma) if ok else []
        for point, ok in zip(np.column_stack([px, py]), finite, strict=True)
    ]
    counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=px.size)
    point = np.repeat(np.arange(px.size), counts)
    location = fitted[np.fromiter(itertools.chain.from_iterable(hits), np.int64, counts.sum())]
    distance = np.hypot(px[point] - cliffmap.x[location], py[point] - cliffmap.y[location])
    q = np.nan_to_num(cliffmap.dataset["observation_ratio"].to_numpy()[location], nan=1.0)
    with np.errstate(divide="ignore"):
        log_w = np.log(q) - 0.5 * (distance / sigma) ** 2
    log_terms = log_w + location_logpdf(cliffmap, location, X[point])
    out = np.full(px.size, np.nan)
    has = counts > 0
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[has]
    out[has] = _group_logsumexp(log_terms, starts) - _group_logsumexp(log_w, starts)
    return out.reshape(shape)


def _group_logsumexp(values: NDArray[np.float64], starts: NDArray[np.int64]) -> NDArray:
    """``log Σ exp`` over consecutive groups of ``values`` beginning at ``starts``.

    A group of ``-inf`` only (no density there, e.g. a negative speed) gives ``-inf``.
    """
    peak = np.maximum.reduceat(values, starts)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    sizes = np.diff(np.append(starts, values.size))
    with np.errstate(divide="ignore"):
        return peak + np.log(np.add.reduceat(np.exp(values - np.repeat(peak, sizes)), starts))


@renamed_keywords(n="n_samples")
def sample(
    cliffmap: CliffMap,
    x: float,
    y: float,
    n_samples: int,
    random_state: int | np.random.Generator | None = None,
) -> NDArray[np.float64]:
    """``n_samples`` velocities (θ, ρ), shape (n_samples, 2), from the SWGMM nearest to ``(x, y)``.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    x, y : float
        The point, m.
    n_samples : int
        Number of velocities.
    random_state : int, numpy.random.Generator or None
        Seed or generator.

    Raises
    ------
    ValueError
        The nearest location has no distribution.
    """
    location = int(nearest_location(cliffmap, x, y))
    if location < 0:
        raise ValueError(f"the point ({x}, {y}) is not finite")
    weights, means, covs = cliffmap.mixture(location)
    if weights.size == 0:
        raise ValueError(f"the location nearest to ({x}, {y}) has no fitted distribution")
    X, _ = swgmm.sample(n_samples, weights, means, covs, random_state)
    return X


def modes(cliffmap: CliffMap, x: float, y: float, min_weight: float = 0.05) -> pd.DataFrame:
    """Flows of the location nearest to ``(x, y)`` with mixing factor ≥ ``min_weight``.

    The undirected background component is not a mode and is left out.

    Returns a table with columns ``weight, theta, speed, var_theta,
    cov_theta_speed, var_speed``, heaviest first.

    Parameters
    ----------
    cliffmap, x, y
        As in :func:`sample`.
    min_weight : float
        Smallest mixing factor listed.
    """
    location = int(nearest_location(cliffmap, x, y))
    if location < 0:
        raise ValueError(f"the point ({x}, {y}) is not finite")
    weights, means, covs = cliffmap.mixture(location)
    keep = (weights >= min_weight) & ~undirected(covs)
    table = pd.DataFrame(
        {
            "weight": weights[keep],
            "theta": means[keep, 0],
            "speed": means[keep, 1],
            "var_theta": covs[keep, 0, 0],
            "cov_theta_speed": covs[keep, 0, 1],
            "var_speed": covs[keep, 1, 1],
        }
    )
    return table.sort_values("weight", ascending=False, ignore_index=True)


def dominant_flow(
    cliffmap: CliffMap, x: ArrayLike, y: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Orientation, speed and weight of the heaviest flow at each point (never the background).

    Arrays of the broadcast shape of ``x`` and ``y``; NaN where the nearest
    location has no distribution.

    Parameters
    ----------
    cliffmap, x, y
        As in :func:`nearest_location`.
    """
    location = nearest_location(cliffmap, x, y)
    ds = cliffmap.dataset
    weight = flow_weights(ds["weight"].to_numpy(), ds["covariance"].to_numpy())
    if weight.shape[1] == 0:
        nan = np.full(location.shape, np.nan)
        return nan, nan.copy(), nan.copy()
    best = np.argmax(weight, axis=1)
    rows = np.arange(weight.shape[0])
    theta = ds["mean_theta"].to_numpy()[rows, best]
    speed = ds["mean_speed"].to_numpy()[rows, best]
    top = np.where(ds["n_components"].to_numpy() > 0, weight[rows, best], np.nan)
    none = np.isnan(top)
    theta, speed = np.where(none, np.nan, theta), np.where(none, np.nan, speed)
    outside = location < 0
    pick = np.where(outside, 0, location)
    return tuple(  # type: ignore[return-value]
        np.where(outside, np.nan, values[pick]) for values in (theta, speed, top)
    )


def samples_at(cliffmap: CliffMap, index: int, observations: pd.DataFrame) -> NDArray[np.float64]:
    """The moving observations that belong to location ``index``, as the build associates them.

    Within the map's radius of the location and, when the map records an
    occupancy grid, in its line of sight (:func:`cliffmap.grid.associate`).

    Parameters
    ----------
    cliffmap : CliffMap
    index : int
        The location.
    observations : pandas.DataFrame
        An observations table (columns ``x``, ``y``, ``theta``, ``speed``).

    Returns
    -------
    ndarray of shape (n, 2)
        (θ, ρ) of the moving observations (speed above 0).
    """
    from cliffmap.grid import Grid, associate
    from cliffmap.occupancy import OccupancyGrid

    walls = OccupancyGrid.from_dataset(cliffmap.dataset)
    here = Grid.points(cliffmap.x[[index]], cliffmap.y[[index]])
    _, idx = associate(
        here,
        observations["x"].to_numpy(),
        observations["y"].to_numpy(),
        float(cliffmap.dataset.attrs.get("radius", np.nan)),
        visible=None if walls is None else walls.line_of_sight,
    )
    moving = observations.iloc[idx]
    moving = moving[moving["speed"] > 0]
    return moving[["theta", "speed"]].to_numpy()
