"""`SWGMM`: the scikit-learn-style estimator of one location's flow model.

Mean Shift proposes the number of components and their starting point, EM
refines them (paper Sec. III-A).  The estimator follows scikit-learn's
conventions: ``__init__`` only stores parameters, ``fit`` returns ``self``,
learned attributes end in ``_``, ``score_samples`` is the log-density.  It
does not inherit from scikit-learn (importing ``sklearn.base`` costs most of a
second, half of a day's build): its own ``get_params``/``set_params`` are what
``sklearn.base.clone``, grid searches and pipelines call, and the estimator type
tag is the ``_estimator_type`` attribute ``DensityMixin`` sets.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cliffmap import swgmm
from cliffmap.circular import angle_difference, circular_mean, wrap_angle
from cliffmap.fit.em import EMResult, expectation_maximisation
from cliffmap.fit.mean_shift import mean_shift, summarise
from cliffmap.fit.selection import merge_groups, ridgeline_unimodal

__all__ = ["SWGMM", "NotFittedError", "initial_parameters"]

#: EM tolerance while components are being merged or eliminated; the chosen
#: mixture is then refined to the estimator's ``tol``.
COARSE_TOL = 1e-3


def initial_parameters(
    theta: NDArray[np.float64],
    rho: NDArray[np.float64],
    labels: NDArray[np.int64],
    sample_weight: NDArray[np.float64],
    bandwidth: NDArray[np.float64],
    min_cluster_size: float,
    min_weight: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Maximum-likelihood weight, mean and covariance of each mean-shift cluster.

    Clusters with fewer than ``min_cluster_size`` (weighted) members, or less
    than ``min_weight`` of the total, are pruned, and their members go to no
    component (EM reassigns them).  A covariance is
    never narrower than the mean-shift window (``diag(h²)`` is its floor), so
    that a cluster of identical points still starts EM well-posed.
    """
    clusters = np.unique(labels)
    sizes = np.array([sample_weight[labels == c].sum() for c in clusters])
    kept = clusters[(sizes >= min_cluster_size) & (sizes >= min_weight * sizes.sum())]
    if kept.size == 0:
        kept = clusters[[np.argmax(sizes)]]
    weights, means, covs = [], [], []
    floor = np.diag(bandwidth**2)
    for c in kept:
        member = labels == c
        w = sample_weight[member]
        mu_theta = float(circular_mean(theta[member], w))
        mu_rho = float(np.average(rho[member], weights=w))
        d = np.column_stack([angle_difference(theta[member], mu_theta), rho[member] - mu_rho])
        cov = (d * w[:, None]).T @ d / w.sum()
        weights.append(w.sum())
        means.append([mu_theta, mu_rho])
        covs.append(cov + np.diag(np.maximum(np.diag(floor) - np.diag(cov), 0.0)))
    weights_arr = np.asarray(weights)
    return weights_arr / weights_arr.sum(), np.asarray(means), np.asarray(covs)


def _merge_unimodal(em: EMResult, refine: Callable[..., EMResult]) -> EMResult:
    """Merge unimodal pairs and refit, until every pair of components is bimodal.

    Each round merges a set of disjoint unimodal pairs, closest first, then
    reruns EM once.
    """
    while em.weights.size > 1:
        used: set[int] = set()
        chosen = []
        for i, j in _pairs_by_distance(em.means, em.covariances):
            if i in used or j in used:
                continue
            if ridgeline_unimodal(em.weights, em.means, em.covariances, i, j):
                chosen.append((i, j))
                used.update((i, j))
        if not chosen:
            break
        w, mu, cov = em.weights, em.means, em.covariances
        groups = [[i, j] for i, j in chosen] + [[k] for k in range(w.size) if k not in used]
        em = refine(*merge_groups(w, mu, cov, groups))
    return em


def _eliminate_by_bic(em: EMResult, refine: Callable[..., EMResult], n: float) -> EMResult:
    """Greedily drop the component whose removal lowers the BIC most, while it does."""

    def bic(result: EMResult) -> float:
        return -2.0 * n * result.log_likelihood + (6 * result.weights.size - 1) * np.log(n)

    while em.weights.size > 1:
        trials = []
        for j in range(em.weights.size):
            keep = np.arange(em.weights.size) != j
            w = em.weights[keep] / em.weights[keep].sum()
            trials.append(refine(w, em.means[keep], em.covariances[keep]))
        best = min(trials, key=bic)
        if bic(best) >= bic(em):
            break
        em = best
    return em


