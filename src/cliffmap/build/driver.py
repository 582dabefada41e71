"""Building a CLiFF-map from observations: discretise, then fit every location.

``build_map`` builds from a table in memory: it places the locations (a
regular grid or given points), associates every observation within
``radius`` (paper Sec. III-B), computes p̄ and q̄ (eqs. 6–7,
:mod:`cliffmap.grid`), and fits an :class:`~cliffmap.fit.SWGMM` at every
location with enough moving observations.  Locations are independent, so
they are fitted in parallel (``jobs``) in fixed tiles; every fit is
deterministic, so the map is the same for every number of jobs.

``build_tiled`` builds the same map from observations that need not fit in
memory (a :class:`~cliffmap.io.store.ObservationStore`), spatial tile by
spatial tile, locally or on a Dask cluster; both are the plan, discretise
and assemble steps of :mod:`cliffmap.build.tiles`.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from cliffmap._version import __version__
from cliffmap.build.checkpoint import Checkpoint, fingerprint
from cliffmap.build.tiles import (
    COLUMNS,
    DEFAULT_TILE,
    Box,
    Plan,
    Source,
    Tile,
    assemble,
    discretise,
    split_tiles,
)
from cliffmap.errors import InputError
from cliffmap.fit import SWGMM
from cliffmap.fit.batch import compile_merging, fit_many
from cliffmap.grid import POOL_WEIGHT, Grid, default_pool_radius
from cliffmap.io.store import ObservationStore
from cliffmap.map import CliffMap
from cliffmap.observations import estimate_period, validate
from cliffmap.occupancy import OccupancyGrid

__all__ = [
    "DEFAULT_MIN_OBSERVATIONS",
    "TILE",
    "build_map",
    "build_tiled",
    "fit_locations",
    "fit_tile",
    "plan_for",
]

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


#: One location's samples (θ, ρ), the track id of each (or None) and the weight of each.
_Samples = tuple[NDArray[np.float64], NDArray[Any] | None, NDArray[np.float64]]


def _fit_tiles(tiles: list[list[_Samples]], params: dict[str, Any]) -> list[list[_Mixture]]:
    """Fit consecutive tiles in one batch (:func:`cliffmap.fit.batch.fit_many`), per tile."""
    pairs = [pair for tile in tiles for pair in tile]
    fits = fit_many(
        [X for X, _, _ in pairs], params, [g for _, g, _ in pairs], [w for *_, w in pairs]
    )
    fitted = iter((f.weights, f.means, f.covariances) for f in fits)
    return [[next(fitted) for _ in tile] for tile in tiles]


def _batches(tiles: list[list[_Samples]], todo: list[int]) -> list[list[int]]:
    """Split ``todo`` (tile indices, increasing) into runs of consecutive tiles.

    A run holds at most :data:`BATCH_OBSERVATIONS` observations (but at least
    one tile) and at most ``ceil(len(todo) / MIN_BATCHES)`` tiles, so that
    checkpoints and the progress bar advance during a build.
    """
    most = max(1, -(-len(todo) // MIN_BATCHES))
    batches: list[list[int]] = []
    size = 0
    for t in todo:
        n = sum(len(X) for X, *_ in tiles[t])
        if not batches or len(batches[-1]) == most or size + n > BATCH_OBSERVATIONS:
            batches.append([])
            size = 0
        batches[-1].append(t)
        size += n
    return batches


def _kernels_cached() -> bool:
    """Whether Numba has cached the compiled EM (else the first fit compiles).

    Where Numba's own cache locator puts it: beside the source, in
    ``NUMBA_CACHE_DIR`` if set, or in a folder of the user's when the
    source's folder is not writable (an install into a system Python).
    """
    from cliffmap.fit import em_kernel

    try:  # Numba's (private) cache of the dispatcher knows the index file it would read
        index = em_kernel.em_segments._cache._cache_file._index_path
    except AttributeError:  # a Numba laid out otherwise: its default place, beside the source
        cache = Path(em_kernel.__file__).parent / "__pycache__"
        return any(cache.glob("em_kernel.em_segments-*.nbi"))
    return Path(index).exists()


def _compile_first(params: dict[str, Any], progress: bool) -> None:
    """Compile the kernels of a fit with ``params`` unless Numba has them cached.

    Called before a progress bar starts (in-memory and tiled builds), so that
    the bar's rate and time left are the fit's, with a line on stderr saying
    what the wait is when ``progress`` is on.

    Parameters
    ----------
    params : dict
        Validated :class:`~cliffmap.fit.SWGMM` parameters.
    progress : bool
        Whether the build shows progress (then the compilation is announced).
    """
    if _kernels_cached():
        return
    if progress:
        tqdm.write(
            "cliffmap: compiling the fitting kernels, once per install (half a minute or so)...",
            file=sys.stderr,
        )
    _compile(params)


#: What the helper process of :func:`_compile` runs: the small fit, with the default parameters.
_COMPILE_HELPER = (
    "from cliffmap.build.driver import _fit_one_location; from cliffmap.fit import SWGMM; "
    "_fit_one_location(SWGMM().validated_params())"
)


def _compile(params: dict[str, Any]) -> None:
    """Compile (and cache) the kernels a fit with ``params`` uses, two processes at once.

    For the default method a helper process fits one small location (mean
    shift and EM; the merging it then finds cached) while this one compiles
    the merging (:func:`cliffmap.fit.batch.compile_merging`, 7.5 s of the 27 s
    all kernels take on 2 cores): the first ``cliffmap demo`` took 25.6 s
    instead of 31.5 s in one process.  Then the same small fit here loads them
    all from the cache (or compiles what the helper did not).
    """
    if params["method"] == "shrinkage":
        helper = subprocess.Popen(
            [sys.executable, "-c", _COMPILE_HELPER],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            compile_merging()
            helper.wait()
        finally:
            if helper.poll() is None:
                helper.kill()
                helper.wait()
    _fit_one_location(params)


def _fit_one_location(params: dict[str, Any]) -> None:
    """Fit one small synthetic location: Numba compiles (or loads) the kernels ``params`` use."""
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.normal(1.0, 0.3, 60) % (2 * np.pi), np.abs(rng.normal(1.0, 0.2, 60))])
    fit_many([X], params, [np.repeat(np.arange(6), 10)])


def fit_locations(
    samples: list[NDArray[np.float64]],
    params: dict[str, Any],
    *,
    groups: list[NDArray[Any] | None] | None = None,
    weights: list[NDArray[np.float64]] | None = None,
    jobs: int = 1,
    progress: bool = False,
    checkpoint: Checkpoint | None = None,
    label: str = "fitting",
) -> list[_Mixture]:
    """Fit every array of samples, in tiles of :data:`TILE` locations, keeping the order.

    Tiles already in ``checkpoint`` are read instead of fitted; the others are
    fitted in batches of consecutive tiles (:func:`_batches`), in this process
    with Numba's threads (``jobs=1``) or in ``jobs`` processes (joblib gives
    each worker ``cores // jobs`` Numba threads, ``NUMBA_NUM_THREADS``), and
    every tile is written there as soon as its batch is done.  A location's
    mixture depends neither on its batch nor on the thread count, so the result
    is the same for any ``jobs``.  ``groups`` are the track ids of the samples
    (the ``"shrinkage"`` method counts people by them); ``params`` are
    :class:`~cliffmap.fit.SWGMM` parameters, validated here before any work.
    ``label`` names the progress bar.

    Parameters
    ----------
    samples : list of ndarray, shape (n_l, 2)
        Each location's moving (θ, ρ) observations.
    params : dict
        :class:`~cliffmap.fit.SWGMM` parameters.
    groups : list of ndarray or None, optional
        Each location's track ids, aligned with its samples.
    weights : list of ndarray, optional
        Each location's sample weights (default 1; pooled observations weigh
        less, :func:`~cliffmap.grid.associate_pooled`).
    jobs : int
        Parallel processes (``-1``: all cores).
    progress : bool
        Show a progress bar on stderr.
    checkpoint : Checkpoint, optional
        Where finished tiles are saved and read back.
    label : str, optional
        Name of the progress bar.
    """
    params = SWGMM(**params).validated_params()
    pairs = list(
        zip(
            samples,
            groups or [None] * len(samples),
            weights or [np.ones(len(X)) for X in samples],
            strict=True,
        )
    )
    tiles = [pairs[i : i + TILE] for i in range(0, len(pairs), TILE)]
    done: dict[int, list[_Mixture]] = {}
    if checkpoint is not None:
        for t, tile in enumerate(tiles):
            loaded = checkpoint.load(t, len(tile))
            if loaded is not None:
                done[t] = loaded
    todo = [t for t in range(len(tiles)) if t not in done]
    if todo:
        _compile_first(params, progress)
    bar = tqdm(total=len(samples), desc=label, unit="loc", disable=not progress, leave=False)
    with bar:
        bar.update(sum(len(tiles[t]) for t in done))
        batches = _batches(tiles, todo)
        work = ([tiles[t] for t in batch] for batch in batches)
        fitted: Iterator[list[list[_Mixture]]]
        if jobs == 1:
            fitted = (_fit_tiles(batch, params) for batch in work)
        else:
            fitted = _in_processes(_fit_tiles, ((batch, params) for batch in work), jobs)
        for batch, results in zip(batches, fitted, strict=True):
            for t, result in zip(batch, results, strict=True):
                done[t] = result
                if checkpoint is not None:
                    checkpoint.save(t, result)
                bar.update(len(result))
    return [mixture for t in range(len(tiles)) for mixture in done[t]]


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
    label: str = "fitting",
    max_locations: int | None = None,
    pool_radius: float | None = None,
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
    label : str
        The progress bar's name (a time-of-day build names each window's).
    checkpoint : path, optional
        Folder for per-tile checkpoints (:mod:`cliffmap.build.checkpoint`); the
        caller removes it once the map is saved.
    resume : bool
        Reuse the tiles already in ``checkpoint`` (an interrupted run of the
        same build); without it the folder is cleared first.
    occupancy : OccupancyGrid, optional
        The environment's walls (:mod:`cliffmap.occupancy`): an observation
        belongs only to the locations within ``radius`` that can see it, and
        locations in occupied cells are skipped (kept, with no mixture and
        the variable ``occupancy`` = 1; see :func:`~cliffmap.occupancy.mask_occupied`).
    max_locations : int, optional
        Most grid locations to allocate (default
        :data:`cliffmap.limits.MAX_LOCATIONS`): a larger grid is refused
        before any work.
    pool_radius : float, optional
        A location's fit also takes the observations beyond ``radius`` and
        within ``pool_radius`` (m), at weight
        :data:`~cliffmap.grid.POOL_WEIGHT` (counts, p̄ and q̄ are of the
        radius alone); default
        :func:`~cliffmap.grid.default_pool_radius`: 1.5 × ``radius`` for the
        default method, ``radius`` (no pooling) for ``method="paper"``.
    **fit_params
        Passed to :class:`~cliffmap.fit.SWGMM` (e.g. ``method="paper"``).

    Returns
    -------
    CliffMap
    """
    if jobs == 0 or jobs < -1:
        raise InputError(f"jobs must be a positive number of processes or -1 (all), not {jobs}")
    obs = validate(observations)
    plan = plan_for(
        obs,
        step=step,
        radius=radius,
        bounds=bounds,
        locations=locations,
        min_observations=min_observations,
        sensor=sensor,
        period=period,
        fit_params=fit_params,
        occupancy=occupancy,
        max_locations=max_locations,
        pool_radius=pool_radius,
    )
    tile = discretise(plan, obs)
    saved = None
    if checkpoint is not None:
        key = fingerprint(
            tile.samples, tile.groups, tile.weights, SWGMM(**fit_params).get_params(), TILE
        )
        saved = Checkpoint(Path(checkpoint), key, resume=resume)
    with build_threads():
        tile.mixtures = fit_locations(
            tile.samples,
            fit_params,
            groups=tile.groups,
            weights=tile.weights,
            jobs=jobs,
            progress=progress,
            checkpoint=saved,
            label=label,
        )
    return assemble(plan, [tile])


