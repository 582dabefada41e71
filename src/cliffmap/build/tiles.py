r"""One build in three pieces: a plan, tiles of locations, and the assembly.

Every way of building a map — the whole table in memory, a store larger than
memory read tile by tile (:mod:`cliffmap.io.store`), tiles run on a Dask cluster
(:mod:`cliffmap.build.distributed`) — is the same three steps:

1. a :class:`Plan` (:func:`~cliffmap.build.driver.plan_for`): the grid, and
   what p̄ and q̄ need from the whole recording (its first and last time, the
   sensor period; eqs. 6–7), fixed before any location is looked at;
2. per tile of locations, :func:`discretise` the observations within
   ``radius`` of them (paper Sec. III-B) into counts, T_o, T_m and the
   moving (θ, ρ) samples of every location, then fit each location's SWGMM
   (:func:`~cliffmap.build.driver.fit_locations`);
3. :func:`assemble` the tiles into the :class:`~cliffmap.map.CliffMap`.

A location's T_o, T_m, counts and samples depend only on the observations
within ``radius`` of it, the plan, and their order; a tile therefore reads
the observations of its bounding box grown by ``radius`` (the halo), keeps
them in their global order, and is associated with the very distance test of
the whole grid (:func:`~cliffmap.grid.associate` with ``only``).  T_t is the
largest tile's T_t: the recording's length for a fixed sensor (the same in
every tile), the longest T_o of any location for stations.  So the map is
identical for every tiling and every worker count.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from cliffmap.errors import InputError
from cliffmap.grid import POOL_WEIGHT, Grid, MotionTimes, associate_pooled, motion_times
from cliffmap.map import CliffMap
from cliffmap.observations import OPTIONAL_COLUMNS
from cliffmap.occupancy import OccupancyGrid, mask_occupied

__all__ = [
    "COLUMNS",
    "DEFAULT_TILE",
    "Box",
    "Plan",
    "Source",
    "TableSource",
    "Tile",
    "assemble",
    "discretise",
    "split_tiles",
]

#: Grid nodes per side of a tile (32 × 32 locations, 16 m × 16 m at 0.5 m).
DEFAULT_TILE = 32

Mixture = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
Box = tuple[float, float, float, float]
"""``(x_min, x_max, y_min, y_max)``, inclusive, m."""

_EMPTY: Mixture = (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2)))


@dataclass(frozen=True)
class Plan:
    """Everything a tile needs besides its observations.

    Attributes
    ----------
    grid : Grid
        All locations of the map.
    radius : float
        Association radius, m.
    span : (float, float)
        First and last time of the whole recording, s.
    period : float
        Sensor period, s (the time bin of T_m and T_o).
    sensor : {"fixed", "stations"}
        Observation-time model (:mod:`cliffmap.grid`).
    min_observations : int
        Fewest moving observations for a location to get an SWGMM.
    fit_params : dict
        Keyword arguments of :class:`~cliffmap.fit.SWGMM`.
    attrs : dict
        Attributes of the map file.
    occupancy : OccupancyGrid, optional
        Walls: observations belong only to locations that see them, and
        locations in walls are masked (:func:`~cliffmap.occupancy.mask_occupied`).
    pool_radius : float, optional
        Pooling radius, m (:func:`~cliffmap.grid.associate_pooled`); default
        ``radius``, no pooling.
    """

    grid: Grid
    radius: float
    span: tuple[float, float]
    period: float
    sensor: str
    min_observations: int
    fit_params: dict[str, Any] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    occupancy: OccupancyGrid | None = None
    pool_radius: float | None = None

    @property
    def reach(self) -> float:
        """How far from a location its fit's observations lie, m: the larger radius."""
        return max(self.radius, self.pool_radius or self.radius)

    def halo(self, locations: NDArray[np.int64]) -> Box:
        """Bounding box of ``locations`` grown by :attr:`reach` (and a rounding margin).

        Parameters
        ----------
        locations : ndarray of int
            Location indices.
        """
        reach = self.reach * (1 + 1e-9)
        x, y = self.grid.x[locations], self.grid.y[locations]
        return (x.min() - reach, x.max() + reach, y.min() - reach, y.max() + reach)


