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

__all__ = ["merge_pair", "ridgeline_unimodal"]


def _unwrapped_pair(
    means: NDArray[np.float64], i: int, j: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Means of components i and j with j's θ moved next to i's."""
    m1 = means[i].copy()
    m2 = means[j].copy()
    m2[0] = m1[0] + angle_difference(m2[0], m1[0])
    return m1, m2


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
    m1, m2 = _unwrapped_pair(means, i, j)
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


def merge_pair(
    weights: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    i: int,
    j: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""Replace components ``i`` and ``j`` by the moment-matched union.

    .. math:: \pi = \pi_i + \pi_j,\quad \mu = (\pi_i\mu_i + \pi_j\mu_j)/\pi,\quad
              \Sigma = \sum_{c\in\{i,j\}} \tfrac{\pi_c}{\pi}\big(\Sigma_c + (\mu_c-\mu)(\mu_c-\mu)^T\big)

    with θ of ``j`` unwrapped next to ``i`` and the result wrapped back.
    """
    m1, m2 = _unwrapped_pair(means, i, j)
    w = weights[i] + weights[j]
    a, b = weights[i] / w, weights[j] / w
    mu = a * m1 + b * m2
    d1, d2 = m1 - mu, m2 - mu
    cov = a * (covariances[i] + np.outer(d1, d1)) + b * (covariances[j] + np.outer(d2, d2))
    mu[0] = wrap_angle(mu[0])
    keep = [k for k in range(len(weights)) if k not in (i, j)]
    return (
        np.append(weights[keep], w),
        np.vstack([means[keep], mu]),
        np.concatenate([covariances[keep], cov[None]]),
    )
