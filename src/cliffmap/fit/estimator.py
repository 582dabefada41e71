"""`SWGMM`: the scikit-learn-style estimator of one location's flow model.

Mean Shift proposes the components and their starting point, EM refines them
(paper Sec. III-A); :func:`cliffmap.fit.batch.fit_many` does both, the same
compiled code that builds a map.  A map build also pools: it fits a location
on its neighbours' observations at half weight besides its own
(:func:`cliffmap.grid.associate_pooled`); ``SWGMM.fit`` sees one sample, and
gives the build's fit when passed that sample and its ``sample_weight``.
The estimator follows scikit-learn's
conventions: ``__init__`` only stores parameters, which ``fit`` validates
before any work; ``fit`` returns ``self``; learned attributes end in ``_``;
``score_samples`` is the log-density.  It does not inherit from scikit-learn
(importing ``sklearn.base`` costs most of a second, half of a day's build):
its own ``get_params``/``set_params`` are what ``sklearn.base.clone``, grid
searches and pipelines call, and ``__sklearn_tags__`` (which imports
scikit-learn only when scikit-learn asks) declares a density estimator.
"""

from __future__ import annotations

import functools
import inspect
import numbers
import sys
import warnings
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cliffmap import swgmm
from cliffmap.circular import wrap_angle
from cliffmap.errors import ConvergenceWarning
from cliffmap.fit.batch import METHODS, fit_many

__all__ = ["SWGMM", "NotFittedError"]


class NotFittedError(ValueError, AttributeError):
    """A model used before ``fit`` (the bases of scikit-learn's error of that name).

    When scikit-learn is loaded, the error raised is also an instance of
    ``sklearn.exceptions.NotFittedError`` (:func:`_not_fitted_error`).
    """


@functools.cache
def _sklearn_not_fitted_error() -> type[NotFittedError]:
    """The subclass of both :class:`NotFittedError` and scikit-learn's, made on first use."""
    from sklearn.exceptions import NotFittedError as SklearnBase

    class SklearnNotFittedError(NotFittedError, SklearnBase):
        """:class:`NotFittedError` that ``except sklearn.exceptions.NotFittedError`` catches."""

    # pickled by name, cliffmap.fit.estimator.SklearnNotFittedError (module __getattr__)
    SklearnNotFittedError.__qualname__ = SklearnNotFittedError.__name__
    return SklearnNotFittedError


def __getattr__(name: str) -> Any:
    if name == "SklearnNotFittedError":
        return _sklearn_not_fitted_error()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _not_fitted_error() -> NotFittedError:
    """The error of a model used before ``fit``.

    scikit-learn (grid searches, ``check_is_fitted`` callers) catches its own
    ``NotFittedError``.  Code that can name that class has imported
    ``sklearn.exceptions``, so the error is made a subclass of it exactly
    then, and importing :mod:`cliffmap` never imports scikit-learn.
    """
    message = "this SWGMM is not fitted yet; call fit first"
    if "sklearn.exceptions" in sys.modules:
        return _sklearn_not_fitted_error()(message)
    return NotFittedError(message)


