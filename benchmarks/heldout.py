"""Held-out-by-person log-likelihood of per-location velocity densities.

    python benchmarks/heldout.py [--data edinburgh,atc,...] [--days 24Aug,25Aug]
        [--hours 9,10,11] [--models shrinkage,paper,kde,hist] [--seed 0]
        [--max-locations N] [--stability] [--csv OUT] [--data-dir DIR]

The judge of a per-location distribution over (orientation θ ∈ [0, 2π),
speed ρ > 0): how much density it gives to the velocities of people it has
never seen (docs/estimator.md has the measured tables).  Other scripts import
it to evaluate a new estimator::

    import heldout
    data = heldout.load(heldout.datasets(["edinburgh"], days=["24Aug"])[0])
    cells = heldout.cells(data)
    rows = heldout.evaluate(MyEstimator, data, cells)  # a factory: MyEstimator()
    print(heldout.summarize(rows))

Protocol
--------
Observations
    ``cliffmap.read`` of each file with its default options (Edinburgh and
    wind are dequantized: Edinburgh's whole-pixel positions are dithered by
    ±½ px before differencing, the wind's 0.01 m/s u and v readings by
    ±0.005 m/s).  Only moving velocities (``speed > 0``) are used.
Locations
    A regular grid at ``step`` over the extent of the data (origin at the
    smallest x and y); a location's observations are those within ``radius``
    of it (``scipy.spatial.cKDTree.query_ball_point``).  The wind stations
    are measured one at a time at 30 known positions, so there the locations
    are the stations themselves (the "sparse" CLiFF-map case).
Split
    The track ids are split in two halves A and B at random (``--seed``).
    The wind has no tracks: each station's 30 s recording is cut into
    contiguous 5 s blocks, alternately given to A and B.  2-fold: fit on A
    and score B, then fit on B and score A.  A location is scored in a fold
    when its training half has >= 10 observations and its test half >= 1
    (:data:`MIN_TRAIN`, :data:`MIN_TEST`); the version restricted to >= 10
    test observations is reported beside it.  The scored (location, fold)
    cells depend on the data only, so every model is scored on the same
    observations.
Figure
    Nats per held-out observation, pooled: the sum of the log-densities of
    all scored held-out observations of both folds over their number.  Also
    the per-location mean (each location's held-out log-densities of both
    folds averaged, then the mean over locations) and the numbers of
    locations and observations.  A fit or score that raises gives -inf to
    every held-out observation of its cell, and so does a NaN density: -inf
    is never dropped; a mean that includes k of them is shown as
    ``-inf (k obs)``, and the same means with every log-density clipped at
    :data:`FLOOR` (-20 nats) are reported beside it.
Models
    Factories: a callable ``make()`` returning an object with ``fit(X)`` and
    ``score_samples(X)``, X of shape (n, 2) = (θ, ρ); when ``fit`` accepts a
    ``groups`` keyword it also receives the track id (wind: block id) of each
    training observation.  Built in (:func:`models`):

    ``shrinkage``
        ``cliffmap.SWGMM()``, the package's default (``method="shrinkage"``), as
        ``cliffmap build`` fits it: on the training half's observations within
        the radius and, at half weight, out to 1.5 radii (:class:`Pooled`); its
        ``fit`` takes ``groups``, by which it counts the training half's people.
    ``unpooled``
        The same on the cell's training observations alone.
    ``paper``
        ``cliffmap.SWGMM(method="paper")``, the paper's Sec. III-A.
    ``swgmm:KEY=VALUE:...``
        ``cliffmap.SWGMM(KEY=VALUE, ...)``, any constructor arguments; a
        value is an int, else a float, else a string, and ``A/B/...`` is a
        tuple of them (``swgmm:prior_strengths=0.3/3``,
        ``swgmm:bandwidth=0.2/0.1``).
    ``kde``
        :class:`CylinderKDE`: a wrapped-normal kernel in θ times a Gaussian
        kernel in ρ reflected at 0, both bandwidths chosen per location by
        5-fold cross-validation grouped by track on the training half only
        (θ: ``geomspace(0.03, 1.5, 10)`` rad, ρ: ``geomspace(0.02, 1, 10)``
        m/s).  The search runs on a random subsample of at most 1000
        training observations; the bandwidths found are scaled by
        ``(m / n) ** (1 / 6)`` (the n^(-1/(d+4)) rate, d = 2) for the n
        training observations.  Every held-out observation is scored.
    ``hist``
        :class:`Histogram`: 0.12 rad × 1 m/s bins (52 bins of 2π/52 rad
        over the circle), 99 % of it mixed with 1 % of a broad density
        (uniform in θ, half-normal in ρ with scale twice the training RMS
        speed) so that an empty bin is not -inf.
    ``hist-raw``
        The same histogram without the broad density (an empty bin is -inf).

    For the wind, whose speeds are 20 times smaller (≈0.05 m/s), the KDE's
    speed bandwidths and the histogram's speed bin are multiplied by 0.05
    (``Dataset.speed_scale``).
Stability
    :func:`stability`: at busy locations (>= 400 observations, >= 10 in each
    half), the model is fitted on each half of the split and the symmetric
    Kullback-Leibler divergence KL(A‖B) + KL(B‖A) between the two fits is
    estimated by Monte Carlo (2000 draws from each fit's ``sample``, scored
    under both).

Data sets
---------
===============  ==========================================  =======  ======  ==========
name             file(s) under ``--data-dir``                step, m  radius  held out
===============  ==========================================  =======  ======  ==========
edinburgh-DDMon  edinburgh-forum/tracks.DDMon.txt            0.5      0.5     by track
atc              atc-20121024-1hz/split_data_random/         1        1       by track
                 atc-1024-H_train.csv, H in ``--hours``
thor1            thor-cliff-lhmp/trajectories/               0.5      0.5     by track
                 thor1_exp-1-run-2.csv
thor3            thor-cliff-lhmp/trajectories/               0.5      0.5     by track
                 thor3_exp-3-run-2.csv
magni-A          thor-magni-sc1/A.csv                        0.5      0.5     by track
magni-B          thor-magni-sc1/B.csv                        0.5      0.5     by track
wind             wind-wada2010/air.csv                       stations 0.1     5 s blocks
===============  ==========================================  =======  ======  ==========

``--data edinburgh`` gives one data set per day of ``--days`` (default the
five August days 24Aug…28Aug) and, with several days, a row pooling them;
``--hours`` defaults to 9, 10, 11 (the 12 h training file is not in the
data folder).  The steps and radii are those of the reference maps shipped
with the data (THÖR 0.5 m, ATC 1 m) and of the package's Edinburgh maps.  A
THÖR-MAGNI track is a helmet's run between time gaps, as ``cliffmap.read``
splits them (9 helmets recur over the recording days).

With the radius equal to the step, an observation lies within the radius of
about π locations and is scored at each of them: the pooled figure weighs
every (location, held-out observation) pair once.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property, partial
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree
from scipy.special import logsumexp

import cliffmap
from cliffmap.grid import POOL_REACH, POOL_WEIGHT, Grid, associate_pooled

MIN_TRAIN = 10
"""Fewest training observations of a scored location."""
MIN_TEST = 1
"""Fewest held-out observations of a scored location."""
MIN_TEST_STRICT = 10
"""Fewest held-out observations of the strict version of the figure."""
FLOOR = -20.0
"""Log-density (nats) each held-out observation is clipped at in the floored figures."""
BUSY = 400
"""Fewest observations of a location :func:`stability` measures."""
WIND_BLOCK = 5.0
"""Length (s) of the wind's alternating hold-out blocks."""
WIND_SPEED_SCALE = 0.05
"""Speed scale of the wind relative to walking people."""
DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
EDINBURGH_DAYS = ("24Aug", "25Aug", "26Aug", "27Aug", "28Aug")
ATC_HOURS = (9, 10, 11)
TAU = 2.0 * np.pi
LOG_SQRT_TAU = 0.5 * np.log(TAU)


