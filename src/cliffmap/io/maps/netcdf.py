"""The map's native file: netCDF-4 (HDF5 through h5netcdf), written atomically.

The variables and attributes are those of :mod:`cliffmap.map`; :func:`check_layout`
is the one check a dataset passes before it is a map: :func:`load` applies it to
what it reads and :meth:`cliffmap.map.CliffMap.save` to what it writes, so a
file that was written can be read.  :func:`grid_of` is the one reader of the
grid attributes (``step``, ``grid_nx``, ``grid_ny``).

Every file written follows the CF conventions 1.11 (:func:`cf_attributes`;
``compliance-checker --test cf:1.11`` reports no issue): the global attributes
``Conventions``, ``title``, ``history`` (deterministic, no time stamp, so that
two builds of the same map stay byte-identical), ``references``; the units of
the global ``step``, ``radius``, ``total_time`` and ``period`` in
``step_units`` etc.; what the vectors hold (``vector_order``: (θ, ρ)) and how
they are flattened (``covariance_flattening``, ``location_order``), also on
the variables; ``source`` (global, and on any variable) holds file names only,
never a directory.  The in-memory map is not changed, and files written before
these attributes load as before (nothing here is required on reading).

Saving imports no Dask: the file is written with h5netcdf directly
(:func:`write_netcdf`), and arrays are read with ``.values``, not
``.to_numpy()``, which asks whether the array is a Dask one and so imports
``dask`` wherever it is installed (``tests/test_netcdf_cf.py``).
"""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from cliffmap import limits
from cliffmap.errors import InputError, MapFormatError, reason
from cliffmap.fileutil import atomic_path
from cliffmap.grid import Grid

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = [
    "FORMAT_VERSION",
    "cf_attributes",
    "check_layout",
    "grid_of",
    "invalid_components",
    "load",
    "read_netcdf",
    "strip_cf_attributes",
    "write_netcdf",
]

#: Version of the netCDF layout written by this release.  Readers accept
#: this version and older ones; a newer file is refused with a clear message.
FORMAT_VERSION = 1


def load(path: str | os.PathLike[str], invalid: str = "raise") -> CliffMap:
    """Read a map written by :meth:`CliffMap.save`.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.nc`` file written by :meth:`CliffMap.save`.
    invalid : {"raise", "drop"}
        What to do with a component that is not a density
        (:func:`invalid_components`): refuse the file, or
        leave the component out (the location's other mixing factors
        renormalised; ``attrs["dropped_components"]`` counts them, and a
        warning says how many).

    Raises
    ------
    MapFormatError
        The file is missing, not netCDF, not a cliffmap file, corrupt, of a
        newer format version than this release reads, or (``invalid="raise"``)
        holds a component that is not a density.
    """
    from cliffmap.map import CliffMap

    if invalid not in ("raise", "drop"):
        raise ValueError(f"invalid must be 'raise' or 'drop', not {invalid!r}")
    path = Path(path)
    ds = read_netcdf(path)
    if invalid == "drop" and all(
        name in ds.variables and ds[name].dims == _VARIABLES[name] for name in MIXTURE_VARIABLES
    ):
        ds = _drop_invalid(ds)
    check_layout(ds, path)
    return CliffMap(ds)


#: The variables that hold a map's mixtures.
MIXTURE_VARIABLES = ("n_components", "weight", "mean_theta", "mean_speed", "covariance")

#: Largest |Σ πⱼ − 1| of a location's mixing factors that a map file may hold.
WEIGHT_TOLERANCE = 1e-6


def invalid_components(ds: xr.Dataset) -> np.ndarray:
    """Which used components of a map's dataset are not a density.

    The checks of the CSV and XML readers
    (:func:`cliffmap.io.maps.csv.component_problems`).

    Parameters
    ----------
    ds : xarray.Dataset
        A map's dataset (its mixture variables, :data:`MIXTURE_VARIABLES`).

    Returns
    -------
    numpy.ndarray of bool, shape (L, J)
        True where component ``j < n_components`` of location ``l`` has a
        mixing factor, mean or covariance that is not a number, a negative
        mixing factor, or a covariance that is not symmetric positive definite.
    """
    from cliffmap.io.maps.csv import component_problems, component_table

    comps, component = component_table(ds)
    problem, _ = component_problems(comps)
    bad = np.zeros((ds.sizes["location"], ds.sizes["component"]), dtype=bool)
    bad[comps.owner, component] = problem >= 0
    return bad