#: The OpenMP setting of a build (:func:`passive_openmp_wait`).
OMP_WAIT_POLICY = "PASSIVE"


@contextlib.contextmanager
def build_threads() -> Iterator[None]:
    """The thread settings of a build, for the time of its fits only.

    One BLAS thread (:func:`one_blas_thread`) and idle OpenMP threads that
    sleep (:func:`passive_openmp_wait`).  They are applied here, by the build,
    not when :mod:`cliffmap` is imported, so a program that imports it keeps
    its own environment.
    """
    with passive_openmp_wait(), one_blas_thread():
        yield


@contextlib.contextmanager
def passive_openmp_wait() -> Iterator[None]:
    """``OMP_WAIT_POLICY=PASSIVE`` in the environment while the block runs, then as before.

    The fit kernels (:mod:`cliffmap.fit.em_kernel`, :mod:`cliffmap.fit.mean_shift_kernel`)
    run locations in parallel with ``numba.prange``.  On Linux Numba's threads
    are OpenMP's (GNU libgomp), whose idle threads busy-wait for the next
    parallel region by default; a build launches hundreds of short regions, and
    on a machine whose cores are taken that spinning steals the core from the
    working thread (measured on 24 Aug under load: 3.8 s CPU end to end against
    2.9 s).  ``PASSIVE`` makes them sleep.  It is only a default: a value already
    in the environment is kept.  OpenMP reads it once, when Numba loads it at
    the first parallel call of the process: a build that is that call gets
    sleeping threads, as do the worker processes it starts; the environment
    itself is restored on leaving.
    """
    if "OMP_WAIT_POLICY" in os.environ:
        yield
        return
    os.environ["OMP_WAIT_POLICY"] = OMP_WAIT_POLICY
    try:
        yield
    finally:
        os.environ.pop("OMP_WAIT_POLICY", None)