def split_tiles(grid: Grid, size: int = DEFAULT_TILE) -> list[NDArray[np.int64]]:
    """The locations of ``grid`` in tiles: blocks of ``size`` × ``size`` grid nodes.

    A grid of arbitrary points is cut into runs of ``size²`` consecutive
    locations.  Every tile's indices are sorted; together they are every
    location once.

    Parameters
    ----------
    grid : Grid
        The locations.
    size : int
        Tile side, grid nodes.
    """
    if size < 1:
        raise InputError(f"tile size must be a positive number of locations, not {size}")
    if grid.shape is None:
        n = len(grid)
        return [np.arange(i, min(i + size * size, n)) for i in range(0, n, size * size)]
    ny, nx = grid.shape
    rows = [np.arange(i, min(i + size, ny)) for i in range(0, ny, size)]
    columns = [np.arange(i, min(i + size, nx)) for i in range(0, nx, size)]
    return [(r[:, None] * nx + c).ravel() for r in rows for c in columns]


#: The columns :func:`discretise` reads (and ``track_id`` where the observations have one).
COLUMNS = ("time", "x", "y", "theta", "speed")


class Source(Protocol):
    """Where a tile's observations come from."""

    @property
    def id_columns(self) -> tuple[str, ...]:
        """The optional id columns (``track_id``, ``station_id``) the observations have."""
        ...

    def read(self, box: Box, columns: Sequence[str]) -> pd.DataFrame:
        """Every observation inside ``box`` (maybe more), in the global order.

        Parameters
        ----------
        box : (x_min, x_max, y_min, y_max)
            The region, m.
        columns : sequence of str
            The columns wanted.
        """
        ...


@dataclass(frozen=True)
class TableSource:
    """An observations table in memory, read by box.

    Parameters
    ----------
    observations : pandas.DataFrame
        A validated observations table.
    """

    observations: pd.DataFrame

    @property
    def id_columns(self) -> tuple[str, ...]:
        """The optional id columns the table has."""
        return tuple(c for c in OPTIONAL_COLUMNS if c in self.observations)

    def read(self, box: Box, columns: Sequence[str] = COLUMNS) -> pd.DataFrame:
        """The rows inside ``box``, in table order.

        Parameters
        ----------
        box, columns
            As in :meth:`Source.read`.
        """
        x, y = self.observations["x"].to_numpy(), self.observations["y"].to_numpy()
        inside = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
        return self.observations.iloc[np.flatnonzero(inside)][list(columns)]


@dataclass
class Tile:
    """The discretised observations of some locations and, once fitted, their mixtures.

    Attributes
    ----------
    locations : ndarray of int
        Indices of the tile's locations in the plan's grid, sorted.
    n_observations, n_moving : ndarray of int
        Observations (all, and speed > 0) within the radius, per location.
    observed, moving : ndarray of float
        T_o and T_m per location, s.
    total : float
        T_t as seen by this tile, s (:func:`assemble` takes the largest).
    fitted : ndarray of int
        Grid indices of the locations with enough moving observations.
    samples : list of ndarray, shape (n, 2)
        The (θ, ρ) samples of each fitted location, in observation order.
    groups : list of (ndarray, shape (n,), or None)
        The track id of each sample (None without tracks).
    weights : list of ndarray, shape (n,)
        The weight of each sample in its location's fit: 1 within the radius,
        :data:`~cliffmap.grid.POOL_WEIGHT` beyond it (pooled).
    mixtures : list of (weights, means, covariances)
        One per fitted location, after fitting.
    """

    locations: NDArray[np.int64]
    n_observations: NDArray[np.int64]
    n_moving: NDArray[np.int64]
    observed: NDArray[np.float64]
    moving: NDArray[np.float64]
    total: float
    fitted: NDArray[np.int64]
    samples: list[NDArray[np.float64]]
    groups: list[NDArray[Any] | None]
    weights: list[NDArray[np.float64]]
    mixtures: list[Mixture] = field(default_factory=list)


