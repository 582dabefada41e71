r"""Mean Shift on the cylinder: the number and place of the modes that start EM.

Paper Sec. III-A-2: the window is a Gaussian with covariance
:math:`\mathrm{diag}(h_\theta^2, h_\rho^2)` whose widths follow Silverman's rule
:math:`h = (4\hat\sigma^5 / 3N)^{1/5}` with :math:`\hat\sigma` the *standard
deviation* (the circular one, :math:`\sqrt{-2\ln\bar R}`, for θ).  The public
MATLAB code puts the variance into the rule and then uses the result as a
covariance; we do not.

Each window centre moves to the kernel-weighted mean of the data under it:
the weighted *circular* mean for θ, the weighted arithmetic mean for ρ.  The
kernel is wrapped in θ (a sum over windings, as the SWND of eq. 2).

Why it is fast: the kernel sums are those of *binned* mean shift.  The
(weighted) observations are spread by linear binning onto a regular grid on
the cylinder with cells of half a bandwidth; the four sums a window needs
(:math:`\sum K w`, :math:`\sum K w\cos\theta`, :math:`\sum K w\sin\theta`,
:math:`\sum K w\rho`) are computed for every grid node at once by Gaussian
filtering (periodic along θ, which *is* the winding sum), and each window
reads them by bilinear interpolation.  One iteration then costs O(#windows),
the filtering O(grid size); nothing is O(n²) (Wand 1994, "Fast computation of
multivariate kernel estimators"; Carreira-Perpiñán 2015, "A review of
mean-shift algorithms for clustering", §2.3).  Windows start from every
occupied cell, so every observation climbs (with its cell) to a mode.  The
exact per-point version, O(n²) per iteration, is kept in the test suite as
the oracle.

Hand-written: scikit-learn's ``MeanShift`` is Euclidean and isotropic; it can
neither wrap θ nor use a per-axis bandwidth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import TWO_PI, angle_difference, circular_std, wrap_angle
from cliffmap.fit.mean_shift_kernel import climb, kernel_sums, merge_windows
from cliffmap.fit.segments import Segments

__all__ = [
    "MeanShiftResult",
    "circular_mean_by",
    "mean_shift",
    "mean_shift_many",
    "silverman_bandwidth",
    "silverman_bandwidth_many",
    "summarise",
]

#: Smallest bandwidth (rad, m/s): keeps identical observations from giving h = 0.
MIN_BANDWIDTH = (1e-3, 1e-3)

#: Largest number of grid cells along one axis of the binned kernel sums.
MAX_CELLS = 2048

#: Grid cell of the binned kernel sums, in bandwidths.  Half a bandwidth keeps
#: the modes within a few hundredths of a bandwidth of the exact per-point
#: mean shift (tests/test_fit.py) at an eighth of the filtering cost of a quarter.
GRID_CELL = 0.5

#: Cell whose occupied members start one window, in bandwidths.
WINDOW_CELL = 0.5


def silverman_bandwidth(
    theta: NDArray[np.float64], rho: NDArray[np.float64], weights: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    r"""Silverman's rule of thumb for each axis, :math:`h = (4\hat\sigma^5/3N)^{1/5}`.

    Silverman, *Density Estimation for Statistics and Data Analysis*, 1986,
    eq. 3.28, as used in paper Sec. III-A-2.  For θ, :math:`\hat\sigma` is the
    circular standard deviation :math:`\sqrt{-2\ln \bar R}`; it is capped at π
    (a uniform sample would give infinity).  ``N`` is the number of
    observations (the sum of ``weights`` when given).

    Returns
    -------
    numpy.ndarray, shape (2,)
        :math:`(h_\theta, h_\rho)`, at least :data:`MIN_BANDWIDTH`.
    """
    w = np.ones_like(theta) if weights is None else np.asarray(weights, dtype=float)
    n = float(np.sum(w))
    sigma_theta = min(float(circular_std(theta, w)), np.pi)
    mean_rho = np.sum(w * rho) / n
    sigma_rho = float(np.sqrt(np.sum(w * (rho - mean_rho) ** 2) / n))
    sigma = np.array([sigma_theta, sigma_rho])
    h = sigma * (4.0 / (3.0 * n)) ** 0.2  # = (4σ⁵/3N)^(1/5), without overflowing σ⁵
    return np.maximum(h, MIN_BANDWIDTH)


@dataclass(frozen=True)
class MeanShiftResult:
    """Outcome of :func:`mean_shift`.

    Attributes
    ----------
    modes : ndarray, shape (M, 2)
        Mode positions (θ in ``[0, 2π)``, ρ), densest first.
    labels : ndarray, shape (n,)
        Index of the mode each observation climbed to.
    density : ndarray, shape (M,)
        Kernel density (unnormalised kernel sum) at each mode.
    bandwidth : ndarray, shape (2,)
        The window widths used.
    n_iter : int
        Iterations until every window stopped moving.
    """

    modes: NDArray[np.float64]
    labels: NDArray[np.int64]
    density: NDArray[np.float64]
    bandwidth: NDArray[np.float64]
    n_iter: int


def _grid(
    theta: NDArray[np.float64], rho: NDArray[np.float64], bandwidth: NDArray[np.float64]
) -> tuple[int, float, float, int, float]:
    """Grid over the cylinder: θ cells over [0, 2π), ρ cells over the data ± 5 h.

    Cells are :data:`GRID_CELL` bandwidths, but at most :data:`MAX_CELLS` along an axis.
    Returns ``(n_theta, cell_theta, rho0, n_rho, cell_rho)``.
    """
    n_theta, cell_theta, rho0, n_rho, cell_rho = _grids(
        np.array([rho.min()]), np.array([rho.max()]), np.asarray(bandwidth, dtype=float)[None]
    )[0]
    return int(n_theta), float(cell_theta), float(rho0), int(n_rho), float(cell_rho)


def _grids(
    rho_min: NDArray[np.float64], rho_max: NDArray[np.float64], bandwidth: NDArray[np.float64]
) -> NDArray[np.float64]:
    """:func:`_grid` of many locations from their speed ranges, shape (L, 5)."""
    n_theta = np.minimum(MAX_CELLS, np.maximum(4, np.ceil(TWO_PI / (GRID_CELL * bandwidth[:, 0]))))
    lo, hi = rho_min - 5 * bandwidth[:, 1], rho_max + 5 * bandwidth[:, 1]
    cell_rho = np.maximum(GRID_CELL * bandwidth[:, 1], (hi - lo) / MAX_CELLS)
    n_rho = np.ceil((hi - lo) / cell_rho) + 1
    return np.column_stack([n_theta, TWO_PI / n_theta, lo, n_rho, cell_rho])


def _corners(
    theta: NDArray[np.float64], rho: NDArray[np.float64], grid: tuple[int, float, float, int, float]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Lower grid corner (periodic in θ) and fractional offsets of each point."""
    n_theta, cell_theta, rho0, n_rho, cell_rho = grid
    ft = theta / cell_theta
    fr = np.clip((rho - rho0) / cell_rho, 0.0, n_rho - 1.000001)
    it, ir = np.floor(ft).astype(np.int64), np.floor(fr).astype(np.int64)
    return it % n_theta, ir, ft - it, fr - ir