def _in_processes(
    function: Any, calls: Iterable[tuple[Any, ...]], jobs: int, *, ordered: bool = True
) -> Iterator[Any]:
    """``function(*args)`` for each of ``calls`` in ``jobs`` joblib (loky) processes, in order.

    Each worker process gets one BLAS thread (loky's ``inner_max_num_threads``),
    as :func:`one_blas_thread` gives this one; with ``ordered=False`` the
    results come as they are done.
    joblib is imported here, by the builds that use processes: with asyncio,
    psutil and multiprocessing it is 0.04 s of every build's start otherwise.
    """
    from joblib import Parallel, delayed, parallel_config

    with parallel_config(backend="loky", inner_max_num_threads=1):  # read when Parallel is made
        parallel = Parallel(
            n_jobs=jobs, return_as="generator" if ordered else "generator_unordered"
        )
    return iter(parallel(delayed(function)(*args) for args in calls))


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run fits with one BLAS thread, here and in joblib's worker processes (:func:`_in_processes`).

    A multi-threaded BLAS sums in another order, so the fit of a busy location
    (measured on the ATC day: above about 10^4 observations) would change in
    its last bits with the number of BLAS threads, which differs between the
    main process, joblib's workers and Dask's.  One thread everywhere makes
    the map the same for every path, job and worker count; it is also faster,
    as the parallelism is over locations (3x on a busy ATC location).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _station_locations(obs: pd.DataFrame, name: str) -> NDArray[np.float64]:
    """Mean position of each station, in order of station id."""
    if name != "stations":
        raise InputError(f"locations must be an array or 'stations', not {name!r}")
    if "station_id" not in obs:
        raise InputError("locations='stations' needs observations with a station_id column")
    return obs.groupby("station_id", sort=True)[["x", "y"]].mean().to_numpy()


