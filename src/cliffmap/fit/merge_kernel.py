r"""Compiled greedy merging of mixture components by likelihood cost (``method="shrinkage"``).

The loop of :func:`cliffmap.fit.batch.merge_down`, one location per thread.
At each round the :math:`C` closest pairs of live components (squared
Mahalanobis distance of the means, θ wrapped, under the pair's mean
covariance; ties in ``(a, b)`` order) are each replaced by their
moment-matched union

.. math:: \pi = \pi_a + \pi_b,\quad \mu = (\pi_a\mu_a + \pi_b\mu_b)/\pi,\quad
          \Sigma = \textstyle\sum_{c\in\{a,b\}} \frac{\pi_c}{\pi}
          \big(\Sigma_c + (\mu_c - \mu)(\mu_c - \mu)^T\big)

(:math:`\theta_b` unwrapped next to :math:`\theta_a`), the weighted mean
log-likelihood of the data under the mixture truncated to ρ ≥ 0,
:math:`\bar\ell = \sum_i w_i \log\sum_j \pi_j f_j(x_i)/\Phi_j \,/ \sum_i w_i`
with :math:`\Phi_j = \Phi(\mu_{j\rho}/\sigma_{j\rho})`, is computed for each,
and the best union is kept when :math:`n(\bar\ell - \bar\ell') <` the
location's threshold (``n`` observations).  Each round costs the density of
the unions not already evaluated in the round before (those whose members
did not change are kept), :math:`O(n)` each, plus the sum of the other
components', which are evaluated once and kept (scaled by each observation's
largest winding term so that none underflows): the NumPy version (``tests/oracles.py``)
re-evaluates the whole mixture for every candidate.  A union's terms are
computed on that scale directly, one ``exp`` per winding and no ``log``, in
loops that compile to vector instructions (:func:`_scaled_terms`), and a
candidate rescores only the observations where the pair or its union holds
more than 1e-17 of the density: there the new density is the kept one less
the pair's terms plus the union's (summed anew where that leaves under 1e-6
of it, so that rounding does not decide), again in a vectorised loop
(:func:`_candidate_change`, with :func:`~cliffmap.fit.log_kernel.vector_log`)
over the kept terms stored component by component, so that a pair's rows
are read whole.  Captured merges of 24 Aug: 0.45 → 0.32 s with the union's
terms vectorised, → 0.23 s with the rescoring too (0.28 s of it with glibc's
``log``); the same merges.

Written by hand because no library merges semi-wrapped components: the
merge rule is this package's (``docs/estimator.md``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from cliffmap.fit._jit import njit
from cliffmap.fit.em_kernel import segment_at, winding_count
from cliffmap.fit.exp_kernel import SQUARED_HIGHEST, squared_exp, table_exp
from cliffmap.fit.log_kernel import vector_log

__all__ = ["merge_segments"]

_TWO_PI = 2.0 * math.pi
_LOG_TWO_PI = math.log(_TWO_PI)

#: A candidate changes an observation's density by less than this fraction of
#: it: the observation is not rescored (its log would not move in double precision).
_UNTOUCHED = 1e-17

#: A union's terms below e^-40 of an observation's peak are 0 (:func:`_scaled_terms`).
_NEGLIGIBLE = -40.0

#: A sum of :func:`_scaled_terms` this large may hold a term beyond
#: :func:`~cliffmap.fit.exp_kernel.squared_exp`'s range, clamped: it is summed again.
_CLAMPED = 0.5 * math.exp(SQUARED_HIGHEST)

#: A candidate's density at an observation, found by taking the pair's terms
#: from the kept density, is summed anew when below this fraction of it (the
#: subtraction's rounding error would then matter).
_CANCELLED = 1e-6


@njit()
def _wrapped(d: float) -> float:
    """``d`` wrapped to ``[-π, π)``."""
    d += math.pi
    return d - _TWO_PI * math.floor(d / _TWO_PI) - math.pi


@njit()
def _component(w: float, mu: NDArray, cov: NDArray, z: float, max_winding: int) -> tuple:
    r"""``(μθ, μρ, norm, a, b, c, W)`` of one weighted component truncated to ρ ≥ 0.

    Its log at a residual :math:`(u, v)` from the mean is ``norm - (a u² + 2 b u v + c v²) / 2``
    (:math:`[[a, b], [b, c]] = \Sigma^{-1}`, ``norm`` :math:`= \log\pi -
    \log 2\pi - \tfrac12\log|\Sigma| - \log\Phi(\mu_\rho/\sigma_\rho)`),
    summed over the windings :math:`u = \delta + 2\pi k`, :math:`|k| \le W`.
    """
    det = cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[0, 1]
    sigma_rho = math.sqrt(cov[1, 1])
    log_mass = math.log(0.5 * math.erfc(-mu[1] / (sigma_rho * math.sqrt(2.0))))
    norm = math.log(w) - _LOG_TWO_PI - 0.5 * math.log(det) - log_mass
    n_wind = winding_count(cov[0, 0], z, max_winding)
    return mu[0], mu[1], norm, cov[1, 1] / det, -cov[0, 1] / det, cov[0, 0] / det, n_wind


@njit(fastmath={"contract", "nsz", "arcp"}, inline="always")
def _log_term(component: tuple, u: float, v: float) -> float:
    """Log of a :func:`_component`'s term at the residual ``(u, v)`` of one winding."""
    norm, a, b, c = component[2:6]
    return norm - 0.5 * (a * u * u + 2.0 * b * u * v + c * v * v)


