"""The map's native file: netCDF-4 (HDF5 through h5netcdf), written atomically.

The variables and attributes are those of :mod:`cliffmap.map`; :func:`check_layout`
is the one check a dataset passes before it is a map: :func:`load` applies it to
what it reads and :meth:`cliffmap.map.CliffMap.save` to what it writes, so a
file that was written can be read.  :func:`grid_of` is the one reader of the
grid attributes (``step``, ``grid_nx``, ``grid_ny``).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr
from xarray.backends import H5NetCDFStore

from cliffmap.errors import MapFormatError
from cliffmap.fileutil import atomic_path
from cliffmap.grid import Grid

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = ["FORMAT_VERSION", "check_layout", "grid_of", "load", "read_netcdf", "write_netcdf"]

#: Version of the netCDF layout written by this release.  Readers accept
#: this version and older ones; a newer file is refused with a clear message.
FORMAT_VERSION = 1


def load(path: str | os.PathLike[str]) -> CliffMap:
    """Read a map written by :meth:`CliffMap.save`.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.nc`` file written by :meth:`CliffMap.save`.

    Raises
    ------
    MapFormatError
        The file is missing, not netCDF, not a cliffmap file, corrupt, or of a
        newer format version than this release reads.
    """
    from cliffmap.map import CliffMap

    path = Path(path)
    ds = read_netcdf(path)
    check_layout(ds, path)
    return CliffMap(ds)


def write_netcdf(dataset: xr.Dataset, target: Path) -> Path:
    """Write ``dataset`` as netCDF-4 atomically, its per-component float arrays compressed.

    Parameters
    ----------
    dataset : xarray.Dataset
        A map's dataset.
    target : pathlib.Path
        The file to write (replaced only once complete).
    """
    encoding = {
        name: {"zlib": True, "complevel": 4}
        for name, var in dataset.data_vars.items()
        if var.dtype.kind == "f" and "component" in var.dims
    }
    # through the store rather than ``to_netcdf``, which imports dask.distributed
    # (~0.4 s) only to look for a scheduler's lock; the values are computed first
    dataset = dataset.compute()
    with atomic_path(target) as tmp:
        store = H5NetCDFStore.open(tmp, mode="w", lock=threading.Lock())
        try:
            dataset.dump_to_store(store, encoding=encoding)
        finally:
            store.close()
    return target


def read_netcdf(path: Path) -> xr.Dataset:
    """The whole dataset of a netCDF file, or a :class:`MapFormatError` naming the file.

    Parameters
    ----------
    path : pathlib.Path
        The netCDF file.
    """
    if not path.is_file():
        raise MapFormatError("no such map file", path)
    try:
        with xr.open_dataset(path, engine="h5netcdf") as opened:
            return opened.load()
    except Exception as exc:  # h5py/h5netcdf raise many types on corrupt files
        raise MapFormatError(
            f"not a readable netCDF map ({type(exc).__name__}: {exc})", path
        ) from None


_VARIABLES: dict[str, tuple[str, ...]] = {
    "motion_probability": ("location",),
    "observation_ratio": ("location",),
    "trust": ("location",),
    "n_observations": ("location",),
    "n_moving": ("location",),
    "observed_time": ("location",),
    "motion_time": ("location",),
    "n_components": ("location",),
    "weight": ("location", "component"),
    "mean_theta": ("location", "component"),
    "mean_speed": ("location", "component"),
    "covariance": ("location", "component", "i", "j"),
    "x": ("location",),
    "y": ("location",),
}


#: Variables a map may have: the sufficient statistic of online updates (:mod:`.use.online`).
_OPTIONAL_VARIABLES: dict[str, tuple[str, ...]] = {"component_mass": ("location", "component")}


def check_layout(ds: xr.Dataset, path: Path) -> None:
    """Refuse a file that is not a complete, consistent map of a version we read.

    Parameters
    ----------
    ds : xarray.Dataset
        The dataset read.
    path : pathlib.Path
        Its file, named in the error.
    """
    if ds.attrs.get("format") != "cliffmap":
        raise MapFormatError("not a cliffmap file (no format='cliffmap' attribute)", path)
    try:
        version = int(ds.attrs.get("format_version", ""))
    except (TypeError, ValueError):
        raise MapFormatError("the format_version attribute is not a number", path) from None
    if version > FORMAT_VERSION:
        raise MapFormatError(
            f"map format version {version} is newer than this cliffmap reads "
            f"({FORMAT_VERSION}); upgrade cliffmap",
            path,
        )
    for name, dims in _OPTIONAL_VARIABLES.items():
        if name in ds.variables and ds[name].dims != dims:
            raise MapFormatError(
                f"variable {name} has dimensions {ds[name].dims}, not {dims}", path
            )
    for name, dims in _VARIABLES.items():
        if name not in ds.variables:
            raise MapFormatError(f"map file lacks the variable {name}", path)
        if ds[name].dims != dims:
            raise MapFormatError(
                f"variable {name} has dimensions {ds[name].dims}, not {dims}", path
            )
    if ds.sizes["location"] == 0:
        raise MapFormatError("map has no locations", path)
    if ds.sizes["i"] != 2 or ds.sizes["j"] != 2:
        raise MapFormatError("covariances are not 2 x 2", path)
    n = ds["n_components"].to_numpy()
    if n.min() < 0 or n.max() > ds.sizes["component"]:
        raise MapFormatError("n_components is outside 0..number of components", path)
    used = np.arange(ds.sizes["component"])[None, :] < n[:, None]
    for name in ("weight", "mean_theta", "mean_speed"):
        values = ds[name].to_numpy()[used]
        if not np.all(np.isfinite(values)):
            raise MapFormatError(f"variable {name} has non-finite values in used components", path)
    if np.any(ds["weight"].to_numpy()[used] < 0):
        raise MapFormatError("negative mixing factors", path)
    for name in ("step", "radius"):
        if name in ds.attrs:
            try:
                float(ds.attrs[name])
            except (TypeError, ValueError):
                raise MapFormatError(f"attribute {name} is not a number", path) from None
    if "grid_nx" in ds.attrs or "grid_ny" in ds.attrs:
        try:
            nx, ny = int(ds.attrs["grid_nx"]), int(ds.attrs["grid_ny"])
        except (KeyError, TypeError, ValueError):
            raise MapFormatError("grid_nx and grid_ny must both be whole numbers", path) from None
        if nx * ny != ds.sizes["location"]:
            raise MapFormatError(
                f"a {nx} x {ny} grid does not hold {ds.sizes['location']} locations", path
            )
        step = float(ds.attrs.get("step", np.nan))
        if not (np.isfinite(step) and step > 0):
            raise MapFormatError("a regular grid (grid_nx, grid_ny) needs a positive step", path)
        if not _is_regular(ds["x"].to_numpy(), ds["y"].to_numpy(), step, (ny, nx)):
            raise MapFormatError(
                f"the locations are not the {nx} x {ny} grid of step {step:g} m that "
                "grid_nx, grid_ny and step say, row by row from the lower left",
                path,
            )


def grid_of(ds: xr.Dataset) -> Grid:
    """The locations of a map's dataset, regular when its attributes say so.

    ``step`` (m) is kept whenever it is a positive number, also without a
    regular grid (the locations of a sliced grid are still ``step`` apart);
    ``shape`` is ``(grid_ny, grid_nx)`` only when both attributes are there.
    """
    x = np.asarray(ds["x"].to_numpy(), dtype=float).ravel()
    y = np.asarray(ds["y"].to_numpy(), dtype=float).ravel()
    step = float(ds.attrs.get("step", np.nan))
    if not (np.isfinite(step) and step > 0):
        return Grid(x, y)
    if "grid_nx" in ds.attrs and "grid_ny" in ds.attrs:
        return Grid(x, y, step, (int(ds.attrs["grid_ny"]), int(ds.attrs["grid_nx"])))
    return Grid(x, y, step)


def regular_shape(x: np.ndarray, y: np.ndarray, step: float) -> tuple[int, int] | None:
    """``(ny, nx)`` if the points are a whole regular grid of ``step``, row by row, else None.

    That is the layout of :meth:`cliffmap.grid.Grid.regular`: x varies fastest,
    both increase by ``step``, from the lower-left corner.
    """
    if x.size == 0 or not (np.isfinite(step) and step > 0):
        return None
    row = np.flatnonzero(y != y[0])
    nx = int(row[0]) if row.size else int(x.size)
    if x.size % nx:
        return None
    shape = (x.size // nx, nx)
    return shape if _is_regular(x, y, step, shape) else None


def _is_regular(x: np.ndarray, y: np.ndarray, step: float, shape: tuple[int, int]) -> bool:
    """Whether ``(x, y)`` is the row-major ``shape`` grid of ``step`` from ``(x[0], y[0])``."""
    ny, nx = shape
    if x.size != ny * nx or x.size == 0:
        return False
    tolerance = 1e-6 * step
    xs = x[0] + step * np.arange(nx)
    ys = y[0] + step * np.arange(ny)
    return bool(
        np.all(np.abs(x.reshape(ny, nx) - xs[None, :]) <= tolerance)
        and np.all(np.abs(y.reshape(ny, nx) - ys[:, None]) <= tolerance)
    )