def _check_X(
    X: ArrayLike, *, min_samples: int = 0, n_features: int | None = None
) -> NDArray[np.float64]:
    """``X`` as a float array of shape (n, 2), or an error in scikit-learn's words.

    Parameters
    ----------
    X : array_like, shape (n, 2)
        (θ, ρ) rows.
    min_samples : int, default 0
        Fewest rows accepted.
    n_features : int or None, default None
        The fitted model's ``n_features_in_``, for the message of a method
        called on a fitted model; None for ``fit``.

    Returns
    -------
    ndarray, shape (n, 2)

    Raises
    ------
    TypeError
        Sparse ``X`` (dense arrays only), or entries that are not numbers.
    ValueError
        Complex entries, ``X`` not 2-D, NaN or infinite entries, fewer than
        ``min_samples`` rows, or not 2 columns (scikit-learn's order of checks).
    """
    sparse = sys.modules.get("scipy.sparse")  # loaded if X is sparse
    if sparse is not None and sparse.issparse(X):
        raise TypeError(
            "SWGMM does not accept sparse X; pass a dense array of (θ, ρ) rows (X.toarray())"
        )
    X = np.asarray(X)
    if np.iscomplexobj(X):
        raise ValueError("Complex data not supported: X holds (θ [rad], ρ [m/s]) rows")
    X = X.astype(float, copy=False)
    if X.ndim != 2:
        raise ValueError(
            f"Expected a 2-D X of (θ, ρ) rows, got a {X.ndim}-D array of shape {X.shape}. "
            "Reshape your data: X.reshape(1, -1) if it is one observation"
        )
    if not np.isfinite(X).all():
        raise ValueError("X contains NaN or infinite values")
    n, k = X.shape
    if n < min_samples:
        raise ValueError(
            f"SWGMM needs at least {min_samples} observation(s), got {n} sample(s) "
            f"(shape={X.shape})"
        )
    if n_features is not None and k != n_features:
        raise ValueError(
            f"X has {k} features, but SWGMM is expecting {n_features} features as input (θ, ρ)"
        )
    if k < 2:
        raise ValueError(
            f"X has {k} feature(s) (shape={X.shape}) while a minimum of 2 is required: "
            "the columns are (θ, ρ)"
        )
    if k > 2:
        raise ValueError(
            f"X has {k} feature(s) (shape={X.shape}) but SWGMM takes exactly 2: "
            "the columns are (θ, ρ)"
        )
    return X


