r"""Occupancy grids: where the environment's walls are (paper Sec. V, future work).

A CLiFF-map knows nothing of the environment's shape: a flow on one side of a
thin wall leaks into the locations on the other side (association within a
radius, Sec. III-B), and imputation (Sec. III-D) draws virtual observations
through walls.  An :class:`OccupancyGrid` fixes both: locations inside
obstacles are skipped, observations are associated only to locations they can
see, and imputation uses only the sources a target can see.

**The file** is a ROS ``map_server`` map: a YAML file naming an image

=====================  ==============================================================
key                    meaning
=====================  ==============================================================
``image``              PGM/PNG/... path, relative to the YAML file (required)
``resolution``         metres per pixel (required)
``origin``             ``[x, y, yaw]`` of the image's lower-left corner (required);
                       ``yaw`` (rad, counter-clockwise) rotates the image about it
``negate``             ``1`` swaps black and white (default ``0``)
``occupied_thresh``    occupancy above it is an obstacle (default 0.65)
``free_thresh``        occupancy below it is free (default 0.196)
``mode``               ``trinary`` (default), ``scale`` or ``raw``
=====================  ==============================================================

Pixel to occupancy, as ``map_server`` does: ``c`` is the mean of the colour
channels (alpha ignored), ``c ← 255 − c`` if ``negate``; in ``trinary`` and
``scale`` mode the occupancy is :math:`o = (255 - c) / 255` (black is
occupied), in ``raw`` mode the pixel is the occupancy in percent,
:math:`o = c / 100`, and values above 100 are unknown.  Every cell then gets
one of three states: **occupied** if :math:`o >` ``occupied_thresh``,
**free** if :math:`o <` ``free_thresh``, **unknown** otherwise (the
intermediate probabilities of ``scale`` and ``raw`` maps are neither a wall
nor known to be free).  The image's row 0 is its *top* (largest y), as in ROS.

**Unknown cells and points outside the image are treated as free**: they
neither hold up a line of sight nor skip a location (a map usually leaves the
unexplored inside of a building unknown, and people walk there).  Maps record
each location's state, so that locations in unknown cells are reported.

**Line of sight** between two points holds when the segment joining them
touches no occupied cell.  It is computed exactly, by grid traversal
(Amanatides & Woo, "A fast voxel traversal algorithm for ray tracing",
Eurographics 1987): the segment's cells are its end cells and the cells on
both sides of every point where it crosses a grid line; a segment through a
cell corner counts all four cells around it (a supercover), so even a wall
of cells that touch only at their corners is never crossed.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from cliffmap import limits
from cliffmap.errors import InputError

__all__ = ["FREE", "MODES", "OCCUPIED", "UNKNOWN", "OccupancyGrid", "mask_occupied"]

#: Cell states.
FREE, OCCUPIED, UNKNOWN = 0, 1, -1

#: Pixel interpretations of ROS ``map_server``.
MODES = ("trinary", "scale", "raw")

_REQUIRED = ("image", "resolution", "origin")
_DEFAULTS: dict[str, Any] = {
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
    "mode": "trinary",
}

#: Pair-cell checks per chunk of :meth:`OccupancyGrid.line_of_sight` (bounds memory).
_CHUNK = 1 << 19

#: A crossing this close to a grid line (in cells) also counts the cells beyond it.
_EDGE = 1e-9

#: Names in a map's dataset.
_GRID_VARIABLE, _LOCATION_VARIABLE = "occupancy_grid", "occupancy"
_GRID_DIMS = ("occupancy_row", "occupancy_col")


class _Segments(NamedTuple):
    """Segments from ``(ua, va)`` to ``(ub, vb)``, in cells from the lower-left corner."""

    ua: NDArray[np.float64]
    va: NDArray[np.float64]
    ub: NDArray[np.float64]
    vb: NDArray[np.float64]

    def take(self, index: NDArray[np.int64]) -> _Segments:
        """The segments at ``index``."""
        return _Segments(*(end[index] for end in self))

    def transposed(self) -> _Segments:
        """The same segments with u and v swapped."""
        return _Segments(self.va, self.ua, self.vb, self.ub)


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A 2-D occupancy grid in the ROS ``map_server`` convention.

    Parameters
    ----------
    cells : ndarray of int8, shape (rows, cols)
        :data:`FREE`, :data:`OCCUPIED` or :data:`UNKNOWN` per cell; row 0 is
        the top of the map (largest y).
    resolution : float
        Cell size, m.
    origin : (x, y, yaw)
        Position (m) of the lower-left corner of the bottom-left cell, and the
        map's rotation about it (rad, counter-clockwise).
    source : str
        Where the grid was read from ("" for an array).
    """

    cells: NDArray[np.int8]
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = ""

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.size == 0:
            raise InputError(f"an occupancy grid is a non-empty 2-D array, not {cells.shape}")
        if not np.isin(cells, (FREE, OCCUPIED, UNKNOWN)).all():
            raise InputError("occupancy cells must be 0 (free), 1 (occupied) or -1 (unknown)")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise InputError(f"resolution must be positive, not {self.resolution}")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise InputError(f"origin must be three finite numbers [x, y, yaw], not {self.origin}")
        object.__setattr__(self, "cells", cells.astype(np.int8))
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", tuple(float(v) for v in self.origin))
        # bottom-up wall mask, indexed [row from the bottom + 1, column + 1], with a free
        # border that every index outside the image is clipped to
        walls = np.zeros((cells.shape[0] + 2, cells.shape[1] + 2), dtype=bool)
        walls[1:-1, 1:-1] = (cells == OCCUPIED)[::-1]
        object.__setattr__(self, "_walls", walls)

    # ------------------------------------------------------------------ build
    @classmethod
    def from_array(
        cls,
        cells: ArrayLike,
        resolution: float,
        origin: tuple[float, float] | tuple[float, float, float] = (0.0, 0.0),
    ) -> OccupancyGrid:
        """A grid from an array, row 0 at the top.

        ``cells`` is boolean (True: occupied) or holds the states
        :data:`FREE`, :data:`OCCUPIED`, :data:`UNKNOWN`; ``origin`` is
        ``(x, y)`` or ``(x, y, yaw)``.

        Parameters
        ----------
        cells : array_like, shape (rows, columns)
            Cell states or occupancy booleans, row 0 at the top.
        resolution : float
            Cell side, m.
        origin : (x, y) or (x, y, yaw)
            Position of the lower-left corner of the image, m (and its rotation, rad).
        """
        array = np.asarray(cells)
        states = array.astype(np.int8) if array.dtype == bool else array
        yaw = origin[2] if len(origin) == 3 else 0.0
        return cls(states, resolution, (origin[0], origin[1], yaw))

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str]) -> OccupancyGrid:
        """Read a ROS ``map_server`` map (YAML + image), see the module docstring.

        Parameters
        ----------
        path : str or os.PathLike
            The map's YAML file.

        Raises
        ------
        InputError
            Naming the file and the key: unreadable YAML, a missing or unknown
            key, a bad value, or an image that is missing or unreadable.
        """
        import yaml

        from cliffmap.io.observations.text import read_text

        path = Path(path)
        if not path.is_file():
            raise InputError("no such occupancy map file", path)
        loader = _no_alias_loader()(read_text(path))
        try:
            meta = loader.get_single_data()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            row, column = (mark.line + 1, str(mark.column + 1)) if mark else (None, None)
            problem = exc.problem or exc.context
            raise InputError(f"not a readable YAML file ({problem})", path, row, column) from None
        except yaml.YAMLError as exc:
            problem = str(exc).replace("\n", " ")
            raise InputError(f"not a readable YAML file ({problem})", path) from None
        finally:
            loader.dispose()
        if not isinstance(meta, Mapping):
            raise InputError("an occupancy map YAML must be a mapping of keys", path)
        unknown = sorted(set(map(str, meta)) - set(_REQUIRED) - set(_DEFAULTS))
        if unknown:
            known = ", ".join([*_REQUIRED, *_DEFAULTS])
            raise InputError(f"unknown key {unknown[0]!r} (keys: {known})", path)
        missing = [key for key in _REQUIRED if key not in meta]
        if missing:
            raise InputError(f"key {missing[0]!r} is missing", path)
        settings = {**_DEFAULTS, **meta}
        resolution = _number(settings, "resolution", path)
        if not resolution > 0:
            raise InputError(f"key 'resolution': must be positive, not {resolution}", path)
        origin = settings["origin"]
        if not (isinstance(origin, list | tuple) and len(origin) == 3):
            raise InputError(f"key 'origin': must be [x, y, yaw], not {origin!r}", path)
        origin = tuple(_number({"origin": v}, "origin", path) for v in origin)
        occupied, free = (_number(settings, k, path) for k in ("occupied_thresh", "free_thresh"))
        if not 0 <= free <= occupied <= 1:
            raise InputError(
                "keys 'free_thresh', 'occupied_thresh': need 0 <= free_thresh <= "
                f"occupied_thresh <= 1, not {free} and {occupied}",
                path,
            )
        mode = settings["mode"]
        if mode not in MODES:
            raise InputError(f"key 'mode': unknown mode {mode!r} (one of {', '.join(MODES)})", path)
        negate = settings["negate"]
        if negate not in (0, 1):  # True/False compare equal to 1/0
            raise InputError(f"key 'negate': must be 0 or 1, not {negate!r}", path)
        image = path.parent / str(settings["image"])
        occupancy = _pixel_occupancy(_read_image(image, path), bool(negate), mode)
        states = np.full(occupancy.shape, UNKNOWN, dtype=np.int8)
        states[occupancy > occupied] = OCCUPIED
        states[occupancy < free] = FREE
        return cls(states, resolution, origin, str(path.resolve()))

    # ---------------------------------------------------------------- queries
    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the image."""
        return self.cells.shape

    def _cell_coordinates(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray, NDArray]:
        """Points in the map frame, in cells: ``(u, v)`` from the lower-left corner.

        :math:`(u, v) = R(-\\text{yaw}) \\, ((x, y) - (x_0, y_0)) / \\text{resolution}`.
        """
        x0, y0, yaw = self.origin
        dx = (np.asarray(x, dtype=float) - x0) / self.resolution
        dy = (np.asarray(y, dtype=float) - y0) / self.resolution
        if yaw == 0:
            return dx, dy
        c, s = math.cos(yaw), math.sin(yaw)
        return c * dx + s * dy, -s * dx + c * dy

    def _is_wall(self, col: NDArray[np.int64], row: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Whether cell ``(col, row from the bottom)`` is occupied (outside: no)."""
        rows, cols = self.shape
        walls = self._walls  # type: ignore[attr-defined]
        return walls[np.clip(row + 1, 0, rows + 1), np.clip(col + 1, 0, cols + 1)]

    def state(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int8]:
        """The state of the cell holding each point (broadcast); outside the image: unknown.

        Parameters
        ----------
        x, y : array_like
            Points, m.
        """
        u, v = self._cell_coordinates(x, y)
        u, v = np.broadcast_arrays(u, v)
        col, row = np.floor(u), np.floor(v)
        rows, cols = self.shape
        inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        col = np.where(inside, col, 0).astype(np.int64)
        top_down = np.where(inside, rows - 1 - row, 0).astype(np.int64)
        return np.where(inside, self.cells[top_down, col], UNKNOWN).astype(np.int8)

    def occupied(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point lies in an occupied cell (broadcast).

        Parameters
        ----------
        x, y : array_like
            Points, m.
        """
        return self.state(x, y) == OCCUPIED

    def line_of_sight(self, a: ArrayLike, b: ArrayLike) -> NDArray[np.bool_]:
        """Whether the segment from each point ``a`` to ``b`` touches no occupied cell.

        Parameters
        ----------
        a, b : array_like, shape (..., 2)
            End points (x, y), m, broadcast against each other.

        Returns
        -------
        ndarray of bool, shape (...)
            Exact (module docstring): every cell the closed segment meets is
            checked, so a wall one cell thick is never jumped.  A segment with
            an end in an occupied cell is blocked (a point on a cell boundary
            belongs to the cell above and to the right, as in :meth:`state`).
        """
        a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        if a.shape[-1:] != (2,):
            raise InputError(f"line_of_sight takes points of shape (..., 2), not {a.shape}")
        segments = _Segments(
            *self._cell_coordinates(a[..., 0].ravel(), a[..., 1].ravel()),
            *self._cell_coordinates(b[..., 0].ravel(), b[..., 1].ravel()),
        )
        ua, va, ub, vb = segments
        ends = self._is_wall(np.floor(ua).astype(np.int64), np.floor(va).astype(np.int64))
        ends |= self._is_wall(np.floor(ub).astype(np.int64), np.floor(vb).astype(np.int64))
        clear = self._walls_in_box(segments) == 0  # no wall near: nothing to traverse
        crossings_u = np.abs(np.floor(ub) - np.floor(ua)).astype(np.int64)
        crossings_v = np.abs(np.floor(vb) - np.floor(va)).astype(np.int64)
        cost = crossings_u + crossings_v
        blocked = ends
        order = np.argsort(cost, kind="stable")
        start = 0
        while start < order.size:  # chunks of pairs of similar length, bounded memory
            guess = min(order.size, start + _CHUNK // (int(cost[order[start]]) + 1))
            size = max(1, _CHUNK // (int(cost[order[guess - 1]]) + 1))
            part = order[start : start + size]
            todo = part[~(blocked[part] | clear[part])]
            if todo.size:
                some = segments.take(todo)
                hit = self._crosses_wall(some, crossings_u[todo])
                hit |= self._crosses_wall(some.transposed(), crossings_v[todo], transposed=True)
                blocked[todo] = hit
            start += size
        return ~blocked.reshape(a.shape[:-1])

    def _crosses_wall(
        self, segments: _Segments, count: NDArray[np.int64], *, transposed: bool = False
    ) -> NDArray[np.bool_]:
        """Whether the segment enters a wall where it crosses a line ``u = integer``.

        The segment from ``(ua, va)`` to ``(ub, vb)`` crosses the ``count``
        lines ``u = K`` for integer ``K`` in ``(min u, max u]``; at each it
        enters column ``K`` (moving to larger u) or ``K − 1``, in the row of
        ``v`` (both rows within :data:`_EDGE` of a line ``v = integer``).
        Every cell the segment meets besides its first is entered at a
        crossing of a column or a row line, so the checks of both
        directions (``transposed`` swaps u and v) and the end cells cover
        it, the four cells around a corner included.
        """
        ua, va, ub, vb = segments
        width = int(count.max(initial=0))
        if width == 0:
            return np.zeros(ua.size, dtype=bool)
        step = np.arange(width)
        lines = np.floor(np.minimum(ua, ub))[:, None] + 1.0 + step  # (pairs, width)
        valid = step < count[:, None]
        du = np.where(ub == ua, 1.0, ub - ua)[:, None]
        v = va[:, None] + (lines - ua[:, None]) / du * (vb - va)[:, None]
        k = lines.astype(np.int64)
        entered = np.where((ub > ua)[:, None], k, k - 1)
        hit = np.zeros(lines.shape, dtype=bool)
        for other in (np.floor(v - _EDGE), np.floor(v + _EDGE)):
            other = other.astype(np.int64)
            hit |= self._is_wall(other, entered) if transposed else self._is_wall(entered, other)
        return np.asarray((hit & valid).any(axis=1))

    @functools.cached_property
    def _wall_counts(self) -> NDArray[np.int32]:
        """Summed-area table of the padded wall mask: ``[r, c]`` counts walls above-left."""
        walls = self._walls  # type: ignore[attr-defined]
        table = np.zeros((walls.shape[0] + 1, walls.shape[1] + 1), dtype=np.int32)
        table[1:, 1:] = walls.cumsum(axis=0, dtype=np.int32).cumsum(axis=1, dtype=np.int32)
        return table

    def _walls_in_box(self, segments: _Segments) -> NDArray[np.int32]:
        """Walls in each segment's bounding box of cells (widened by :data:`_EDGE`), O(1) each."""
        ua, va, ub, vb = segments
        rows, cols = self.shape
        c0 = np.clip(np.floor(np.minimum(ua, ub) - _EDGE) + 1, 0, cols + 1).astype(np.int64)
        c1 = np.clip(np.floor(np.maximum(ua, ub) + _EDGE) + 2, 0, cols + 2).astype(np.int64)
        r0 = np.clip(np.floor(np.minimum(va, vb) - _EDGE) + 1, 0, rows + 1).astype(np.int64)
        r1 = np.clip(np.floor(np.maximum(va, vb) + _EDGE) + 2, 0, rows + 2).astype(np.int64)
        table = self._wall_counts
        return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]

    # ------------------------------------------------------------ map files
    def to_dataset(self) -> xr.Dataset:
        """The grid as a dataset variable ``occupancy_grid`` (stored in map files)."""
        variable = xr.Variable(
            _GRID_DIMS,
            self.cells,
            attrs={
                "long_name": "occupancy grid, row 0 at the top (ROS map_server convention)",
                "flag_values": np.array([UNKNOWN, FREE, OCCUPIED], dtype=np.int8),
                "flag_meanings": "unknown free occupied",
                "resolution": self.resolution,
                "origin": list(self.origin),
                "source": self.source,
            },
        )
        return xr.Dataset({_GRID_VARIABLE: variable})

    @classmethod
    def from_dataset(cls, dataset: xr.Dataset) -> OccupancyGrid | None:
        """The grid recorded in a map's dataset (:meth:`to_dataset`), or None.

        Parameters
        ----------
        dataset : xarray.Dataset
            A map's dataset.
        """
        if _GRID_VARIABLE not in dataset:
            return None
        variable = dataset[_GRID_VARIABLE]
        attrs = variable.attrs
        origin = tuple(float(v) for v in np.atleast_1d(attrs["origin"]))
        resolution = float(attrs["resolution"])
        return cls(variable.to_numpy(), resolution, origin, str(attrs.get("source", "")))  # type: ignore[arg-type]


