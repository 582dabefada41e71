r"""Map locations, the association of observations to them, and p̄, q̄.

Paper Sec. III-B: every observation within ``radius`` of a location
:math:`l_j` is treated as observed at :math:`l_j` (Fig. 2), so with
``radius > step / 2`` an observation belongs to several locations.

Motion probability and observation ratio (eqs. 6–7):
:math:`\bar p_j = T_m / T_o` and :math:`\bar q_j = T_o / T_t`.  Durations are
counted in sensor periods: time is cut into bins of one ``period`` and

* :math:`T_m` is the time during which motion was seen at :math:`l_j`:
  the number of bins holding at least one moving observation (speed > 0)
  within ``radius``, times ``period``.  For a fixed sensor a bin is one
  period of the recording's clock (simultaneous people count once); for
  stations a bin is one measurement time stamp, so that clock jitter
  (samples 244–256 ms apart at a nominal 250 ms) neither merges nor skips
  measurements;
* :math:`T_o` is how long :math:`l_j` was observed.  The *observation-time
  model* says what that is: for a ``"fixed"`` sensor (a camera or a lidar that
  sees the whole area for the whole recording, the default for tracks) it is
  the whole recording, first to last bin; for ``"stations"`` (a robot that
  stops at way-points, an anemometer network) it is the number of
  measurements, moving or not, within ``radius`` (distinct time stamps),
  times ``period``;
* :math:`T_t` is the length of the experiment: the recording for a fixed
  sensor, the longest :math:`T_o` of any location for stations (the paper:
  "the duration of the whole experiment or the longest observation time").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cliffmap import limits
from cliffmap.errors import InputError

__all__ = [
    "POOL_REACH",
    "POOL_WEIGHT",
    "Grid",
    "MotionTimes",
    "associate",
    "associate_pooled",
    "default_pool_radius",
    "median_spacing",
    "motion_times",
]


def _check_step(step: float) -> None:
    """A ``step`` that can space a grid, or the :class:`InputError` naming the column."""
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step must be positive and finite, got {step}", column="step")


@dataclass(frozen=True)
class Grid:
    """The map's locations.

    Attributes
    ----------
    x, y : ndarray, shape (L,)
        Location coordinates, m.  For a regular grid, row-major from the
        lower-left corner (x varies fastest).
    step : float or None
        Spacing of a regular grid.
    shape : tuple (ny, nx) or None
        Shape of a regular grid.
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    step: float | None = None
    shape: tuple[int, int] | None = None

    @classmethod
    def regular(
        cls,
        bounds: tuple[float, float, float, float],
        step: float,
        max_locations: int | None = None,
    ) -> Grid:
        """Locations every ``step`` m over ``bounds = (x_min, x_max, y_min, y_max)``.

        The first location is at ``(x_min, y_min)``; the last ones are the last
        multiples of ``step`` not beyond ``x_max`` and ``y_max``.

        Parameters
        ----------
        bounds : (x_min, x_max, y_min, y_max)
            Extent, m.
        step : float
            Spacing, m.
        max_locations : int, optional
            Most locations allocated; default
            :data:`cliffmap.limits.MAX_LOCATIONS`.

        Raises
        ------
        InputError
            A bad step or bounds, or a grid of more than ``max_locations``
            (checked before anything is allocated).
        """
        x_min, x_max, y_min, y_max = (float(b) for b in bounds)
        _check_step(step)
        if not np.all(np.isfinite([x_min, x_max, y_min, y_max])):
            shown = ", ".join(f"{b:g}" for b in (x_min, x_max, y_min, y_max))
            raise InputError(f"bounds must be finite, got {shown}", column="bounds")
        if not (x_max >= x_min and y_max >= y_min):
            raise InputError(f"bounds must be x_min,x_max,y_min,y_max with min <= max: {bounds}")
        cap = limits.MAX_LOCATIONS if max_locations is None else max_locations
        with np.errstate(over="ignore"):
            sides = np.floor(np.array([x_max - x_min, y_max - y_min]) / step + 1e-9) + 1
        if not np.prod(sides) <= cap:  # also an extent overflowing to inf
            width, height = (f"{b - a:.4g}" for a, b in ((x_min, x_max), (y_min, y_max)))
            raise InputError(
                f"a {width} m x {height} m grid at step {step:g} m has {np.prod(sides):.3g} "
                f"locations, more than {cap:,}; give --bounds around the region wanted or a "
                "larger --step (or raise --max-locations)",
                column="step",
            )
        nx, ny = (int(side) for side in sides)
        xs = x_min + step * np.arange(nx)
        ys = y_min + step * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)
        return cls(gx.ravel(), gy.ravel(), float(step), (ny, nx))

    @classmethod
    def covering(
        cls,
        x: NDArray[np.float64],
        y: NDArray[np.float64],
        step: float,
        max_locations: int | None = None,
    ) -> Grid:
        """Regular grid on multiples of ``step`` covering the points ``(x, y)``.

        Parameters
        ----------
        x, y : ndarray
            The points, m.
        step : float
            Spacing, m.
        max_locations : int, optional
            As in :meth:`regular`.
        """
        _check_step(step)
        bounds = (
            np.floor(x.min() / step) * step,
            np.ceil(x.max() / step) * step,
            np.floor(y.min() / step) * step,
            np.ceil(y.max() / step) * step,
        )
        return cls.regular(bounds, step, max_locations)

    @classmethod
    def points(cls, x: NDArray[np.float64], y: NDArray[np.float64]) -> Grid:
        """Arbitrary locations (e.g. the way-points of a robot).

        Parameters
        ----------
        x, y : ndarray, shape (L,)
            The locations, m.
        """
        return cls(np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel())

    def __len__(self) -> int:
        return int(self.x.size)


