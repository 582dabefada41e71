"""Fitting many locations at once: :meth:`SWGMM.fit` batched over the locations of a tile.

A day of pedestrian data has hundreds of locations of a few hundred
observations each; fitted one by one, the time goes to the overhead of
numpy calls on small arrays (paper: ~8 s per location; per-location NumPy:
~14 ms).  Here every stage runs on all locations of a batch together, on
flat arrays with one segment per location (:class:`~cliffmap.fit.segments.Segments`):
mean shift (:func:`~cliffmap.fit.mean_shift.mean_shift_many`), the
initial parameters of the mean-shift clusters, EM
(:func:`~cliffmap.fit.em.expectation_maximisation_many`) and the ridgeline
merging (:func:`~cliffmap.fit.selection.ridgeline_unimodal_many`).  Each
location follows the same steps, tests and tolerances as
:meth:`SWGMM.fit`, which stays the reference; and since nothing mixes
locations, a location's mixture does not depend on the batch it is in.

``selection="bic"`` and locations with more than ``max_points``
observations (EM on a summary) are fitted one by one with :class:`SWGMM`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import angle_difference, wrap_angle
from cliffmap.fit.em import Mixtures, expectation_maximisation_many
from cliffmap.fit.estimator import COARSE_TOL, SWGMM
from cliffmap.fit.mean_shift import circular_mean_by, mean_shift_many
from cliffmap.fit.segments import Segments
from cliffmap.fit.selection import merge_groups, ridgeline_unimodal_many

__all__ = ["fit_many", "initial_parameters_many"]

_Mixture = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def fit_many(samples: list[NDArray[np.float64]], params: dict[str, Any]) -> list[_Mixture]:
    """Fit one SWGMM per array of (θ, ρ) samples; what ``SWGMM(**params).fit`` gives each.

    Parameters
    ----------
    samples : list of ndarray, shape (n_l, 2)
        Observations of each location, ``n_l >= 2``, finite.
    params : dict
        :class:`SWGMM` parameters.

    Returns
    -------
    list of (weights, means, covariances)
        Components sorted by decreasing weight, as ``SWGMM.weights_`` etc.
    """
    p = SWGMM(**params).get_params()
    out: list[_Mixture | None] = [None] * len(samples)
    batched = [
        i
        for i, X in enumerate(samples)
        if p["selection"] in ("ridgeline", "none") and len(X) <= p["max_points"]
    ]
    for i in sorted(set(range(len(samples))) - set(batched)):
        model = SWGMM(**params).fit(samples[i])
        out[i] = (model.weights_, model.means_, model.covariances_)
    if batched:
        for i, mixture in zip(batched, _fit_batch([samples[i] for i in batched], p), strict=True):
            out[i] = mixture
    return out  # type: ignore[return-value]


def _fit_batch(samples: list[NDArray[np.float64]], p: dict[str, Any]) -> list[_Mixture]:
    """Mean shift, initial parameters, EM and selection of :meth:`SWGMM.fit`, batched."""
    data = Segments.concatenate(
        [wrap_angle(np.asarray(X[:, 0], dtype=float)) for X in samples],
        [np.asarray(X[:, 1], dtype=float) for X in samples],
        [np.ones(len(X)) for X in samples],
    )
    bandwidth = None if p["bandwidth"] is None else np.asarray(p["bandwidth"], dtype=float)
    h, labels = mean_shift_many(data, bandwidth, merge_radius=p["merge_radius"])
    mix = initial_parameters_many(data, labels, h, p["min_cluster_size"], p["min_weight"])
    every = np.arange(len(samples))

    def em(locations: NDArray[np.int64], tol: float) -> None:
        expectation_maximisation_many(
            data,
            mix,
            locations,
            max_iter=p["max_iter"],
            tol=tol,
            reg_covar=p["reg_covar"],
            min_weight=p["min_weight"],
        )

    if p["selection"] == "ridgeline":
        coarse = max(p["tol"], COARSE_TOL)
        em(every, coarse)
        changed = every
        while changed.size:
            changed = _merge_unimodal_round(mix, changed)
            if changed.size:
                em(changed, coarse)
    em(every, p["tol"])
    out = []
    for i in every:
        w, mu, cov = mix.get(i)
        order = np.argsort(-w, kind="stable")
        out.append((w[order], mu[order], cov[order]))
    return out


def initial_parameters_many(
    data: Segments,
    labels: NDArray[np.int64],
    bandwidth: NDArray[np.float64],
    min_cluster_size: float,
    min_weight: float,
) -> Mixtures:
    """:func:`~cliffmap.fit.estimator.initial_parameters` of every location at once.

    The weight, circular/arithmetic mean and covariance of each kept
    mean-shift cluster, the covariance floored at ``diag(h²)``.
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


def _merge_unimodal_round(mix: Mixtures, locations: NDArray[np.int64]) -> NDArray[np.int64]:
    """One round of :func:`~cliffmap.fit.estimator._merge_unimodal` at every location.

    Pairs closest first (Mahalanobis distance under the mean covariance);
    each location merges a set of disjoint unimodal pairs into their
    moment-matched unions.  Returns the locations that merged something.
    """
    n_comp = mix.weights.shape[1]
    i, j = np.triu_indices(n_comp, 1)
    loc = np.repeat(locations, i.size)
    i, j = np.tile(i, locations.size), np.tile(j, locations.size)
    real = j < mix.size[loc]
    loc, i, j = loc[real], i[real], j[real]
    if loc.size == 0:
        return loc
    mi, mj = mix.means[loc, i], mix.means[loc, j]
    d = np.column_stack([angle_difference(mj[:, 0], mi[:, 0]), mj[:, 1] - mi[:, 1]])
    mean_cov = 0.5 * (mix.covariances[loc, i] + mix.covariances[loc, j])
    distance = np.einsum("pi,pi->p", d, np.linalg.solve(mean_cov, d[..., None])[..., 0])
    order = np.lexsort((j, i, distance, loc))
    loc, i, j = loc[order], i[order], j[order]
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
