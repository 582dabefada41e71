r"""Online update: fold a new batch of observations into an existing CLiFF-map.

After Zhu et al. 2024 ("Fast online learning of CLiFF-maps in changing
environments"): a map keeps, per location and component, the sufficient
statistics of its SWGMM, and a batch is folded in by EM on the batch alone,
with the old statistics standing in for the old data (stochastic EM with
sufficient statistics, Cappé & Moulines 2009, in its decayed-sum form).

Sufficient statistics.  The moments of component *j* of a location, about its
mean, are its responsibility mass :math:`N_j = \sum_{ik}\eta_{ijk}`, mean
:math:`\mu_j` and scatter :math:`\Sigma_j`; with them the raw sums
:math:`s_0 = N_j`, :math:`s_1 = N_j\mu_j`, :math:`s_2 = N_j(\Sigma_j +
\mu_j\mu_j^T)` of the unwrapped :math:`(\theta + 2\pi k, \rho)` are known in
the frame of :math:`\mu_j` (paper eqs. 9–11 are ratios of these sums).  The
map's ``weight``, ``mean_*`` and ``covariance`` already hold :math:`\mu_j,
\Sigma_j`, so the only stored statistic is :math:`N_j`, the variable
``component_mass`` (location, component).  A map without it (any map from
:func:`cliffmap.build_map`) is taken to have :math:`N_j = \pi_j
n_\text{moving}`, the masses of its final EM on the location's own
observations (a pooled build's neighbours, at half weight, are left out:
:func:`component_mass`).

Update with decay :math:`\lambda \in [0, 1]`.  The old statistics are scaled by
:math:`\lambda` (the anchor :math:`A_j = \lambda N_j`, mean :math:`a_j`,
scatter :math:`S_j`), then the map build's EM iterates on the batch, with the
anchors (:func:`cliffmap.fit.em.expectation_maximisation_many`): the E-step is
eq. 8 on the batch observations; the M-step pools anchor and batch moments
about the current mean :math:`\mu_j^{(t)}`, with :math:`e_j = \mathrm{wrap}(a_j -
\mu_j^{(t)})` and :math:`u_{ijk}, v_{ij}` the batch residuals (as in
:mod:`cliffmap.fit.em`):

.. math:: N_j = A_j + \sum_{ik}\eta_{ijk}, \quad
          m_j = \big(A_j e_j + \textstyle\sum_{ik}\eta_{ijk}[u_{ijk}, v_{ij}]\big)/N_j,

.. math:: \Sigma_j = \big(A_j(S_j + e_je_j^T) + \textstyle\sum_{ik}\eta_{ijk}
          [u, v][u, v]^T\big)/N_j - m_jm_j^T, \quad
          \mu_j \leftarrow \mu_j^{(t)} + m_j, \quad \pi_j = N_j / \textstyle\sum_c N_c.

This is EM for the objective :math:`F = \log p(\text{batch}) + \sum_j A_j
[\log\pi_j + \log\mathcal N(a_j; \mu_j, \Sigma_j) - \tfrac12
\mathrm{tr}(\Sigma_j^{-1}S_j)]` (the old data's complete-data
log-likelihood), so :math:`F` never decreases between removals.  Each
location iterates until its :math:`F` per batch pair changes by less than
``tol``.  :math:`\lambda = 1` weighs
every observation ever seen alike; :math:`\lambda < 1` forgets geometrically
(an observation ``n`` batches old weighs :math:`\lambda^n`), so the map follows
a flow that changed.

New components.  A batch observation outside the ``novelty`` ellipse
(Mahalanobis, χ² with 2 degrees of freedom) of every component of its
location is not explained by the map.  Where a location has at least
``min_observations`` more of them than its mixture leaves outside anyway
(:math:`(1 - \text{novelty})` of its batch observations), an
:class:`~cliffmap.fit.SWGMM` (mean shift, EM) is fitted to them alone and its
components join the mixture with no anchor; this is also how a location
without a mixture gets one.  EM removes a component, with its anchor, as
soon as its mass :math:`N_j` falls below ``min_count`` or its share
:math:`N_j / \sum_c N_c` below ``min_weight`` (the map build's rule), and
renormalises the rest; so are, after it, the components of locations the
batch does not touch whose decayed mass fell below ``min_count``.

p̄ and q̄.  The durations behind eqs. 6–7 are decayed alike:
:math:`T \leftarrow \lambda T + T_\text{batch}` for :math:`T_o, T_m, T_t`,
the batch's own durations from :func:`cliffmap.grid.motion_times` on the
map's locations and radius.  ``n_observations`` and ``n_moving`` count every
observation folded in, undecayed.

EM runs compiled, every touched location in one call; the novelty test is
vectorised over (location, observation) pairs; only the new-component fits
loop over locations.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr
from numpy.typing import NDArray
from scipy.stats import chi2
from tqdm.auto import tqdm

from cliffmap.build.driver import fit_locations
from cliffmap.circular import angle_difference
from cliffmap.errors import InputError
from cliffmap.fit import SWGMM
from cliffmap.fit.batch import background_components
from cliffmap.fit.em import Mixtures, expectation_maximisation_many
from cliffmap.fit.segments import Segments
from cliffmap.grid import POOL_WEIGHT, associate_pooled, motion_times
from cliffmap.map import CliffMap
from cliffmap.observations import validate
from cliffmap.swgmm import undirected

__all__ = ["MASS", "UpdateResult", "component_mass", "update", "update_details"]

#: Name of the stored sufficient statistic (responsibility mass per component).
MASS = "component_mass"

_COMPONENT_VARIABLES = ("weight", "mean_theta", "mean_speed", "covariance", MASS)


def component_mass(cliffmap: CliffMap) -> NDArray[np.float64]:
    r"""Responsibility mass :math:`N_j` of every (location, component), 0 on padding.

    The stored ``component_mass`` if the map has it, else
    :math:`\pi_j n_\text{moving}` (or :math:`\pi_j n_\text{observations}`
    where the moving count is unknown, as in foreign maps).  A pooled build
    (:func:`~cliffmap.grid.associate_pooled`) also fitted each location on
    its neighbours' observations at half weight; these are not in
    :math:`n_\text{moving}`, so the first update of a built map weighs its
    batch a little more against the map than the build did.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    """
    ds = cliffmap.dataset
    used = _used(ds)
    if MASS in ds:
        return np.where(used, ds[MASS].to_numpy(), 0.0)
    count = ds["n_moving"].to_numpy().astype(float)
    count = np.where(count < 0, ds["n_observations"].to_numpy(), count).clip(0)
    return np.where(used, ds["weight"].to_numpy() * count[:, None], 0.0)


def _used(ds: xr.Dataset) -> NDArray[np.bool_]:
    return np.arange(ds.sizes["component"])[None, :] < ds["n_components"].to_numpy()[:, None]


@dataclass
class UpdateResult:
    """What :func:`update_details` did.

    Attributes
    ----------
    map : CliffMap
        The updated map.
    objective : list of float
        The objective :math:`F` of the module docstring, summed over the
        touched locations and divided by the batch's moving pairs, at every
        EM iteration (a location that has converged counts with its last
        value; non-decreasing between removals).
    n_new_components : int
        Components added from unexplained observations.
    n_removed_components : int
        Components removed, by EM or after it.
    """

    map: CliffMap
    objective: list[float]
    n_new_components: int
    n_removed_components: int


def update(cliffmap: CliffMap, observations: pd.DataFrame, **options: Any) -> CliffMap:
    """Fold ``observations`` into ``cliffmap`` without refitting; see :func:`update_details`.

    Parameters
    ----------
    cliffmap : CliffMap
        The current map.
    observations : pandas.DataFrame
        The new batch (:mod:`cliffmap.observations`).
    **options
        The keyword arguments of :func:`update_details` (``decay``,
        ``max_iter``, ``tol``, ``novelty``, ...).
    """
    return update_details(cliffmap, observations, **options).map


def _fit_params(ds: xr.Dataset) -> dict[str, Any]:
    """The SWGMM parameters the map was built with (defaults for foreign maps)."""
    try:
        params = json.loads(str(ds.attrs.get("fit_parameters", "{}")))
    except json.JSONDecodeError:
        params = {}
    defaults = SWGMM().get_params()
    return {k: v for k, v in params.items() if k in defaults} if isinstance(params, dict) else {}


class _Mixtures:
    """Padded per-location mixtures of the touched locations, shapes (L, K, ...)."""

    def __init__(self, w: NDArray, mu: NDArray, cov: NDArray) -> None:
        self.w, self.mu, self.cov = w, mu, cov

    @property
    def active(self) -> NDArray[np.bool_]:
        return self.w > 0

    def safe(self) -> tuple[NDArray, NDArray]:
        """Means and covariances with padding replaced by harmless finite values."""
        active = self.active
        mu = np.where(active[..., None], self.mu, 0.0)
        cov = np.where(active[..., None, None], self.cov, np.eye(2))
        return mu, cov


def _nearest_mahalanobis(
    theta: NDArray, rho: NDArray, pair_loc: NDArray, mix: _Mixtures
) -> NDArray[np.float64]:
    r"""Smallest squared Mahalanobis distance of each pair to a component of its location.

    Over every winding: the quadratic form of :math:`[\delta + 2\pi k, v]`
    (:math:`\delta = \mathrm{wrap}(\theta - \mu_\theta)`, :math:`v = \rho -
    \mu_\rho`) is a parabola in the orientation residual about its
    conditional mean :math:`\beta v`, :math:`\beta = \sigma_{\theta\rho} /
    \sigma_{\rho\rho}`, so the nearest winding to it is the smallest:

    .. math:: \min_k d^2 = \frac{\mathrm{wrap}(\delta - \beta v)^2}{\sigma_{\theta\theta}
              - \beta\sigma_{\theta\rho}} + \frac{v^2}{\sigma_{\rho\rho}}.

    ``inf`` where a location has no component.
    """
    mu, cov = mix.safe()
    mu, cov = mu[pair_loc], cov[pair_loc]
    s00, s01, s11 = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    v = rho[:, None] - mu[..., 1]
    beta = s01 / s11
    u = angle_difference(theta[:, None] - beta * v, mu[..., 0])
    d2 = u * u / (s00 - beta * s01) + v * v / s11
    return np.where(mix.active[pair_loc], d2, np.inf).min(axis=1, initial=np.inf)


def _pad_components(values: NDArray, k: int, fill: float) -> NDArray:
    """``values`` (L, K, ...) padded with ``fill`` to K = ``k`` components."""
    widths = [(0, 0), (0, k - values.shape[1])] + [(0, 0)] * (values.ndim - 2)
    return np.pad(values, widths, constant_values=fill)


def _add_novel_components(
    theta: NDArray,
    rho: NDArray,
    pair_loc: NDArray,
    pair_weight: NDArray,
    pair_own: NDArray,
    mix: _Mixtures,
    anchor: tuple[NDArray, NDArray, NDArray],
    novelty: float,
    min_observations: int,
    params: dict[str, Any],
    jobs: int,
    progress: bool = False,
) -> tuple[_Mixtures, tuple[NDArray, NDArray, NDArray], int]:
    """Fit SWGMMs to the observations no component explains; add them with no anchor.

    Start weights are proportional to the expected masses: a component's
    anchor plus its share of the explained pairs, a new one's share of the
    unexplained pairs, each pair by its weight (pooled ones less).  Whether a
    location gets new components is decided, as in the build, by its own
    pairs (``pair_own``, within the radius): pooled observations alone never
    give one.
    """
    novel = _nearest_mahalanobis(theta, rho, pair_loc, mix) > chi2.ppf(novelty, 2)
    n_loc = mix.w.shape[0]
    n_novel = np.bincount(pair_loc[novel], pair_weight[novel], minlength=n_loc)
    n_pairs = np.bincount(pair_loc, pair_weight, minlength=n_loc)
    own_novel = np.bincount(pair_loc[novel & pair_own], minlength=n_loc)
    own_pairs = np.bincount(pair_loc[pair_own], minlength=n_loc)
    # a fitted mixture leaves (1 - novelty) of its own observations outside: only the excess counts
    excess = own_novel - np.where(mix.active.any(axis=1), (1.0 - novelty) * own_pairs, 0.0)
    rows = np.flatnonzero(excess >= min_observations)
    if rows.size == 0:
        return mix, anchor, 0
    novel_loc = pair_loc[novel]
    first, last = np.searchsorted(novel_loc, rows), np.searchsorted(novel_loc, rows, "right")
    points = np.column_stack([theta[novel], rho[novel]])
    weights = pair_weight[novel]
    fitted = fit_locations(
        [points[i:j] for i, j in zip(first, last, strict=True)],
        params,
        weights=[weights[i:j] for i, j in zip(first, last, strict=True)],
        jobs=jobs,
        progress=progress,
        label="new components",
    )
    k_old = mix.w.shape[1]
    k = k_old + max(len(f[0]) for f in fitted)
    explained = anchor[0].sum(axis=1) + n_pairs - n_novel
    w = _pad_components(mix.w * explained[:, None], k, 0)
    mu, cov = _pad_components(mix.mu, k, np.nan), _pad_components(mix.cov, k, np.nan)
    for row, (weights, means, covs) in zip(rows, fitted, strict=True):
        new = slice(k_old, k_old + weights.size)
        w[row, new], mu[row, new], cov[row, new] = weights * n_novel[row], means, covs
    w /= np.where(w.sum(axis=1, keepdims=True) > 0, w.sum(axis=1, keepdims=True), 1.0)
    anchor = tuple(_pad_components(a, k, 0) for a in anchor)  # type: ignore[assignment]
    return _Mixtures(w, mu, cov), anchor, sum(len(f[0]) for f in fitted)


def _compact(
    w: NDArray, mu: NDArray, cov: NDArray, mass: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Sort each location's components heaviest first, padding last, and trim the padding."""
    order = np.argsort(-w, axis=1, kind="stable")
    w, mass = np.take_along_axis(w, order, 1), np.take_along_axis(mass, order, 1)
    mu = np.take_along_axis(mu, order[..., None], 1)
    cov = np.take_along_axis(cov, order[..., None, None], 1)
    n = (w > 0).sum(axis=1)
    k = int(n.max(initial=0))
    pad = np.arange(k)[None, :] >= n[:, None]
    mu, cov = mu[:, :k].copy(), cov[:, :k].copy()
    mu[pad], cov[pad] = np.nan, np.nan
    return w[:, :k], mu, cov, np.where(pad, 0.0, mass[:, :k]), n


