r"""Dense maps from sparse ones: Monte Carlo and Nadaraya–Watson imputation (paper Sec. III-D).

Both methods fill every target location from the measured locations around
it, weighted by a Gaussian kernel of the distance :math:`R_i = |l^A - l_i|`,
and refit an SWGMM to *virtual observations*:

**Monte Carlo** (Sec. III-D-1).  A source location is drawn with probability
:math:`\propto \bar q_i K(R_i)`, :math:`K(R) = \mathcal{N}(R; 0, \sigma)`
(eq. 13); with probability :math:`\bar p_i` it yields a velocity drawn from
its SWGMM (eq. 14), otherwise an *empty* observation (no motion).  Draws
continue until ``n_samples`` velocities are collected (sampled directly in
distribution, see :func:`_monte_carlo`); the imputed :math:`\bar p` is the
share of non-empty draws.  Trust (eq. 15):
:math:`\hat t = M / \sum_{i=1}^{M} (R_i + 1)` over the ``M`` draws.

**Nadaraya–Watson** (Sec. III-D-2).  One observation is drawn from every
source (empty with probability :math:`1 - \bar p_i`, and discarded); their
kernel-weighted mean (eq. 16), weights :math:`K(R_i / \bar q_i)`, is one
virtual observation (rounds with no moving source are skipped, sampled
exactly as in :func:`_nadaraya_watson`); the imputed p̄ is the kernel-weighted
mean of the sources' p̄ — the weighted *circular* mean for θ, the weighted
arithmetic mean for ρ.  Repeating that ``n_samples`` times gives the sample
the SWGMM is fitted to.  Trust (eqs. 17–18): with :math:`I_i = [R_i < 3\sigma]`,
:math:`\hat t = \sum_i I_i / \sum_i I_i (R_i + 1)`.

With an occupancy grid (:mod:`cliffmap.occupancy`), a target draws only from
the sources it has a line of sight to: MC never chooses, and NW gives no
weight to, a source behind a wall, and both trust factors are computed over
the visible sources.  A target that sees no source (or lies in an occupied
cell) gets no mixture, p̄ = NaN and trust 0.

Sources are the locations with a distribution; locations that were observed
but saw no motion (p̄ = 0) contribute empty observations.  Measured locations
that are nodes of the dense grid keep their own model and trust 1 (a robot's
way-points usually are not: then every dense location is imputed).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cliffmap import swgmm
from cliffmap._compat import renamed_keywords
from cliffmap.build.driver import DEFAULT_MIN_OBSERVATIONS, fit_locations
from cliffmap.circular import circular_mean
from cliffmap.errors import InputError
from cliffmap.grid import Grid
from cliffmap.map import CliffMap
from cliffmap.occupancy import OccupancyGrid, mask_occupied

__all__ = ["MIN_MOVING", "impute", "sparse_map", "subgrid", "trust_mc", "trust_nw"]

#: A target whose draws move with a smaller probability gets no mixture: it
#: would take more than 10¹² draws to collect its velocities.
MIN_MOVING = 1e-12


def subgrid(cliffmap: CliffMap, spacing: float) -> tuple[NDArray[np.int64], tuple[int, int]]:
    """Indices of a regular map's locations on a ``spacing``-metre sub-grid, and its shape.

    The sub-grid starts at the map's first location (the lower-left corner);
    ``spacing`` must be a whole multiple of the map's step.

    Parameters
    ----------
    cliffmap : CliffMap
        A map on a regular grid.
    spacing : float
        Sub-grid spacing, m; a whole multiple of the map's step.
    """
    step = float(cliffmap.dataset.attrs.get("step", np.nan))
    if cliffmap.grid_shape is None or not np.isfinite(step):
        raise InputError("a sparse sub-grid needs a map on a regular grid")
    ratio = spacing / step
    if not (ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
        raise InputError(f"spacing {spacing} m is not a whole multiple of the step {step} m")
    every = round(ratio)
    ny, nx = cliffmap.grid_shape
    rows, cols = np.arange(0, ny, every), np.arange(0, nx, every)
    return (rows[:, None] * nx + cols[None, :]).ravel(), (rows.size, cols.size)


def sparse_map(cliffmap: CliffMap, spacing: float) -> CliffMap:
    """Keep the locations of a regular map on a ``spacing``-metre sub-grid (:func:`subgrid`).

    Parameters
    ----------
    cliffmap, spacing
        As in :func:`subgrid`.
    """
    keep, (n_rows, n_cols) = subgrid(cliffmap, spacing)
    step = float(cliffmap.dataset.attrs["step"])
    ds = cliffmap.dataset.isel(location=keep)
    ds.attrs = dict(ds.attrs)  # isel shares the attrs dict with the dense map
    ds.attrs.update(
        {
            "step": float(spacing),
            "dense_step": step,
            "dense_bounds": [
                float(cliffmap.x.min()),
                float(cliffmap.x.max()),
                float(cliffmap.y.min()),
                float(cliffmap.y.max()),
            ],
            "grid_ny": int(n_rows),
            "grid_nx": int(n_cols),
        }
    )
    return CliffMap(ds)


def _kernel_log_weights(distance: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """``log N(R; 0, σ)`` up to a constant (the constant cancels in every use)."""
    return -0.5 * (distance / sigma) ** 2


def trust_mc(distances: NDArray[np.float64], counts: ArrayLike | None = None) -> float:
    """Eq. 15: ``M / Σ (R_i + 1)`` over the distances of the ``M`` draws.

    With ``counts``, ``distances[j]`` stands for ``counts[j]`` draws (fractional
    counts give the expectation).

    Parameters
    ----------
    distances : ndarray, shape (M,)
        Distance :math:`R_i` of each draw's source to the target, m.
    counts : ndarray, shape (M,), optional
        How many draws each distance stands for; default one each.
    """
    n = np.ones_like(distances) if counts is None else np.asarray(counts, dtype=float)
    return float(n.sum() / np.dot(n, distances + 1.0))


def trust_nw(distances: NDArray[np.float64], sigma: float) -> float:
    """Eqs. 17–18: ``Σ I_i / Σ I_i (R_i + 1)`` with ``I_i = [R_i < 3σ]`` (0 if none).

    Parameters
    ----------
    distances : ndarray, shape (n,)
        Distance :math:`R_i` of each source to the target, m.
    sigma : float
        σ of the kernel, m.
    """
    near = distances < 3.0 * sigma
    return float(near.sum() / np.sum(distances[near] + 1.0)) if near.any() else 0.0


class _Sources:
    """The measured locations, ready for drawing."""

    def __init__(self, cliffmap: CliffMap) -> None:
        ds = cliffmap.dataset
        observed = np.isfinite(ds["motion_probability"].to_numpy())
        self.index = np.flatnonzero(observed)
        self.x, self.y = cliffmap.x[self.index], cliffmap.y[self.index]
        n = ds["n_components"].to_numpy()[self.index]
        self.p = np.where(n > 0, ds["motion_probability"].to_numpy()[self.index], 0.0)
        self.q = np.nan_to_num(ds["observation_ratio"].to_numpy()[self.index], nan=1.0)
        self.mixtures = [cliffmap.mixture(int(i)) for i in self.index]

    def subset(self, keep: NDArray[np.bool_]) -> _Sources:
        """The sources where ``keep`` holds (e.g. those a target can see)."""
        out = copy.copy(self)
        for name in ("index", "x", "y", "p", "q"):
            setattr(out, name, getattr(self, name)[keep])
        out.mixtures = [m for m, k in zip(self.mixtures, keep, strict=True) if k]
        return out

    def draw(self, which: NDArray[np.int64], rng: np.random.Generator) -> NDArray[np.float64]:
        """One velocity from each listed source's SWGMM, shape (len(which), 2)."""
        out = np.empty((which.size, 2))
        for source in np.unique(which):
            rows = np.flatnonzero(which == source)
            out[rows], _ = swgmm.sample(rows.size, *self.mixtures[int(source)], random_state=rng)
        return out


