r"""Mean Shift on the cylinder: the number and place of the modes that start EM.

Paper Sec. III-A-2: the window is a Gaussian with covariance
:math:`\mathrm{diag}(h_\theta^2, h_\rho^2)` whose widths follow Silverman's rule
:math:`h = (4\hat\sigma^5 / 3N)^{1/5}` with :math:`\hat\sigma` the *standard
deviation* (the circular one, :math:`\sqrt{-2\ln\bar R}`, for θ).  The public
MATLAB code puts the variance into the rule and then uses the result as a
covariance; we do not.

Each window centre moves to the kernel-weighted mean of the data under it:
the weighted *circular* mean for θ, the weighted arithmetic mean for ρ.  The
kernel is wrapped in θ (a sum over windings, as the SWND of eq. 2).  The
climb to the mode is accelerated by extrapolating pairs of steps where the
density rises (:func:`~cliffmap.fit.mean_shift_kernel.climb`): half the steps.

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

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import TWO_PI, wrap_angle
from cliffmap.fit.mean_shift_kernel import climb, kernel_sums, merge_windows
from cliffmap.fit.segments import Segments

__all__ = [
    "circular_mean_by",
    "mean_shift_many",
    "silverman_bandwidth_many",
    "spread_many",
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


def _grids(
    rho_min: NDArray[np.float64],
    rho_max: NDArray[np.float64],
    bandwidth: NDArray[np.float64],
    cell: float = GRID_CELL,
) -> NDArray[np.float64]:
    """The kernel-sum grid of each location from its speed range, shape (L, 5).

    Cells are ``cell`` bandwidths, but at most :data:`MAX_CELLS` along an axis;
    a row is ``(n_theta, cell_theta, rho0, n_rho, cell_rho)``: θ cells over
    [0, 2π), ρ cells over the data ± 5 h.
    """
    n_theta = np.minimum(MAX_CELLS, np.maximum(4, np.ceil(TWO_PI / (cell * bandwidth[:, 0]))))
    lo, hi = rho_min - 5 * bandwidth[:, 1], rho_max + 5 * bandwidth[:, 1]
    cell_rho = np.maximum(cell * bandwidth[:, 1], (hi - lo) / MAX_CELLS)
    n_rho = np.ceil((hi - lo) / cell_rho) + 1
    return np.column_stack([n_theta, TWO_PI / n_theta, lo, n_rho, cell_rho])


def summarise(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    weights: NDArray[np.float64],
    cell: NDArray[np.float64],
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64], NDArray[Any]]:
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
    total: NDArray[np.floating] | NDArray[np.integer],
) -> NDArray[np.float64]:
    """Weighted circular mean of ``theta`` within each ``group`` (0..G-1)."""
    c = np.bincount(group, weights=weights * np.cos(theta)) / total
    s = np.bincount(group, weights=weights * np.sin(theta)) / total
    return wrap_angle(np.arctan2(s, c))


def spread_many(data: Segments) -> NDArray[np.float64]:
    r"""Standard deviation of each segment, shape (L, 2): circular for θ, capped at π.

    :math:`\hat\sigma_\theta = \sqrt{-2\ln\bar R}` (Mardia & Jupp, *Directional
    Statistics*, 2000, eq. 2.3.11) and the weighted standard deviation of ρ.
    """
    w = data.weight
    n = data.sum(w)
    c = data.sum(w * np.cos(data.theta)) / n
    s = data.sum(w * np.sin(data.theta)) / n
    with np.errstate(divide="ignore"):
        sigma_theta = np.minimum(np.sqrt(-2.0 * np.log(np.minimum(np.hypot(c, s), 1.0))), np.pi)
    mean_rho = data.sum(w * data.rho) / n
    sigma_rho = np.sqrt(data.sum(w * (data.rho - mean_rho[data.location]) ** 2) / n)
    return np.column_stack([sigma_theta, sigma_rho])


def silverman_bandwidth_many(data: Segments) -> NDArray[np.float64]:
    """:func:`silverman_bandwidth` of every segment at once, shape (L, 2)."""
    n = data.sum(data.weight)
    h = spread_many(data) * ((4.0 / (3.0 * n)) ** 0.2)[:, None]
    return np.maximum(h, MIN_BANDWIDTH)


def mean_shift_many(
    data: Segments,
    bandwidth: NDArray[np.float64] | None = None,
    *,
    scale: float = 1.0,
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
    scale : float
        Factor on Silverman's window (when ``bandwidth`` is None), at least
        :data:`MIN_BANDWIDTH` after scaling.  The grid of kernel sums and the
        cells that start windows keep their size in Silverman windows (a
        narrower window is filtered on ``1 / scale`` times coarser cells), so
        a narrower window finds more modes at the same cost.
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
        h = np.maximum(scale * silverman_bandwidth_many(data), MIN_BANDWIDTH)
    else:
        h, scale = np.tile(np.asarray(bandwidth, dtype=float), (n_loc, 1)), 1.0
    rho_min = np.minimum.reduceat(data.rho, data.starts[:-1])
    grid_of = _grids(rho_min, np.maximum.reduceat(data.rho, data.starts[:-1]), h, GRID_CELL / scale)
    sizes = (grid_of[:, 0] * grid_of[:, 3]).astype(np.int64)
    offset = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    flat = kernel_sums(
        data.theta, data.rho, data.weight, data.starts, h, grid_of, offset, int(sizes.sum())
    )

    # windows: one per occupied window cell of each location (as summarise)
    location = data.location
    window_cell = WINDOW_CELL / scale
    cell = window_cell * h[location]
    n_cell = np.ceil(TWO_PI / (window_cell * h[:, 0])).astype(np.int64)[location]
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
