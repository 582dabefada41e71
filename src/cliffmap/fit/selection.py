r"""Deciding how many components a location keeps.

Mean shift with Silverman's bandwidth proposes more modes than a flow has:
sampling noise makes bumps.  Two ways to dispose of them:

* **Ridgeline merging** (what the reference code does): two components whose
  two-component mixture is *unimodal* describe one flow; they are replaced by
  their moment-matched union and EM is rerun.  Every critical point of a
  mixture of two Gaussians lies on the ridgeline
  :math:`x^*(\alpha) = [(1-\alpha)\Sigma_1^{-1} + \alpha\Sigma_2^{-1}]^{-1}
  [(1-\alpha)\Sigma_1^{-1}\mu_1 + \alpha\Sigma_2^{-1}\mu_2]`, α ∈ [0, 1]
  (Ray & Lindsay, "The topography of multivariate normal mixtures",
  Ann. Statist. 33(5), 2005, Thm. 1), so the mixture is unimodal exactly when
  its density along that curve has a single maximum.
* **BIC elimination**: drop (merge away) components while the Bayesian
  information criterion :math:`-2\log L + p\log n`, :math:`p = 6J - 1`,
  decreases — the data, not the bandwidth, choose the size of the mixture.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cliffmap import swgmm
from cliffmap.circular import angle_difference, wrap_angle
from cliffmap.fit.em import log_terms, winding_counts

__all__ = ["merge_groups", "ridgeline_unimodal", "ridgeline_unimodal_many"]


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
    log_density = swgmm.logpdf(path, pair_w, means[[i, j]], covariances[[i, j]])
    slope = np.diff(log_density)
    slope = slope[np.abs(slope) > 1e-9 * max(1.0, float(np.abs(log_density).max()))]
    # unimodal: the slope changes sign at most once, from rising to falling
    changes = np.count_nonzero(np.diff(np.sign(slope)) != 0)
    return changes == 0 or (changes == 1 and slope[0] > 0)


def merge_groups(
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    groups: list[list[int]],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""Replace each group of components by its moment-matched union.

    .. math:: \pi = \sum_c \pi_c,\quad \mu = \sum_c \pi_c\mu_c/\pi,\quad
              \Sigma = \sum_c \tfrac{\pi_c}{\pi}\big(\Sigma_c + (\mu_c-\mu)(\mu_c-\mu)^T\big)

    with the θ of every member unwrapped next to the group's first member and
    the result wrapped back to ``[0, 2π)``.  A group of one is kept as is.
    """
    new_w, new_mu, new_cov = [], [], []
    for group in groups:
        first = group[0]
        m = means[group].copy()
        m[:, 0] = m[0, 0] + angle_difference(m[:, 0], means[first, 0])
        w = weights[group]
        total = w.sum()
        mu = (w[:, None] * m).sum(axis=0) / total
        d = m - mu
        cov = np.einsum("c,cij->ij", w / total, covariances[group] + d[:, :, None] * d[:, None, :])
        mu[0] = wrap_angle(mu[0])
        new_w.append(total)
        new_mu.append(mu)
        new_cov.append(cov)
    return np.asarray(new_w), np.asarray(new_mu), np.asarray(new_cov)


def ridgeline_unimodal_many(
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    n_alpha: int = 201,
) -> NDArray[np.bool_]:
    """:func:`ridgeline_unimodal` of many pairs at once.

    Parameters
    ----------
    weights : ndarray, shape (P, 2)
    means : ndarray, shape (P, 2, 2)
    covariances : ndarray, shape (P, 2, 2, 2)
        The two components of each pair.

    Returns
    -------
    ndarray of bool, shape (P,)
    """
    m1, m2 = means[:, 0], means[:, 1].copy()
    m2[:, 0] = m1[:, 0] + angle_difference(m2[:, 0], m1[:, 0])
    p1, p2 = np.linalg.inv(covariances[:, 0]), np.linalg.inv(covariances[:, 1])
    alpha = np.linspace(0.0, 1.0, n_alpha)[None, :, None, None]
    precision = (1 - alpha) * p1[:, None] + alpha * p2[:, None]
    rhs = ((1 - alpha) * p1[:, None]) @ m1[:, None, :, None] + (alpha * p2[:, None]) @ m2[
        :, None, :, None
    ]
    path = np.linalg.solve(precision, rhs)[..., 0].reshape(-1, 2)  # (P * A, 2)
    pair = np.repeat(np.arange(len(weights)), n_alpha)
    with np.errstate(divide="ignore"):
        log_w = np.log(weights / weights.sum(axis=1, keepdims=True))
    n_windings = winding_counts(
        np.sqrt(np.maximum(covariances[:, :, 0, 0].max(axis=1), 0.0)), 1e-12
    )
    log_density = np.empty(len(path))
    for w in np.unique(n_windings):
        rows = np.flatnonzero(n_windings[pair] == w)
        log_joint, _ = log_terms(
            path[rows, 0], path[rows, 1], pair[rows], means, covariances, log_w, int(w)
        )
        log_density[rows] = swgmm.logsumexp(log_joint, axis=(1, 2))
    log_density = log_density.reshape(-1, n_alpha)
    slope = np.diff(log_density, axis=1)
    scale = np.maximum(1.0, np.abs(log_density).max(axis=1, keepdims=True))
    sign = np.where(np.abs(slope) > 1e-9 * scale, np.sign(slope), 0.0)
    # the sign of the last significant slope before each position (0: none yet)
    position = np.arange(sign.shape[1])
    last = np.maximum.accumulate(np.where(sign != 0, position, -1), axis=1)
    before = np.concatenate([np.full((len(sign), 1), -1), last[:, :-1]], axis=1)
    previous = np.where(before >= 0, np.take_along_axis(sign, np.maximum(before, 0), 1), 0.0)
    changes = np.count_nonzero((sign != 0) & (previous != 0) & (sign != previous), axis=1)
    first = np.take_along_axis(sign, np.argmax(sign != 0, axis=1)[:, None], 1)[:, 0]
    return (changes == 0) | ((changes == 1) & (first > 0))