def _pairs_by_distance(means: NDArray, covariances: NDArray) -> list[tuple[int, int]]:
    """All component pairs, closest first (Mahalanobis under the mean covariance)."""
    pairs = []
    for i in range(len(means)):
        for j in range(i + 1, len(means)):
            d = np.array([angle_difference(means[j, 0], means[i, 0]), means[j, 1] - means[i, 1]])
            cov = 0.5 * (covariances[i] + covariances[j])
            pairs.append((float(d @ np.linalg.solve(cov, d)), i, j))
    return [(i, j) for _, i, j in sorted(pairs)]


def _check_X(X: ArrayLike) -> NDArray[np.float64]:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ValueError(f"X must have shape (n, 2) of (theta, rho); got {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError("X contains NaN or infinite values")
    return X


class NotFittedError(ValueError, AttributeError):
    """A model used before ``fit`` (the bases of scikit-learn's error of that name)."""


class SWGMM:
    """Semi-Wrapped Gaussian Mixture Model over (orientation, speed).

    Parameters
    ----------
    bandwidth : tuple of float or None, default None
        Mean-shift window ``(h_theta, h_rho)``; None uses Silverman's rule with
        the circular standard deviation for θ (paper Sec. III-A-2).
    max_iter : int, default 200
        Largest number of EM iterations.
    tol : float, default 1e-4
        EM stops when the mean log-likelihood changes by less than this
        (nats per observation).
    reg_covar : float, default 1e-6
        Added to covariance diagonals.
    min_weight : float, default 0.01
        Mean-shift clusters and EM components with a smaller mixing factor are
        removed: with Silverman's bandwidth, mean shift finds a few-point
        cluster in the tails of almost every flow, and EM shrinks each onto
        its points.
    min_cluster_size : float, default 2
        Mean-shift clusters with fewer members do not become components (the
        original code prunes single-point clusters).
    merge_radius : float, default 1.0
        Mean-shift modes closer than this many bandwidths are merged.
    selection : {"ridgeline", "bic", "none"}, default "ridgeline"
        What disposes of the modes mean shift proposes
        (:mod:`cliffmap.fit.selection`).  ``"ridgeline"`` merges components
        whose pair is unimodal, as the reference code does; ``"bic"`` also
        drops components while the BIC decreases; ``"none"`` keeps every
        mean-shift cluster.
    max_points : int, default 50000
        EM runs on at most about this many points: a larger sample is first
        summarised on cells of a quarter of the mean-shift bandwidth in each
        axis (weighted cell means), which changes a component's variance by
        about ``h²/192`` — far below its own — and keeps time and memory
        linear and bounded for 10⁶ observations in one location.
    random_state : int, Generator or None
        Seed for :meth:`sample`.  The fit itself is deterministic.

    Attributes
    ----------
    weights_ : ndarray, shape (J,)
    means_ : ndarray, shape (J, 2)
        (θ in ``[0, 2π)``, ρ).
    covariances_ : ndarray, shape (J, 2, 2)
    n_components_ : int
    bandwidth_ : ndarray, shape (2,)
    modes_ : ndarray, shape (M, 2)
        The mean-shift modes that started EM.
    converged_ : bool
    n_iter_ : int
    lower_bound_ : float
        Mean log-likelihood of the training data at the fitted parameters.
    log_likelihood_history_ : list of float
        Mean log-likelihood at every EM iteration.

    Examples
    --------
    >>> import numpy as np
    >>> from cliffmap import SWGMM
    >>> rng = np.random.default_rng(0)
    >>> X = np.column_stack([rng.normal(0.0, 0.2, 500) % (2 * np.pi), rng.normal(1.2, 0.1, 500)])
    >>> model = SWGMM().fit(X)
    >>> model.n_components_
    1
    """

    def __init__(
        self,
        bandwidth: tuple[float, float] | None = None,
        max_iter: int = 200,
        tol: float = 1e-4,
        reg_covar: float = 1e-6,
        min_weight: float = 0.01,
        min_cluster_size: float = 2,
        merge_radius: float = 1.0,
        selection: str = "ridgeline",
        max_points: int = 50_000,
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        self.bandwidth = bandwidth
        self.max_iter = max_iter
        self.tol = tol
        self.reg_covar = reg_covar
        self.min_weight = min_weight
        self.min_cluster_size = min_cluster_size
        self.merge_radius = merge_radius
        self.selection = selection
        self.max_points = max_points
        self.random_state = random_state

    _estimator_type = "DensityEstimator"

    @classmethod
    def _param_names(cls) -> list[str]:
        return [name for name in inspect.signature(cls.__init__).parameters if name != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters, by name (scikit-learn's estimator protocol)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> SWGMM:
        """Set constructor parameters by name; unknown names raise ``ValueError``."""
        unknown = set(params) - set(self._param_names())
        if unknown:
            raise ValueError(f"SWGMM has no parameter {', '.join(sorted(unknown))}")
        for name, value in params.items():
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        defaults = type(self)().get_params()
        changed = {k: v for k, v in self.get_params().items() if repr(v) != repr(defaults[k])}
        return f"SWGMM({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    def _check_is_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError("this SWGMM is not fitted yet; call fit first")

    def fit(self, X: ArrayLike, y: object = None, sample_weight: ArrayLike | None = None) -> SWGMM:
        """Fit by Mean Shift then EM.

        Parameters
        ----------
        X : array_like, shape (n, 2)
            Observations (θ [rad], ρ [m/s]); n >= 2.
        y : ignored
        sample_weight : array_like, shape (n,), optional
            Positive weight (count) of each observation.

        Returns
        -------
        self
        """
        X = _check_X(X)
        sw = np.ones(len(X)) if sample_weight is None else np.asarray(sample_weight, float)
        if sw.shape != (len(X),) or not np.all(sw > 0):
            raise ValueError("sample_weight must be positive, one per observation")
        if sw.sum() < 2:
            raise ValueError("SWGMM needs at least 2 observations")
        theta, rho = wrap_angle(X[:, 0]), X[:, 1]
        ms = mean_shift(
            theta,
            rho,
            None if self.bandwidth is None else np.asarray(self.bandwidth, dtype=float),
            weights=sw,
            merge_radius=self.merge_radius,
        )
        w0, mu0, cov0 = initial_parameters(
            theta, rho, ms.labels, sw, ms.bandwidth, self.min_cluster_size, self.min_weight
        )
        if theta.size > self.max_points:
            _, theta, rho, sw = summarise(theta, rho, sw, 0.25 * ms.bandwidth)
        if self.selection not in ("ridgeline", "bic", "none"):
            raise ValueError(
                f"selection must be 'ridgeline', 'bic' or 'none', not {self.selection!r}"
            )

        def refine(w: NDArray, mu: NDArray, cov: NDArray, tol: float = self.tol) -> EMResult:
            return expectation_maximisation(
                theta,
                rho,
                w,
                mu,
                cov,
                sample_weight=sw,
                max_iter=self.max_iter,
                tol=tol,
                reg_covar=self.reg_covar,
                min_weight=self.min_weight,
            )

        if self.selection == "none":
            em = refine(w0, mu0, cov0)
        else:
            # choose the components with a coarse EM, then polish the survivors
            coarse = functools.partial(refine, tol=max(self.tol, COARSE_TOL))
            em = _merge_unimodal(coarse(w0, mu0, cov0), coarse)
            if self.selection == "bic":
                em = _eliminate_by_bic(em, coarse, float(sw.sum()))
            em = refine(em.weights, em.means, em.covariances)
        order = np.argsort(-em.weights, kind="stable")
        self.weights_ = em.weights[order]
        self.means_ = em.means[order]
        self.covariances_ = em.covariances[order]
        self.n_components_ = int(order.size)
        self.bandwidth_ = ms.bandwidth
        self.modes_ = ms.modes
        self.converged_ = em.converged
        self.n_iter_ = em.n_iter
        self.lower_bound_ = em.log_likelihood
        self.log_likelihood_history_ = em.history
        self.removals_ = em.removals
        return self

    def score_samples(self, X: ArrayLike) -> NDArray[np.float64]:
        """Log-density of each observation (eq. 3)."""
        self._check_is_fitted()
        return swgmm.logpdf(_check_X(X), self.weights_, self.means_, self.covariances_)

    def score(self, X: ArrayLike, y: object = None) -> float:
        """Mean log-likelihood of ``X``."""
        return float(np.mean(self.score_samples(X)))

    def sample(self, n_samples: int = 1) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Draw ``n_samples`` observations; returns ``(X, labels)`` like GaussianMixture."""
        self._check_is_fitted()
        rng = np.random.default_rng(self.random_state)
        return swgmm.sample(n_samples, self.weights_, self.means_, self.covariances_, rng)

    def bic(self, X: ArrayLike) -> float:
        """Bayesian information criterion, ``-2 log L + p log n`` with ``p = 6J - 1``."""
        X = _check_X(X)
        n_params = 6 * self.n_components_ - 1
        return float(-2.0 * self.score(X) * len(X) + n_params * np.log(len(X)))