def _monte_carlo(
    sources: _Sources, x: float, y: float, sigma: float, n_samples: int, rng: np.random.Generator
) -> tuple[NDArray[np.float64], float, float]:
    """Virtual velocities, p̄ and trust at one target.

    Drawing sources one at a time until ``n_samples`` are moving is, in
    distribution, the same as: the moving draws' sources i.i.d. with
    probability ∝ prob_i p̄_i; the number of empty draws before the
    ``n_samples``-th moving one negative binomial with success probability
    P = Σ prob_i p̄_i; their sources multinomial ∝ prob_i (1 − p̄_i).  That is
    what is done: O(n_samples + sources) instead of O(n_samples / P) draws
    (P is about 0.001 on an Edinburgh day).
    """
    distance = np.hypot(sources.x - x, sources.y - y)
    with np.errstate(divide="ignore"):
        log_w = np.log(sources.q) + _kernel_log_weights(distance, sigma)
    prob = np.exp(log_w - log_w.max())
    prob /= prob.sum()
    moving_mass = prob * sources.p
    p_move = float(moving_mass.sum())
    if p_move < MIN_MOVING:  # (practically) never motion: the limits of p̄ and eq. 15
        return np.empty((0, 2)), p_move, trust_mc(distance, prob)
    which = rng.choice(sources.index.size, size=n_samples, p=moving_mass / p_move)
    n_empty = int(rng.negative_binomial(n_samples, p_move)) if p_move < 1 else 0
    empty_mass = prob * (1.0 - sources.p)
    empty_from = (
        rng.multinomial(n_empty, empty_mass / empty_mass.sum())
        if n_empty
        else np.zeros(prob.size, dtype=np.int64)
    )
    draws_from = np.bincount(which, minlength=prob.size) + empty_from
    trust = trust_mc(distance, draws_from)
    return sources.draw(which, rng), n_samples / (n_samples + n_empty), trust


