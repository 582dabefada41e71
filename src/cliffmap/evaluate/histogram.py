r"""The histogram baseline of the paper's evaluation (Sec. IV-A, Table I).

Each location stores a 2-D histogram of its (θ, ρ) observations; the paper
uses bins of 0.12 rad in orientation and, depending on the day, 1–2.25 m/s in
speed (MATLAB's ``histcounts2``).  Both bin sizes are parameters here.  All
locations share one set of bin edges, so histograms can be blended: the
reconstruction baseline interpolates the four nearest histograms of a sparse
map linearly (bilinear weights on the sparse grid).

Sampling draws a bin with probability proportional to its count, then a point
uniformly inside it — the density the histogram stands for.

Its log-density (:func:`histogram_logpdf`, :meth:`HistogramMap.logpdf`), the
second judge of the evaluation, is that piecewise-uniform density mixed with a
small share of a broad one, so that an empty bin is not :math:`-\infty`:

.. math:: q(\theta, \rho) = (1 - \varepsilon)\,\frac{c_b}{C\,|b|}
          + \varepsilon\,\frac{1}{2\pi}\,\frac{\sqrt{2/\pi}}{s}\,
          e^{-\rho^2 / (2 s^2)}, \qquad \rho \ge 0,

with :math:`c_b` the count of the bin :math:`b` holding :math:`(\theta, \rho)`
(0 beyond the last speed edge), :math:`C` the histogram's total, :math:`|b|`
the bin's area (rad·m/s), :math:`\varepsilon` = :data:`FLOOR_WEIGHT` (1 %) and
the broad density uniform in θ times a half-normal in ρ of scale
:math:`s = 2\sqrt{\overline{\rho^2}}`, twice the root-mean-square speed of the
moving observations the histograms were built from (:func:`broad_speed_scale`).
The floor costs at most :math:`-\log(1 - \varepsilon) \approx 0.01` nats where
the histogram has counts.  Sampling draws from the histogram alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from cliffmap.circular import TWO_PI, wrap_angle
from cliffmap.grid import Grid, associate

__all__ = [
    "FLOOR_WEIGHT",
    "HistogramGrid",
    "HistogramMap",
    "bilinear_weights",
    "broad_speed_scale",
    "histogram",
    "histogram_cells",
    "histogram_logpdf",
    "sample_histogram",
]

#: Share ε of the broad density in a histogram's log-density (module docstring).
FLOOR_WEIGHT = 0.01

#: The broad density's half-normal scale, in root-mean-square speeds of the data.
FLOOR_SCALE = 2.0


@dataclass(frozen=True)
class HistogramGrid:
    """Shared bin edges of every location's histogram.

    Attributes
    ----------
    theta_edges : ndarray
        Edges over ``[0, 2π]``: a whole number of bins, as close as possible
        to the requested width, so that the first and last bins meet at the cut.
    speed_edges : ndarray
        Edges from 0 to at least the largest speed.
    """

    theta_edges: NDArray[np.float64]
    speed_edges: NDArray[np.float64]

    @classmethod
    def make(
        cls, max_speed: float, theta_bin: float = 0.12, speed_bin: float = 1.0
    ) -> HistogramGrid:
        """Edges for bins of about ``theta_bin`` rad and exactly ``speed_bin`` m/s.

        Parameters
        ----------
        max_speed : float
            Largest speed to cover, m/s.
        theta_bin : float
            Requested orientation bin width, rad (rounded to divide 2π).
        speed_bin : float
            Speed bin width, m/s.
        """
        if not (theta_bin > 0 and speed_bin > 0 and np.isfinite(max_speed) and max_speed >= 0):
            raise ValueError("bin sizes must be positive and max_speed finite and >= 0")
        n_theta = max(1, round(TWO_PI / theta_bin))
        n_speed = max(1, int(np.floor(max_speed / speed_bin)) + 1)
        return cls(
            np.linspace(0.0, TWO_PI, n_theta + 1),
            np.arange(n_speed + 1, dtype=np.float64) * speed_bin,
        )

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_theta, n_speed)`` bins."""
        return self.theta_edges.size - 1, self.speed_edges.size - 1

    @property
    def bin_area(self) -> NDArray[np.float64]:
        """Area of each bin, rad·m/s, shape :attr:`shape`."""
        return np.outer(np.diff(self.theta_edges), np.diff(self.speed_edges))


