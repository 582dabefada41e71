"""The map's native file: netCDF-4 (HDF5 through h5netcdf), written atomically.

The variables and attributes are those of :mod:`cliffmap.map`; :func:`check_layout`
is the one check a file passes before it is a map.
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

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = ["FORMAT_VERSION", "check_layout", "load", "read_netcdf", "write_netcdf"]

#: Version of the netCDF layout written by this release.  Readers accept
#: this version and older ones; a newer file is refused with a clear message.
FORMAT_VERSION = 1


def load(path: str | os.PathLike[str]) -> CliffMap:
    """Read a map written by :meth:`CliffMap.save`.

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
    """Write ``dataset`` as netCDF-4 atomically, its per-component float arrays compressed."""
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
    """The whole dataset of a netCDF file, or a :class:`MapFormatError` naming the file."""
    if not path.is_file():
        raise MapFormatError("no such map file", path)
    try:
        with xr.open_dataset(path, engine="h5netcdf") as opened:
            return opened.load()
    except Exception as exc:  # h5py/h5netcdf raise many types on corrupt files
        raise MapFormatError(
            f"not a readable netCDF map ({type(exc).__name__}: {exc})", path
        ) from None


_VARIABLES = {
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
_OPTIONAL_VARIABLES = {
    "component_mass": ("location", "component"),
    "observation_share": ("location",),  # column 11 of a CSV map read back
}


def check_layout(ds: xr.Dataset, path: Path) -> None:
    """Refuse a file that is not a complete, consistent map of a version we read."""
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
    if "grid_nx" in ds.attrs or "grid_ny" in ds.attrs:
        try:
            nx, ny = int(ds.attrs["grid_nx"]), int(ds.attrs["grid_ny"])
        except (KeyError, TypeError, ValueError):
            raise MapFormatError("grid_nx and grid_ny must both be whole numbers", path) from None
        if nx * ny != ds.sizes["location"]:
            raise MapFormatError(
                f"a {nx} x {ny} grid does not hold {ds.sizes['location']} locations", path
            )
    for name in ("step", "radius"):
        if name in ds.attrs:
            try:
                float(ds.attrs[name])
            except (TypeError, ValueError):
                raise MapFormatError(f"attribute {name} is not a number", path) from None