def median_spacing(x: NDArray[np.float64], y: NDArray[np.float64]) -> float:
    """Median distance from each location to its nearest other location, m (NaN below two).

    Parameters
    ----------
    x, y : ndarray, shape (L,)
        Location coordinates, m.
    """
    if np.size(x) < 2:
        return float("nan")
    xy = np.column_stack([x, y])
    from scipy.spatial import cKDTree  # on use: 0.1 s a grid build need not import

    return float(np.median(cKDTree(xy).query(xy, k=2)[0][:, 1]))


def associate(
    grid: Grid,
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    radius: float,
    *,
    visible: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.bool_]] | None = None,
    only: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pairs (location, observation) with the observation within ``radius`` (inclusive).

    For a regular grid and a radius of at most three steps, each observation
    is compared with the few grid nodes within reach (vectorised, O(n));
    otherwise a k-d tree over the observations answers one ball query per
    location.  With ``visible`` (e.g.
    :meth:`cliffmap.occupancy.OccupancyGrid.line_of_sight`), only the pairs
    for which ``visible(location_xy, observation_xy)`` holds are kept (arrays
    of shape (pairs, 2) in, bool (pairs,) out): an observation belongs to the
    locations that can see it.  ``only`` (sorted location indices) restricts
    the pairs to those locations, with the same distance test as for the
    whole grid, so a tile of locations gets exactly its share of the whole
    grid's pairs.

    Parameters
    ----------
    grid : Grid
        The locations.
    x, y : ndarray, shape (n,)
        Observation positions, m.
    radius : float
        Association radius, m.
    visible : callable, optional
        Line-of-sight test of (location, observation) pairs (see above).
    only : ndarray of int, optional
        Sorted location indices to restrict the pairs to.

    Returns
    -------
    location, observation : ndarray of int
        Equal-length index arrays, sorted by location, then observation.
    """
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"radius must be positive and finite, got {radius}", column="radius")
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    reach = np.ceil(radius / grid.step) if grid.step else np.inf
    if grid.shape is not None and reach <= 3:
        loc, obs = _associate_regular(grid, x, y, radius, int(reach))
        if only is not None:
            mine = np.isin(loc, only)
            loc, obs = loc[mine], obs[mine]
    else:
        where = np.arange(len(grid)) if only is None else np.asarray(only, dtype=np.int64)
        from scipy.spatial import cKDTree  # on use: 0.1 s a grid build need not import

        tree = cKDTree(np.column_stack([x, y]))
        hits = tree.query_ball_point(
            np.column_stack([grid.x[where], grid.y[where]]), radius * (1 + 1e-12)
        )
        loc = np.repeat(where, [len(h) for h in hits])
        obs = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits] or [np.empty(0, int)])
    if visible is not None:
        seen = visible(
            np.column_stack([grid.x[loc], grid.y[loc]]), np.column_stack([x[obs], y[obs]])
        )
        loc, obs = loc[seen], obs[seen]
    # one sort of a combined key: a third of the time of lexsort over the two arrays
    key = np.sort(loc.astype(np.int64) * max(x.size, 1) + obs)
    return key // max(x.size, 1), key % max(x.size, 1)


#: Default pooling reach of the ``"shrinkage"`` method, a multiple of the radius.
POOL_REACH = 1.5
#: Weight of a pooled observation (beyond the radius, within the pooling radius).
POOL_WEIGHT = 0.5


def default_pool_radius(method: str, radius: float) -> float:
    """The pooling radius a build uses unless told: :data:`POOL_REACH` × ``radius``.

    Only the default ``"shrinkage"`` method (validated parameters: ``"cv"``
    is its old name) pools; the paper's procedure fits each location on its
    own observations (pooling radius = ``radius``), as published.  Why
    pooling: ``docs/estimator.md``, "Pooling neighbours".

    Parameters
    ----------
    method : str
        The :class:`~cliffmap.fit.SWGMM` method.
    radius : float
        Association radius, m.
    """
    return POOL_REACH * radius if method == "shrinkage" else radius


def associate_pooled(
    grid: Grid,
    x: NDArray,
    y: NDArray,
    radius: float,
    *,
    pool_radius: float,
    visible: Callable[[NDArray, NDArray], NDArray[np.bool_]] | None = None,
    only: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """:func:`associate` within ``pool_radius``, and which pairs are within ``radius``.

    A location's own observations (within ``radius``) give its counts, T_o
    and T_m (paper Sec. III-B) and weigh 1 in its fit; the observations
    beyond ``radius`` but within ``pool_radius`` weigh :data:`POOL_WEIGHT`
    in its fit and nothing else.  With ``pool_radius <= radius`` this is
    :func:`associate` with every pair its own.

    Parameters
    ----------
    grid, x, y, radius, visible, only
        As in :func:`associate`.
    pool_radius : float
        Pooling radius, m.

    Returns
    -------
    location, observation : ndarray of int
        As in :func:`associate`, within ``max(radius, pool_radius)``.
    own : ndarray of bool
        Whether each pair is within ``radius`` (the distance test of
        :func:`associate`).
    """
    if not (np.isfinite(pool_radius) and pool_radius > 0):
        raise InputError(
            f"pool radius must be positive and finite, got {pool_radius}", column="pool_radius"
        )
    reach = max(radius, pool_radius)
    loc, obs = associate(grid, x, y, reach, visible=visible, only=only)
    if reach == radius:
        return loc, obs, np.ones(loc.size, dtype=bool)
    dx = np.asarray(x, dtype=float)[obs] - grid.x[loc]
    dy = np.asarray(y, dtype=float)[obs] - grid.y[loc]
    return loc, obs, dx * dx + dy * dy <= radius * radius * (1 + 1e-12)


def _associate_regular(
    grid: Grid, x: NDArray[np.float64], y: NDArray[np.float64], radius: float, reach: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Compare each observation with the (2 reach + 1)² grid nodes around it."""
    ny, nx = grid.shape  # type: ignore[misc]
    step = float(grid.step)  # type: ignore[arg-type]
    x0, y0 = grid.x[0], grid.y[0]
    # clipping keeps far-away points' indices small; they fail the distance test
    ix = np.rint(np.clip((x - x0) / step, -reach - 1, nx + reach)).astype(np.int64)
    iy = np.rint(np.clip((y - y0) / step, -reach - 1, ny + reach)).astype(np.int64)
    locs, obss = [], []
    index = np.arange(x.size)
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            cx, cy = ix + di, iy + dj
            inside = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
            dx = x - (x0 + cx * step)
            dy = y - (y0 + cy * step)
            near = inside & (dx * dx + dy * dy <= radius * radius * (1 + 1e-12))
            locs.append(cy[near] * nx + cx[near])
            obss.append(index[near])
    return np.concatenate(locs), np.concatenate(obss)