@dataclass(frozen=True)
class Dataset:
    """One data set of the benchmark.

    Parameters
    ----------
    name : str
        Row label of the tables.
    paths : tuple of pathlib.Path
        Observation files, read with ``cliffmap.read`` and concatenated.
    step : float or None
        Grid step, m; None for fixed stations (the locations are the stations).
    radius : float
        Radius of a location's neighbourhood, m.
    speed_scale : float
        Typical speed relative to walking people; scales the speed parameters
        of the built-in KDE and histogram.
    """

    name: str
    paths: tuple[Path, ...]
    step: float | None
    radius: float
    speed_scale: float = 1.0


@dataclass(frozen=True)
class Data:
    """Moving observations of a data set, with their groups and hold-out halves.

    Parameters
    ----------
    dataset : Dataset
        Where they come from.
    xy : ndarray, shape (n, 2)
        Positions, m.
    X : ndarray, shape (n, 2)
        Velocities (θ in [0, 2π), ρ > 0).
    groups : ndarray, shape (n,)
        Integer track id (wind: block id) of each observation.
    half : ndarray of bool, shape (n,)
        True for half B of the split.
    sites : ndarray, shape (S, 2), optional
        Positions of fixed stations (their mean measured position), which are
        then the locations; None for tracks.
    """

    dataset: Dataset
    xy: np.ndarray
    X: np.ndarray
    groups: np.ndarray
    half: np.ndarray
    sites: np.ndarray | None = None

    @cached_property
    def tree(self) -> cKDTree:
        """A k-d tree of :attr:`xy` (the pooled models' neighbours)."""
        return cKDTree(self.xy)


@dataclass(frozen=True)
class Cells:
    """The scored (location, fold) cells of a data set.

    Parameters
    ----------
    centres : ndarray, shape (L, 2)
        Every location with at least one observation.
    members : list of ndarray
        Indices (into :class:`Data`) of each location's observations.
    scored : pandas.DataFrame
        One row per scored cell: ``location`` (index into ``centres``),
        ``fold`` (0: fit on A and score B, 1: fit on B and score A),
        ``n_train``, ``n_test``.
    """

    centres: np.ndarray
    members: list[np.ndarray]
    scored: pd.DataFrame


def datasets(
    names: Sequence[str],
    data_dir: Path = DEFAULT_DATA,
    *,
    days: Sequence[str] = EDINBURGH_DAYS,
    hours: Sequence[int] = ATC_HOURS,
) -> list[Dataset]:
    """The benchmark's data sets of the given names.

    Parameters
    ----------
    names : sequence of str
        ``edinburgh`` (one data set per day of ``days``), ``atc``, ``thor1``,
        ``thor3``, ``magni-A``, ``magni-B``, ``wind``.
    data_dir : pathlib.Path
        The shared data folder.
    days : sequence of str
        Edinburgh days, e.g. ``"24Aug"``.
    hours : sequence of int
        ATC hours (start hour of each hourly ``_train.csv`` file).

    Returns
    -------
    list of Dataset
    """
    thor = data_dir / "thor-cliff-lhmp" / "trajectories"
    fixed = {
        "atc": lambda: Dataset(
            "atc",
            tuple(
                data_dir / "atc-20121024-1hz" / "split_data_random" / f"atc-1024-{h}_train.csv"
                for h in hours
            ),
            1.0,
            1.0,
        ),
        "thor1": lambda: Dataset("thor1", (thor / "thor1_exp-1-run-2.csv",), 0.5, 0.5),
        "thor3": lambda: Dataset("thor3", (thor / "thor3_exp-3-run-2.csv",), 0.5, 0.5),
        "magni-A": lambda: Dataset("magni-A", (data_dir / "thor-magni-sc1" / "A.csv",), 0.5, 0.5),
        "magni-B": lambda: Dataset("magni-B", (data_dir / "thor-magni-sc1" / "B.csv",), 0.5, 0.5),
        "wind": lambda: Dataset(
            "wind", (data_dir / "wind-wada2010" / "air.csv",), None, 0.1, WIND_SPEED_SCALE
        ),
    }
    out = []
    for name in names:
        if name == "edinburgh":
            out += [
                Dataset(
                    f"edinburgh-{day}",
                    (data_dir / "edinburgh-forum" / f"tracks.{day}.txt",),
                    0.5,
                    0.5,
                )
                for day in days
            ]
        elif name in fixed:
            out.append(fixed[name]())
        else:
            raise ValueError(f"unknown data set {name!r}; known: edinburgh, {', '.join(fixed)}")
    return out


