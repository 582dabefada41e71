r"""Expectation Maximisation for the semi-wrapped Gaussian mixture, in log space.

Paper eqs. 8–11 (after Roy, Parui & Roy 2016).  The latent variables are the
component *j* and the winding *k* of each observation.  With
:math:`u_{ijk} = \mathrm{wrap}(\theta_i - \mu_{j\theta}) + 2\pi k` the unwrapped
orientation residual and :math:`v_{ij} = \rho_i - \mu_{j\rho}`:

* E-step (eq. 8): :math:`\log\eta_{ijk} = \log\pi_j
  + \log\mathcal{N}([u_{ijk}, v_{ij}]; 0, \Sigma_j)
  - \operatorname{logsumexp}_{j,k}(\cdot)`,
  never leaving log space, so no responsibility underflows (the public
  MATLAB code works in probabilities and zeroes those below ``eps``).
* M-step: :math:`\pi_j = \frac1N\sum_{ik}\eta_{ijk}` (eq. 9); the mean moves by the
  responsibility-weighted mean residual, :math:`\mu_{j\theta} \leftarrow
  \mathrm{wrap}(\mu_{j\theta} + \sum_{ik}\eta_{ijk}u_{ijk} / N_j)` (eq. 10 written
  on residuals); the covariance is the weighted scatter of the residuals about
  the new mean (eq. 11) plus ``reg_covar`` on the diagonal.

Observations may carry weights (counts), which multiply every sum.  A
component that ends up with less than ``min_count`` (weighted) observations
or a mixing factor below ``min_weight`` is removed and the rest renormalised;
the log-likelihood is monotone between removals.  Iteration stops when the
mean log-likelihood changes by less than ``tol``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from cliffmap.circular import wrap_angle
from cliffmap.fit.em_kernel import em_segments
from cliffmap.fit.segments import Segments
from cliffmap.swgmm import (
    MAX_WINDING,
    component_log_density,
    logsumexp,
    winding_range,
    windings,
)

__all__ = [
    "EMResult",
    "Mixtures",
    "expectation_maximisation",
    "expectation_maximisation_many",
]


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
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Eqs. 9–11 on residuals; returns weights, means, covariances and N_j."""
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
        new_w, new_mu, new_cov, n_j = _m_step(rho, sw, mu, eta, u, reg_covar)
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


@dataclass
class Mixtures:
    """Mixtures of ``L`` locations padded to ``J`` components, the live ones first.

    Attributes
    ----------
    weights : ndarray, shape (L, J)
    means : ndarray, shape (L, J, 2)
    covariances : ndarray, shape (L, J, 2, 2)
    size : ndarray of int, shape (L,)
        Live components of each location; entries past it are padding
        (weight 0, identity covariance).
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    covariances: NDArray[np.float64]
    size: NDArray[np.int64]

    @classmethod
    def pad(cls, mixtures: list[tuple[NDArray, NDArray, NDArray]]) -> Mixtures:
        """Padded arrays from one ``(weights, means, covariances)`` per location."""
        size = np.array([len(w) for w, _, _ in mixtures], dtype=np.int64)
        out = cls.empty(size.size, int(size.max()))
        for i, (w, mu, cov) in enumerate(mixtures):
            out.set(i, w, mu, cov)
        return out

    @classmethod
    def empty(cls, n_locations: int, n_components: int) -> Mixtures:
        covariances = np.tile(np.eye(2), (n_locations, n_components, 1, 1))
        return cls(
            np.zeros((n_locations, n_components)),
            np.zeros((n_locations, n_components, 2)),
            covariances,
            np.zeros(n_locations, dtype=np.int64),
        )

    def set(self, i: int, weights: NDArray, means: NDArray, covariances: NDArray) -> None:
        """Replace location ``i``'s mixture."""
        j = len(weights)
        self.size[i] = j
        self.weights[i] = 0.0
        self.weights[i, :j] = weights
        self.means[i, :j] = means
        self.covariances[i, j:] = np.eye(2)
        self.covariances[i, :j] = covariances

    def get(self, i: int) -> tuple[NDArray, NDArray, NDArray]:
        """Location ``i``'s mixture, unpadded."""
        j = self.size[i]
        return self.weights[i, :j], self.means[i, :j], self.covariances[i, :j]


def expectation_maximisation_many(
    data: Segments,
    mixtures: Mixtures,
    locations: NDArray[np.int64],
    *,
    max_iter: int = 200,
    tol: float = 1e-4,
    reg_covar: float = 1e-6,
    min_weight: float = 1e-3,
    min_count: float = 3.0,
    tol_wind: float = 1e-12,
) -> NDArray[np.float64]:
    """:func:`expectation_maximisation` at each of ``locations``, in place on ``mixtures``.

    Every location iterates exactly as :func:`expectation_maximisation` would
    (same E- and M-steps, removals, convergence test), in compiled loops
    (:mod:`cliffmap.fit.em_kernel`).

    Returns
    -------
    ndarray, shape (len(locations),)
        Mean log-likelihood of each location at its fitted parameters.
    """
    locations = np.asarray(locations, dtype=np.int64)
    part, _ = data.take(locations)
    mix = mixtures
    w, mu, cov, size = (
        np.ascontiguousarray(a[locations])
        for a in (mix.weights, mix.means, mix.covariances, mix.size)
    )
    with numba.parallel_chunksize(1):
        ll = em_segments(
            part.theta,
            part.rho,
            part.weight,
            part.starts,
            w,
            mu,
            cov,
            size,
            max_iter,
            tol,
            reg_covar,
            min_weight,
            min_count,
            float(-ndtri(0.5 * tol_wind)),
            MAX_WINDING,
        )
    mix.weights[locations], mix.means[locations], mix.covariances[locations] = w, mu, cov
    mix.size[locations] = size
    return ll