@dataclass(frozen=True)
class MotionTimes:
    """Durations behind p̄ and q̄ (eqs. 6–7), per location, in s."""

    observed: NDArray[np.float64]
    moving: NDArray[np.float64]
    total: float

    @property
    def motion_probability(self) -> NDArray[np.float64]:
        """:math:`\\bar p = T_m / T_o` (0 where the location was never observed)."""
        return np.divide(
            self.moving, self.observed, out=np.zeros_like(self.moving), where=self.observed > 0
        )

    @property
    def observation_ratio(self) -> NDArray[np.float64]:
        """:math:`\\bar q = T_o / T_t`."""
        return self.observed / self.total if self.total > 0 else np.zeros_like(self.observed)


def _distinct_bins(loc: NDArray[np.int64], bins: NDArray[np.int64], n_loc: int) -> NDArray:
    """Number of distinct time bins per location.

    Sorted keys and a comparison of neighbours: NumPy 2's hashing ``np.unique``
    takes seconds on millions of such keys (9 s against 0.07 s for 3·10⁶).
    """
    if loc.size == 0:
        return np.zeros(n_loc)
    n_bins = int(bins.max()) + 1
    if n_bins > np.iinfo(np.int64).max // max(n_loc, 1):  # the key would overflow: renumber
        bins = np.unique(bins, return_inverse=True)[1].astype(np.int64)
        n_bins = int(bins.max()) + 1
    key = np.sort(loc * n_bins + bins)
    first = np.concatenate([[True], key[1:] != key[:-1]])
    return np.bincount(key[first] // n_bins, minlength=n_loc).astype(float)


def motion_times(
    loc: NDArray[np.int64],
    time: NDArray[np.float64],
    moving: NDArray[np.bool_],
    n_locations: int,
    *,
    period: float,
    sensor: str = "fixed",
    span: tuple[float, float] | None = None,
) -> MotionTimes:
    """T_o, T_m and T_t of every location from the associated observations.

    Parameters
    ----------
    loc : ndarray of int
        Location of each (location, observation) pair.
    time : ndarray
        Time of the observation of each pair, s.
    moving : ndarray of bool
        Whether the observation of each pair has speed > 0.
    n_locations : int
    period : float
        Sensor period, s: the time bin.
    sensor : {"fixed", "stations"}
        Observation-time model (see the module docstring).
    span : (float, float), optional
        First and last time of the whole recording (all observations, not
        only those near a location); default the range of ``time``.
    """
    if sensor not in ("fixed", "stations"):
        raise InputError(f"sensor must be 'fixed' or 'stations', not {sensor!r}", column="sensor")
    if not period > 0:
        raise InputError(f"period must be positive, got {period}", column="period")
    if span is None:
        if time.size == 0:
            zeros = np.zeros(n_locations)
            return MotionTimes(zeros, zeros, 0.0)
        span = (float(time.min()), float(time.max()))
    if not (span[1] - span[0]) / period < 2.0**62:
        raise InputError(
            f"{span[1] - span[0]:g} s at a period of {period:g} s are too many time steps",
            column="period",
        )
    if sensor == "fixed":
        bins = np.floor((time - span[0]) / period + 1e-9).astype(np.int64)
    else:  # each measurement is one period of observation, however its clock jitters
        bins = np.unique(time, return_inverse=True)[1].astype(np.int64)
    t_moving = period * _distinct_bins(loc[moving], bins[moving], n_locations)
    if sensor == "fixed":
        total = period * (np.floor((span[1] - span[0]) / period + 1e-9) + 1.0)
        observed = np.full(n_locations, total)
    else:
        observed = period * _distinct_bins(loc, bins, n_locations)
        total = float(observed.max())
    return MotionTimes(observed, t_moving, total)
