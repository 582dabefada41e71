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

from cliffmap.fit._jit import njit

__all__ = ["climb"]

_TWO_PI = 2.0 * math.pi


@njit()
def _wrap(theta: float) -> float:
    wrapped = theta - _TWO_PI * math.floor(theta / _TWO_PI)
    return 0.0 if wrapped >= _TWO_PI else wrapped


@njit()
def _cyclic(i: int, n: int) -> int:
    """``i mod n`` for ``0 <= i < 2n`` (θ in ``[0, 2π)``), without an integer division."""
    return i - n if i >= n else i


@njit()
def _read(fields: NDArray, offset: int, grid: NDArray, theta: float, rho: float, out: NDArray):
    """Bilinear interpolation of the first ``out.size`` fields at a point (``_interpolate``)."""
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
    it = _cyclic(it, n_theta)
    base = offset + it * n_rho + ir
    right = offset + _cyclic(it + 1, n_theta) * n_rho + ir
    for f in range(out.size):
        out[f] = (
            fields[base, f] * ((1 - at) * (1 - ar))
            + fields[right, f] * (at * (1 - ar))
            + fields[base + 1, f] * ((1 - at) * ar)
            + fields[right + 1, f] * (at * ar)
        )


@njit(parallel=True)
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
    fields : ndarray, shape (cells, 4)
        Filtered ``w, w cos θ, w sin θ, w ρ`` of all grids side by side
        (:func:`kernel_sums`; the four of a node together, one cache line).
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
            u, v = d / bandwidth[loc, 0], (r_new - s_rho[win]) / bandwidth[loc, 1]
            s_theta[win], s_rho[win] = t_new, r_new
            if u * u + v * v < tol * tol:  # a step under tol windows (no hypot: ~4 % of a build)
                break
        _read(fields, offset[loc], g, s_theta[win], s_rho[win], sums[:1])
        density[win] = sums[0]
    return density


@njit()
def _gaussian_weights(sigma: float) -> NDArray:
    """Normalised taps :math:`e^{-x^2/2\\sigma^2}`, ``x = -r..r``, ``r = int(5σ + 0.5)``.

    The kernel of ``scipy.ndimage.gaussian_filter(..., truncate=5.0)``.
    """
    radius = int(5.0 * sigma + 0.5)
    taps = np.empty(2 * radius + 1)
    for k in range(-radius, radius + 1):
        taps[k + radius] = math.exp(-0.5 * k * k / (sigma * sigma))
    return taps / taps.sum()


@njit(parallel=True)
def kernel_sums(
    theta: NDArray,
    rho: NDArray,
    weight: NDArray,
    starts: NDArray,
    bandwidth: NDArray,
    grid: NDArray,
    offset: NDArray,
    n_cells: int,
) -> NDArray:
    r"""Gaussian-filtered ``w, w cos θ, w sin θ, w ρ`` on every location's grid.

    :func:`~cliffmap.fit.mean_shift._kernel_sums` for all segments
    ``starts[l]:starts[l+1]`` at once (in parallel over locations): linear
    binning of each observation onto the four corners of its grid cell, the
    four fields at the nodes, then a separable Gaussian filter of widths
    :math:`h_\theta/\Delta_\theta`, :math:`h_\rho/\Delta_\rho` cells, periodic
    along θ (the winding sum of the wrapped kernel) and zero beyond the ρ range.

    Returns
    -------
    ndarray, shape (n_cells, 4)
        Location ``l``'s node ``(i_θ, i_ρ)`` in column ``offset[l] + i_θ n_ρ + i_ρ``.
    """
    fields = np.zeros((n_cells, 4))
    for loc in numba.prange(starts.size - 1):
        n_theta, cell_theta, rho0, n_rho, cell_rho = (
            int(grid[loc, 0]),
            grid[loc, 1],
            grid[loc, 2],
            int(grid[loc, 3]),
            grid[loc, 4],
        )
        mass = np.zeros((n_theta, n_rho))
        for i in range(starts[loc], starts[loc + 1]):
            ft = theta[i] / cell_theta
            fr = min(max((rho[i] - rho0) / cell_rho, 0.0), n_rho - 1.000001)
            it, ir = math.floor(ft), math.floor(fr)
            at, ar = ft - it, fr - ir
            it = _cyclic(it, n_theta)
            it1 = _cyclic(it + 1, n_theta)
            mass[it, ir] += weight[i] * ((1 - at) * (1 - ar))
            mass[it1, ir] += weight[i] * (at * (1 - ar))
            mass[it, ir + 1] += weight[i] * ((1 - at) * ar)
            mass[it1, ir + 1] += weight[i] * (at * ar)
        taps_theta = _gaussian_weights(bandwidth[loc, 0] / cell_theta)
        taps_rho = _gaussian_weights(bandwidth[loc, 1] / cell_rho)
        r_theta, r_rho = taps_theta.size // 2, taps_rho.size // 2
        along = np.zeros((4, n_theta, n_rho))
        for t in range(n_theta):
            for k in range(-r_theta, r_theta + 1):
                source = (t + k) % n_theta
                node = source * cell_theta
                c, s = math.cos(node), math.sin(node)
                tap = taps_theta[k + r_theta]
                for r in range(n_rho):
                    m = tap * mass[source, r]
                    along[0, t, r] += m
                    along[1, t, r] += m * c
                    along[2, t, r] += m * s
                    along[3, t, r] += m * (rho0 + r * cell_rho)
        base = offset[loc]
        for f in range(4):
            for t in range(n_theta):
                for r in range(n_rho):
                    total = 0.0
                    for k in range(max(-r_rho, -r), min(r_rho, n_rho - 1 - r) + 1):
                        total += taps_rho[k + r_rho] * along[f, t, r + k]
                    fields[base + t * n_rho + r, f] = total
    return fields