def _interpolate(
    fields: NDArray[np.float64],
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    grid: tuple,
    offset: NDArray[np.int64] | int = 0,
) -> NDArray[np.float64]:
    """Bilinear interpolation of flattened ``fields`` (F, cells) at the points.

    A grid's node ``(i_θ, i_ρ)`` is column ``offset + i_θ n_ρ + i_ρ``; the
    grid entries and ``offset`` may be arrays, one per point (many grids
    side by side, :func:`mean_shift_many`).
    """
    it, ir, at, ar = _corners(theta, rho, grid)
    n_rho = grid[3]
    base = offset + it * n_rho + ir
    right = offset + ((it + 1) % grid[0]) * n_rho + ir
    return (
        fields[:, base] * ((1 - at) * (1 - ar))
        + fields[:, right] * (at * (1 - ar))
        + fields[:, base + 1] * ((1 - at) * ar)
        + fields[:, right + 1] * (at * ar)
    )


def _kernel_sums(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    weights: NDArray[np.float64],
    bandwidth: NDArray[np.float64],
    grid: tuple[int, float, float, int, float],
) -> NDArray[np.float64]:
    r"""Gaussian-filtered ``w``, ``w cos θ``, ``w sin θ``, ``w ρ`` on the grid.

    Linear binning puts each observation's weight on its four grid corners;
    the filter is periodic along θ (the wrapped kernel) and zero outside the
    ρ range (which holds no data).
    """
    from scipy.ndimage import gaussian_filter  # here: a build (mean_shift_many) never needs it

    n_theta, cell_theta, rho0, n_rho, cell_rho = grid
    it, ir, at, ar = _corners(theta, rho, grid)
    it1 = (it + 1) % n_theta
    flat = np.concatenate(
        [it * n_rho + ir, it1 * n_rho + ir, it * n_rho + ir + 1, it1 * n_rho + ir + 1]
    )
    share = np.concatenate([(1 - at) * (1 - ar), at * (1 - ar), (1 - at) * ar, at * ar])
    mass = np.bincount(flat, np.tile(weights, 4) * share, minlength=n_theta * n_rho)
    mass = mass.reshape(n_theta, n_rho)
    node_theta = np.arange(n_theta) * cell_theta
    node_rho = rho0 + np.arange(n_rho) * cell_rho
    raw = np.stack(
        [
            mass,
            mass * np.cos(node_theta)[:, None],
            mass * np.sin(node_theta)[:, None],
            mass * node_rho[None, :],
        ]
    )
    sigma = (0.0, bandwidth[0] / cell_theta, bandwidth[1] / cell_rho)
    return gaussian_filter(raw, sigma, mode=("constant", "wrap", "constant"), truncate=5.0)


