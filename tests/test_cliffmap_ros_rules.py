"""Our XML as ROS ``cliffmap_ros`` reads it (tests/cliffmap_ros_rules.py), in its three versions."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import cliffmap_ros_rules as ros
from cliffmap.grid import Grid
from cliffmap.io.maps.csv import read_csv, write_csv
from cliffmap.io.maps.xml import read_xml, write_xml
from cliffmap.map import CliffMap


def _full_map() -> CliffMap:
    """A 5 x 3 grid at 0.5 m; a third of the locations have no mixture (no data there)."""
    rng = np.random.default_rng(3)
    grid = Grid.regular((-1.0, 1.0, 2.0, 3.0), 0.5)
    sizes = [0 if i % 3 == 0 else 1 + i % 3 for i in range(len(grid))]
    weights = [rng.dirichlet(np.ones(j)) if j else np.empty(0) for j in sizes]
    means = [np.column_stack([rng.uniform(0, 6.28, j), rng.uniform(0.2, 1.5, j)]) for j in sizes]
    covs = [np.tile(np.diag([0.2, 0.05]), (j, 1, 1)) for j in sizes]
    return CliffMap.from_components(
        grid.x,
        grid.y,
        weights,
        means,
        covs,
        motion_probability=rng.uniform(size=len(grid)),
        observation_ratio=np.ones(len(grid)),
        n_observations=rng.integers(0, 50, len(grid)),
        attrs={"step": 0.5, "radius": 0.5, "grid_nx": grid.shape[1], "grid_ny": grid.shape[0]},
    )


def _sparse_imported(tmp_path) -> CliffMap:
    """The full map through CLiFF-LHMP's CSV: only the locations with a mixture survive."""
    return read_csv(write_csv(_full_map(), tmp_path / "map.csv"))


def _nan_p(cmap: CliffMap) -> CliffMap:
    ds = cmap.dataset.copy(deep=True)
    ds["motion_probability"][::2] = np.nan
    ds["observation_ratio"][:] = np.nan
    return CliffMap(ds)


def _as_written_before(path):
    """The same file as the writer before the full grid: the map's locations only, ids 1..L."""
    tree = ET.parse(path)
    locations = tree.getroot().find("locations")
    for filler in locations.findall("location[@filler='true']"):
        locations.remove(filler)
    for i, location in enumerate(locations):
        location.find("id").text = str(i + 1)
    tree.write(path)
    return path


def _assert_same_map(read: ros.Read, cmap: CliffMap) -> None:
    """Every location of ``cmap`` is where the reader looks for it, with its mixture and p."""
    found = set()
    for i in range(cmap.n_locations):
        loc = read.at_xy(float(cmap.x[i]), float(cmap.y[i]))
        found.add(loc.id)
        assert loc.position == (float(cmap.x[i]), float(cmap.y[i]))
        assert read.at_id(loc.id) is loc
        weights, means, covs = cmap.mixture(i)
        assert [d.P for d in loc.distributions] == weights.tolist()
        assert [list(d.mean) for d in loc.distributions] == means.tolist()
        assert [list(d.cov) for d in loc.distributions] == covs.reshape(-1, 4).tolist()
        p = float(cmap.dataset["motion_probability"][i])
        assert loc.p == (1.0 if np.isnan(p) else p)
    empty = [loc for loc in read.locations if loc.id not in found]
    assert len(empty) == read.rows * read.columns - cmap.n_locations
    assert all(not loc.distributions and loc.p == 1.0 and loc.q == 1.0 for loc in empty)


@pytest.mark.parametrize("version", ros.VERSIONS)
@pytest.mark.parametrize("which", ["full", "sparse-imported", "nan-p", "sparse-nan-p"])
def test_every_reader_organises_our_xml(which, version, tmp_path):
    cmap = {
        "full": _full_map,
        "sparse-imported": lambda: _sparse_imported(tmp_path),
        "nan-p": lambda: _nan_p(_full_map()),
        "sparse-nan-p": lambda: _nan_p(_sparse_imported(tmp_path)),
    }[which]()
    read = ros.check(write_xml(cmap, tmp_path / "map.xml"), version)
    assert (read.columns, read.rows) == (5, 3)
    assert read.resolution == 0.5
    _assert_same_map(read, cmap)


