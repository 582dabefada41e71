r"""The semi-wrapped normal distribution and its mixtures (SWGMM) on the cylinder.

A velocity :math:`V = (\theta, \rho)` lives on the cylinder
:math:`S^1 \times \mathbb{R}`: the orientation wraps around, the speed does
not.  The semi-wrapped normal density is the periodic sum (paper eq. 2)

.. math:: \mathcal{N}^{SW}_{\mu,\Sigma}(V) = \sum_{k\in\mathbb{Z}}
          \mathcal{N}_{\mu,\Sigma}\big([\theta + 2\pi k, \rho]^T\big)

and an SWGMM is the mixture :math:`\sum_j \pi_j \mathcal{N}^{SW}_{\mu_j,\Sigma_j}`
(eq. 3).  Vectors are ordered :math:`(\theta, \rho)`, covariances
:math:`[[\sigma_{\theta\theta}, \sigma_{\theta\rho}], [\sigma_{\rho\theta},
\sigma_{\rho\rho}]]`; mean orientations are kept in :math:`[0, 2\pi)`.

The sum is evaluated on the wrapped difference
:math:`\delta = \mathrm{wrap}(\theta - \mu_\theta) \in [-\pi, \pi)` over the
windings :math:`k = -W..W`, with :math:`W` chosen from :math:`\sigma_\theta`
so that the neglected mass is below ``tol`` (:func:`winding_range`): one term
for a concentrated component, more for a diffuse one.  Everything is computed
in log space.

Speeds are not negative, so each component is truncated at ρ = 0 and
renormalised (:func:`component_logpdf`): the density integrates to one over
what can be observed, :math:`[0, 2\pi) \times [0, \infty)`, and samples have
ρ ≥ 0.  The parameters stay those of the untruncated normals (the ones the XML
and CSV exports carry); a reader that ignores the truncation has the same
shape with mass :math:`\Phi(\mu_{j\rho}/\sigma_{j\rho})` per component
(:func:`log_speed_mass`).

Hand-written: scikit-learn's mixtures and scipy's distributions have no
wrapped dimension (:ref:`def-hand-written`, ``docs/definitions.md``).

References
----------
A. Roy, S. K. Parui, U. Roy, "SWGMM: a semi-wrapped Gaussian mixture model for
clustering of circular-linear data", Pattern Anal. Appl., 2016.

T. P. Kucner et al., "Enabling Flow Awareness for Mobile Robots in Partially
Observable Environments", IEEE RA-L 2(2), 2017, eqs. 2–3.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cliffmap._signature import same_parameters_as
from cliffmap.circular import TWO_PI, angle_difference, wrap_angle

__all__ = [
    "component_log_density",
    "component_logpdf",
    "log_speed_mass",
    "logpdf",
    "logsumexp",
    "pdf",
    "sample",
    "winding_range",
    "winding_z",
    "windings",
]

#: Largest winding range ever used.  σθ ≥ 2π·MAX_WINDING/4 is uniform in θ to
#: machine precision anyway.
MAX_WINDING = 32

#: σθ of an undirected component: its wrapped θ marginal is uniform to 5e-9
#: (:func:`undirected`).
UNDIRECTED = 2.0 * np.pi


def undirected(covariances: ArrayLike) -> NDArray[np.bool_]:
    """Which components are undirected (σθ ≥ :data:`UNDIRECTED`): a uniform θ marginal.

    Parameters
    ----------
    covariances : array_like, shape (..., 2, 2)

    Returns
    -------
    numpy.ndarray of bool, shape (...)
    """
    return np.asarray(covariances, dtype=float)[..., 0, 0] >= UNDIRECTED**2


def flow_weights(weights: ArrayLike, covariances: ArrayLike) -> NDArray[np.float64]:
    """``weights`` with those of the undirected components (:func:`undirected`) set to 0.

    Parameters
    ----------
    weights : array_like, shape (...)
    covariances : array_like, shape (..., 2, 2)
        NaN (padding) counts as directed.

    Returns
    -------
    numpy.ndarray, shape (...)
    """
    return np.where(undirected(covariances), 0.0, np.asarray(weights, dtype=float))


def winding_range(sigma_theta: ArrayLike, tol: float = 1e-12) -> NDArray[np.int64]:
    r"""Smallest winding range :math:`W` that leaves less than ``tol`` of the mass out.

    On the wrapped difference :math:`\delta \in [-\pi, \pi)`, the windings
    :math:`-W..W` cover the unwrapped offsets :math:`[-(2W+1)\pi, (2W+1)\pi)`,
    so the neglected mass of the θ-marginal is
    :math:`2\Phi\big(-(2W+1)\pi/\sigma_\theta\big)`.  Setting it to ``tol``
    gives :math:`W = \lceil (z\,\sigma_\theta/\pi - 1)/2 \rceil` with
    :math:`z = \Phi^{-1}(1 - \mathrm{tol}/2)`.

    Parameters
    ----------
    sigma_theta : array_like
        Standard deviation of the orientation, rad.
    tol : float
        Largest neglected probability mass.

    Returns
    -------
    numpy.ndarray of int
        ``W >= 0`` for each σθ (at most :data:`MAX_WINDING`).
    """
    sigma = np.asarray(sigma_theta, dtype=float)
    z = winding_z(tol)
    counts = [_winding_count(float(v), z) for v in sigma.ravel()]
    return np.asarray(counts, dtype=np.int64).reshape(sigma.shape)


def winding_z(tol: float) -> float:
    r""":math:`z = \Phi^{-1}(1 - \mathrm{tol}/2)` of :func:`winding_range`.

    By the standard library's ``NormalDist`` (Wichura's AS 241, within an ulp
    of ``scipy.special.ndtri``): the kernels need it at every call, and
    importing ``scipy.special`` costs 0.14 s, a twentieth of a day's build.

    Parameters
    ----------
    tol : float
        Largest neglected probability mass, in (0, 1).
    """
    return -NormalDist().inv_cdf(0.5 * tol)


def _winding_count(sigma: float, z: float) -> int:
    """:func:`winding_range` of one σθ, in scalar arithmetic, given ``z`` (:func:`winding_z`)."""
    if not math.isfinite(sigma):
        return MAX_WINDING
    return min(max(math.ceil((z * sigma / math.pi - 1.0) / 2.0), 0), MAX_WINDING)


def windings(covariances: ArrayLike, tol: float = 1e-12) -> NDArray[np.float64]:
    """The offsets :math:`2\\pi k`, ``k = -W..W``, for the widest of ``covariances``.

    Parameters
    ----------
    covariances : array_like, shape (..., 2, 2)
        Component covariances.
    tol : float
        Largest neglected mass of the winding sum.
    """
    covs = np.asarray(covariances, dtype=float)
    if covs.size == 0:
        return np.zeros(1)
    w = _winding_count(math.sqrt(max(float(covs[..., 0, 0].max()), 0.0)), winding_z(tol))
    return TWO_PI * np.arange(-w, w + 1, dtype=float)


def _precision(covariances: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Entries ``a, b, c`` of the inverse of 2×2 covariances and ``log det``."""
    s00, s01, s11 = covariances[..., 0, 0], covariances[..., 0, 1], covariances[..., 1, 1]
    det = s00 * s11 - s01 * s01
    return s11 / det, -s01 / det, s00 / det, np.log(det)