def plan_for(
    source: pd.DataFrame | ObservationStore,
    *,
    step: float,
    radius: float,
    bounds: Box | None = None,
    locations: NDArray[np.float64] | str | None = None,
    min_observations: int = DEFAULT_MIN_OBSERVATIONS,
    sensor: str | None = None,
    period: float | None = None,
    fit_params: dict[str, Any] | None = None,
    occupancy: OccupancyGrid | None = None,
    max_locations: int | None = None,
    pool_radius: float | None = None,
) -> Plan:
    """The :class:`~cliffmap.build.tiles.Plan` of a build of a validated table or a store.

    The grid is ``locations`` if given, else a regular grid over ``bounds``,
    else over the observations' extent rounded out to multiples of ``step``;
    the map's attributes record the options and, of the observations'
    ``attrs``, ``dequantized``, the file names of ``source`` and ``format``.
    Defaults as :func:`build_map`.  Of a table: ``sensor`` and ``period``
    from ``source.attrs``, else ``"fixed"`` and the median time step within
    tracks or stations (:func:`~cliffmap.observations.estimate_period`); the
    extent and time span are those of its rows.  Of an
    :class:`~cliffmap.io.store.ObservationStore`: all from its metadata,
    computed exactly over the whole input at ingest, so the plan is that of
    the store's table.

    Parameters
    ----------
    source : pandas.DataFrame or ObservationStore
        A validated observations table, or an opened store.
    step, radius, bounds, locations, min_observations, sensor, period, occupancy, max_locations
        As in :func:`build_map`; ``locations="stations"`` needs a table.
    pool_radius : float, optional
        As in :func:`build_map`.
    fit_params : dict, optional
        :class:`~cliffmap.fit.SWGMM` parameters.
    """
    source_attrs = source.attrs
    if isinstance(source, ObservationStore):
        if isinstance(locations, str):
            raise InputError(
                "locations at the stations need the observations in memory; "
                "build from the input files instead of the store",
                source.path,
            )
        extent, span = source.extent, source.span
        period = source_attrs["period"] if period is None else period
        sensor = sensor or source_attrs["sensor"]
    else:
        if period is None:
            period = source_attrs.get("period")
        if period is None:
            group = next(
                (source[c].to_numpy() for c in ("track_id", "station_id") if c in source), None
            )
            period = estimate_period(source["time"].to_numpy(), group)
        if isinstance(locations, str):
            locations = _station_locations(source, locations)
        x, y, t = (source[c].to_numpy() for c in ("x", "y", "time"))
        extent, span = (x.min(), x.max(), y.min(), y.max()), (t.min(), t.max())
        sensor = sensor or source_attrs.get("sensor", "fixed")
    fit_params = fit_params or {}
    if min_observations < 0:
        raise InputError(f"min_observations must be >= 0, not {min_observations}")
    params = SWGMM(**fit_params).validated_params()  # bad parameters fail here, before any work
    if pool_radius is None:
        pool_radius = default_pool_radius(params["method"], radius)
    if not (np.isfinite(pool_radius) and pool_radius >= radius):
        raise InputError(
            f"pool_radius must be at least the radius ({radius} m), got {pool_radius}",
            column="pool_radius",
        )
    if locations is not None:
        locs = np.asarray(locations, dtype=float).reshape(-1, 2)
        grid = Grid.points(locs[:, 0], locs[:, 1])
    elif bounds is not None:
        grid = Grid.regular(bounds, step, max_locations)
    else:
        grid = Grid.covering(np.asarray(extent[:2]), np.asarray(extent[2:]), step, max_locations)
    attrs: dict[str, Any] = {
        "step": float(step) if locations is None else float("nan"),
        "radius": float(radius),
        "pool_radius": float(pool_radius),
        "pool_weight": POOL_WEIGHT,
        "total_time": float("nan"),  # set by assemble
        "sensor": sensor,
        "period": float(period),
        "min_observations": int(min_observations),
        "fit_parameters": json.dumps(params, sort_keys=True),
        "dequantized": int(bool(source_attrs.get("dequantized", False))),
        # file names only: a map carries no paths of the machine it was built on
        "source": ";".join(Path(s).name for s in str(source_attrs.get("source", "")).split(";")),
        "input_format": str(source_attrs.get("format", "")),
        "cliffmap_version": __version__,
    }
    if grid.shape is not None:
        attrs.update({"grid_ny": grid.shape[0], "grid_nx": grid.shape[1]})
    return Plan(
        grid,
        float(radius),
        (float(span[0]), float(span[1])),
        float(period),
        sensor,
        int(min_observations),
        dict(fit_params),
        attrs,
        occupancy,
        float(pool_radius),
    )


