"""The map file follows CF-1.11 (issue 12 point 14); maps and old files load as before."""

from __future__ import annotations

import shutil
import subprocess
import sys

import h5netcdf
import numpy as np
import pytest

from cliffmap.io.maps.netcdf import load, write_netcdf
from cliffmap.map import CliffMap


@pytest.fixture
def grid_map() -> CliffMap:
    return CliffMap.from_components(
        x=[0.0, 0.5, 0.0, 0.5],
        y=[0.0, 0.0, 0.5, 0.5],
        weights=[[1.0], [], [0.4, 0.6], [1.0]],
        means=[[[0.5, 1.0]], np.empty((0, 2)), [[1.0, 0.8], [4.0, 1.2]], [[6.0, 0.3]]],
        covariances=[
            [np.diag([0.1, 0.02])],
            np.empty((0, 2, 2)),
            [np.diag([0.2, 0.05]), [[0.3, 0.01], [0.01, 0.04]]],
            [np.diag([0.1, 0.1])],
        ],
        motion_probability=[0.5, np.nan, 0.9, 0.2],
        observation_ratio=[1.0] * 4,
        n_observations=[10, 0, 30, 12],
        attrs={
            "step": 0.5,
            "radius": 0.5,
            "total_time": 3600.0,
            "grid_nx": 2,
            "grid_ny": 2,
            "source": "tracks.24Aug.txt",
            "input_format": "edinburgh",
        },
    )


def _raw(path):
    with h5netcdf.File(path, "r") as f:
        return dict(f.attrs), {name: dict(v.attrs) for name, v in f.variables.items()}


def test_file_has_the_cf_global_attributes(grid_map, tmp_path):
    attrs, variables = _raw(grid_map.save(tmp_path / "m.nc"))
    assert attrs["Conventions"] == "CF-1.11"
    assert attrs["title"] == "CLiFF-map (circular-linear flow field map) of tracks.24Aug.txt"
    assert attrs["history"].startswith("cliffmap ")
    assert "tracks.24Aug.txt" in attrs["history"]
    assert "Enabling Flow Awareness" in attrs["references"]
    units = (attrs["step_units"], attrs["radius_units"], attrs["total_time_units"])
    assert units == ("m", "m", "s")
    assert attrs["vector_order"].startswith("(theta, rho)")
    assert "row-major (C order)" in attrs["covariance_flattening"]
    assert "x fastest" in attrs["location_order"]
    assert "2 x 2" in attrs["location_order"]
    for name in ("mean_theta", "mean_speed", "covariance"):
        assert variables[name]["vector_order"] == "theta rho"
    assert "Sigma_theta_rho" in variables["covariance"]["comment"]


def test_source_holds_file_names_only(grid_map, tmp_path):
    ds = grid_map.dataset.copy()
    ds.attrs["source"] = "/home/someone/data/a.csv;/srv/x/b.csv"
    ds["trust"].attrs["source"] = str(tmp_path / "walls.yaml")
    attrs, variables = _raw(write_netcdf(ds, tmp_path / "m.nc"))
    assert attrs["source"] == "a.csv;b.csv"
    assert variables["trust"]["source"] == "walls.yaml"
    assert grid_map.dataset.attrs["source"] == "tracks.24Aug.txt"  # the map itself is untouched
    assert ds.attrs["source"].startswith("/home")


def test_saved_map_loads_identical_and_saves_byte_identical(grid_map, tmp_path):
    back = load(grid_map.save(tmp_path / "one.nc"))
    assert back.equals(grid_map)  # the CF attributes are the file's, not the map's
    back.save(tmp_path / "two.nc")
    assert (tmp_path / "one.nc").read_bytes() == (tmp_path / "two.nc").read_bytes()


def test_own_title_and_history_are_kept(grid_map, tmp_path):
    grid_map.dataset.attrs.update({"title": "Forum, 24 Aug", "history": "built by hand"})
    attrs, _ = _raw(grid_map.save(tmp_path / "m.nc"))
    assert (attrs["title"], attrs["history"]) == ("Forum, 24 Aug", "built by hand")
    assert load(tmp_path / "m.nc").dataset.attrs["title"] == "Forum, 24 Aug"


