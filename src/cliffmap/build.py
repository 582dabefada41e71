"""Building a CLiFF-map from observations: discretise, then fit every location.

``build_map`` is the one entry point: it places the locations (a regular grid
or given points), associates every observation within ``radius`` (paper
Sec. III-B), computes p̄ and q̄ (eqs. 6–7, :mod:`cliffmap.grid`), and fits an
:class:`~cliffmap.fit.SWGMM` at every location with enough moving
observations.  Locations are independent, so they are fitted in parallel
(``jobs``) in fixed tiles; every fit is deterministic, so the map is the same
for every number of jobs.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from tqdm.auto import tqdm

from cliffmap._version import __version__
from cliffmap.checkpoint import Checkpoint, fingerprint
from cliffmap.cliffmap import CliffMap
from cliffmap.errors import InputError
from cliffmap.fit import SWGMM
from cliffmap.fit.batch import fit_many
from cliffmap.grid import Grid, associate, motion_times
from cliffmap.observations import estimate_period, validate
from cliffmap.occupancy import OccupancyGrid, mask_occupied

__all__ = ["DEFAULT_MIN_OBSERVATIONS", "TILE", "build_map", "fit_locations"]

#: Locations per tile: the unit of parallel work and of checkpoints.
TILE = 16

#: Fewest moving observations for a location to get an SWGMM.  A 2-D mixture
#: component has 5 free parameters; below ~10 observations its covariance is
#: noise.  Locations with fewer keep p̄, q̄ and their counts, and no mixture.
DEFAULT_MIN_OBSERVATIONS = 10

_Mixture = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


#: Most observations fitted in one batch of consecutive tiles, and fewest batches
#: (when there are as many tiles): one batch is one call of
#: :func:`~cliffmap.fit.batch.fit_many`, whose compiled loops share its locations
#: among Numba's threads, while checkpoints stay per tile and come in batch by batch.
BATCH_OBSERVATIONS = 100_000
MIN_BATCHES = 4


def _fit_tiles(
    tiles: list[list[NDArray[np.float64]]], params: dict[str, Any]
) -> list[list[_Mixture]]:
    """Fit consecutive tiles in one batch (:func:`cliffmap.fit.batch.fit_many`), per tile."""
    fitted = iter(fit_many([X for tile in tiles for X in tile], params))
    return [[next(fitted) for _ in tile] for tile in tiles]


def _batches(tiles: list[list[NDArray[np.float64]]], todo: list[int]) -> list[list[int]]:
    """Split ``todo`` (tile indices, increasing) into runs of consecutive tiles.

    A run holds at most :data:`BATCH_OBSERVATIONS` observations (but at least
    one tile) and at most ``ceil(len(todo) / MIN_BATCHES)`` tiles, so that
    checkpoints and the progress bar advance during a build.
    """
    most = max(1, -(-len(todo) // MIN_BATCHES))
    batches: list[list[int]] = []
    size = 0
    for t in todo:
        n = sum(len(X) for X in tiles[t])
        if not batches or len(batches[-1]) == most or size + n > BATCH_OBSERVATIONS:
            batches.append([])
            size = 0
        batches[-1].append(t)
        size += n
    return batches


def fit_locations(
    samples: list[NDArray[np.float64]],
    params: dict[str, Any],
    *,
    jobs: int = 1,
    progress: bool = False,
    checkpoint: Checkpoint | None = None,
) -> list[_Mixture]:
    """Fit every array of samples, in tiles of :data:`TILE` locations, keeping the order.

    Tiles already in ``checkpoint`` are read instead of fitted; the others are
    fitted in batches of consecutive tiles (:func:`_batches`), in this process
    with Numba's threads (``jobs=1``) or in ``jobs`` processes (joblib gives
    each worker ``cores // jobs`` Numba threads, ``NUMBA_NUM_THREADS``), and
    every tile is written there as soon as its batch is done.  A location's
    mixture depends neither on its batch nor on the thread count, so the result
    is the same for any ``jobs``.
    """
    tiles = [samples[i : i + TILE] for i in range(0, len(samples), TILE)]
    done: dict[int, list[_Mixture]] = {}
    if checkpoint is not None:
        for t, tile in enumerate(tiles):
            loaded = checkpoint.load(t, len(tile))
            if loaded is not None:
                done[t] = loaded
    todo = [t for t in range(len(tiles)) if t not in done]
    bar = tqdm(total=len(samples), desc="fitting", unit="loc", disable=not progress, leave=False)
    with bar:
        bar.update(sum(len(tiles[t]) for t in done))
        batches = _batches(tiles, todo)
        work = ([tiles[t] for t in batch] for batch in batches)
        if jobs == 1:
            fitted = (_fit_tiles(batch, params) for batch in work)
        else:
            from joblib import Parallel, delayed  # here: 0.05 s of start-up otherwise

            parallel = Parallel(n_jobs=jobs, return_as="generator")
            fitted = parallel(delayed(_fit_tiles)(batch, params) for batch in work)
        for batch, results in zip(batches, fitted, strict=True):
            for t, result in zip(batch, results, strict=True):
                done[t] = result
                if checkpoint is not None:
                    checkpoint.save(t, result)
                bar.update(len(result))
    return [mixture for t in range(len(tiles)) for mixture in done[t]]


def _station_locations(obs: pd.DataFrame, name: str) -> NDArray[np.float64]:
    """Mean position of each station, in order of station id."""
    if name != "stations":
        raise InputError(f"locations must be an array or 'stations', not {name!r}")
    if "station_id" not in obs:
        raise InputError("locations='stations' needs observations with a station_id column")
    return obs.groupby("station_id", sort=True)[["x", "y"]].mean().to_numpy()


def build_map(
    observations: pd.DataFrame,
    step: float = 0.5,
    radius: float = 0.5,
    *,
    bounds: tuple[float, float, float, float] | None = None,
    locations: NDArray[np.float64] | str | None = None,
    min_observations: int = DEFAULT_MIN_OBSERVATIONS,
    sensor: str | None = None,
    period: float | None = None,
    jobs: int = 1,
    progress: bool = False,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    occupancy: OccupancyGrid | None = None,
    **fit_params: Any,
) -> CliffMap:
    """Build a CLiFF-map from velocity observations.

    Parameters
    ----------
    observations : pandas.DataFrame
        An observations table (:mod:`cliffmap.observations`), e.g. from
        :func:`cliffmap.read`.
    step : float
        Grid spacing, m (ignored when ``locations`` is given).
    radius : float
        Observations within this distance (m) of a location belong to it.
    bounds : (x_min, x_max, y_min, y_max), optional
        Extent of the grid; default the data extent rounded out to ``step``.
    locations : ndarray of shape (L, 2), or "stations", optional
        Explicit locations instead of a grid (e.g. robot way-points);
        ``"stations"`` puts one location at the mean position of each
        ``station_id`` (the sparse case of fixed measurement points).
    min_observations : int
        Fewest moving observations for a location to get an SWGMM.
    sensor : {"fixed", "stations"}, optional
        Observation-time model for p̄ and q̄ (:mod:`cliffmap.grid`); default
        ``observations.attrs["sensor"]``, else ``"fixed"``.
    period : float, optional
        Sensor period, s; default ``observations.attrs["period"]``, else the
        median time step within tracks or stations.
    jobs : int
        Parallel processes for the fits (``-1``: all cores).
    progress : bool
        Show a progress bar on stderr.
    checkpoint : path, optional
        Folder for per-tile checkpoints (:mod:`cliffmap.checkpoint`); the
        caller removes it once the map is saved.
    resume : bool
        Reuse the tiles already in ``checkpoint`` (an interrupted run of the
        same build); without it the folder is cleared first.
    occupancy : OccupancyGrid, optional
        The environment's walls (:mod:`cliffmap.occupancy`): an observation
        belongs only to the locations within ``radius`` that can see it, and
        locations in occupied cells are skipped (kept, with no mixture and
        the variable ``occupancy`` = 1; see :func:`~cliffmap.occupancy.mask_occupied`).
    **fit_params
        Passed to :class:`~cliffmap.fit.SWGMM` (e.g. ``selection="bic"``).

    Returns
    -------
    CliffMap
    """
    if jobs == 0 or jobs < -1:
        raise InputError(f"jobs must be a positive number of processes or -1 (all), not {jobs}")
    if min_observations < 0:
        raise InputError(f"min_observations must be >= 0, not {min_observations}")
    obs = validate(observations)
    sensor = sensor or obs.attrs.get("sensor", "fixed")
    if period is None:
        period = obs.attrs.get("period")
    if period is None:
        group = next((obs[c].to_numpy() for c in ("track_id", "station_id") if c in obs), None)
        period = estimate_period(obs["time"].to_numpy(), group)
    params = SWGMM(**fit_params).get_params()  # unknown parameter names fail here, before any work

    x, y = obs["x"].to_numpy(), obs["y"].to_numpy()
    if isinstance(locations, str):
        locations = _station_locations(obs, locations)
    if locations is not None:
        locs = np.asarray(locations, dtype=float).reshape(-1, 2)
        grid = Grid.points(locs[:, 0], locs[:, 1])
    elif bounds is not None:
        grid = Grid.regular(bounds, step)
    else:
        grid = Grid.covering(x, y, step)
    visible = None if occupancy is None else occupancy.line_of_sight
    loc, idx = associate(grid, x, y, radius, visible=visible)
    if loc.size == 0:
        raise InputError(
            "no observation lies within the radius of any map location", column="bounds"
        )

    speed = obs["speed"].to_numpy()
    moving = speed[idx] > 0
    t = obs["time"].to_numpy()
    times = motion_times(
        loc,
        t[idx],
        moving,
        len(grid),
        period=float(period),
        sensor=sensor,
        span=(float(t.min()), float(t.max())),
    )
    n_obs = np.bincount(loc, minlength=len(grid))
    n_moving = np.bincount(loc[moving], minlength=len(grid))

    samples_theta = obs["theta"].to_numpy()[idx[moving]]
    samples_speed = speed[idx[moving]]
    starts = np.searchsorted(loc[moving], np.arange(len(grid) + 1))
    fitted_locations = np.flatnonzero(n_moving >= max(2, min_observations))
    samples = [
        np.column_stack(
            [samples_theta[starts[i] : starts[i + 1]], samples_speed[starts[i] : starts[i + 1]]]
        )
        for i in fitted_locations
    ]
    saved = None
    if checkpoint is not None:
        key = fingerprint(samples, params, TILE)
        saved = Checkpoint(Path(checkpoint), key, resume=resume)
    mixtures = fit_locations(samples, fit_params, jobs=jobs, progress=progress, checkpoint=saved)

    empty: _Mixture = (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2)))
    per_location = [empty] * len(grid)
    for i, mixture in zip(fitted_locations, mixtures, strict=True):
        per_location[i] = mixture

    attrs: dict[str, Any] = {
        "step": float(step) if locations is None else float("nan"),
        "radius": float(radius),
        "total_time": float(times.total),
        "sensor": sensor,
        "period": float(period),
        "min_observations": int(min_observations),
        "fit_parameters": json.dumps(params, sort_keys=True),
        "dequantized": int(bool(obs.attrs.get("dequantized", False))),
        "source": str(obs.attrs.get("source", "")),
        "input_format": str(obs.attrs.get("format", "")),
        "cliffmap_version": __version__,
    }
    if grid.shape is not None:
        attrs.update({"grid_ny": grid.shape[0], "grid_nx": grid.shape[1]})
    built = CliffMap.from_mixtures(
        grid.x,
        grid.y,
        per_location,
        times.motion_probability,
        times.observation_ratio,
        n_observations=n_obs,
        n_moving=n_moving,
        observed_time=times.observed,
        motion_time=times.moving,
        attrs=attrs,
    )
    return built if occupancy is None else CliffMap(mask_occupied(built.dataset, occupancy))
