"""Interrupted builds, resuming, determinism, big and degenerate locations, no code from data."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cliffmap import SWGMM, build_map, datasets
from cliffmap.build import driver as build_module
from cliffmap.build.checkpoint import checkpoint_dir

SRC = Path(__file__).resolve().parents[1] / "src" / "cliffmap"


def _observations(rng, n=6000):
    theta = np.where(rng.random(n) < 0.5, 0.5, 3.5) + rng.normal(0, 0.2, n)
    frame = pd.DataFrame(
        {
            "time": np.sort(rng.uniform(0, 600, n)),
            "x": rng.uniform(0, 6, n),
            "y": rng.uniform(0, 4, n),
            "theta": theta % (2 * np.pi),
            "speed": np.abs(rng.normal(1.0, 0.2, n)),
        }
    )
    frame.attrs.update(sensor="fixed", period=0.1)
    return frame


@pytest.mark.slow
def test_resumed_build_fits_only_the_missing_tiles_and_gives_the_same_map(
    rng, tmp_path, monkeypatch
):
    obs = _observations(rng)
    fresh = build_map(obs, step=0.5, radius=0.5)
    calls = []
    real = build_module._fit_tiles

    def interrupted(tiles, params):  # a batch of tiles
        calls.append(len(tiles))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(tiles, params)

    monkeypatch.setattr(build_module, "_fit_tiles", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_map(obs, step=0.5, radius=0.5, checkpoint=tmp_path / "ck")
    saved = calls[0] + calls[1]
    assert len(list((tmp_path / "ck").glob("tile-*.npz"))) == saved
    counting = []
    monkeypatch.setattr(
        build_module,
        "_fit_tiles",
        lambda tiles, p: counting.append(sum(map(len, tiles))) or real(tiles, p),
    )
    resumed = build_map(obs, step=0.5, radius=0.5, checkpoint=tmp_path / "ck", resume=True)
    assert resumed.equals(fresh)
    n_fitted = int((fresh.dataset["n_components"] > 0).sum())
    assert sum(counting) == n_fitted - saved * build_module.TILE


def test_resume_refuses_a_checkpoint_of_another_build(rng, tmp_path):
    obs = _observations(rng, 2000)
    build_map(obs, step=1.0, radius=1.0, checkpoint=tmp_path / "ck")
    with pytest.raises(Exception, match="different build"):
        build_map(obs, step=1.0, radius=0.7, checkpoint=tmp_path / "ck", resume=True)


@pytest.mark.slow
def test_same_inputs_give_byte_identical_files_for_any_jobs(rng, tmp_path):
    obs = _observations(rng, 3000)
    paths = []
    for jobs in (1, 2, 1):
        path = tmp_path / f"map-{len(paths)}.nc"
        build_map(obs, step=1.0, radius=1.0, jobs=jobs).save(path)
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes() == paths[2].read_bytes()


def _cli(*args):
    return [sys.executable, "-m", "cliffmap", *map(str, args)]


def _start_build(out, *extra):
    example = datasets.example_path()
    return subprocess.Popen(
        _cli("build", example, "--bounds", "2,9,0,7", "-q", "-o", out, *extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_tiles(out, count, process, limit=120.0):
    start = time.monotonic()
    while time.monotonic() - start < limit and process.poll() is None:
        if len(list(checkpoint_dir(out).glob("tile-*.npz"))) >= count:
            return
        time.sleep(0.05)
    raise AssertionError("the build finished or stalled before writing tiles")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_an_interrupted_build_keeps_the_old_map_and_resumes_identically(tmp_path, sig):
    out = tmp_path / "map.nc"
    out.write_bytes(b"the previous map")
    process = _start_build(out)
    _wait_for_tiles(out, 2, process)
    process.send_signal(sig)
    _, err = process.communicate(timeout=60)
    assert out.read_bytes() == b"the previous map"
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".checkpoint")] == ["map.nc"]
    if sig == signal.SIGINT:
        assert process.returncode == 130
        assert "Traceback" not in err
        assert "interrupted" in err

    args = ("build", datasets.example_path(), "--bounds", "2,9,0,7", "-q")
    resumed = subprocess.run(_cli(*args, "--resume", "-o", out), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert not checkpoint_dir(out).exists()
    fresh = tmp_path / "fresh.nc"
    done = subprocess.run(_cli(*args, "-o", fresh), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == fresh.read_bytes()


@pytest.mark.slow
def test_a_million_observations_in_one_location(rng):
    n = 500_000
    X = np.vstack(
        [
            np.column_stack([rng.normal(0.3, 0.3, n), rng.normal(1.0, 0.2, n)]),
            np.column_stack([rng.normal(3.0, 0.5, n), rng.normal(1.3, 0.3, n)]),
        ]
    )
    X[:, 0] %= 2 * np.pi
    X[:, 1] = np.abs(X[:, 1])  # speeds: a handful of draws fall below 0
    start = time.perf_counter()
    model = SWGMM().fit(X)
    assert time.perf_counter() - start < 60
    assert model.n_flows_ == 2
    order = np.argsort(model.means_[:2, 0])
    np.testing.assert_allclose(model.means_[order], [[0.3, 1.0], [3.0, 1.3]], atol=0.01)
    # EM sees every 50th (20 000): its prior is negligible there, ν = (15/20000)^3
    np.testing.assert_allclose(
        model.covariances_[order][:, [0, 1], [0, 1]], [[0.09, 0.04], [0.25, 0.09]], rtol=0.1
    )


def test_one_and_two_observations(rng):
    obs = _observations(rng, 1)
    m = build_map(obs, step=1.0, radius=1.0)
    assert int(m.dataset["n_components"].sum()) == 0  # counted, not fitted
    assert int(m.dataset["n_observations"].sum()) >= 1
    model = SWGMM().fit([[1.0, 1.0], [1.0, 1.0]])
    assert model.n_flows_ == 1
    assert np.all(np.isfinite(model.covariances_))


def test_no_code_runs_from_data():
    """No pickle, eval or exec on any load path (xarray's netCDF, expat XML, npz without pickle)."""
    forbidden = re.compile(
        r"import (c?pickle|marshal|shelve)|pickle\.loads?\(|\beval\(|\bexec\(|"
        r"allow_pickle\s*=\s*True|yaml\.load\(|read_pickle\("
    )
    offenders = [
        f"{path.relative_to(SRC)}:{n}"
        for path in SRC.rglob("*.py")
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if forbidden.search(line)
        and "allow_pickle=False" not in line
        and not line.lstrip().startswith("#")
    ]
    assert offenders == []


@pytest.mark.parametrize("ids", [np.arange(6), np.array(list("abcdef"), dtype=object)])
def test_the_build_fingerprint_follows_every_track_id(ids):
    from cliffmap.build.checkpoint import fingerprint

    X, w = np.ones((6, 2)), np.ones(6)
    key = fingerprint([X], [ids], [w], {"method": "shrinkage"}, 4)
    assert fingerprint([X], [ids.copy()], [w], {"method": "shrinkage"}, 4) == key
    other = ids.copy()
    other[3] = ids[4]
    assert fingerprint([X], [other], [w], {"method": "shrinkage"}, 4) != key
    assert fingerprint([X], [None], [w], {"method": "shrinkage"}, 4) != key