def test_a_file_written_before_the_cf_attributes_loads(grid_map, tmp_path):
    path = tmp_path / "old.nc"
    grid_map.dataset.to_netcdf(path, engine="h5netcdf")  # the old layout, no CF attributes
    assert "Conventions" not in _raw(path)[0]
    assert load(path).equals(grid_map)


@pytest.mark.skipif(shutil.which("compliance-checker") is None, reason="compliance-checker absent")
def test_compliance_checker_cf_1_11_passes(grid_map, tmp_path):
    path = grid_map.save(tmp_path / "m.nc")
    done = subprocess.run(
        ["compliance-checker", "--test", "cf:1.11", str(path)], capture_output=True, text=True
    )
    assert "All tests passed!" in done.stdout, done.stdout


def _layout(path):
    """Each variable's dimensions, dtype, deflation, fill value and attributes, as h5netcdf sees them."""
    with h5netcdf.File(path, "r") as f:
        return {
            name: (
                v.dimensions,
                v.dtype,
                v.compression,
                v.compression_opts,
                repr(v._h5ds.fillvalue),
                sorted((k, repr(a)) for k, a in v.attrs.items()),
            )
            for name, v in f.variables.items()
        }, sorted((k, repr(a)) for k, a in f.attrs.items() if k != "_NCProperties")


@pytest.mark.parametrize("extra", ["none", "text and a loose coordinate"])
def test_file_is_laid_out_as_xarray_writes_it(grid_map, tmp_path, extra):
    """The direct h5netcdf writer gives the file ``to_netcdf`` gives, and it reads back identical."""
    import xarray as xr

    from cliffmap.io.maps.netcdf import cf_attributes

    ds = grid_map.dataset
    if extra != "none":
        ds = ds.assign(label=("location", np.array(["a", "bé", "", "dd"])))
        ds = ds.assign_coords(site=("component", np.arange(ds.sizes["component"], dtype=float)))
    ours = write_netcdf(ds, tmp_path / "ours.nc")
    theirs = tmp_path / "xarray.nc"
    encoding = {
        name: {"zlib": True, "complevel": 4}
        for name, var in ds.data_vars.items()
        if var.dtype.kind == "f" and "component" in var.dims
    }
    cf_attributes(ds).to_netcdf(theirs, engine="h5netcdf", encoding=encoding)
    assert _layout(ours) == _layout(theirs)
    with (
        xr.open_dataset(ours, engine="h5netcdf") as a,
        xr.open_dataset(theirs, engine="h5netcdf") as b,
    ):
        xr.testing.assert_identical(a.load(), b.load())


def test_a_variable_that_is_neither_numbers_nor_text_is_refused(grid_map, tmp_path):
    from cliffmap.errors import InputError

    for values, kind in (
        (np.zeros(4, dtype="datetime64[ns]"), "datetime64"),
        ([1, "a"] * 2, "object"),
    ):
        ds = grid_map.dataset.assign(when=("location", np.array(values, dtype=kind)))
        with pytest.raises(InputError, match=rf"m.nc: cannot write variable when of type {kind}"):
            write_netcdf(ds, tmp_path / "m.nc")
        assert not list(tmp_path.iterdir())


def test_text_saves_and_reads_back(grid_map, tmp_path):
    labels = ["a", "bé", "", "dd"]
    for kind in ("U", "O"):  # fixed width, or Python strings (as text may come back)
        ds = grid_map.dataset.assign(label=("location", np.array(labels, dtype=kind)))
        back = load(write_netcdf(ds, tmp_path / f"{kind}.nc"))
        assert list(back.dataset["label"].values) == labels


def test_a_build_and_its_save_import_no_dask(tmp_path):
    """xarray asks of arrays whether they are Dask's, importing dask wherever it is installed.

    Its encoders did on saving (dask.array, 0.2-0.4 s of a day's build) and
    ``DataArray.to_numpy`` does (dask.base, 0.06 s): the save path reads
    ``.values``.
    """
    code = (
        "import sys; from cliffmap.cli.commands import main; from cliffmap.datasets import "
        f"example_path; sys.argv = ['cliffmap', 'build', str(example_path()), '-q', '-o', "
        f"{str(tmp_path / 'm.nc')!r}]; main(); "
        "print(sorted(k for k in sys.modules if k.split('.')[0] == 'dask'))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
    assert load(tmp_path / "m.nc").n_locations > 100
