"""What a map holds, in a line (:func:`summary_line`) or as facts (:func:`describe`,
:func:`describe_windows`): what ``cliffmap build`` prints and ``cliffmap info`` lists."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from cliffmap.map import CliffMap
    from cliffmap.use.temporal import TimeOfDayMaps

__all__ = ["describe", "describe_windows", "occupancy_note", "summary_line"]


def summary_line(cliffmap: CliffMap) -> str:
    """One line: locations, fitted locations, components."""
    n = cliffmap.dataset["n_components"].values
    fitted = n[n > 0]
    mean = float(fitted.mean()) if fitted.size else 0.0
    return (
        f"{n.size} locations, {fitted.size} with a distribution, "
        f"{mean:.2f} components per fitted location"
    )


def describe(cliffmap: CliffMap) -> dict[str, Any]:
    """The facts `cliffmap info` prints of a map, as a dictionary (floats, ints, str).

    An observation within the radius of several locations counts at each
    (``observations_at_locations``); a map read from CSV or XML has no counts
    (-1), and then no total (None), as q̄'s range of a CSV map.
    """
    ds = cliffmap.dataset
    n = ds["n_components"].to_numpy()
    p = ds["motion_probability"].to_numpy()
    q = ds["observation_ratio"].to_numpy()
    counts = np.bincount(n)
    shape = cliffmap.grid_shape
    step = ds.attrs.get("step")
    step = None if step is None or not np.isfinite(float(step)) else float(step)
    return {
        "locations": int(n.size),
        "grid": "none (explicit locations)" if shape is None else f"{shape[1]} x {shape[0]}",
        "step_m": step,
        "radius_m": ds.attrs.get("radius"),
        "x_range_m": [float(cliffmap.x.min()), float(cliffmap.x.max())],
        "y_range_m": [float(cliffmap.y.min()), float(cliffmap.y.max())],
        "fitted_locations": int((n > 0).sum()),
        "components_per_location": {str(k): int(c) for k, c in enumerate(counts) if c},
        "mean_components_per_fitted_location": float(n[n > 0].mean()) if (n > 0).any() else 0.0,
        "motion_probability_range": _known_range(p),
        "observation_ratio_range": _known_range(q),
        "observations_at_locations": _known_total(ds["n_observations"].to_numpy()),
        "sensor": ds.attrs.get("sensor"),
        "total_time_s": ds.attrs.get("total_time"),
        "dequantized": bool(ds.attrs.get("dequantized", 0)),
        "source": ds.attrs.get("source"),
        "format_version": ds.attrs.get("format_version"),
    }


def describe_windows(maps: TimeOfDayMaps) -> dict[str, Any]:
    """The facts `cliffmap info` prints of a time-of-day map file, as a dictionary.

    Parameters
    ----------
    maps : cliffmap.use.temporal.TimeOfDayMaps

    Returns
    -------
    dict
        What all windows share (grid, step, ...; :func:`describe`), the
        overall observations and time, and under ``"windows"`` each window's
        index, label, start and the rest of its :func:`describe`.
    """
    per_window = [describe(maps.map_at_index(k)) for k in range(len(maps.window_starts))]
    shared: tuple[str, ...] = ("locations", "grid", "step_m", "radius_m", "x_range_m", "y_range_m")
    shared += ("sensor", "dequantized", "source", "format_version")
    return {
        "format": "time-of-day maps",
        "window_s": float(maps.dataset.attrs["window"]),
        "utc_offset_s": float(maps.dataset.attrs["utc_offset"]),
        "time_base": maps.dataset.attrs.get("time_base"),
        **{key: per_window[0][key] for key in shared},
        "observations_at_locations": sum(f["observations_at_locations"] or 0 for f in per_window),
        "total_time_s": float(sum(facts["total_time_s"] for facts in per_window)),
        "windows": [
            {
                "index": k,
                "label": label,
                "window_start_s": float(start),
                **{key: v for key, v in facts.items() if key not in shared},
            }
            for k, (label, start, facts) in enumerate(
                zip(maps.labels, maps.window_starts, per_window, strict=True)
            )
        ],
    }


def occupancy_note(cliffmap: CliffMap) -> str | None:
    """How many locations an occupancy grid skipped (occupied) or left unknown, or None."""
    from cliffmap.occupancy import OCCUPIED, UNKNOWN

    if "occupancy" not in cliffmap.dataset:
        return None
    state = cliffmap.dataset["occupancy"].to_numpy()
    return (
        f"{int((state == OCCUPIED).sum())} locations in occupied cells skipped, "
        f"{int((state == UNKNOWN).sum())} in unknown cells (treated as free)"
    )


def _known_range(values: np.ndarray) -> list[float] | None:
    """``[min, max]`` of the known (not NaN) values; None if none is (q̄ of a CSV map)."""
    known = values[~np.isnan(values)]
    return [float(known.min()), float(known.max())] if known.size else None


def _known_total(counts: np.ndarray) -> int | None:
    """The sum of the known (>= 0) counts; None if none is (a CSV or XML map has -1)."""
    known = counts[counts >= 0]
    return int(known.sum()) if known.size else None