def histogram(grid: HistogramGrid, theta: ArrayLike, speed: ArrayLike) -> NDArray[np.float64]:
    """Counts of the observations in the grid's bins, shape ``grid.shape``.

    Speeds beyond the last edge fall in the last bin (the grid is made to
    cover the data, so this only guards against round-off).

    Parameters
    ----------
    grid : HistogramGrid
        The bins.
    theta, speed : array_like
        Observations (θ rad, ρ m/s).
    """
    n_theta, n_speed = grid.shape
    cells = histogram_cells(grid, theta, speed)
    return np.bincount(cells, minlength=n_theta * n_speed).reshape(grid.shape).astype(float)


def histogram_cells(grid: HistogramGrid, theta: ArrayLike, speed: ArrayLike) -> NDArray[np.int64]:
    """Flat bin index (``i_theta * n_speed + i_speed``) of each observation.

    Parameters
    ----------
    grid, theta, speed
        As in :func:`histogram`.
    """
    t = wrap_angle(theta)
    s = np.asarray(speed, dtype=float)
    n_theta, n_speed = grid.shape
    it = np.clip(np.searchsorted(grid.theta_edges, t, side="right") - 1, 0, n_theta - 1)
    is_ = np.clip(np.searchsorted(grid.speed_edges, s, side="right") - 1, 0, n_speed - 1)
    return it * n_speed + is_


def sample_histogram(
    grid: HistogramGrid,
    counts: NDArray[np.float64],
    n: int,
    random_state: int | np.random.Generator | None = None,
) -> NDArray[np.float64]:
    """``n`` draws (θ, ρ) from the piecewise-uniform density of a histogram.

    ``counts`` may be any non-negative weights (e.g. a blend of histograms).

    Parameters
    ----------
    grid : HistogramGrid
        The bins.
    counts : ndarray, shape ``grid.shape``
        Non-negative weight of each bin.
    n : int
        Number of draws.
    random_state : int, numpy.random.Generator or None
        Seed or generator.
    """
    rng = np.random.default_rng(random_state)
    flat = np.asarray(counts, dtype=float).ravel()
    if flat.size != np.prod(grid.shape) or not (flat >= 0).all() or flat.sum() <= 0:
        raise ValueError("counts must be non-negative, not all zero, with the grid's shape")
    cell = rng.choice(flat.size, size=n, p=flat / flat.sum())
    it, is_ = np.divmod(cell, grid.shape[1])
    theta = grid.theta_edges[it] + rng.random(n) * np.diff(grid.theta_edges)[it]
    speed = grid.speed_edges[is_] + rng.random(n) * np.diff(grid.speed_edges)[is_]
    return np.column_stack([wrap_angle(theta), speed])


def broad_speed_scale(speed: ArrayLike) -> float:
    r"""Scale :math:`s = 2\sqrt{\overline{\rho^2}}` of the broad density's half-normal in ρ.

    Twice (:data:`FLOOR_SCALE`) the root-mean-square of the given speeds (the
    moving observations a histogram is built from); 1 m/s if there are none
    or all are 0.

    Parameters
    ----------
    speed : array_like
        Speeds, m/s.
    """
    s = np.asarray(speed, dtype=float)
    rms = float(np.sqrt(np.mean(s**2))) if s.size else 0.0
    return FLOOR_SCALE * rms if rms > 0 else 1.0


