"""Figures of observations and maps (matplotlib), after the paper's Figs. 1 and 10.

* :func:`plot_observations` — raw velocities as arrows coloured by
  orientation (Fig. 10a);
* :func:`plot_modes` — the map: one arrow per component with mixing factor
  above a threshold, coloured by orientation, length proportional to speed
  (Fig. 10b);
* :func:`plot_motion` — motion probability p̄ as a heat map (Fig. 10c), colours
  from 0 (black: no motion seen) to the map's largest p̄;
* :func:`plot_location` — one location's SWGMM on the cylinder, with its data
  (Fig. 1);
* :func:`plot_occupancy` — an occupancy grid as the background of a map;
* :func:`plot_prediction` — predicted rollouts over the map, with the observed
  part and the truth (as the figures of CLiFF-LHMP, Zhu et al. 2023).

Orientation colours use the cyclic ``hsv`` colour map, so that θ = 0 and
θ = 2π get the same colour.  Every function takes an optional
``ax`` and returns it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.collections import PathCollection, QuadMesh
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from cliffmap import swgmm
from cliffmap.circular import TWO_PI
from cliffmap.fileutil import atomic_path
from cliffmap.grid import median_spacing
from cliffmap.map import CliffMap
from cliffmap.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from cliffmap.swgmm import undirected

__all__ = [
    "ORIENTATION_CMAP",
    "THETA_TICKS",
    "arrow_scale",
    "figure_size",
    "map_figure",
    "map_label",
    "map_step",
    "mode_table",
    "nice_speed",
    "observation_scale",
    "plot_location",
    "plot_modes",
    "plot_motion",
    "plot_observations",
    "plot_occupancy",
    "plot_prediction",
    "plot_trust",
    "plot_values",
    "save_figure",
]

ORIENTATION_CMAP = "hsv"


def _axes(ax: Axes | None, cliffmap: CliffMap | None = None) -> Axes:
    if ax is None:
        size = figure_size(cliffmap) if cliffmap is not None else (8.0, 6.0)
        _, ax = plt.subplots(figsize=size, layout="constrained")
    return ax


def figure_size(cliffmap: CliffMap, width: float = 9.0) -> tuple[float, float]:
    """A figure size (inches) that follows the map's aspect: ``width`` wide, colour bar included.

    The plot area is ``width - 1.5`` in wide and as tall as the map's extent
    (plus one step of margin) asks, within 3–12 in; 1 in more for the title
    and the axis labels.

    Parameters
    ----------
    cliffmap : CliffMap
        The map whose extent and step set the height.
    width : float
        Figure width, in.

    Returns
    -------
    (float, float)
        ``(width, height)``, in.
    """
    pad = map_step(cliffmap)
    dx = float(np.ptp(cliffmap.x)) + 2 * pad
    dy = float(np.ptp(cliffmap.y)) + 2 * pad
    plot_width = width - 1.5
    height = float(np.clip(plot_width * dy / max(dx, 1e-9), 3.0, 12.0)) + 1.0
    return width, round(height, 2)


def map_figure(cliffmap: CliffMap, width: float = 9.0) -> tuple[Figure, Axes]:
    """``plt.subplots`` of :func:`figure_size` (what ``cliffmap plot`` draws a layer on).

    Parameters
    ----------
    cliffmap, width
        As in :func:`figure_size`.

    Returns
    -------
    (matplotlib.figure.Figure, matplotlib.axes.Axes)
    """
    figure, ax = plt.subplots(figsize=figure_size(cliffmap, width), layout="constrained")
    return figure, ax


def nice_speed(value: float) -> float:
    """The 1-2-5 number nearest below ``value`` (a speed key's length), 1 for nothing.

    Parameters
    ----------
    value : float
        A speed, m/s; 1 is returned when it is not a positive finite number.
    """
    if not (np.isfinite(value) and value > 0):
        return 1.0
    exponent = np.floor(np.log10(value))
    mantissa = value / 10**exponent
    return float([m for m in (1.0, 2.0, 5.0, 10.0) if m <= mantissa + 1e-9][-1] * 10**exponent)


def _speed_key(ax: Axes, quiver: Any, speeds: NDArray[np.float64], scale: float) -> float:
    """A quiver key of a round speed near the 95th percentile, bottom left of the figure."""
    typical = float(np.quantile(speeds, 0.95)) if len(speeds) else 1.0
    key = nice_speed(typical)
    ax.quiverkey(
        quiver, 0.03, 0.025, scale * key, f"key: {key:g} m/s", labelpos="E",
        coordinates="figure", color="k", fontproperties={"size": "small"},
    )  # fmt: skip
    return key


def _orientation_colorbar(ax: Axes, mappable: Any) -> None:
    bar = ax.figure.colorbar(mappable, ax=ax, shrink=0.8)
    bar.set_ticks([0, np.pi / 2, np.pi, 3 * np.pi / 2, TWO_PI])
    bar.set_ticklabels(["0", "π/2", "π", "3π/2", "2π"])
    bar.set_label("orientation θ [rad]")


def _orientation_arrows(
    ax: Axes, table: pd.DataFrame, scale: float, alpha: NDArray | None = None, **style: Any
) -> Any:
    """Arrows from ``(x, y)`` along ``theta``, ``scale · speed`` m long, coloured by orientation.

    ``alpha`` (one per arrow) makes each arrow as opaque as given.  Returns the quiver.
    """
    theta = table["theta"].to_numpy()
    length = scale * table["speed"].to_numpy()
    norm = mpl.colors.Normalize(0, TWO_PI)
    colour: dict[str, Any] = {}
    if alpha is not None:
        rgba = mpl.colormaps[ORIENTATION_CMAP](norm(theta))
        rgba[:, 3] = alpha
        colour = {"color": rgba}
    args = [table["x"].to_numpy(), table["y"].to_numpy(), length * np.cos(theta),
            length * np.sin(theta)]  # fmt: skip
    if alpha is None:
        args.append(theta)
        colour = {"cmap": ORIENTATION_CMAP, "norm": norm}
    quiver = ax.quiver(*args, angles="xy", scale_units="xy", scale=1.0, **colour, **style)
    mappable = mpl.cm.ScalarMappable(norm=norm, cmap=ORIENTATION_CMAP)
    _orientation_colorbar(ax, quiver if alpha is None else mappable)
    return quiver


def observation_scale(observations: pd.DataFrame) -> float:
    """Arrow length per unit speed (m per m/s) of observation arrows, from the data.

    An observation at the 95th percentile of speed spans 1/30 of the larger
    side of the observed area: wind at 0.05 m/s in a 4 m room and people at
    1.5 m/s in a 90 m hall both get visible arrows.

    Parameters
    ----------
    observations : pandas.DataFrame
        Observations table (``x``, ``y``, ``speed``); zero-speed rows are
        left out, and 1 is returned when none moves.
    """
    moving = observations[observations["speed"] > 0]
    if moving.empty:
        return 1.0
    extent = max(float(np.ptp(moving["x"])), float(np.ptp(moving["y"])), 1e-6)
    typical = float(np.quantile(moving["speed"].to_numpy(), 0.95))
    return extent / 30.0 / max(typical, 1e-9)


def _frame(ax: Axes, title: str) -> None:
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)


def plot_observations(
    observations: pd.DataFrame,
    ax: Axes | None = None,
    *,
    max_arrows: int = 20000,
    scale: float | None = None,
    random_state: int = 0,
) -> Axes:
    """Velocity observations as arrows coloured by orientation (paper Fig. 10a), with a speed key.

    Parameters
    ----------
    observations : pandas.DataFrame
        Observations table; zero-speed rows are not drawn.
    ax : matplotlib.axes.Axes, optional
        Where to draw; a new figure if None.
    max_arrows : int
        At most this many arrows, a seeded random subset.
    scale : float, optional
        Arrow length per unit speed, m per (m/s); default
        :func:`observation_scale` (from the data's speeds and extent).
    random_state : int
        Seed of the subset.

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _axes(ax)
    moving = observations[observations["speed"] > 0]
    if scale is None:
        scale = observation_scale(moving)
    if len(moving) > max_arrows:
        moving = moving.sample(max_arrows, random_state=random_state)
    quiver = _orientation_arrows(ax, moving, scale, width=0.0015)
    _speed_key(ax, quiver, moving["speed"].to_numpy(), scale)
    source = ";".join(Path(s).name for s in str(observations.attrs.get("source", "")).split(";"))
    where = f" of {source}" if source else ""
    _frame(ax, f"velocity observations{where} ({len(moving)} drawn)")
    return ax


def mode_table(cliffmap: CliffMap, min_weight: float = 0.05) -> pd.DataFrame:
    """One row per flow with mixing factor above ``min_weight`` (not the undirected background).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    min_weight : float
        Smallest mixing factor listed.
    """
    ds = cliffmap.dataset
    weight = ds["weight"].to_numpy()
    loc, comp = np.nonzero((weight > min_weight) & ~undirected(ds["covariance"].to_numpy()))
    return pd.DataFrame(
        {
            "x": ds["x"].to_numpy()[loc],
            "y": ds["y"].to_numpy()[loc],
            "theta": ds["mean_theta"].to_numpy()[loc, comp],
            "speed": ds["mean_speed"].to_numpy()[loc, comp],
            "weight": weight[loc, comp],
        }
    )


def map_step(cliffmap: CliffMap) -> float:
    """The map's grid step, or half the typical distance between arbitrary locations.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    """
    step = float(cliffmap.dataset.attrs.get("step", np.nan))
    if np.isfinite(step) and step > 0:
        return step
    spacing = median_spacing(cliffmap.x, cliffmap.y)
    return spacing / 2 if spacing > 0 else 0.5  # one location, or all at one point: 0.5 m


def arrow_scale(cliffmap: CliffMap, speeds: NDArray[np.float64]) -> float:
    """Arrow length per unit speed (m per m/s) of mode arrows.

    A mode at the 95th percentile of ``speeds`` spans 0.9 :func:`map_step`.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    speeds : ndarray
        Mean speeds of the drawn modes, m/s.
    """
    typical = float(np.quantile(speeds, 0.95)) if len(speeds) else 1.0
    return 0.9 * map_step(cliffmap) / max(typical, 1e-9)


def map_label(cliffmap: CliffMap) -> str:
    """What a map was built from, for titles: input file, format and span, from its attrs.

    Parameters
    ----------
    cliffmap : CliffMap
        The map; its ``source``, ``input_format`` and ``total_time``
        attributes are used, each when present.
    """
    attrs = cliffmap.dataset.attrs
    parts = [str(attrs.get("source", "") or "")]
    if attrs.get("input_format"):
        parts.append(f"({attrs['input_format']})")
    total = float(attrs.get("total_time", np.nan))
    if np.isfinite(total) and total > 0:
        parts.append(f"{total / 3600:.2g} h" if total >= 3600 else f"{total:.0f} s")
    return " ".join(p for p in parts if p)


def plot_modes(
    cliffmap: CliffMap,
    ax: Axes | None = None,
    *,
    min_weight: float = 0.05,
    scale: float | None = None,
    max_per_location: int | None = 3,
) -> Axes:
    """The map's modes as arrows (paper Fig. 10b), with a speed key.

    One arrow per component with mixing factor above ``min_weight`` (at most
    ``max_per_location`` of the heaviest per location), from the location,
    coloured by mean orientation and as opaque as its mixing factor (0.3 to
    1), length proportional to mean speed (``scale`` m per m/s; default: a
    mode at the 95th percentile of speed spans 0.9 grid steps, or 0.45 of the
    typical distance between arbitrary locations); the key above the axes is
    a round speed near that percentile.  The title names the input
    (:func:`map_label`).  A new figure (``ax=None``) follows the map's aspect
    (:func:`figure_size`).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    ax : matplotlib.axes.Axes, optional
        Where to draw.
    min_weight : float
        Smallest mixing factor drawn.
    scale : float, optional
        Arrow length per unit speed, m per (m/s).
    max_per_location : int or None
        Most arrows per location, by weight; None: all.

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = _axes(ax, cliffmap)
    modes = mode_table(cliffmap, min_weight)
    if max_per_location is not None and len(modes):
        modes = modes.sort_values("weight", ascending=False, kind="stable")
        modes = modes[modes.groupby(["x", "y"]).cumcount() < max_per_location].sort_index()
    step = map_step(cliffmap)
    if scale is None:
        scale = arrow_scale(cliffmap, modes["speed"].to_numpy())
    alpha = 0.3 + 0.7 * np.clip(modes["weight"].to_numpy(), 0.0, 1.0)
    quiver = _orientation_arrows(ax, modes, scale, alpha, width=0.0035, headwidth=3.5)
    _speed_key(ax, quiver, modes["speed"].to_numpy(), scale)
    fitted = int((cliffmap.dataset["n_components"] > 0).sum())
    most = "" if max_per_location is None else f", ≤ {max_per_location} per location"
    _frame(
        ax,
        f"CLiFF-map {map_label(cliffmap)}\nmodes, mixing factor > {min_weight:g}{most} "
        f"(opacity: weight; {fitted} locations)",
    )
    pad = step
    ax.set_xlim(cliffmap.x.min() - pad, cliffmap.x.max() + pad)
    ax.set_ylim(cliffmap.y.min() - pad, cliffmap.y.max() + pad)
    return ax


def plot_motion(cliffmap: CliffMap, ax: Axes | None = None, *, cmap: str = "inferno") -> Axes:
    """Motion probability p̄ as a heat map (paper Fig. 10c).

    A regular grid is drawn cell by cell; arbitrary locations as coloured dots.
    Colours run from 0 (black: no motion seen) to the map's largest p̄ (1 if
    it has none above 0): a place people cross 2 % of the time, as the
    Edinburgh forum, still shows its flows (on a 0–1 scale it was all black),
    and an auto range would draw the least p̄ of a windy map (0.90) black.

    Parameters
    ----------
    cliffmap, ax, cmap
        As in :func:`plot_values`.
    """
    p = cliffmap.dataset["motion_probability"].to_numpy()
    top = float(np.nanmax(p, initial=0.0))
    return plot_values(cliffmap, p, ax, cmap=cmap, label="motion probability p̄ = T_m / T_o",
                       title=f"motion probability, {map_label(cliffmap)}",
                       vmin=0.0, vmax=min(top, 1.0) if top > 0 else 1.0)  # fmt: skip


def plot_trust(cliffmap: CliffMap, ax: Axes | None = None, *, cmap: str = "viridis") -> Axes:
    """Trust factor of each location's distribution (paper Figs. 13b, 14b).

    Parameters
    ----------
    cliffmap, ax, cmap
        As in :func:`plot_values`.
    """
    trust = cliffmap.dataset["trust"].to_numpy()
    title = f"trust ({cliffmap.dataset.attrs.get('imputation', 'measured')})"
    fitted = cliffmap.dataset["n_components"].to_numpy() > 0
    measured = bool(np.all(trust[fitted] == 1.0)) if fitted.any() else True
    if measured:
        title = "trust: all measured (1 at every fitted location; no imputation)"
        trust = np.where(fitted, trust, np.nan)  # cells without a distribution left blank
    return plot_values(cliffmap, trust, ax, cmap=cmap, label="trust factor", title=title,
                       vmin=0.0, vmax=1.0)  # fmt: skip


def plot_values(
    cliffmap: CliffMap,
    values: NDArray[np.float64],
    ax: Axes | None = None,
    *,
    cmap: str = "viridis",
    label: str = "",
    title: str = "",
    vmin: float | None = None,
    vmax: float | None = None,
) -> Axes:
    """One value per location as a heat map: cells of a regular grid, or dots elsewhere.

    NaN values are left blank (e.g. stability where a session has no
    distribution).  ``vmin``/``vmax`` fix the colour range (default: the
    values' range).

    Parameters
    ----------
    cliffmap : CliffMap
        The map whose locations the values belong to.
    values : ndarray, shape (L,)
        One value per location.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    cmap : str
        Colour map.
    label : str
        Colour bar label.
    title : str
        Axes title.
    vmin, vmax : float, optional
        Colour range.
    """
    ax = _axes(ax, cliffmap)
    p = np.asarray(values, dtype=float)
    shape = cliffmap.grid_shape
    mesh: QuadMesh | PathCollection
    if shape is not None:
        mesh = ax.pcolormesh(
            cliffmap.x.reshape(shape),
            cliffmap.y.reshape(shape),
            p.reshape(shape),
            cmap=cmap,
            shading="nearest",
            vmin=vmin,
            vmax=vmax,
        )
    else:
        mesh = ax.scatter(cliffmap.x, cliffmap.y, c=p, cmap=cmap, s=60, vmin=vmin, vmax=vmax,
                          edgecolors="0.3", linewidths=0.5)  # fmt: skip
    ax.figure.colorbar(mesh, ax=ax, shrink=0.8, label=label)
    _frame(ax, title)
    return ax


def plot_location(
    cliffmap: CliffMap,
    location: int,
    observations: NDArray[np.float64] | None = None,
    fig: Figure | None = None,
    *,
    resolution: int = 120,
) -> Figure:
    """One location's SWGMM on the cylinder, with its data (paper Fig. 1).

    Left: the density unrolled over (θ, ρ) with the observations on top;
    right: the same density on the cylinder surface (θ around, ρ up).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    location : int
        Index of the location; it must have a mixture.
    observations : ndarray, shape (n, 2), optional
        The location's (θ, ρ) observations.
    fig : matplotlib.figure.Figure, optional
        Where to draw; default a new figure.
    resolution : int
        Grid points per axis of the density.
    """
    weights, means, covs = cliffmap.mixture(location)
    if weights.size == 0:
        raise ValueError(f"location {location} has no fitted distribution")
    if fig is None:
        fig = plt.figure(figsize=(11, 4.5), layout="constrained")
    top = float(np.max(means[:, 1] + 3.5 * np.sqrt(covs[:, 1, 1])))
    if observations is not None and len(observations):  # the data's bulk, not a stray fast one
        top = 1.2 * float(np.quantile(observations[:, 1], 0.995))
    bottom = 0.0
    theta = np.linspace(0, TWO_PI, resolution)
    rho = np.linspace(bottom, top, resolution)
    tt, rr = np.meshgrid(theta, rho)
    density = swgmm.pdf(np.column_stack([tt.ravel(), rr.ravel()]), weights, means, covs)
    density = density.reshape(tt.shape)

    flat = fig.add_subplot(1, 2, 1)
    filled = flat.contourf(tt, rr, density, levels=20, cmap="viridis")
    if observations is not None:
        flat.scatter(observations[:, 0], observations[:, 1], s=3, c="w", alpha=0.5, lw=0)
    flat.scatter(means[:, 0], means[:, 1], marker="x", c="r", s=60, label="component means")
    flat.set_xlabel("orientation θ [rad]")
    flat.set_ylabel("speed ρ [m/s]")
    flat.set_xlim(0, TWO_PI)
    flat.legend(loc="upper right", fontsize="small")
    fig.colorbar(filled, ax=flat, label="density")
    x, y = float(cliffmap.x[location]), float(cliffmap.y[location])
    flat.set_title(f"location {location} at ({x:.2f}, {y:.2f}) m: {weights.size} component(s)")

    cyl = fig.add_subplot(1, 2, 2, projection="3d")
    colours = mpl.colormaps["viridis"](density / density.max())
    cyl.plot_surface(
        np.cos(tt),
        np.sin(tt),
        rr,
        facecolors=colours,
        shade=False,
        rstride=2,
        cstride=2,
        linewidth=0,
    )
    if observations is not None:
        cyl.scatter(
            1.02 * np.cos(observations[:, 0]),
            1.02 * np.sin(observations[:, 0]),
            observations[:, 1],
            s=2,
            c="k",
            alpha=0.4,
        )
    cyl.set_zlabel("speed ρ [m/s]")
    cyl.set_xticks([])
    cyl.set_yticks([])
    _theta_ticks(cyl, bottom)
    cyl.set_title("on the cylinder (θ around, ρ up)")
    return fig


#: θ ticks around the cylinder of :func:`plot_location`.
THETA_TICKS = {0.0: "0", np.pi / 2: "π/2", np.pi: "π", 3 * np.pi / 2: "3π/2"}


def _theta_ticks(cyl: Any, z: float) -> None:
    """θ ticks on the bottom ring of the cylinder: a ring, a tick every π/4, a label every π/2."""
    ring = np.linspace(0, TWO_PI, 181)
    cyl.plot(np.cos(ring), np.sin(ring), np.full_like(ring, z), color="k", lw=0.8)
    for theta in np.arange(8) * np.pi / 4:
        c, s = np.cos(theta), np.sin(theta)
        cyl.plot([c, 1.12 * c], [s, 1.12 * s], [z, z], color="k", lw=0.8)
    for theta, text in THETA_TICKS.items():
        c, s = np.cos(theta), np.sin(theta)
        cyl.text(1.3 * c, 1.3 * s, z, f"θ={text}", ha="center", va="center", fontsize="small")


#: Background colours (RGBA) of occupancy states: walls dark, unknown pale, free clear.
OCCUPANCY_COLOURS = {
    OCCUPIED: (0.2, 0.2, 0.2, 1.0),
    UNKNOWN: (0.6, 0.6, 0.6, 0.3),
    FREE: (1.0, 1.0, 1.0, 0.0),
}


def plot_occupancy(grid: OccupancyGrid, ax: Axes | None = None, *, zorder: float = 0) -> Axes:
    """An occupancy grid: walls dark grey, unknown cells pale, free cells clear.

    The image is placed by its resolution and origin, rotated by the origin's
    yaw; the axes keep the limits of what they already show (a building's map
    does not zoom a figure out to the whole building).  The default
    ``zorder`` puts it under everything else (arrows); above a heat map
    (``zorder=3``), its clear free cells show only the walls.

    Parameters
    ----------
    grid : OccupancyGrid
        The walls.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    zorder : float
        Drawing order (see above).
    """
    ax = _axes(ax)
    limits = (ax.get_xlim(), ax.get_ylim()) if ax.has_data() else None
    rgba = np.zeros((*grid.shape, 4))
    for state, colour in OCCUPANCY_COLOURS.items():
        rgba[grid.cells == state] = colour
    rows, cols = grid.shape
    x0, y0, yaw = grid.origin
    place = mpl.transforms.Affine2D().rotate(yaw).translate(x0, y0) + ax.transData
    ax.imshow(
        rgba,
        origin="upper",
        extent=(0.0, cols * grid.resolution, 0.0, rows * grid.resolution),
        transform=place,
        interpolation="nearest",
        zorder=zorder,
    )
    if limits is not None:
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])
    return ax


def plot_prediction(
    cliffmap: CliffMap,
    observed: pd.DataFrame,
    rollouts: Any,
    truth: pd.DataFrame | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Rollouts over the map's modes: observed part, every rollout, the most likely, the truth.

    Parameters
    ----------
    cliffmap : CliffMap
        Drawn with :func:`plot_modes`.
    observed : pandas.DataFrame
        The tracks predicted from (``track_id, time, x, y``), black.
    rollouts : cliffmap.use.predict.Rollouts
        Every sample thin and blue, each track's most likely (rank 1) thick
        and orange, from the start.
    truth : pandas.DataFrame, optional
        What happened next (the same ``track_id``, later times), green dashed.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.axes.Axes
    """
    ax = plot_modes(cliffmap, _axes(ax, cliffmap))
    for _, track in observed.sort_values("time").groupby("track_id"):
        ax.plot(track["x"], track["y"], "k.-", lw=2, ms=3, zorder=5)
    xy = rollouts.xy
    for sample in xy.reshape(-1, *xy.shape[2:]):
        ax.plot(sample[:, 0], sample[:, 1], color="tab:blue", lw=0.6, alpha=0.35, zorder=4)
    for best in rollouts.most_likely().xy[:, 0]:
        ax.plot(best[:, 0], best[:, 1], color="tab:orange", lw=2.2, zorder=6)
    if truth is not None:
        start = observed.groupby("track_id")["time"].max()
        later = truth[truth["time"] >= truth["track_id"].map(start).fillna(np.inf)]
        for _, track in later.sort_values("time").groupby("track_id"):
            ax.plot(track["x"], track["y"], color="tab:green", ls="--", lw=2, zorder=7)
    handles = [
        Line2D([], [], color="k", lw=2, label="observed"),
        Line2D([], [], color="tab:blue", lw=0.8, label="rollouts"),
        Line2D([], [], color="tab:orange", lw=2.2, label="most likely"),
    ]
    if truth is not None:
        handles.append(Line2D([], [], color="tab:green", ls="--", lw=2, label="truth"))
    ax.legend(handles=handles, loc="upper right", fontsize="small")
    return ax


def save_figure(figure: Figure, path: Any, dpi: int = 150) -> None:
    """Save ``figure`` atomically (no half-written image on error) and close it.

    Parameters
    ----------
    figure : matplotlib.figure.Figure
        The figure.
    path : str or os.PathLike
        Image file; the format from its suffix (``.png``, ``.pdf``, ``.svg``).
    dpi : int
        Resolution of raster formats.
    """
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.savefig(tmp, dpi=dpi, format=target.suffix.lstrip(".") or "png")
    plt.close(figure)
