"""Hostile files and extreme values (issue 13): bounded memory, one-line errors, no data lost.

Each class of the issue has its tests here; the last part is the contract fuzz
test: seeded mutations of small real files, read by every reader and every map
format, end in success or in exit 2 with one line naming the file, never a
traceback.
"""

from __future__ import annotations

import errno
import gzip
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import threading

import h5py
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cliffmap import build_map, datasets, limits, load
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError, MapFormatError
from cliffmap.io import read
from cliffmap.io.ingest import ingest
from cliffmap.io.maps.dispatch import read_map
from cliffmap.io.observations import text
from cliffmap.io.store import METADATA, ObservationStore
from cliffmap.occupancy import OccupancyGrid
from conftest import mutants, one_line_error, succeeds_or_names


@pytest.fixture
def runner():
    return CliRunner()


# ------------------------------------------------ 1. size bombs, bounded memory
def test_a_gzip_expanding_past_the_cap_is_refused_while_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(limits, "MAX_INPUT_BYTES", 2**20)
    bomb = tmp_path / "blank.csv.gz"
    bomb.write_bytes(gzip.compress(b"\n" * (8 * 2**20)))
    with pytest.raises(InputError, match=r"blank.csv.gz: more than 1 MiB of text"):
        read(bomb, format="atc")


def test_one_huge_line_is_refused_naming_its_row(tmp_path):
    huge = tmp_path / "line.csv"
    huge.write_bytes(b"1,2,3,4,5,6\n" + b"1" * (limits.MAX_LINE_BYTES + 10))
    with pytest.raises(InputError, match=r"line.csv, row 2: line longer than 8 MiB"):
        read(huge, format="atc")
    with pytest.raises(InputError, match=r"line.csv, row 2: line longer"), huge.open("rb") as f:
        list(text.read_lines(f, huge))


def _declaring(path, n):
    """An HDF5 file claiming to be a map with ``n`` locations, none of them stored."""
    with h5py.File(path, "w") as f:
        f.attrs.update(format="cliffmap", format_version=1)
        for name in ("x", "y", "n_components", "weight"):
            f.create_dataset(name, shape=(n,), dtype="f8", chunks=(2**16,))
    return path


def test_a_map_declaring_2e8_locations_is_refused_before_reading_arrays(tmp_path, runner):
    bomb = _declaring(tmp_path / "bomb.nc", 2 * 10**8)
    assert bomb.stat().st_size < 100_000
    with pytest.raises(MapFormatError, match=r"bomb.nc: its arrays would take 6,104 MiB"):
        load(bomb)
    one_line_error(runner.invoke(cli, ["info", str(bomb)]), "bomb.nc", "more than a map")


@pytest.mark.parametrize("suffix", [".xml", ".csv"])
def test_a_text_map_over_the_cap_is_refused_before_it_is_read(tmp_path, runner, monkeypatch, suffix):
    """XML and CSV maps take ~14x their size once parsed: the size is checked first."""
    monkeypatch.setattr(limits, "MAX_MAP_TEXT_BYTES", 2**20)
    big = tmp_path / f"big{suffix}"
    big.write_bytes(b" " * (2**20 + 1))
    with pytest.raises(MapFormatError, match=rf"big\{suffix}: 1,048,577 bytes, more than the 1 MiB a text"):
        read_map(big)
    one_line_error(runner.invoke(cli, ["info", str(big)]), f"big{suffix}", "a text map may have")


def _occupancy(folder, image, header):
    (folder / image).write_bytes(header + bytes(1000))
    yaml_file = folder / "map.yaml"
    yaml_file.write_text(f"image: {image}\nresolution: 0.05\norigin: [0, 0, 0]\n")
    return yaml_file


@pytest.mark.parametrize(
    ("header", "case"),
    [(b"P5\n100000 100000\n255\n", "Pillow's bomb"), (b"P5\n12000 9000\n255\n", "our cap")],
)
def test_an_occupancy_image_declaring_too_many_pixels_is_refused_before_decoding(
    tmp_path, header, case
):
    yaml_file = _occupancy(tmp_path, "big.pgm", header)
    with pytest.raises(InputError, match=r"map.yaml: key 'image': .*big.pgm has more than 100,000"):
        OccupancyGrid.from_yaml(yaml_file)


def test_a_yaml_alias_bomb_is_refused(tmp_path):
    levels = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for name, below in zip("bcdefghi", "abcdefgh", strict=True):
        levels.append(f"{name}: &{name} [{', '.join([f'*{below}'] * 9)}]")
    bomb = tmp_path / "laughs.yaml"
    bomb.write_text("\n".join([*levels, "image: m.pgm", "resolution: 0.05", "origin: *i"]))
    with pytest.raises(InputError, match=r"laughs.yaml, row 2, column 8: .*aliases are refused"):
        OccupancyGrid.from_yaml(bomb)