def _logpdf(
    grid: HistogramGrid,
    counts: NDArray[np.float64],
    locations: NDArray[np.int64],
    X: NDArray[np.float64],
    speed_scale: float,
    floor_weight: float,
) -> NDArray[np.float64]:
    """Log-density (module docstring) of each row of ``X`` under histogram ``locations[i]``.

    ``counts`` has shape ``(L, *grid.shape)``; NaN where a histogram is all
    zero, ``-inf`` where ρ < 0.
    """
    if not 0 <= floor_weight < 1:
        raise ValueError(f"floor_weight must be in [0, 1), not {floor_weight}")
    flat = counts.reshape(counts.shape[0], -1)
    totals = flat.sum(axis=1)[locations]
    cells = histogram_cells(grid, X[:, 0], X[:, 1])
    rho = X[:, 1]
    inside = (rho >= 0) & (rho < grid.speed_edges[-1])
    mass = np.where(inside, flat[locations, cells], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_hist = np.log(mass / (totals * grid.bin_area.ravel()[cells]))
        log_broad = (
            0.5 * np.log(2 / np.pi) - np.log(speed_scale) - 0.5 * (rho / speed_scale) ** 2
        ) - np.log(TWO_PI)
        out = np.logaddexp(np.log1p(-floor_weight) + log_hist, np.log(floor_weight) + log_broad)
    out[rho < 0] = -np.inf
    out[totals <= 0] = np.nan
    return out


def histogram_logpdf(
    grid: HistogramGrid,
    counts: NDArray[np.float64],
    X: ArrayLike,
    speed_scale: float,
    floor_weight: float = FLOOR_WEIGHT,
) -> NDArray[np.float64]:
    r"""Log-density of one histogram with the broad floor (module docstring), at ``X``.

    .. math:: \log\Big((1 - \varepsilon)\,\frac{c_b}{C\,|b|} + \varepsilon\,
              \frac{1}{2\pi}\,\frac{\sqrt{2/\pi}}{s}\,e^{-\rho^2/(2s^2)}\Big)

    Parameters
    ----------
    grid : HistogramGrid
    counts : ndarray, shape ``grid.shape``
        Non-negative weights, not all zero (counts or a blend of histograms).
    X : array_like, shape (n, 2)
        Observations (θ, ρ); θ any real angle.
    speed_scale : float
        The broad density's scale s, m/s (:func:`broad_speed_scale`).
    floor_weight : float
        Its share ε in [0, 1); 0 gives the bare histogram (``-inf`` in empty bins).

    Returns
    -------
    numpy.ndarray, shape (n,)
        Nats; ``-inf`` where ρ < 0.
    """
    flat = np.asarray(counts, dtype=float)
    if flat.shape != grid.shape or not (flat >= 0).all() or flat.sum() <= 0:
        raise ValueError("counts must be non-negative, not all zero, with the grid's shape")
    X = np.asarray(X, dtype=float).reshape(-1, 2)
    at = np.zeros(len(X), dtype=np.int64)
    return _logpdf(grid, flat[None], at, X, speed_scale, floor_weight)


def bilinear_weights(
    x: float, y: float, x0: float, y0: float, spacing: float
) -> tuple[list[tuple[int, int]], NDArray[np.float64]]:
    """The four sparse-grid nodes around ``(x, y)`` and their bilinear weights.

    Nodes are ``(i, j)`` indices of the sparse grid ``x0 + i·spacing``,
    ``y0 + j·spacing``; the weights sum to 1 (a point on a node gets weight 1
    there).

    Parameters
    ----------
    x, y : float
        The point, m.
    x0, y0 : float
        Origin of the sparse grid, m.
    spacing : float
        Spacing of the sparse grid, m.
    """
    u, v = (x - x0) / spacing, (y - y0) / spacing
    i, j = int(np.floor(u)), int(np.floor(v))
    a, b = u - i, v - j
    nodes = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)]
    weights = np.array([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b])
    return nodes, weights