def load(dataset: Dataset, seed: int = 0) -> Data:
    """Read a data set's moving observations and split them in two halves.

    Parameters
    ----------
    dataset : Dataset
    seed : int
        Seed of the random split of the track ids (the wind's blocks
        alternate and do not depend on it).

    Returns
    -------
    Data
    """
    frame = pd.concat([cliffmap.read(path) for path in dataset.paths], ignore_index=True)
    frame = frame[frame["speed"] > 0]
    sites = None
    if "station_id" in frame:
        sites = frame.groupby("station_id")[["x", "y"]].mean().to_numpy()
        station = frame["station_id"].to_numpy()
        start = frame.groupby("station_id")["time"].transform("min").to_numpy()
        block = ((frame["time"].to_numpy() - start) // WIND_BLOCK).astype(np.int64)
        groups = station.astype(np.int64) * 10_000 + block
        half = block % 2 == 1
    else:
        groups = pd.factorize(frame["track_id"])[0]
        ids = np.random.default_rng(seed).permutation(groups.max() + 1)
        half = ids[groups] % 2 == 1
    return Data(
        dataset,
        frame[["x", "y"]].to_numpy(dtype=float),
        frame[["theta", "speed"]].to_numpy(dtype=float),
        groups,
        half,
        sites,
    )


def cells(
    data: Data,
    *,
    min_train: int = MIN_TRAIN,
    min_test: int = MIN_TEST,
    max_locations: int | None = None,
    seed: int = 0,
) -> Cells:
    """Locations of a data set and the (location, fold) cells that are scored.

    Parameters
    ----------
    data : Data
    min_train, min_test : int
        Fewest training and held-out observations of a scored cell.
    max_locations : int, optional
        Keep the cells of at most this many locations (drawn at random among
        those with a scored cell), to try things out on a subset.
    seed : int
        Seed of that draw.

    Returns
    -------
    Cells
    """
    step = data.dataset.step
    if data.sites is not None:
        centres = data.sites
    else:
        low, high = data.xy.min(axis=0), data.xy.max(axis=0)
        axes = [np.arange(lo, hi + step, step) for lo, hi in zip(low, high, strict=True)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    neighbours = cKDTree(data.xy).query_ball_point(centres, data.dataset.radius)
    sizes = np.fromiter(map(len, neighbours), dtype=np.int64, count=len(neighbours))
    occupied = np.flatnonzero(sizes)
    members = [np.asarray(neighbours[i], dtype=np.int64) for i in occupied]
    in_b = np.array([data.half[m].sum() for m in members], dtype=np.int64)
    n_b = pd.Series(in_b)
    n_a = pd.Series(sizes[occupied] - in_b)
    scored = pd.concat(
        [
            pd.DataFrame({"location": n_a.index, "fold": 0, "n_train": n_a, "n_test": n_b}),
            pd.DataFrame({"location": n_b.index, "fold": 1, "n_train": n_b, "n_test": n_a}),
        ],
        ignore_index=True,
    )
    scored = scored[(scored["n_train"] >= min_train) & (scored["n_test"] >= min_test)]
    if max_locations is not None:
        chosen = np.unique(scored["location"])
        if chosen.size > max_locations:
            chosen = np.random.default_rng(seed).choice(chosen, max_locations, replace=False)
            scored = scored[scored["location"].isin(chosen)]
    scored = scored.sort_values(["location", "fold"], ignore_index=True)
    return Cells(centres[occupied], members, scored)


@dataclass(frozen=True)
class Pooled:
    """A model factory whose fits also take the neighbours' observations, as ``build`` does.

    At a location, the training half's observations within ``reach`` × the
    radius, those beyond the radius at weight
    :data:`cliffmap.grid.POOL_WEIGHT` (:func:`cliffmap.grid.associate_pooled`);
    the held-out observations are the cell's, within the radius, as for
    every model.

    Parameters
    ----------
    make : callable
        The factory; its models' ``fit`` must take ``sample_weight``.
    reach : float
        Pooling radius over the association radius.
    """

    make: Callable[[], object]
    reach: float

    def __call__(self) -> object:
        return self.make()


def training(
    make: Callable[[], object], data: Data, centre: np.ndarray, idx: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """The training observations of a model at a location, and their weights.

    ``idx`` are the training half's observations within the radius; a
    :class:`Pooled` model also gets the half's observations out to its reach.

    Parameters
    ----------
    make : callable
        Model factory.
    data : Data
    centre : ndarray, shape (2,)
        The location.
    idx : ndarray of int
        The training half's members of the cell.

    Returns
    -------
    idx : ndarray of int
        Observations to fit on.
    weight : ndarray or None
        Their weights (None: all 1, not pooled).
    """
    if not isinstance(make, Pooled) or make.reach <= 1.0:
        return idx, None
    radius, reach = data.dataset.radius, data.dataset.radius * make.reach
    near = np.asarray(data.tree.query_ball_point(centre, reach * (1 + 1e-9)), dtype=np.int64)
    near = np.sort(near[data.half[near] == data.half[idx[0]]])
    # the build's rule, on these candidates: which are the location's own
    x, y = data.xy[near].T
    _, pairs, own = associate_pooled(
        Grid.points([centre[0]], [centre[1]]), x, y, radius, pool_radius=reach
    )
    return near[pairs], np.where(own, 1.0, POOL_WEIGHT)


def fit(
    make: Callable[[], object],
    X: np.ndarray,
    groups: np.ndarray,
    weight: np.ndarray | None = None,
) -> object:
    """A new model from ``make()`` fitted to X, given ``groups`` if its ``fit`` takes them.

    Parameters
    ----------
    make : callable
        Model factory.
    X : ndarray, shape (n, 2)
        Training velocities (θ, ρ).
    groups : ndarray, shape (n,)
        Track (or block) id of each row of X.
    weight : ndarray, shape (n,), optional
        Sample weights (pooled observations, :func:`training`).

    Returns
    -------
    object
        The fitted model.
    """
    model = make()
    kwargs: dict[str, np.ndarray] = {} if weight is None else {"sample_weight": weight}
    if "groups" in inspect.signature(model.fit).parameters:
        kwargs["groups"] = groups
    model.fit(X, **kwargs)
    return model


def evaluate(
    make: Callable[[], object],
    data: Data,
    cells: Cells,
    *,
    model: str = "model",
    progress: bool = True,
) -> pd.DataFrame:
    """Fit and score a model on every scored cell of a data set.

    Parameters
    ----------
    make : callable
        Model factory (see the module docstring).
    data : Data
    cells : Cells
    model : str
        Label of the model in the rows and progress lines.
    progress : bool
        Write progress lines to stderr.

    Returns
    -------
    pandas.DataFrame
        One row per scored cell: ``dataset, model, location, x, y, fold,
        n_train, n_test``, ``loglik`` (sum of the finite held-out
        log-densities), ``n_ninf`` (held-out observations at -inf or NaN,
        all of them when the model raised), ``loglik_floored`` (sum of the
        log-densities clipped at :data:`FLOOR`), ``error`` (the exception, or
        ""), ``fit_seconds``, ``score_seconds``.
    """
    rows = []
    name = data.dataset.name
    started = last = time.perf_counter()
    for k, (location, fold) in enumerate(
        cells.scored[["location", "fold"]].itertuples(index=False)
    ):
        members = cells.members[location]
        in_b = data.half[members]
        train, test = (
            (members[~in_b], members[in_b]) if fold == 0 else (members[in_b], members[~in_b])
        )
        error, fit_seconds, score_seconds = "", 0.0, 0.0
        t0 = time.perf_counter()
        try:
            train, weight = training(make, data, cells.centres[location], train)
            fitted = fit(make, data.X[train], data.groups[train], weight)
            t1 = time.perf_counter()
            fit_seconds = t1 - t0
            logp = np.asarray(fitted.score_samples(data.X[test]), dtype=float)
            score_seconds = time.perf_counter() - t1
        except Exception as exc:  # a failing model is reported, not dropped
            error = f"{type(exc).__name__}: {exc}"
            logp = np.full(test.size, -np.inf)
        finite = np.isfinite(logp)
        rows.append(
            {
                "location": location,
                "fold": fold,
                "n_train": train.size,
                "n_test": test.size,
                "loglik": logp[finite].sum(),
                "n_ninf": int(test.size - finite.sum()),
                "loglik_floored": np.where(finite, np.maximum(logp, FLOOR), FLOOR).sum(),
                "error": error,
                "fit_seconds": fit_seconds,
                "score_seconds": score_seconds,
            }
        )
        now = time.perf_counter()
        if progress and (now - last > 30 or k + 1 == len(cells.scored)):
            print(
                f"[{name} {model}] {k + 1}/{len(cells.scored)} cells, {now - started:.0f} s",
                file=sys.stderr,
            )
            last = now
    out = pd.DataFrame(rows)
    centre = cells.centres[out["location"]]
    out.insert(0, "y", centre[:, 1])
    out.insert(0, "x", centre[:, 0])
    out.insert(0, "model", model)
    out.insert(0, "dataset", name)
    return out


def _nats(total: float, n: int, n_ninf: int) -> str:
    """A mean log-density for the tables: ``-inf (k obs)`` when k of them are -inf."""
    if n == 0:
        return "—"
    return f"−inf ({n_ninf} obs)" if n_ninf else f"{total / n:.3f}"


def _figures(rows: pd.DataFrame) -> dict[str, object]:
    """Pooled and per-location figures of a set of scored cells."""
    per_location = rows.groupby("location")[["loglik", "loglik_floored", "n_test", "n_ninf"]].sum()
    n = int(per_location["n_test"].sum())
    ninf_locations = int((per_location["n_ninf"] > 0).sum())
    mean_location = (per_location["loglik"] / per_location["n_test"]).mean()
    return {
        "locations": len(per_location),
        "obs": n,
        "pooled": _nats(rows["loglik"].sum(), n, int(rows["n_ninf"].sum())),
        "pooled_floored": f"{rows['loglik_floored'].sum() / n:.3f}" if n else "—",
        "per_location": f"−inf ({ninf_locations} loc)"
        if ninf_locations
        else f"{mean_location:.3f}",
        "per_location_floored": (
            f"{(per_location['loglik_floored'] / per_location['n_test']).mean():.3f}" if n else "—"
        ),
    }


def summarize(rows: pd.DataFrame) -> pd.DataFrame:
    """The figures of each data set × model.

    Parameters
    ----------
    rows : pandas.DataFrame
        Rows of :func:`evaluate` (any number of data sets and models).

    Returns
    -------
    pandas.DataFrame
        One row per (dataset, model): ``locations, obs, pooled,
        pooled_floored, per_location, per_location_floored`` over the cells
        with >= :data:`MIN_TEST` held-out observations, the same with suffix
        ``_10`` over those with >= :data:`MIN_TEST_STRICT`, ``ninf_obs``,
        ``failed_cells`` and ``seconds`` (fit + score).  Means are nats per
        held-out observation, as strings (``-inf (k obs)`` when k held-out
        observations are -inf).
    """
    out = []
    for (dataset, model), group in rows.groupby(["dataset", "model"], sort=False):
        strict = _figures(group[group["n_test"] >= MIN_TEST_STRICT])
        out.append(
            {
                "dataset": dataset,
                "model": model,
                **_figures(group),
                **{f"{key}_10": value for key, value in strict.items()},
                "ninf_obs": int(group["n_ninf"].sum()),
                "failed_cells": int((group["error"] != "").sum()),
                "seconds": group["fit_seconds"].sum() + group["score_seconds"].sum(),
            }
        )
    return pd.DataFrame(out)


def stability(
    make: Callable[[], object],
    data: Data,
    cells: Cells,
    *,
    busy: int = BUSY,
    n_samples: int = 2000,
    model: str = "model",
    progress: bool = True,
) -> pd.DataFrame:
    """Symmetric KL divergence between the fits on the two halves at busy locations.

    Parameters
    ----------
    make : callable
        Model factory; its models need ``sample(n)`` returning ``(X, labels)``.
    data : Data
    cells : Cells
        Its locations scored in both folds (>= :data:`MIN_TRAIN` observations
        in each half) with >= ``busy`` observations are measured.
    busy : int
        Fewest observations of a measured location.
    n_samples : int
        Monte Carlo draws from each fit.
    model : str
        Label of the model.
    progress : bool
        Write a progress line to stderr.

    Returns
    -------
    pandas.DataFrame
        One row per busy location: ``dataset, model, location, x, y, n_a,
        n_b``, ``kl_ab`` (KL(A‖B), nats), ``kl_ba``, ``skl`` (their sum),
        ``error``.  A failing fit gives NaN divergences and its message.
    """
    rows = []
    started = time.perf_counter()
    folds = cells.scored["location"].value_counts()
    for location in np.sort(folds.index[folds == 2]):
        members = cells.members[location]
        if members.size < busy:
            continue
        in_b = data.half[members]
        halves = (members[~in_b], members[in_b])
        row = {"location": location, "n_a": halves[0].size, "n_b": halves[1].size}
        try:
            centre = cells.centres[location]
            fits = []
            for half in halves:
                idx, weight = training(make, data, centre, half)
                fits.append(fit(make, data.X[idx], data.groups[idx], weight))
            draws = []
            for f in fits:
                X = np.array(f.sample(n_samples)[0], dtype=float)
                X[:, 0] %= TAU
                draws.append(X)
            kl_ab = np.mean(fits[0].score_samples(draws[0]) - fits[1].score_samples(draws[0]))
            kl_ba = np.mean(fits[1].score_samples(draws[1]) - fits[0].score_samples(draws[1]))
            row |= {"kl_ab": kl_ab, "kl_ba": kl_ba, "skl": kl_ab + kl_ba, "error": ""}
        except Exception as exc:  # reported, not dropped
            error = f"{type(exc).__name__}: {exc}"
            row |= {"kl_ab": np.nan, "kl_ba": np.nan, "skl": np.nan, "error": error}
        rows.append(row)
    if progress:
        print(
            f"[{data.dataset.name} {model}] stability at {len(rows)} busy locations, "
            f"{time.perf_counter() - started:.0f} s",
            file=sys.stderr,
        )
    columns = {"location": int, "n_a": int, "n_b": int, "kl_ab": float, "kl_ba": float}
    columns |= {"skl": float, "error": str}
    out = pd.DataFrame(rows, columns=list(columns)).astype(columns)
    centre = cells.centres[out["location"]]
    out.insert(0, "y", centre[:, 1])
    out.insert(0, "x", centre[:, 0])
    out.insert(0, "model", model)
    out.insert(0, "dataset", data.dataset.name)
    return out


def _wrapped(d: np.ndarray) -> np.ndarray:
    """Angle differences wrapped to [-π, π)."""
    return (d + np.pi) % TAU - np.pi


def _windings(h: float) -> np.ndarray:
    """Windings 2πk of a wrapped normal of scale h whose terms exceed e^-50 of its peak.

    A difference wrapped to [-π, π) is at least (2|k| - 1)π from winding k.
    """
    k = max(0, int(np.ceil((np.sqrt(100.0) * h / np.pi - 1.0) / 2.0)))
    return TAU * np.arange(-k, k + 1)


def _log_kernel(
    dtheta: np.ndarray, rho: np.ndarray, rho_i: np.ndarray, h: np.ndarray
) -> np.ndarray:
    """Log of the product kernel: wrapped normal in θ, reflected normal in ρ.

    Parameters
    ----------
    dtheta : ndarray, shape (m, n)
        Wrapped differences of orientation.
    rho : ndarray, shape (m, 1)
        Evaluated speeds.
    rho_i : ndarray, shape (1, n)
        Kernel centres' speeds.
    h : ndarray, shape (2,)
        Bandwidths (θ, ρ).
    """
    windings = _windings(h[0])
    if windings.size == 1:
        log_theta = -0.5 * (dtheta / h[0]) ** 2
    else:
        log_theta = logsumexp(-0.5 * ((dtheta[..., None] + windings) / h[0]) ** 2, axis=-1)
    log_rho = np.logaddexp(-0.5 * ((rho - rho_i) / h[1]) ** 2, -0.5 * ((rho + rho_i) / h[1]) ** 2)
    return log_theta + log_rho - 2.0 * LOG_SQRT_TAU - np.log(h[0]) - np.log(h[1])


class CylinderKDE:
    """Kernel density on the cylinder [0, 2π) × [0, ∞) of (orientation, speed).

    The density is the mean over the training points of a wrapped-normal
    kernel in θ times a Gaussian kernel in ρ reflected at ρ = 0, so it
    integrates to one over ρ >= 0.  Windings contributing less than e^-50 of
    a kernel's peak are left out (a held-out point π away from every
    training point can be off by up to log 2 nats, below about -50 nats).

    Parameters
    ----------
    theta_bandwidths : array_like
        Candidate θ bandwidths, rad.
    speed_bandwidths : array_like
        Candidate ρ bandwidths, m/s.
    n_folds : int
        Folds of the grouped cross-validation.
    cv_max : int
        Largest number of training observations the bandwidth search uses:
        a larger training set is subsampled at random and the bandwidths
        found scaled by ``(cv_max / n) ** (1 / 6)``.
    chunk : int
        Largest number of kernel evaluations held in memory at once.
    random_state : int or None
        Seed of the subsample, the folds and :meth:`sample`.

    Attributes
    ----------
    bandwidth_ : ndarray, shape (2,)
        The chosen (h_θ, h_ρ).
    cv_score_ : ndarray, shape (len(theta_bandwidths), len(speed_bandwidths))
        Mean held-out log-density of each candidate pair.
    """

    def __init__(
        self,
        theta_bandwidths: Sequence[float] = tuple(np.geomspace(0.03, 1.5, 10)),
        speed_bandwidths: Sequence[float] = tuple(np.geomspace(0.02, 1.0, 10)),
        n_folds: int = 5,
        cv_max: int = 1000,
        chunk: int = 2**22,
        random_state: int | None = 0,
    ) -> None:
        self.theta_bandwidths = theta_bandwidths
        self.speed_bandwidths = speed_bandwidths
        self.n_folds = n_folds
        self.cv_max = cv_max
        self.chunk = chunk
        self.random_state = random_state

    def fit(self, X: np.ndarray, groups: np.ndarray | None = None) -> CylinderKDE:
        """Keep the training points and choose the bandwidths by grouped CV.

        Parameters
        ----------
        X : ndarray, shape (n, 2)
            Training velocities (θ, ρ); n >= 2.
        groups : ndarray, shape (n,), optional
            Track id of each observation: the folds hold whole tracks.  With
            fewer than two groups (or None) the folds are contiguous runs of
            observations.

        Returns
        -------
        self
        """
        X = np.asarray(X, dtype=float)
        self.X_ = np.column_stack([X[:, 0] % TAU, X[:, 1]])
        n = len(X)
        rng = np.random.default_rng(self.random_state)
        subset = (
            np.sort(rng.choice(n, self.cv_max, replace=False)) if n > self.cv_max else np.arange(n)
        )
        m = subset.size
        labels = np.zeros(n, dtype=np.int64) if groups is None else pd.factorize(groups)[0]
        labels = pd.factorize(labels[subset])[0]
        n_groups = labels.max() + 1
        if n_groups >= 2:
            k = min(self.n_folds, n_groups)
            folds = rng.permutation(n_groups)[labels] % k
        else:
            k = min(self.n_folds, m)
            folds = np.arange(m) * k // m
        h_theta = np.asarray(self.theta_bandwidths, dtype=float)
        h_rho = np.asarray(self.speed_bandwidths, dtype=float)
        total = np.zeros((h_theta.size, h_rho.size))
        points = self.X_[subset]
        for fold in range(k):
            held = folds == fold
            total += self._cv_loglik(points[~held], points[held], h_theta, h_rho)
        self.cv_score_ = total / m
        best = np.unravel_index(np.argmax(self.cv_score_), self.cv_score_.shape)
        scale = (m / n) ** (1.0 / 6.0)
        self.bandwidth_ = np.array([h_theta[best[0]], h_rho[best[1]]]) * scale
        return self

    def _cv_loglik(
        self, train: np.ndarray, test: np.ndarray, h_theta: np.ndarray, h_rho: np.ndarray
    ) -> np.ndarray:
        """Summed log-density of ``test`` under the KDE of ``train``, per bandwidth pair.

        The squared distances (one per winding in θ, direct and reflected in
        ρ) are computed once, the unnormalised kernel matrices of every
        candidate bandwidth from them, and the density of every pair is a
        batched matrix product of its θ and ρ matrices.
        """
        n = train.shape[0]
        windings = _windings(h_theta.max())
        rows = max(1, self.chunk // (n * (h_theta.size + h_rho.size + windings.size + 3)))
        total = np.zeros((h_theta.size, h_rho.size))
        for start in range(0, test.shape[0], rows):
            part = test[start : start + rows]
            dtheta = _wrapped(part[:, :1] - train[:, 0])
            squares = {w: (dtheta + w) ** 2 for w in windings}
            rho, rho_i = part[:, 1:], train[:, 1]
            direct, reflected = (rho - rho_i) ** 2, (rho + rho_i) ** 2
            buffer = np.empty_like(dtheta)
            k_theta = np.zeros((len(part), h_theta.size, n))
            for a, h in enumerate(h_theta):
                for w in _windings(h):
                    np.multiply(squares[w], -0.5 / h**2, out=buffer)
                    k_theta[:, a] += np.exp(buffer, out=buffer)
            k_rho = np.empty((len(part), h_rho.size, n))
            for b, h in enumerate(h_rho):
                np.exp(np.multiply(direct, -0.5 / h**2, out=k_rho[:, b]), out=k_rho[:, b])
                np.multiply(reflected, -0.5 / h**2, out=buffer)
                k_rho[:, b] += np.exp(buffer, out=buffer)
            with np.errstate(divide="ignore"):
                total += np.log(k_theta @ k_rho.transpose(0, 2, 1)).sum(axis=0)
        norm = np.log(n) + 2.0 * LOG_SQRT_TAU + np.log(h_theta)[:, None] + np.log(h_rho)[None, :]
        return total - test.shape[0] * norm

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """Log-density of each row of X (-inf for ρ < 0).

        Parameters
        ----------
        X : ndarray, shape (m, 2)
            Velocities (θ, ρ).

        Returns
        -------
        ndarray, shape (m,)
        """
        X = np.asarray(X, dtype=float)
        n = len(self.X_)
        rows = max(1, self.chunk // (n * _windings(self.bandwidth_[0]).size))
        out = np.empty(len(X))
        for start in range(0, len(X), rows):
            part = X[start : start + rows]
            dtheta = _wrapped(part[:, :1] - self.X_[:, 0])
            log_k = _log_kernel(dtheta, part[:, 1:], self.X_[None, :, 1], self.bandwidth_)
            out[start : start + rows] = logsumexp(log_k, axis=1) - np.log(n)
        out[X[:, 1] < 0] = -np.inf
        return out

    def sample(self, n_samples: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Draw from the density.

        Parameters
        ----------
        n_samples : int

        Returns
        -------
        X : ndarray, shape (n_samples, 2)
        labels : ndarray, shape (n_samples,)
            Index of the training point each draw's kernel is centred on.
        """
        rng = np.random.default_rng(self.random_state)
        labels = rng.integers(len(self.X_), size=n_samples)
        noise = rng.normal(size=(n_samples, 2)) * self.bandwidth_
        X = self.X_[labels] + noise
        return np.column_stack([X[:, 0] % TAU, np.abs(X[:, 1])]), labels


class Histogram:
    """Histogram density over (θ, ρ), optionally mixed with a broad density.

    Parameters
    ----------
    theta_width : float
        Approximate θ bin width, rad; the circle gets ``round(2π / theta_width)``
        equal bins.
    speed_width : float
        ρ bin width, m/s; bins start at 0.
    floor_weight : float
        Weight of the broad density: uniform in θ, half-normal in ρ with scale
        twice the training RMS speed.
    random_state : int or None
        Seed of :meth:`sample`.
    """

    def __init__(
        self,
        theta_width: float = 0.12,
        speed_width: float = 1.0,
        floor_weight: float = 0.01,
        random_state: int | None = 0,
    ) -> None:
        self.theta_width = theta_width
        self.speed_width = speed_width
        self.floor_weight = floor_weight
        self.random_state = random_state

    def fit(self, X: np.ndarray) -> Histogram:
        """Count the training observations per bin.

        Parameters
        ----------
        X : ndarray, shape (n, 2)
            Training velocities (θ, ρ >= 0).

        Returns
        -------
        self
        """
        X = np.asarray(X, dtype=float)
        self.n_theta_ = max(1, round(TAU / self.theta_width))
        theta_bin, rho_bin = self._bins(X)
        counts = np.zeros((self.n_theta_, rho_bin.max() + 1))
        np.add.at(counts, (theta_bin, rho_bin), 1.0)
        self.probabilities_ = counts / len(X)
        self.scale_ = 2.0 * np.sqrt(np.mean(X[:, 1] ** 2))
        return self

    def _bins(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """θ and ρ bin of each row of X."""
        theta_bin = np.floor((X[:, 0] % TAU) / TAU * self.n_theta_).astype(np.int64) % self.n_theta_
        return theta_bin, np.floor(X[:, 1] / self.speed_width).astype(np.int64)

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """Log-density of each row of X (-inf for ρ < 0, and in empty bins without the floor).

        Parameters
        ----------
        X : ndarray, shape (m, 2)

        Returns
        -------
        ndarray, shape (m,)
        """
        X = np.asarray(X, dtype=float)
        theta_bin, rho_bin = self._bins(X)
        inside = (rho_bin >= 0) & (rho_bin < self.probabilities_.shape[1])
        p = np.zeros(len(X))
        p[inside] = self.probabilities_[theta_bin[inside], rho_bin[inside]]
        p /= (TAU / self.n_theta_) * self.speed_width
        rho = X[:, 1]
        broad = (
            np.where(
                rho >= 0,
                np.exp(-0.5 * (rho / self.scale_) ** 2) * 2.0 / (np.sqrt(TAU) * self.scale_),
                0.0,
            )
            / TAU
        )
        with np.errstate(divide="ignore"):
            return np.log((1.0 - self.floor_weight) * p + self.floor_weight * broad)

    def sample(self, n_samples: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Draw from the density.

        Parameters
        ----------
        n_samples : int

        Returns
        -------
        X : ndarray, shape (n_samples, 2)
        labels : ndarray, shape (n_samples,)
            Flat index of the bin of each draw, -1 for draws of the broad density.
        """
        rng = np.random.default_rng(self.random_state)
        cells = rng.choice(self.probabilities_.size, n_samples, p=self.probabilities_.ravel())
        theta_bin, rho_bin = np.unravel_index(cells, self.probabilities_.shape)
        u = rng.uniform(size=(n_samples, 2))
        X = np.column_stack(
            [(theta_bin + u[:, 0]) * TAU / self.n_theta_, (rho_bin + u[:, 1]) * self.speed_width]
        )
        broad = rng.uniform(size=n_samples) < self.floor_weight
        X[broad] = np.column_stack(
            [rng.uniform(0.0, TAU, broad.sum()), np.abs(rng.normal(0.0, self.scale_, broad.sum()))]
        )
        return X, np.where(broad, -1, cells)


ALIASES = {
    "shrinkage": f"swgmm:pool={POOL_REACH}",
    "unpooled": "swgmm",
    "paper": "swgmm:method=paper",
}
"""Short names of ``cliffmap.SWGMM`` specifications (:func:`models`)."""


def _value(text: str) -> int | float | str | tuple:
    """A constructor argument from the command line: int, else float, else the string.

    ``A/B/...`` is the tuple of its parts' values.
    """
    if "/" in text:
        return tuple(_value(part) for part in text.split("/"))
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def models(names: Sequence[str], *, speed_scale: float = 1.0, seed: int = 0) -> dict[str, Callable]:
    """Factories of the built-in models.

    Parameters
    ----------
    names : sequence of str
        ``kde``, ``hist``, ``hist-raw``, or ``swgmm[:KEY=VALUE[:KEY=VALUE...]]``:
        ``cliffmap.SWGMM`` with these constructor arguments (e.g.
        ``swgmm:prior_scale=3``), and ``pool=R``: fitted as a :class:`Pooled`
        model of reach R.  ``shrinkage`` is the package's default as ``build``
        fits it (``swgmm:pool=1.5``), ``unpooled`` the same fitted on the
        cell alone (``swgmm``) and ``paper`` is ``swgmm:method=paper``
        (:data:`ALIASES`).
    speed_scale : float
        Multiplies the KDE's speed bandwidths and the histogram's speed bin.
    seed : int
        ``random_state`` of every model (its sampling, the KDE's subsample and
        folds), unless a specification sets it.

    Returns
    -------
    dict
        Name (as given) to factory.

    Raises
    ------
    ValueError
        An unknown name or a malformed ``KEY=VALUE``.
    """
    builtin = {
        "kde": partial(
            CylinderKDE,
            speed_bandwidths=tuple(np.geomspace(0.02, 1.0, 10) * speed_scale),
            random_state=seed,
        ),
        "hist": partial(Histogram, speed_width=speed_scale, random_state=seed),
        "hist-raw": partial(
            Histogram, speed_width=speed_scale, floor_weight=0.0, random_state=seed
        ),
    }
    out = {}
    for name in names:
        kind, *options = ALIASES.get(name, name).split(":")
        if kind == "swgmm":
            pairs = [option.split("=") for option in options]
            if any(len(pair) != 2 for pair in pairs):
                raise ValueError(f"model {name!r}: options are KEY=VALUE")
            kwargs = {"random_state": seed} | {key: _value(value) for key, value in pairs}
            reach = float(kwargs.pop("pool", 1.0))
            make = partial(cliffmap.SWGMM, **kwargs)
            out[name] = Pooled(make, reach) if reach > 1.0 else make
        elif kind in builtin and not options:
            out[name] = builtin[kind]
        else:
            known = ", ".join([*ALIASES, *builtin, "swgmm[:KEY=VALUE...]"])
            raise ValueError(f"unknown model {name!r}; known: {known}")
    return out


def _markdown(table: pd.DataFrame) -> str:
    """A DataFrame as a markdown table (no tabulate dependency), missing values as "—"."""
    cells = table.map(lambda value: "—" if pd.isna(value) else str(value))
    lines = ["| " + " | ".join(cells.columns) + " |", "|" + "---|" * cells.shape[1]]
    lines += ["| " + " | ".join(row) + " |" for row in cells.itertuples(index=False)]
    return "\n".join(lines)


def _tables(rows: pd.DataFrame, walls: dict[tuple[str, str], float]) -> tuple[str, str]:
    """The pooled-figure matrix (data set × model) and the detailed table."""
    walls = dict(walls)
    days = rows[rows["dataset"].str.startswith("edinburgh-")]
    if days["dataset"].nunique() > 1:
        pooled = days.assign(
            dataset=f"edinburgh: {days['dataset'].nunique()} days",
            location=days["dataset"] + ":" + days["location"].astype(str),
        )
        rows = pd.concat([rows, pooled], ignore_index=True)
        for model in pooled["model"].unique():
            walls[pooled["dataset"].iat[0], model] = sum(
                walls[day, model] for day in days["dataset"].unique()
            )
    summary = summarize(rows)
    summary["wall_s"] = [
        walls[key] for key in zip(summary["dataset"], summary["model"], strict=True)
    ]
    matrix = summary.pivot(index="dataset", columns="model", values="pooled")
    matrix = matrix.loc[summary["dataset"].unique(), summary["model"].unique()].reset_index()
    detail = summary[
        [
            "dataset",
            "model",
            "locations",
            "obs",
            "pooled",
            "pooled_floored",
            "per_location",
            "per_location_floored",
            "locations_10",
            "obs_10",
            "pooled_10",
            "ninf_obs",
            "failed_cells",
            "wall_s",
        ]
    ].copy()
    detail["wall_s"] = detail["wall_s"].map("{:.1f}".format)
    return _markdown(matrix), _markdown(detail)


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: run the benchmark and print its tables (markdown)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default="edinburgh", help="comma-separated data sets")
    parser.add_argument("--days", default=",".join(EDINBURGH_DAYS), help="Edinburgh days")
    parser.add_argument("--hours", default=",".join(map(str, ATC_HOURS)), help="ATC hours")
    parser.add_argument(
        "--models", default="shrinkage,paper,kde,hist", help="comma-separated models"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-locations", type=int, default=None)
    parser.add_argument("--stability", action="store_true", help="also measure stability")
    parser.add_argument("--csv", type=Path, default=None, help="write per-location rows here")
    parser.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    args = parser.parse_args(argv)
    chosen = datasets(
        args.data.split(","),
        args.data_dir,
        days=args.days.split(","),
        hours=[int(h) for h in args.hours.split(",")],
    )
    names = args.models.split(",")
    rows, kl, walls = [], [], {}
    for dataset in chosen:
        data = load(dataset, args.seed)
        scored = cells(data, max_locations=args.max_locations, seed=args.seed)
        print(
            f"[{dataset.name}] {len(data.X)} moving observations, {len(scored.centres)} locations, "
            f"{scored.scored['location'].nunique()} scored in {len(scored.scored)} cells",
            file=sys.stderr,
        )
        for name, make in models(names, speed_scale=dataset.speed_scale, seed=args.seed).items():
            started = time.perf_counter()
            rows.append(evaluate(make, data, scored, model=name))
            walls[dataset.name, name] = time.perf_counter() - started
            if args.stability:
                kl.append(stability(make, data, scored, model=name))
    rows = pd.concat(rows, ignore_index=True)
    matrix, detail = _tables(rows, walls)
    print("Held-out nats per observation, pooled (>= 10 train, >= 1 test per location and fold)\n")
    print(matrix + "\n\n" + detail)
    if args.stability:
        kl = pd.concat(kl, ignore_index=True)
        table = kl.groupby(["dataset", "model"], sort=False).agg(
            busy_locations=("skl", "size"),
            failed=("error", lambda e: int((e != "").sum())),
            mean_skl=("skl", "mean"),
            median_skl=("skl", "median"),
        )
        print(
            f"\nSymmetric KL between the fits on the two halves, locations >= {BUSY} obs (nats)\n"
        )
        print(_markdown(table.round(3).reset_index()))
    if args.csv is not None:
        rows.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