def test_the_sparse_map_really_is_sparse(tmp_path):
    cmap = _sparse_imported(tmp_path)
    assert cmap.n_locations == 10 < 15
    root = ET.parse(write_xml(cmap, tmp_path / "map.xml")).getroot()
    assert len(root.findall("locations/location")) == 15
    assert len(root.findall("locations/location[@filler='true']")) == 5
    back = read_xml(tmp_path / "map.xml")  # ours skips the fillers
    assert back.n_locations == 10
    assert back.dataset.attrs["filler_locations"] == 5
    assert np.array_equal(back.x, cmap.x)
    assert np.array_equal(back.y, cmap.y)


@pytest.mark.parametrize("version", ros.VERSIONS)
def test_checker_rejects_a_sparse_map_written_the_old_way(version, tmp_path):
    path = _as_written_before(write_xml(_sparse_imported(tmp_path), tmp_path / "map.xml"))
    with pytest.raises(ros.RuleViolation, match="thought it was 15, but it was 10"):
        ros.check(path, version)
    if version == "current":  # what the issue saw: organised, with holes at (0, 0)
        read = ros.read(path, version)
        assert read.organized
        holes = [loc for loc in read.locations if loc.id == 0]
        assert len(holes) == 5
        assert all(loc.position == (0.0, 0.0) for loc in holes)


def test_checker_rejects_empty_p_as_the_2019_reader_did(tmp_path):
    path = write_xml(_full_map(), tmp_path / "map.xml")
    tree = ET.parse(path)
    tree.getroot().find("locations/location/p").text = ""  # the old writer's <p />
    tree.write(path)
    with pytest.raises(ros.ReaderError, match='type "d" failed'):
        ros.check(path, "2019-03")
    for version in ("2019-11", "current"):
        with pytest.raises(ros.RuleViolation, match="exception trying to get 'p'"):
            ros.check(path, version)


def test_checker_rejects_ids_out_of_grid_order(tmp_path):
    path = write_xml(_full_map(), tmp_path / "map.xml")
    tree = ET.parse(path)
    ids = tree.getroot().findall("locations/location/id")
    ids[0].text, ids[1].text = ids[1].text, ids[0].text
    tree.write(path)
    with pytest.raises(ros.RuleViolation, match=r"atId\(2\) is another location"):
        ros.check(path)


def test_stations_in_one_cell_are_written_as_they_are_with_a_warning(tmp_path):
    cmap = CliffMap.from_components(
        [0.0, 0.1, 1.0],
        [0.0, 0.0, 0.0],
        [[1.0]] * 3,
        [[[0.5, 1.0]]] * 3,
        [[np.diag([0.1, 0.1])]] * 3,
        [0.5] * 3,
        [1.0] * 3,
        attrs={"step": 0.5},
    )
    with pytest.warns(UserWarning, match="two locations fall into one cell"):
        path = write_xml(cmap, tmp_path / "map.xml")
    root = ET.parse(path).getroot()
    assert root.get("grid") == "none"
    assert len(root.findall("locations/location")) == 3
    assert read_xml(path).n_locations == 3


@pytest.mark.parametrize("version", ros.VERSIONS)
def test_a_station_map_gets_a_step_with_a_cell_per_station(version, tmp_path):
    rng = np.random.default_rng(5)  # 12 anemometers, roughly every 0.66 m, not on a lattice
    gx, gy = np.meshgrid(np.arange(4) * 0.66, np.arange(3) * 0.66)
    x, y = gx.ravel() + rng.uniform(-0.08, 0.08, 12), gy.ravel() + rng.uniform(-0.08, 0.08, 12)
    cmap = CliffMap.from_components(
        x,
        y,
        [[1.0]] * 12,
        [[[0.5, 1.0]]] * 12,
        [[np.diag([0.1, 0.1])]] * 12,
        [0.5] * 12,
        [1.0] * 12,
        attrs={"radius": 0.5},
    )
    path = write_xml(cmap, tmp_path / "map.xml")
    step = ET.parse(path).getroot().find("parameters/step")
    assert step.get("assumed") == "true"
    assert 0.3 < float(step.text) < 0.7
    read = ros.check(path, version)
    for i in range(12):
        assert read.at_xy(x[i], y[i]).position == (x[i], y[i])