def _nadaraya_watson(
    sources: _Sources, x: float, y: float, sigma: float, n_samples: int, rng: np.random.Generator
) -> tuple[NDArray[np.float64], float, float]:
    """Virtual velocities (kernel-weighted means of one draw per source), p̄ and trust.

    A round where every source draws "empty" gives no virtual observation, and
    with Edinburgh's p̄ ≈ 0.001 almost all rounds are empty.  So rounds are
    drawn *conditioned on at least one moving source*, exactly: the first
    moving source ``J`` has probability ∝ p_j Π_{i<j} (1 − p_i); sources after
    it move independently with their p̄.  ``n_samples`` rounds give
    ``n_samples`` virtual observations.
    """
    distance = np.hypot(sources.x - x, sources.y - y)
    with np.errstate(divide="ignore"):
        log_k = _kernel_log_weights(distance / np.maximum(sources.q, 1e-12), sigma)
    k = np.exp(log_k - log_k.max())
    near = k > 1e-12
    p_bar = float(np.sum(k[near] * sources.p[near]) / np.sum(k[near]))
    active = np.flatnonzero(near & (sources.p > 0))
    if active.size == 0 or p_bar < MIN_MOVING:
        return np.empty((0, 2)), p_bar, trust_nw(distance, sigma)
    p = sources.p[active]
    survive = np.concatenate([[1.0], np.cumprod(1.0 - p)[:-1]])
    first = np.cumsum(p * survive)
    first_moving = np.minimum(
        np.searchsorted(first / first[-1], rng.random(n_samples), side="right"), active.size - 1
    )
    column = np.arange(active.size)[None, :]
    moving = (column == first_moving[:, None]) | (
        (column > first_moving[:, None]) & (rng.random((n_samples, active.size)) < p[None, :])
    )
    rounds, slots = np.nonzero(moving)
    draws = np.zeros((n_samples, active.size, 2))
    draws[rounds, slots] = sources.draw(active[slots], rng)
    w = k[active][None, :] * moving
    theta = circular_mean(draws[..., 0], weights=w, axis=1)
    speed = (w * draws[..., 1]).sum(1) / w.sum(axis=1)
    X = np.column_stack([theta, speed])
    return X, p_bar, trust_nw(distance, sigma)


