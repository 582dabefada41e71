"""Figures of observations and maps (matplotlib), after the paper's Figs. 1 and 10.

* :func:`plot_observations` — raw velocities as arrows coloured by
  orientation (Fig. 10a);
* :func:`plot_modes` — the map: one arrow per component with mixing factor
  above a threshold, coloured by orientation, length proportional to speed
  (Fig. 10b);
* :func:`plot_motion` — motion probability p̄ as a heat map (Fig. 10c);
* :func:`plot_location` — one location's SWGMM on the cylinder, with its data
  (Fig. 1);
* :func:`plot_occupancy` — an occupancy grid as the background of a map.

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
from numpy.typing import NDArray

from cliffmap import swgmm
from cliffmap.circular import TWO_PI
from cliffmap.fileutil import atomic_path
from cliffmap.grid import median_spacing
from cliffmap.map import CliffMap
from cliffmap.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

__all__ = [
    "ORIENTATION_CMAP",
    "arrow_scale",
    "map_step",
    "mode_table",
    "plot_location",
    "plot_modes",
    "plot_motion",
    "plot_observations",
    "plot_occupancy",
    "plot_trust",
    "plot_values",
    "save_figure",
]

ORIENTATION_CMAP = "hsv"


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 6), layout="constrained")
    return ax


def _orientation_colorbar(ax: Axes, mappable: Any) -> None:
    bar = ax.figure.colorbar(mappable, ax=ax, shrink=0.8)
    bar.set_ticks([0, np.pi / 2, np.pi, 3 * np.pi / 2, TWO_PI])
    bar.set_ticklabels(["0", "π/2", "π", "3π/2", "2π"])
    bar.set_label("orientation θ [rad]")


def _orientation_arrows(ax: Axes, table: pd.DataFrame, scale: float, **style: Any) -> None:
    """Arrows from ``(x, y)`` along ``theta``, ``scale · speed`` m long, coloured by orientation."""
    theta = table["theta"].to_numpy()
    length = scale * table["speed"].to_numpy()
    quiver = ax.quiver(
        table["x"].to_numpy(),
        table["y"].to_numpy(),
        length * np.cos(theta),
        length * np.sin(theta),
        theta,
        cmap=ORIENTATION_CMAP,
        norm=mpl.colors.Normalize(0, TWO_PI),
        angles="xy",
        scale_units="xy",
        scale=1.0,
        **style,
    )
    _orientation_colorbar(ax, quiver)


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
    scale: float = 0.3,
    random_state: int = 0,
) -> Axes:
    """Velocity observations as arrows coloured by orientation (paper Fig. 10a).

    Parameters
    ----------
    observations : pandas.DataFrame
        Observations table; zero-speed rows are not drawn.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    max_arrows : int
        At most this many arrows, a seeded random subset.
    scale : float
        Arrow length per unit speed, m per (m/s).
    random_state : int
        Seed of the subset.
    """
    ax = _axes(ax)
    moving = observations[observations["speed"] > 0]
    if len(moving) > max_arrows:
        moving = moving.sample(max_arrows, random_state=random_state)
    _orientation_arrows(ax, moving, scale, width=0.0015)
    _frame(ax, f"velocity observations ({len(moving)} drawn)")
    return ax


def mode_table(cliffmap: CliffMap, min_weight: float = 0.05) -> pd.DataFrame:
    """One row per component with mixing factor above ``min_weight``.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    min_weight : float
        Smallest mixing factor listed.
    """
    ds = cliffmap.dataset
    weight = ds["weight"].to_numpy()
    loc, comp = np.nonzero(weight > min_weight)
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


def plot_modes(
    cliffmap: CliffMap,
    ax: Axes | None = None,
    *,
    min_weight: float = 0.05,
    scale: float | None = None,
) -> Axes:
    """The map's modes as arrows (paper Fig. 10b).

    One arrow per component with mixing factor above ``min_weight``, from the
    location, coloured by mean orientation, length proportional to mean speed
    (``scale`` m per m/s; default: a mode at the 95th percentile of speed
    spans 0.9 grid steps, or 0.45 of the typical distance between arbitrary
    locations).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    min_weight : float
        Smallest mixing factor drawn.
    scale : float, optional
        Arrow length per unit speed, m per (m/s).
    """
    ax = _axes(ax)
    modes = mode_table(cliffmap, min_weight)
    step = map_step(cliffmap)
    if scale is None:
        scale = arrow_scale(cliffmap, modes["speed"].to_numpy())
    _orientation_arrows(ax, modes, scale, width=0.0035, headwidth=3.5)
    fitted = int((cliffmap.dataset["n_components"] > 0).sum())
    _frame(ax, f"CLiFF-map modes, mixing factor > {min_weight:g} ({fitted} locations)")
    pad = step
    ax.set_xlim(cliffmap.x.min() - pad, cliffmap.x.max() + pad)
    ax.set_ylim(cliffmap.y.min() - pad, cliffmap.y.max() + pad)
    return ax


def plot_motion(cliffmap: CliffMap, ax: Axes | None = None, *, cmap: str = "inferno") -> Axes:
    """Motion probability p̄ as a heat map (paper Fig. 10c).

    A regular grid is drawn cell by cell; arbitrary locations as coloured dots.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    cmap : str
        Colour map.
    """
    p = cliffmap.dataset["motion_probability"].to_numpy()
    return plot_values(cliffmap, p, ax, cmap=cmap, label="motion probability p̄ = T_m / T_o",
                       title="motion probability")  # fmt: skip


def plot_trust(cliffmap: CliffMap, ax: Axes | None = None, *, cmap: str = "viridis") -> Axes:
    """Trust factor of each location's distribution (paper Figs. 13b, 14b).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    ax : matplotlib.axes.Axes, optional
        Where to draw; default the current axes.
    cmap : str
        Colour map.
    """
    title = f"trust ({cliffmap.dataset.attrs.get('imputation', 'measured')})"
    trust = cliffmap.dataset["trust"].to_numpy()
    return plot_values(cliffmap, trust, ax, cmap=cmap, label="trust factor", title=title)


def plot_values(
    cliffmap: CliffMap,
    values: NDArray[np.float64],
    ax: Axes | None = None,
    *,
    cmap: str = "viridis",
    label: str = "",
    title: str = "",
) -> Axes:
    """One value per location as a heat map: cells of a regular grid, or dots elsewhere.

    NaN values are left blank (e.g. stability where a session has no distribution).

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
    """
    ax = _axes(ax)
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
        )
    else:
        mesh = ax.scatter(cliffmap.x, cliffmap.y, c=p, cmap=cmap, s=60)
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
    cyl.set_title("on the cylinder (θ around, ρ up)")
    return fig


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