def mask_occupied(dataset: xr.Dataset, grid: OccupancyGrid) -> xr.Dataset:
    """A map's dataset with ``grid`` applied: occupied locations skipped, the grid recorded.

    Every location keeps its place (so regular grids stay regular) and gets
    the variable ``occupancy`` (its cell's state).  A location in an occupied
    cell can never be observed: it has no mixture, no observations,
    :math:`T_o = T_m = 0`, :math:`\\bar q = 0`, :math:`\\bar p = T_m / T_o`
    undefined (NaN), and trust 0.

    Parameters
    ----------
    dataset : xarray.Dataset
        A map's dataset.
    grid : OccupancyGrid
        The walls.
    """
    ds = dataset.copy()
    state = grid.state(ds["x"].to_numpy(), ds["y"].to_numpy())
    wall = state == OCCUPIED
    cleared = {
        "n_components": 0,
        "weight": 0.0,
        "mean_theta": np.nan,
        "mean_speed": np.nan,
        "covariance": np.nan,
        "motion_probability": np.nan,
        "observation_ratio": 0.0,
        "trust": 0.0,
        "n_observations": 0,
        "n_moving": 0,
        "observed_time": 0.0,
        "motion_time": 0.0,
    }
    mask = xr.DataArray(wall, dims="location")
    for name, value in cleared.items():
        if name in ds:
            ds[name] = ds[name].where(~mask, value).astype(ds[name].dtype)
            ds[name].attrs = dataset[name].attrs
    ds[_LOCATION_VARIABLE] = xr.Variable(
        "location",
        state,
        attrs={
            "long_name": "occupancy of the location's cell (occupied: skipped; unknown: as free)",
            "flag_values": np.array([UNKNOWN, FREE, OCCUPIED], dtype=np.int8),
            "flag_meanings": "unknown free occupied",
        },
    )
    ds = ds.drop_vars([_GRID_VARIABLE], errors="ignore")
    return ds.merge(grid.to_dataset(), combine_attrs="override")


