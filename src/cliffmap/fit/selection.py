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
from cliffmap.fit.ridgeline_kernel import ridgeline_unimodal_pairs

__all__ = ["merge_groups", "ridgeline_unimodal_many"]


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
    """:func:`ridgeline_unimodal` of many pairs at once (compiled: :mod:`~.ridgeline_kernel`).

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
    return ridgeline_unimodal_pairs(
        np.ascontiguousarray(weights, dtype=float),
        np.ascontiguousarray(means, dtype=float),
        np.ascontiguousarray(covariances, dtype=float),
        n_alpha,
        swgmm.winding_z(1e-12),
        swgmm.MAX_WINDING,
    )
