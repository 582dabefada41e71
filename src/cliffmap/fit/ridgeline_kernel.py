r"""Compiled ridgeline test of many component pairs (:func:`~.selection.ridgeline_unimodal_many`).

For a pair of components the critical points of their two-component mixture
lie on the ridgeline :math:`x^*(\alpha) = [(1-\alpha)\Sigma_1^{-1} +
\alpha\Sigma_2^{-1}]^{-1}[(1-\alpha)\Sigma_1^{-1}\mu_1 + \alpha\Sigma_2^{-1}\mu_2]`
(Ray & Lindsay 2005, Thm. 1), with :math:`\mu_2` unwrapped next to :math:`\mu_1`.
The semi-wrapped log-density of the pair,
:math:`\log\sum_{j,k}\tilde\pi_j\mathcal N([\mathrm{wrap}(\theta-\mu_{j\theta}) + 2\pi k,
\rho-\mu_{j\rho}]; 0, \Sigma_j)` (paper eq. 2, windings :math:`k=-W..W` of the
wider component), is evaluated at ``n_alpha`` evenly spaced α; the pair is
unimodal when the signs of its significant slopes (above ``1e-9`` relative)
change at most once, from rising to falling.  The same arithmetic as the
NumPy version, one pair at a time with 2×2 algebra in closed form, pairs in
parallel (``prange``; results independent of the number of threads).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from cliffmap.fit._jit import njit
from cliffmap.fit.em_kernel import winding_count

__all__ = ["ridgeline_unimodal_pairs"]

_TWO_PI = 2.0 * math.pi


@njit()
def _log_density(theta, rho, log_w, means, a, b, c, norm, n_wind):
    """Log-density of the pair's mixture at one point (a logsumexp over j and k)."""
    terms = np.empty((2, 2 * n_wind + 1))
    peak = -np.inf
    for j in range(2):
        d = theta - means[j, 0]
        d -= _TWO_PI * math.floor(d / _TWO_PI + 0.5)
        v = rho - means[j, 1]
        for k in range(2 * n_wind + 1):
            u = d + _TWO_PI * (k - n_wind)
            term = norm[j] + log_w[j] - 0.5 * (a[j] * u * u + 2.0 * b[j] * u * v + c[j] * v * v)
            terms[j, k] = term
            peak = max(peak, term)
    if not math.isfinite(peak):
        peak = 0.0
    total = 0.0
    for j in range(2):
        for k in range(2 * n_wind + 1):
            total += math.exp(terms[j, k] - peak)
    return math.log(total) + peak


@njit(parallel=True)
def ridgeline_unimodal_pairs(
    weights: NDArray, means: NDArray, covariances: NDArray, n_alpha: int, z: float, max_winding: int
) -> NDArray:
    """Whether each pair's two-component mixture has a single mode.

    Parameters
    ----------
    weights : ndarray, shape (P, 2)
    means : ndarray, shape (P, 2, 2)
    covariances : ndarray, shape (P, 2, 2, 2)
    n_alpha : int
        Points along the ridgeline.
    z, max_winding :
        Winding range :math:`W = \\min(\\lceil(z\\sigma_\\theta/\\pi - 1)/2\\rceil, W_{max})`
        of the wider component.

    Returns
    -------
    ndarray of bool, shape (P,)
    """
    n_pairs = weights.shape[0]
    out = np.empty(n_pairs, dtype=np.bool_)
    for p in numba.prange(n_pairs):
        cov = covariances[p]
        mu = means[p]
        # inverse covariances (p1, p2) and the log-density constants
        inv = np.empty((2, 3))
        a, b, c, norm, log_w = np.empty(2), np.empty(2), np.empty(2), np.empty(2), np.empty(2)
        wsum = weights[p, 0] + weights[p, 1]
        for j in range(2):
            det = cov[j, 0, 0] * cov[j, 1, 1] - cov[j, 0, 1] * cov[j, 0, 1]
            a[j], b[j], c[j] = cov[j, 1, 1] / det, -cov[j, 0, 1] / det, cov[j, 0, 0] / det
            inv[j, 0], inv[j, 1], inv[j, 2] = a[j], b[j], c[j]
            norm[j] = -math.log(_TWO_PI) - 0.5 * math.log(det)
            share = weights[p, j] / wsum
            log_w[j] = math.log(share) if share > 0 else -np.inf
        n_wind = winding_count(max(cov[0, 0, 0], cov[1, 0, 0]), z, max_winding)
        t1, r1 = mu[0, 0], mu[0, 1]
        d = mu[1, 0] - t1 + math.pi
        t2 = t1 + (d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi)
        r2 = mu[1, 1]
        log_density = np.empty(n_alpha)
        for s in range(n_alpha):
            alpha = s / (n_alpha - 1)
            pa = (1 - alpha) * inv[0, 0] + alpha * inv[1, 0]
            pb = (1 - alpha) * inv[0, 1] + alpha * inv[1, 1]
            pc = (1 - alpha) * inv[0, 2] + alpha * inv[1, 2]
            q0 = (1 - alpha) * (inv[0, 0] * t1 + inv[0, 1] * r1) + alpha * (
                inv[1, 0] * t2 + inv[1, 1] * r2
            )
            q1 = (1 - alpha) * (inv[0, 1] * t1 + inv[0, 2] * r1) + alpha * (
                inv[1, 1] * t2 + inv[1, 2] * r2
            )
            det = pa * pc - pb * pb
            theta = (pc * q0 - pb * q1) / det
            rho = (pa * q1 - pb * q0) / det
            log_density[s] = _log_density(theta, rho, log_w, mu, a, b, c, norm, n_wind)
        scale = 1.0
        for s in range(n_alpha):
            scale = max(scale, abs(log_density[s]))
        previous, first, changes = 0.0, 0.0, 0
        for s in range(n_alpha - 1):
            slope = log_density[s + 1] - log_density[s]
            if abs(slope) <= 1e-9 * scale:
                continue
            sign = 1.0 if slope > 0 else -1.0
            if first == 0.0:
                first = sign
            elif sign != previous:
                changes += 1
            previous = sign
        out[p] = changes == 0 or (changes == 1 and first > 0)
    return out
