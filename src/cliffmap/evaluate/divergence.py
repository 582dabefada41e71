r"""The k-nearest-neighbour divergence estimator on the cylinder (paper eq. 19).

Wang, Kulkarni and Verdú (2009, eq. 5) estimate the Kullback–Leibler
divergence :math:`D(p\|q)` from samples only: with :math:`X_1..X_n \sim p`
(the observations) and :math:`Y_1..Y_m \sim q` (e.g. samples drawn from the
map),

.. math:: \hat D_{n,m}(p\|q) = \frac{d}{n} \sum_{i=1}^{n}
          \log\frac{\nu_k(i)}{\rho_k(i)} + \log\frac{m}{n-1},

where :math:`\rho_k(i)` is the distance from :math:`X_i` to its k-th nearest
neighbour in :math:`\{X_j\}_{j \ne i}` and :math:`\nu_k(i)` the distance to
its k-th nearest neighbour in :math:`\{Y_j\}`.  It is the plug-in of the k-NN
density estimates :math:`\hat p(X_i) = k / ((n-1) c_d \rho_k^d)` and
:math:`\hat q(X_i) = k / (m c_d \nu_k^d)` (the unit-ball volume :math:`c_d`
and k cancel); it is asymptotically unbiased and mean-square consistent for
fixed k, and not guaranteed to be non-negative on finite samples.  Kucner
et al. (RA-L 2017, Sec. IV-A, eq. 19) use it with :math:`\log_2` (bits) and
d = 2 to compare the observations :math:`(\theta, \rho)` at a location with
virtual observations sampled from the CLiFF-map there.

On the cylinder :math:`S^1 \times \mathbb{R}` the metric is periodic in θ:
the neighbour search uses :class:`scipy.spatial.cKDTree` with ``boxsize``
:math:`2\pi` (times the axis scale) on the periodic axes and ``0`` on the
others.  A zero entry of ``boxsize`` means "this axis is not periodic": that is
not in the docstring of scipy 1.17, which only says "toroidal", but it is what
the code does (``periodic_mask = boxsize > 0``) and scipy's own test suite
builds ``boxsize=(2.0, 0.0)`` ("skip a dimension"); ``tests/test_divergence.py``
pins it against brute-force distances.  (``np.inf`` instead of 0 silently
returns infinite distances.)

Ties (exactly duplicated samples, e.g. from quantised sensors) give
:math:`\rho_k = 0` or :math:`\nu_k = 0`, hence ``inf`` or ``nan``; see the
``ties`` parameter of :func:`knn_divergence`.  A tie policy only makes the
number finite: on quantised data the estimate mostly measures the grid, so
dequantise the observations first (:ref:`def-quantization`, ``docs/definitions.md``) and report
:attr:`DivergenceResult.n_ties` next to the value.

Hand-written on scipy rather than using the ``universal-divergence`` package:
that one is Euclidean only, loops in Python per sample and returns ``nan`` on
ties (:ref:`def-knn`, ``docs/definitions.md``); it serves as a test oracle.

References
----------
Q. Wang, S. R. Kulkarni, S. Verdú, "Divergence estimation for multidimensional
densities via k-nearest-neighbor distances", IEEE Trans. Inf. Theory 55(5),
2392–2405, 2009, eq. 5.

T. P. Kucner et al., "Enabling Flow Awareness for Mobile Robots in Partially
Observable Environments", IEEE RA-L 2(2), 2017, eq. 19.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from cliffmap._signature import same_parameters_as
from cliffmap.circular import TWO_PI, circular_std
from cliffmap.errors import InputError

__all__ = [
    "DivergenceResult",
    "default_scale",
    "knn_divergence",
    "knn_divergence_details",
]

#: Tie policies of :func:`knn_divergence`.
TIE_POLICIES = ("jitter", "drop", "raise")

#: Half-width of the jitter added to tied samples by ``ties="jitter"``, as a
#: fraction of the median nearest-neighbour distance between distinct samples.
JITTER_FRACTION = 1e-6

#: Largest spread used for a periodic axis by :func:`default_scale`: the
#: standard deviation :math:`2\pi/\sqrt{12} = \pi/\sqrt 3` of a uniform angle
#: on an interval of length :math:`2\pi`.
MAX_ANGULAR_SPREAD = math.pi / math.sqrt(3.0)

#: Rounds of re-jittering before giving up (a tie surviving one round of
#: continuous noise has probability zero in exact arithmetic).
_MAX_JITTER_ROUNDS = 8


@dataclass(frozen=True)
class DivergenceResult:
    r"""A divergence estimate with the sample sizes it rests on.

    Attributes
    ----------
    value : float
        :math:`\hat D(p\|q)` in units of ``log(base)`` (bits for base 2).
    n : int
        Samples of X (p) used, after ``ties="drop"``.
    m : int
        Samples of Y (q) used, after ``ties="drop"``.
    k : int
        Neighbour order.
    d : int
        Dimension (columns of X).
    n_ties : int
        Samples of X and Y together that coincide exactly with another sample
        of X or Y (after scaling and wrapping), counted before the tie policy.
    n_dropped : int
        Samples removed by ``ties="drop"`` (0 for the other policies).
    ties : str
        The tie policy used.
    base : float
        Base of the logarithm.
    scale : tuple of float
        Per-axis factors applied before the neighbour search.
    """

    value: float
    n: int
    m: int
    k: int
    d: int
    n_ties: int
    n_dropped: int
    ties: str
    base: float
    scale: tuple[float, ...]

    def __float__(self) -> float:
        return float(self.value)


# --------------------------------------------------------------------------- validation


def _as_samples(a: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a numeric array of shape (n, d): {exc}") from None
    if arr.ndim != 2:
        raise InputError(
            f"{name} must have shape (n, d), got {arr.ndim}-D shape {arr.shape}"
            + ("; use .reshape(-1, 1) for one column" if arr.ndim == 1 else "")
        )
    if arr.shape[1] == 0:
        raise InputError(f"{name} has no columns")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InputError(
            f"{name} has {int(bad.sum())} non-finite value(s), first at row {row}, column {col}"
        )
    return arr


def _as_periodic(periodic: bool | Sequence[bool] | NDArray[np.bool_], d: int) -> NDArray[np.bool_]:
    if isinstance(periodic, bool | np.bool_):
        return np.full(d, bool(periodic))
    mask = np.asarray(periodic)
    if mask.ndim != 1 or mask.size != d or mask.dtype != bool:
        raise InputError(
            f"periodic must be a bool or a sequence of {d} bools (one per column), got {periodic!r}"
        )
    return mask


def _as_k(k: object) -> int:
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or int(k) < 1:
        raise InputError(f"k must be a positive integer, got {k!r}")
    return int(k)


def _as_base(base: object) -> float:
    try:
        b = float(base)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"base must be a positive number other than 1, got {base!r}") from None
    if not (math.isfinite(b) and b > 0 and b != 1):
        raise InputError(f"base must be a positive number other than 1, got {base!r}")
    return b


def _as_scale(scale: ArrayLike, d: int) -> NDArray[np.float64]:
    try:
        s = np.broadcast_to(np.asarray(scale, dtype=float), (d,)).copy()
    except (TypeError, ValueError):
        raise InputError(
            f"scale must be a positive number or {d} positive numbers (one per column), "
            f"got {scale!r}"
        ) from None
    if not np.all(np.isfinite(s) & (s > 0)):
        raise InputError(f"scale must be positive and finite, got {scale!r}")
    return s


def _wrap(u: NDArray[np.float64], period: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """``u mod period`` in ``[0, period)`` (``np.mod`` can round up to ``period``)."""
    w = np.mod(u, period)
    return np.where(w >= period, 0.0, w) + 0.0  # "+ 0.0" turns -0.0 into 0.0


# --------------------------------------------------------------------------- building blocks


def default_scale(
    X: ArrayLike, Y: ArrayLike, periodic: bool | Sequence[bool] | NDArray[np.bool_] = (True, False)
) -> NDArray[np.float64]:
    r"""Per-axis factors that give every axis the spread of the orientation.

    Periodic axes keep their units (factor 1, so the period stays
    :math:`2\pi`).  Each non-periodic axis j is multiplied by

    .. math:: s_j = \sigma_\mathrm{ref} / \operatorname{sd}_j,

    where :math:`\operatorname{sd}_j` is the standard deviation of the pooled
    sample :math:`X \cup Y` on axis j and :math:`\sigma_\mathrm{ref}` is the
    circular standard deviation :math:`\sqrt{-2\ln\bar R}` of the pooled
    periodic axes (averaged over them), capped at :data:`MAX_ANGULAR_SPREAD`
    (a uniform angle), or 1 without periodic axes.  An axis without spread
    keeps factor 1.  This is a diagonal form of the pooled whitening that
    Wang et al. (2009) propose, restricted so that θ stays periodic: the
    estimate is invariant to the units asymptotically, but on finite samples
    the neighbour ordering depends on them (rad against m/s), and axes of
    equal spread let neither one dominate the search.

    Parameters
    ----------
    X : array_like, shape (n, d)
        Samples of p.
    Y : array_like, shape (m, d)
        Samples of q.
    periodic : bool or sequence of bool
        Which axes are angles (periodic with :math:`2\pi`); default θ yes, speed no.

    Returns
    -------
    numpy.ndarray, shape (d,)
    """
    X = _as_samples(X, "X")
    Y = _as_samples(Y, "Y")
    if X.shape[1] != Y.shape[1]:
        raise InputError(f"X has {X.shape[1]} columns but Y has {Y.shape[1]}")
    mask = _as_periodic(periodic, X.shape[1])
    Z = np.concatenate([X, Y])
    spreads = [
        min(float(circular_std(_wrap(Z[:, j], TWO_PI))), MAX_ANGULAR_SPREAD)
        for j in np.flatnonzero(mask)
    ]
    ref = float(np.mean(spreads)) if spreads else 1.0
    if not ref > 0:
        ref = 1.0
    scale = np.ones(X.shape[1])
    for j in np.flatnonzero(~mask):
        sd = float(np.std(Z[:, j]))
        if sd > 0:
            scale[j] = ref / sd
    return scale


def _tied(U: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Rows of ``U`` equal to at least one other row."""
    _, inverse, counts = np.unique(U, axis=0, return_inverse=True, return_counts=True)
    return counts[inverse.ravel()] > 1