def mean_shift(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    bandwidth: NDArray[np.float64] | None = None,
    *,
    weights: NDArray[np.float64] | None = None,
    max_iter: int = 500,
    tol: float = 1e-2,
    merge_radius: float = 1.0,
) -> MeanShiftResult:
    """Find the modes of a sample on the cylinder by (binned) mean shift.

    Parameters
    ----------
    theta, rho : ndarray, shape (n,)
        Observations; θ in radians (any range), ρ in m/s.
    bandwidth : ndarray, shape (2,), optional
        :math:`(h_\\theta, h_\\rho)`; default :func:`silverman_bandwidth`.
    weights : ndarray, shape (n,), optional
        Observation weights (counts).
    max_iter : int
        Largest number of mean-shift steps.
    tol : float
        A window has converged when it moves less than ``tol`` bandwidths.
    merge_radius : float
        Converged windows closer than this many bandwidths (scaled distance,
        θ wrapped) are one mode; the densest window names it.

    Returns
    -------
    MeanShiftResult
    """
    theta = wrap_angle(theta)
    rho = np.asarray(rho, dtype=float)
    w = np.ones_like(theta) if weights is None else np.asarray(weights, dtype=float)
    h = silverman_bandwidth(theta, rho, w) if bandwidth is None else np.asarray(bandwidth, float)
    grid = _grid(theta, rho, h)
    fields = _kernel_sums(theta, rho, w, h, grid).reshape(4, -1)

    # one window per occupied window cell, started at its members' mean
    cell, s_theta, s_rho, _ = summarise(theta, rho, w, WINDOW_CELL * h)

    active = np.arange(s_theta.size)
    n_iter = 0
    while active.size and n_iter < max_iter:
        n_iter += 1
        d, c, s, r = _interpolate(fields, s_theta[active], s_rho[active], grid)
        t_new, r_new = wrap_angle(np.arctan2(s, c)), r / d
        step = np.hypot(
            angle_difference(t_new, s_theta[active]) / h[0], (r_new - s_rho[active]) / h[1]
        )
        s_theta[active], s_rho[active] = t_new, r_new
        active = active[step >= tol]
    density = _interpolate(fields[:1], s_theta, s_rho, grid)[0]
    modes, window_mode = _merge(s_theta, s_rho, density, h, merge_radius)
    mode_density = _interpolate(fields[:1], modes[:, 0], modes[:, 1], grid)[0]
    return MeanShiftResult(
        modes=modes,
        labels=window_mode[cell],
        density=mode_density,
        bandwidth=h,
        n_iter=n_iter,
    )