# ------------------------------------------------ 8. messages of one line
def test_an_hdf5_file_that_is_not_a_map_is_one_line(tmp_path, runner):
    plain = tmp_path / "plain.h5"
    with h5py.File(plain, "w") as f:
        f["a"] = np.arange(10)
    one_line_error(runner.invoke(cli, ["info", str(plain)]), "plain.h5", "not a cliffmap file")


# ------------------------------------------------ 2. extents that explode the grid
def _atc(path, rows):
    path.write_text("".join(f"{t},{p},{x},{y},1.0,0.5\n" for t, p, x, y in rows))
    return path


def test_groups_1400_m_apart_at_half_a_metre_are_refused_before_allocating(tmp_path, runner):
    rows = [(1351038020 + k, g, g * 1400 + k * 0.01, g * 1400.0) for g in (0, 1) for k in range(50)]
    far = _atc(tmp_path / "far.csv", rows)
    out = tmp_path / "m.nc"
    result = runner.invoke(cli, ["build", str(far), "--format", "atc", "-q", "-o", str(out)])
    one_line_error(result, "7.85e+06 locations", "more than 2,000,000", "--bounds", "--step")
    assert not out.exists()
    result = runner.invoke(
        cli,
        [
            "build",
            str(far),
            "--format",
            "atc",
            "-q",
            "--max-locations",
            "100",
            "--step",
            "20",
            "-o",
            str(out),
        ],
    )
    one_line_error(result, "more than 100")
    with pytest.raises(InputError, match="more than 10"):
        build_map(read(far, format="atc"), step=100.0, max_locations=10)


@pytest.mark.parametrize(
    ("row", "column", "value"), [(5, "x", "1e+308"), (7, "y", "-1e+308"), (3, "time", "1e+19")]
)
def test_coordinates_and_times_near_the_float_limits_name_file_row_and_column(
    tmp_path, runner, row, column, value
):
    rows = [[str(1351038020 + k), "1", str(k * 0.1), "1.0"] for k in range(20)]
    rows[row - 1][{"time": 0, "x": 2, "y": 3}[column]] = value
    bad = _atc(tmp_path / "far.csv", rows)
    result = runner.invoke(cli, ["build", str(bad), "--format", "atc", "-q", "-o", "m.nc"])
    one_line_error(result, f"far.csv, row {row}, column {column}: {value}", "beyond")


def test_bounds_overflowing_to_infinity_are_one_line(tmp_path, runner):
    atc = _atc(tmp_path / "a.csv", [(1351038020 + k, 1, k * 0.1, 1.0) for k in range(20)])
    args = ["build", str(atc), "--format", "atc", "-q", "-o", str(tmp_path / "m.nc")]
    result = runner.invoke(cli, [*args, "--bounds", "-1e308,1e308,0,1"])
    one_line_error(result, "inf locations")


def test_distinct_time_bins_do_not_overflow(rng):
    from cliffmap.grid import _distinct_bins

    loc = np.array([0, 0, 1, 1999999])
    bins = np.array([5, 2**60, 5, 5])
    np.testing.assert_array_equal(_distinct_bins(loc, bins, 2_000_000)[[0, 1, 1999999]], [2, 1, 1])


# ------------------------------------------------ 6. files: ingest, stores
@pytest.fixture
def store(tmp_path):
    return ingest([datasets.example_path()], tmp_path / "store")