def _first_occurrence(U: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Keep-mask selecting the first of every group of equal rows of ``U``."""
    _, first = np.unique(U, axis=0, return_index=True)
    keep = np.zeros(len(U), dtype=bool)
    keep[first] = True
    return keep


def _jitter(
    U: NDArray[np.float64],
    tied: NDArray[np.bool_],
    boxsize: NDArray[np.float64],
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    r"""Add :math:`\mathcal{U}(-\delta, \delta)` to every coordinate of the tied rows.

    :math:`\delta` is :data:`JITTER_FRACTION` times the median distance from
    each distinct row to its nearest distinct row (the typical spacing of
    the data, hence at or above its resolution).  Periodic coordinates are
    wrapped back into ``[0, boxsize)``.
    """
    distinct = np.unique(U, axis=0)
    if len(distinct) >= 2:
        spacing, _ = cKDTree(distinct, boxsize=boxsize).query(distinct, k=[2], workers=-1)
        typical = float(np.median(spacing))
    else:  # every sample identical: fall back to the coordinates' magnitude
        typical = float(max(np.max(np.abs(distinct)), 1.0))
    delta = JITTER_FRACTION * typical
    out = U.copy()
    out[tied] += rng.uniform(-delta, delta, size=(int(tied.sum()), U.shape[1]))
    periodic = boxsize > 0
    out[:, periodic] = _wrap(out[:, periodic], boxsize[periodic])
    return out


def _knn_distances(
    UX: NDArray[np.float64],
    UY: NDArray[np.float64],
    k: int,
    boxsize: NDArray[np.float64],
    skip_coincident: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r""":math:`\rho_k(i)` and :math:`\nu_k(i)` for every row of ``UX``, one query per tree.

    ``X_i`` itself is the first hit of the query in X (distance 0), so
    :math:`\rho_k` is the (k+1)-th distance.  With ``skip_coincident`` (used
    after ``ties="drop"``, when Y has no duplicates) a Y sample exactly at
    ``X_i`` is not counted, so :math:`\nu_k` is then the (k+1)-th distance.
    """
    rho = cKDTree(UX, boxsize=boxsize).query(UX, k=[k + 1], workers=-1)[0][:, 0]
    tree_y = cKDTree(UY, boxsize=boxsize)
    if not skip_coincident:
        nu = tree_y.query(UX, k=[k], workers=-1)[0][:, 0]
        return rho, nu
    orders = sorted({1, k, k + 1})
    dist = tree_y.query(UX, k=orders, workers=-1)[0]
    nearest = dist[:, orders.index(1)]
    nu = np.where(nearest == 0, dist[:, orders.index(k + 1)], dist[:, orders.index(k)])
    return rho, nu


# --------------------------------------------------------------------------- public API


def knn_divergence_details(
    X: ArrayLike,
    Y: ArrayLike,
    k: int = 1,
    *,
    periodic: bool | Sequence[bool] = (True, False),
    scale: ArrayLike | None = None,
    base: float = 2,
    ties: str = "jitter",
    random_state: int | np.random.Generator | None = 0,
) -> DivergenceResult:
    r"""k-NN estimate of :math:`D(p\|q)` with its sample sizes and tie count.

    Same parameters as :func:`knn_divergence`, which returns only
    ``.value``.  Report ``n``, ``m`` and ``n_ties`` next to every divergence:
    the estimator is biased on small samples (:ref:`def-knn`, ``docs/definitions.md``).

    Parameters
    ----------
    X, Y, k, periodic, scale, base, ties, random_state
        As in :func:`knn_divergence`.

    Returns
    -------
    DivergenceResult
    """
    X = _as_samples(X, "X")
    Y = _as_samples(Y, "Y")
    if X.shape[1] != Y.shape[1]:
        raise InputError(f"X has {X.shape[1]} columns but Y has {Y.shape[1]}; they must match")
    d = X.shape[1]
    k = _as_k(k)
    mask = _as_periodic(periodic, d)
    b = _as_base(base)
    if ties not in TIE_POLICIES:
        raise InputError(f"ties must be one of {', '.join(TIE_POLICIES)}; got {ties!r}")
    n, m = len(X), len(Y)
    if n < k + 1:
        raise InputError(f"X needs at least k + 1 = {k + 1} samples, got {n}")
    if m < k:
        raise InputError(f"Y needs at least k = {k} samples, got {m}")
    s = default_scale(X, Y, mask) if scale is None else _as_scale(scale, d)

    # Scaled coordinates; periodic axes wrapped into [0, 2π·s).
    boxsize = np.where(mask, TWO_PI * s, 0.0)
    UX, UY = X * s, Y * s
    UX[:, mask] = _wrap(UX[:, mask], boxsize[mask])
    UY[:, mask] = _wrap(UY[:, mask], boxsize[mask])
    UX, UY = UX + 0.0, UY + 0.0

    tied = _tied(np.concatenate([UX, UY]))
    n_ties = int(tied.sum())
    n_dropped = 0
    skip_coincident = False
    if n_ties and ties == "raise":
        raise InputError(
            f"{n_ties} of the {n + m} samples of X and Y coincide exactly with another "
            "sample; the k-NN estimator is undefined on ties (dequantise the data, "
            "or pass ties='jitter' or ties='drop')"
        )
    if n_ties and ties == "jitter":
        rng = np.random.default_rng(random_state)
        U = np.concatenate([UX, UY])
        for _ in range(_MAX_JITTER_ROUNDS):
            U = _jitter(U, tied, boxsize, rng)
            tied = _tied(U)
            if not tied.any():
                break
        else:  # pragma: no cover - needs a tie to survive 8 rounds of continuous noise
            raise RuntimeError("jittering did not separate the tied samples")
        UX, UY = U[:n], U[n:]
    elif n_ties and ties == "drop":
        keep_x, keep_y = _first_occurrence(UX), _first_occurrence(UY)
        UX, UY = UX[keep_x], UY[keep_y]
        n_dropped = (n - len(UX)) + (m - len(UY))
        n, m = len(UX), len(UY)
        skip_coincident = True
        if n < k + 1:
            raise InputError(
                f"after dropping ties X has {n} distinct samples; k + 1 = {k + 1} needed"
            )
        if m < k + 1:
            raise InputError(
                f"after dropping ties Y has {m} distinct samples; k + 1 = {k + 1} needed"
            )

    rho, nu = _knn_distances(UX, UY, k, boxsize, skip_coincident)
    if not (np.all(rho > 0) and np.all(nu > 0) and np.all(np.isfinite(nu))):
        raise InputError(  # pragma: no cover - only on subnormal spacings
            "zero or infinite nearest-neighbour distances remain; the samples are too "
            "close together to separate in double precision"
        )
    value = (d * np.mean(np.log(nu / rho)) + math.log(m / (n - 1))) / math.log(b)
    sizes = {"n": n, "m": m, "k": k, "d": d, "n_ties": n_ties, "n_dropped": n_dropped}
    scale = tuple(float(v) for v in s)
    return DivergenceResult(value=float(value), **sizes, ties=ties, base=b, scale=scale)


@same_parameters_as(knn_divergence_details)
def knn_divergence(*args: Any, **kwargs: Any) -> float:
    r"""k-NN estimate of the divergence :math:`D(p\|q)` (paper eq. 19; Wang et al. 2009, eq. 5).

    .. math:: \hat D_{n,m}(p\|q) = \frac{d}{n} \sum_{i=1}^{n}
              \log_b\frac{\nu_k(i)}{\rho_k(i)} + \log_b\frac{m}{n-1}

    with :math:`\rho_k(i)` the distance from :math:`X_i` to its k-th nearest
    neighbour among the other X samples and :math:`\nu_k(i)` that to its k-th
    nearest neighbour among the Y samples, measured on the cylinder (periodic
    axes wrap with period :math:`2\pi`) after multiplying each axis by
    ``scale``.

    Parameters
    ----------
    X : array_like, shape (n, d)
        Samples of p, e.g. the observations :math:`(\theta, \rho)` at a
        location.  ``n >= k + 1``.
    Y : array_like, shape (m, d)
        Samples of q, e.g. drawn from the map there.  ``m >= k``.
    k : int
        Neighbour order (the paper leaves it open; 1 by default).
    periodic : bool or sequence of bool
        Which axes are angles in radians, periodic with :math:`2\pi`
        (default: θ periodic, speed not).  Their values are taken modulo
        :math:`2\pi`, so ``[-π, π)`` input is fine.
    scale : float or array_like of d floats, optional
        Factors applied to the axes before the neighbour search (a periodic
        axis then has period :math:`2\pi s`).  The divergence itself does not
        depend on them, the finite-sample estimate does.  ``None`` (default)
        uses :func:`default_scale`: θ in radians and each non-periodic axis
        standardised to the circular standard deviation of θ, computed on the
        pooled X and Y.  Pass ``1`` for the raw units, and a fixed scale to
        compare estimates made on different data with the same metric.
    base : float
        Base of the logarithm: 2 (bits, as in the paper) or ``math.e`` (nats).
    ties : {"jitter", "drop", "raise"}
        What to do with samples that coincide exactly (after scaling) with
        another sample of X or Y, which make :math:`\rho_k` or :math:`\nu_k`
        zero and the estimate infinite or undefined:

        * ``"jitter"`` (default): add seeded uniform noise of half-width
          :data:`JITTER_FRACTION` (1e-6) times the median nearest-neighbour
          distance between distinct samples, to the tied samples only;
          untied samples are untouched, so data without ties give exactly the
          plain estimate.  The noise is far below the data's resolution, so a
          sample repeated in X but absent from Y contributes a large
          :math:`\log(\nu/\rho)`, as it should (an atom of p where q has
          none has infinite divergence).
        * ``"drop"``: keep one of each group of equal samples within X and
          within Y, and ignore a Y sample that coincides with :math:`X_i`
          when finding :math:`\nu_k(i)`; n and m then count distinct samples.
        * ``"raise"``: raise :class:`~cliffmap.errors.InputError` (a
          ``ValueError``) if there is any tie.

        Either fix only makes the number finite, not meaningful: on quantised
        data the estimate measures the grid.  Measured on two samples
        (n = 500, m = 800, k = 2) whose continuous estimate is -0.003 bits,
        rounded to a 0.1 grid (1261 of 1300 samples tied): -1.11 bits with
        ``"jitter"``, +0.09 bits with ``"drop"`` (n = 120, m = 136 left).
        Dequantise the observations first (:ref:`def-quantization`,
        ``docs/definitions.md``).  The number of tied samples is in :attr:`DivergenceResult.n_ties`
        (:func:`knn_divergence_details`).
    random_state : int, numpy.random.Generator or None
        Seed of the jitter (only used when there are ties).

    Returns
    -------
    float
        The estimate in units of :math:`\log(\mathrm{base})`; it can be
        negative on finite samples.

    Raises
    ------
    cliffmap.errors.InputError
        On malformed input (shape, non-finite values, too few samples, bad
        option) and, with ``ties="raise"``, on ties.

    See Also
    --------
    knn_divergence_details : the same estimate with n, m, k and the tie count.

    Notes
    -----
    Neighbours are found with two :class:`scipy.spatial.cKDTree` queries
    (``k=[k + 1]`` in X, whose first hit is :math:`X_i` itself, and ``k=[k]``
    in Y), in C++ with ``workers=-1``: :math:`O((n + m)\log(n + m))`.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = np.column_stack([rng.normal(0.0, 0.3, 2000) % (2 * np.pi), rng.normal(1.0, 0.2, 2000)])
    >>> Y = np.column_stack([rng.normal(0.0, 0.3, 2000) % (2 * np.pi), rng.normal(1.0, 0.2, 2000)])
    >>> abs(knn_divergence(X, Y)) < 0.1
    True
    """
    return knn_divergence_details(*args, **kwargs).value