def _em(
    theta: NDArray,
    rho: NDArray,
    pair_weight: NDArray,
    pair_loc: NDArray,
    mix: _Mixtures,
    anchor: tuple[NDArray, NDArray, NDArray],
    *,
    max_iter: int,
    tol: float,
    reg_covar: float,
    min_weight: float,
    min_count: float,
) -> tuple[_Mixtures, NDArray, NDArray, list[float]]:
    """EM of the module docstring on locations that all have pairs (sorted by location).

    The map build's compiled EM with anchors
    (:func:`cliffmap.fit.em.expectation_maximisation_many`).  Returns the
    mixtures (live components first), their masses :math:`N_j`, their
    anchors' masses :math:`A_j` and the objective at every iteration, summed
    over the locations (one that has converged keeps its last value) and
    divided by the pairs.
    """
    n_loc, n_comp = mix.w.shape
    # live components first, as the kernel wants them
    order = np.argsort(~mix.active, axis=1, kind="stable")

    def take(values: NDArray) -> NDArray:
        return np.take_along_axis(values, order.reshape(order.shape + (1,) * (values.ndim - 2)), 1)

    mix = _Mixtures(take(mix.w), take(mix.mu), take(mix.cov))
    mass_a, mean_a, scatter_a = map(take, anchor)
    mu, cov = mix.safe()
    fit = Mixtures(mix.w, mu, cov, mix.active.sum(axis=1).astype(np.int64))
    starts = np.searchsorted(pair_loc, np.arange(n_loc + 1))
    data = Segments(theta, rho, pair_weight, starts)
    mass = np.empty((n_loc, n_comp))
    history = np.empty((n_loc, max_iter + 1))
    before = mass_a * mix.active
    _, n_iter = expectation_maximisation_many(
        data,
        fit,
        np.arange(n_loc),
        anchor_mass=before,
        anchor_mean=mean_a,
        anchor_scatter=scatter_a,
        mass=mass,
        history=history,
        max_iter=max_iter,
        tol=tol,
        reg_covar=reg_covar,
        min_weight=min_weight,
        min_count=min_count,
    )
    steps = np.minimum(np.arange(n_iter.max() + 1), n_iter[:, None])
    objective = np.take_along_axis(history, steps, 1).sum(axis=0) / pair_weight.sum()
    live = fit.weights > 0
    fitted = _Mixtures(
        fit.weights,
        np.where(live[..., None], fit.means, np.nan),
        np.where(live[..., None, None], fit.covariances, np.nan),
    )
    return fitted, mass, before, objective.tolist()