def test_ingest_leaves_no_scratch_file(tmp_path):
    atc = tmp_path / "atc.csv"
    atc.write_text("".join(f"{1351038020 + i},7,{i * 0.1:.1f},1.0,1.0,0.5\n" for i in range(50)))
    ingest([atc], tmp_path / "store", chunk_rows=20)
    found = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()}
    cells = {name for name in found if name.startswith("store/cells/")}
    assert cells and all(name.endswith(".parquet") for name in cells)
    assert found - cells == {"atc.csv", f"store/{METADATA}"}


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_damaged_store_cell_is_one_line_naming_it(store, tmp_path, runner, damage):
    cell = sorted((store.path / "cells").iterdir())[0]
    data = cell.read_bytes()
    cell.write_bytes(b"\x00garbage" * 100 if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(InputError, match=f"{cell.name}: corrupt or truncated store cell"):
        store.read()
    result = runner.invoke(cli, ["build", str(store.path), "-q", "-o", str(tmp_path / "m.nc")])
    one_line_error(result, cell.name, "corrupt or truncated")


@pytest.mark.parametrize("key", ["extent", "cells", "period", "sessions"])
def test_store_metadata_missing_a_key_is_refused_on_opening(store, key):
    metadata = json.loads((store.path / METADATA).read_text())
    del metadata[key]
    (store.path / METADATA).write_text(json.dumps(metadata))
    with pytest.raises(InputError, match=f"key '{key}' missing"):
        ObservationStore.open(store.path)


def _obs(rng, n=2000):
    frame = pd.DataFrame(
        {
            "time": np.sort(rng.uniform(0, 600, n)),
            "x": rng.uniform(0, 6, n),
            "y": rng.uniform(0, 4, n),
            "theta": rng.uniform(0, 2 * np.pi, n),
            "speed": np.abs(rng.normal(1.0, 0.2, n)),
        }
    )
    frame.attrs.update(sensor="fixed", period=0.1)
    return frame


def test_a_tampered_checkpoint_tile_is_refused_by_resume(rng, tmp_path):
    obs = _obs(rng)
    build_map(obs, step=1.0, radius=1.0, checkpoint=tmp_path / "ck")
    tile = sorted((tmp_path / "ck").glob("tile-*.npz"))[0]
    with np.load(tile, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    assert arrays["means"].size
    arrays["means"][0, 1] += 0.25  # a plausible speed, not the fitted one
    with tile.open("wb") as handle:
        np.savez(handle, allow_pickle=False, **arrays)
    with pytest.raises(InputError, match=f"{tile.name}: this checkpoint tile does not match"):
        build_map(obs, step=1.0, radius=1.0, checkpoint=tmp_path / "ck", resume=True)


def test_a_full_disk_during_save_is_one_line_and_keeps_the_earlier_map(
    tmp_path, runner, monkeypatch
):
    import h5netcdf

    from cliffmap.io.maps import netcdf

    small = tmp_path / "obs.csv"
    small.write_text("".join(f"{1351038020 + k},7,{k * 0.1:.1f},1.0,1.0,0.5\n" for k in range(30)))
    out = tmp_path / "map.nc"
    out.write_bytes(b"the earlier map")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(h5netcdf.Group, "create_variable", full)
    args = ["build", str(small), "--format", "atc", "-q", "-o", str(out)]
    one_line_error(runner.invoke(cli, args), "map.nc: cannot write the file (No space left")
    assert out.read_bytes() == b"the earlier map"
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [".map.nc.checkpoint", "map.nc", "obs.csv"]  # the fits kept for --resume
    monkeypatch.undo()
    monkeypatch.setattr(netcdf.shutil, "disk_usage", lambda _: shutil._ntuple_diskusage(1, 1, 0))
    one_line_error(runner.invoke(cli, args), "map.nc: cannot write the file (no space left")
    assert sorted(p.name for p in tmp_path.iterdir()) == left
    assert out.read_bytes() == b"the earlier map"


# ------------------------------------------------ 7. environment and services
def test_kernels_compile_where_the_package_folder_is_not_writable(monkeypatch, capsys):
    """Numba finds no cache locator (a read-only install): a temporary-folder cache, said once."""
    import numba
    from numba.core import caching

    from cliffmap.fit import _jit

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [caching.UserProvidedCacheLocator])
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(_jit, "_said", [])
    with pytest.raises(RuntimeError, match="no locator available"):
        numba.njit(cache=True)(lambda a: a + 1)
    first = _jit.njit()(lambda a: a + 1)
    second = _jit.njit(parallel=False)(lambda a: a * 2)
    assert (first(1), second(2)) == (2, 4)
    said = capsys.readouterr().err.splitlines()
    assert len(said) == 1
    assert said[0].startswith("cliffmap: note: the package folder is not writable")
    monkeypatch.setattr(_jit, "_fallback_folder", lambda: None)
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(_jit, "_said", [])
    assert _jit.njit()(lambda a: a - 1)(1) == 0
    assert "compiled again in every process" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("address", "said"),
    [
        ("localhost", "with a port"),
        ("tcp://10.0.0.1", "with a port"),
        ("http://localhost:8787", "http:// is not a Dask protocol"),
        ("localhost:99999", "with a port"),
    ],
)
def test_a_bad_scheduler_address_is_refused_before_reading_inputs(tmp_path, runner, address, said):
    args = ["build", str(tmp_path / "absent.csv"), "--scheduler", address, "-o", "m.nc"]
    one_line_error(runner.invoke(cli, args), said)