def summarise(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    weights: NDArray[np.float64],
    cell: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Group observations by cells of size ``cell = (c_θ, c_ρ)`` on the cylinder.

    Returns the cell of each observation, and for each occupied cell the
    weighted mean position (circular in θ) and the total weight.
    """
    n_theta = int(np.ceil(TWO_PI / cell[0]))
    i_theta = np.minimum((theta * (n_theta / TWO_PI)).astype(np.int64), n_theta - 1)
    i_rho = np.floor((rho - rho.min()) / cell[1]).astype(np.int64)
    _, member = np.unique(i_theta + n_theta * i_rho, return_inverse=True)
    total = np.bincount(member, weights=weights)
    mean_theta = circular_mean_by(theta, weights, member, total)
    mean_rho = np.bincount(member, weights=weights * rho) / total
    return member, mean_theta, mean_rho, total


def circular_mean_by(
    theta: NDArray[np.float64],
    weights: NDArray[np.float64],
    group: NDArray[np.int64],
    total: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Weighted circular mean of ``theta`` within each ``group`` (0..G-1)."""
    c = np.bincount(group, weights=weights * np.cos(theta)) / total
    s = np.bincount(group, weights=weights * np.sin(theta)) / total
    return wrap_angle(np.arctan2(s, c))


def _merge(
    s_theta: NDArray[np.float64],
    s_rho: NDArray[np.float64],
    density: NDArray[np.float64],
    bandwidth: NDArray[np.float64],
    radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Merge converged windows closer than ``radius`` bandwidths, densest first.

    Windows that converged to the same point (within a tenth of a bandwidth)
    are collapsed first, so the greedy pass runs over a handful of candidates.
    """
    n_theta = max(1, int(np.ceil(TWO_PI / (0.1 * bandwidth[0]))))
    key = np.round(s_theta / (TWO_PI / n_theta)).astype(np.int64) % n_theta + n_theta * np.round(
        s_rho / (0.1 * bandwidth[1])
    ).astype(np.int64)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    best = np.full(first.size, -np.inf)
    np.maximum.at(best, inverse, density)
    order = np.argsort(-best, kind="stable")
    candidate_mode = np.full(first.size, -1, dtype=np.int64)
    centres: list[int] = []
    for i in order:
        t, r = s_theta[first[i]], s_rho[first[i]]
        if centres:
            c = first[np.asarray(centres)]
            d = np.hypot(
                angle_difference(s_theta[c], t) / bandwidth[0], (s_rho[c] - r) / bandwidth[1]
            )
            nearest = int(np.argmin(d))
            if d[nearest] < radius:
                candidate_mode[i] = nearest
                continue
        candidate_mode[i] = len(centres)
        centres.append(int(i))
    c = first[np.asarray(centres)]
    return np.column_stack([s_theta[c], s_rho[c]]), candidate_mode[inverse]


def silverman_bandwidth_many(data: Segments) -> NDArray[np.float64]:
    """:func:`silverman_bandwidth` of every segment at once, shape (L, 2)."""
    w = data.weight
    n = data.sum(w)
    c = data.sum(w * np.cos(data.theta)) / n
    s = data.sum(w * np.sin(data.theta)) / n
    with np.errstate(divide="ignore"):
        sigma_theta = np.minimum(np.sqrt(-2.0 * np.log(np.minimum(np.hypot(c, s), 1.0))), np.pi)
    mean_rho = data.sum(w * data.rho) / n
    location = data.location
    sigma_rho = np.sqrt(data.sum(w * (data.rho - mean_rho[location]) ** 2) / n)
    h = np.column_stack([sigma_theta, sigma_rho]) * ((4.0 / (3.0 * n)) ** 0.2)[:, None]
    return np.maximum(h, MIN_BANDWIDTH)


def mean_shift_many(
    data: Segments,
    bandwidth: NDArray[np.float64] | None = None,
    *,
    max_iter: int = 500,
    tol: float = 1e-2,
    merge_radius: float = 1.0,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`mean_shift` of every segment (location) of ``data`` at once.

    Each location keeps its own bandwidth, grid of kernel sums and windows;
    the grids lie side by side in one flat array.  The binning and filtering,
    the climb and the merging of the windows are compiled loops
    (:mod:`cliffmap.fit.mean_shift_kernel`, in parallel over locations), so no
    Python code runs per location.  Gives what :func:`mean_shift` gives
    location by location.

    Parameters
    ----------
    data : Segments
        Observations of ``L`` locations, θ in ``[0, 2π)``.
    bandwidth : ndarray, shape (2,), optional
        One window for every location; default Silverman's per location.
    max_iter, tol, merge_radius :
        As :func:`mean_shift`.

    Returns
    -------
    bandwidth : ndarray, shape (L, 2)
    labels : ndarray, shape (N,)
        Index, within its location, of the mode each observation climbed to.
    """
    n_loc = data.counts.size
    if bandwidth is None:
        h = silverman_bandwidth_many(data)
    else:
        h = np.tile(np.asarray(bandwidth, dtype=float), (n_loc, 1))
    rho_min = np.minimum.reduceat(data.rho, data.starts[:-1])
    grid_of = _grids(rho_min, np.maximum.reduceat(data.rho, data.starts[:-1]), h)
    sizes = (grid_of[:, 0] * grid_of[:, 3]).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    flat = kernel_sums(
        data.theta, data.rho, data.weight, data.starts, h, grid_of, offset, int(sizes.sum())
    )

    # windows: one per occupied window cell of each location (as summarise)
    location = data.location
    cell = WINDOW_CELL * h[location]
    n_cell = np.ceil(TWO_PI / (WINDOW_CELL * h[:, 0])).astype(np.int64)[location]
    i_theta = np.minimum((data.theta * (n_cell / TWO_PI)).astype(np.int64), n_cell - 1)
    key = i_theta + n_cell * np.floor((data.rho - rho_min[location]) / cell[:, 1]).astype(np.int64)
    key_offset = np.concatenate([[0], np.cumsum(np.maximum.reduceat(key, data.starts[:-1]) + 1)])
    _, member = np.unique(key + key_offset[location], return_inverse=True)
    total = np.bincount(member, weights=data.weight)
    s_theta = circular_mean_by(data.theta, data.weight, member, total)
    s_rho = np.bincount(member, weights=data.weight * data.rho) / total
    window_loc = np.zeros(total.size, dtype=np.int64)
    window_loc[member] = location

    density = climb(flat, offset, grid_of, window_loc, h, s_theta, s_rho, tol, max_iter)
    first = np.searchsorted(window_loc, np.arange(n_loc + 1))
    window_mode = merge_windows(s_theta, s_rho, density, first, h, merge_radius)
    return h, window_mode[member]
