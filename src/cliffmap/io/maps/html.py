"""A CLiFF-map as one self-contained interactive HTML page (plotly; works offline).

The page draws the map as :func:`cliffmap.plot.layers.plot_modes` does (paper
Fig. 10b): one arrow per mixture component with mixing factor above
``min_weight``, from its location along the mean orientation θ, length
proportional to the mean speed ρ (:func:`cliffmap.plot.layers.arrow_scale`),
coloured by θ with the cyclic :data:`cliffmap.plot.layers.ORIENTATION_CMAP`.
Hovering over a location shows its motion probability p̄ (paper eq. 6),
observation ratio q̄ (eq. 7), trust, observation counts and every
component: mixing factor π_j, mean θ (degrees) and ρ (m/s), the standard
deviations σ_θ = √Σ_θθ, σ_ρ = √Σ_ρρ and the correlation Σ_θρ / (σ_θ σ_ρ).

plotly.js is inlined (about 5 MB), so the file opens without a network.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import TWO_PI
from cliffmap.errors import InputError
from cliffmap.fileutil import atomic_path
from cliffmap.map import CliffMap
from cliffmap.plot.layers import ORIENTATION_CMAP, arrow_scale, map_step, mode_table

__all__ = ["DIV_ID", "hover_texts", "html_figure", "write_html"]

DIV_ID = "cliffmap"
"""The ``id`` of the plot's ``<div>`` in the page."""

INSTALL_HINT = "the HTML map needs the plotly package: pip install 'cliffmap[html]'"
COLOUR_BINS = 36
"""Arrows are drawn in this many orientation bins (10° each), one trace and colour per bin."""
HEAD = (0.3, np.deg2rad(25.0))
"""Arrow head: barb length as a fraction of the arrow, angle to the shaft."""


def _hex(value: float) -> str:
    """The orientation colour of ``value`` rad as ``#rrggbb``."""
    return mpl.colors.to_hex(mpl.colormaps[ORIENTATION_CMAP](value / TWO_PI))


def _number(value: float, digits: int, unit: str = "") -> str:
    return "unknown" if not np.isfinite(value) else f"{value:.{digits}f}{unit}"