@renamed_keywords(method="imputer")
def impute(
    sparse: CliffMap,
    imputer: str = "mc",
    kernel: float = 0.5,
    *,
    step: float | None = None,
    bounds: tuple[float, float, float, float] | None = None,
    n_samples: int = 500,
    random_state: int = 0,
    jobs: int = 1,
    progress: bool = False,
    occupancy: OccupancyGrid | None = None,
    fit_params: dict[str, Any] | None = None,
) -> CliffMap:
    """A dense map from a sparse one, by Monte Carlo or Nadaraya–Watson imputation.

    Parameters
    ----------
    sparse : CliffMap
        The measured map (e.g. :func:`sparse_map` of a dense one, or a map
        at robot way-points).
    imputer : {"mc", "nw"}
    kernel : float
        σ of the Gaussian kernel, m.
    step, bounds : optional
        The dense grid; default the step and extent of the map the sparse one
        came from (``attrs["dense_step"]``, ``attrs["dense_bounds"]``), else
        half the sparse step over the sparse map's extent.
    n_samples : int
        Virtual velocities fitted at each target.
    random_state : int
        Seed; target ``t`` uses its own stream ``(random_state, t)``, so the
        result does not depend on ``jobs``.
    occupancy : OccupancyGrid, optional
        Walls: a target uses only the sources it has a line of sight to; the
        dense map records the grid and skips its occupied locations
        (:func:`~cliffmap.occupancy.mask_occupied`).  Default: the grid the
        sparse map records (a map built with walls is imputed with them).
    fit_params : dict, optional
        :class:`~cliffmap.fit.SWGMM` parameters of the imputed mixtures (e.g.
        ``{"method": "paper"}``).
    jobs : int
        Parallel processes (``-1``: all cores).
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    CliffMap
        Measured locations keep their model and trust 1; the others get the
        imputed SWGMM, p̄, trust, and q̄ = NaN (not observed).
    """
    if imputer not in ("mc", "nw"):
        raise InputError(f"imputer must be 'mc' or 'nw', not {imputer!r}", column="imputer")
    if int(random_state) < 0:
        raise InputError(f"the seed must be >= 0, not {random_state}", column="seed")
    if not (np.isfinite(kernel) and kernel > 0):
        raise InputError(f"kernel must be a positive size in metres, not {kernel}", column="kernel")
    sources = _Sources(sparse)
    if sources.index.size == 0 or not (sources.p > 0).any():
        raise InputError("the sparse map has no location with a distribution to impute from")
    sparse_step = float(sparse.dataset.attrs.get("step", np.nan))
    if occupancy is None:
        occupancy = OccupancyGrid.from_dataset(sparse.dataset)
    if step is None:
        step = float(sparse.dataset.attrs.get("dense_step", sparse_step / 2))
    if not (np.isfinite(step) and step > 0):
        raise InputError("give the dense grid's step", column="step")
    if bounds is None:
        known = sparse.dataset.attrs.get("dense_bounds")
        corners = known if known is not None and len(known) == 4 else None
        if corners is None:
            corners = (sparse.x.min(), sparse.x.max(), sparse.y.min(), sparse.y.max())
        bounds = (float(corners[0]), float(corners[1]), float(corners[2]), float(corners[3]))
    grid = Grid.regular(bounds, step)
    measured = {
        (round(float(x), 9), round(float(y), 9)): i
        for i, x, y in zip(range(sparse.n_locations), sparse.x, sparse.y, strict=True)
    }
    draw = _monte_carlo if imputer == "mc" else _nadaraya_watson
    targets = [
        t for t in range(len(grid)) if (round(grid.x[t], 9), round(grid.y[t], 9)) not in measured
    ]
    seen = None
    if occupancy is not None:  # (targets, sources): which sources each target can see
        xy = np.column_stack([grid.x[targets], grid.y[targets]])
        seen = occupancy.line_of_sight(xy[:, None, :], np.column_stack([sources.x, sources.y]))
    virtual, p_bar, trust = [], {}, {}
    for row, t in enumerate(targets):
        rng = np.random.default_rng([random_state, t])
        visible = sources if seen is None else sources.subset(seen[row])
        if visible.index.size == 0:
            X, p_bar[t], trust[t] = np.empty((0, 2)), np.nan, 0.0
        else:
            X, p_bar[t], trust[t] = draw(visible, grid.x[t], grid.y[t], kernel, n_samples, rng)
        virtual.append(X)
    enough = [i for i, X in enumerate(virtual) if len(X) >= DEFAULT_MIN_OBSERVATIONS]
    fitted = fit_locations(
        [virtual[i] for i in enough], fit_params or {}, jobs=jobs, progress=progress
    )
    mixture_of = {targets[i]: m for i, m in zip(enough, fitted, strict=True)}
    empty = (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2)))
    ds = sparse.dataset
    per_location, p, q, tr = [], [], [], []
    for t in range(len(grid)):
        key = (round(grid.x[t], 9), round(grid.y[t], 9))
        if key in measured:
            i = measured[key]
            per_location.append(sparse.mixture(i))
            p.append(float(ds["motion_probability"][i]))
            q.append(float(ds["observation_ratio"][i]))
            tr.append(1.0)
        else:
            per_location.append(mixture_of.get(t, empty))
            p.append(p_bar[t])
            q.append(np.nan)
            tr.append(trust[t])
    attrs = {k: v for k, v in ds.attrs.items() if k not in ("grid_nx", "grid_ny", "dense_bounds")}
    assert grid.shape is not None  # Grid.regular
    attrs.update(
        step=float(step),
        grid_ny=grid.shape[0],
        grid_nx=grid.shape[1],
        imputation=imputer,
        kernel=float(kernel),
        virtual_samples=int(n_samples),
        imputation_seed=int(random_state),
        sparse_step=sparse_step,
    )
    dense = CliffMap.from_mixtures(grid.x, grid.y, per_location, p, q, trust=tr, attrs=attrs)
    return dense if occupancy is None else CliffMap(mask_occupied(dense.dataset, occupancy))
