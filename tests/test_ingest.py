"""Ingest: files to an observation store, the same table as reading them whole."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cliffmap import datasets
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.io import read
from cliffmap.io.ingest import StepMedian, ingest
from cliffmap.io.inputs import read_inputs
from cliffmap.io.store import ObservationStore, is_store
from cliffmap.observations import concatenate, estimate_period


def _atc_file(path, rng, n_tracks=40, steps=30, start=1351038020.0):
    """An ATC 1 Hz file: rows grouped by person, each person's rows in time order."""
    lines = []
    for person in range(n_tracks):
        t = start + rng.uniform(0, 50) + np.cumsum(rng.choice([0.969, 1.0, 1.024, 0.0], steps))
        x = rng.uniform(-20, 20) + np.cumsum(rng.normal(0, 0.5, steps))
        y = rng.uniform(-10, 10) + np.cumsum(rng.normal(0, 0.5, steps))
        speed = np.abs(rng.normal(1.0, 0.4, steps))
        speed[::11] = 0.0
        speed[5] = 42.0 if person == 3 else speed[5]  # a tracker glitch: dropped and counted
        angle = rng.uniform(-np.pi, np.pi, steps)
        for row in zip(t, x, y, speed, angle, strict=True):
            t_, x_, y_, s_, a_ = row
            lines.append(f"{t_:.3f},{9000 + person},{x_:.3f},{y_:.3f},{s_:.3f},{a_:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def atc_files(tmp_path, rng):
    return [
        _atc_file(tmp_path / "a.csv", rng),
        _atc_file(tmp_path / "b.csv", rng, n_tracks=25, start=1351041620.0),
    ]


@pytest.mark.slow
@pytest.mark.parametrize("chunk_rows", [97, 1000, 10**6])
def test_store_holds_the_table_read_inputs_makes(tmp_path, atc_files, chunk_rows):
    store = ingest(atc_files, tmp_path / "store", chunk_rows=chunk_rows, cell=4.0)
    whole = concatenate([read(p) for p in atc_files])
    back = store.read()
    pd.testing.assert_frame_equal(back.drop(columns="session"), whole)
    assert back.attrs == {k: whole.attrs[k] for k in back.attrs}
    assert store.metadata["period"] == whole.attrs["period"]
    t, x, y = (whole[c].to_numpy() for c in ("time", "x", "y"))
    assert store.span == (t.min(), t.max())
    assert store.extent == (x.min(), x.max(), y.min(), y.max())
    assert store.metadata["sessions"][0]["dropped"] == {"speeds above 10 m/s": 1}
    assert len(store.metadata["cells"]) > 10


@pytest.mark.slow
def test_reading_a_box_gives_exactly_the_rows_inside(tmp_path, atc_files):
    store = ingest(atc_files, tmp_path / "store", chunk_rows=300, cell=3.0)
    whole = store.read()
    box = (-4.0, 7.5, -2.0, 3.0)
    x, y = whole["x"].to_numpy(), whole["y"].to_numpy()
    inside = whole.loc[(x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])]
    pd.testing.assert_frame_equal(store.read(box), inside)
    assert 0 < len(inside) < len(whole)


@pytest.mark.slow
def test_a_whole_file_format_keeps_its_dithering(tmp_path):
    """Edinburgh velocities are differences with seeded dithering: read one file at a time."""
    path = str(datasets.example_path())
    common = {"dequantize": True, "random_state": 7}
    store = ingest([path], tmp_path / "store", options=[common], chunk_rows=50)
    whole = read_inputs((path,), "auto", **common)
    pd.testing.assert_frame_equal(store.read().drop(columns="session"), whole)
    assert store.attrs["dequantized"]
    assert store.attrs["period"] == whole.attrs["period"]


def test_step_median_is_estimate_period_over_any_chunks(rng):
    for n in (1, 2, 501, 800):  # odd and even numbers of steps
        tracks = rng.integers(0, 30, n)
        time = np.round(rng.uniform(0, 100, n), 1)
        order = np.lexsort((time, tracks))
        time, tracks = time[order], tracks[order]
        cuts = np.sort(rng.choice(np.arange(1, n + 1), min(n, 5), replace=False))
        median = StepMedian()
        for part in np.split(np.arange(n), cuts):
            median.add(time[part], tracks[part], "f", part + 1)
        assert median.median() == estimate_period(time, tracks)


def test_a_track_going_back_in_time_across_chunks_is_refused():
    median = StepMedian()
    median.add(np.array([5.0, 6.0]), np.array([1, 1]), "f.csv", np.array([1, 2]))
    with pytest.raises(InputError, match=r"f\.csv, row 9, column time: track 1 goes back"):
        median.add(np.array([7.0, 4.0]), np.array([2, 1]), "f.csv", np.array([8, 9]))


@pytest.mark.slow
def test_a_bad_line_is_reported_as_reading_the_file_would(tmp_path, atc_files):
    lines = atc_files[0].read_text().splitlines()
    lines[700] = lines[700].replace(",", ",x", 1)
    atc_files[0].write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as whole:
        read(atc_files[0])
    with pytest.raises(InputError) as chunked:
        ingest(atc_files, tmp_path / "store", chunk_rows=64)
    assert str(chunked.value) == str(whole.value)
    assert "row 701" in str(chunked.value)
    assert list(tmp_path.glob(".store*")) == []  # nothing half-written is left
    assert not (tmp_path / "store").exists()


@pytest.mark.slow
def test_an_interrupted_ingest_keeps_the_old_store(tmp_path, atc_files, monkeypatch):
    old = ingest(atc_files[:1], tmp_path / "store")
    import cliffmap.io.ingest as module

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "_metadata", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ingest(atc_files, tmp_path / "store")
    assert ObservationStore.open(tmp_path / "store").metadata == old.metadata
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.csv", "store"]


def test_cli_ingest(tmp_path, atc_files):
    runner = CliRunner()
    out = tmp_path / "store"
    result = runner.invoke(cli, ["ingest", *map(str, atc_files), "-o", str(out), "-q"])
    assert result.exit_code == 0, result.output
    assert is_store(out)
    assert "left out 1 speeds above 10 m/s" in result.output
    (tmp_path / "file").write_text("not a store")
    refused = runner.invoke(cli, ["ingest", str(atc_files[0]), "-o", str(tmp_path / "file")])
    assert refused.exit_code == 2
    assert "is not an observation store" in refused.output
    assert refused.output.count("\n") == 1


def test_a_gzipped_row_wise_file_in_chunks(tmp_path, atc_files):
    import gzip

    packed = tmp_path / "a.csv.gz"
    packed.write_bytes(gzip.compress(atc_files[0].read_bytes()))
    store = ingest([packed], tmp_path / "store", format="atc", chunk_rows=250)
    pd.testing.assert_frame_equal(store.read().drop(columns="session"), read(packed))