@njit(fastmath={"contract", "nsz", "arcp"})
def _residuals(theta: NDArray, rho: NDArray, component: tuple) -> tuple[NDArray, NDArray]:
    """The points' residuals from a :func:`_component`'s mean: wrapped δ and v."""
    mu_theta, mu_rho = component[0], component[1]
    delta, v = np.empty(theta.size), np.empty(theta.size)
    for i in range(theta.size):
        delta[i] = _wrapped(theta[i] - mu_theta)
        v[i] = rho[i] - mu_rho
    return delta, v


@njit(fastmath={"contract", "nsz", "arcp"})
def _peak_terms(theta: NDArray, rho: NDArray, component: tuple, peak: NDArray) -> None:
    """``peak[i]`` raised to the log of a :func:`_component`'s largest winding term at point i."""
    n_wind = component[6]
    delta, v = _residuals(theta, rho, component)
    for k in range(-n_wind, n_wind + 1):
        shift = _TWO_PI * k
        for i in range(theta.size):
            peak[i] = max(peak[i], _log_term(component, delta[i] + shift, v[i]))


@njit(fastmath={"contract", "nsz", "arcp"})
def _scaled_terms(
    theta: NDArray, rho: NDArray, component: tuple, peak: NDArray, out: NDArray
) -> None:
    r"""A :func:`_component` at each point over the point's ``peak``.

    ``out[i]`` = :math:`\exp(\log(\pi f(x_i)/\Phi) - \mathrm{peak}_i)`, one
    ``exp`` per winding and no ``log``; terms below :math:`e^{-40}` of the
    peak are 0.  A loop over the points for each winding, with no branch, so
    that it compiles to vector instructions
    (:func:`~cliffmap.fit.exp_kernel.squared_exp`); a point where a term
    may exceed that function's range (a union far above the mixture's
    largest term) is summed again with :func:`~cliffmap.fit.exp_kernel.table_exp`.
    """
    n_wind = component[6]
    delta, v = _residuals(theta, rho, component)
    for i in range(theta.size):
        out[i] = 0.0
    for k in range(-n_wind, n_wind + 1):
        shift = _TWO_PI * k
        for i in range(theta.size):
            x = _log_term(component, delta[i] + shift, v[i]) - peak[i]
            out[i] += squared_exp(x) * (x > _NEGLIGIBLE)  # a product, not a branch: vectorised
    for i in range(theta.size):
        if out[i] >= _CLAMPED:
            total = 0.0
            for k in range(-n_wind, n_wind + 1):
                total += table_exp(_log_term(component, delta[i] + _TWO_PI * k, v[i]) - peak[i])
            out[i] = total


@njit()
def _mixture_density(
    scaled: NDArray, size: int, sw: NDArray, peak: NDArray, density: NDArray, log_density: NDArray
) -> float:
    """Each observation's summed ``scaled`` terms (J, n) into ``density`` (and log); Σ w log p."""
    for i in range(sw.size):
        density[i] = 0.0
    for j in range(size):
        for i in range(sw.size):
            density[i] += scaled[j, i]
    total = 0.0
    for i in range(sw.size):
        log_density[i] = math.log(density[i])
        total += sw[i] * (peak[i] + log_density[i])
    return total