def update_details(
    cliffmap: CliffMap,
    observations: pd.DataFrame,
    *,
    decay: float = 1.0,
    max_iter: int = 5,
    tol: float = 1e-3,
    novelty: float = 0.99,
    min_observations: int | None = None,
    min_count: float = 3.0,
    radius: float | None = None,
    jobs: int = 1,
    progress: bool = False,
) -> UpdateResult:
    r"""Fold a batch of observations into a map (module docstring).

    Parameters
    ----------
    cliffmap : CliffMap
        The current map; its locations and radius are kept.
    observations : pandas.DataFrame
        The new batch (:mod:`cliffmap.observations`), not empty.
    decay : float
        :math:`\lambda \in [0, 1]`, the weight of the old statistics.
    max_iter, tol : int, float
        EM stops at a location after ``max_iter`` iterations or when its
        objective per batch pair changes by less than ``tol`` nats.  A few
        iterations suffice: on ATC hour 10 folded into hour 9 (1 m grid and
        radius), the held-out NLL of hour 11 is 1.576 after 2, 1.570 after
        5, 1.566 after 20 iterations.
    novelty : float
        Probability of the χ²₂ ellipse outside which an observation is
        unexplained by a component.
    min_observations : int, optional
        Fewest unexplained moving observations for new components; default
        the map's ``min_observations`` attribute, else 10.
    min_count : float
        Components with less (decayed) mass :math:`N_j` are removed.
    radius : float, optional
        Association radius, m; default the map's ``radius`` attribute (maps
        read from foreign CSV files have none).
    jobs : int
        Processes for the new-component fits.
    progress : bool
        Show the stages on stderr (associating, new components, with a bar
        over the locations that get some, EM, statistics).

    Returns
    -------
    UpdateResult
    """
    if not 0.0 <= decay <= 1.0:
        raise InputError(f"decay must be in [0, 1], not {decay}", column="decay")
    if not 0.0 < novelty < 1.0:
        raise InputError(f"novelty must be in (0, 1), not {novelty}", column="novelty")
    ds = cliffmap.dataset
    radius = radius if radius is not None else ds.attrs.get("radius")
    if radius is None:
        raise InputError("the map records no association radius; give radius", column="radius")
    params = _fit_params(ds)
    if min_observations is None:
        min_observations = int(ds.attrs.get("min_observations", 10))
    min_weight = float(params.get("min_weight", SWGMM().min_weight))
    reg_covar = float(params.get("reg_covar", SWGMM().reg_covar))

    bar = tqdm(total=len(_STAGES), desc="updating", unit="stage", disable=not progress, leave=False)
    with bar:
        em = (max_iter, tol, novelty, min_count)
        fit = (radius, params, min_observations, min_weight, reg_covar)
        return _update(cliffmap, observations, decay, em, fit, jobs, bar)


