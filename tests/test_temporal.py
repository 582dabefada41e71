"""Time-of-day maps (cliffmap.use.temporal) and the CLI of time: build --window, update."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from click.testing import CliRunner

import cliffmap
from cliffmap.cli.commands import cli
from cliffmap.errors import MapFormatError
from cliffmap.use import online
from cliffmap.use.temporal import TimeOfDayMaps, time_of_day
from conftest import one_line_error

TWO_PI = 2 * np.pi
MIDNIGHT = 1_351_004_400.0  # 2012-10-24 00:00 in Osaka (UTC+9), Unix epoch s
OSAKA = 9 * 3600.0


def flow(rng, n, theta, start, length=3000.0):
    """``n`` observations heading ``theta`` over [0, 2]², in [start, start + length) s."""
    return pd.DataFrame(
        {
            "time": np.sort(rng.uniform(start, start + length, n)),
            "x": rng.uniform(0, 2, n),
            "y": rng.uniform(0, 2, n),
            "theta": rng.normal(theta, 0.15, n) % TWO_PI,
            "speed": np.abs(rng.normal(1.0, 0.1, n)),
        }
    )


@pytest.fixture
def morning_evening(rng):
    """East-bound at 9 h, west-bound at 18 h local time (epoch times)."""
    return pd.concat(
        [flow(rng, 1500, 0.0, MIDNIGHT + 9 * 3600), flow(rng, 1500, np.pi, MIDNIGHT + 18 * 3600)],
        ignore_index=True,
    )


def build(frame, **kwargs):
    return TimeOfDayMaps.build(
        frame, 3600, utc_offset=OSAKA, step=1.0, radius=1.0, period=1.0, **kwargs
    )


def test_time_of_day_is_the_local_clock():
    np.testing.assert_allclose(
        time_of_day(MIDNIGHT + np.array([0, 3600.5, 86400 + 60]), OSAKA), [0, 3600.5, 60]
    )


def test_each_window_holds_its_own_flow(morning_evening):
    maps = build(morning_evening)
    np.testing.assert_array_equal(maps.window_starts, [9 * 3600, 18 * 3600])
    morning = maps.at(MIDNIGHT + 9.5 * 3600)
    evening = maps.at(MIDNIGHT + 86400 + 18.2 * 3600)  # the next day, same clock window
    assert abs(morning.dominant_flow(1.0, 1.0)[0]) < 0.05 or morning.dominant_flow(1, 1)[0] > 6.2
    assert abs(evening.dominant_flow(1.0, 1.0)[0] - np.pi) < 0.05
    # the window maps equal maps built from the window's observations alone
    alone = cliffmap.build_map(
        morning_evening.iloc[:1500], 1.0, 1.0, bounds=(0, 2, 0, 2), period=1.0
    )
    np.testing.assert_allclose(morning.dataset["weight"], alone.dataset["weight"])
    with pytest.raises(KeyError):
        maps.at(MIDNIGHT + 12 * 3600)


def test_logpdf_picks_the_window_of_each_time(morning_evening):
    maps = build(morning_evening)
    t = MIDNIGHT + np.array([9.5, 18.5, 12.0]) * 3600
    got = maps.logpdf(t, 1.0, 1.0, np.pi, 1.0)
    assert got[1] > 0 > got[0]
    assert np.isnan(got[2])
    np.testing.assert_allclose(got[1], maps.at(t[1]).logpdf(1.0, 1.0, np.pi, 1.0))


@pytest.mark.slow
def test_round_trip(morning_evening, tmp_path):
    maps = build(morning_evening)
    back = TimeOfDayMaps.load(maps.save(tmp_path / "tod.nc"))
    assert back.dataset.identical(maps.dataset)
    with pytest.raises(MapFormatError, match="time-of-day"):
        TimeOfDayMaps.load(maps.at(MIDNIGHT + 9.5 * 3600).save(tmp_path / "one.nc"))


def test_the_window_variables_have_units_and_names(morning_evening, tmp_path):
    """CF (issue 12 point 14): compliance-checker asked for long_name of both in a --window file."""
    back = TimeOfDayMaps.load(build(morning_evening).save(tmp_path / "tod.nc"))
    for name in ("window_start", "total_time"):
        assert back.dataset[name].attrs["units"] == "s"
        assert back.dataset[name].attrs["long_name"]


def write_atc(frame, path):
    """The 6-column 1 Hz ATC layout: time, person id, x, y, speed, motion angle."""
    table = frame.assign(person=np.arange(len(frame)) // 10)
    table[["time", "person", "x", "y", "speed", "theta"]].to_csv(path, index=False, header=False)
    return str(path)


@pytest.mark.slow
def test_cli_windows_of_several_files_keep_their_epoch_hours(rng, tmp_path):
    """Files with epoch times are not shifted one after another: the hours stay."""
    nine = flow(rng, 300, 0.0, MIDNIGHT + 9 * 3600)
    one_pm = flow(rng, 300, np.pi, MIDNIGHT + 13 * 3600)
    files = [write_atc(nine, tmp_path / "9.csv"), write_atc(one_pm, tmp_path / "13.csv")]
    both = write_atc(pd.concat([nine, one_pm], ignore_index=True), tmp_path / "both.csv")
    runner = CliRunner()
    args = ["--format", "atc", "--step", "1", "--radius", "1", "-q", "--window", "3600"]
    maps = {}
    for name, inputs in {"two": files, "one": [both]}.items():
        out = tmp_path / f"{name}.nc"
        result = runner.invoke(
            cli, ["build", *inputs, *args, "--utc-offset", "32400", "-o", str(out)]
        )
        assert result.exit_code == 0, result.output
        assert "note" not in result.stderr  # nothing was shifted
        maps[name] = TimeOfDayMaps.load(out)
    np.testing.assert_array_equal(maps["two"].window_starts, [9 * 3600, 13 * 3600])
    np.testing.assert_array_equal(maps["one"].window_starts, maps["two"].window_starts)
    np.testing.assert_array_equal(maps["one"].dataset["n_moving"], maps["two"].dataset["n_moving"])
    # times counted from a recording's start are shifted, and the user is told so
    relative = [write_atc(flow(rng, 300, 0.0, 0.0), tmp_path / f"run{k}.csv") for k in (1, 2)]
    result = runner.invoke(cli, ["build", *relative, *args, "-o", str(tmp_path / "r.nc")])
    assert result.exit_code == 0, result.output
    notes = [line for line in result.stderr.splitlines() if "note" in line]
    assert len(notes) == 1, result.stderr
    assert relative[1] in notes[0]
    assert relative[0] not in notes[0]
    assert "not Unix epoch times" in notes[0]


@pytest.mark.slow
def test_cli_build_window_and_update(morning_evening, rng, tmp_path):
    runner = CliRunner()
    data = write_atc(morning_evening, tmp_path / "day.csv")
    tod = tmp_path / "tod.nc"
    args = ["build", data, "--format", "atc", "--step", "1", "--radius", "1", "-q"]
    result = runner.invoke(
        cli, [*args, "--window", "3600", "--utc-offset", "32400", "-o", str(tod)]
    )
    assert result.exit_code == 0, result.output
    assert TimeOfDayMaps.load(tod).window_starts.size == 2

    first, out = tmp_path / "first.nc", tmp_path / "updated.nc"
    assert runner.invoke(cli, [*args, "-o", str(first)]).exit_code == 0
    batch = write_atc(flow(rng, 1000, 2.0, MIDNIGHT + 86400), tmp_path / "batch.csv")
    result = runner.invoke(
        cli, ["update", str(first), batch, "--format", "atc", "--decay", "0.5", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    updated = cliffmap.load(out)
    assert updated.dataset.attrs["online_updates"] == 1
    assert updated.dataset["n_moving"].sum() > cliffmap.load(first).dataset["n_moving"].sum()
    assert online.component_mass(updated).sum() > 0


def test_cli_update_user_errors(morning_evening, tmp_path):
    runner = CliRunner()
    data = write_atc(morning_evening, tmp_path / "day.csv")
    result = runner.invoke(cli, ["update", str(tmp_path / "none.nc"), data, "-o", "x.nc"])
    assert result.exit_code == 2
    assert "no such map file" in result.output
    m = tmp_path / "m.nc"
    runner.invoke(cli, ["build", data, "--format", "atc", "-q", "-o", str(m)])
    result = runner.invoke(
        cli, ["update", str(m), data, "--decay", "2", "-o", str(tmp_path / "o.nc")]
    )
    assert result.exit_code == 2
    assert not (tmp_path / "o.nc").exists()


@pytest.fixture
def tod_file(morning_evening, tmp_path):
    """A time-of-day map file of two windows, 09:00-10:00 and 18:00-19:00."""
    return str(build(morning_evening).save(tmp_path / "tod.nc"))


def test_window_labels_are_clock_spans():
    starts = xr.Dataset(coords={"window_start": ("window", [0.0, 5430.0, 84600.0])})
    maps = TimeOfDayMaps(starts.assign_attrs(window=1800.0))
    assert maps.labels == ["00:00-00:30", "01:30:30-02:00:30", "23:30-24:00"]


@pytest.mark.slow
def test_cli_info_describes_the_windows(tod_file):
    runner = CliRunner()
    text = runner.invoke(cli, ["info", tod_file])
    assert text.exit_code == 0, text.output
    assert "window 0 (09:00-10:00): 9 locations with a distribution" in text.output
    assert "window 1 (18:00-19:00): 9 locations with a distribution" in text.output
    facts = json.loads(runner.invoke(cli, ["info", tod_file, "--json"]).output)
    assert facts["grid"] == "3 x 3"
    assert [w["label"] for w in facts["windows"]] == ["09:00-10:00", "18:00-19:00"]
    assert facts["observations_at_locations"] == sum(
        w["observations_at_locations"] for w in facts["windows"]
    )
    one = json.loads(runner.invoke(cli, ["info", tod_file, "--json", "--window", "18:00"]).output)
    evening = {k: v for k, v in facts["windows"][1].items() if k in one}
    assert {"fitted_locations", "observations_at_locations", "total_time_s"} <= set(evening)
    assert evening == {k: one[k] for k in evening}
    one_line_error(runner.invoke(cli, ["info", tod_file, "--window", "7"]), tod_file, "1 (18:00")


@pytest.mark.slow
def test_cli_plot_and_export_take_one_window(tod_file, tmp_path):
    runner = CliRunner()
    png = str(tmp_path / "w.png")
    one_line_error(
        runner.invoke(cli, ["plot", tod_file, "-o", png]),
        tod_file,
        "--window",
        "0 (09:00-10:00), 1 (18:00-19:00)",
    )
    one_line_error(runner.invoke(cli, ["plot", tod_file, "-o", png, "--window", "12:00"]))
    result = runner.invoke(cli, ["plot", tod_file, "-o", png, "--window", "1", "--dpi", "40"])
    assert result.exit_code == 0, result.output
    # the window's export is the export of that window's map as a map file
    evening = TimeOfDayMaps.load(tod_file).map_at_index(1).save(tmp_path / "evening.nc")
    for label, source in (("18:00-19:00", tod_file), (None, str(evening))):
        window = ["--window", label] if label else []
        out = tmp_path / f"{bool(label)}.csv"
        result = runner.invoke(cli, ["export", source, "--to", "csv", "-o", str(out), *window])
        assert result.exit_code == 0, result.output
    assert (tmp_path / "True.csv").read_bytes() == (tmp_path / "False.csv").read_bytes()
    one_line_error(runner.invoke(cli, ["export", tod_file, "--to", "xml", "-o", "x.xml"]))
    csv = str(tmp_path / "x.csv")
    for command in (["plot", "-o", png], ["export", "--to", "csv", "-o", csv]):
        one_line_error(
            runner.invoke(cli, [command[0], str(evening), *command[1:], "--window", "0"]),
            "--window is for time-of-day map files",
        )


@pytest.mark.slow
def test_cli_predict_with_a_window_map(tod_file, rng, tmp_path):
    runner = CliRunner()
    tracks = write_atc(flow(rng, 40, np.pi, MIDNIGHT + 18.5 * 3600, length=40), tmp_path / "t.csv")
    args = ["predict", tod_file, tracks, "--format", "atc", "--horizon", "2", "--samples", "2"]
    one_line_error(runner.invoke(cli, [*args, "-o", str(tmp_path / "p.csv")]), "--window")
    result = runner.invoke(cli, [*args, "--window", "18:00", "-o", str(tmp_path / "p.csv")])
    assert result.exit_code == 0, result.output
    rollouts = pd.read_csv(tmp_path / "p.csv")
    assert rollouts["track_id"].nunique() == 4