@njit()
def _union(w: NDArray, mu: NDArray, cov: NDArray, a: int, b: int) -> tuple:
    """Moment-matched union of components ``a`` and ``b`` (weight, mean, covariance)."""
    wa, wb = w[a], w[b]
    total = wa + wb
    theta_b = mu[a, 0] + _wrapped(mu[b, 0] - mu[a, 0])
    mean = np.empty(2)
    mean[0] = (wa * mu[a, 0] + wb * theta_b) / total
    mean[1] = (wa * mu[a, 1] + wb * mu[b, 1]) / total
    da = np.array([mu[a, 0] - mean[0], mu[a, 1] - mean[1]])
    db = np.array([theta_b - mean[0], mu[b, 1] - mean[1]])
    out = np.empty((2, 2))
    for r in range(2):
        for s in range(2):
            out[r, s] = (
                wa * (cov[a, r, s] + da[r] * da[s]) + wb * (cov[b, r, s] + db[r] * db[s])
            ) / total
    mean[0] -= _TWO_PI * math.floor(mean[0] / _TWO_PI)
    if mean[0] >= _TWO_PI:
        mean[0] = 0.0
    return total, mean, out


@njit()
def _closest_pairs(mu: NDArray, cov: NDArray, size: int, count: int) -> NDArray:
    """The ``count`` closest pairs ``(a, b)``, ``a < b``, closest first, ties in pair order."""
    n_pairs = size * (size - 1) // 2
    pairs = np.empty((n_pairs, 2), dtype=np.int64)
    distance = np.empty(n_pairs)
    p = 0
    for a in range(size):
        for b in range(a + 1, size):
            d0 = _wrapped(mu[b, 0] - mu[a, 0])
            d1 = mu[b, 1] - mu[a, 1]
            s00 = 0.5 * (cov[a, 0, 0] + cov[b, 0, 0])
            s01 = 0.5 * (cov[a, 0, 1] + cov[b, 0, 1])
            s11 = 0.5 * (cov[a, 1, 1] + cov[b, 1, 1])
            det = s00 * s11 - s01 * s01
            distance[p] = (s11 * d0 * d0 - 2.0 * s01 * d0 * d1 + s00 * d1 * d1) / det
            pairs[p, 0], pairs[p, 1] = a, b
            p += 1
    order = np.argsort(distance, kind="mergesort")
    return pairs[order[: min(count, n_pairs)]]


@njit(fastmath={"contract", "nsz", "arcp"}, error_model="numpy")
def _candidate_change(
    scaled: NDArray,
    size: int,
    a: int,
    b: int,
    union: NDArray,
    sw: NDArray,
    density: NDArray,
    log_density: NDArray,
    gains: NDArray,
) -> float:
    r"""The change of :math:`\sum_i w_i \log p_i` when ``union`` replaces components ``a``, ``b``.

    Only observations the pair or its union reaches change their density
    (more than :data:`_UNTOUCHED` of it); there the new one is the kept one
    less the pair's terms plus the union's, and its log ratio to the old is
    :math:`\log(p'_i / p_i)`, in a branch-free loop that compiles to vector
    instructions (:func:`~cliffmap.fit.log_kernel.vector_log`; Numba's
    ``numpy`` error model, so that the division is not checked for zero:
    :math:`p_i > 0`).  Where the subtraction leaves under :data:`_CANCELLED`
    of the density, it is summed anew from the other components, afterwards.
    ``gains`` is scratch of the observations' length.
    """
    n = union.size
    cancelled = 0
    for i in range(n):
        pair = scaled[a, i] + scaled[b, i]
        point = density[i] - pair + union[i]
        touched = pair + union[i] > _UNTOUCHED * density[i]
        exact = point >= _CANCELLED * density[i]
        cancelled += touched and not exact
        ratio = (point if touched and exact else density[i]) / density[i]
        gains[i] = sw[i] * vector_log(ratio)
    change = 0.0
    for i in range(n):
        change += gains[i]
    if cancelled:
        for i in range(n):
            pair = scaled[a, i] + scaled[b, i]
            point = density[i] - pair + union[i]
            if pair + union[i] > _UNTOUCHED * density[i] and point < _CANCELLED * density[i]:
                point = union[i]
                for j in range(size):
                    if j != a and j != b:
                        point += scaled[j, i]
                change += sw[i] * (math.log(point) - log_density[i])
    return change