_STAGES = ("associating", "new components", "EM", "statistics")


def _stage(bar: Any, name: str) -> None:
    """Show stage ``name`` (of :data:`_STAGES`) on ``bar``, the stages before it done."""
    bar.n = _STAGES.index(name)
    bar.set_postfix_str(name)


def _update(
    cliffmap: CliffMap,
    observations: pd.DataFrame,
    decay: float,
    em: tuple[int, float, float, float],
    fit: tuple[float, dict[str, Any], int, float, float],
    jobs: int,
    bar: Any,
) -> UpdateResult:
    """:func:`update_details` after its checks, showing its stages on ``bar``."""
    max_iter, tol, novelty, min_count = em
    radius, params, min_observations, min_weight, reg_covar = fit
    shrinkage = params.get("method", "shrinkage") in ("shrinkage", "cv")
    fit_background = float(params.get("background", SWGMM().background)) if shrinkage else 0.0
    ds = cliffmap.dataset
    _stage(bar, "associating")
    obs = validate(observations)
    mass = component_mass(cliffmap) * decay
    w_all = np.where(_used(ds), ds["weight"].to_numpy(), 0.0)
    mu_all = np.stack([ds["mean_theta"].to_numpy(), ds["mean_speed"].to_numpy()], -1)
    cov_all = ds["covariance"].to_numpy()
    background, w_all, mass = _without_background(w_all, mu_all, cov_all, mass)
    n_before = int((w_all > 0).sum())
    params = {**params, "background": 0.0}  # new flows join the flows; the background is kept

    grid = cliffmap.grid
    # the build's pooling (a map built before pooling records none: no pooling)
    pool = float(ds.attrs.get("pool_radius", radius))
    pool_weight = float(ds.attrs.get("pool_weight", POOL_WEIGHT))
    x, y = obs["x"].to_numpy(), obs["y"].to_numpy()
    loc, idx, own = associate_pooled(grid, x, y, float(radius), pool_radius=pool)
    speed = obs["speed"].to_numpy()
    moving = speed[idx] > 0
    theta, rho = obs["theta"].to_numpy()[idx[moving]], speed[idx[moving]]
    pair_weight = np.where(own[moving], 1.0, pool_weight)
    touched, pair_loc = np.unique(loc[moving], return_inverse=True)  # pairs stay sorted
    objective: list[float] = []
    n_new = 0
    _stage(bar, "new components")
    if touched.size:
        mix = _Mixtures(w_all[touched], mu_all[touched], cov_all[touched])
        anchor = (mass[touched], mu_all[touched], cov_all[touched])
        mix, anchor, n_new = _add_novel_components(
            theta,
            rho,
            pair_loc,
            pair_weight,
            own[moving],
            mix,
            anchor,
            novelty,
            max(2, min_observations),
            params,
            jobs,
            progress=not bar.disable,
        )
    _stage(bar, "EM")
    before = mass  # each flow's mass before the batch (decayed)
    if touched.size:
        new_mass = anchor[0] * mix.active
        old_mass = new_mass.copy()
        alive = np.asarray(mix.active.any(axis=1))
        rows = np.flatnonzero(alive)
        if rows.size:
            sel = np.flatnonzero(alive[pair_loc])
            sub, sub_mass, sub_before, objective = _em(
                theta[sel],
                rho[sel],
                pair_weight[sel],
                np.searchsorted(rows, pair_loc[sel]),
                _Mixtures(mix.w[rows], mix.mu[rows], mix.cov[rows]),
                (anchor[0][rows], anchor[1][rows], anchor[2][rows]),
                max_iter=max_iter,
                tol=tol,
                reg_covar=reg_covar,
                min_weight=min_weight,
                min_count=min_count,
            )
            mix.w[rows], mix.mu[rows], mix.cov[rows], new_mass[rows] = (
                sub.w,
                sub.mu,
                sub.cov,
                sub_mass,
            )
            old_mass[rows] = sub_before
        k = max(mix.w.shape[1], w_all.shape[1])
        w_all, mass, mu_all, cov_all = (
            _pad_components(a, k, fill)
            for a, fill in ((w_all, 0), (mass, 0), (mu_all, np.nan), (cov_all, np.nan))
        )
        before = mass.copy()
        w_all[touched], mass[touched], before[touched] = (
            _pad_components(mix.w, k, 0),
            _pad_components(new_mass, k, 0),
            _pad_components(old_mass, k, 0),
        )
        mu_all[touched] = _pad_components(mix.mu, k, np.nan)
        cov_all[touched] = _pad_components(mix.cov, k, np.nan)

    _stage(bar, "statistics")
    # EM removed the touched locations' components below the floors; the others' masses decayed
    keep = (w_all >= min_weight) & (mass >= min_count)
    w_all = np.where(keep, w_all, 0.0)
    sums = w_all.sum(axis=1, keepdims=True)
    w_all = w_all / np.where(sums > 0, sums, 1.0)
    if touched.size:
        _new_backgrounds(background, touched, pair_loc, rho, pair_weight, w_all, fit_background)
    n_removed = n_before + n_new - int((w_all > 0).sum())
    w_all, mu_all, cov_all, mass = _with_background(
        background, w_all, mu_all, cov_all, mass, before
    )
    w_all, mu_all, cov_all, mass, n_comp = _compact(w_all, mu_all, cov_all, mass)

    # counts and times are of the observations within the radius (tiles.discretise)
    loc, idx, moving = loc[own], idx[own], moving[own]
    times = _batch_times(ds, loc, obs["time"].to_numpy()[idx], moving, len(grid), obs)
    new_ds = _updated_dataset(ds, (w_all, mu_all, cov_all, mass, n_comp), times, decay, loc, moving)
    new_ds.attrs["radius"] = float(radius)
    bar.update(1)
    return UpdateResult(CliffMap(new_ds), objective, n_new, n_removed)


