r"""The histogram baseline of the paper's evaluation (Sec. IV-A, Table I).

Each location stores a 2-D histogram of its (θ, ρ) observations; the paper
uses bins of 0.12 rad in orientation and, depending on the day, 1–2.25 m/s in
speed (MATLAB's ``histcounts2``).  Both bin sizes are parameters here.  All
locations share one set of bin edges, so histograms can be blended: the
reconstruction baseline interpolates the four nearest histograms of a sparse
map linearly (bilinear weights on the sparse grid).

Sampling draws a bin with probability proportional to its count, then a point
uniformly inside it — the density the histogram stands for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from cliffmap.circular import TWO_PI, wrap_angle
from cliffmap.grid import Grid, associate

__all__ = [
    "HistogramGrid",
    "HistogramMap",
    "bilinear_weights",
    "histogram",
    "histogram_cells",
    "sample_histogram",
]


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
        """Edges for bins of about ``theta_bin`` rad and exactly ``speed_bin`` m/s."""
        if not (theta_bin > 0 and speed_bin > 0 and np.isfinite(max_speed) and max_speed >= 0):
            raise ValueError("bin sizes must be positive and max_speed finite and >= 0")
        n_theta = max(1, round(TWO_PI / theta_bin))
        n_speed = max(1, int(np.floor(max_speed / speed_bin)) + 1)
        return cls(np.linspace(0.0, TWO_PI, n_theta + 1), speed_bin * np.arange(n_speed + 1))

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
    """
    n_theta, n_speed = grid.shape
    cells = histogram_cells(grid, theta, speed)
    return np.bincount(cells, minlength=n_theta * n_speed).reshape(grid.shape).astype(float)


def histogram_cells(grid: HistogramGrid, theta: ArrayLike, speed: ArrayLike) -> NDArray[np.int64]:
    """Flat bin index (``i_theta * n_speed + i_speed``) of each observation."""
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


def bilinear_weights(
    x: float, y: float, x0: float, y0: float, spacing: float
) -> tuple[list[tuple[int, int]], NDArray[np.float64]]:
    """The four sparse-grid nodes around ``(x, y)`` and their bilinear weights.

    Nodes are ``(i, j)`` indices of the sparse grid ``x0 + i·spacing``,
    ``y0 + j·spacing``; the weights sum to 1 (a point on a node gets weight 1
    there).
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
    """

    grid: HistogramGrid
    counts: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]

    @classmethod
    def from_observations(
        cls,
        locations: Grid,
        observations: pd.DataFrame,
        radius: float,
        theta_bin: float = 0.12,
        speed_bin: float = 1.0,
    ) -> HistogramMap:
        """Bin the moving observations within ``radius`` of each location (paper Sec. IV-A)."""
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
        return cls(grid, counts, locations.x, locations.y)

    def interpolate(self, keep: NDArray[np.bool_], spacing: float) -> HistogramMap:
        """Rebuild every location from the kept ones by bilinear weights on their sub-grid.

        The kept locations form a regular sub-grid of ``spacing`` m from the
        first location (as :func:`cliffmap.use.impute.sparse_map` keeps them);
        each location blends the normalised histograms of the (up to) four
        kept nodes around it — the paper's "4 nearest histograms" baseline.
        Nodes outside the sub-grid or without observations are left out and
        the remaining weights renormalised; kept locations keep their own.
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
        return HistogramMap(self.grid, out, self.x, self.y)

    def sample(
        self, location: int, n: int, random_state: int | np.random.Generator | None = None
    ) -> NDArray[np.float64]:
        """``n`` draws (θ, ρ) from one location's histogram (:func:`sample_histogram`)."""
        return sample_histogram(self.grid, self.counts[location], n, random_state)