def test_a_scheduler_answering_garbage_is_one_line(tmp_path, runner):
    pytest.importorskip("distributed")
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def answer():
        connection, _ = server.accept()
        with connection:
            connection.sendall(b"\xff" * 64 + b"HTTP/1.1 200 OK\r\n\r\n" * 10)

    threading.Thread(target=answer, daemon=True).start()
    atc = _atc(tmp_path / "a.csv", [(1351038020 + k, 1, k * 0.1, 1.0) for k in range(20)])
    args = ["build", str(atc), "--format", "atc", "-q", "--scheduler", f"127.0.0.1:{port}"]
    one_line_error(runner.invoke(cli, [*args, "-o", str(tmp_path / "m.nc")]), "cannot reach")
    server.close()


@pytest.mark.slow
def test_a_scheduler_that_never_answers_is_one_line_after_the_timeout(tmp_path, runner, monkeypatch):
    """It accepts the connection and stays silent: Client's own timeout would wait for ever."""
    pytest.importorskip("distributed")
    from cliffmap.build import distributed

    monkeypatch.setattr(distributed, "CONNECT_TIMEOUT", 1)
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    atc = _atc(tmp_path / "a.csv", [(1351038020 + k, 1, k * 0.1, 1.0) for k in range(20)])
    args = ["build", str(atc), "--format", "atc", "-q", "--scheduler", f"127.0.0.1:{port}"]
    done = runner.invoke(cli, [*args, "-o", str(tmp_path / "m.nc")])
    one_line_error(done, "cannot reach", "no answer within 1 s")
    assert not (tmp_path / "m.nc").exists()
    for connection, _ in held:
        connection.close()
    server.close()


# ------------------------------------------------ the contract, fuzzed
def _head(path, lines=60):
    with open(path, "rb") as f:
        return b"".join(f.readline() for _ in range(lines))


_SAMPLES = {  # format: (folder file, lines kept)
    "atc": ("atc-20121024-1hz/split_data_random/atc-1024-10_test.csv", 60),
    "thor": ("thor-cliff-lhmp/trajectories/thor1_exp-1-run-2.csv", 60),
    "thor-magni": ("thor-magni-sc1/A.csv", 60),
    "eth-ucy": ("eth-ucy/ETH/seq_eth/obsmat.txt", 60),
    "station": ("wind-wada2010/air.csv", 60),
    "edinburgh": ("edinburgh-forum/tracks.25Aug.txt", 30),
}


@pytest.mark.parametrize("fmt", sorted(_SAMPLES))
def test_fuzzed_observation_files_succeed_or_name_the_file(tmp_path, fmt):
    from conftest import data_path

    folder_file, lines = _SAMPLES[fmt]
    sample = _head(data_path(*folder_file.split("/")), lines)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for k, mutant in enumerate(mutants(sample, seed=sum(fmt.encode()), count=25)):
        path = tmp_path / f"mutant{k}.txt"
        path.write_bytes(mutant)
        succeeds_or_names(lambda: read(path, format=fmt), path)
        succeeds_or_names(lambda: read(path), path)
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 512 * 1024


@pytest.mark.parametrize(
    "reference",
    ["thor-cliff-lhmp/reference_cliffmaps/thor1_cliff.csv", "xml"],
)
def test_fuzzed_map_files_succeed_or_name_the_file(tmp_path, reference):
    from cliffmap.io.maps.dispatch import read_map
    from cliffmap.io.maps.xml import write_xml
    from conftest import data_path

    if reference == "xml":
        built = build_map(read(datasets.example_path()).iloc[:3000], step=2.0, radius=2.0)
        sample, suffix = write_xml(built, tmp_path / "map.xml").read_bytes(), ".xml"
    else:
        sample, suffix = _head(data_path(*reference.split("/")), 80), ".csv"
    for k, mutant in enumerate(mutants(sample, seed=7, count=25)):
        path = tmp_path / f"mutant{k}{suffix}"
        path.write_bytes(mutant)
        succeeds_or_names(lambda: read_map(path), path)


@pytest.mark.slow
def test_fuzzed_netcdf_maps_through_the_command_line(tmp_path):
    """HDF5 may crash on a corrupt file: each mutant in its own process, the contract on exit."""
    built = build_map(read(datasets.example_path()).iloc[:3000], step=2.0, radius=2.0)
    built.save(tmp_path / "map.nc")
    sample = (tmp_path / "map.nc").read_bytes()
    for k, mutant in enumerate(mutants(sample, seed=3, count=8)):
        path = tmp_path / f"mutant{k}.nc"
        path.write_bytes(mutant)
        done = subprocess.run(
            [sys.executable, "-m", "cliffmap", "info", str(path)], capture_output=True, text=True
        )
        assert done.returncode in (0, 2), done.stderr
        if done.returncode == 2:
            lines = done.stderr.strip().splitlines()
            assert len(lines) == 1 and str(path) in lines[0], done.stderr