def discretise(
    plan: Plan, observations: pd.DataFrame, locations: NDArray[np.int64] | None = None
) -> Tile:
    """Associate ``observations`` with ``locations`` (default all) and count T_o, T_m.

    ``observations`` must hold every observation within the plan's
    :attr:`~Plan.reach` of the locations (more do no harm), in their global
    order: a location's samples are in that order, which makes its fit
    identical however the table was cut.  The counts, T_o and T_m are those
    of the observations within the radius; the samples also hold the pooled
    ones (:func:`~cliffmap.grid.associate_pooled`).

    Parameters
    ----------
    plan : Plan
        The build's plan.
    observations : pandas.DataFrame
        Observations (see above).
    locations : ndarray of int, optional
        The tile's location indices; default all.
    """
    grid = plan.grid
    every = locations is None
    locations = np.arange(len(grid)) if every else np.asarray(locations, dtype=np.int64)
    x, y = observations["x"].to_numpy(), observations["y"].to_numpy()
    visible = None if plan.occupancy is None else plan.occupancy.line_of_sight
    only = None if every else locations
    loc, idx, own = associate_pooled(
        grid, x, y, plan.radius, pool_radius=plan.reach, visible=visible, only=only
    )
    local = loc if every else np.searchsorted(locations, loc)
    n = locations.size
    speed = observations["speed"].to_numpy()[idx]
    moving = speed > 0
    times = motion_times(
        local[own],
        observations["time"].to_numpy()[idx[own]],
        moving[own],
        n,
        period=plan.period,
        sensor=plan.sensor,
        span=plan.span,
    )
    n_moving = np.bincount(local[own & moving], minlength=n)
    theta = observations["theta"].to_numpy()[idx[moving]]
    rho = speed[moving]
    weight = np.where(own[moving], 1.0, POOL_WEIGHT)
    starts = np.searchsorted(local[moving], np.arange(n + 1))
    fitted = np.flatnonzero(n_moving >= max(2, plan.min_observations))
    parts = [slice(starts[i], starts[i + 1]) for i in fitted]
    samples = [np.column_stack([theta[part], rho[part]]) for part in parts]
    if "track_id" in observations:
        track = observations["track_id"].to_numpy()[idx[moving]]
        groups: list[NDArray[Any] | None] = [track[part] for part in parts]
    else:
        groups = [None] * fitted.size
    return Tile(
        locations,
        np.bincount(local[own], minlength=n),
        n_moving,
        times.observed,
        times.moving,
        float(times.total),
        locations[fitted],
        samples,
        groups,
        [weight[part] for part in parts],
    )


def assemble(plan: Plan, tiles: Iterable[Tile]) -> CliffMap:
    """The map of fitted tiles that together hold every location of the plan once.

    Parameters
    ----------
    plan : Plan
        The build's plan.
    tiles : iterable of Tile
        The fitted tiles.

    Raises
    ------
    InputError
        No observation lies within the radius of any location.
    """
    n = len(plan.grid)
    n_obs, n_moving = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    observed, moving = np.zeros(n), np.zeros(n)
    per_location = [_EMPTY] * n
    total = 0.0
    for tile in tiles:
        n_obs[tile.locations] = tile.n_observations
        n_moving[tile.locations] = tile.n_moving
        observed[tile.locations] = tile.observed
        moving[tile.locations] = tile.moving
        total = max(total, tile.total)
        for i, mixture in zip(tile.fitted, tile.mixtures, strict=True):
            per_location[i] = mixture
    if not n_obs.any():
        raise InputError(
            "no observation lies within the radius of any map location", column="bounds"
        )
    times = MotionTimes(observed, moving, total)
    attrs = {**plan.attrs, "total_time": float(total)}  # keeps its place in the attributes
    built = CliffMap.from_mixtures(
        plan.grid.x,
        plan.grid.y,
        per_location,
        times.motion_probability,
        times.observation_ratio,
        n_observations=n_obs,
        n_moving=n_moving,
        observed_time=observed,
        motion_time=moving,
        attrs=attrs,
    )
    if plan.occupancy is None:
        return built
    return CliffMap(mask_occupied(built.dataset, plan.occupancy))
