r"""Long-term human motion prediction with a CLiFF-map (CLiFF-LHMP) and its baseline.

CLiFF-LHMP (Zhu, Rudenko, Kucner, Palmieri, Lilienthal, Stork, "CLiFF-LHMP:
Using Spatial Dynamics Patterns for Long-Term Human Motion Prediction", IROS
2023) rolls a person forward from an observed track history, a step
:math:`\Delta t` at a time, ``n_samples`` times:

1. **Current velocity from the history** (Sec. IV-A): over the observations
   of the last ``history`` seconds, with Gaussian weights of their age
   :math:`g_i = \exp(-a_i^2 / 2\sigma^2)`, the speed is
   :math:`\bar\rho = \sum_i g_i \rho_i / \sum_i g_i` and the heading the
   direction of :math:`\sum_i g_i \rho_i (\cos\theta_i, \sin\theta_i)`.
   The speed is then kept for the whole rollout ("speed from history").
2. **Sample a velocity from the map** (Sec. IV-B): among the fitted
   locations within the sampling radius :math:`r_s` of the current position,
   the one with the highest observation ratio :math:`\bar q` (ties: the
   nearest); a component drawn by its mixing factor, a velocity
   :math:`(\theta_s, \rho_s)` drawn from it (:math:`\theta_s` wrapped to
   :math:`[0, 2\pi)`).
3. **Blend it with the current heading** :math:`\theta_c` (eq. 6):
   :math:`\lambda = \exp(-\beta\,\mathrm{wrap}(\theta_s - \theta_c)^2)` and the
   new heading is the circular mean of :math:`\theta_s, \theta_c` with weights
   :math:`\lambda, 1 - \lambda` — a sampled flow close to the current heading
   is followed, one far from it (a flow the person is not part of) is not.
4. **Move** at constant velocity for :math:`\Delta t`:
   :math:`x \leftarrow x + \bar\rho\,\Delta t\,(\cos\theta, \sin\theta)`.

Where no fitted location lies within :math:`r_s`, the rollout ends before
that position (``outside="stop"``, the published code's ``break``; positions
NaN after); ``outside="constant"`` keeps the heading instead.

Each rollout's likelihood under the map ranks the rollouts of a track
(:func:`rollout`, :meth:`Rollouts.rank`; MoD-LHMP, Zhu et al., RA-L 2025):
rank 1 is the most likely trajectory.  :meth:`Rollouts.mean_path` is their
mean position at each step; ``mean_path().continued(constant_velocity(...))``
goes on at constant velocity where every rollout stopped, the single
prediction that held out by person is below constant velocity from 8 s on,
on THÖR and ATC (``docs/prediction.md``).

Parameters and their sources (the published code is
``github.com/test-bai-cpu/CLiFF-LHMP``, ``main.py`` and
``trajectory_predictor.py``):

==================  ==========  ==========================================================
parameter           default     source
==================  ==========  ==========================================================
``history``         3.2 s       observation time of the paper (8 samples at 2.5 Hz,
                                ``observed_tracklet_length = 8``)
``history_sigma``   0.6 s       ``sigma = 1.5`` samples in ``_calculate_current_motion``,
                                × 0.4 s
``time_step``       0.4 s       :math:`\Delta t` of the THÖR runs (``delta_t = 0.4``)
``beta``            1           ``beta = 1`` (all data sets)
``radius``          map step    ``sample_radius``: 0.5 m on the 0.5 m THÖR maps, 1 m on the
                                1 m ATC map
``n_samples``       20          ``for _ in range(20)`` in ``predict_one_human_traj_mod``
==================  ==========  ==========================================================

Deliberate differences from the published code, each a keyword that gives
the published behaviour back (``benchmarks/parity_lhmp.py`` measures each
one alone; ``docs/prediction.md`` has the figures):

1. **The start's own velocity counts** (``include_last=True``; published:
   ``False``, the history is the 8 samples before the start detection).
   The largest gain: constant velocity from this start is 0.04–0.17 m better
   in ADE on THÖR3 and ATC at every horizon and on THÖR1 up to 8 s; the
   rollouts 0.03 m at 1.2 s on THÖR and 0.05–0.4 m on ATC (level at 8 s on
   THÖR3, worse at 12 s on THÖR1, 5–7 persons).
2. **The heading is the direction of the weighted mean velocity**
   (``heading="velocity"``; published: ``"angles"``, the circular mean of the
   angles, where a standing-still THÖR sample's angle 0 pulls towards +x).
   Level, within ±3 %.
3. **The sampling radius is a distance** (published: the *squared* distance
   is compared with it, so 0.5 m acts as √0.5 = 0.71 m).  2–6 % better at
   4.8–8 s on THÖR (no change on ATC's 1 m).
4. **Ties in q̄ go to the nearest location** (``choose="best"``; published:
   ``"first"``, the first in the file's order).  Level within ±2.5 %: better
   with our maps, slightly worse with the shipped THÖR1 and ATC maps; kept
   because a file's row order carries no information.
5. **Only the flows are drawn** (``draw="sample"``; published: ``"all"``,
   every row of the location, which on our maps includes the undirected
   background components, a uniform heading one step in seven).  Better with
   our maps at every horizon on THÖR and up to 20 s on ATC (12 s on THÖR3:
   0.80 against 0.86 m), level at 50 s on ATC; no change with maps that have
   no background.

Kept as published because it measured better: the rollout ends where the map
does (``outside="stop"``; ``"constant"``, the earlier default here, is worse
by 0.15–0.4 m at 8 s on THÖR and 8 m at 50 s on ATC).  The published
code draws (θ, ρ) jointly and uses θ only; so does the default here
(``speed="history"``; ``"blend"`` also moves the speed to the drawn ρ).

The constant-velocity baseline (:func:`constant_velocity`) moves on with the
same current velocity.  :func:`displacement_errors` and :func:`evaluate`
score predictions by ADE and FDE.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.special import logsumexp

from cliffmap._compat import renamed_keywords
from cliffmap.circular import TWO_PI, angle_difference, circular_mean, wrap_angle
from cliffmap.swgmm import flow_weights, windings
from cliffmap.use.cost import cell_size

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = [
    "BETA",
    "HISTORY",
    "HISTORY_SIGMA",
    "N_SAMPLES",
    "STEP",
    "Rollouts",
    "against_truth",
    "constant_velocity",
    "current_motion",
    "displacement_errors",
    "evaluate",
    "predict",
    "rollout",
    "score_horizons",
    "split_tracks",
    "track_errors",
    "truth_at",
]

HISTORY = 3.2
"""Observation time, s (CLiFF-LHMP: 8 samples at 2.5 Hz)."""
HISTORY_SIGMA = 0.6
"""σ of the Gaussian weights of the history by age, s (1.5 samples × 0.4 s)."""
STEP = 0.4
"""Prediction time step Δt, s."""
BETA = 1.0
"""β of the kernel that blends the sampled and the current orientation."""
N_SAMPLES = 20
"""Rollouts per track."""
NO_DISTRIBUTION = "the map has no location with a distribution: nothing to sample from"
"""Why :func:`rollout` refuses a map (ValueError)."""


def _sorted_tracks(tracks: pd.DataFrame) -> pd.DataFrame:
    if "track_id" not in tracks.columns:
        raise ValueError("the observations have no track_id column: prediction needs tracks")
    return tracks.sort_values(["track_id", "time"], kind="stable")


def current_motion(
    tracks: pd.DataFrame,
    *,
    history: float = HISTORY,
    sigma: float = HISTORY_SIGMA,
    heading: str = "velocity",
    include_last: bool = True,
) -> pd.DataFrame:
    r"""The state each track is predicted from: its last detection and current velocity.

    Parameters
    ----------
    tracks : pandas.DataFrame
        Observations with ``track_id`` (:mod:`cliffmap.observations`).
    history : float
        Observations younger than this (s, relative to each track's last
        one) form the history.
    sigma : float
        σ of the weights :math:`g_i = \exp(-a_i^2/2\sigma^2)` by age
        :math:`a_i`, s.
    heading : {"velocity", "angles"}
        ``"velocity"``: the direction of :math:`\sum g_i \rho_i (\cos\theta_i,
        \sin\theta_i)`; ``"angles"``: the weighted circular mean
        :math:`\operatorname{atan2}(\sum g_i \sin\theta_i, \sum g_i \cos\theta_i)`
        of the angles (CLiFF-LHMP's ``_calculate_current_motion``, which
        counts a standing-still sample's angle 0 as a heading).
    include_last : bool
        Whether the last detection's own velocity is in the history (False:
        CLiFF-LHMP, whose history is the 8 samples before the start).

    Returns
    -------
    pandas.DataFrame
        One row per track, by ``track_id``: ``track_id, time, x, y`` of the
        last detection, ``speed`` :math:`\sum g_i\rho_i / \sum g_i` (0 for an
        empty history) and ``theta`` (0 for a track that never moved).
    """
    if heading not in ("velocity", "angles"):
        raise ValueError(f"heading must be 'velocity' or 'angles', not {heading!r}")
    frame = _sorted_tracks(tracks)
    last = frame.groupby("track_id", sort=True).tail(1).set_index("track_id")
    age = last["time"].reindex(frame["track_id"]).to_numpy() - frame["time"].to_numpy()
    keep = (age <= history * (1.0 + 1e-9)) & (include_last | (age > 0))
    g = np.exp(-0.5 * (age[keep] / sigma) ** 2)
    speed, theta = frame["speed"].to_numpy()[keep], frame["theta"].to_numpy()[keep]
    along = g * speed if heading == "velocity" else g
    sums = (
        pd.DataFrame(
            {
                "track_id": frame["track_id"].to_numpy()[keep],
                "g": g,
                "g_speed": g * speed,
                "vx": along * np.cos(theta),
                "vy": along * np.sin(theta),
            }
        )
        .groupby("track_id", sort=True)
        .sum()
        .reindex(last.index, fill_value=0.0)
    )
    weight = sums["g"].to_numpy()
    return pd.DataFrame(
        {
            "track_id": last.index.to_numpy(),
            "time": last["time"].to_numpy(),
            "x": last["x"].to_numpy(),
            "y": last["y"].to_numpy(),
            "speed": np.divide(
                sums["g_speed"].to_numpy(), weight, out=np.zeros(weight.size), where=weight > 0
            ),
            "theta": wrap_angle(np.arctan2(sums["vy"], sums["vx"]).to_numpy()),
        }
    )


@dataclass(frozen=True)
class Rollouts:
    """Predicted positions of many tracks.

    Attributes
    ----------
    track_id : ndarray, shape (n_tracks,)
    time : ndarray, shape (n_tracks, n_steps + 1)
        ``start time + k Δt``; column 0 is the start.
    xy : ndarray, shape (n_tracks, n_samples, n_steps + 1, 2)
        Positions, m; step 0 is the start; NaN after a stopped rollout.
    guided : ndarray of int, shape (n_tracks, n_samples), optional
        At how many steps each rollout sampled the map (0: it never came
        within the sampling radius of a fitted location; None for constant
        velocity).
    log_likelihood : ndarray, shape (n_tracks, n_samples), optional
        Each rollout's mean log-density of its headings under the map
        (:func:`rollout`); None for constant velocity.
    """

    track_id: NDArray
    time: NDArray[np.float64]
    xy: NDArray[np.float64]
    guided: NDArray[np.int64] | None = None
    log_likelihood: NDArray[np.float64] | None = None

    def rank(self) -> NDArray[np.int64]:
        """Each rollout's rank within its track by ``log_likelihood``, 1 the most likely.

        Ties keep the sample order; without likelihoods (constant velocity)
        every sample ranks 1.

        Returns
        -------
        ndarray of int, shape (n_tracks, n_samples)
        """
        if self.log_likelihood is None:
            return np.ones(self.xy.shape[:2], dtype=np.int64)
        order = np.argsort(-self.log_likelihood, axis=1, kind="stable")
        return np.argsort(order, axis=1, kind="stable") + 1

    def most_likely(self) -> Rollouts:
        """The rank-1 rollout of each track (MoD-LHMP's single prediction), as one sample."""
        best = np.zeros(len(self.track_id), dtype=np.int64)
        if self.log_likelihood is not None:
            best = np.argmax(self.log_likelihood, axis=1)
        pick = (np.arange(best.size), best)
        return Rollouts(
            self.track_id,
            self.time,
            self.xy[pick][:, None],
            None if self.guided is None else self.guided[pick][:, None],
            None if self.log_likelihood is None else self.log_likelihood[pick][:, None],
        )

    def mean_path(self) -> Rollouts:
        r"""Each track's mean position over the rollouts still running at each step, as one sample.

        :math:`\bar x_k = \frac{1}{|S_k|}\sum_{s \in S_k} \hat x_{sk}` with
        :math:`S_k` the samples not stopped by step :math:`k`; NaN once all
        have stopped.
        """
        with np.errstate(invalid="ignore"):
            count = np.isfinite(self.xy[..., 0]).sum(axis=1)[..., None]
            total = np.nansum(self.xy, axis=1)
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        return Rollouts(self.track_id, self.time, mean[:, None])

    def continued(self, by: Rollouts) -> Rollouts:
        r"""Each track's first sample up to its last position, then on with ``by``'s steps.

        Where the sample stopped (off the map) after step :math:`m`, step
        :math:`k > m` is :math:`\hat x_m + (y_k - y_m)`, ``y`` the first sample
        of ``by`` (constant velocity: :func:`constant_velocity`); a sample that
        never moved is ``by`` throughout.  ``self.mean_path().continued(cv)``
        predicts every track to the horizon (``docs/prediction.md``).

        Parameters
        ----------
        by : Rollouts
            Of the same tracks and times.

        Returns
        -------
        Rollouts
            One sample per track.
        """
        xy, line = self.xy[:, 0], by.xy[:, 0]
        finite = np.isfinite(xy[..., 0])
        from_end = np.argmax(finite[:, ::-1], axis=1)
        last = np.where(finite.any(axis=1), finite.shape[1] - 1 - from_end, -1)
        rows, at = np.arange(last.size), np.maximum(last, 0)
        offset = np.where((last >= 0)[:, None], xy[rows, at] - line[rows, at], 0.0)
        after = np.arange(finite.shape[1])[None, :] > last[:, None]
        out = np.where(after[..., None], line + offset[:, None, :], xy)
        return Rollouts(self.track_id, self.time, out[:, None])

    def to_frame(self) -> pd.DataFrame:
        """A long table: ``track_id, sample, rank, step, time, x, y`` (steps ≥ 1, finite only).

        ``rank`` is :meth:`rank`: 1 marks each track's most likely rollout.
        """
        n_tracks, n_samples, n_steps, _ = self.xy.shape
        track, sample, step = np.meshgrid(
            np.arange(n_tracks), np.arange(n_samples), np.arange(1, n_steps), indexing="ij"
        )
        xy = self.xy[:, :, 1:].reshape(-1, 2)
        frame = pd.DataFrame(
            {
                "track_id": self.track_id[track.ravel()],
                "sample": sample.ravel(),
                "rank": self.rank()[track.ravel(), sample.ravel()],
                "step": step.ravel(),
                "time": self.time[track.ravel(), step.ravel()],
                "x": xy[:, 0],
                "y": xy[:, 1],
            }
        )
        return frame[np.isfinite(xy).all(axis=1)].reset_index(drop=True)


def _steps(horizon: float, step: float) -> int:
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be positive, not {step}")
    if not (np.isfinite(horizon) and horizon >= step):
        raise ValueError(f"horizon must be at least one step ({step} s), not {horizon}")
    return int(np.floor(horizon / step + 1e-9))


@renamed_keywords(step="time_step")
def constant_velocity(start: pd.DataFrame, horizon: float, *, time_step: float = STEP) -> Rollouts:
    r"""The constant-velocity baseline, from the same current velocity as the rollouts.

    .. math:: x_k = x_0 + k\,\Delta t\,\bar\rho\,(\cos\bar\theta, \sin\bar\theta)

    Parameters
    ----------
    start : pandas.DataFrame
        :func:`current_motion`.
    horizon, time_step : float
        s.

    Returns
    -------
    Rollouts
        One sample per track.
    """
    k = np.arange(_steps(horizon, time_step) + 1)
    reach = start["speed"].to_numpy()[:, None] * k * time_step
    theta = start["theta"].to_numpy()[:, None]
    xy = np.stack(
        [
            start["x"].to_numpy()[:, None] + reach * np.cos(theta),
            start["y"].to_numpy()[:, None] + reach * np.sin(theta),
        ],
        axis=-1,
    )
    return Rollouts(start["track_id"].to_numpy(), _times(start, k, time_step), xy[:, None])


def _times(start: pd.DataFrame, k: NDArray, step: float) -> NDArray[np.float64]:
    return start["time"].to_numpy()[:, None] + k[None, :] * step


CHOICES = ("best", "first", "nearest")
"""How :func:`rollout` picks the location it samples (its ``choose``)."""


class _Sampler:
    """Velocities drawn from the map at the location a rollout samples from."""

    def __init__(self, cliffmap: CliffMap, radius: float, choose: str = "best") -> None:
        if choose not in CHOICES:
            raise ValueError(f"choose must be one of {', '.join(CHOICES)}, not {choose!r}")
        self.cliffmap = cliffmap
        self.radius = radius
        self.choose = choose
        ds = cliffmap.dataset
        self.fitted = np.flatnonzero(ds["n_components"].to_numpy() > 0)
        self.tree = cKDTree(np.column_stack([cliffmap.x[self.fitted], cliffmap.y[self.fitted]]))
        # what CLiFF-LHMP ranks by: column 11 of a CSV map (the observation share) if the map
        # was read from one, else q̄
        name = "observation_share" if "observation_share" in ds.variables else "observation_ratio"
        self.q = np.nan_to_num(ds[name].to_numpy()[self.fitted], nan=1.0)

    def locations(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        """Per point, the fitted location within the radius that ``choose`` picks, or -1.

        ``"best"``: highest q̄ (ties: the nearest); ``"first"``: highest q̄
        (ties: the first in the map's order, CLiFF-LHMP's loop); ``"nearest"``:
        the nearest.
        """
        out = np.full(len(xy), -1, dtype=np.int64)
        if len(xy) == 0:
            return out
        pairs = cKDTree(xy).sparse_distance_matrix(self.tree, self.radius, output_type="ndarray")
        point, candidate, distance = pairs["i"], pairs["j"], pairs["v"]
        keys = {
            "best": (distance, -self.q[candidate], point),
            "first": (candidate, -self.q[candidate], point),
            "nearest": (distance, point),
        }[self.choose]
        order = np.lexsort(keys)
        first = order[np.r_[True, point[order][1:] != point[order][:-1]]] if order.size else order
        out[point[first]] = self.fitted[candidate[first]]
        return out

    def velocities(
        self, location: NDArray[np.int64], rng: np.random.Generator, flows_only: bool = True
    ) -> tuple[NDArray, NDArray]:
        r"""(θ, ρ) drawn from each location's SWGMM: a flow by :math:`\pi_j`, then its normal.

        The undirected background components are not drawn (:func:`_flows_at`)
        unless ``flows_only`` is False.

        :math:`\theta = \mu_\theta + \sqrt{\Sigma_{\theta\theta}}\,z_1` (wrapped to
        :math:`[0, 2\pi)`) and, given it, :math:`\rho = \mu_\rho +
        \Sigma_{\rho\theta}/\Sigma_{\theta\theta}\,(\theta - \mu_\theta) +
        \sqrt{\Sigma_{\rho\rho} - \Sigma_{\rho\theta}^2/\Sigma_{\theta\theta}}\,z_2`,
        at least 0.
        """
        if location.size == 0:
            return np.empty(0), np.empty(0)
        if flows_only:
            weights, means, covs = _flows_at(self.cliffmap, location)
        else:
            weights, means, covs = self.cliffmap.components_at(location)
        cumulative = np.cumsum(weights, axis=1)
        u = rng.random(location.size) * cumulative[:, -1]
        j = np.minimum((u[:, None] >= cumulative).sum(axis=1), weights.shape[1] - 1)
        rows = np.arange(location.size)
        z = rng.standard_normal((2, location.size))
        mean, cov = means[rows, j], covs[rows, j]
        offset = np.sqrt(cov[:, 0, 0]) * z[0]
        slope = cov[:, 1, 0] / cov[:, 0, 0]
        spread = np.sqrt(np.maximum(cov[:, 1, 1] - slope * cov[:, 1, 0], 0.0))
        rho = np.maximum(mean[:, 1] + slope * offset + spread * z[1], 0.0)
        return wrap_angle(mean[:, 0] + offset), rho

    def modes(
        self, location: NDArray[np.int64], heading: NDArray, beta: float
    ) -> tuple[NDArray, NDArray]:
        r"""(θ, ρ) of the component the walker follows (``draw="mode"`` of :func:`rollout`).

        :math:`\arg\max_j \pi_j \exp(-\beta\,\mathrm{wrap}(\mu_{\theta j} - \theta_c)^2)`.
        """
        if location.size == 0:
            return np.empty(0), np.empty(0)
        weights, means, _ = _flows_at(self.cliffmap, location)
        off = angle_difference(np.nan_to_num(means[..., 0]), heading[:, None])
        j = np.argmax(weights * np.exp(-beta * off**2), axis=1)
        rows = np.arange(location.size)
        return wrap_angle(means[rows, j, 0]), np.maximum(means[rows, j, 1], 0.0)


def _flows_at(
    cliffmap: CliffMap, location: NDArray[np.int64]
) -> tuple[NDArray, NDArray, NDArray]:
    """:meth:`CliffMap.components_at` with the undirected background's weight set to 0.

    A walker follows the flows: drawing a uniform heading one step in ten would
    be noise, not the map's knowledge (the ranking, :func:`_heading_log_density`,
    keeps the whole density).  A location whose components are all undirected
    (a sparse location whose one flow the prior widened past σθ = 2π) keeps
    its weights: any heading is as likely there.
    """
    weights, means, covs = cliffmap.components_at(location)
    flows = flow_weights(weights, covs)
    none = flows.sum(axis=1) <= 0
    flows[none] = weights[none]
    return flows, means, covs


SPEEDS = ("history", "blend")
"""How :func:`rollout` sets the speed (its ``speed``)."""
DRAWS = ("sample", "all", "mode")
"""What :func:`rollout` draws from the map (its ``draw``)."""


@renamed_keywords(step="time_step")
def rollout(
    cliffmap: CliffMap,
    start: pd.DataFrame,
    horizon: float,
    *,
    n_samples: int = N_SAMPLES,
    time_step: float = STEP,
    beta: float = BETA,
    radius: float | None = None,
    choose: str = "best",
    speed: str = "history",
    draw: str = "sample",
    outside: str = "stop",
    random_state: int | np.random.Generator | None = None,
) -> Rollouts:
    r"""CLiFF-LHMP rollouts (module docstring, steps 2–4) of every track at once.

    Each rollout's ``log_likelihood`` ranks it (MoD-LHMP: the rollouts ranked
    by their likelihood under the map): the mean over the steps it took of
    :math:`\log p_k(\theta_k)`, the density of the heading it moved with under
    the θ-marginal of the SWGMM at the location it sampled,
    :math:`\sum_j \pi_j\,\mathrm{WN}(\theta_k; \mu_{\theta j}, \Sigma_{\theta\theta j})`,
    or :math:`1/2\pi` where no location was within :math:`r_s` (no flow: any
    heading); :math:`-\infty` for a rollout that took no step.

    Parameters
    ----------
    cliffmap : CliffMap
    start : pandas.DataFrame
        :func:`current_motion`.
    horizon : float
        s; ``floor(horizon / time_step)`` steps are taken.
    n_samples : int
        Rollouts per track.
    time_step, beta : float
        Δt (s) and β.
    radius : float, optional
        Sampling radius :math:`r_s`, m; default the map's step (a map read
        from CSV: the median distance between neighbouring locations).
    choose : {"best", "first", "nearest"}
        Which fitted location within :math:`r_s` is sampled: highest q̄, ties
        the nearest; highest q̄, ties the first in the map's order (the
        published code); the nearest (the mixture at the predicted point).
    speed : {"history", "blend"}
        ``"history"``: the start's speed throughout (CLiFF-LHMP);
        ``"blend"``: also the speed moves to the sampled one,
        :math:`\rho \leftarrow \lambda\rho_s + (1 - \lambda)\rho`.
    draw : {"sample", "all", "mode"}
        ``"sample"``: (θ, ρ) drawn from the SWGMM's flows (CLiFF-LHMP; the
        undirected background components are left out, :func:`_flows_at`);
        ``"all"``: drawn from every component, the background included (what
        the published code does with a map file that holds it: it does not
        tell the components apart); ``"mode"``: the mean of the component
        nearest the current heading,
        :math:`\arg\max_j \pi_j \exp(-\beta\,\Delta\theta_j^2)` — every
        rollout of a track is then the same.
    outside : {"stop", "constant"}
        Where no fitted location lies within :math:`r_s`: end the rollout
        before that position (it and the rest are NaN: the published code's
        ``break``), or keep the heading.
    random_state : int or numpy.random.Generator, optional
        The same seed gives the same rollouts.

    Returns
    -------
    Rollouts
    """
    if outside not in ("constant", "stop"):
        raise ValueError(f"outside must be 'constant' or 'stop', not {outside!r}")
    if speed not in SPEEDS:
        raise ValueError(f"speed must be 'history' or 'blend', not {speed!r}")
    if draw not in DRAWS:
        raise ValueError(f"draw must be one of {', '.join(DRAWS)}, not {draw!r}")
    if n_samples < 1:
        raise ValueError(f"n_samples must be at least 1, not {n_samples}")
    r_s = float(radius if radius is not None else cell_size(cliffmap))
    if not (np.isfinite(r_s) and r_s > 0):
        raise ValueError(f"the sampling radius must be positive, not {r_s}")
    n_steps = _steps(horizon, time_step)
    rng = np.random.default_rng(random_state)
    sampler = _Sampler(cliffmap, r_s, choose)
    if sampler.fitted.size == 0:
        raise ValueError(NO_DISTRIBUTION)
    n = len(start) * n_samples
    xy = np.empty((n, n_steps + 1, 2))
    xy[:, 0] = np.repeat(start[["x", "y"]].to_numpy(dtype=float), n_samples, axis=0)
    heading = np.repeat(start["theta"].to_numpy(dtype=float), n_samples)
    rho = np.repeat(start["speed"].to_numpy(dtype=float), n_samples)
    motion = np.full((n, n_steps, 3), np.nan)  # per step: the location sampled, θ, ρ moved with
    active = np.ones(n, dtype=bool)
    for k in range(n_steps + 1):
        location = np.full(n, -1, dtype=np.int64)
        location[active] = sampler.locations(xy[active, k])
        found = location >= 0
        if outside == "stop":
            xy[active & ~found, k:] = np.nan
            active &= found
        if k == n_steps:
            break
        drawn = (
            sampler.modes(location[found], heading[found], beta)
            if draw == "mode"
            else sampler.velocities(location[found], rng, flows_only=draw == "sample")
        )
        _blend(drawn, found, heading, rho, beta, speed)
        motion[active, k] = np.column_stack([location, heading, rho])[active]
        xy[active, k + 1] = (
            xy[active, k]
            + (rho * time_step)[active, None]
            * np.column_stack([np.cos(heading), np.sin(heading)])[active]
        )
    shaped = xy.reshape(len(start), n_samples, n_steps + 1, 2)
    times = _times(start, np.arange(n_steps + 1), time_step)
    guided = (motion[..., 0] >= 0).sum(axis=1)  # NaN (not taken) compares False
    return Rollouts(
        start["track_id"].to_numpy(),
        times,
        shaped,
        guided.reshape(len(start), -1),
        _mean_log_likelihood(cliffmap, motion).reshape(len(start), -1),
    )


def _blend(
    sampled: tuple[NDArray, NDArray],
    found: NDArray[np.bool_],
    heading: NDArray,
    rho: NDArray,
    beta: float,
    speed: str,
) -> None:
    r"""Eq. 6 in place: :math:`\lambda = e^{-\beta\Delta\theta^2}`, the λ-weighted circular mean.

    With ``speed="blend"`` also :math:`\rho \leftarrow \lambda\rho_s + (1 - \lambda)\rho`.
    """
    theta_s, rho_s = sampled
    current = heading[found]
    lam = np.exp(-beta * angle_difference(theta_s, current) ** 2)
    heading[found] = circular_mean(
        np.stack([theta_s, current]), weights=np.stack([lam, 1.0 - lam]), axis=0
    )
    if speed == "blend":
        rho[found] = lam * rho_s + (1.0 - lam) * rho[found]


def _mean_log_likelihood(cliffmap: CliffMap, motion: NDArray) -> NDArray[np.float64]:
    r"""Per rollout, the mean over its steps of :math:`\log p_k(\theta_k)` (:func:`rollout`)."""
    location = motion[..., 0]
    taken = np.isfinite(location)  # a stopped rollout takes no more steps
    log_p = np.full(location.shape, -np.log(TWO_PI))  # unguided: a uniform heading
    guided = taken & (location >= 0)
    log_p[guided] = _heading_log_density(
        cliffmap, location[guided].astype(np.int64), motion[..., 1][guided]
    )
    log_p[~taken] = 0.0
    count = taken.sum(axis=1)
    return np.divide(log_p.sum(axis=1), count, out=np.full(count.size, -np.inf), where=count > 0)


def _heading_log_density(
    cliffmap: CliffMap, location: NDArray[np.int64], theta: NDArray
) -> NDArray[np.float64]:
    r"""Log-density of headings under the θ-marginal of each location's SWGMM.

    :math:`\log \sum_j \pi_j \sum_w
    \mathcal N(\theta + 2\pi w; \mu_{\theta j}, \Sigma_{\theta\theta j})` (Kucner et al.
    2017, eq. 3 with ρ integrated out), windings by :func:`cliffmap.swgmm.windings`.
    """
    weights, means, covs = cliffmap.components_at(location)
    real = weights > 0
    var = np.where(real, covs[..., 0, 0], 1.0)[..., None]
    log_w = np.log(weights, out=np.full(weights.shape, -np.inf), where=real)[..., None]
    delta = angle_difference(theta[:, None], np.where(real, means[..., 0], 0.0))
    unwrapped = delta[..., None] + windings(covs[real])  # (n, J, windings)
    log_terms = log_w - 0.5 * unwrapped**2 / var - 0.5 * np.log(TWO_PI * var)
    return logsumexp(log_terms.reshape(len(location), -1), axis=1)


@renamed_keywords(method="predictor")
def predict(
    cliffmap: CliffMap | None,
    tracks: pd.DataFrame,
    horizon: float,
    *,
    predictor: str = "cliff",
    history: float = HISTORY,
    history_sigma: float = HISTORY_SIGMA,
    heading: str = "velocity",
    include_last: bool = True,
    **options: object,
) -> Rollouts:
    """Predict every track of ``tracks`` from its end, ``horizon`` s ahead.

    Parameters
    ----------
    cliffmap : CliffMap or None
        None only for ``predictor="cv"``.
    tracks : pandas.DataFrame
        Observations with ``track_id``.
    horizon : float
        s; ``floor(horizon / time_step)`` steps.
    predictor : {"cliff", "cv"}
        CLiFF-LHMP (:func:`rollout`, ``options`` are its keywords) or
        constant velocity (:func:`constant_velocity`, ``options``: ``time_step``).
    history, history_sigma, heading, include_last
        The state predicted from: :func:`current_motion` (``sigma`` there).
    **options
        Keywords of :func:`rollout` (``predictor="cliff"``) or ``time_step`` (``"cv"``).

    Returns
    -------
    Rollouts
    """
    start = current_motion(
        tracks, history=history, sigma=history_sigma, heading=heading, include_last=include_last
    )
    if predictor == "cv":
        return constant_velocity(start, horizon, **options)  # type: ignore[arg-type]
    if predictor != "cliff":
        raise ValueError(f"predictor must be 'cliff' or 'cv', not {predictor!r}")
    if cliffmap is None:
        raise ValueError("predictor 'cliff' needs a map")
    return rollout(cliffmap, start, horizon, **options)  # type: ignore[arg-type]


# ----------------------------------------------------------------- evaluation
def split_tracks(
    tracks: pd.DataFrame,
    *,
    history: float = HISTORY,
    min_future: float = STEP,
    idle: tuple[float, float] | None = (4.0, 1.0),
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Cut each track into the observed history and the future to predict.

    The history is a track's detections within ``history`` s of its first
    one, with half a sampling period of slack (at 2.5 Hz: 9 detections,
    3.2 s; at 1 Hz: 4), the future the rest.  Tracks are kept when their
    future lasts at least ``min_future`` s and — CLiFF-LHMP's
    ``check_human_traj_data`` — the person is never idle: every pair of
    detections ``idle[0]`` s apart (the code: 10 samples at 2.5 Hz) is at
    least ``idle[1]`` m apart (None: keep idle tracks).

    Parameters
    ----------
    tracks : pandas.DataFrame
        Observations with ``track_id``.
    history : float
        Length of the observed history, s.
    min_future : float
        Shortest future a kept track must have, s.
    idle : (float, float) or None
        ``(seconds, metres)`` of the idle test; None keeps idle tracks.

    Returns
    -------
    history, future : pandas.DataFrame
        Observation rows of the kept tracks.
    """
    frame = _sorted_tracks(tracks)
    track = frame["track_id"].to_numpy()
    time = frame["time"].to_numpy()
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    bounds = np.r_[starts, track.size]
    observed = np.zeros(track.size, dtype=bool)
    keep = np.zeros(track.size, dtype=bool)
    xy = frame[["x", "y"]].to_numpy()
    for a, b in itertools.pairwise(bounds):
        t = time[a:b]
        period = float(np.median(np.diff(t))) if b - a > 1 else 0.0
        n_obs = int(np.searchsorted(t, t[0] + history + 0.5 * period, side="right"))
        observed[a : a + n_obs] = True
        long_enough = n_obs < b - a and t[-1] - t[n_obs - 1] >= min_future - 1e-9
        keep[a:b] = long_enough and (idle is None or not _is_idle(t, xy[a:b], *idle))
    return frame[observed & keep], frame[~observed & keep]


def _is_idle(t: NDArray, xy: NDArray, interval: float, distance: float) -> bool:
    later = np.searchsorted(t, t + interval - 1e-9)
    has = later < t.size
    gaps = np.hypot(*(xy[later[has]] - xy[has]).T)
    return bool(np.any(gaps < distance))


def truth_at(future: pd.DataFrame, last: pd.DataFrame, times: NDArray) -> NDArray[np.float64]:
    """True positions at ``times``, linear in time between detections; NaN beyond the track.

    Parameters
    ----------
    future : pandas.DataFrame
        The detections after each track's start (``track_id, time, x, y``).
    last : pandas.DataFrame
        One row per track, the start (:func:`current_motion`), in the order of ``times``.
    times : ndarray, shape (n_tracks, n_steps + 1)

    Returns
    -------
    ndarray, shape (n_tracks, n_steps + 1, 2)
        NaN also for a track without a detection in ``future``.
    """
    out = np.full((*times.shape, 2), np.nan)
    groups = dict(tuple(future.groupby("track_id", sort=True)))
    for i, track_id in enumerate(last["track_id"].to_numpy()):
        if track_id not in groups:  # no detection after the start: nothing to score
            continue
        rows = pd.concat([last.iloc[[i]], groups[track_id]])
        t = rows["time"].to_numpy()
        inside = times[i] <= t[-1] + 1e-9
        for c, name in enumerate(("x", "y")):
            out[i, inside, c] = np.interp(times[i, inside], t, rows[name].to_numpy())
    return out


def _horizon_steps(h: float, time_step: float, n_steps: int) -> int:
    k = round(float(h) / time_step)
    if not np.isclose(k * time_step, h, rtol=1e-9, atol=1e-9):
        raise ValueError(f"horizon {h} s is not a multiple of the step ({time_step} s)")
    if not 1 <= k <= n_steps:
        raise ValueError(f"horizon {h} s is not within the {n_steps} predicted steps")
    return k


def track_errors(
    predicted: Rollouts, truth: NDArray[np.float64], horizon: float, time_step: float
) -> pd.DataFrame:
    r"""Each track's ADE and FDE at one horizon (:func:`displacement_errors` defines them).

    Parameters
    ----------
    predicted : Rollouts
    truth : ndarray, shape (n_tracks, n_steps + 1, 2)
        True positions at ``predicted.time``, NaN where unknown.
    horizon, time_step : float
        s; the horizon a multiple of the step.

    Returns
    -------
    pandas.DataFrame
        One row per track that counts at ``horizon`` (its truth reaches it, and
        a sample does): ``track_id, samples, ADE, FDE`` (the means over its
        samples), ``minADE, minFDE`` (the best sample), m.
    """
    error = np.linalg.norm(predicted.xy - truth[:, None], axis=-1)[:, :, 1:]  # (T, S, K)
    k = _horizon_steps(horizon, time_step, error.shape[2])
    ade = error[:, :, :k].mean(axis=2)  # NaN where the sample or the truth is missing
    fde = error[:, :, k - 1]
    valid = np.isfinite(ade)
    counted = valid.any(axis=1)
    n = valid.sum(axis=1)[counted]
    ade, fde, valid = ade[counted], fde[counted], valid[counted]
    return pd.DataFrame(
        {
            "track_id": predicted.track_id[counted],
            "samples": n,
            "ADE": np.where(valid, ade, 0.0).sum(axis=1) / n,
            "FDE": np.where(valid, fde, 0.0).sum(axis=1) / n,
            "minADE": np.where(valid, ade, np.inf).min(axis=1),
            "minFDE": np.where(valid, fde, np.inf).min(axis=1),
        }
    )


@renamed_keywords(step="time_step")
def displacement_errors(
    predicted: Rollouts,
    truth: NDArray[np.float64],
    horizons: NDArray[np.float64],
    time_step: float,
) -> pd.DataFrame:
    r"""ADE and FDE at each horizon.

    With :math:`e_{isk} = \lVert \hat x_{isk} - x_{ik} \rVert` the error of
    sample :math:`s` of track :math:`i` at step :math:`k` and
    :math:`K = \mathrm{round}(h / \Delta t)`:
    :math:`\mathrm{ADE}_{is}(h) = \frac1K \sum_{k=1}^{K} e_{isk}` and
    :math:`\mathrm{FDE}_{is}(h) = e_{isK}`.  A track counts at horizon
    :math:`h` when its truth reaches :math:`K` steps and at least one sample
    does; ``ADE``/``FDE`` average over its samples (CLiFF-LHMP's
    ``ADE_mean``/``FDE_mean``) then over tracks; ``minADE``/``minFDE`` take the
    best sample (best of ``n_samples``).

    Parameters
    ----------
    predicted : Rollouts
    truth : ndarray, shape (n_tracks, n_steps + 1, 2)
        True positions at ``predicted.time``, NaN where unknown.
    horizons : array_like
        s, multiples of ``time_step`` (else ValueError: the errors at another
        time would be reported under ``h``).
    time_step : float

    Returns
    -------
    pandas.DataFrame
        ``horizon, tracks, samples, ADE, FDE, minADE, minFDE`` (m; NaN where no
        track counts).
    """
    rows = []
    for h in np.asarray(horizons, dtype=float):
        per_track = track_errors(predicted, truth, float(h), time_step)
        means = per_track[["ADE", "FDE", "minADE", "minFDE"]].mean()
        rows.append(
            {"horizon": h, "tracks": len(per_track), "samples": int(per_track["samples"].sum())}
            | {name: float(value) for name, value in means.items()}
        )
    return pd.DataFrame(rows)


def score_horizons(horizon: float, time_step: float) -> NDArray[np.float64]:
    """Quarter, half, three quarters and all of ``horizon``, each floored to a whole step.

    Parameters
    ----------
    horizon, time_step : float
        s.

    Returns
    -------
    ndarray
        Distinct horizons, s, ascending; at least one step.
    """
    n_steps = _steps(horizon, time_step)
    k = np.unique(np.maximum(np.floor(n_steps * np.array([0.25, 0.5, 0.75, 1.0])), 1))
    return k * time_step


def against_truth(
    predicted: Rollouts,
    observed: pd.DataFrame,
    truth: pd.DataFrame,
    horizons: NDArray[np.float64],
    time_step: float,
    baseline: Rollouts | None = None,
) -> pd.DataFrame:
    """ADE/FDE of rollouts predicted from the end of ``observed`` against ``truth``.

    Each predicted track is continued by the detections of the same
    ``track_id`` in ``truth`` after its last observed one (linear in time,
    :func:`truth_at`); :func:`displacement_errors` scores the samples, the
    most likely rollout (:meth:`Rollouts.most_likely`), the mean path
    (:meth:`Rollouts.mean_path`) and, given a ``baseline``, the mean path
    continued by it where every rollout stopped (:meth:`Rollouts.continued`:
    a prediction of every track to the horizon).

    Parameters
    ----------
    predicted : Rollouts
    observed : pandas.DataFrame
        The tracks predicted from (their last detections are the starts).
    truth : pandas.DataFrame
        Observations with ``track_id``: what happened next.
    horizons : ndarray
        s, multiples of ``time_step``.
    time_step : float
    baseline : Rollouts, optional
        Of the same tracks and times, e.g. :func:`constant_velocity` from the
        same start.

    Returns
    -------
    pandas.DataFrame
        :func:`displacement_errors` columns and ``ADE (most likely)``,
        ``FDE (most likely)``, ``ADE (mean path)``, ``FDE (mean path)`` (and
        ``ADE (mean path, then baseline)``, ``FDE (...)``).

    Raises
    ------
    ValueError
        No track of ``truth`` goes on after a predicted track's start.
    """
    last = _sorted_tracks(observed).groupby("track_id", sort=True).tail(1)
    start_time = last.set_index("track_id")["time"]
    later = _sorted_tracks(truth)
    later = later[later["time"] > later["track_id"].map(start_time).fillna(np.inf).to_numpy()]
    if later.empty:
        raise ValueError("no track of the truth goes on after the end of a predicted track")
    true_xy = truth_at(later, last, predicted.time)
    table = displacement_errors(predicted, true_xy, horizons, time_step)
    singles = {"most likely": predicted.most_likely(), "mean path": predicted.mean_path()}
    if baseline is not None:
        singles["mean path, then baseline"] = singles["mean path"].continued(baseline)
    for name, single in singles.items():
        scored = displacement_errors(single, true_xy, horizons, time_step)
        table[f"ADE ({name})"], table[f"FDE ({name})"] = scored["ADE"], scored["FDE"]
    return table


@renamed_keywords(step="time_step")
def evaluate(
    cliffmap: CliffMap,
    tracks: pd.DataFrame,
    horizons: NDArray[np.float64],
    *,
    history: float = HISTORY,
    history_sigma: float = HISTORY_SIGMA,
    time_step: float = STEP,
    idle: tuple[float, float] | None = (4.0, 1.0),
    **options: object,
) -> pd.DataFrame:
    """ADE/FDE of CLiFF-LHMP and of constant velocity on the same tracks and horizons.

    Tracks are cut by :func:`split_tracks`; both methods start from the same
    :func:`current_motion`; ``options`` go to :func:`rollout`.

    Parameters
    ----------
    cliffmap : CliffMap
        The map the CLiFF-LHMP rollouts sample.
    tracks : pandas.DataFrame
        Observations with ``track_id``.
    horizons : ndarray of float
        Prediction horizons, s, at which the errors are measured.
    history, history_sigma : float
        The state predicted from: :func:`current_motion`.
    time_step : float
        Time step of the rollouts, s; also the shortest future a track must
        have to be predicted (``min_future`` of :func:`split_tracks`).
    idle : (float, float) or None
        The idle-track filter of :func:`split_tracks`.
    **options
        Keywords of :func:`rollout`.

    Returns
    -------
    pandas.DataFrame
        :func:`displacement_errors` rows with a ``method`` column
        (``"cliff"``, ``"cv"``).
    """
    observed, future = split_tracks(tracks, history=history, min_future=time_step, idle=idle)
    if observed.empty:
        raise ValueError("no track is long enough to be predicted")
    start = current_motion(observed, history=history, sigma=history_sigma)
    horizon = float(np.max(horizons))
    results = []
    for method, rollouts in (
        ("cliff", rollout(cliffmap, start, horizon, time_step=time_step, **options)),  # type: ignore[arg-type]
        ("cv", constant_velocity(start, horizon, time_step=time_step)),
    ):
        truth = truth_at(future, start, rollouts.time)
        table = displacement_errors(rollouts, truth, horizons, time_step)
        results.append(table.assign(method=method))
    return pd.concat(results, ignore_index=True)
