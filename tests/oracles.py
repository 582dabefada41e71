"""NumPy versions of the compiled fit, kept as test oracles.

The library fits with one compiled path (:mod:`cliffmap.fit.batch`); these
are the same algorithms written with NumPy arrays, location by location, as
the previous releases ran them: EM in log space (paper eqs. 8-11), the online
update's anchored EM (every location at once, :mod:`cliffmap.use.online`),
binned mean shift on the cylinder (Sec. III-A-2) and the ridgeline test of a
pair (Ray & Lindsay 2005).  The compiled kernels must agree with them; the
straightforward O(n^2) mean shift and probability-space EM of
``reference.py`` check these in turn.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import TWO_PI, angle_difference, circular_mean, circular_std, wrap_angle
from cliffmap.fit.mean_shift import (
    MIN_BANDWIDTH,
    WINDOW_CELL,
    _grids,
    summarise,
)
from cliffmap.fit.mean_shift_kernel import MAX_JUMP
from cliffmap.fit.selection import merge_groups
from cliffmap.swgmm import _precision, component_log_density, logsumexp, winding_range, windings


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

    n_iter = _climb(fields, grid, h, s_theta, s_rho, tol, max_iter)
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


def _climb(
    fields: NDArray[np.float64],
    grid: tuple,
    h: NDArray[np.float64],
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    tol: float,
    max_iter: int,
) -> int:
    """The accelerated climb of ``mean_shift_kernel.climb``, every window in step, in place.

    Two mean-shift steps from x0, then the SQUAREM move x0 - 2αr + α²v
    (at most ``MAX_JUMP`` bandwidths) where α < -1 and the density there is
    at least that at the first step's end; else x2.  Returns the largest
    number of evaluations of the mean-shift map that a window made.
    """

    def step(sums: NDArray[np.float64], t: NDArray[np.float64], r: NDArray[np.float64]) -> tuple:
        t_new, r_new = wrap_angle(np.arctan2(sums[2], sums[1])), sums[3] / sums[0]
        return t_new, r_new, angle_difference(t_new, t) / h[0], (r_new - r) / h[1]

    evaluations = np.ones(theta.size, dtype=np.int64)
    active = np.arange(theta.size)
    sums = _interpolate(fields, theta, rho, grid)
    while active.size:
        t1, r1, a_t, a_r = step(sums, theta[active], rho[active])
        done = (a_t * a_t + a_r * a_r < tol * tol) | (evaluations[active] >= max_iter)
        theta[active[done]], rho[active[done]] = t1[done], r1[done]
        go = ~done
        active, t1, r1, a_t, a_r = active[go], t1[go], r1[go], a_t[go], a_r[go]
        sums = _interpolate(fields, t1, r1, grid)
        evaluations[active] += 1
        at_x1 = sums[0]
        t2, r2, b_t, b_r = step(sums, t1, r1)
        done = (b_t * b_t + b_r * b_r < tol * tol) | (evaluations[active] >= max_iter)
        theta[active[done]], rho[active[done]] = t2[done], r2[done]
        go = ~done
        active, a_t, a_r, b_t, b_r = active[go], a_t[go], a_r[go], b_t[go], b_r[go]
        t2, r2, at_x1 = t2[go], r2[go], at_x1[go]
        v_t, v_r = b_t - a_t, b_r - a_r
        spread = v_t * v_t + v_r * v_r
        alpha = -np.sqrt((a_t * a_t + a_r * a_r) / np.where(spread > 0.0, spread, 1.0))
        jump = (spread > 0.0) & (alpha < -1.0)
        alpha = np.where(jump, alpha, -1.0)
        j_t = -2.0 * alpha * a_t + alpha * alpha * v_t
        j_r = -2.0 * alpha * a_r + alpha * alpha * v_r
        length = np.sqrt(j_t * j_t + j_r * j_r)
        long = length > MAX_JUMP
        shrink = np.where(long, MAX_JUMP / np.where(long, length, 1.0), 1.0)
        j_t, j_r = j_t * shrink, j_r * shrink
        t_x = wrap_angle(theta[active] + h[0] * j_t)
        r_x = rho[active] + h[1] * j_r
        at_x = np.full(active.size, -np.inf)
        x_sums = np.zeros((4, active.size))
        x_sums[:, jump] = _interpolate(fields, t_x[jump], r_x[jump], grid)
        evaluations[active[jump]] += 1
        at_x[jump] = x_sums[0, jump]
        kept = jump & (at_x >= at_x1)
        theta[active], rho[active] = np.where(kept, t_x, t2), np.where(kept, r_x, r2)
        sums = x_sums
        sums[:, ~kept] = _interpolate(fields, t2[~kept], r2[~kept], grid)
        evaluations[active[~kept]] += 1
    return int(evaluations.max())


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


@dataclass
class EMResult:
    """Outcome of :func:`expectation_maximisation`.

    Attributes
    ----------
    weights, means, covariances :
        Fitted parameters, shapes (J,), (J, 2), (J, 2, 2).
    log_likelihood : float
        Mean (weighted) log-likelihood of the data under the fitted parameters.
    history : list of float
        Mean log-likelihood before each M-step, then of the final parameters.
    removals : list of int
        Indices into ``history`` after which components were removed.
    n_iter : int
    converged : bool
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    covariances: NDArray[np.float64]
    log_likelihood: float
    history: list[float] = field(default_factory=list)
    removals: list[int] = field(default_factory=list)
    n_iter: int = 0
    converged: bool = False


