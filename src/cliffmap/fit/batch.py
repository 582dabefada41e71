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

``"shrinkage"`` (the default)
    Mean shift at a third of Silverman's window proposes the components
    (more than the paper's window finds at a busy location), each started
    as a core and a wider tail (:func:`_cores_and_tails`: people stray from a
    flow more often than one Gaussian says).  EM is the MAP estimate under an
    inverse-Wishart prior on each covariance, :math:`\Sigma_j = (S_j +
    \nu\Psi)/(N_j + \nu)`, with :math:`\Psi = \mathrm{diag}((c\hat\sigma_\theta)^2,
    (c\hat\sigma_\rho)^2)` from the location's own spread (circular standard
    deviation for θ, :math:`c` = ``prior_scale``), and a strength that falls
    with the location's effective sample size :math:`n` (about
    :data:`PER_TRACK` observations per track, :func:`_prior_strength`):
    components fitted to a few people are widened towards everyone's spread,
    a busy location's are left as its data say.  EM runs on every k-th
    observation (a track's neighbouring velocities are nearly equal): first
    on about :data:`COARSE_PER_TRACK` per track, to the tolerance
    :data:`START_TOL`.  Then pairs of components are merged while that lowers
    the BIC (:func:`_merge_down`), so that one flow is not left split into
    near-copies (the paper's toy examples keep their components), EM runs on
    to ``tol`` at every location on about :data:`FIT_PER_TRACK` observations
    per track, and the flows share the density with two
    undirected background components, one moving and one standing, of total
    weight ``background`` (:func:`background_components`).
    Chosen by the log-likelihood of held-out people's velocities
    (``docs/estimator.md``).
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

import numba
import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import angle_difference, wrap_angle
from cliffmap.fit.em import Mixtures, expectation_maximisation_many
from cliffmap.fit.mean_shift import circular_mean_by, mean_shift_many, spread_many, summarise
from cliffmap.fit.merge_kernel import merge_segments
from cliffmap.fit.segments import Segments
from cliffmap.fit.selection import merge_groups, ridgeline_unimodal_many
from cliffmap.swgmm import MAX_WINDING, UNDIRECTED, undirected, winding_z

__all__ = [
    "COARSE_TOL",
    "METHODS",
    "START_TOL",
    "Fit",
    "background_components",
    "compile_merging",
    "fit_many",
    "initial_parameters_many",
]

#: The fitting procedures of :func:`fit_many`.
METHODS = ("shrinkage", "paper")

#: EM tolerance of the paper's merging rounds; the merged mixture is then refined to ``tol``.
COARSE_TOL = 1e-3

#: EM tolerance of the ``"shrinkage"`` fit before its BIC merging; the merged
#: mixtures are then refined to ``tol`` (``docs/estimator.md``, "Where it falls short").
START_TOL = 1e-2

#: Mean-shift window of the ``"shrinkage"`` method, as a fraction of Silverman's.
WINDOW = 1.0 / 3.0

#: The ``"shrinkage"`` fit takes about :data:`FIT_PER_TRACK` observations per
#: track at a location, and at most :data:`MAX_FITTED` of a location
#: (:func:`_strides`); its first, coarse EM (before the BIC merging) every other
#: of those, :data:`COARSE_PER_TRACK` per track; the location's effective sample
#: size, which sets the prior's strength, counts :data:`PER_TRACK` per track.
PER_TRACK = 3
FIT_PER_TRACK = 10
COARSE_PER_TRACK = 5
MAX_FITTED = 20000

#: ``(n0, a, most, least)`` of ``prior_strength="auto"``:
#: ν = min(most, max((n0 / n) ** a, least / n)).
AUTO_PRIOR = (15.0, 3.0, 30.0, 1.0)

#: ``(share, scale)`` of the tail component started beside each core (:func:`_cores_and_tails`).
TAIL = (0.3, 4.0)

#: Pairs of a location's components that each merge tries, closest first (:func:`_merge_down`).
MERGE_CANDIDATES = 5

#: The BIC merging judges a location on at most about this many of its fitted observations.
MERGE_POINTS = 2000

#: Largest correlation of a starting component (:func:`initial_parameters_many`).
MAX_CORRELATION = 0.99


#: Mean-shift modes closer than this many windows are one (both methods).
MERGE_RADIUS = 1.0

#: Shares of ``background`` of the undirected components, moving and standing
#: (:func:`background_components`).
BACKGROUND = (0.5, 0.5)

#: Speed spread of the moving undirected component, in the location's standard
#: deviations of speed (:func:`background_components`).
BACKGROUND_SPREAD = 2.0

#: Speed scale of the standing undirected component (half-normal from 0), in the
#: location's root-mean-square speeds (:func:`background_components`).
STANDING_SPREAD = 0.6

#: Windings of the merge's densities: those beyond hold under 1e-12 of a component's mass.
WINDING_Z = winding_z(1e-12)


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
        The ν used, in pseudo-observations of the sample EM saw (0 for the paper's method).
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
        Track id of each observation: ``"shrinkage"`` counts a location's
        people by them (its thinning and prior strength).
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
    shrink = params["method"] == "shrinkage"
    given = params["bandwidth"]
    if given is None:
        h, labels = mean_shift_many(
            data, scale=WINDOW if shrink else 1.0, merge_radius=MERGE_RADIUS
        )
    else:
        h, labels = mean_shift_many(data, np.asarray(given, float), merge_radius=MERGE_RADIUS)
    start = initial_parameters_many(
        data, labels, h, params["min_cluster_size"], params["min_weight"]
    )
    em = _EM(params, h)
    every = np.arange(n_loc)
    if shrink:
        g = [None] * n_loc if groups is None else groups
        tracks = np.array([_track_count(g[i]) for i in range(n_loc)])
        thinned = _every_kth(data, _strides(data.counts, tracks, FIT_PER_TRACK))
        coarse = _every_kth(data, _strides(data.counts, tracks, COARSE_PER_TRACK))
        n_eff = data.counts / _strides(data.counts, tracks, PER_TRACK)
        # ν per effective observation, as pseudo-observations of the sample EM sees
        strength = _prior_strength(params["prior_strength"], n_eff)
        nu = strength * thinned.counts / n_eff
        mix = _cores_and_tails(start)
        prior_cov = _prior_covariance(data, h, params["prior_scale"])
        coarse_nu = strength * coarse.counts / n_eff
        em(coarse, mix, every, max(params["tol"], START_TOL), coarse_nu, prior_cov)
        # BIC = -2 log L + (6J - 1) log n: a merge lowers it when it costs under 3 log n nats;
        # merges are judged on at most MERGE_POINTS of them: a moment merge is not
        # refitted, so on a large sample its cost would block the merge of two
        # fragments of one Gaussian flow
        judged = _every_kth(thinned, -(-thinned.counts // MERGE_POINTS))
        _merge_down(judged, mix, 3.0 * np.log(judged.counts))
        ll, n_iter = em(thinned, mix, every, params["tol"], nu, prior_cov)
        mix = _with_background(data, mix, h, float(params["background"]))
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
        order = np.lexsort((-w, undirected(cov)))  # flows by weight, then the background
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


def _track_count(groups: NDArray[Any] | None) -> int:
    """How many tracks a location's ``groups`` name (0 without them)."""
    return 0 if groups is None else int(np.unique(np.asarray(groups)).size)


def _strides(
    counts: NDArray[np.int64], tracks: NDArray[np.int64], per_track: int
) -> NDArray[np.int64]:
    """Every how many of each location's observations its fit takes.

    About ``per_track`` observations per track at the location (a track's
    neighbouring velocities are nearly equal: what the fit must learn is how
    far other people stray), and at most :data:`MAX_FITTED` in all; without
    tracks (none or one), only the latter.
    """
    by_tracks = np.where(tracks > 1, counts // np.maximum(tracks * per_track, 1), 1)
    return np.maximum.reduce([np.ones_like(counts), -(-counts // MAX_FITTED), by_tracks])


def _every_kth(data: Segments, stride: NDArray[np.int64]) -> Segments:
    """Every ``stride``-th observation of each segment, in order (:func:`_thinned`)."""
    return _subset(data, _thinned(data, np.ones(data.theta.size, dtype=bool), stride))


def _prior_strength(given: float | str, n_eff: NDArray[np.float64]) -> NDArray[np.float64]:
    r"""ν of each location: ``given``, or for ``"auto"`` :math:`\min(\nu_{max}, \max((n_0/n)^a, m/n))`.

    ``n`` is the location's effective sample size (:data:`PER_TRACK` per track, :func:`_strides`);
    :math:`n_0`, :math:`a`, :math:`\nu_{max}`, :math:`m` are :data:`AUTO_PRIOR`: of the
    curves tried with the background component, the one with the best
    held-out log-likelihood over the five Edinburgh days, ATC, THÖR and
    THÖR-MAGNI together (``docs/estimator.md``): a location seen by a few
    people needs its components widened to everyone's spread, one seen by
    more than about 15 effective observations hardly at all (the background
    takes the strays), but never less than :math:`m` = 1 pseudo-observation in
    all (:math:`\nu n \geq m`): a busy location's small components, fitted to
    a few of its people, are still widened a little.
    """
    if given == "auto":
        n0, power, most, least = AUTO_PRIOR
        return np.minimum(most, np.maximum((n0 / n_eff) ** power, least / n_eff))
    return np.full(n_eff.shape, float(given))


def _cores_and_tails(start: Mixtures) -> Mixtures:
    r"""Each mean-shift component as a core and a tail: the start of the shrinkage EM.

    Component :math:`(\pi, \mu, \Sigma)` becomes :math:`((1-t)\pi, \mu,
    \Sigma)` and :math:`(t\pi, \mu, s\Sigma)`, :math:`(t, s)` =
    :data:`TAIL`: people of one flow stray more often than one Gaussian says,
    and EM keeps a wide component for them where the data want it (the BIC
    merge gives it back where they do not).
    """
    share, scale = TAIL
    size = start.size
    mix = Mixtures.empty(size.size, 2 * start.weights.shape[1])
    j = start.weights.shape[1]
    live = np.arange(j)[None, :] < size[:, None]
    for part, (w, c) in enumerate(((1.0 - share, 1.0), (share, scale))):
        at = np.arange(j) + part * size[:, None]  # tails follow the cores
        rows = np.broadcast_to(np.arange(size.size)[:, None], at.shape)
        mix.weights[rows[live], at[live]] = w * start.weights[live]
        mix.means[rows[live], at[live]] = start.means[live]
        mix.covariances[rows[live], at[live]] = c * start.covariances[live]
    mix.size[:] = 2 * size
    return mix


def _with_background(
    data: Segments, mix: Mixtures, bandwidth: NDArray[np.float64], weight: float
) -> Mixtures:
    r"""Each location's mixture scaled by :math:`1-\epsilon` and joined by the undirected components.

    :func:`background_components` of the location's speeds (the mean-shift
    window is the least speed spread), of total weight :math:`\epsilon` =
    ``weight``: the noise component of model-based clustering (Banfield &
    Raftery, "Model-based Gaussian and non-Gaussian clustering", Biometrics
    49, 1993), on the cylinder.  People a location's flows do not describe
    (stopping, standing, turning, crossing) are then not -∞-unlikely.
    """
    if weight == 0.0:
        return mix
    n_loc, j = mix.weights.shape
    k = len(BACKGROUND)
    out = Mixtures.empty(n_loc, j + k)
    out.weights[:, :j] = (1.0 - weight) * mix.weights
    out.means[:, :j], out.covariances[:, :j] = mix.means, mix.covariances
    total = data.sum(data.weight)
    mean = data.sum(data.weight * data.rho) / total
    square = data.sum(data.weight * data.rho**2) / total
    w, mu, cov = background_components(mean, square, bandwidth[:, 1], weight)
    rows = np.arange(n_loc)[:, None]
    at = mix.size[:, None] + np.arange(k)
    out.weights[rows, at], out.means[rows, at], out.covariances[rows, at] = w, mu, cov
    out.size[:] = mix.size + k
    return out


def background_components(
    mean_speed: NDArray[np.float64],
    mean_square_speed: NDArray[np.float64],
    least_spread: NDArray[np.float64] | float,
    weight: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""The undirected components of locations with these speed moments: weights, means, covariances.

    θ uniform in both (:math:`\sigma_\theta` = :data:`cliffmap.swgmm.UNDIRECTED`),
    each of a share of ``weight`` (:data:`BACKGROUND`):

    * *moving*: ρ Gaussian at the location's mean speed :math:`\bar\rho`, with
      :data:`BACKGROUND_SPREAD` times its standard deviation :math:`s_\rho`;
    * *standing*: ρ half-normal from 0 (a Gaussian at 0, truncated at 0 as
      every component is), of scale :data:`STANDING_SPREAD` times the
      location's root-mean-square speed :math:`\sqrt{\bar\rho^2 + s_\rho^2}`:
      people who stop or stand and whose tracked position jitters, whose
      velocities are slow and point anywhere.

    Neither spread is below ``least_spread``.  Used by the build
    (:func:`_with_background`) and the online update
    (:mod:`cliffmap.use.online`), so that both add the same.

    Returns
    -------
    weights : ndarray, shape (L, 2)
    means : ndarray, shape (L, 2, 2)
    covariances : ndarray, shape (L, 2, 2, 2)
    """
    mean = np.asarray(mean_speed, dtype=float)
    square = np.asarray(mean_square_speed, dtype=float)
    sd = np.sqrt(np.maximum(square - mean**2, 0.0))
    spreads = (BACKGROUND_SPREAD * sd, STANDING_SPREAD * np.sqrt(square))
    centres = (mean, np.zeros_like(mean))
    n_loc, k = mean.size, len(BACKGROUND)
    weights = np.broadcast_to(weight * np.asarray(BACKGROUND), (n_loc, k)).copy()
    means = np.zeros((n_loc, k, 2))
    covariances = np.zeros((n_loc, k, 2, 2))
    covariances[:, :, 0, 0] = UNDIRECTED**2
    for b in range(k):
        means[:, b, 1] = centres[b]
        covariances[:, b, 1, 1] = np.maximum(spreads[b], least_spread) ** 2
    return weights, means, covariances


def _prior_covariance(
    data: Segments, bandwidth: NDArray[np.float64], scale: float
) -> NDArray[np.float64]:
    r"""Ψ of each location: ``diag((c σ̂θ)², (c σ̂ρ)²)``, never narrower than the window."""
    spread = np.maximum(scale * spread_many(data), bandwidth)
    cov = np.zeros((spread.shape[0], 2, 2))
    cov[:, 0, 0], cov[:, 1, 1] = spread[:, 0] ** 2, spread[:, 1] ** 2
    return cov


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
    # a cluster of two points (or of points on a line) is singular: its
    # correlation is capped so that EM starts from a density
    bound = MAX_CORRELATION * np.sqrt(cov[:, 0, 0] * cov[:, 1, 1])
    cov[:, 0, 1] = cov[:, 1, 0] = np.clip(cov[:, 0, 1], -bound, bound)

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


def _merge_down(data: Segments, mix: Mixtures, threshold: NDArray[np.float64]) -> NDArray[np.int64]:
    """Merge pairs of each location's components while a merge costs less than ``threshold``.

    Each merge is, among the location's :data:`MERGE_CANDIDATES` closest
    pairs (Mahalanobis distance under their mean covariance), the one whose
    moment-matched union (not refitted) keeps the truncated log-likelihood
    of ``data`` highest; it is made, in place, when it lowers the sum of the
    location's log-densities by less than its ``threshold`` (nats)
    (:func:`cliffmap.fit.merge_kernel.merge_segments`; the NumPy version is
    ``tests/oracles.py``'s ``merge_down``).  Trying more than the closest
    pair matters: a core and its own tail (:func:`_cores_and_tails`) are the
    closest and may be worth keeping apart while two fragments of one flow
    are not.  Returns the locations that merged.
    """
    merged = merge_segments(
        data.arrays(),
        mix.arrays(),
        np.ascontiguousarray(threshold, dtype=float),
        MERGE_CANDIDATES,
        WINDING_Z,
        MAX_WINDING,
        numba.get_num_threads(),
    )
    return np.flatnonzero(merged)


def compile_merging() -> None:
    """Run the BIC merging (:func:`_merge_down`) once on two components: Numba compiles and caches it.

    The first build compiles it in one process while a helper process
    compiles the mean shift and EM (:func:`cliffmap.build.driver._compile`).
    """
    data = Segments.concatenate([np.array([1.0, 1.1, 2.0, 2.1])], [np.ones(4)], [np.ones(4)])
    mix = Mixtures.empty(1, 2)
    mix.weights[0] = 0.5
    mix.means[0] = [[1.05, 1.0], [2.05, 1.0]]
    mix.covariances[0] = 0.01 * np.eye(2)
    mix.size[0] = 2
    _merge_down(data, mix, np.zeros(1))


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
