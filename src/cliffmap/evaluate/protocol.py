r"""The paper's evaluation protocol (Kucner et al. 2017, Sec. IV-A, Table I).

In-sample and held out by track: :ref:`def-held-out` in ``docs/definitions.md``.

For one recording (a day), at every location of a dense map (0.5 m step,
0.5 m radius) with at least ``min_observations`` observations, each model of
that location is judged twice against the observations there:

``divergence_bits``
    the paper's judge: the k-NN divergence of eq. 19 (bits, d = 2, θ
    periodic) between the observations and ``m`` samples drawn from the model;
``loglik_nats``
    the mean log-density of the observations under the model,
    :math:`\frac{1}{n'} \sum_{i=1}^{n'} \log q(\theta_i, \rho_i)` (nats per
    observation) over the location's :math:`n'` *moving* observations
    (ρ > 0; a no-motion observation has no direction, and the models are
    densities of motion).  Held out, its expectation is
    :math:`E_p[\log q] = -H(p) - \mathrm{KL}(p \| q)`, with p the
    distribution of the scored observations: the difference between two
    models is an unbiased estimate of the difference of their divergences
    from the flow, with no sampling from the model and no neighbour search.
    In-sample it is the fit's own training log-likelihood.
    A histogram's density is mixed with 1 % of a broad one so that an empty
    bin is not :math:`-\infty` (:mod:`cliffmap.evaluate.histogram`); the
    mixtures' densities are positive at every ρ > 0 and are used as they are.

The models:

``cliff``
    the dense CLiFF-map;
``histogram``
    the per-location histogram baseline (bins of ``theta_bin`` rad ×
    ``speed_bin`` m/s, :mod:`cliffmap.evaluate.histogram`);
``hist_interp``
    the histograms of a sparse sub-grid, bilinearly interpolated to the other
    locations (the 4-nearest-histogram reconstruction baseline);
``mc``, ``nw``
    the dense map rebuilt from its sparse sub-grid by Monte Carlo or
    Nadaraya–Watson imputation (:mod:`cliffmap.use.impute`), for every kernel size
    of the sweep (Fig. 9).

Reconstructions (``hist_interp``, ``mc``, ``nw``) are scored at the locations
*not* on the sub-grid — the ones that were rebuilt; the kept ones are the
dense map itself.

Two protocols:

``in-sample`` (the paper's)
    every model is fitted to all observations and compared with the same
    observations;
``held-out``
    the tracks are split at random (seeded, by track id) into a fitting half
    and a scoring half; the models are fitted to the first and compared with
    the observations of the second at the same locations.  A model that
    over-fits (a fine histogram) wins in-sample and loses here.

Choices the paper leaves open, stated here:

* ``m = max(n, min_samples)`` samples per location, for every model alike
  (the estimator's :math:`\log(m/(n-1))` term corrects for ``m ≠ n``);
* the axes are scaled once per location from its observations alone
  (:func:`~cliffmap.evaluate.divergence.default_scale` of the observations),
  so every model of a location is measured with the same metric;
* *empty* (no-motion) observations: where a sensor samples time (``sensor ==
  "stations"``), the observations include the zero-speed rows and every
  model's sample is empty with probability :math:`1 - \bar p` (the dense
  map's p̄ at that location), an empty observation being ρ = 0 at a uniform
  θ; a fixed camera's track velocities are motion only, and so are the samples;
* every draw uses its own seeded stream ``(seed, protocol, method, spacing,
  kernel, location)``, so the result is deterministic and independent of
  ``jobs``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from tqdm.auto import tqdm

from cliffmap import swgmm
from cliffmap.build.driver import DEFAULT_MIN_OBSERVATIONS, build_map
from cliffmap.circular import TWO_PI
from cliffmap.errors import InputError
from cliffmap.evaluate.divergence import default_scale, knn_divergence
from cliffmap.evaluate.histogram import HistogramMap
from cliffmap.fit.batch import METHODS as FIT_METHODS
from cliffmap.grid import associate
from cliffmap.map import CliffMap
from cliffmap.use.impute import impute, sparse_map, subgrid

__all__ = [
    "COLUMNS",
    "METHODS",
    "PROTOCOLS",
    "DayEvaluation",
    "Protocol",
    "evaluate_day",
    "location_observations",
    "split_tracks",
]

#: Models compared, in the order of the paper's Table I.
METHODS = ("cliff", "histogram", "hist_interp", "mc", "nw")

#: ``in-sample`` is the paper's protocol; ``held-out`` scores on other tracks.
PROTOCOLS = ("in-sample", "held-out")

#: Columns of the per-location results.
COLUMNS = [
    "day",
    "protocol",
    "method",
    "spacing_m",
    "kernel_m",
    "location",
    "x",
    "y",
    "n_observations",
    "n_samples",
    "divergence_bits",
    "loglik_nats",
]

Sampler = Callable[[int, int, np.random.Generator], "NDArray[np.float64] | None"]

#: ``logpdf(locations, X)``: log-density of each observation ``X[i]`` (θ, ρ) under
#: the model of ``locations[i]``, NaN where the model has no distribution there.
LogDensity = Callable[["NDArray[np.int64]", "NDArray[np.float64]"], "NDArray[np.float64]"]


@dataclass(frozen=True)
class Protocol:
    """Every setting of an evaluation (defaults: the paper's where it gives them).

    Attributes
    ----------
    step, radius : float
        Dense map, m (paper: 0.5 and 0.5).
    spacings : tuple of float
        Sparse sub-grids, m (paper: 1 and 4).
    kernels : tuple of float
        Kernel sizes σ of the imputation sweep, m (paper Fig. 9).
    theta_bin, speed_bin : float
        Histogram bins, rad and m/s (paper: 0.12 rad, 1–2.25 m/s by day).
    k : int
        Neighbour order of the divergence estimator.
    min_samples : int
        Fewest samples drawn from a model at a location (``m = max(n, this)``).
    virtual_samples : int
        Virtual observations per imputed location.
    min_observations : int
        Fewest observations for a location to be fitted and scored.
    test_fraction : float
        Share of the tracks scored in the held-out protocol.
    seed : int
        Seed of every random choice.
    method : {"shrinkage", "paper"}
        How every mixture is fitted (:class:`~cliffmap.fit.SWGMM`), for the
        dense map and the imputations.
    protocols : tuple of str
        Which of :data:`PROTOCOLS` to run.
    """

    step: float = 0.5
    radius: float = 0.5
    spacings: tuple[float, ...] = (1.0, 4.0)
    kernels: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)
    theta_bin: float = 0.12
    speed_bin: float = 1.0
    k: int = 1
    min_samples: int = 500
    virtual_samples: int = 500
    min_observations: int = DEFAULT_MIN_OBSERVATIONS
    test_fraction: float = 0.5
    seed: int = 0
    method: str = "shrinkage"
    protocols: tuple[str, ...] = PROTOCOLS

    def __post_init__(self) -> None:
        unknown = set(self.protocols) - set(PROTOCOLS)
        if unknown or not self.protocols:
            raise InputError(f"protocols must be among {PROTOCOLS}, not {sorted(unknown)}")
        if not 0 < self.test_fraction < 1:
            raise InputError(f"test_fraction must be in (0, 1), not {self.test_fraction}")
        for name in ("step", "radius", "theta_bin", "speed_bin"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, not {getattr(self, name)}")
        if any(not s > 0 for s in (*self.spacings, *self.kernels)):
            raise InputError("spacings and kernels must be positive sizes in metres")
        if self.method not in FIT_METHODS:
            raise InputError(f"method must be one of {', '.join(FIT_METHODS)}, not {self.method!r}")
        if self.k < 1 or self.min_samples < 1 or self.virtual_samples < 1:
            raise InputError("k, min_samples and virtual_samples must be >= 1")


@dataclass
class DayEvaluation:
    """What :func:`evaluate_day` measured, and the maps behind its figures.

    Attributes
    ----------
    results : pandas.DataFrame
        One row per (protocol, method, spacing, kernel, location), columns
        :data:`COLUMNS`; ``divergence_bits`` and ``loglik_nats`` are NaN where
        the model has no distribution at a location that has observations,
        and ``loglik_nats`` also where none of them is moving.
    dense : dict
        Protocol → the dense CLiFF-map fitted in it.
    reconstructions : dict
        ``(protocol, spacing, method, kernel)`` → the sparse input
        (``method == "sparse"``, kernel None) or the imputed map.
    seconds : float
        Wall time of the whole evaluation.
    """

    results: pd.DataFrame
    dense: dict[str, CliffMap] = field(default_factory=dict)
    reconstructions: dict[tuple[str, float, str, float | None], CliffMap] = field(
        default_factory=dict
    )
    seconds: float = 0.0


def split_tracks(
    observations: pd.DataFrame, test_fraction: float, seed: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Split the observations by track into a fitting and a scoring part.

    Each track goes to the scoring part with probability ``test_fraction``
    (a seeded permutation of the sorted track ids), so no person's velocities
    are on both sides.

    Parameters
    ----------
    observations : pandas.DataFrame
        Observations with ``track_id``.
    test_fraction : float
        Share of the tracks put in the scoring part.
    seed : int
        Seed of the permutation.
    """
    if "track_id" not in observations:
        raise InputError(
            "the held-out protocol splits by track: these observations have no track_id",
            column="track_id",
        )
    tracks = np.unique(observations["track_id"].to_numpy())
    if tracks.size < 2:
        raise InputError("the held-out protocol needs at least two tracks", column="track_id")
    order = np.random.default_rng([seed, 1]).permutation(tracks.size)
    n_test = min(tracks.size - 1, max(1, round(test_fraction * tracks.size)))
    test = np.isin(observations["track_id"].to_numpy(), tracks[order[:n_test]])
    fit, score = observations[~test], observations[test]
    fit.attrs, score.attrs = dict(observations.attrs), dict(observations.attrs)
    return fit, score


def location_observations(
    cliffmap: CliffMap, observations: pd.DataFrame, radius: float, *, include_empty: bool
) -> list[NDArray[np.float64]]:
    """The (θ, ρ) observations within ``radius`` of every location of a map.

    With ``include_empty`` the zero-speed rows are kept (as ρ = 0 and a
    uniform θ, seeded by location, since an empty observation has no
    direction); otherwise only moving observations.

    Parameters
    ----------
    cliffmap : CliffMap
        The map whose locations are used.
    observations : pandas.DataFrame
        Observations table.
    radius : float
        Association radius, m.
    include_empty : bool
        Keep zero-speed observations (see above).
    """
    table = observations if include_empty else observations[observations["speed"] > 0]
    loc, idx = associate(  # sorted by location
        cliffmap.grid,
        table["x"].to_numpy(),
        table["y"].to_numpy(),
        radius,
    )
    X = np.column_stack([table["theta"].to_numpy()[idx], table["speed"].to_numpy()[idx]])
    starts = np.searchsorted(loc, np.arange(cliffmap.n_locations + 1))
    out = [X[starts[i] : starts[i + 1]] for i in range(cliffmap.n_locations)]
    if include_empty:
        for i, Xi in enumerate(out):
            empty = Xi[:, 1] == 0
            Xi[empty, 0] = np.random.default_rng([i, 2]).uniform(0, TWO_PI, empty.sum())
    return out


def _with_empties(
    Y: NDArray[np.float64], p_bar: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Make each sample empty (ρ = 0, uniform θ) with probability ``1 − p̄``."""
    empty = rng.random(len(Y)) >= p_bar
    Y[empty] = np.column_stack([rng.uniform(0, TWO_PI, empty.sum()), np.zeros(empty.sum())])
    return Y


def _map_sampler(cliffmap: CliffMap) -> Sampler:
    def draw(location: int, m: int, rng: np.random.Generator) -> NDArray[np.float64] | None:
        weights, means, covs = cliffmap.mixture(location)
        if weights.size == 0:
            return None
        Y, _ = swgmm.sample(m, weights, means, covs, rng)
        return Y

    return draw


def _histogram_sampler(hist: HistogramMap) -> Sampler:
    def draw(location: int, m: int, rng: np.random.Generator) -> NDArray[np.float64] | None:
        return hist.sample(location, m, rng) if hist.counts[location].sum() > 0 else None

    return draw


def _map_logpdf(cliffmap: CliffMap) -> LogDensity:
    """The map's own :meth:`~cliffmap.map.CliffMap.logpdf`, evaluated at each location's point."""

    def logpdf(locations: NDArray[np.int64], X: NDArray[np.float64]) -> NDArray[np.float64]:
        return cliffmap.logpdf(cliffmap.x[locations], cliffmap.y[locations], X[:, 0], X[:, 1])

    return logpdf


def _with_motion_probability(draw: Sampler, p_bar: NDArray[np.float64] | None) -> Sampler:
    """``draw``, its samples made empty by :func:`_with_empties` at each location's p̄ if given."""
    if p_bar is None:
        return draw

    def with_empties(location: int, m: int, rng: np.random.Generator) -> NDArray | None:
        Y = draw(location, m, rng)
        return None if Y is None else _with_empties(Y, p_bar[location], rng)

    return with_empties


def _score(
    observed: list[NDArray[np.float64]],
    locations: NDArray[np.int64],
    samples: NDArray[np.int64],
    draw: Sampler,
    protocol: Protocol,
    stream: tuple[int, ...],
) -> NDArray[np.float64]:
    """Divergences (bits) of one model at the listed locations, from ``samples`` draws each.

    The estimator takes θ modulo 2π itself (:func:`knn_divergence`).
    """
    bits = np.full(locations.size, np.nan)
    for j, (location, m) in enumerate(zip(locations, samples, strict=True)):
        rng = np.random.default_rng([protocol.seed, *stream, int(location)])
        Y = draw(int(location), int(m), rng)
        if Y is not None:
            X = observed[location]
            bits[j] = knn_divergence(X, Y, protocol.k, scale=default_scale(X, X), random_state=rng)
    return bits


def _mean_loglik(
    moving: list[NDArray[np.float64]], locations: NDArray[np.int64], logpdf: LogDensity
) -> NDArray[np.float64]:
    r"""Mean log-density (nats) of each listed location's moving observations under one model.

    .. math:: \bar\ell_l = \frac{1}{n'_l} \sum_{i=1}^{n'_l} \log q_l(\theta_{li}, \rho_{li})

    NaN where the model has no distribution at the location or it has no
    moving observation.
    """
    sizes = np.array([len(moving[location]) for location in locations], dtype=np.int64)
    if sizes.sum() == 0:
        return np.full(locations.size, np.nan)
    X = np.concatenate([moving[location] for location in locations])
    logp = logpdf(np.repeat(locations, sizes), X)
    row = np.repeat(np.arange(locations.size), sizes)
    totals = np.bincount(row, weights=logp, minlength=locations.size)
    return np.divide(totals, sizes, out=np.full(locations.size, np.nan), where=sizes > 0)


def _millimetres(value: float | None) -> int:
    return 0 if value is None else round(1000 * value)


@dataclass
class _Scorer:
    """Scores models against one protocol's observations and collects the rows."""

    day: str
    name: str
    index: int
    dense: CliffMap
    observed: list[NDArray[np.float64]]
    protocol: Protocol
    bar: tqdm
    frames: list[pd.DataFrame] = field(default_factory=list)
    counts: NDArray[np.int64] = field(init=False)
    moving: list[NDArray[np.float64]] = field(init=False)

    def __post_init__(self) -> None:
        self.counts = np.array([len(X) for X in self.observed], dtype=np.int64)
        self.moving = [X[X[:, 1] > 0] for X in self.observed]

    def __call__(
        self,
        method: str,
        spacing: float,
        kernel: float | None,
        draw: Sampler,
        logpdf: LogDensity,
        at: NDArray[np.int64],
    ) -> None:
        stream = (self.index, METHODS.index(method), _millimetres(spacing), _millimetres(kernel))
        n = self.counts[at]
        m = np.maximum(n, self.protocol.min_samples)
        bits = _score(self.observed, at, m, draw, self.protocol, stream)
        nats = _mean_loglik(self.moving, at, logpdf)
        frame = {
            "day": self.day,
            "protocol": self.name,
            "method": method,
            "spacing_m": spacing,
            "kernel_m": np.nan if kernel is None else kernel,
            "location": at,
            "x": self.dense.x[at],
            "y": self.dense.y[at],
            "n_observations": n,
            "n_samples": m,
            "divergence_bits": bits,
            "loglik_nats": nats,
        }
        self.frames.append(pd.DataFrame(frame, columns=COLUMNS))
        self.bar.update()


def evaluate_day(
    observations: pd.DataFrame,
    protocol: Protocol | None = None,
    *,
    day: str = "",
    jobs: int = 1,
    progress: bool = False,
) -> DayEvaluation:
    """Run the evaluation of one recording (module docstring) and return every per-location score.

    Parameters
    ----------
    observations : pandas.DataFrame
        The day's observations (:func:`cliffmap.read`), dequantized where the
        positions are whole pixels (:ref:`def-quantization`, ``docs/definitions.md``).
    protocol : Protocol, optional
        The settings; default :class:`Protocol` ().
    day : str
        Name written in the ``day`` column.
    jobs : int
        Parallel processes for the map fits.
    progress : bool
        Show a progress bar of the steps on stderr.
    """
    protocol = protocol or Protocol()
    started = time.perf_counter()
    stations = observations.attrs.get("sensor") == "stations"
    place: dict[str, Any] = {"locations": "stations"} if stations else {"step": protocol.step}
    options = {
        "radius": protocol.radius,
        "min_observations": protocol.min_observations,
        "jobs": jobs,
        "method": protocol.method,
        **place,
    }
    full = build_map(observations, **options)
    if not stations:  # every protocol on the grid of the whole day
        options["bounds"] = (full.x.min(), full.x.max(), full.y.min(), full.y.max())
    on_grid = full.grid_shape is not None
    per_protocol = 2 + on_grid * len(protocol.spacings) * (1 + 2 * len(protocol.kernels))
    evaluation = DayEvaluation(pd.DataFrame(columns=COLUMNS))
    bar = tqdm(
        total=len(protocol.protocols) * per_protocol,
        desc=f"evaluating {day}",
        disable=not progress,
        leave=False,
    )
    frames: list[pd.DataFrame] = []
    with bar:
        for index, name in enumerate(protocol.protocols):
            if name == "in-sample":
                fit, scored, dense = observations, observations, full
            else:
                fit, scored = split_tracks(observations, protocol.test_fraction, protocol.seed)
                dense = build_map(fit, **options)
            evaluation.dense[name] = dense
            observed = location_observations(dense, scored, protocol.radius, include_empty=stations)
            score = _Scorer(day, name, index, dense, observed, protocol, bar)
            _score_protocol(score, fit, evaluation, stations=stations, jobs=jobs)
            frames += score.frames
    evaluation.results = pd.concat(frames, ignore_index=True)
    evaluation.seconds = time.perf_counter() - started
    return evaluation


def _score_protocol(
    score: _Scorer, fit: pd.DataFrame, evaluation: DayEvaluation, *, stations: bool, jobs: int
) -> None:
    """Every model of one protocol: dense CLiFF and histogram, then each sparse reconstruction."""
    protocol, dense = score.protocol, score.dense
    scored_at = np.flatnonzero(score.counts >= max(protocol.min_observations, protocol.k + 1))
    p_bar = dense.dataset["motion_probability"].to_numpy() if stations else None
    hist = HistogramMap.from_observations(
        dense.grid,
        fit,
        protocol.radius,
        protocol.theta_bin,
        protocol.speed_bin,
    )
    cliff = _with_motion_probability(_map_sampler(dense), p_bar)
    score("cliff", protocol.step, None, cliff, _map_logpdf(dense), scored_at)
    histogram = _with_motion_probability(_histogram_sampler(hist), p_bar)
    score("histogram", protocol.step, None, histogram, hist.logpdf, scored_at)
    if dense.grid_shape is None:
        return
    for spacing in protocol.spacings:
        kept, _ = subgrid(dense, spacing)
        keep = np.zeros(dense.n_locations, dtype=bool)
        keep[kept] = True
        targets = scored_at[~keep[scored_at]]
        sparse = sparse_map(dense, spacing)
        evaluation.reconstructions[(score.name, spacing, "sparse", None)] = sparse
        interp = hist.interpolate(keep, spacing)
        score("hist_interp", spacing, None, _histogram_sampler(interp), interp.logpdf, targets)
        if not (sparse.dataset["n_components"].to_numpy() > 0).any():
            # an area smaller than the sub-grid: nothing to rebuild from
            tqdm.write(
                f"cliffmap: note: {score.day}: no location of the {spacing:g} m sub-grid has a "
                "distribution; MC and NW not scored there",
                file=sys.stderr,
            )
            score.bar.update(2 * len(protocol.kernels))
            continue
        for kernel in protocol.kernels:
            for method in ("mc", "nw"):
                rebuilt = impute(
                    sparse,
                    method,
                    kernel,
                    n_samples=protocol.virtual_samples,
                    random_state=protocol.seed,
                    jobs=jobs,
                    fit_params={"method": protocol.method},
                )
                if not (np.allclose(rebuilt.x, dense.x) and np.allclose(rebuilt.y, dense.y)):
                    raise RuntimeError("the imputed grid differs from the dense grid")
                evaluation.reconstructions[(score.name, spacing, method, kernel)] = rebuilt
                draw, logpdf = _map_sampler(rebuilt), _map_logpdf(rebuilt)
                score(method, spacing, kernel, draw, logpdf, targets)
