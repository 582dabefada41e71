"""One word per meaning on the command line: the renamed options, and their old spellings kept
hidden for one release (CHANGELOG.md)."""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cliffmap.cli.commands import cli
from flows import two_flows_csv

#: (command, old spelling, new spelling), as CHANGELOG.md lists them.
RENAMES = [
    ("predict", "--step", "--time-step"),
    ("predict", "--method", "--predictor"),
    ("impute", "--method", "--imputer"),
    ("impute", "--sparse", "--spacing"),
    ("impute", "--samples", "--virtual-samples"),
    ("evaluate", "--out", "--output"),
    ("evaluate", "--samples", "--min-samples"),
]


def _has_option(text: str, name: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text) is not None


@pytest.fixture(scope="module")
def runner():
    return CliRunner()


@pytest.mark.parametrize(("command", "old", "new"), RENAMES)
def test_help_shows_the_new_name_and_hides_the_old(runner, command, old, new):
    text = runner.invoke(cli, [command, "--help"]).output
    assert _has_option(text, new)
    assert not _has_option(text, old)


def test_the_changelog_lists_every_rename():
    from pathlib import Path

    changelog = (Path(__file__).resolve().parents[1] / "CHANGELOG.md").read_text()
    for command, old, new in RENAMES:
        assert f"| `{command}` | `{old}` | `{new}` |" in changelog


@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    """A map of two crossing flows on a 4 x 3 m floor, and a tracks file over it."""
    folder = tmp_path_factory.mktemp("vocabulary")
    two_flows_csv(folder / "flows.csv")
    t = np.arange(0, 4, 0.4)
    tracks = pd.DataFrame(
        {
            "t": np.tile(t, 2),
            "track": np.repeat([1, 2], t.size),
            "x": np.concatenate([0.5 + 0.7 * t, 3.5 - 0.7 * t]),
            "y": np.concatenate([0.5 + 0.5 * t, 0.5 + 0.5 * t]),
        }
    )
    tracks.to_csv(folder / "tracks.csv", index=False)
    args = ["build", str(folder / "flows.csv"), "--format", "csv", "--option", "vx=vx",
            "--option", "vy=vy", "--step", "1", "--radius", "1", "-q",
            "-o", str(folder / "m.nc")]  # fmt: skip
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    return folder


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _note(old: str, new: str) -> str:
    return f"cliffmap: note: {old} is now {new}; the old name goes in the next release"


def test_impute_old_spellings_do_what_the_new_ones_do(runner, small_map):
    common = ["impute", str(small_map / "m.nc"), "--step", "0.5", "--kernel", "1", "-q"]
    new = small_map / "new.nc"
    old = small_map / "old.nc"
    done = runner.invoke(cli, [*common, "--imputer", "mc", "--spacing", "2",
                               "--virtual-samples", "50", "-o", str(new)])  # fmt: skip
    assert done.exit_code == 0, done.output
    assert "note" not in done.output
    done = runner.invoke(cli, [*common, "--method", "mc", "--sparse", "2",
                               "--samples", "50", "-o", str(old)])  # fmt: skip
    assert done.exit_code == 0, done.output
    assert _digest(old) == _digest(new)
    for old_name, new_name in (("--method", "--imputer"), ("--sparse", "--spacing"),
                               ("--samples", "--virtual-samples")):  # fmt: skip
        assert _note(old_name, new_name) in done.output
    # the old value is used, not the default: another sample count, another map
    other = small_map / "other.nc"
    done = runner.invoke(cli, [*common, "--sparse", "2", "--samples", "60", "-o", str(other)])
    assert done.exit_code == 0, done.output
    assert _digest(other) != _digest(new)


def test_predict_old_spellings_do_what_the_new_ones_do(runner, small_map):
    common = ["predict", str(small_map / "m.nc"), str(small_map / "tracks.csv"), "--format",
              "csv", "--option", "track=track", "--horizon", "2"]  # fmt: skip
    runs = {}
    for name, extra in (
        ("new", ["--predictor", "cv", "--time-step", "0.5"]),
        ("old", ["--method", "cv", "--step", "0.5"]),
        ("default", ["--predictor", "cv"]),
    ):
        out = small_map / f"predicted-{name}.csv"
        done = runner.invoke(cli, [*common, *extra, "-o", str(out)])
        assert done.exit_code == 0, done.output
        runs[name] = (pd.read_csv(out), done.output)
    pd.testing.assert_frame_equal(runs["old"][0], runs["new"][0])
    assert np.allclose(np.diff(np.unique(runs["old"][0]["time"])), 0.5)
    assert len(runs["default"][0]) != len(runs["old"][0])  # 0.4 s steps: --step was used
    assert _note("--step", "--time-step") in runs["old"][1]
    assert _note("--method", "--predictor") in runs["old"][1]
    assert "note: --" not in runs["new"][1]