def component_log_density(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    means: NDArray[np.float64],
    covariances: NDArray[np.float64],
    offsets: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    r"""Log-density of every (observation, component, winding) term.

    .. math:: \log \mathcal{N}\big([\delta_{ij} + 2\pi k, \rho_i - \mu_{j\rho}];
              0, \Sigma_j\big), \qquad \delta_{ij} = \mathrm{wrap}(\theta_i - \mu_{j\theta})

    Parameters
    ----------
    theta, rho : ndarray, shape (n,)
        Observations.
    means : ndarray, shape (J, 2)
    covariances : ndarray, shape (J, 2, 2)
    offsets : ndarray, shape (K,)
        ``2πk`` for the windings to include (:func:`windings`).

    Returns
    -------
    log_density : ndarray, shape (n, J, K)
    u : ndarray, shape (n, J, K)
        Unwrapped orientation residual :math:`\delta_{ij} + 2\pi k`.
    v : ndarray, shape (n, J)
        Speed residual :math:`\rho_i - \mu_{j\rho}`.
    """
    a, b, c, logdet = _precision(covariances)
    delta = angle_difference(theta[:, None], means[None, :, 0])
    u = delta[:, :, None] + offsets[None, None, :]
    v = rho[:, None] - means[None, :, 1]
    quad = (
        a[None, :, None] * u * u
        + 2.0 * b[None, :, None] * u * v[:, :, None]
        + c[None, :, None] * (v * v)[:, :, None]
    )
    log_density = -np.log(TWO_PI) - 0.5 * logdet[None, :, None] - 0.5 * quad
    return log_density, u, v


def _as_params(
    weights: ArrayLike, means: ArrayLike, covariances: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    w = np.atleast_1d(np.asarray(weights, dtype=float))
    mu = np.asarray(means, dtype=float).reshape(-1, 2)
    cov = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    if not (w.shape[0] == mu.shape[0] == cov.shape[0]):
        raise ValueError("weights, means and covariances disagree on the number of components")
    return w, mu, cov


def log_speed_mass(means: ArrayLike, covariances: ArrayLike) -> NDArray[np.float64]:
    r"""Log of each component's mass at ρ ≥ 0, :math:`\log\Phi(\mu_\rho/\sigma_\rho)`.

    The ρ-marginal of a semi-wrapped normal is :math:`\mathcal{N}(\mu_\rho,
    \sigma_\rho^2)` (the winding sum runs over θ only), so this is the mass a
    reader that ignores the truncation gives to speeds that can be observed.

    Parameters
    ----------
    means : array_like, shape (J, 2)
        Component means (θ, ρ).
    covariances : array_like, shape (J, 2, 2)
        Component covariances.
    """
    from scipy.special import log_ndtr  # on use: see winding_z

    mu = np.asarray(means, dtype=float)
    cov = np.asarray(covariances, dtype=float)
    return log_ndtr(mu[..., 1] / np.sqrt(cov[..., 1, 1]))


def component_logpdf(
    X: ArrayLike, means: ArrayLike, covariances: ArrayLike, tol: float = 1e-12
) -> NDArray[np.float64]:
    r"""Log-density of each component, truncated to ρ ≥ 0 and renormalised.

    .. math:: \log f_j(\theta, \rho) = \log \mathcal{N}^{SW}_{\mu_j,\Sigma_j}(\theta,\rho)
              - \log\Phi(\mu_{j\rho}/\sigma_{j\rho}), \qquad \rho \ge 0,

    and :math:`-\infty` for ρ < 0: a density on the observation space
    :math:`[0, 2\pi) \times [0, \infty)` (:ref:`def-truncation`, ``docs/definitions.md``).
    Each component sums the windings of its own :func:`winding_range`, so
    that none leaves out more than ``tol`` of its mass.

    Parameters
    ----------
    X, means, covariances, tol
        As in :func:`logpdf`.

    Returns
    -------
    numpy.ndarray, shape (n, J)
    """
    X = np.asarray(X, dtype=float).reshape(-1, 2)
    mu = np.asarray(means, dtype=float).reshape(-1, 2)
    cov = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    # each component over its own winding range: a broad (undirected) one does not
    # make the narrow ones sum fifteen windings
    reach = winding_range(np.sqrt(np.maximum(cov[:, 0, 0], 0.0)), tol)
    out = np.empty((X.shape[0], mu.shape[0]))
    for w in np.unique(reach):
        group = reach == w
        offsets = TWO_PI * np.arange(-w, w + 1, dtype=float)
        log_density, _, _ = component_log_density(X[:, 0], X[:, 1], mu[group], cov[group], offsets)
        out[:, group] = logsumexp(log_density, axis=(2,))
    out -= log_speed_mass(mu, cov)[None, :]
    out[X[:, 1] < 0] = -np.inf
    return out


def logpdf(
    X: ArrayLike,
    weights: ArrayLike,
    means: ArrayLike,
    covariances: ArrayLike,
    tol: float = 1e-12,
) -> NDArray[np.float64]:
    r"""Log-density of an SWGMM (paper eq. 3) at observations ``X``, each component
    truncated to ρ ≥ 0 (:func:`component_logpdf`): :math:`\log\sum_j \pi_j f_j`.

    Parameters
    ----------
    X : array_like, shape (n, 2) or (2,)
        Observations :math:`(\theta, \rho)`; θ may be any real angle.
    weights : array_like, shape (J,)
        Mixing factors :math:`\pi_j`, summing to 1.
    means : array_like, shape (J, 2)
        Component means :math:`(\theta, \rho)`.
    covariances : array_like, shape (J, 2, 2)
        Component covariances.
    tol : float
        Largest neglected mass of the winding sum (:func:`winding_range`).

    Returns
    -------
    numpy.ndarray, shape (n,)

    Examples
    --------
    >>> import numpy as np
    >>> from cliffmap import swgmm
    >>> cov = np.diag([0.1, 0.04])
    >>> float(np.round(swgmm.pdf([[0.0, 1.0]], [1.0], [[0.0, 1.0]], [cov])[0], 4))
    2.5165
    """
    X = np.asarray(X, dtype=float).reshape(-1, 2)
    w, mu, cov = _as_params(weights, means, covariances)
    with np.errstate(divide="ignore"):
        log_w = np.log(w)
    out = np.full(X.shape[0], -np.inf)
    seen = X[:, 1] >= 0
    out[seen] = logsumexp(component_logpdf(X[seen], mu, cov, tol) + log_w[None, :], axis=(1,))
    return out


def logsumexp(a: NDArray[np.float64], axis: tuple[int, ...]) -> NDArray[np.float64]:
    """``log(sum(exp(a)))`` over ``axis``, stably; a lean ``scipy.special.logsumexp``.

    scipy's version costs ~0.5 ms per call in array-API dispatch, which EM
    pays on every iteration of every location.  Entries of ``-inf`` (zero
    weight) are fine as long as one entry per reduction is finite.

    Parameters
    ----------
    a : ndarray
        Log values.
    axis : tuple of int
        Axes to reduce.
    """
    peak = a.max(axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    return np.log(np.exp(a - peak).sum(axis=axis)) + np.squeeze(peak, axis=axis)


@same_parameters_as(logpdf)
def pdf(*args: Any, **kwargs: Any) -> NDArray[np.float64]:
    """Density of an SWGMM at ``X``: ``exp`` of :func:`logpdf`.

    Parameters
    ----------
    X, weights, means, covariances, tol
        As in :func:`logpdf`.
    """
    return np.exp(logpdf(*args, **kwargs))


def sample(
    n: int,
    weights: ArrayLike,
    means: ArrayLike,
    covariances: ArrayLike,
    random_state: int | np.random.Generator | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    r"""Draw ``n`` observations from an SWGMM truncated to ρ ≥ 0.

    A component is drawn with probability :math:`\pi_j`; its speed from the
    normal :math:`\mathcal{N}(\mu_\rho, \sigma_\rho^2)` truncated to ρ ≥ 0, by
    inversion in the upper tail, :math:`\rho = \mu_\rho - \sigma_\rho
    \Phi^{-1}(u)`, :math:`u \sim U(0, \Phi(\mu_\rho/\sigma_\rho))` (stable
    however little mass lies above 0); then the orientation from the normal
    conditional on that speed, wrapped to :math:`[0, 2\pi)`, which is exactly
    sampling the periodic sum of eq. 2.

    Parameters
    ----------
    n : int
        Number of observations.
    weights, means, covariances
        As in :func:`logpdf`.
    random_state : int, numpy.random.Generator or None
        Seed or generator.

    Returns
    -------
    X : ndarray, shape (n, 2)
    labels : ndarray, shape (n,)
        Index of the component each sample came from.
    """
    from scipy.special import ndtri  # on use: see winding_z

    rng = np.random.default_rng(random_state)
    w, mu, cov = _as_params(weights, means, covariances)
    labels = rng.choice(w.size, size=n, p=w / w.sum())
    m, c = mu[labels], cov[labels]
    sd_rho = np.sqrt(c[:, 1, 1])
    upper = np.exp(log_speed_mass(m, c))
    u = (1.0 - rng.uniform(size=n)) * upper  # in (0, Φ(μ/σ)]
    rho = np.maximum(m[:, 1] - sd_rho * ndtri(u), 0.0)
    slope = c[:, 0, 1] / c[:, 1, 1]
    sd_theta = np.sqrt(np.maximum(c[:, 0, 0] - slope * c[:, 0, 1], 0.0))
    theta = m[:, 0] + slope * (rho - m[:, 1]) + sd_theta * rng.standard_normal(n)
    return np.column_stack([wrap_angle(theta), rho]), labels