@njit()
def _angle_difference(a: float, b: float) -> float:
    """``a - b`` wrapped to ``[-π, π)`` (:func:`cliffmap.circular.angle_difference`)."""
    d = a - b + math.pi
    return d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi


@njit(parallel=True)
def merge_windows(
    s_theta: NDArray,
    s_rho: NDArray,
    density: NDArray,
    first: NDArray,
    bandwidth: NDArray,
    radius: float,
) -> NDArray:
    """Mode (index within its location) of every converged window, densest first.

    :func:`~cliffmap.fit.mean_shift._merge` of the windows ``first[l]:first[l+1]``
    of every location (in parallel over locations): windows in the same cell of
    a tenth of a bandwidth are one candidate (named by its first window, ranked
    by its densest); candidates in decreasing density join the nearest mode
    closer than ``radius`` bandwidths (θ wrapped), else start a new one.
    """
    window_mode = np.empty(s_theta.size, dtype=np.int64)
    for loc in numba.prange(first.size - 1):
        a, b = first[loc], first[loc + 1]
        h_theta, h_rho = bandwidth[loc, 0], bandwidth[loc, 1]
        n_theta = max(1, math.ceil(_TWO_PI / (0.1 * h_theta)))
        key = np.empty(b - a, dtype=np.int64)
        for i in range(a, b):
            cell_theta = np.int64(np.rint(s_theta[i] / (_TWO_PI / n_theta))) % n_theta
            key[i - a] = cell_theta + n_theta * np.int64(np.rint(s_rho[i] / (0.1 * h_rho)))
        by_key = np.argsort(key, kind="mergesort")
        # candidates: runs of equal keys, in increasing key order (as np.unique)
        candidate = np.empty(b - a, dtype=np.int64)
        lead, best = np.empty(b - a, dtype=np.int64), np.empty(b - a)
        n_cand = -1
        for pos in range(b - a):
            i = by_key[pos]
            if pos == 0 or key[i] != key[by_key[pos - 1]]:
                n_cand += 1
                lead[n_cand], best[n_cand] = a + i, density[a + i]
            candidate[i] = n_cand
            best[n_cand] = max(best[n_cand], density[a + i])
        n_cand += 1
        descending = np.empty(n_cand)
        for c in range(n_cand):
            descending[c] = -best[c]
        order = np.argsort(descending, kind="mergesort")
        candidate_mode = np.empty(n_cand, dtype=np.int64)
        centres = np.empty(n_cand, dtype=np.int64)
        n_modes = 0
        for c in order:
            t, r = s_theta[lead[c]], s_rho[lead[c]]
            nearest, distance = -1, np.inf
            for m in range(n_modes):
                d = math.hypot(
                    _angle_difference(s_theta[centres[m]], t) / h_theta,
                    (s_rho[centres[m]] - r) / h_rho,
                )
                if d < distance:
                    nearest, distance = m, d
            if nearest >= 0 and distance < radius:
                candidate_mode[c] = nearest
            else:
                candidate_mode[c] = n_modes
                centres[n_modes] = lead[c]
                n_modes += 1
        for i in range(b - a):
            window_mode[a + i] = candidate_mode[candidate[i]]
    return window_mode