def _e_step(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    sample_weight: NDArray[np.float64],
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    tol_wind: float,
) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""Mean log-likelihood, responsibilities η (n, J, K) and residuals u, v.

    Component ``j`` sums its own windings :math:`|k| \le W_j`
    (:func:`~cliffmap.swgmm.winding_range` of its σθ; the terms beyond are
    below ``tol_wind`` of its mass), the windings of the widest for the array.
    """
    offsets = windings(covariances, tol_wind)
    log_density, u, v = component_log_density(theta, rho, means, covariances, offsets)
    own = winding_range(np.sqrt(np.maximum(covariances[:, 0, 0], 0.0)), tol_wind)
    k = np.arange(offsets.size) - offsets.size // 2
    log_density[:, np.abs(k)[None, :] > own[:, None]] = -np.inf
    log_joint = log_density + np.log(weights)[None, :, None]
    log_point = logsumexp(log_joint, axis=(1, 2))
    mean_ll = float(np.dot(sample_weight, log_point) / sample_weight.sum())
    eta = np.exp(log_joint - log_point[:, None, None])
    return mean_ll, eta, u, v


def _m_step(
    rho: NDArray[np.float64],
    sample_weight: NDArray[np.float64],
    means: NDArray[np.float64],
    eta: NDArray[np.float64],
    u: NDArray[np.float64],
    reg_covar: float,
    prior_dof: float = 0.0,
    prior_cov: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Eqs. 9–11 on residuals; returns weights, means, covariances and N_j.

    With ``prior_dof`` ν > 0 the covariance is the MAP estimate under an
    inverse-Wishart prior of scale νΨ: ``(S_j + νΨ) / (N_j + ν)``.
    """
    eta = eta * sample_weight[:, None, None]
    resp = eta.sum(axis=2)  # (n, J)
    n_j = resp.sum(axis=0)
    shift = np.einsum("njk,njk->j", eta, u) / n_j
    mean_rho = (resp.T @ rho) / n_j
    du = u - shift[None, :, None]
    dv = rho[:, None] - mean_rho[None, :]
    cov = np.empty((n_j.size, 2, 2))
    cov[:, 0, 0] = np.einsum("njk,njk->j", eta, du * du) / n_j + reg_covar
    cov[:, 0, 1] = cov[:, 1, 0] = np.einsum("njk,njk,nj->j", eta, du, dv) / n_j
    cov[:, 1, 1] = np.einsum("nj,nj->j", resp, dv * dv) / n_j + reg_covar
    if prior_dof > 0:
        scatter = (cov - reg_covar * np.eye(2)) * n_j[:, None, None]
        cov = (scatter + prior_dof * prior_cov) / (n_j + prior_dof)[:, None, None]
        cov += reg_covar * np.eye(2)
    new_means = np.column_stack([wrap_angle(means[:, 0] + shift), mean_rho])
    return n_j / sample_weight.sum(), new_means, cov, n_j


