r"""Compiled mean-shift climb of many windows on binned kernel sums.

Each window of :func:`~cliffmap.fit.mean_shift.mean_shift_many` climbs by the
mean-shift map :math:`M(x)`: the kernel-weighted circular mean of θ and
arithmetic mean of ρ, :math:`\theta \leftarrow \operatorname{atan2}(\sum K w\sin\theta,
\sum K w\cos\theta)`, :math:`\rho \leftarrow \sum K w\rho / \sum K w`, the four
sums read by bilinear interpolation from its location's filtered grid, until
a step of :math:`M` is shorter than ``tol`` bandwidths (paper Sec. III-A-2).

The climb is accelerated (:func:`climb`): with windows a third of Silverman's,
:math:`M` contracts towards a mode by only a few per cent a step (a window
took 26 steps in the median on 24 Aug, 75 at the 90th percentile, each with an
``atan2``), so every
two steps are extrapolated, as SQUAREM does for EM (Varadhan & Roland,
"Simple and globally convergent methods for accelerating the convergence of
any EM algorithm", Scand. J. Stat. 35, 2008, scheme S3), kept only where the
density rises.  The same arithmetic as the NumPy oracle of
:func:`~cliffmap.fit.mean_shift.mean_shift` (``tests/oracles.py``), one window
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

__all__ = ["MAX_JUMP", "climb"]

_TWO_PI = 2.0 * math.pi

#: Longest extrapolated move of the accelerated climb, in bandwidths (:func:`climb`).
MAX_JUMP = 1.0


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


@njit()
def _step(sums: NDArray, theta: float, rho: float, h_theta: float, h_rho: float) -> tuple:
    """``M(x)`` from the sums read at ``x = (θ, ρ)``, and the step to it in bandwidths."""
    t_new = _wrap(math.atan2(sums[2], sums[1]))
    r_new = sums[3] / sums[0]
    return t_new, r_new, _angle_difference(t_new, theta) / h_theta, (r_new - rho) / h_rho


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
    r"""Move every window to its mode, in place; returns the density (Σ K w) there.

    From :math:`x_0`, two steps of the mean-shift map, :math:`x_1 = M(x_0)`,
    :math:`x_2 = M(x_1)`, give :math:`r = x_1 - x_0` and :math:`v = (x_2 -
    x_1) - r` (in bandwidths, θ wrapped); with :math:`\alpha =
    -\lVert r\rVert / \lVert v\rVert`, SQUAREM's S3 step (module docstring)
    moves to :math:`x' = x_0 - 2\alpha r + \alpha^2 v`, shortened to
    :data:`MAX_JUMP` bandwidths so that it does not leave the mode's basin,
    and kept when the density there is at least that at :math:`x_1`; else,
    and whenever :math:`\alpha \ge -1` (no contraction to exploit), the window
    moves to :math:`x_2`, as two plain steps.  A window stops at the first
    :math:`M(x)` that is less than ``tol`` bandwidths from its :math:`x`, or
    after ``max_iter`` evaluations of :math:`M`.  On the windows of 24 and
    27 Aug: 2.0 and 2.3 times fewer evaluations than the plain climb (6.4 M
    against 3.2 M, 15.9 M against 6.9 M), and 98 and 97 % of the windows end at
    the mode (within a window) that the plain climb reaches; held out, the
    maps score the same to 0.001 nats.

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
    close = tol * tol
    for win in numba.prange(s_theta.size):
        sums = np.empty(4)
        loc = window_loc[win]
        g, base = grid[loc], offset[loc]
        h_theta, h_rho = bandwidth[loc, 0], bandwidth[loc, 1]
        theta, rho = s_theta[win], s_rho[win]
        _read(fields, base, g, theta, rho, sums)
        evaluations = 1
        while True:
            t1, r1, a_t, a_r = _step(sums, theta, rho, h_theta, h_rho)
            if a_t * a_t + a_r * a_r < close or evaluations >= max_iter:
                theta, rho = t1, r1
                break
            _read(fields, base, g, t1, r1, sums)
            evaluations += 1
            at_x1 = sums[0]
            t2, r2, b_t, b_r = _step(sums, t1, r1, h_theta, h_rho)
            if b_t * b_t + b_r * b_r < close or evaluations >= max_iter:
                theta, rho = t2, r2
                break
            v_t, v_r = b_t - a_t, b_r - a_r
            spread = v_t * v_t + v_r * v_r
            alpha = -math.sqrt((a_t * a_t + a_r * a_r) / spread) if spread > 0.0 else -1.0
            if alpha < -1.0:
                j_t = -2.0 * alpha * a_t + alpha * alpha * v_t
                j_r = -2.0 * alpha * a_r + alpha * alpha * v_r
                length = math.sqrt(j_t * j_t + j_r * j_r)
                if length > MAX_JUMP:
                    shrink = MAX_JUMP / length
                    j_t, j_r = j_t * shrink, j_r * shrink
                t_x, r_x = _wrap(theta + h_theta * j_t), rho + h_rho * j_r
                _read(fields, base, g, t_x, r_x, sums)
                evaluations += 1
                if sums[0] >= at_x1:
                    theta, rho = t_x, r_x
                    continue
            theta, rho = t2, r2
            _read(fields, base, g, theta, rho, sums)
            evaluations += 1
        s_theta[win], s_rho[win] = theta, rho
        _read(fields, base, g, theta, rho, sums[:1])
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
