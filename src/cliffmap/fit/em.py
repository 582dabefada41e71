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

Components may carry anchors, the moments of data seen before (the online
update, :mod:`cliffmap.use.online`): the M-step pools them with the batch's,
and the objective gains their complete-data log-likelihood
(:func:`expectation_maximisation_many`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from cliffmap.fit.em_kernel import em_segments
from cliffmap.fit.segments import Segments
from cliffmap.swgmm import MAX_WINDING, winding_z

__all__ = [
    "Mixtures",
    "expectation_maximisation_many",
]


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

    def arrays(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(weights, means, covariances, size)`` themselves, as the compiled kernels take them
        (:func:`~cliffmap.fit.em_kernel.segment_at`)."""
        return self.weights, self.means, self.covariances, self.size

    def set(self, i: int, weights: NDArray, means: NDArray, covariances: NDArray) -> None:
        """Replace location ``i``'s mixture."""
        j = len(weights)
        self.size[i] = j
        self.weights[i] = 0.0
        self.weights[i, :j] = weights
        self.means[i, :j] = means
        self.covariances[i, j:] = np.eye(2)
        self.covariances[i, :j] = covariances

    def take(self, locations: NDArray[np.int64]) -> Mixtures:
        """The mixtures of ``locations``, as a new object."""
        return Mixtures(
            self.weights[locations],
            self.means[locations],
            self.covariances[locations],
            self.size[locations],
        )

    def put(self, locations: NDArray[np.int64], other: Mixtures) -> None:
        """Replace the mixtures of ``locations`` by ``other``'s (as many, no more components)."""
        j = other.weights.shape[1]
        self.weights[locations, :j], self.weights[locations, j:] = other.weights, 0.0
        self.means[locations, :j], self.covariances[locations, :j] = other.means, other.covariances
        self.size[locations] = other.size

    def copy(self) -> Mixtures:
        """An independent copy."""
        return Mixtures(
            self.weights.copy(), self.means.copy(), self.covariances.copy(), self.size.copy()
        )

    def get(self, i: int | np.integer) -> tuple[NDArray, NDArray, NDArray]:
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
    prior_dof: NDArray[np.float64] | None = None,
    prior_cov: NDArray[np.float64] | None = None,
    anchor_mass: NDArray[np.float64] | None = None,
    anchor_mean: NDArray[np.float64] | None = None,
    anchor_scatter: NDArray[np.float64] | None = None,
    mass: NDArray[np.float64] | None = None,
    history: NDArray[np.float64] | None = None,
    tol_wind: float = 1e-12,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    r"""EM (module docstring) at each of ``locations``, in place on ``mixtures``.

    Every location iterates on its own (its E- and M-steps, removals and
    convergence test), in compiled loops (:mod:`cliffmap.fit.em_kernel`).

    Anchors hold the moments of data seen before, per component: a mass
    :math:`A_j`, mean :math:`a_j` and scatter :math:`S_j`.  The M-step pools
    them with the batch's moments about the current mean :math:`\mu_j`, with
    :math:`e_j = (\mathrm{wrap}(a_{j\theta} - \mu_{j\theta}), a_{j\rho} -
    \mu_{j\rho})`:

    .. math:: N_j = A_j + \sum_{ik} w_i\eta_{ijk}, \quad
              \mu_j \leftarrow \mu_j + \big(A_je_j + \textstyle\sum_{ik}
              w_i\eta_{ijk}[u_{ijk}, v_{ij}]\big) / N_j,

    .. math:: \Sigma_j = \big(A_j(S_j + e_je_j^T) + \textstyle\sum_{ik}
              w_i\eta_{ijk}[u, v][u, v]^T\big) / N_j - m_jm_j^T, \quad
              \pi_j = N_j / M,

    :math:`m_j` the mean's shift and :math:`M = \sum_i w_i + \sum_j A_j` the
    total mass; EM then increases :math:`F = \sum_i w_i\log p(\theta_i,
    \rho_i) + \sum_j A_j[\log\pi_j + \log\mathcal N(a_j; \mu_j, \Sigma_j) -
    \tfrac12\mathrm{tr}(\Sigma_j^{-1}S_j)]` (between removals), tests
    convergence on :math:`F / \sum_i w_i` (per observation of the batch) and
    removes a component, with its anchor, whose :math:`N_j / M` is below
    ``min_weight`` or :math:`N_j` below ``min_count``.  Without anchors
    :math:`F` is the log-likelihood.

    Parameters
    ----------
    data : Segments
        Observations of every location (only those of ``locations`` are read).
    mixtures : Mixtures
        Starting mixtures of every location; those of ``locations`` are replaced.
    locations : ndarray of int
        Locations to fit, increasing.
    max_iter, tol : int, float
        At most ``max_iter`` M-steps; stop when the mean objective changes by
        less than ``tol`` (nats per unit of sample weight).
    reg_covar : float
        Added to the covariance diagonal.
    min_weight, min_count : float
        Removal floors of :math:`N_j / M` and :math:`N_j`.
    prior_dof, prior_cov : ndarray, shapes (len(locations),), (len(locations), 2, 2), optional
        Inverse-Wishart prior per location: :math:`\nu` (0: none) and
        :math:`\Psi`; the covariance is :math:`(S_j + \nu\Psi) / (N_j + \nu)`
        with :math:`S_j` the scatter (anchors included) about the new mean.
    anchor_mass : ndarray, shape (len(locations), J), optional
        :math:`A_j` of each component (0 or absent: no anchor); J is the
        padded number of components of ``mixtures``.  Overwritten with the
        anchors of the fitted components, in their order (0 on padding).
    anchor_mean, anchor_scatter : ndarray, shapes (len(locations), J, 2), (len(locations), J, 2, 2)
        :math:`a_j` (θ, ρ) and :math:`S_j`, read where :math:`A_j > 0`;
        required with ``anchor_mass``.
    mass : ndarray of float, shape (len(locations), J), optional
        Overwritten with :math:`N_j` of the last M-step (:math:`\pi_j M`
        where none ran; 0 on padding), ordered as the fitted mixtures.
    history : ndarray of float, shape (len(locations), H), optional
        Receives :math:`F` itself (a sum, not a mean) at each of the first H
        E-steps of a location (one before every M-step, one at the end:
        ``n_iter + 1`` of them); later entries are left as they are.
    tol_wind : float
        Neglected mass of the winding sums.

    Returns
    -------
    objective : ndarray, shape (len(locations),)
        Mean objective :math:`F / \sum_i w_i` of each location at its fitted
        parameters: without anchors, the mean log-likelihood.
    n_iter : ndarray of int, shape (len(locations),)
        EM iterations (M-steps) run at each location.
    """
    locations = np.asarray(locations, dtype=np.int64)
    part, _ = data.take(locations)
    mix = mixtures
    w, mu, cov, size = (
        np.ascontiguousarray(a[locations])
        for a in (mix.weights, mix.means, mix.covariances, mix.size)
    )
    n_loc, n_comp = w.shape
    anchors: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    if anchor_mass is None:
        anchors = np.zeros((n_loc, n_comp)), np.zeros((n_loc, n_comp, 2)), np.zeros(cov.shape)
    else:
        anchors = (
            np.array(anchor_mass, dtype=float, order="C"),
            np.array(anchor_mean, dtype=float, order="C"),
            np.array(anchor_scatter, dtype=float, order="C"),
        )
    if mass is None:
        mass = np.empty((n_loc, n_comp))
    mass[...] = 0.0
    ll, n_iter = em_segments(
        part.arrays(),
        (w, mu, cov, size),
        max_iter,
        tol,
        reg_covar,
        min_weight,
        min_count,
        (
            np.zeros(n_loc) if prior_dof is None else np.ascontiguousarray(prior_dof, float),
            np.zeros((n_loc, 2, 2)) if prior_cov is None else np.ascontiguousarray(prior_cov),
        ),
        anchors,
        winding_z(tol_wind),
        MAX_WINDING,
        mass,
        np.empty((n_loc, 0)) if history is None else history,
        numba.get_num_threads(),
    )
    mix.weights[locations], mix.means[locations], mix.covariances[locations] = w, mu, cov
    mix.size[locations] = size
    if anchor_mass is not None:
        anchor_mass[...] = np.where(np.arange(n_comp) < size[:, None], anchors[0], 0.0)
    return ll, n_iter