def expectation_maximisation(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    *,
    sample_weight: NDArray[np.float64] | None = None,
    max_iter: int = 200,
    tol: float = 1e-4,
    reg_covar: float = 1e-6,
    min_weight: float = 1e-3,
    min_count: float = 3.0,
    tol_wind: float = 1e-12,
    prior_dof: float = 0.0,
    prior_cov: NDArray[np.float64] | None = None,
) -> EMResult:
    """Refine SWGMM parameters by EM from an initial guess.

    Parameters
    ----------
    theta, rho : ndarray, shape (n,)
        Observations.
    weights, means, covariances : ndarray
        Initial parameters, shapes (J,), (J, 2), (J, 2, 2).
    sample_weight : ndarray, shape (n,), optional
        Weight (count) of each observation.
    max_iter : int
        Largest number of EM iterations.
    tol : float
        Convergence threshold on the change of the mean log-likelihood
        (nats per observation).
    reg_covar : float
        Added to the covariance diagonal (rad², (m/s)²) to keep it positive definite.
    min_weight : float
        Components with a smaller mixing factor are removed.
    min_count : float
        Components explaining fewer (weighted) observations are removed: a
        2-D Gaussian needs three points not to collapse onto them.  (Identical
        values along one axis, e.g. a constant speed, are not a collapse:
        ``reg_covar`` keeps that variance positive.)
    tol_wind : float
        Neglected mass of the winding sum.

    Returns
    -------
    EMResult
    """
    sw = np.ones_like(theta) if sample_weight is None else np.asarray(sample_weight, float)
    w, mu, cov = (np.array(a, dtype=float) for a in (weights, means, covariances))
    w = w / w.sum()
    result = EMResult(w, mu, cov, -np.inf)
    previous = -np.inf
    for iteration in range(max_iter + 1):
        ll, eta, u, _ = _e_step(theta, rho, sw, w, mu, cov, tol_wind)
        result.history.append(ll)
        if abs(ll - previous) < tol or iteration == max_iter:
            result.converged = iteration < max_iter
            break
        previous = ll
        new_w, new_mu, new_cov, n_j = _m_step(rho, sw, mu, eta, u, reg_covar, prior_dof, prior_cov)
        keep = (new_w >= min_weight) & (n_j >= min_count)
        if not keep.any():
            keep[np.argmax(n_j)] = True
        if not keep.all():
            result.removals.append(len(result.history))
            previous = -np.inf
            new_w = new_w[keep] / new_w[keep].sum()
            new_mu, new_cov = new_mu[keep], new_cov[keep]
        w, mu, cov = new_w, new_mu, new_cov
        result.n_iter = iteration + 1
    result.weights, result.means, result.covariances, result.log_likelihood = w, mu, cov, ll
    return result


class PaddedMixtures:
    """Padded per-location mixtures, shapes (L, K, ...); live components have weights > 0."""

    def __init__(self, w: NDArray, mu: NDArray, cov: NDArray) -> None:
        self.w, self.mu, self.cov = w, mu, cov

    @property
    def active(self) -> NDArray[np.bool_]:
        return self.w > 0

    def head(self, n: int) -> PaddedMixtures:
        """The first ``n`` components of every location."""
        return PaddedMixtures(self.w[:, :n], self.mu[:, :n], self.cov[:, :n])

    def safe(self) -> tuple[NDArray, NDArray]:
        """Means and covariances with padding replaced by harmless finite values."""
        active = self.active
        mu = np.where(active[..., None], self.mu, 0.0)
        cov = np.where(active[..., None, None], self.cov, np.eye(2))
        return mu, cov