@dataclass
class _Background:
    """Each location's undirected background components, (L, K) (weight 0: none), and their masses."""

    weight: NDArray
    mean: NDArray
    cov: NDArray
    mass: NDArray


def _without_background(
    w: NDArray, mu: NDArray, cov: NDArray, mass: NDArray
) -> tuple[_Background, NDArray, NDArray]:
    """The background of each location, and the flows' weights renormalised without it.

    The update folds the batch into the flows only: EM would narrow an
    undirected component, and its θ ellipse would call nothing novel.
    """
    bg = (w > 0) & undirected(np.nan_to_num(cov, nan=0.0))
    out = _Background(np.where(bg, w, 0.0), mu.copy(), cov.copy(), np.where(bg, mass, 0.0))
    flows = np.where(bg, 0.0, w)
    sums = flows.sum(axis=1, keepdims=True)
    return out, flows / np.where(sums > 0, sums, 1.0), np.where(bg, 0.0, mass)


def _new_backgrounds(
    background: _Background,
    touched: NDArray,
    pair_loc: NDArray,
    rho: NDArray,
    pair_weight: NDArray,
    w: NDArray,
    weight: float,
) -> None:
    """A background for the touched locations that have flows and had none, from the batch.

    The build's (:func:`cliffmap.fit.batch.background_components`) of the
    batch's speeds there, each weighted as in the fit.
    """
    count = np.bincount(pair_loc, pair_weight, touched.size)
    count = np.where(count > 0, count, 1.0)
    mean = np.bincount(pair_loc, pair_weight * rho, touched.size) / count
    square = np.bincount(pair_loc, pair_weight * rho**2, touched.size) / count
    new = (background.weight[touched].sum(axis=1) == 0) & (w[touched].sum(axis=1) > 0)
    new &= weight > 0
    at = touched[new]
    weights, means, covs = background_components(mean[new], square[new], 1e-3, weight)
    k = weights.shape[1]
    if background.weight.shape[1] < k:
        background.weight, background.mass = (
            _pad_components(a, k, 0.0) for a in (background.weight, background.mass)
        )
        background.mean = _pad_components(background.mean, k, np.nan)
        background.cov = _pad_components(background.cov, k, np.nan)
    background.weight[at, :k], background.mean[at, :k], background.cov[at, :k] = (
        weights,
        means,
        covs,
    )