def hover_texts(cliffmap: CliffMap) -> list[str]:
    """One hover text per location (``<br>`` between lines): p̄, q̄, counts, every component.

    Components are listed by decreasing mixing factor.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    """
    ds = cliffmap.dataset
    per = {name: ds[name].to_numpy() for name in
           ("motion_probability", "observation_ratio", "trust", "n_observations", "n_moving",
            "n_components", "weight", "mean_theta", "mean_speed", "covariance")}  # fmt: skip
    cov = per["covariance"]
    sd_theta = np.sqrt(cov[..., 0, 0])
    sd_rho = np.sqrt(cov[..., 1, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = cov[..., 0, 1] / (sd_theta * sd_rho)
    texts = []
    for i in range(cliffmap.n_locations):
        n, moving = int(per["n_observations"][i]), int(per["n_moving"][i])
        lines = [
            f"location {i} at ({cliffmap.x[i]:.2f}, {cliffmap.y[i]:.2f}) m",
            f"p̄ = {_number(per['motion_probability'][i], 3)}, "
            f"q̄ = {_number(per['observation_ratio'][i], 3)}, "
            f"trust = {_number(per['trust'][i], 2)}",
            f"n = {n if n >= 0 else 'unknown'} observations"
            + (f", {moving} moving" if moving >= 0 else ""),
        ]
        size = int(per["n_components"][i])
        lines.append(f"{size} component{'s' if size != 1 else ''}" if size else "no distribution")
        for rank, j in enumerate(np.argsort(-per["weight"][i, :size], kind="stable"), 1):
            lines.append(
                f"{rank}: π = {per['weight'][i, j]:.3f}, "
                f"θ = {np.rad2deg(per['mean_theta'][i, j]):.1f}°, "
                f"ρ = {per['mean_speed'][i, j]:.3f} m/s, "
                f"σθ = {np.rad2deg(sd_theta[i, j]):.1f}°, "
                f"σρ = {sd_rho[i, j]:.3f} m/s, "
                f"corr = {_number(correlation[i, j], 2)}"
            )
        texts.append("<br>".join(lines))
    return texts


def _arrow_paths(x: NDArray, y: NDArray, theta: NDArray, length: NDArray) -> tuple[NDArray, ...]:
    """Polyline coordinates of arrows: shaft and one barb, a break, the other barb, a break."""
    tip_x, tip_y = x + length * np.cos(theta), y + length * np.sin(theta)
    barb, spread = HEAD
    barbs = [theta + np.pi + side * spread for side in (1, -1)]
    left = (tip_x + barb * length * np.cos(barbs[0]), tip_y + barb * length * np.sin(barbs[0]))
    right = (tip_x + barb * length * np.cos(barbs[1]), tip_y + barb * length * np.sin(barbs[1]))
    gap = np.full_like(x, np.nan)
    xs = np.column_stack([x, tip_x, left[0], gap, tip_x, right[0], gap]).ravel()
    ys = np.column_stack([y, tip_y, left[1], gap, tip_y, right[1], gap]).ravel()
    return xs, ys


def _plotly() -> Any:
    try:
        import plotly.graph_objects as go
    except ImportError:
        raise InputError(INSTALL_HINT) from None
    return go


def html_figure(cliffmap: CliffMap, *, min_weight: float = 0.05, title: str | None = None) -> Any:
    """The interactive map as a :class:`plotly.graph_objects.Figure` (module docstring).

    Traces: one ``"θ ≈ …°"`` line trace of arrows per orientation bin that has
    any, then ``"locations"``, the hover markers (one per location, its
    :func:`hover_texts`), then an empty trace carrying the orientation
    colour bar.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    min_weight : float
        Smallest mixing factor drawn as an arrow.
    title : str, optional
        Figure title; default none.
    """
    go = _plotly()
    modes = mode_table(cliffmap, min_weight)
    theta = modes["theta"].to_numpy()
    length = arrow_scale(cliffmap, modes["speed"].to_numpy()) * modes["speed"].to_numpy()
    bins = np.minimum((theta / TWO_PI * COLOUR_BINS).astype(int), COLOUR_BINS - 1)
    figure = go.Figure()
    for b in np.unique(bins):
        here = bins == b
        centre = (b + 0.5) * TWO_PI / COLOUR_BINS
        xs, ys = _arrow_paths(
            modes["x"].to_numpy()[here], modes["y"].to_numpy()[here], theta[here], length[here]
        )
        figure.add_trace(
            go.Scatter(
                x=xs,
                y=ys,
                mode="lines",
                line={"color": _hex(centre), "width": 2},
                name=f"θ ≈ {np.rad2deg(centre):.0f}°",
                hoverinfo="skip",
                showlegend=False,
            )
        )
    figure.add_trace(
        go.Scatter(
            x=cliffmap.x,
            y=cliffmap.y,
            mode="markers",
            marker={"size": 7, "color": "rgba(60, 60, 60, 0.25)"},
            name="locations",
            hovertext=hover_texts(cliffmap),
            hoverinfo="text",
            showlegend=False,
        )
    )
    ticks = np.linspace(0, TWO_PI, 5)
    figure.add_trace(
        go.Scatter(
            x=[None],
            y=[None],
            mode="markers",
            marker={
                "color": [0.0],
                "cmin": 0.0,
                "cmax": TWO_PI,
                "colorscale": [[f, _hex(f * TWO_PI)] for f in np.linspace(0, 1, 13)],
                "showscale": True,
                "colorbar": {
                    "title": {"text": "θ [rad]"},
                    "tickvals": ticks,
                    "ticktext": ["0", "π/2", "π", "3π/2", "2π"],
                },
            },
            name="orientation colour bar",
            hoverinfo="skip",
            showlegend=False,
        )
    )
    pad = map_step(cliffmap)
    fitted = int((cliffmap.dataset["n_components"] > 0).sum())
    figure.update_layout(
        title=title
        or f"CLiFF-map: {fitted} of {cliffmap.n_locations} locations with flow, "
        f"arrows for mixing factor > {min_weight:g}",
        xaxis={
            "title": {"text": "x [m]"},
            "range": [cliffmap.x.min() - pad, cliffmap.x.max() + pad],
        },
        yaxis={
            "title": {"text": "y [m]"},
            "range": [cliffmap.y.min() - pad, cliffmap.y.max() + pad],
            "scaleanchor": "x",
        },
        hovermode="closest",
        hoverlabel={"align": "left"},
        template="plotly_white",
    )
    return figure


def write_html(
    cliffmap: CliffMap,
    path: str | os.PathLike[str],
    *,
    min_weight: float = 0.05,
    title: str | None = None,
) -> Path:
    """Write the interactive map (:func:`html_figure`) as one self-contained page, atomically.

    The path written is returned as by :func:`~cliffmap.io.maps.csv.write_csv`.

    Parameters
    ----------
    cliffmap, path
        As in :func:`~cliffmap.io.maps.csv.write_csv` (``path`` the ``.html`` file).
    min_weight : float
        Smallest mixing factor drawn as an arrow.
    title : str, optional
        Page and figure title.

    Raises
    ------
    InputError
        plotly is not installed (the message says how to install it).
    """
    figure = html_figure(cliffmap, min_weight=min_weight, title=title)
    target = Path(path)
    with atomic_path(target) as tmp:
        figure.write_html(
            tmp,
            include_plotlyjs=True,
            full_html=True,
            div_id=DIV_ID,
            config={"displaylogo": False, "responsive": True},
        )
    return target