def _pair_groups(pair_loc: NDArray, mix: PaddedMixtures) -> list[tuple[NDArray, NDArray, int]]:
    """Pairs grouped by what their location needs: ``(pair indices, offsets 2πk, width)``.

    Each location sums the windings its widest component needs
    (:func:`cliffmap.swgmm.windings`) over its first ``width`` components (up
    to its last live one).
    """
    _, cov = mix.safe()
    var = np.where(mix.active, cov[..., 0, 0], 0.0).max(axis=1, initial=0.0)
    n_comp = mix.w.shape[1]
    width = (mix.active * np.arange(1, n_comp + 1)).max(axis=1, initial=0)
    key = (winding_range(np.sqrt(var)) * (n_comp + 1) + width)[pair_loc]
    groups = []
    for k in np.unique(key):
        w = int(k) // (n_comp + 1)
        groups.append(
            (np.flatnonzero(key == k), TWO_PI * np.arange(-w, w + 1.0), int(k) % (n_comp + 1))
        )
    return groups


def _pair_terms(
    theta: NDArray, rho: NDArray, pair_loc: NDArray, mix: PaddedMixtures, offsets: NDArray
) -> tuple[NDArray, NDArray, NDArray]:
    r"""Per (pair, component, winding): log π + log N and the residuals u, v.

    :math:`\log\pi_j + \log\mathcal N([u_{pjk}, v_{pj}]; 0, \Sigma_j)` of eq. 8, for
    the components of each pair's own location (padding: ``-inf``).
    """
    mu, cov = mix.safe()
    a, b, c, logdet = (t[pair_loc] for t in _precision(cov))
    u = angle_difference(theta[:, None], mu[pair_loc, :, 0])[..., None] + offsets
    v = rho[:, None] - mu[pair_loc, :, 1]
    quad = a[..., None] * u * u + 2 * b[..., None] * u * v[..., None] + (c * v * v)[..., None]
    with np.errstate(divide="ignore"):
        log_w = np.log(mix.w)[pair_loc]
    log_joint = log_w[..., None] - np.log(TWO_PI) - 0.5 * logdet[..., None] - 0.5 * quad
    return log_joint, u, v