def fit_tile(plan: Plan, source: Source, locations: NDArray[np.int64]) -> Tile:
    """Discretise and fit one tile of locations, reading its observations and halo.

    The tile comes back without its samples (only what :func:`assemble` needs).

    Parameters
    ----------
    plan : Plan
        The build's plan.
    source : Source
        Where the tile's observations are read from (a table or a store).
    locations : ndarray of int
        The tile's location indices.
    """
    tracks = ("track_id",) if "track_id" in source.id_columns else ()
    tile = discretise(plan, source.read(plan.halo(locations), COLUMNS + tracks), locations)
    with build_threads():
        tile.mixtures = fit_locations(
            tile.samples, plan.fit_params, groups=tile.groups, weights=tile.weights
        )
    tile.samples, tile.groups, tile.weights = [], [], []
    return tile


def build_tiled(
    plan: Plan,
    source: Source,
    *,
    tile: int = DEFAULT_TILE,
    jobs: int = 1,
    progress: bool = False,
    client: Any = None,
) -> CliffMap:
    """Build the map of ``plan`` tile by tile, each tile reading only its observations.

    The memory of a tile is that of the observations within its box and
    halo, so a store larger than memory (:class:`~cliffmap.io.store.ObservationStore`)
    builds in bounded memory.  The map is identical to :func:`build_map` of
    the whole table, for every ``tile`` size and worker count.

    Parameters
    ----------
    plan : Plan
    source : Source
        Where tiles read their observations (a store, or a
        :class:`~cliffmap.build.tiles.TableSource`).
    tile : int
        Grid nodes per side of a tile.
    jobs : int
        Local processes, one tile each at a time (``-1``: all cores);
        ignored with ``client``.
    progress : bool
        Show a progress bar on stderr.
    client : distributed.Client, optional
        Run the tiles on this Dask cluster (:mod:`cliffmap.build.distributed`).
    """
    if jobs == 0 or jobs < -1:
        raise InputError(f"jobs must be a positive number of processes or -1 (all), not {jobs}")
    tiles = split_tiles(plan.grid, tile)
    if client is None or getattr(client, "cluster", None) is not None:
        # here, or on a local cluster sharing this machine's kernel cache: compile before
        # the bar (a first tiled build sat at 0 % with no word, then showed 1:34 left)
        _compile_first(SWGMM(**plan.fit_params).validated_params(), progress)
    if client is not None:
        from cliffmap.build.distributed import run_tiles

        done: Iterable[Tile] = run_tiles(client, plan, source, tiles)
    elif jobs == 1:
        done = (fit_tile(plan, source, t) for t in tiles)
    else:
        done = _in_processes(fit_tile, ((plan, source, t) for t in tiles), jobs, ordered=False)
    bar = tqdm(total=len(plan.grid), desc="tiles", unit="loc", disable=not progress, leave=False)
    with bar:
        return assemble(plan, _counted(done, bar))


def _counted(tiles: Iterable[Tile], bar: Any) -> Iterator[Tile]:
    """Yield ``tiles`` as they come, advancing ``bar`` by each tile's locations.

    Parameters
    ----------
    tiles : iterable of Tile
        Fitted tiles.
    bar : tqdm.tqdm
        The progress bar (its ``update`` returns whether it redrew, not the tile).

    Yields
    ------
    Tile
        Each tile of ``tiles``, after the bar counted it.
    """
    for tile in tiles:
        bar.update(tile.locations.size)
        yield tile