def _drop_invalid(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` without its components that are not a density, each location's others renormalised."""
    bad = invalid_components(ds)
    if not bad.any():
        return ds
    n = ds["n_components"].to_numpy()
    used = np.arange(ds.sizes["component"])[None, :] < n[:, None]
    keep = used & ~bad
    # the kept components first, in their order; the rest padding as the format has it
    order = np.argsort(~keep, axis=1, kind="stable")
    out = ds.copy(deep=True)
    for name in ("weight", "mean_theta", "mean_speed", "covariance", "component_mass"):
        if name in out.variables:
            values = np.take_along_axis(
                out[name].to_numpy(), order.reshape(order.shape + (1,) * (out[name].ndim - 2)), 1
            )
            out[name].values = values
    size = keep.sum(axis=1)
    live = np.arange(ds.sizes["component"])[None, :] < size[:, None]
    weight = np.where(live, out["weight"].to_numpy(), 0.0)
    total = weight.sum(axis=1, keepdims=True)
    out["weight"].values = np.divide(weight, total, out=np.zeros_like(weight), where=total > 0)
    out["covariance"].values = np.where(
        live[..., None, None], out["covariance"].to_numpy(), np.eye(2)
    )
    out["n_components"].values = size.astype(out["n_components"].dtype)
    out.attrs["dropped_components"] = int(bad.sum())
    warnings.warn(
        f"left out {int(bad.sum())} component(s) that are not a density, at "
        f"{int(bad.any(axis=1).sum())} location(s)",
        stacklevel=3,
    )
    return out


CONVENTIONS = "CF-1.11"

REFERENCES = (
    "T. P. Kucner, M. Magnusson, E. Schaffernicht, V. Hernandez Bennetts, A. J. Lilienthal, "
    "Enabling Flow Awareness for Mobile Robots in Partially Observable Environments, "
    "IEEE Robotics and Automation Letters 2(2), 2017 (CLiFF-map)"
)

VECTOR_ORDER = (
    "(theta, rho): means are mean_theta (orientation theta, rad, counter-clockwise from +x) "
    "and mean_speed (speed rho, m s-1); covariance indices i, j = 0: theta, 1: rho"
)

COVARIANCE_FLATTENING = (
    "row-major (C order) over (i, j): Sigma_theta_theta, Sigma_theta_rho, Sigma_rho_theta, "
    "Sigma_rho_rho; the same order as CSV columns 5-8 and XML e_11, e_12, e_21, e_22"
)

COVARIANCE_COMMENT = (
    "covariance[location, component, i, j] = Sigma_ij, i, j = 0: theta (rad), 1: rho (m s-1); "
    "entries in rad2, rad m s-1 and m2 s-2. " + COVARIANCE_FLATTENING
)

#: Variables whose values are (θ, ρ)-ordered parts of a component.
_ORDERED = ("mean_theta", "mean_speed", "covariance")

#: Global attributes stating the layout, added on writing.
LAYOUT_ATTRIBUTES = ("vector_order", "covariance_flattening", "location_order")

#: Units of global attributes (CF has no units for attributes: ``<name>_units``).
ATTRIBUTE_UNITS = {
    "step": "m",
    "radius": "m",
    "pool_radius": "m",
    "total_time": "s",
    "period": "s",
}


def _file_names(value: object) -> str:
    """``a/b/c.txt;d.csv`` → ``c.txt;d.csv``: no directory of the machine that built the map."""
    return ";".join(Path(part).name if part else part for part in str(value).split(";"))


def _location_order(attrs: dict) -> str:
    if "grid_nx" in attrs and "grid_ny" in attrs:
        return (
            f"row-major regular grid of grid_ny x grid_nx = {attrs['grid_ny']} x "
            f"{attrs['grid_nx']} from the lower-left corner, x fastest: "
            "location = row * grid_nx + column"
        )
    return "as built: stations, way-points or the locations of an imported map, in their order"


def cf_attributes(dataset: xr.Dataset) -> xr.Dataset:
    """A shallow copy of ``dataset`` with the CF attributes of the module docstring.

    Parameters
    ----------
    dataset : xarray.Dataset
        A map's dataset (not modified).
    """
    ds = dataset.copy(deep=False)
    attrs = dict(ds.attrs)
    if "source" in attrs:
        attrs["source"] = _file_names(attrs["source"])
    generated = _auto_title_history(attrs)
    cf = {
        "Conventions": CONVENTIONS,
        "title": attrs.get("title") or generated["title"],
        "history": attrs.get("history") or generated["history"],
        "references": REFERENCES,
    }
    others = {k: v for k, v in attrs.items() if k not in cf}
    units = {f"{k}_units": u for k, u in ATTRIBUTE_UNITS.items() if k in attrs}
    layout = {
        "vector_order": VECTOR_ORDER,
        "covariance_flattening": COVARIANCE_FLATTENING,
        "location_order": _location_order(attrs),
    }
    ds.attrs = {**cf, **others, **units, **layout}
    for var in ds.variables.values():
        var.attrs = dict(var.attrs)
        if "source" in var.attrs:
            var.attrs["source"] = _file_names(var.attrs["source"])
    if "covariance" in ds.variables:
        ds["covariance"].attrs["comment"] = COVARIANCE_COMMENT
    for name in _ORDERED:
        if name in ds.variables:
            ds[name].attrs["vector_order"] = "theta rho"
    return ds


def _auto_title_history(attrs: dict) -> dict[str, str]:
    from cliffmap import __version__

    source = attrs.get("source") or "observations"
    what = str(attrs.get("input_format", "")) or "map"
    version = attrs.get("cliffmap_version", __version__)
    return {
        "title": f"CLiFF-map (circular-linear flow field map) of {source}",
        "history": f"cliffmap {version}: CLiFF-map from {source} ({what})",
    }


def strip_cf_attributes(ds: xr.Dataset) -> xr.Dataset:
    """Undo :func:`cf_attributes` on a loaded dataset (in place): the map as it was saved.

    A ``title`` or ``history`` of the map's own (not the generated one) is kept.

    Parameters
    ----------
    ds : xarray.Dataset
        A map's dataset as read from a netCDF file; its attributes and
        those of its variables are changed in place, and it is returned.
    """
    attrs = dict(ds.attrs)
    generated = _auto_title_history({k: v for k, v in attrs.items()})
    for key in ("Conventions", "references", *LAYOUT_ATTRIBUTES):
        attrs.pop(key, None)
    for key in ATTRIBUTE_UNITS:
        if attrs.get(f"{key}_units") == ATTRIBUTE_UNITS[key]:
            attrs.pop(f"{key}_units")
    for key, value in generated.items():
        if attrs.get(key) == value:
            attrs.pop(key)
    ds.attrs = attrs
    if "covariance" in ds.variables and ds["covariance"].attrs.get("comment") == COVARIANCE_COMMENT:
        del ds["covariance"].attrs["comment"]
    for name in _ORDERED:
        if name in ds.variables:
            ds[name].attrs.pop("vector_order", None)
    return ds


def write_netcdf(dataset: xr.Dataset, target: Path) -> Path:
    """Write ``dataset`` as netCDF-4 atomically, its per-component float arrays compressed.

    With the CF attributes of :func:`cf_attributes` (the module docstring).
    The file is written with h5netcdf directly (:func:`_write_variables`), not
    through xarray's encoders: those ask of every array whether it is a Dask
    array, which imports ``dask.array`` wherever Dask is installed (0.2-0.4 s,
    a tenth of a day's ``cliffmap build``), and a map holds only numbers and
    text, which need no encoding.  ``xarray.open_dataset`` reads the file back
    identical (``tests/test_netcdf_cf.py``).

    Parameters
    ----------
    dataset : xarray.Dataset
        A map's dataset.
    target : pathlib.Path
        The file to write (replaced only once complete).

    Raises
    ------
    InputError
        A variable holds neither numbers nor text, or the file cannot be written.
    """
    import h5netcdf

    dataset = cf_attributes(dataset)
    for name, var in dataset.variables.items():
        if not _writable(var):
            raise InputError(
                f"cannot write variable {name} of type {var.dtype}: a map file holds "
                "numbers and text",
                target,
            )
    # HDF5 may crash the process when a write fails (ENOSPC): room is checked first
    directory = target.parent if str(target.parent) else Path(".")
    needed = int(dataset.nbytes * 1.1) + 2**20  # arrays uncompressed, headers, attributes
    free = shutil.disk_usage(directory).free
    if free < needed:
        raise InputError(
            f"cannot write the file (no space left: the map needs up to "
            f"{limits.mebibytes(needed)}, {limits.mebibytes(free)} free)",
            target,
        )
    with atomic_path(target) as tmp:
        try:
            with h5netcdf.File(tmp, "w") as file:
                _write_variables(file, dataset)
        except RuntimeError as exc:  # h5py's failed write
            raise InputError(f"cannot write the file ({reason(exc)})", target) from None
    return target


def _writable(var: xr.Variable) -> bool:
    """Whether a map file can hold a variable: floats, integers or text (``str`` objects too).

    Only an object array's values are read here; the others are read once, when written.
    """
    if var.dtype.kind == "O":
        return all(isinstance(v, str) for v in var.values.ravel())
    return var.dtype.kind in "fiuU"


def _write_variables(file: Any, ds: xr.Dataset) -> None:
    """Dimensions, variables and attributes of ``ds`` into an open ``h5netcdf.File``.

    As ``xarray.Dataset.to_netcdf`` lays them out (CF): floats have
    ``_FillValue`` NaN; a variable names in its ``coordinates`` attribute the
    non-dimension coordinates whose dimensions it has (sorted), and those of
    no variable are named in the global ``coordinates``; per-component float
    data variables are deflated (level 4).  Text is variable-length UTF-8.
    """
    import h5py

    file.dimensions = dict(ds.sizes)
    coordinates = [str(name) for name in ds.coords if name not in ds.dims]
    used: set[str] = set()
    for name, var in ds.variables.items():
        attrs = dict(var.attrs)
        data = name not in ds.coords
        if data:
            mine = sorted(c for c in coordinates if set(ds[c].dims) <= set(var.dims))
            if mine:
                attrs["coordinates"] = " ".join(mine)
                used.update(mine)
        options: dict[str, Any] = {}
        if var.dtype.kind == "f":
            options["fillvalue"] = np.nan
            if data and "component" in var.dims:
                options.update(compression="gzip", compression_opts=4)
        values = var.values
        dtype: Any = values.dtype
        if dtype.kind in "UO":
            values, dtype = values.astype(object), h5py.string_dtype()
        created = file.create_variable(name, var.dims, dtype, data=values, **options)
        created.attrs.update(attrs)
    file.attrs.update(ds.attrs)
    unused = [c for c in coordinates if c not in used]
    if unused:
        file.attrs["coordinates"] = " ".join(unused)


def read_netcdf(path: Path) -> xr.Dataset:
    """The whole dataset of a netCDF file, or a :class:`MapFormatError` naming the file.

    The CF attributes added on writing are taken off (:func:`strip_cf_attributes`).

    Parameters
    ----------
    path : pathlib.Path
        The netCDF file.
    """
    if not path.is_file():
        raise MapFormatError("no such map file", path)
    try:
        declared = _declared_bytes(path)
        if declared > limits.MAX_MAP_BYTES:
            raise MapFormatError(
                f"its arrays would take {limits.mebibytes(declared)}, more than a map may "
                f"declare ({limits.mebibytes(limits.MAX_MAP_BYTES)}; CLIFFMAP_MAX_MAP_MB)",
                path,
            )
        with xr.open_dataset(path, engine="h5netcdf", phony_dims="access") as opened:
            loaded = opened.load()
    except MapFormatError:
        raise
    except Exception as exc:  # h5py/h5netcdf raise many types on corrupt files
        raise MapFormatError(
            f"not a readable netCDF map ({type(exc).__name__}: {exc})", path
        ) from None
    return strip_cf_attributes(loaded)


def _declared_bytes(path: Path) -> int:
    """Bytes the arrays of an HDF5 file declare: read from its headers, no array read."""
    import h5py

    total = 0

    def add(_: str, item: object) -> None:
        nonlocal total
        if isinstance(item, h5py.Dataset):
            total += int(item.size or 0) * item.dtype.itemsize

    with h5py.File(path, "r") as opened:
        opened.visititems(add)
    return total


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
_OPTIONAL_VARIABLES: dict[str, tuple[str, ...]] = {
    "component_mass": ("location", "component"),
    "observation_share": ("location",),  # column 11 of a CSV map read back
}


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
    n = ds["n_components"].values
    if n.min() < 0 or n.max() > ds.sizes["component"]:
        raise MapFormatError("n_components is outside 0..number of components", path)
    used = np.arange(ds.sizes["component"])[None, :] < n[:, None]
    for name in ("weight", "mean_theta", "mean_speed"):
        values = ds[name].values[used]
        if not np.all(np.isfinite(values)):
            raise MapFormatError(f"variable {name} has non-finite values in used components", path)
    if np.any(ds["weight"].values[used] < 0):
        raise MapFormatError("negative mixing factors", path)
    bad = invalid_components(ds)
    if bad.any():
        location, component = np.argwhere(bad)[0]
        raise MapFormatError(
            f"{int(bad.sum())} component(s) are not a density (covariance not finite, "
            f"symmetric and positive definite), the first at location {location}, "
            f"component {component}; load(path, invalid='drop') leaves them out",
            path,
        )
    fitted = n > 0
    totals = np.where(used, ds["weight"].values, 0.0).sum(axis=1)[fitted]
    if fitted.any() and np.max(np.abs(totals - 1.0)) > WEIGHT_TOLERANCE:
        first = int(np.flatnonzero(fitted)[np.argmax(np.abs(totals - 1.0))])
        raise MapFormatError(
            f"the mixing factors of location {first} sum to "
            f"{totals.max() if totals.max() != 1 else totals.min():.6g}, not 1",
            path,
        )
    for name in ("step", "radius", "pool_radius"):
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
        if not _is_regular(ds["x"].values, ds["y"].values, step, (ny, nx)):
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

    Parameters
    ----------
    ds : xarray.Dataset
        A map's dataset: its ``x`` and ``y`` coordinates and its ``step``,
        ``grid_nx``, ``grid_ny`` attributes.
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