def _anchored_e_step(
    theta: NDArray, rho: NDArray, pair_loc: NDArray, mix: PaddedMixtures
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    r"""Eq. 8 on the batch, summed over windings as soon as possible.

    Returns the log-density of each pair, and per (pair, component) the
    responsibility :math:`\sum_k\eta_{pjk}`, :math:`\sum_k\eta_{pjk}u_{pjk}`,
    :math:`\sum_k\eta_{pjk}u_{pjk}^2` and the speed residual :math:`v_{pj}`.
    """
    shape = (theta.size, mix.w.shape[1])
    log_point = np.empty(theta.size)
    resp, eu, euu, v = (np.zeros(shape) for _ in range(4))
    for sel, offsets, n in _pair_groups(pair_loc, mix):
        log_joint, u, v[sel, :n] = _pair_terms(
            theta[sel], rho[sel], pair_loc[sel], mix.head(n), offsets
        )
        log_point[sel] = logsumexp(log_joint, axis=(1, 2))
        eta = np.exp(log_joint - log_point[sel, None, None])
        resp[sel, :n], eu[sel, :n] = eta.sum(axis=2), (eta * u).sum(axis=2)
        euu[sel, :n] = (eta * u * u).sum(axis=2)
    return log_point, resp, eu, euu, v


def _anchor_term(anchor: tuple[NDArray, NDArray, NDArray], mix: PaddedMixtures) -> NDArray:
    r"""The anchors' complete-data log-likelihood per location.

    :math:`\sum_j A_j[\log\pi_j + \log\mathcal N(a_j; \mu_j, \Sigma_j)
    - \frac12\mathrm{tr}(\Sigma_j^{-1}S_j)]`.
    """
    mass, mean, scatter = anchor
    mu, cov = mix.safe()
    a, b, c, logdet = _precision(cov)
    e = np.stack([angle_difference(mean[..., 0], mu[..., 0]), mean[..., 1] - mu[..., 1]], -1)
    m2 = np.where((mass > 0)[..., None, None], scatter, 0.0) + e[..., :, None] * e[..., None, :]
    trace = a * m2[..., 0, 0] + 2 * b * m2[..., 0, 1] + c * m2[..., 1, 1]
    with np.errstate(divide="ignore"):
        log_w = np.log(mix.w)
    term = log_w - np.log(TWO_PI) - 0.5 * logdet - 0.5 * trace
    return (mass * np.where(mass > 0, term, 0.0)).sum(axis=1)


def _anchored_m_step(
    resp: NDArray,
    eu: NDArray,
    euu: NDArray,
    v: NDArray,
    starts: NDArray,
    anchor: tuple[NDArray, NDArray, NDArray],
    mix: PaddedMixtures,
    reg_covar: float,
) -> tuple[PaddedMixtures, NDArray]:
    """Pool anchor and batch moments about the current means; returns the mixtures and N_j."""
    mass_a, mean_a, scatter_a = anchor

    def location_sums(values: NDArray) -> NDArray:
        return np.add.reduceat(values, starts, axis=0)

    n_b = location_sums(resp)
    s_u = location_sums(eu)
    s_v = location_sums(resp * v)
    s_uu = location_sums(euu)
    s_uv = location_sums(eu * v)
    s_vv = location_sums(resp * v * v)
    mu, _ = mix.safe()
    e_u = angle_difference(mean_a[..., 0], mu[..., 0])
    e_v = mean_a[..., 1] - mu[..., 1]
    scatter = np.where((mass_a > 0)[..., None, None], scatter_a, 0.0)
    total = mass_a + n_b
    ok = total > 0
    n = np.where(ok, total, 1.0)
    m_u = (mass_a * e_u + s_u) / n
    m_v = (mass_a * e_v + s_v) / n
    cov = np.empty_like(mix.cov)
    cov[..., 0, 0] = (mass_a * (scatter[..., 0, 0] + e_u * e_u) + s_uu) / n - m_u * m_u
    cov[..., 0, 1] = (mass_a * (scatter[..., 0, 1] + e_u * e_v) + s_uv) / n - m_u * m_v
    cov[..., 1, 1] = (mass_a * (scatter[..., 1, 1] + e_v * e_v) + s_vv) / n - m_v * m_v
    cov[..., 1, 0] = cov[..., 0, 1]
    cov[..., 0, 0] += reg_covar
    cov[..., 1, 1] += reg_covar
    new_mu = np.stack([wrap_angle(mu[..., 0] + m_u), mu[..., 1] + m_v], axis=-1)
    keep = ok & mix.active
    w = np.where(keep, total, 0.0)
    w = w / np.where(w.sum(axis=1, keepdims=True) > 0, w.sum(axis=1, keepdims=True), 1.0)
    new = PaddedMixtures(
        w,
        np.where(keep[..., None], new_mu, mix.mu),
        np.where(keep[..., None, None], cov, mix.cov),
    )
    return new, np.where(keep, total, 0.0)


@dataclass
class AnchoredEMResult:
    """Outcome of :func:`anchored_expectation_maximisation`, per location.

    Attributes
    ----------
    mixtures : PaddedMixtures
        Fitted mixtures; removed components have weight 0 and keep their place.
    mass : ndarray, shape (L, K)
        :math:`N_j` of the last M-step (:math:`\\pi_j M` where none ran), 0 if removed.
    history : ndarray, shape (L, max_iter + 1)
        The objective :math:`F` at every E-step; NaN after a location's last.
    objective : ndarray, shape (L,)
        :math:`F` per batch pair at the fitted parameters.
    n_iter : ndarray of int, shape (L,)
        M-steps run.
    """

    mixtures: PaddedMixtures
    mass: NDArray[np.float64]
    history: NDArray[np.float64]
    objective: NDArray[np.float64]
    n_iter: NDArray[np.int64]


def anchored_expectation_maximisation(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    pair_loc: NDArray[np.int64],
    mix: PaddedMixtures,
    anchor: tuple[NDArray, NDArray, NDArray],
    *,
    max_iter: int,
    tol: float,
    reg_covar: float = 1e-6,
    min_weight: float = 1e-3,
    min_count: float = 3.0,
) -> AnchoredEMResult:
    r"""The online update's anchored EM, every location at once (pairs sorted by location).

    Anchors ``(A, a, S)``, shapes (L, K), (L, K, 2), (L, K, 2, 2), hold the
    moments of old data per component (:math:`A_j = 0`: none); the M-step
    pools them with the batch's about the current mean, and EM increases
    :math:`F = \log p(\text{batch}) + \sum_j A_j[\log\pi_j + \log\mathcal N(a_j;
    \mu_j, \Sigma_j) - \frac12\mathrm{tr}(\Sigma_j^{-1}S_j)]`.  Each location
    stops on its own, when its :math:`F` per pair moves less than ``tol``.
    A component whose :math:`N_j` is below ``min_count``, or whose share of
    the location's :math:`M = n + \sum_j A_j` is below ``min_weight``, is
    removed with its anchor (the heaviest stays if none passes), and that
    location's convergence test starts again.  ``mix`` is not changed.
    """
    n_loc = mix.w.shape[0]
    mix = PaddedMixtures(mix.w.copy(), mix.mu.copy(), mix.cov.copy())
    starts = np.searchsorted(pair_loc, np.arange(n_loc))
    n_pairs = np.bincount(pair_loc, minlength=n_loc).astype(float)
    mass_a = np.where(mix.active, anchor[0], 0.0)
    anchored = mass_a > 0
    anchor = (mass_a, np.where(anchored[..., None], anchor[1], 0.0), anchor[2])
    mass = mix.w / mix.w.sum(axis=1, keepdims=True) * (n_pairs + mass_a.sum(axis=1))[:, None]
    history = np.full((n_loc, max_iter + 1), np.nan)
    objective = np.full(n_loc, np.nan)
    n_iter = np.zeros(n_loc, dtype=np.int64)
    previous = np.full(n_loc, -np.inf)
    running = np.ones(n_loc, dtype=bool)
    for iteration in range(max_iter + 1):
        log_point, resp, eu, euu, v = _anchored_e_step(theta, rho, pair_loc, mix)
        value = np.add.reduceat(log_point, starts) + _anchor_term(anchor, mix)
        history[running, iteration] = value[running]
        mean = value / n_pairs
        stop = running & ((np.abs(mean - previous) < tol) | (iteration == max_iter))
        objective[stop] = mean[stop]
        running &= ~stop
        if not running.any():
            break
        previous = np.where(running, mean, previous)
        new, n_j = _anchored_m_step(resp, eu, euu, v, starts, anchor, mix, reg_covar)
        total = n_pairs + anchor[0].sum(axis=1)
        keep = mix.active & (n_j / total[:, None] >= min_weight) & (n_j >= min_count)
        none = ~keep.any(axis=1)
        keep[none, np.argmax(n_j[none], axis=1)] = True
        removed = running & (keep != mix.active).any(axis=1)
        previous[removed] = -np.inf
        w = np.where(keep, n_j, 0.0)
        new.w = w / w.sum(axis=1, keepdims=True)
        r = running
        mix.w[r], mix.mu[r], mix.cov[r] = new.w[r], new.mu[r], new.cov[r]
        mass[r] = w[r]
        anchor[0][r] = np.where(keep[r], anchor[0][r], 0.0)
        n_iter[r] += 1
    return AnchoredEMResult(mix, mass, history, objective, n_iter)


def ridgeline_unimodal(
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    i: int,
    j: int,
    n_alpha: int = 201,
) -> bool:
    """Whether the mixture of components ``i`` and ``j`` alone has one mode.

    The semi-wrapped density of the pair is evaluated along the ridgeline; a
    second local maximum (a rise of more than 1e-9 relative after a fall)
    means two modes.
    """
    m1 = means[i].copy()
    m2 = means[j].copy()
    m2[0] = m1[0] + angle_difference(m2[0], m1[0])
    p1, p2 = np.linalg.inv(covariances[i]), np.linalg.inv(covariances[j])
    alpha = np.linspace(0.0, 1.0, n_alpha)[:, None, None]
    precision = (1 - alpha) * p1 + alpha * p2
    rhs = ((1 - alpha) * p1 @ m1[:, None] + alpha * p2 @ m2[:, None])[..., 0]
    path = np.linalg.solve(precision, rhs[..., None])[..., 0]
    pair_w = weights[[i, j]] / weights[[i, j]].sum()
    # the Gaussian (untruncated) pair: the ridgeline theory is about normal mixtures
    mu, cov = means[[i, j]], covariances[[i, j]]
    terms, _, _ = component_log_density(path[:, 0], path[:, 1], mu, cov, windings(cov))
    log_density = logsumexp(terms + np.log(pair_w)[None, :, None], axis=(1, 2))
    slope = np.diff(log_density)
    slope = slope[np.abs(slope) > 1e-9 * max(1.0, float(np.abs(log_density).max()))]
    # unimodal: the slope changes sign at most once, from rising to falling
    changes = np.count_nonzero(np.diff(np.sign(slope)) != 0)
    return changes == 0 or (changes == 1 and slope[0] > 0)


def initial_parameters(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    labels: NDArray[np.int64],
    sample_weight: NDArray[np.float64],
    bandwidth: NDArray[np.float64],
    min_cluster_size: float,
    min_weight: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Maximum-likelihood weight, mean and covariance of each mean-shift cluster.

    Clusters with fewer than ``min_cluster_size`` (weighted) members, or less
    than ``min_weight`` of the total, are pruned, and their members go to no
    component (EM reassigns them).  A covariance is
    never narrower than the mean-shift window (``diag(h²)`` is its floor), so
    that a cluster of identical points still starts EM well-posed.
    """
    clusters = np.unique(labels)
    sizes = np.array([sample_weight[labels == c].sum() for c in clusters])
    kept = clusters[(sizes >= min_cluster_size) & (sizes >= min_weight * sizes.sum())]
    if kept.size == 0:
        kept = clusters[[np.argmax(sizes)]]
    weights, means, covs = [], [], []
    floor = np.diag(bandwidth**2)
    for c in kept:
        member = labels == c
        w = sample_weight[member]
        mu_theta = float(circular_mean(theta[member], w))
        mu_rho = float(np.average(rho[member], weights=w))
        d = np.column_stack([angle_difference(theta[member], mu_theta), rho[member] - mu_rho])
        cov = (d * w[:, None]).T @ d / w.sum()
        weights.append(w.sum())
        means.append([mu_theta, mu_rho])
        covs.append(cov + np.diag(np.maximum(np.diag(floor) - np.diag(cov), 0.0)))
    weights_arr = np.asarray(weights)
    return weights_arr / weights_arr.sum(), np.asarray(means), np.asarray(covs)


def _merge_unimodal(em: EMResult, refine: Callable[..., EMResult]) -> EMResult:
    """Merge unimodal pairs and refit, until every pair of components is bimodal.

    Each round merges a set of disjoint unimodal pairs, closest first, then
    reruns EM once.
    """
    while em.weights.size > 1:
        used: set[int] = set()
        chosen = []
        for i, j in _pairs_by_distance(em.means, em.covariances):
            if i in used or j in used:
                continue
            if ridgeline_unimodal(em.weights, em.means, em.covariances, i, j):
                chosen.append((i, j))
                used.update((i, j))
        if not chosen:
            break
        w, mu, cov = em.weights, em.means, em.covariances
        groups = [[i, j] for i, j in chosen] + [[k] for k in range(w.size) if k not in used]
        em = refine(*merge_groups(w, mu, cov, groups))
    return em


def _pairs_by_distance(means: NDArray, covariances: NDArray) -> list[tuple[int, int]]:
    """All component pairs, closest first (Mahalanobis under the mean covariance)."""
    pairs = []
    for i in range(len(means)):
        for j in range(i + 1, len(means)):
            d = np.array([angle_difference(means[j, 0], means[i, 0]), means[j, 1] - means[i, 1]])
            cov = 0.5 * (covariances[i] + covariances[j])
            pairs.append((float(d @ np.linalg.solve(cov, d)), i, j))
    return [(i, j) for _, i, j in sorted(pairs)]


def paper_fit(
    X: NDArray[np.float64], max_iter: int = 200, tol: float = 1e-3, min_weight: float = 0.01
):
    """The paper's procedure location by location, as ``SWGMM(method="paper").fit`` runs it.

    Binned mean shift at Silverman's window, cluster moments, coarse EM,
    ridgeline merging with an EM after each round, and a final EM; returns
    ``(weights, means, covariances)`` sorted by decreasing weight.
    """
    import functools

    theta, rho = wrap_angle(X[:, 0]), X[:, 1]
    sw = np.ones(len(X))
    ms = mean_shift(theta, rho, None, weights=sw, merge_radius=1.0)
    w0, mu0, cov0 = initial_parameters(theta, rho, ms.labels, sw, ms.bandwidth, 2, min_weight)

    def refine(w, mu, cov, tol=tol):
        return expectation_maximisation(
            theta,
            rho,
            w,
            mu,
            cov,
            max_iter=max_iter,
            tol=tol,
            reg_covar=1e-6,
            min_weight=min_weight,
        )

    coarse = functools.partial(refine, tol=max(tol, 1e-3))
    em = _merge_unimodal(coarse(w0, mu0, cov0), coarse)
    em = refine(em.weights, em.means, em.covariances)
    order = np.argsort(-em.weights, kind="stable")
    return em.weights[order], em.means[order], em.covariances[order]


def merge_down(
    X: NDArray,
    sample_weight: NDArray,
    weights: NDArray,
    means: NDArray,
    covariances: NDArray,
    threshold: float,
    candidates: int,
) -> tuple[NDArray, NDArray, NDArray]:
    """The shrinkage method's greedy merging at one location, in NumPy (oracle of
    :func:`cliffmap.fit.merge_kernel.merge_segments`).

    Each round, of the ``candidates`` closest pairs the moment-matched union
    that keeps the weighted mean truncated log-likelihood highest takes the
    first member's place (the last component takes the second's); it is kept
    when ``n`` times the loss of mean log-likelihood is below ``threshold``.
    """
    from cliffmap.swgmm import logpdf

    def mean_ll(w, mu, cov):
        return float(np.average(logpdf(X, w, mu, cov), weights=sample_weight))

    w, mu, cov = weights.copy(), means.copy(), covariances.copy()
    current = mean_ll(w, mu, cov)
    while w.size > 1:
        best = (-np.inf, None)
        for a, b in _pairs_by_distance(mu, cov)[:candidates]:
            uw, umu, ucov = merge_groups(w, mu, cov, [[a, b]])
            trial = [np.array(p) for p in (w, mu, cov)]
            for part, value in zip(trial, (uw[0], umu[0], ucov[0]), strict=True):
                part[a] = value
                part[b] = part[-1]
            trial = [part[:-1] for part in trial]
            ll = mean_ll(*trial)
            if ll > best[0]:
                best = (ll, trial)
        if not len(X) * (current - best[0]) < threshold:
            break
        current, (w, mu, cov) = best[0], best[1]
    return w, mu, cov
