r"""Compiled mean-shift climb of many windows on binned kernel sums.

Each window of :func:`~cliffmap.fit.mean_shift.mean_shift_many` moves to the
kernel-weighted circular mean of θ and arithmetic mean of ρ,
:math:`\theta \leftarrow \operatorname{atan2}(\sum K w\sin\theta, \sum K w\cos\theta)`,
:math:`\rho \leftarrow \sum K w\rho / \sum K w`, the four sums read by
bilinear interpolation from its location's filtered grid, until it moves
less than ``tol`` bandwidths (paper Sec. III-A-2).  The same arithmetic as
the NumPy loop of :func:`~cliffmap.fit.mean_shift.mean_shift`, one window
at a time, so that a window stops paying for the others; windows are
independent, so they climb in parallel (``prange``) with results that do not
depend on the number of threads.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

import cliffmap.fit.threads  # noqa: F401  (before Numba's first parallel call)

__all__ = ["climb"]

_TWO_PI = 2.0 * math.pi


@numba.njit(cache=True)
def _wrap(theta: float) -> float:
    wrapped = theta - _TWO_PI * math.floor(theta / _TWO_PI)
    return 0.0 if wrapped >= _TWO_PI else wrapped


@numba.njit(cache=True)
def _read(fields: NDArray, offset: int, grid: NDArray, theta: float, rho: float, out: NDArray):
    """Bilinear interpolation of the ``F`` fields at one point (as ``_interpolate``)."""
    n_theta, cell_theta, rho0, n_rho, cell_rho = (
        int(grid[0]),
        grid[1],
        grid[2],
        int(grid[3]),
        grid[4],
    )
    ft = theta / cell_theta
    fr = min(max((rho - rho0) / cell_rho, 0.0), n_rho - 1.000001)
    it, ir = math.floor(ft), math.floor(fr)
    at, ar = ft - it, fr - ir
    it %= n_theta
    base = offset + it * n_rho + ir
    right = offset + ((it + 1) % n_theta) * n_rho + ir
    for f in range(out.size):
        out[f] = (
            fields[f, base] * ((1 - at) * (1 - ar))
            + fields[f, right] * (at * (1 - ar))
            + fields[f, base + 1] * ((1 - at) * ar)
            + fields[f, right + 1] * (at * ar)
        )


@numba.njit(cache=True, parallel=True)
def climb(
    fields: NDArray,
    offset: NDArray,
    grid: NDArray,
    window_loc: NDArray,
    bandwidth: NDArray,
    s_theta: NDArray,
    s_rho: NDArray,
    tol: float,
    max_iter: int,
) -> NDArray:
    """Move every window to its mode, in place; returns the density (Σ K w) there.

    Parameters
    ----------
    fields : ndarray, shape (4, cells)
        Filtered ``w, w cos θ, w sin θ, w ρ`` of all grids side by side.
    offset : ndarray of int, shape (L,)
        First cell of each location's grid.
    grid : ndarray, shape (L, 5)
        ``n_theta, cell_theta, rho0, n_rho, cell_rho`` of each location.
    window_loc : ndarray of int, shape (W,)
    bandwidth : ndarray, shape (L, 2)
    s_theta, s_rho : ndarray, shape (W,)
        Window centres.
    """
    density = np.empty(s_theta.size)
    for win in numba.prange(s_theta.size):
        sums = np.empty(4)
        loc = window_loc[win]
        g = grid[loc]
        for _ in range(max_iter):
            _read(fields, offset[loc], g, s_theta[win], s_rho[win], sums)
            t_new = _wrap(math.atan2(sums[2], sums[1]))
            r_new = sums[3] / sums[0]
            d = t_new - s_theta[win] + math.pi
            d = d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi
            step = math.hypot(d / bandwidth[loc, 0], (r_new - s_rho[win]) / bandwidth[loc, 1])
            s_theta[win], s_rho[win] = t_new, r_new
            if step < tol:
                break
        _read(fields[:1], offset[loc], g, s_theta[win], s_rho[win], sums[:1])
        density[win] = sums[0]
    return density