@njit(fastmath={"contract", "nsz", "arcp"})
def _merge_one(
    location: tuple,
    size: int,
    threshold: float,
    candidates: int,
    z: float,
    max_winding: int,
) -> tuple[int, bool]:
    """Merge one location's components in place while a merge is cheap; (new size, merged?).

    ``location`` is its ``(θ, ρ, weight, π, μ, Σ)`` (:func:`~cliffmap.fit.em_kernel.segment_at`).
    """
    theta, rho, sw, w, mu, cov = location
    n = theta.size
    total_weight = 0.0
    for i in range(n):
        total_weight += sw[i]
    # each observation's terms scaled by its largest, kept between rounds
    peak = np.full(n, -np.inf)
    for j in range(size):
        _peak_terms(theta, rho, _component(w[j], mu[j], cov[j], z, max_winding), peak)
    # component-major: a candidate reads its pair's rows whole
    scaled = np.empty((w.size, n))
    for j in range(size):
        _scaled_terms(theta, rho, _component(w[j], mu[j], cov[j], z, max_winding), peak, scaled[j])
    # each observation's scaled density and its log
    density, log_density, gains = np.empty(n), np.empty(n), np.empty(n)
    current = _mixture_density(scaled, size, sw, peak, density, log_density) / total_weight
    # the unions of the last round's candidates, still valid where neither member merged
    cached = np.full((candidates, 2), -1, dtype=np.int64)
    cached_terms = np.empty((candidates, n))
    fresh = np.full((candidates, 2), -1, dtype=np.int64)
    fresh_terms = np.empty((candidates, n))
    merged = False
    while size > 1:
        best, best_a, best_b, best_rank = -np.inf, -1, -1, -1
        best_w, best_mu, best_cov = 0.0, np.empty(2), np.empty((2, 2))
        for c in range(candidates):
            fresh[c, 0], fresh[c, 1] = -1, -1
        for rank, pair in enumerate(_closest_pairs(mu, cov, size, candidates)):
            a, b = pair[0], pair[1]
            uw, umu, ucov = _union(w, mu, cov, a, b)
            fresh[rank, 0], fresh[rank, 1] = a, b
            union = fresh_terms[rank]
            hit = -1
            for c in range(candidates):
                if cached[c, 0] == a and cached[c, 1] == b:
                    hit = c
            if hit >= 0:
                for i in range(n):
                    union[i] = cached_terms[hit, i]
            else:
                _scaled_terms(theta, rho, _component(uw, umu, ucov, z, max_winding), peak, union)
            change = _candidate_change(scaled, size, a, b, union, sw, density, log_density, gains)
            ll = current + change / total_weight
            if ll > best:
                best, best_a, best_b, best_rank = ll, a, b, rank
                best_w, best_mu, best_cov = uw, umu, ucov
        if not n * (current - best) < threshold:
            break
        last = size - 1
        w[best_a] = best_w
        w[best_b] = w[last]
        w[last] = 0.0
        for r in range(2):
            mu[best_a, r] = best_mu[r]
            mu[best_b, r] = mu[last, r]
            for q in range(2):
                cov[best_a, r, q] = best_cov[r, q]
                cov[best_b, r, q] = cov[last, r, q]
                cov[last, r, q] = 1.0 if r == q else 0.0
        for i in range(n):
            scaled[best_a, i] = fresh_terms[best_rank, i]
            scaled[best_b, i] = scaled[last, i]
        size -= 1
        current = _mixture_density(scaled, size, sw, peak, density, log_density) / total_weight
        merged = True
        # keep this round's unions whose members are unchanged, ``last`` now at ``best_b``
        for c in range(candidates):
            cached[c, 0], cached[c, 1] = -1, -1
        for c in range(candidates):
            p, q = fresh[c, 0], fresh[c, 1]
            if p < 0 or p in (best_a, best_b) or q in (best_a, best_b):
                continue
            p, q = (best_b if p == last else p), (best_b if q == last else q)
            cached[c, 0], cached[c, 1] = min(p, q), max(p, q)
            for i in range(n):
                cached_terms[c, i] = fresh_terms[c, i]
    return size, merged


@njit(parallel=True)
def merge_segments(
    data: tuple,
    mixtures: tuple,
    threshold: NDArray,
    candidates: int,
    z: float,
    max_winding: int,
    threads: int,
) -> NDArray:
    """:func:`_merge_one` at every location, in place; which merged.

    ``data`` and ``mixtures`` are as :func:`~cliffmap.fit.em_kernel.segment_at` takes them;
    locations are dealt round-robin to ``threads`` workers, as in
    :func:`~cliffmap.fit.em_kernel.em_segments`.
    """
    size = mixtures[3]
    merged = np.zeros(size.size, dtype=np.bool_)
    for thread in numba.prange(threads):
        for loc in range(thread, size.size, threads):
            size[loc], merged[loc] = _merge_one(
                segment_at(data, mixtures, loc),
                size[loc],
                threshold[loc],
                candidates,
                z,
                max_winding,
            )
    return merged