def _with_background(
    background: _Background,
    w: NDArray,
    mu: NDArray,
    cov: NDArray,
    mass: NDArray,
    before: NDArray,
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    r"""The flows scaled by ``1 - ε`` and each location's background components appended.

    ε is their total weight.  The location's total mass is the flows' masses
    after EM (:math:`N_j`, ``mass``) plus the background's before the batch;
    of what the batch added to a flow, :math:`N_j - A_j` (:math:`A_j` its mass
    before, ``before``), the share ε goes to the background, so that a flow
    the batch did not see keeps its mass, and every component's mass is its
    weight times the location's total.
    """
    has_flows = w.sum(axis=1) > 0
    bg = np.where(has_flows[:, None], background.weight, 0.0)
    eps = bg.sum(axis=1)
    flows = np.where(w > 0, mass - eps[:, None] * (mass - before), 0.0)
    total = mass.sum(axis=1) + background.mass.sum(axis=1)
    share = flows.sum(axis=1)
    w = np.concatenate(
        [flows * ((1.0 - eps) / np.where(share > 0, share, 1.0))[:, None], bg], axis=1
    )
    mu = np.concatenate([mu, background.mean], axis=1)
    cov = np.concatenate([cov, background.cov], axis=1)
    return w, mu, cov, w * total[:, None]


def _batch_times(
    ds: xr.Dataset, loc: NDArray, time: NDArray, moving: NDArray, n_loc: int, obs: pd.DataFrame
) -> tuple[NDArray, NDArray, float]:
    """T_o, T_m and T_t of the batch on the map's locations (:func:`cliffmap.grid.motion_times`)."""
    if len(obs) == 0:
        return np.zeros(n_loc), np.zeros(n_loc), 0.0
    t = obs["time"].to_numpy()
    times = motion_times(
        loc,
        time,
        moving,
        n_loc,
        period=float(ds.attrs.get("period", obs.attrs.get("period", 1.0))),
        sensor=str(ds.attrs.get("sensor", "fixed")),
        span=(float(t.min()), float(t.max())),
    )
    return times.observed, times.moving, float(times.total)


def _updated_dataset(
    ds: xr.Dataset,
    mixtures: tuple[NDArray, NDArray, NDArray, NDArray, NDArray],
    times: tuple[NDArray, NDArray, float],
    decay: float,
    loc: NDArray,
    moving: NDArray,
) -> xr.Dataset:
    """The old dataset with new mixtures, decayed durations, p̄, q̄ and added counts."""
    w, mu, cov, mass, n_comp = mixtures
    observed_b, moving_b, total_b = times
    n_loc = ds.sizes["location"]
    observed = decay * np.nan_to_num(ds["observed_time"].to_numpy()) + observed_b
    motion = decay * np.nan_to_num(ds["motion_time"].to_numpy()) + moving_b
    total = decay * float(np.nan_to_num(ds.attrs.get("total_time", 0.0))) + total_b
    counts = {
        "n_observations": np.bincount(loc, minlength=n_loc),
        "n_moving": np.bincount(loc[moving], minlength=n_loc),
    }
    out = ds.drop_vars([name for name in _COMPONENT_VARIABLES if name in ds])
    out = out.drop_dims("component", errors="ignore")
    for name, added in counts.items():
        out[name] = ("location", ds[name].to_numpy().clip(0) + added)
    p = np.divide(motion, observed, out=np.zeros(n_loc), where=observed > 0)
    q = observed / total if total > 0 else np.zeros(n_loc)
    out["observed_time"] = ("location", observed)
    out["motion_time"] = ("location", motion)
    out["motion_probability"] = ("location", p)
    out["observation_ratio"] = ("location", q)
    out["n_components"] = ("location", n_comp.astype(np.int64))
    out["weight"] = (("location", "component"), w)
    out["mean_theta"] = (("location", "component"), mu[..., 0])
    out["mean_speed"] = (("location", "component"), mu[..., 1])
    out["covariance"] = (("location", "component", "i", "j"), cov)
    out[MASS] = (("location", "component"), mass)
    for var in ds.data_vars:
        out[var].attrs.update(ds[var].attrs)
    out[MASS].attrs.update({"units": "1", "long_name": "responsibility mass N_j (decayed)"})
    out.attrs.update(
        {
            "total_time": total,
            "online_updates": int(ds.attrs.get("online_updates", 0)) + 1,
            "decay": float(decay),
        }
    )
    return out
