r"""The CLiFF-map: one SWGMM per location, with p̄, q̄ and how they were obtained.

The map is data, not code (:ref:`def-map-data`, ``docs/definitions.md``): an
:class:`xarray.Dataset` with
dimensions ``location`` and ``component`` (padded to the largest mixture;
padding has weight 0 and NaN parameters), held by the thin :class:`CliffMap`.

================================  =========================  ====================================
variable                          dims                       meaning
================================  =========================  ====================================
``x``, ``y``                      location                   position of the location, m
``motion_probability``            location                   p̄ = T_m / T_o (eq. 6)
``observation_ratio``             location                   q̄ = T_o / T_t (eq. 7)
``trust``                         location                   trust factor (1 where measured)
``n_observations``                location                   observations within the radius
``n_moving``                      location                   of which with speed > 0
``observed_time``                 location                   T_o, s
``motion_time``                   location                   T_m, s
``n_components``                  location                   components of the mixture (0: none)
``weight``                        location, component        mixing factor π
``mean_theta``, ``mean_speed``    location, component        μ = (θ rad in [0, 2π), ρ m/s)
``covariance``                    location, component, i, j  Σ, (θ, ρ) order
``component_mass`` (optional)     location, component        N_j of online updates
================================  =========================  ====================================

Attributes: ``format`` (``"cliffmap"``), ``format_version``, ``step``,
``radius``, ``grid_nx``/``grid_ny`` (regular grids), ``total_time`` (T_t),
``sensor``, ``period`` and the build options.  The native file is netCDF-4
(HDF5 through h5netcdf), written atomically; it is never a pickle.

``x`` and ``y`` are coordinates along ``location``, not dimensions, so a part of
a map is taken with :meth:`CliffMap.isel` (by position) or :meth:`CliffMap.sel`
(by ``x``/``y``), which keep the grid attributes true of the locations left:
``m.sel(x=slice(0, 1))`` rather than ``m.dataset.sel(...)``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from cliffmap._compat import renamed_keywords
from cliffmap._signature import same_parameters_as
from cliffmap.errors import InputError, MapFormatError
from cliffmap.grid import Grid
from cliffmap.io.maps.netcdf import (
    FORMAT_VERSION,
    check_layout,
    grid_of,
    regular_shape,
    write_netcdf,
)
from cliffmap.use import query

__all__ = ["CliffMap"]


class CliffMap:
    """A CLiFF-map :math:`\\Xi = \\{(\\xi_s, \\bar p_s, \\bar q_s, l_s)\\}` (eq. 5).

    Parameters
    ----------
    dataset : xarray.Dataset
        In the layout of the module docstring.

    Examples
    --------
    >>> import numpy as np
    >>> m = CliffMap.from_components(
    ...     x=[0.0], y=[0.0], weights=[[1.0]], means=[[[0.5, 1.2]]],
    ...     covariances=[[np.diag([0.1, 0.02])]], motion_probability=[0.3],
    ...     observation_ratio=[1.0])
    >>> m.n_locations, int(m.dataset.n_components[0])
    (1, 1)
    """

    def __init__(self, dataset: xr.Dataset) -> None:
        self.dataset = dataset

    # ------------------------------------------------------------------ build
    @classmethod
    def from_components(
        cls,
        x: Any,
        y: Any,
        weights: Any,
        means: Any,
        covariances: Any,
        motion_probability: Any,
        observation_ratio: Any,
        *,
        trust: Any = None,
        n_observations: Any = None,
        n_moving: Any = None,
        observed_time: Any = None,
        motion_time: Any = None,
        attrs: dict[str, Any] | None = None,
    ) -> CliffMap:
        """Assemble a map from per-location lists of mixture parameters.

        ``weights[l]`` is a sequence of J_l mixing factors, ``means[l]`` J_l
        pairs (θ, ρ), ``covariances[l]`` J_l 2×2 matrices; J_l may be 0.

        Parameters
        ----------
        x, y : array_like, shape (L,)
            Location positions, m.
        weights : sequence of L sequences of float
            Mixing factors of each location's components.
        means : sequence of L array_like, shape (J_l, 2)
            Component means (θ rad, ρ m/s).
        covariances : sequence of L array_like, shape (J_l, 2, 2)
            Component covariances, (θ, ρ) order.
        motion_probability : array_like, shape (L,)
            p̄ of each location (NaN: unknown).
        observation_ratio : array_like, shape (L,)
            q̄ of each location (NaN: unknown).
        trust : array_like, shape (L,), optional
            Trust factor; default 1 (measured).
        n_observations, n_moving : array_like of int, shape (L,), optional
            Observations within the radius and those of them moving; default -1 (unknown).
        observed_time, motion_time : array_like, shape (L,), optional
            :math:`T_o` and :math:`T_m`, s; default NaN.
        attrs : dict, optional
            Dataset attributes (``step``, ``radius``, ``total_time``, ...) added to
            ``format`` and ``format_version``.
        """
        x = np.asarray(x, dtype=float)
        n_loc = x.size
        sizes = [len(w) for w in weights]
        n_comp = max(sizes, default=0)
        w_arr = np.zeros((n_loc, n_comp))
        mu = np.full((n_loc, n_comp, 2), np.nan)
        cov = np.full((n_loc, n_comp, 2, 2), np.nan)
        for i, size in enumerate(sizes):
            if size:
                w_arr[i, :size] = weights[i]
                mu[i, :size] = np.asarray(means[i], dtype=float).reshape(size, 2)
                cov[i, :size] = np.asarray(covariances[i], dtype=float).reshape(size, 2, 2)

        def per_location(values: Any, default: float, dtype: type = float) -> NDArray:
            if values is None:
                return np.full(n_loc, default, dtype=dtype)
            return np.asarray(values, dtype=dtype).reshape(n_loc)

        data = {
            "motion_probability": ("location", per_location(motion_probability, np.nan)),
            "observation_ratio": ("location", per_location(observation_ratio, np.nan)),
            "trust": ("location", per_location(trust, 1.0)),
            "n_observations": ("location", per_location(n_observations, -1, np.int64)),
            "n_moving": ("location", per_location(n_moving, -1, np.int64)),
            "observed_time": ("location", per_location(observed_time, np.nan)),
            "motion_time": ("location", per_location(motion_time, np.nan)),
            "n_components": ("location", np.asarray(sizes, dtype=np.int64)),
            "weight": (("location", "component"), w_arr),
            "mean_theta": (("location", "component"), mu[..., 0]),
            "mean_speed": (("location", "component"), mu[..., 1]),
            "covariance": (("location", "component", "i", "j"), cov),
        }
        coords = {
            "x": ("location", x),
            "y": ("location", np.asarray(y, dtype=float).reshape(n_loc)),
        }
        ds = xr.Dataset(_variables(data), coords=_variables(coords))
        ds.attrs.update({"format": "cliffmap", "format_version": FORMAT_VERSION})
        ds.attrs.update(attrs or {})
        _describe(ds)
        return cls(ds)

    @classmethod
    def from_mixtures(
        cls,
        x: Any,
        y: Any,
        mixtures: list[tuple[NDArray, NDArray, NDArray]],
        motion_probability: Any,
        observation_ratio: Any,
        **kwargs: Any,
    ) -> CliffMap:
        """:meth:`from_components` with one ``(weights, means, covariances)`` per location.

        Parameters
        ----------
        x, y : array_like, shape (L,)
            Location positions, m.
        mixtures : list of (weights, means, covariances)
            One location's mixture each, as :meth:`mixture` returns it.
        motion_probability, observation_ratio : array_like, shape (L,)
            p̄ and q̄ of each location.
        **kwargs
            The keyword arguments of :meth:`from_components`.
        """
        return cls.from_components(
            x,
            y,
            [m[0] for m in mixtures],
            [m[1] for m in mixtures],
            [m[2] for m in mixtures],
            motion_probability,
            observation_ratio,
            **kwargs,
        )

    # ------------------------------------------------------------- accessors
    @property
    def n_locations(self) -> int:
        """Number of locations."""
        return int(self.dataset.sizes["location"])

    @property
    def x(self) -> NDArray[np.float64]:
        """Location x, m."""
        return self.dataset["x"].to_numpy()

    @property
    def y(self) -> NDArray[np.float64]:
        """Location y, m."""
        return self.dataset["y"].to_numpy()

    @property
    def grid(self) -> Grid:
        """The map's locations as a :class:`~cliffmap.grid.Grid`: regular if it was built on one.

        The one reader of the grid attributes (:func:`~cliffmap.io.maps.netcdf.grid_of`).
        Association with it (:func:`~cliffmap.grid.associate`) is then the
        build's own, on the fast path of a regular grid.
        """
        return grid_of(self.dataset)

    @property
    def step(self) -> float | None:
        """Grid spacing, m: the side of a location's cell; None for explicit locations."""
        return self.grid.step

    @property
    def grid_shape(self) -> tuple[int, int] | None:
        """``(ny, nx)`` for a regular grid, else None."""
        return self.grid.shape

    # ----------------------------------------------------------------- parts
    def isel(self, location: Any) -> CliffMap:
        """The map at some of its locations, by position.

        Parameters
        ----------
        location : int, slice or array_like of int or bool
            As for :meth:`xarray.Dataset.isel` on the ``location`` dimension
            (an int keeps the dimension, as ``[i]`` would).

        Returns
        -------
        CliffMap
            A valid map: it keeps ``step`` and stays a regular grid (``grid_nx``,
            ``grid_ny``) only if the locations left are one, row by row; it
            saves and loads like any map.

        Raises
        ------
        InputError
            The selection holds no location.

        Examples
        --------
        >>> import numpy as np
        >>> from cliffmap.grid import Grid
        >>> g = Grid.regular((0, 3, 0, 2), 1.0)
        >>> m = CliffMap.from_components(
        ...     x=g.x, y=g.y, weights=[[1.0]] * 12, means=[[[0.5, 1.0]]] * 12,
        ...     covariances=[[np.eye(2) * 0.1]] * 12, motion_probability=np.ones(12),
        ...     observation_ratio=np.ones(12), attrs={"step": 1.0, "grid_nx": 4, "grid_ny": 3})
        >>> m.isel(location=slice(0, 8)).grid_shape  # the first two rows
        (2, 4)
        >>> m.isel(location=[0, 5]).grid_shape is None, m.isel(location=[0, 5]).step
        (True, 1.0)
        >>> part = m.sel(x=slice(0, 1), y=slice(1, None))  # by x and y (:meth:`sel`)
        >>> part.n_locations, part.grid_shape
        (4, (2, 2))
        """
        index = (
            [location] if np.ndim(location) == 0 and not isinstance(location, slice) else location
        )
        ds = self.dataset.isel(location=index)
        if ds.sizes["location"] == 0:
            raise InputError("the selection holds no location of the map")
        return CliffMap(_regridded(ds))

    def sel(self, x: Any = None, y: Any = None) -> CliffMap:
        """The map at the locations whose ``x`` and ``y`` (m) are selected.

        Each of ``x``, ``y`` is a value (locations exactly there), a
        ``slice(low, high)`` (inclusive, as xarray's label slices; ``None`` for
        an open end) or a sequence of values; both given, a location must match
        both.  The result is that of :meth:`isel` on those locations, in the
        map's order.

        Parameters
        ----------
        x, y : float, slice or sequence of float, optional
            The wanted ``x`` and ``y`` coordinates, m; None (the default)
            selects every location along that coordinate.

        Raises
        ------
        InputError
            No location of the map matches.

        Examples
        --------
        With those of :meth:`isel`, on the same map.
        """
        keep = np.ones(self.n_locations, dtype=bool)
        for name, wanted in (("x", x), ("y", y)):
            if wanted is not None:
                keep &= _matches(self.dataset[name].to_numpy(), wanted, name)
        if not keep.any():
            raise InputError(f"no location of the map has x in {x!r} and y in {y!r}")
        return self.isel(np.flatnonzero(keep))

    def mixture(
        self, location: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(weights (J,), means (J, 2), covariances (J, 2, 2))`` of one location.

        A location without a distribution (fewer than ``min_observations``
        moving observations within the radius; ``n_components`` 0) gives
        empty arrays, J = 0.  To pick a location by position:
        ``mixture(map.nearest(x, y))``; on the command line, ``cliffmap plot
        --layer location --at X,Y`` (an empty location is refused, naming the
        nearest one that has a distribution).

        Parameters
        ----------
        location : int
            Index of the location along the ``location`` dimension.
        """
        ds = self.dataset.isel(location=location)
        size = int(ds["n_components"])
        means = np.column_stack(
            [ds["mean_theta"].to_numpy()[:size], ds["mean_speed"].to_numpy()[:size]]
        )
        return ds["weight"].to_numpy()[:size], means, ds["covariance"].to_numpy()[:size]

    # --------------------------------------------------------------- queries
    def nearest(self, x: Any, y: Any) -> NDArray[np.int64]:
        """Index of the location nearest to each point (:func:`.query.nearest_location`).

        Parameters
        ----------
        x, y : array_like
            Points, m (broadcast together).
        """
        return query.nearest_location(self, x, y)

    @same_parameters_as(query.logpdf)
    def logpdf(self, *args: Any, **kwargs: Any) -> NDArray[np.float64]:
        """Log-density of velocities at points, broadcast (:func:`cliffmap.use.query.logpdf`).

        Parameters
        ----------
        x, y, theta, speed, interpolation, bandwidth
            As in :func:`cliffmap.use.query.logpdf`: points (m) and velocities
            (θ rad, ρ m/s) broadcast together; the nearest location's mixture
            or a Gaussian-kernel blend of the neighbours' (σ ``bandwidth``, m,
            default the map's radius).
        """
        return query.logpdf(self, *args, **kwargs)

    @same_parameters_as(logpdf)
    def pdf(self, *args: Any, **kwargs: Any) -> NDArray[np.float64]:
        """Density of velocities at points: ``exp`` of :meth:`logpdf`.

        Parameters
        ----------
        x, y, theta, speed, interpolation, bandwidth
            As in :meth:`logpdf`.
        """
        return np.exp(self.logpdf(*args, **kwargs))

    @renamed_keywords(n="n_samples")
    def sample(
        self,
        x: float,
        y: float,
        n_samples: int,
        random_state: int | np.random.Generator | None = None,
    ) -> NDArray[np.float64]:
        """``n_samples`` velocities (θ, ρ) drawn at the point (:func:`cliffmap.use.query.sample`).

        ``n=`` is its old name (deprecated).

        Parameters
        ----------
        x, y : float
            The point, m; its nearest location's mixture is sampled.
        n_samples : int
            Number of velocities.
        random_state : int, numpy.random.Generator or None
            Seed or generator.
        """
        return query.sample(self, x, y, n_samples, random_state)

    def modes(self, x: float, y: float, min_weight: float = 0.05) -> Any:
        """Components at the point above ``min_weight`` (:func:`cliffmap.use.query.modes`).

        Parameters
        ----------
        x, y : float
            The point, m.
        min_weight : float
            Smallest mixing factor listed.
        """
        return query.modes(self, x, y, min_weight)

    def dominant_flow(self, x: Any, y: Any) -> tuple[NDArray, NDArray, NDArray]:
        """(θ, ρ, weight) of the heaviest component at points (:mod:`cliffmap.use.query`).

        Parameters
        ----------
        x, y : array_like
            Points, m (broadcast together).
        """
        return query.dominant_flow(self, x, y)

    # ----------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the map as netCDF-4, atomically (temporary file, then rename).

        An existing file of the same name is replaced only once the new one is
        complete, so an interrupted save never leaves a half-written map.

        Parameters
        ----------
        path : str or os.PathLike
            The netCDF file to write (``.nc``).

        Raises
        ------
        MapFormatError
            The dataset is not a map :func:`~cliffmap.io.maps.netcdf.load` would
            read (the same :func:`~cliffmap.io.maps.netcdf.check_layout`); nothing
            is written.  A part of a map is taken with :meth:`isel` or :meth:`sel`,
            which keep its grid attributes true.
        """
        path = Path(path)
        try:
            check_layout(self.dataset, path)
        except MapFormatError as exc:
            message = f"not written, load would refuse it: {exc.message}"
            raise MapFormatError(message, path) from None
        return write_netcdf(self.dataset, path)

    def equals(self, other: CliffMap) -> bool:
        """Whether both maps hold identical values and attributes.

        Parameters
        ----------
        other : CliffMap
            The map to compare with.
        """
        return bool(self.dataset.identical(other.dataset))

    def components_at(
        self, location: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Padded mixtures of many locations at once, for vectorised queries.

        Parameters
        ----------
        location : array_like of int, shape (n,)
            Location indices; -1 stands for "no location" (all padding).

        Returns
        -------
        weights : ndarray, shape (n, J)
            Mixing factors; 0 on padding (components beyond ``n_components``).
        means : ndarray, shape (n, J, 2)
            (θ, ρ); NaN on padding.
        covariances : ndarray, shape (n, J, 2, 2)
            NaN on padding.
        """
        index = np.asarray(location, dtype=np.int64).ravel()
        ds = self.dataset
        none = index < 0
        pick = np.where(none, 0, index)
        weights = np.where(none[:, None], 0.0, ds["weight"].to_numpy()[pick])
        means = np.stack([ds["mean_theta"].to_numpy()[pick], ds["mean_speed"].to_numpy()[pick]], -1)
        means[none] = np.nan
        covariances = ds["covariance"].to_numpy()[pick]
        covariances[none] = np.nan
        return weights, means, covariances

    def flow_cost(self, x: Any, y: Any, theta: Any, speed: Any, **options: Any) -> NDArray:
        """Down-The-CLiFF cost of velocities at points (:func:`cliffmap.use.cost.flow_cost`).

        Parameters
        ----------
        x, y : array_like
            Points, m.
        theta, speed : array_like
            Velocities of the robot there (θ rad, ρ m/s).
        **options
            The keyword arguments of :func:`cliffmap.use.cost.flow_cost`.
        """
        from cliffmap.use.cost import flow_cost

        return flow_cost(self, x, y, theta, speed, **options)

    def __repr__(self) -> str:
        fitted = int((self.dataset["n_components"] > 0).sum())
        return f"<CliffMap: {self.n_locations} locations, {fitted} with a distribution>"


def _variables(data: dict[str, tuple[Any, NDArray]]) -> dict[str, xr.Variable]:
    """``xr.Variable`` s of NumPy arrays, built without xarray's check for dask arrays.

    That check imports dask whenever it is installed (~0.3 s, a third of the
    CLI's start-up); the arrays here are plain NumPy, so it has nothing to find.
    """
    return {name: xr.Variable(dims, values, fastpath=True) for name, (dims, values) in data.items()}


def _matches(values: NDArray[np.float64], wanted: Any, name: str) -> NDArray[np.bool_]:
    """Which ``values`` a value, an inclusive ``slice(low, high)`` or a sequence selects."""
    if isinstance(wanted, slice):
        if wanted.step is not None:
            raise InputError(f"a slice of {name} takes no step, got {wanted!r}", column=name)
        low = -np.inf if wanted.start is None else float(wanted.start)
        high = np.inf if wanted.stop is None else float(wanted.stop)
        return (values >= low) & (values <= high)
    return np.isin(values, np.asarray(wanted, dtype=float).ravel())


def _regridded(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` (a part of a map) with ``grid_nx``/``grid_ny`` true of its locations.

    They stay, with the new shape, if the locations are a whole regular grid of
    the map's ``step`` row by row (a rectangle of a grid map); otherwise they
    go, and the part is a map of explicit locations, still ``step`` apart.
    """
    ds = ds.copy()
    had_grid = "grid_nx" in ds.attrs or "grid_ny" in ds.attrs
    for name in ("grid_nx", "grid_ny"):
        ds.attrs.pop(name, None)
    step = grid_of(ds).step
    shape = regular_shape(ds["x"].to_numpy(), ds["y"].to_numpy(), step) if step else None
    if had_grid and shape is not None:
        ds.attrs.update({"grid_ny": shape[0], "grid_nx": shape[1]})
    return ds


def _describe(ds: xr.Dataset) -> None:
    """Attach units and long names (CF style) to the variables."""
    meta = {
        "x": ("m", "location x (right)"),
        "y": ("m", "location y (up)"),
        "motion_probability": ("1", "motion probability p = T_m / T_o (Kucner 2017 eq. 6)"),
        "observation_ratio": ("1", "observation ratio q = T_o / T_t (Kucner 2017 eq. 7)"),
        "trust": ("1", "trust factor of the distribution (1 where measured)"),
        "n_observations": ("1", "observations within the radius, moving or not"),
        "n_moving": ("1", "observations within the radius with speed > 0"),
        "observed_time": ("s", "T_o, time the location was observed"),
        "motion_time": ("s", "T_m, time motion was observed at the location"),
        "n_components": ("1", "number of mixture components"),
        "weight": ("1", "mixing factor"),
        "mean_theta": ("rad", "mean orientation, counter-clockwise from +x, [0, 2pi)"),
        "mean_speed": ("m s-1", "mean speed"),
        "covariance": ("", "covariance of (orientation [rad], speed [m/s])"),
        "component_mass": ("1", "responsibility mass N_j, decayed (cliffmap.use.online)"),
    }
    for name, (units, long_name) in meta.items():
        if name in ds.variables:
            ds[name].attrs.update({"units": units, "long_name": long_name})
