"""What the command line shows while it works, with the progress display on (the default,
no -q): `update`'s stages, each time-of-day window's bar by its label, a Dask build's quiet
shutdown, and what Ctrl-C leaves behind."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from cliffmap.build.checkpoint import checkpoint_dir
from cliffmap.cli.commands import cli
from flows import two_flows_csv

CSV = ["--format", "csv", "--option", "vx=vx", "--option", "vy=vy"]


@pytest.fixture(scope="module")
def flows(tmp_path_factory):
    """Two crossing flows on a 4 x 3 m floor over 300 s, as a generic CSV."""
    return two_flows_csv(tmp_path_factory.mktemp("progress") / "flows.csv")


def _cliffmap(*args, cwd):
    """``python -m cliffmap ARGS`` as a user runs it, bars redrawn at every update."""
    env = {**os.environ, "TQDM_MININTERVAL": "0"}
    return subprocess.run(
        [sys.executable, "-m", "cliffmap", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
    )


@pytest.mark.slow
def test_update_shows_its_stages(flows, tmp_path):
    old = tmp_path / "m.nc"
    built = _cliffmap("build", flows, *CSV, "--step", "1", "--radius", "1", "-q", "-o", old,
                      cwd=tmp_path)  # fmt: skip
    assert built.returncode == 0, built.stderr
    done = _cliffmap("update", old, flows, *CSV, "--decay", "0.5", "-o", "u.nc", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "updating" in done.stderr
    for stage in ("associating", "new components", "EM", "statistics"):
        assert stage in done.stderr, done.stderr
    assert "4/4" in done.stderr  # the bar reached its end
    assert (tmp_path / "u.nc").is_file()
    quiet = _cliffmap("update", old, flows, *CSV, "-q", "-o", "q.nc", cwd=tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    assert "updating" not in quiet.stderr
    assert quiet.stderr.strip().splitlines()[-1].startswith("q.nc: ")


@pytest.mark.slow
def test_each_window_bar_is_labelled_with_its_window(flows, tmp_path):
    done = _cliffmap("build", flows, *CSV, "--step", "1", "--radius", "1", "--window", "60",
                     "-o", "tod.nc", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    from cliffmap.use.temporal import TimeOfDayMaps

    labels = TimeOfDayMaps.load(tmp_path / "tod.nc").labels
    assert labels == ["00:00-00:01", "00:01-00:02", "00:02-00:03", "00:03-00:04", "00:04-00:05"]
    for k, label in enumerate(labels, start=1):
        assert f"fitting {label} ({k}/{len(labels)})" in done.stderr, done.stderr
    assert "fitting:" not in done.stderr  # no bar without its window


SLOW_EXIT = """
import time
from distributed.diagnostics.plugin import WorkerPlugin
from cliffmap.build.distributed import client_for

class SlowExit(WorkerPlugin):
    name = "slow-exit"
    def teardown(self, worker):  # a worker that takes 6 s to exit, as on a loaded machine
        time.sleep(6)

with client_for(None, 1) as client:
    client.register_plugin(SlowExit())
    assert client.submit(sum, [1, 2]).result() == 3
print("done")
"""


@pytest.mark.slow
def test_a_dask_build_closes_its_workers_without_killing_them():
    """Dask's own close gives a worker 4 s, then logs "Worker process still alive ... killing"."""
    pytest.importorskip("distributed")
    done = subprocess.run([sys.executable, "-c", SLOW_EXIT], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "done"
    assert "still alive" not in done.stderr
    assert "WARNING" not in done.stderr


@pytest.mark.slow
def test_a_dask_build_with_progress_prints_only_its_bar_and_summary(flows, tmp_path):
    pytest.importorskip("distributed")
    done = _cliffmap("build", flows, *CSV, "--step", "1", "--radius", "1", "--dask", "-j", "1",
                     "-o", "d.nc", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "tiles" in done.stderr
    assert "distributed" not in done.stderr
    assert "Traceback" not in done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.endswith(
        "d.nc: 20 locations, 20 with a distribution, 4.00 components per fitted location"
    )


@pytest.mark.slow
def test_ctrl_c_while_the_command_line_starts_is_one_line(flows, tmp_path):
    """SIGINT in the first tenths of a second (modules still loading): no traceback.

    Only the interpreter's own start, before the console script's first line
    of ours, may still end in a traceback; none may come from the package.
    """
    import signal
    import time

    script = os.path.join(os.path.dirname(sys.executable), "cliffmap")
    for delay in (0.03, 0.06, 0.1, 0.2, 0.4):
        started = subprocess.Popen(
            [script, "build", str(flows), *CSV, "--step", "1", "--radius", "1", "-o", "m.nc"],
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
        time.sleep(delay)
        started.send_signal(signal.SIGINT)
        err = started.communicate(timeout=60)[1]
        ours = [line for line in err.splitlines() if "/cliffmap/" in line and ".py" in line]
        assert not ours, f"at {delay} s: {err}"
        if "Traceback" not in err:
            assert started.returncode == 130, f"at {delay} s: {err}"
            assert err.strip().splitlines()[-1] == "cliffmap: interrupted; no output written"
        assert not (tmp_path / "m.nc").exists()


@pytest.mark.parametrize("interrupt_at", [1, 3])
def test_ctrl_c_during_a_build_says_what_resume_will_pick_up(
    flows, tmp_path, monkeypatch, interrupt_at
):
    from cliffmap.build import driver

    real, calls = driver._fit_tiles, []

    def fit_then_interrupt(tiles, params):  # one batch of tiles per call
        calls.append(len(tiles))
        if len(calls) == interrupt_at:
            raise KeyboardInterrupt
        return real(tiles, params)

    monkeypatch.setattr(driver, "_fit_tiles", fit_then_interrupt)
    out = tmp_path / "m.nc"
    args = ["build", str(flows), *CSV, "--step", "0.5", "--radius", "0.5", "-o", str(out)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 130
    assert "cliffmap: interrupted; no output written\n" in result.output
    assert not out.exists()
    kept = sum(calls[: interrupt_at - 1])  # tiles of the batches done
    if kept == 0:
        assert "--resume" not in result.output
        return
    tiles = len(list(checkpoint_dir(out).glob("tile-*.npz")))
    assert tiles == kept > 0
    assert (
        f"cliffmap: {tiles} finished tiles are kept in {checkpoint_dir(out)}; "
        "the same command with --resume fits only the rest\n"
    ) in result.output
    monkeypatch.setattr(driver, "_fit_tiles", real)
    resumed = CliRunner().invoke(cli, [*args, "--resume", "-q"])
    assert resumed.exit_code == 0, resumed.output
    assert out.is_file()
    assert not checkpoint_dir(out).exists()