def test_evaluate_old_spellings_reach_the_protocol(runner, small_map, monkeypatch):
    from cliffmap.evaluate import protocol, report

    seen = {}

    def fake_evaluate_day(observations, settings, **kwargs):
        seen["settings"] = settings
        return type("Evaluation", (), {"seconds": 0.0})()

    monkeypatch.setattr(protocol, "evaluate_day", fake_evaluate_day)
    monkeypatch.setattr(report, "write_report", lambda folder, *a, **k: seen.update(out=folder))
    args = ["evaluate", str(small_map / "flows.csv"), "--format", "csv", "--option", "vx=vx",
            "--option", "vy=vy", "-q"]  # fmt: skip
    done = runner.invoke(cli, [*args, "--out", str(small_map / "r1"), "--samples", "123"])
    assert done.exit_code == 0, done.output
    assert seen["settings"].min_samples == 123
    assert str(seen["out"]) == str(small_map / "r1")
    assert _note("--out", "--output") in done.output
    done = runner.invoke(cli, [*args, "-o", str(small_map / "r2"), "--min-samples", "77"])
    assert done.exit_code == 0, done.output
    assert seen["settings"].min_samples == 77
    assert str(seen["out"]) == str(small_map / "r2")


@pytest.mark.parametrize(
    "args",
    [["evaluate", "x.txt", "--out", "a", "-o", "b"],
     ["impute", "m.nc", "--sparse", "1", "--spacing", "1", "-o", "d.nc"],
     ["predict", "m.nc", "t.csv", "--step", "1", "--time-step", "1", "-o", "p.csv"]],
)  # fmt: skip
def test_old_and_new_spelling_together_is_a_one_line_error(runner, small_map, args, monkeypatch):
    monkeypatch.chdir(small_map)
    done = runner.invoke(cli, args)
    assert done.exit_code == 2
    assert done.output.count("\n") == 1
    assert "(its old name), not both" in done.output


def test_evaluate_still_requires_an_output_folder(runner, small_map):
    done = runner.invoke(cli, ["evaluate", str(small_map / "flows.csv")])
    assert done.exit_code == 2
    assert done.output == "cliffmap: error: Missing option '-o' / '--output'.\n"


# ---------------------------------------------------------------- the Python names
def _python_renames(small_map):
    """(function, new keywords, old keywords) of each Python rename, ready to call."""
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use import impute, predict, query
    from cliffmap.use.predict import current_motion

    flow_map = load(small_map / "m.nc")
    tracks = pd.read_csv(small_map / "tracks.csv").rename(
        columns={"t": "time", "track": "track_id"}
    )
    tracks["speed"], tracks["theta"] = 0.86, 0.62
    start = current_motion(tracks)
    return [
        (lambda **k: flow_map.sample(2.0, 1.5, random_state=1, **k), {"n_samples": 5}, {"n": 5}),
        (lambda **k: query.sample(flow_map, 2.0, 1.5, random_state=1, **k),
         {"n_samples": 5}, {"n": 5}),
        (lambda **k: predict.rollout(flow_map, start, 2.0, random_state=0, **k),
         {"time_step": 0.5}, {"step": 0.5}),
        (lambda **k: predict.constant_velocity(start, 2.0, **k), {"time_step": 0.5}, {"step": 0.5}),
        (lambda **k: predict.predict(None, tracks, 2.0, **k),
         {"predictor": "cv", "time_step": 0.5}, {"method": "cv", "step": 0.5}),
        (lambda **k: impute.impute(flow_map, kernel=1.0, step=1.0, n_samples=20, **k),
         {"imputer": "nw"}, {"method": "nw"}),
    ]  # fmt: skip


def _same(a, b) -> bool:
    if hasattr(a, "dataset"):
        return a.dataset.identical(b.dataset)
    if hasattr(a, "xy"):
        return np.array_equal(a.xy, b.xy, equal_nan=True)
    return np.array_equal(a, b)


def test_python_old_keywords_warn_and_do_what_the_new_ones_do(small_map):
    for call, new, old in _python_renames(small_map):
        expected = call(**new)
        with pytest.warns(DeprecationWarning, match=r"is now .*\(.*=\.\.\.\); the old name goes"):
            given = call(**old)
        assert _same(given, expected)
        with pytest.raises(TypeError, match="its old name"):
            call(**new, **old)