@dataclass(frozen=True)
class HistogramMap:
    """The histogram baseline map: one histogram per location of a CLiFF-map's grid.

    Attributes
    ----------
    grid : HistogramGrid
        Shared bins.
    counts : ndarray, shape (L, n_theta, n_speed)
        Moving observations within the radius of each location, binned.
    x, y : ndarray, shape (L,)
        The locations.
    speed_scale : float
        Scale s of the broad density of :meth:`logpdf`, m/s
        (:func:`broad_speed_scale` of every moving observation binned).
    """

    grid: HistogramGrid
    counts: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    speed_scale: float

    @classmethod
    def from_observations(
        cls,
        locations: Grid,
        observations: pd.DataFrame,
        radius: float,
        theta_bin: float = 0.12,
        speed_bin: float = 1.0,
    ) -> HistogramMap:
        """Bin the moving observations within ``radius`` of each location (paper Sec. IV-A).

        Parameters
        ----------
        locations : Grid
            The locations (e.g. a CLiFF-map's :attr:`~cliffmap.map.CliffMap.grid`).
        observations : pandas.DataFrame
            Observations table; only moving rows are binned.
        radius : float
            Association radius, m.
        theta_bin, speed_bin : float
            Bin widths, rad and m/s (:meth:`HistogramGrid.make`).
        """
        moving = observations[observations["speed"] > 0]
        loc, idx = associate(locations, moving["x"].to_numpy(), moving["y"].to_numpy(), radius)
        grid = HistogramGrid.make(float(moving["speed"].max()), theta_bin, speed_bin)
        theta = moving["theta"].to_numpy()[idx]
        speed = moving["speed"].to_numpy()[idx]
        n_theta, n_speed = grid.shape
        cell = histogram_cells(grid, theta, speed)
        flat = np.bincount(
            loc * (n_theta * n_speed) + cell, minlength=len(locations) * n_theta * n_speed
        )
        counts = flat.reshape(len(locations), n_theta, n_speed).astype(float)
        scale = broad_speed_scale(moving["speed"].to_numpy())
        return cls(grid, counts, locations.x, locations.y, scale)

    def interpolate(self, keep: NDArray[np.bool_], spacing: float) -> HistogramMap:
        """Rebuild every location from the kept ones by bilinear weights on their sub-grid.

        The kept locations form a regular sub-grid of ``spacing`` m from the
        first location (as :func:`cliffmap.use.impute.sparse_map` keeps them);
        each location blends the normalised histograms of the (up to) four
        kept nodes around it — the paper's "4 nearest histograms" baseline.
        Nodes outside the sub-grid or without observations are left out and
        the remaining weights renormalised; kept locations keep their own.

        Parameters
        ----------
        keep : ndarray of bool, shape (L,)
            The kept (measured) locations.
        spacing : float
            Spacing of their sub-grid, m.
        """
        x0, y0 = self.x.min(), self.y.min()
        node = {
            (round((x - x0) / spacing), round((y - y0) / spacing)): i
            for i, x, y in zip(np.flatnonzero(keep), self.x[keep], self.y[keep], strict=True)
        }
        totals = self.counts.sum(axis=(1, 2))
        shares = np.divide(
            self.counts, totals[:, None, None], out=np.zeros_like(self.counts),
            where=totals[:, None, None] > 0,
        )  # fmt: skip
        out = np.zeros_like(self.counts)
        for i in range(self.x.size):
            if keep[i]:
                out[i] = shares[i]
                continue
            nodes, weights = bilinear_weights(self.x[i], self.y[i], x0, y0, spacing)
            used = [(node[n], w) for n, w in zip(nodes, weights, strict=True)
                    if n in node and totals[node[n]] > 0 and w > 0]  # fmt: skip
            total = sum(w for _, w in used)
            for j, w in used:
                out[i] += (w / total) * shares[j]
        return HistogramMap(self.grid, out, self.x, self.y, self.speed_scale)

    def sample(
        self, location: int, n: int, random_state: int | np.random.Generator | None = None
    ) -> NDArray[np.float64]:
        """``n`` draws (θ, ρ) from one location's histogram (:func:`sample_histogram`).

        Parameters
        ----------
        location : int
            Index of the location.
        n : int
            Number of draws.
        random_state : int, numpy.random.Generator or None
            Seed or generator.
        """
        return sample_histogram(self.grid, self.counts[location], n, random_state)

    def logpdf(
        self, locations: ArrayLike, X: ArrayLike, floor_weight: float = FLOOR_WEIGHT
    ) -> NDArray[np.float64]:
        """Log-density of each observation ``X[i]`` under the histogram of ``locations[i]``.

        The histogram mixed with ε = ``floor_weight`` of the broad density
        (:func:`histogram_logpdf`, scale :attr:`speed_scale`).

        Parameters
        ----------
        locations : array_like of int, shape (n,)
            The location of each observation.
        X : array_like, shape (n, 2)
            Observations (θ, ρ).
        floor_weight : float
            Weight ε of the broad density mixed in, so that empty bins are not
            ``-inf``.

        Returns
        -------
        numpy.ndarray, shape (n,)
            Nats; NaN where the location's histogram is empty (no
            distribution), ``-inf`` where ρ < 0.
        """
        at = np.asarray(locations, dtype=np.int64).ravel()
        X = np.asarray(X, dtype=float).reshape(-1, 2)
        if at.size != len(X):
            raise ValueError("locations and X must have one entry per observation")
        return _logpdf(self.grid, self.counts, at, X, self.speed_scale, floor_weight)