def _number(settings: Mapping[str, Any], key: str, path: Path) -> float:
    """``settings[key]`` as a finite float, or an error naming the key."""
    value = settings[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"key {key!r}: must be a number, not {value!r}", path)
    return float(value)


@functools.cache
def _no_alias_loader() -> type:
    """PyYAML's safe loader refusing aliases (``*name``): no "billion laughs" expansion."""
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(None, None, "aliases are refused", mark)
            return super().compose_node(parent, index)

    return NoAliasLoader


def _read_image(image: Path, yaml_path: Path) -> NDArray[np.float64]:
    """The mean of the colour channels of every pixel, 0–255, row 0 at the top.

    The pixel count of the image's header is checked against
    :data:`~cliffmap.limits.MAX_IMAGE_PIXELS` before anything is decoded.
    """
    import warnings

    from PIL import Image, UnidentifiedImageError

    too_large = (
        f"key 'image': {image} has more than {limits.MAX_IMAGE_PIXELS:,} pixels "
        "(CLIFFMAP_MAX_IMAGE_PIXELS)"
    )
    try:
        with warnings.catch_warnings():  # PIL's own bomb check: the pixel cap here replaces it
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            opened = Image.open(image)
        with opened:
            if opened.width * opened.height > limits.MAX_IMAGE_PIXELS:
                raise InputError(too_large, yaml_path)
            picture = opened.convert("RGBA") if opened.mode == "P" else opened.copy()
    except FileNotFoundError:
        raise InputError(f"key 'image': no such image file {image}", yaml_path) from None
    except Image.DecompressionBombError:
        raise InputError(too_large, yaml_path) from None
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"key 'image': cannot read {image} ({exc})", yaml_path) from None
    if picture.mode == "1":
        picture = picture.convert("L")
    if picture.mode not in ("L", "LA", "RGB", "RGBA"):
        raise InputError(
            f"key 'image': {image} has pixel mode {picture.mode}; use 8-bit grey or colour",
            yaml_path,
        )
    pixels = np.asarray(picture, dtype=float)
    if pixels.ndim == 2:
        return pixels
    colour = pixels[..., :3] if picture.mode in ("RGB", "RGBA") else pixels[..., :1]
    return colour.mean(axis=-1)


def _pixel_occupancy(colour: NDArray[np.float64], negate: bool, mode: str) -> NDArray:
    """Occupancy in [0, 1] per pixel (NaN: unknown), as ``map_server`` reads pixels."""
    if negate:
        colour = 255.0 - colour
    if mode == "raw":
        return np.where(colour <= 100, colour / 100.0, np.nan)
    return (255.0 - colour) / 255.0