class SWGMM:
    """Semi-Wrapped Gaussian Mixture Model over (orientation, speed).

    Parameters
    ----------
    method : {"shrinkage", "paper"}, default "shrinkage"
        ``"shrinkage"``: mean shift at a third of Silverman's window, each
        cluster started as a core and a tail, MAP-EM with an inverse-Wishart
        prior on the covariances whose strength falls with the number of
        people seen, BIC merging, then two undirected background components
        (``background``); ``"paper"``: Silverman's window,
        maximum-likelihood EM and ridgeline merging, as Sec. III-A and the
        reference code (:mod:`cliffmap.fit.batch`; why "shrinkage" is the
        default: ``docs/estimator.md``).  ``"cv"``, its name in 0.3, is
        accepted.
    bandwidth : tuple of float or None, default None
        Mean-shift window ``(h_theta, h_rho)``; None uses Silverman's rule with
        the circular standard deviation for θ (paper Sec. III-A-2), a third
        of it for ``"shrinkage"``.
    prior_strength : float or "auto", default "auto"
        ``"shrinkage"``: the covariance prior's ν, pseudo-observations per
        effective observation (about 3 per track); ``"auto"``: ``min(30,
        max((15 / n) ** 3, 1 / n))`` for a location of effective size ``n``.
    prior_scale : float, default 3.0
        ``"shrinkage"``: the prior covariance is ``diag((c σ̂θ)², (c σ̂ρ)²)``
        of the sample's own spread, ``c = prior_scale``.
    background : float, default 0.14
        ``"shrinkage"``: total weight of the two undirected background
        components (the noise component of model-based clustering), which the
        fitted flows share the rest with; 0: none.  Both have θ uniform and half
        of the weight: *moving*, ρ Gaussian at the sample's mean speed with
        twice its standard deviation, and *standing*, ρ half-normal from 0 of
        scale 0.6 times the root-mean-square speed
        (:func:`cliffmap.fit.batch.background_components`).  They are the last
        components; :func:`cliffmap.swgmm.undirected` tells them apart.
    max_iter : int, default 200
        Largest number of EM iterations.
    tol : float, default 1e-3
        EM stops when the mean log-likelihood changes by less than this
        (nats per observation).
    reg_covar : float, default 1e-6
        Added to covariance diagonals.
    min_weight : float, default 0.01
        Mean-shift clusters and EM components with a smaller mixing factor are
        removed.
    min_cluster_size : float, default 2
        Mean-shift clusters with fewer members do not become components (the
        original code prunes single-point clusters).
    max_points : int, default 50000
        EM runs on at most about this many points: a larger sample is first
        summarised on cells of a quarter of the mean-shift window (weighted
        cell means), which keeps time and memory linear for 10⁶ observations.
    random_state : int, Generator or None
        Seed for :meth:`sample`.  The fit itself is deterministic.

    Attributes
    ----------
    weights_ : ndarray, shape (J,)
        Decreasing, except the undirected background components, which are last.
    means_ : ndarray, shape (J, 2)
        (θ in ``[0, 2π)``, ρ).
    covariances_ : ndarray, shape (J, 2, 2)
    n_components_ : int
        Every component, the background included.
    n_flows_ : int
        The directed components (all but the background's).
    n_features_in_ : int
        Always 2.
    bandwidth_ : ndarray, shape (2,)
    prior_strength_ : float
        The ν used (0 for ``"paper"``).
    converged_ : bool
    n_iter_ : int
    lower_bound_ : float
        Mean log-likelihood of the training data under the untruncated flows
        EM fitted (:meth:`score` gives the truncated density's).

    Examples
    --------
    >>> import numpy as np
    >>> from cliffmap import SWGMM
    >>> rng = np.random.default_rng(0)
    >>> X = np.column_stack([rng.normal(0.0, 0.2, 500) % (2 * np.pi), rng.normal(1.2, 0.1, 500)])
    >>> model = SWGMM().fit(X)
    >>> model.n_components_  # one flow and the background's two
    3
    >>> from cliffmap.swgmm import undirected
    >>> undirected(model.covariances_).tolist()
    [False, True, True]
    """

    def __init__(
        self,
        method: str = "shrinkage",
        bandwidth: tuple[float, float] | None = None,
        prior_strength: float | str = "auto",
        prior_scale: float = 3.0,
        background: float = 0.14,
        max_iter: int = 200,
        tol: float = 1e-3,
        reg_covar: float = 1e-6,
        min_weight: float = 0.01,
        min_cluster_size: float = 2,
        max_points: int = 50_000,
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        # scikit-learn's rule: store every parameter as given, no logic
        self.method, self.bandwidth, self.background = method, bandwidth, background
        self.prior_strength, self.prior_scale = prior_strength, prior_scale
        self.max_iter, self.tol, self.reg_covar = max_iter, tol, reg_covar
        self.min_weight, self.min_cluster_size = min_weight, min_cluster_size
        self.max_points, self.random_state = max_points, random_state

    _estimator_type = "density_estimator"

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

    def __sklearn_tags__(self) -> Any:
        """scikit-learn's tags: an unsupervised density estimator of dense 2-feature data.

        ``positive_only``: speeds (column 1) must not be negative, so
        scikit-learn's checks shift their data to ``X >= 0``; orientations
        may be negative (they are wrapped).

        Returns
        -------
        sklearn.utils.Tags
        """
        from sklearn.utils import InputTags, Tags, TargetTags

        return Tags(
            estimator_type="density_estimator",
            target_tags=TargetTags(required=False),
            input_tags=InputTags(two_d_array=True, positive_only=True),
        )

    def __repr__(self) -> str:
        defaults = type(self)().get_params()
        changed = {k: v for k, v in self.get_params().items() if repr(v) != repr(defaults[k])}
        return f"SWGMM({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    def validated_params(self) -> dict[str, Any]:
        """The parameters, checked; a ``ValueError`` names the first bad one.

        Returns
        -------
        dict
            Every parameter, ``bandwidth`` as a tuple of float, ``method`` ``"cv"``
            (the name of ``"shrinkage"`` in cliffmap 0.3) as ``"shrinkage"``.
        """
        p = self.get_params()

        def number(name: str, low: float, high: float = np.inf, *, integer: bool = False) -> None:
            value = p[name]
            kind = numbers.Integral if integer else numbers.Real
            if (
                isinstance(value, bool)
                or not isinstance(value, kind)
                or not low <= cast(float, value) <= high
            ):
                what = "an integer" if integer else "a number"
                raise ValueError(f"SWGMM {name} must be {what} in [{low}, {high}], not {value!r}")

        if p["method"] == "cv":
            p["method"] = "shrinkage"
        if p["method"] not in METHODS:
            raise ValueError(f"SWGMM method must be one of {METHODS}, not {p['method']!r}")
        number("max_iter", 1, integer=True)
        number("max_points", 100, integer=True)
        number("tol", 0.0)
        number("reg_covar", 0.0)
        number("min_weight", 0.0, 0.5)
        number("min_cluster_size", 1.0)
        number("prior_scale", 1e-6, 1e6)
        number("background", 0.0, 0.5)
        h = p["bandwidth"]
        if h is not None:
            h = tuple(np.asarray(h, dtype=float).ravel())
            if len(h) != 2 or not all(np.isfinite(v) and 1e-6 <= v <= 1e3 for v in h):
                raise ValueError(
                    f"SWGMM bandwidth must be two numbers in [1e-6, 1e3] (rad, m/s), not {h!r}"
                )
        if p["prior_strength"] != "auto":
            number("prior_strength", 0.0, 1e6)
        return {**p, "bandwidth": h}

    def _check_is_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise _not_fitted_error()

    def _check_X_fitted(self, X: ArrayLike, min_samples: int = 0) -> NDArray[np.float64]:
        """``X`` for a fitted model's method: fitted first, then :func:`_check_X`."""
        self._check_is_fitted()
        return _check_X(X, min_samples=min_samples, n_features=self.n_features_in_)

    def fit(
        self,
        X: ArrayLike,
        y: object = None,
        sample_weight: ArrayLike | None = None,
        groups: ArrayLike | None = None,
    ) -> SWGMM:
        """Fit by Mean Shift then EM (:func:`cliffmap.fit.batch.fit_many`).

        Parameters
        ----------
        X : array_like, shape (n, 2)
            Observations (θ [rad], ρ [m/s] ≥ 0), finite; n >= 2, and at least
            2 of positive weight.
        y : ignored
        sample_weight : array_like, shape (n,), optional
            Non-negative weight (count) of each observation; a zero weight
            drops the observation, as scikit-learn's convention is.
        groups : array_like, shape (n,), optional
            Track id of each observation: ``"shrinkage"`` counts people by them.
            Without it, the rows are taken as a time series and held out in
            alternate blocks of consecutive rows.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            A bad parameter (:meth:`validated_params`), ``X``,
            ``sample_weight`` or ``groups``.
        TypeError
            Sparse ``X``, or entries of ``X`` that are not numbers.

        Warns
        -----
        ConvergenceWarning
            EM stopped at ``max_iter`` iterations.
        """
        params = self.validated_params()
        X = _check_X(X, min_samples=2)
        if np.any(X[:, 1] < 0):
            raise ValueError(
                "Negative values in data passed to SWGMM.fit: speeds (column 1 of X) "
                "must be non-negative"
            )
        sw = np.ones(len(X)) if sample_weight is None else np.asarray(sample_weight, float)
        if sw.shape != (len(X),):
            raise ValueError(
                f"sample_weight must have one weight per observation, shape ({len(X)},), "
                f"got {sw.shape}"
            )
        if not np.all(np.isfinite(sw) & (sw >= 0)):
            raise ValueError("sample_weight must be finite and non-negative")
        g = None if groups is None else np.asarray(groups)
        if g is not None and g.shape != (len(X),):
            raise ValueError(f"groups must have one entry per observation, got {g.shape}")
        if not np.any(sw):
            raise ValueError("sample_weight must contain at least one non-zero weight")
        keep = sw > 0
        if keep.sum() < 2:
            raise ValueError(
                f"SWGMM needs at least 2 observations of positive weight, got {keep.sum()}"
            )
        if not keep.all():
            X, sw, g = X[keep], sw[keep], None if g is None else g[keep]
        X = np.column_stack([wrap_angle(X[:, 0]), X[:, 1]])
        result = fit_many([X], params, [g], [sw])[0]
        self.weights_ = result.weights
        self.means_ = result.means
        self.covariances_ = result.covariances
        self.n_components_ = int(result.weights.size)
        self.n_flows_ = int(np.count_nonzero(~swgmm.undirected(result.covariances)))
        self.n_features_in_ = 2
        self.bandwidth_ = result.bandwidth
        self.prior_strength_ = result.prior_strength
        self.converged_ = result.converged
        self.n_iter_ = result.n_iter
        self.lower_bound_ = result.log_likelihood
        if not result.converged:
            warnings.warn(
                f"EM did not converge in max_iter={params['max_iter']} iterations "
                f"(tol={params['tol']}); raise max_iter or tol",
                ConvergenceWarning,
                stacklevel=2,
            )
        return self

    def score_samples(self, X: ArrayLike) -> NDArray[np.float64]:
        """Log-density of each observation (eq. 3, truncated to ρ ≥ 0).

        Parameters
        ----------
        X : array_like, shape (n, 2)
            (θ, ρ) rows, finite.

        Returns
        -------
        ndarray, shape (n,)
            ``-inf`` where ρ < 0.
        """
        X = self._check_X_fitted(X)
        return swgmm.logpdf(X, self.weights_, self.means_, self.covariances_)

    def score(self, X: ArrayLike, y: object = None) -> float:
        """Mean log-likelihood of ``X``, what grid searches maximise.

        Parameters
        ----------
        X : array_like, shape (n, 2)
            (θ, ρ) rows, finite; n >= 1.
        y : ignored

        Returns
        -------
        float
        """
        X = self._check_X_fitted(X, min_samples=1)
        return float(np.mean(self.score_samples(X)))

    def predict_proba(self, X: ArrayLike) -> NDArray[np.float64]:
        """Posterior probability of each component for each observation.

        Parameters
        ----------
        X
            As in :meth:`score_samples`.

        Returns
        -------
        ndarray, shape (n, J)
        """
        X = self._check_X_fitted(X)
        log_joint = swgmm.component_logpdf(X, self.means_, self.covariances_)
        log_joint = log_joint + np.log(self.weights_)[None, :]
        peak = log_joint.max(axis=1, keepdims=True)
        peak = np.where(np.isfinite(peak), peak, 0.0)
        joint = np.exp(log_joint - peak)
        total = joint.sum(axis=1, keepdims=True)
        return np.divide(
            joint, total, out=np.full_like(joint, 1.0 / joint.shape[1]), where=total > 0
        )

    def predict(self, X: ArrayLike) -> NDArray[np.int64]:
        """Index of each observation's most probable component (argmax of :meth:`predict_proba`).

        Parameters
        ----------
        X : array_like, shape (n, 2)
            (θ, ρ) rows, as in :meth:`predict_proba`.

        Returns
        -------
        ndarray of int, shape (n,)
            Indices into ``weights_``; the undirected background components
            count like the flows.
        """
        return np.argmax(self.predict_proba(X), axis=1)

    def sample(self, n_samples: int = 1) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Draw ``n_samples`` observations; returns ``(X, labels)`` like GaussianMixture."""
        self._check_is_fitted()
        rng = np.random.default_rng(self.random_state)
        return swgmm.sample(n_samples, self.weights_, self.means_, self.covariances_, rng)

    def _n_parameters(self) -> int:
        """Free parameters: J−1 weights, 2J means, 3J covariance entries."""
        return 6 * self.n_components_ - 1

    def bic(self, X: ArrayLike) -> float:
        """Bayesian information criterion, ``-2 log L + p log n`` with ``p = 6J - 1``."""
        X = self._check_X_fitted(X, min_samples=1)
        return float(-2.0 * self.score(X) * len(X) + self._n_parameters() * np.log(len(X)))

    def aic(self, X: ArrayLike) -> float:
        """Akaike information criterion, ``-2 log L + 2p`` with ``p = 6J - 1``."""
        X = self._check_X_fitted(X, min_samples=1)
        return float(-2.0 * self.score(X) * len(X) + 2 * self._n_parameters())
