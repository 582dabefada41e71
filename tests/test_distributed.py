"""Tiled, streaming and Dask builds: the identical map to the build in memory."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from click.testing import CliRunner

from cliffmap import build_map
from cliffmap.build.driver import build_tiled, plan_for
from cliffmap.build.tiles import TableSource, split_tiles
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.grid import Grid
from cliffmap.io import read
from cliffmap.io.ingest import ingest
from cliffmap.observations import concatenate, validate

TWO_PI = 2 * np.pi


def _observations(rng, n=1500, sensor="fixed"):
    """Two crossing flows and some standing people over 12 m x 8 m, sampled at 0.5 s."""
    x = rng.uniform(0, 12, n)
    y = rng.uniform(0, 8, n)
    right = x + y > 10
    theta = np.where(right, rng.normal(0.3, 0.2, n), rng.normal(2.0, 0.3, n)) % TWO_PI
    speed = np.abs(rng.normal(1.2, 0.3, n))
    speed[rng.random(n) < 0.1] = 0.0
    frame = pd.DataFrame(
        {
            "time": np.round(rng.uniform(0, 600, n) / 0.5) * 0.5,
            "x": x,
            "y": y,
            "theta": theta,
            "speed": speed,
            "track_id": rng.integers(0, 200, n),
        },
        index=pd.Index(np.arange(1, n + 1), name="row"),
    )
    frame.attrs.update(sensor=sensor, period=0.5)
    return validate(frame)


def _identical(a, b):
    xr.testing.assert_identical(a.dataset, b.dataset)


@pytest.mark.parametrize(("sensor", "min_observations"), [("fixed", 5), ("stations", 10**6)])
@pytest.mark.slow
def test_every_tiling_gives_the_map_of_the_whole_table(rng, sensor, min_observations):
    """Overlapping locations (radius > step / 2): tiles need their halo."""
    obs = _observations(rng, sensor=sensor)
    whole = build_map(obs, step=1.0, radius=1.3, min_observations=min_observations)
    plan = plan_for(obs, step=1.0, radius=1.3, min_observations=min_observations)
    assert (whole.dataset["n_components"].to_numpy().max() >= 1) == (sensor == "fixed")
    for size in (1, 3, 100):
        _identical(build_tiled(plan, TableSource(obs), tile=size), whole)


@pytest.mark.slow
def test_points_and_a_wide_radius_tiled_in_two_processes(rng):
    """Arbitrary locations (k-d tree association) and a radius of many steps."""
    obs = _observations(rng)
    points = np.column_stack([rng.uniform(0, 12, 20), rng.uniform(0, 8, 20)])
    whole = build_map(obs, step=0.5, radius=1.6, locations=points)
    plan = plan_for(obs, step=0.5, radius=1.6, locations=points)
    _identical(build_tiled(plan, TableSource(obs), tile=2, jobs=2), whole)
    grid = build_map(obs, step=0.4, radius=1.7, min_observations=10**6)  # reach > 3 steps
    plan = plan_for(obs, step=0.4, radius=1.7, min_observations=10**6)
    _identical(build_tiled(plan, TableSource(obs), tile=5), grid)


def test_tiles_hold_every_location_once():
    regular = Grid.regular((0, 10, 0, 6), 0.5)
    points = Grid.points(np.arange(23.0), np.zeros(23))
    for grid in (regular, points):
        for size in (1, 3, 8, 50):
            tiles = split_tiles(grid, size)
            every = np.concatenate(tiles)
            np.testing.assert_array_equal(np.sort(every), np.arange(len(grid)))
            assert all(np.all(np.diff(t) > 0) for t in tiles)
    with pytest.raises(InputError, match="tile size"):
        split_tiles(regular, 0)


def _atc_like(path, rng, start):
    """An ATC 1 Hz file of :func:`_observations`, in time order."""
    obs = _observations(rng).sort_values("time", kind="stable")
    lines = [
        f"{start + t:.3f},{int(i)},{x:.3f},{y:.3f},{s:.3f},{(a + np.pi) % TWO_PI - np.pi:.3f}"
        for t, i, x, y, s, a in obs[["time", "track_id", "x", "y", "speed", "theta"]].to_numpy()
    ]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.fixture(scope="module")
def client():
    """A two-worker local Dask cluster (processes), closed after the module."""
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as dask_client,
    ):
        yield dask_client


@pytest.mark.slow
def test_a_store_on_a_local_cluster_gives_the_map_in_memory(tmp_path, rng, client):
    files = [_atc_like(tmp_path / "a.csv", rng, 1.35e9), _atc_like(tmp_path / "b.csv", rng, 0.0)]
    store = ingest(files, tmp_path / "store", chunk_rows=700, cell=3.0)
    whole = build_map(concatenate([read(f) for f in files]), step=1.0, radius=1.2)
    plan = plan_for(store, step=1.0, radius=1.2)
    _identical(build_tiled(plan, store, tile=3, client=client), whole)
    _identical(build_tiled(plan, store, tile=5), whole)  # streaming on this machine


@pytest.mark.slow
def test_cli_scheduler_and_store_give_the_same_file(tmp_path, rng, client):
    files = [_atc_like(tmp_path / "a.csv", rng, 1.35e9)]
    runner = CliRunner()
    store = str(tmp_path / "store")
    assert runner.invoke(cli, ["ingest", *files, "-o", store, "-q"]).exit_code == 0
    args = ["--step", "1", "--radius", "1", "-q", "-o"]
    maps = {
        "memory": [*files, *args, str(tmp_path / "memory.nc")],
        "store": [store, "-j", "2", *args, str(tmp_path / "store.nc")],
        "dask": [
            store,
            "--scheduler",
            client.scheduler.address,
            "--tile",
            "3",
            *args,
            str(tmp_path / "dask.nc"),
        ],
    }
    for name, command in maps.items():
        result = runner.invoke(cli, ["build", *command])
        assert result.exit_code == 0, (name, result.output)
    memory = (tmp_path / "memory.nc").read_bytes()
    assert (tmp_path / "store.nc").read_bytes() == memory
    assert (tmp_path / "dask.nc").read_bytes() == memory
    refused = runner.invoke(cli, ["build", store, "--resume", *args, str(tmp_path / "r.nc")])
    assert refused.exit_code == 2
    assert "--resume" in refused.output


@pytest.mark.slow
def test_cli_tiled_builds_with_the_progress_bar(tmp_path, rng, client, monkeypatch):
    """The default progress bar on (no -q), redrawn at every update as on a terminal.

    tqdm's ``update`` returns True when it redraws; the tiled build once took
    that for the tile (AttributeError: 'bool' object has no attribute ...).
    """
    monkeypatch.setenv("TQDM_MININTERVAL", "0")  # redraw at every update, however fast
    files = [_atc_like(tmp_path / "a.csv", rng, 1.35e9)]
    runner = CliRunner()
    store = str(tmp_path / "store")
    result = runner.invoke(cli, ["ingest", *files, "-o", store])
    assert result.exit_code == 0, result.output
    assert "ingesting" in result.stderr
    args = ["--step", "1", "--radius", "1", "-o"]
    assert runner.invoke(cli, ["build", *files, "-q", *args, str(tmp_path / "m.nc")]).exit_code == 0
    memory = (tmp_path / "m.nc").read_bytes()
    builds = {
        "store": [store],
        "store -j 2": [store, "-j", "2"],
        "scheduler": [store, "--scheduler", client.scheduler.address, "--tile", "3"],
        "table --tile": [*files, "--tile", "3"],
    }
    for name, inputs in builds.items():
        out = tmp_path / f"{name}.nc"
        result = runner.invoke(cli, ["build", *inputs, *args, str(out)])
        assert result.exit_code == 0, (name, result.output)
        assert "tiles" in result.stderr, name  # the bar was drawn
        assert out.read_bytes() == memory, name


@pytest.mark.slow
def test_atc_hours_on_a_cluster_equal_the_local_build(tmp_path, data_dir, client):
    folder = data_dir / "atc-20121024-1hz" / "split_data_random"
    files = [str(folder / f"atc-1024-{h}_{part}.csv") for h in (20,) for part in ("train", "test")]
    store = ingest(files, tmp_path / "store", chunk_rows=5000)
    local = build_map(concatenate([read(f) for f in files]), step=1.0, radius=1.0)
    distributed_map = build_tiled(plan_for(store, step=1.0, radius=1.0), store, client=client)
    _identical(distributed_map, local)
    assert int((local.dataset["n_components"] > 0).sum()) > 500


@pytest.mark.slow
def test_tiles_without_any_observation(tmp_path, rng):
    """Bounds far beyond the data, and points outside it: empty tiles, empty cells."""
    lines = [
        f"{1.35e9 + i:.3f},{i % 7},{rng.uniform(0, 3):.3f},{rng.uniform(0, 3):.3f},1.0,0.5"
        for i in range(300)
    ]
    (tmp_path / "a.csv").write_text("\n".join(lines) + "\n")
    store = ingest([tmp_path / "a.csv"], tmp_path / "store", cell=1.0)
    obs = read(tmp_path / "a.csv")
    points = np.array([[1.0, 1.0], [50.0, 50.0], [2.0, 2.5]])
    for where in ({"bounds": (-20, 20, -20, 20)}, {"locations": points}):
        whole = build_map(obs, step=1.0, radius=0.7, **where)
        _identical(build_tiled(plan_for(store, step=1.0, radius=0.7, **where), store), whole)
    with pytest.raises(InputError, match="no observation lies within"):
        build_tiled(plan_for(store, step=1.0, radius=0.7, locations=points[1:2]), store)
