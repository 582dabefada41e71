r"""The one fitting path: every location of a batch, Mean Shift then EM, in compiled loops.

:class:`~cliffmap.fit.SWGMM` (one location) and the map build (every location
of a batch of tiles) both call :func:`fit_many`.  Every stage runs on all
locations together, on flat arrays with one segment per location
(:class:`~cliffmap.fit.segments.Segments`): mean shift
(:func:`~cliffmap.fit.mean_shift.mean_shift_many`), the initial parameters of
the mean-shift clusters (:func:`initial_parameters_many`), EM
(:func:`~cliffmap.fit.em.expectation_maximisation_many`) and, for the paper's
procedure, the ridgeline merging.  Nothing mixes locations, so a location's
mixture depends neither on its batch nor on the number of threads.

Two methods (``params["method"]``):

``"cv"`` (the default)
    Mean shift at half Silverman's window proposes the components (more than
    the paper's window finds at a busy location); EM is the MAP estimate under
    an inverse-Wishart prior on each covariance, :math:`\Sigma_j = (S_j +
    \nu\Psi)/(N_j + \nu)`, with :math:`\Psi = \mathrm{diag}((c\hat\sigma_\theta)^2,
    (c\hat\sigma_\rho)^2)` from the location's own spread (circular standard
    deviation for θ, :math:`c` = ``prior_scale``); and the prior's strength ν is
    chosen per location from ``prior_strengths`` by 2-fold cross-validation
    *by track*: fit on one half of the location's tracks, score the other
    half's velocities under the truncated density (:mod:`cliffmap.swgmm`), and
    keep the ν of the higher held-out log-likelihood.  The shrinkage keeps a
    component fitted to a few people from being narrower than other people's
    velocities are; cross-validation lets a precise, busy flow keep it weak.
    Observations without a track (``groups`` None, or one group) are split
    into alternate blocks of consecutive rows (a time series).  The
    cross-validation fits see every k-th observation of their fold (about
    :data:`CV_PER_TRACK` per track: a track's neighbouring velocities are
    nearly equal) for at most :data:`CV_MAX_ITER` iterations; the full fit,
    started from the chosen fold's mixture, uses k·ν, the same strength per
    sampled observation.  Finally the closest pair of components is merged
    while that lowers the BIC with the effective sample size n / k
    (:func:`_merge_by_bic`), so that the weak prior does not leave one flow
    split into near-copies (the paper's toy examples keep their components).
``"paper"``
    Paper Sec. III-A: Silverman's window, maximum-likelihood EM, then pairs of
    components whose mixture is unimodal along their ridgeline are merged and
    EM rerun, as the reference code does.

Locations with more than ``max_points`` observations are fitted by EM on a
summary (weighted cell means on cells of a quarter of the window,
:func:`~cliffmap.fit.mean_shift.summarise`), which keeps time and memory
linear.  Measured on held-out people: ``docs/estimator.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import angle_difference, wrap_angle
from cliffmap.fit.em import Mixtures, expectation_maximisation_many
from cliffmap.fit.mean_shift import circular_mean_by, mean_shift_many, spread_many, summarise
from cliffmap.fit.segments import Segments
from cliffmap.fit.selection import merge_groups, ridgeline_unimodal_many
from cliffmap.swgmm import log_speed_mass

__all__ = ["COARSE_TOL", "METHODS", "Fit", "fit_many", "initial_parameters_many"]

#: The fitting procedures of :func:`fit_many`.
METHODS = ("cv", "paper")

#: EM tolerance while components are being chosen (merged, or the prior's
#: strength cross-validated); the chosen mixture is then refined to ``tol``.
COARSE_TOL = 1e-3

#: Mean-shift window of the ``"cv"`` method, as a fraction of Silverman's.
CV_WINDOW = 0.5

#: A cross-validation fit of ``"cv"`` sees about this many observations per
#: track at a location, and at most :data:`CV_POINTS` of a location.
CV_PER_TRACK = 3
CV_POINTS = 1000

#: Without track ids, cross-validation folds alternate blocks of consecutive rows, this many.
CV_BLOCKS = 20

#: Most EM iterations of a cross-validation fit: enough to rank the strengths.
CV_MAX_ITER = 8

#: Mean-shift modes closer than this many windows are one (both methods).
MERGE_RADIUS = 1.0


@dataclass(frozen=True)
class Fit:
    """One location's fitted mixture and how it was obtained.

    Attributes
    ----------
    weights : ndarray, shape (J,)
        Mixing factors, decreasing.
    means : ndarray, shape (J, 2)
        (θ in ``[0, 2π)``, ρ).
    covariances : ndarray, shape (J, 2, 2)
    bandwidth : ndarray, shape (2,)
        Mean-shift window (h_θ, h_ρ).
    log_likelihood : float
        Mean log-likelihood of the fitted (untruncated) mixture on the data EM saw.
    n_iter : int
        EM iterations of the final refinement.
    converged : bool
        Whether that refinement met ``tol`` before ``max_iter``.
    prior_strength : float
        The ν chosen (0 for the paper's method).
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    covariances: NDArray[np.float64]
    bandwidth: NDArray[np.float64]
    log_likelihood: float
    n_iter: int
    converged: bool
    prior_strength: float


def fit_many(
    samples: list[NDArray[np.float64]],
    params: dict[str, Any],
    groups: list[NDArray[Any] | None] | None = None,
    sample_weight: list[NDArray[np.float64]] | None = None,
) -> list[Fit]:
    """Fit one SWGMM per array of (θ, ρ) samples.

    Parameters
    ----------
    samples : list of ndarray, shape (n_l, 2)
        Observations of each location, ``n_l >= 2``, finite, ρ > 0.
    params : dict
        Validated :class:`~cliffmap.fit.SWGMM` parameters (all of them).
    groups : list of (ndarray, shape (n_l,), or None), optional
        Track id of each observation, for the cross-validation of ``"cv"``.
    sample_weight : list of ndarray, shape (n_l,), optional
        Positive weight (count) of each observation.

    Returns
    -------
    list of Fit
    """
    n_loc = len(samples)
    if n_loc == 0:
        return []
    weight = sample_weight or [np.ones(len(X)) for X in samples]
    data = Segments.concatenate(
        [wrap_angle(np.asarray(X[:, 0], dtype=float)) for X in samples],
        [np.asarray(X[:, 1], dtype=float) for X in samples],
        [np.asarray(w, dtype=float) for w in weight],
    )
    cv = params["method"] == "cv"
    given = params["bandwidth"]
    if given is None:
        h, labels = mean_shift_many(data, scale=CV_WINDOW if cv else 1.0, merge_radius=MERGE_RADIUS)
    else:
        h, labels = mean_shift_many(data, np.asarray(given, float), merge_radius=MERGE_RADIUS)
    start = initial_parameters_many(
        data, labels, h, params["min_cluster_size"], params["min_weight"]
    )
    em = _EM(params, h)
    every = np.arange(n_loc)
    if cv:
        prior_cov = _prior_covariance(data, h, params["prior_scale"])
        strengths = np.asarray(params["prior_strengths"], dtype=float)
        g = [None] * n_loc if groups is None else groups
        folds, strides = zip(*(_cv_split(len(X), g[i]) for i, X in enumerate(samples)), strict=True)
        stride = np.array(strides)
        nu, mix = _cross_validate(data, list(folds), stride, start, em, strengths, prior_cov)
        nu = nu * stride  # the same strength per thinned observation on all the data
        ll, n_iter = em(data, mix, every, params["tol"], nu, prior_cov)
        every_kth = _subset(data, _thinned(data, np.ones(data.theta.size, dtype=bool), stride))
        merged = _merge_by_bic(every_kth, mix, every_kth.sum(every_kth.weight))
        if merged.size:
            ll[merged], n_iter[merged] = em(data, mix, merged, params["tol"], nu, prior_cov)
    else:
        nu = np.zeros(n_loc)
        mix = start.copy()
        em(data, mix, every, max(params["tol"], COARSE_TOL))
        changed = every
        while changed.size:
            changed = _merge_unimodal_round(mix, changed)
            if changed.size:
                em(data, mix, changed, max(params["tol"], COARSE_TOL))
        ll, n_iter = em(data, mix, every, params["tol"])
    out = []
    for i in every:
        w, mu, cov = mix.get(i)
        order = np.argsort(-w, kind="stable")
        out.append(
            Fit(
                w[order],
                mu[order],
                cov[order],
                h[i],
                float(ll[i]),
                int(n_iter[i]),
                bool(n_iter[i] < params["max_iter"]),
                float(nu[i]),
            )
        )
    return out


class _EM:
    """EM at some locations with the estimator's settings, on summaries where data are many."""

    def __init__(self, params: dict[str, Any], bandwidth: NDArray[np.float64]) -> None:
        self.params = params
        self.bandwidth = bandwidth

    def summary(self, data: Segments) -> Segments:
        """``data`` with every segment above ``max_points`` replaced by its cell means."""
        counts = data.counts
        if counts.max() <= self.params["max_points"]:
            return data
        parts: tuple[list[NDArray], list[NDArray], list[NDArray]] = ([], [], [])
        for i, (s, e) in enumerate(zip(data.starts[:-1], data.starts[1:], strict=True)):
            t, r, w = data.theta[s:e], data.rho[s:e], data.weight[s:e]
            if e - s > self.params["max_points"]:
                _, t, r, w = summarise(t, r, w, 0.25 * self.bandwidth[i])
            for part, values in zip(parts, (t, r, w), strict=True):
                part.append(values)
        return Segments.concatenate(*parts)

    def __call__(
        self,
        data: Segments,
        mix: Mixtures,
        locations: NDArray[np.int64],
        tol: float,
        prior_dof: NDArray[np.float64] | None = None,
        prior_cov: NDArray[np.float64] | None = None,
        max_iter: int | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        p = self.params
        return expectation_maximisation_many(
            self.summary(data),
            mix,
            locations,
            max_iter=p["max_iter"] if max_iter is None else max_iter,
            tol=tol,
            reg_covar=p["reg_covar"],
            min_weight=p["min_weight"],
            prior_dof=None if prior_dof is None else prior_dof[locations],
            prior_cov=None if prior_cov is None else prior_cov[locations],
        )


def _cv_split(n: int, groups: NDArray[Any] | None) -> tuple[NDArray[np.bool_], int]:
    """Which observations form the second fold, and every how many a fold's fit takes.

    The folds: half the tracks (by a hash of their rank) when there are
    tracks; else every other of :data:`CV_BLOCKS` blocks of consecutive rows:
    neighbours in a time series stay together, and rows sorted by anything
    still fall in both folds.  The stride: about :data:`CV_PER_TRACK`
    observations per track at the location, at most :data:`CV_POINTS` in
    all; without tracks, only the latter.
    """
    stride = max(1, -(-n // CV_POINTS))
    if groups is not None:
        _, code = np.unique(np.asarray(groups), return_inverse=True)
        tracks = int(code.max()) + 1
        if tracks > 1:
            stride = max(stride, n // (tracks * CV_PER_TRACK))
            # Fibonacci hashing of the track's rank: ids given out alternately
            # (one flow even, the other odd) still fall in both folds
            hashed = (code.astype(np.uint64) + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
            fold = (hashed >> np.uint64(63)).astype(bool)
            if fold.any() and not fold.all():
                return fold, stride
    return (np.arange(n) * min(CV_BLOCKS, n) // n) % 2 == 1, stride


def _prior_covariance(
    data: Segments, bandwidth: NDArray[np.float64], scale: float
) -> NDArray[np.float64]:
    r"""Ψ of each location: ``diag((c σ̂θ)², (c σ̂ρ)²)``, never narrower than the window."""
    spread = np.maximum(scale * spread_many(data), bandwidth)
    cov = np.zeros((spread.shape[0], 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = spread[:, 0] ** 2, spread[:, 1] ** 2
    return cov


def _cross_validate(
    data: Segments,
    second: list[NDArray[np.bool_]],
    stride: NDArray[np.int64],
    start: Mixtures,
    em: _EM,
    strengths: NDArray[np.float64],
    prior_cov: NDArray[np.float64],
) -> tuple[NDArray[np.float64], Mixtures]:
    """The prior strength of each location with the best 2-fold held-out log-likelihood.

    Each fold's EM sees every ``stride``-th of its observations, in order:
    neighbouring observations of one track are nearly equal, and what is
    being chosen is how far other tracks stray; it is scored on every
    ``stride``-th held-out observation.  Also returns, per location,
    the first fold's mixture of the chosen strength: the final EM starts there.
    """
    n_loc = data.counts.size
    every = np.arange(n_loc)
    in_second = np.concatenate(second)
    score = np.zeros((strengths.size, n_loc))
    first_fold: list[Mixtures] = []
    for held_out in (True, False):
        keep = in_second != held_out
        train = _subset(data, keep & _thinned(data, keep, stride))
        test = _subset(data, ~keep & _thinned(data, ~keep, stride))
        for k, nu in enumerate(strengths):
            mix = start.copy()
            em(train, mix, every, COARSE_TOL, np.full(n_loc, nu), prior_cov, CV_MAX_ITER)
            score[k] += truncated_log_likelihood(test, mix) * test.sum(test.weight)
            if held_out:
                first_fold.append(mix)
    best = np.argmax(score, axis=0)
    warm = start.copy()
    for k, mix in enumerate(first_fold):
        at = np.flatnonzero(best == k)
        warm.weights[at], warm.means[at] = mix.weights[at], mix.means[at]
        warm.covariances[at], warm.size[at] = mix.covariances[at], mix.size[at]
    return strengths[best], warm


def _thinned(
    data: Segments, keep: NDArray[np.bool_], stride: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """Every ``stride``-th of the ``keep`` observations of each segment, in order."""
    location = data.location
    count = np.bincount(location[keep], minlength=data.counts.size)
    rank = np.cumsum(keep) - 1
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    return (rank - first[location]) % stride[location] == 0


def _subset(data: Segments, keep: NDArray[np.bool_]) -> Segments:
    """The observations ``keep`` of every segment (each keeps at least one)."""
    location = data.location[keep]
    starts = np.searchsorted(location, np.arange(data.counts.size + 1))
    return Segments(data.theta[keep], data.rho[keep], data.weight[keep], starts)


def truncated_log_likelihood(data: Segments, mix: Mixtures) -> NDArray[np.float64]:
    r"""Mean log-density of each segment under its mixture truncated to ρ ≥ 0.

    :math:`\log\sum_j \pi_j f_j / \Phi_j = \log\sum_j \pi'_j f_j + \log Z` with
    :math:`\Phi_j = \Phi(\mu_{j\rho}/\sigma_{j\rho})`, :math:`Z = \sum_j\pi_j/\Phi_j`
    and :math:`\pi'_j = \pi_j/(\Phi_j Z)`: the compiled E-step on the reweighted
    mixture (:func:`~cliffmap.fit.em.expectation_maximisation_many` with
    ``max_iter=0``), plus :math:`\log Z`.
    """
    scored = mix.copy()
    live = np.arange(scored.weights.shape[1])[None, :] < scored.size[:, None]
    # padding has identity covariances, so its (unused) mass is finite
    inverse_mass = np.where(live, np.exp(-log_speed_mass(scored.means, scored.covariances)), 0.0)
    scaled = scored.weights * inverse_mass
    log_z = np.log(scaled.sum(axis=1))
    scored.weights[:] = scaled / np.exp(log_z)[:, None]
    ll, _ = expectation_maximisation_many(
        data, scored, np.arange(scored.size.size), max_iter=0, min_weight=0.0, min_count=0.0
    )
    return ll + log_z


def initial_parameters_many(
    data: Segments,
    labels: NDArray[np.int64],
    bandwidth: NDArray[np.float64],
    min_cluster_size: float,
    min_weight: float,
) -> Mixtures:
    """Maximum-likelihood weight, mean and covariance of each mean-shift cluster, every location.

    Clusters with fewer than ``min_cluster_size`` (weighted) members, or less
    than ``min_weight`` of the location's total, are pruned (their members go
    to no component; EM reassigns them), keeping at least the largest.  A
    covariance is never narrower than the mean-shift window (``diag(h²)`` is
    its floor), so that a cluster of identical points still starts EM
    well-posed.
    """
    location = data.location
    _, cluster = np.unique(location * (labels.max() + 1) + labels, return_inverse=True)
    cluster_loc = np.zeros(cluster.max() + 1, dtype=np.int64)
    cluster_loc[cluster] = location
    w = data.weight
    sizes = np.bincount(cluster, weights=w)
    total = np.bincount(cluster_loc, weights=sizes)
    kept = (sizes >= min_cluster_size) & (sizes >= min_weight * total[cluster_loc])
    none = np.flatnonzero(np.bincount(cluster_loc, weights=kept.astype(float)) == 0)
    if none.size:
        # the largest cluster (the first of equals) of each location that keeps none
        order = np.lexsort((np.arange(sizes.size), -sizes, cluster_loc))
        firsts = order[np.searchsorted(cluster_loc[order], none)]
        kept[firsts] = True
    mu_theta = circular_mean_by(data.theta, w, cluster, sizes)
    mu_rho = np.bincount(cluster, weights=w * data.rho) / sizes
    d_theta = angle_difference(data.theta, mu_theta[cluster])
    d_rho = data.rho - mu_rho[cluster]
    cov = np.empty((sizes.size, 2, 2))
    cov[:, 0, 0] = np.bincount(cluster, weights=w * d_theta * d_theta) / sizes
    cov[:, 0, 1] = cov[:, 1, 0] = np.bincount(cluster, weights=w * d_theta * d_rho) / sizes
    cov[:, 1, 1] = np.bincount(cluster, weights=w * d_rho * d_rho) / sizes
    floor = bandwidth[cluster_loc] ** 2
    for a in (0, 1):
        cov[:, a, a] += np.maximum(floor[:, a] - cov[:, a, a], 0.0)

    index = np.flatnonzero(kept)
    owner = cluster_loc[index]
    size = np.bincount(owner, minlength=len(total))
    rank = np.arange(index.size) - np.searchsorted(owner, owner)
    mix = Mixtures.empty(len(total), int(size.max()))
    mix.size[:] = size
    mix.weights[owner, rank] = sizes[index] / np.bincount(owner, weights=sizes[index])[owner]
    mix.means[owner, rank] = np.column_stack([mu_theta[index], mu_rho[index]])
    mix.covariances[owner, rank] = cov[index]
    return mix


def _merge_by_bic(data: Segments, mix: Mixtures, n: NDArray[np.float64]) -> NDArray[np.int64]:
    r"""Merge each location's closest pair of components while that lowers its BIC, in place.

    :math:`\mathrm{BIC} = -2 n\bar\ell + (6J - 1)\log n` with :math:`\bar\ell`
    the mean log-density of the location's observations under the truncated
    mixture and ``n`` its effective sample size (observations over the
    cross-validation stride: a track's near-equal velocities count as a
    few); the pair is the closest by Mahalanobis distance under their mean
    covariance, merged by moments (:func:`_merge_pairs`) and not refitted, so a
    merge accepted here is one a refit would accept too.  A weak prior lets EM
    split one flow into near-copies that predict other people as well as the
    flow does; this gives the flow back, and leaves distinct flows apart (the
    paper's toy examples, ``tests/test_fit.py``).  Returns the locations that
    merged.
    """
    log_n = np.log(n)
    bic = -2.0 * n * truncated_log_likelihood(data, mix) + (6 * mix.size - 1) * log_n
    merged = np.zeros(n.size, dtype=bool)
    active = np.flatnonzero(mix.size > 1)
    while active.size:
        trial = mix.take(active)
        _merge_pairs(trial, *_closest_pairs(trial))
        ll = truncated_log_likelihood(data.take(active)[0], trial)
        new = -2.0 * n[active] * ll + (6 * trial.size - 1) * log_n[active]
        better = new < bic[active]
        mix.put(active[better], trial.take(np.flatnonzero(better)))
        bic[active[better]] = new[better]
        merged[active[better]] = True
        active = active[better & (trial.size > 1)]
    return np.flatnonzero(merged)


def _pairs_by_distance(
    mix: Mixtures, locations: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Every pair ``(i, j)``, ``i < j``, of live components of ``locations``, closest first.

    Returned as ``(location, i, j)`` sorted by location, then by the Mahalanobis
    distance between the two means under the pair's mean covariance (θ
    wrapped), ties in ``(i, j)`` order.
    """
    i, j = np.triu_indices(mix.weights.shape[1], 1)
    loc = np.repeat(locations, i.size)
    i, j = np.tile(i, locations.size), np.tile(j, locations.size)
    real = j < mix.size[loc]
    loc, i, j = loc[real], i[real], j[real]
    mi, mj = mix.means[loc, i], mix.means[loc, j]
    d = np.column_stack([angle_difference(mj[:, 0], mi[:, 0]), mj[:, 1] - mi[:, 1]])
    mean_cov = 0.5 * (mix.covariances[loc, i] + mix.covariances[loc, j])
    distance = np.einsum("pi,pi->p", d, np.linalg.solve(mean_cov, d[..., None])[..., 0])
    order = np.lexsort((j, i, distance, loc))
    return loc[order], i[order], j[order]


def _closest_pairs(mix: Mixtures) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each location's closest pair ``(a, b)`` (:func:`_pairs_by_distance`).

    Every location must have at least two components.
    """
    every = np.arange(mix.size.size)
    loc, i, j = _pairs_by_distance(mix, every)
    first = np.searchsorted(loc, every)
    return i[first], j[first]


def _merge_pairs(mix: Mixtures, a: NDArray[np.int64], b: NDArray[np.int64]) -> None:
    r"""Replace components ``a`` and ``b`` of every location by their moment-matched union.

    :math:`\pi = \pi_a + \pi_b`, :math:`\mu = (\pi_a\mu_a + \pi_b\mu_b)/\pi` with
    :math:`\theta_b` unwrapped next to :math:`\theta_a`, :math:`\Sigma = \sum_c
    \tfrac{\pi_c}{\pi}(\Sigma_c + (\mu_c - \mu)(\mu_c - \mu)^T)` (as
    :func:`~cliffmap.fit.selection.merge_groups`); the union takes ``a``'s
    place and the last component ``b``'s.
    """
    k = np.arange(mix.size.size)
    wa, wb = mix.weights[k, a], mix.weights[k, b]
    ma, mb = mix.means[k, a].copy(), mix.means[k, b].copy()
    mb[:, 0] = ma[:, 0] + angle_difference(mb[:, 0], ma[:, 0])
    w = wa + wb
    mu = (wa[:, None] * ma + wb[:, None] * mb) / w[:, None]
    da, db = ma - mu, mb - mu
    cov = (
        wa[:, None, None] * (mix.covariances[k, a] + da[:, :, None] * da[:, None, :])
        + wb[:, None, None] * (mix.covariances[k, b] + db[:, :, None] * db[:, None, :])
    ) / w[:, None, None]
    mu[:, 0] = wrap_angle(mu[:, 0])
    mix.weights[k, a], mix.means[k, a], mix.covariances[k, a] = w, mu, cov
    last = mix.size - 1
    mix.weights[k, b], mix.means[k, b] = mix.weights[k, last], mix.means[k, last]
    mix.covariances[k, b] = mix.covariances[k, last]
    mix.weights[k, last], mix.covariances[k, last] = 0.0, np.eye(2)
    mix.size -= 1


def _merge_unimodal_round(mix: Mixtures, locations: NDArray[np.int64]) -> NDArray[np.int64]:
    """One round of ridgeline merging at every location (paper's method).

    Pairs closest first (Mahalanobis distance under the mean covariance);
    each location merges a set of disjoint unimodal pairs into their
    moment-matched unions.  Returns the locations that merged something.
    """
    loc, i, j = _pairs_by_distance(mix, locations)
    if loc.size == 0:
        return loc
    unimodal = ridgeline_unimodal_many(
        np.column_stack([mix.weights[loc, i], mix.weights[loc, j]]),
        np.stack([mix.means[loc, i], mix.means[loc, j]], axis=1),
        np.stack([mix.covariances[loc, i], mix.covariances[loc, j]], axis=1),
    )
    chosen: dict[int, list[list[int]]] = {}
    used: set[tuple[int, int]] = set()
    for pair in np.flatnonzero(unimodal):
        at, a, b = int(loc[pair]), int(i[pair]), int(j[pair])
        if (at, a) in used or (at, b) in used:
            continue
        chosen.setdefault(at, []).append([a, b])
        used.update(((at, a), (at, b)))
    for at, groups in chosen.items():
        singles = [[k] for k in range(mix.size[at]) if (at, k) not in used]
        mix.set(at, *merge_groups(*mix.get(at), groups + singles))
    return np.array(sorted(chosen), dtype=np.int64)
