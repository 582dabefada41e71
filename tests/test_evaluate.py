"""The evaluation protocol (paper Sec. IV-A): splits, per-location data, scores, tables, CLI."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cliffmap import swgmm
from cliffmap.build.driver import build_map
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.evaluate.histogram import (
    FLOOR_WEIGHT,
    HistogramGrid,
    HistogramMap,
    histogram_logpdf,
)
from cliffmap.evaluate.protocol import (
    COLUMNS,
    Protocol,
    _with_empties,
    evaluate_day,
    location_observations,
    split_tracks,
)
from cliffmap.evaluate.report import JUDGES, SUMMARY_COLUMNS, summary, table_one
from cliffmap.use.impute import sparse_map

TWO_PI = 2 * np.pi


def crossing_tracks(seed: int = 0, n_tracks: int = 240) -> pd.DataFrame:
    """Walkers on a 4 m × 4 m floor: half go east, half go north, at about 1 m/s.

    One observation every 0.25 s along each straight track (velocity at the
    midpoint, as a reader would give it), with a little heading noise per track.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for track in range(n_tracks):
        east = track % 2 == 0
        heading = (0.0 if east else np.pi / 2) + rng.normal(0, 0.15)
        speed = rng.normal(1.0, 0.1)
        along = np.arange(0.1, 3.9, 0.25 * speed)
        offset = rng.uniform(0.1, 3.9)
        x, y = (
            (along, np.full_like(along, offset)) if east else (np.full_like(along, offset), along)
        )
        start = rng.uniform(0, 3600)
        rows.append(
            pd.DataFrame(
                {
                    "time": start + 0.25 * np.arange(along.size),
                    "x": x,
                    "y": y,
                    "theta": np.mod(heading + rng.normal(0, 0.05, along.size), TWO_PI),
                    "speed": np.abs(speed + rng.normal(0, 0.05, along.size)),
                    "track_id": f"t{track}",
                }
            )
        )
    frame = pd.concat(rows, ignore_index=True)
    frame.attrs.update(sensor="fixed", period=0.25)
    return frame


# the paper's fitting procedure: these tests check the paper's findings (Sec. IV-A)
SMALL = Protocol(
    spacings=(1.0,), kernels=(0.5,), min_samples=200, virtual_samples=200, method="paper"
)


@pytest.fixture(scope="module")
def day():
    return crossing_tracks()


@pytest.fixture(scope="module")
def evaluation(day):
    return evaluate_day(day, SMALL, day="synthetic")


def test_split_by_track_is_disjoint_seeded_and_near_the_fraction(day):
    fit, score = split_tracks(day, 0.3, seed=4)
    assert not set(fit["track_id"]) & set(score["track_id"])
    assert len(fit) + len(score) == len(day)
    assert score["track_id"].nunique() == round(0.3 * day["track_id"].nunique())
    again, _ = split_tracks(day, 0.3, seed=4)
    assert fit.index.equals(again.index)
    other, _ = split_tracks(day, 0.3, seed=5)
    assert not fit.index.equals(other.index)
    with pytest.raises(InputError, match="track_id"):
        split_tracks(day.drop(columns="track_id"), 0.5, 0)


def test_location_observations_are_those_within_the_radius(day):
    cliffmap = build_map(day, step=1.0, radius=0.6)
    per_location = location_observations(cliffmap, day, 0.6, include_empty=False)
    for location in (0, 7, cliffmap.n_locations - 1):
        d = np.hypot(day["x"] - cliffmap.x[location], day["y"] - cliffmap.y[location])
        expected = day.loc[d <= 0.6, ["theta", "speed"]].to_numpy()
        got = per_location[location]
        assert sorted(map(tuple, got)) == sorted(map(tuple, expected))


def test_empty_samples_follow_the_motion_probability():
    rng = np.random.default_rng(1)
    Y = _with_empties(np.ones((20000, 2)), 0.3, rng)
    empty = Y[:, 1] == 0
    assert empty.mean() == pytest.approx(0.7, abs=0.01)
    assert np.ptp(Y[empty, 0]) > 6  # an empty observation has no direction


@pytest.mark.slow
def test_results_have_every_method_and_are_deterministic(day, evaluation):
    results = evaluation.results
    assert list(results.columns) == COLUMNS
    assert set(results["method"]) == {"cliff", "histogram", "hist_interp", "mc", "nw"}
    assert set(results["protocol"]) == {"in-sample", "held-out"}
    assert (results["n_samples"] >= np.maximum(results["n_observations"], 200)).all()
    again = evaluate_day(day, SMALL, day="synthetic")
    pd.testing.assert_frame_equal(results, again.results)


@pytest.mark.slow
def test_log_likelihood_is_finite_where_the_divergence_is(day, evaluation):
    results = evaluation.results
    np.testing.assert_array_equal(
        np.isfinite(results["loglik_nats"]), np.isfinite(results["divergence_bits"])
    )
    assert np.isfinite(summary(results)["mean_loglik_nats"]).all()
    # held out: the dense map's own density of the held-out tracks' velocities
    _, scored = split_tracks(day, SMALL.test_fraction, SMALL.seed)
    dense = evaluation.dense["held-out"]
    observed = location_observations(dense, scored, SMALL.radius, include_empty=False)
    rows = results[(results["protocol"] == "held-out") & (results["method"] == "cliff")]
    for location, nats in rows[["location", "loglik_nats"]].to_numpy()[::20]:
        X = observed[int(location)]
        assert nats == pytest.approx(swgmm.logpdf(X, *dense.mixture(int(location))).mean())


def test_an_empty_histogram_bin_gets_the_floor_not_minus_infinity():
    grid = HistogramGrid.make(2.0, theta_bin=np.pi / 2, speed_bin=1.0)
    counts = np.zeros(grid.shape)
    counts[0, 0] = 4.0
    scale = 2.0
    at = (np.zeros(1), np.zeros(1))  # one location
    hmap = HistogramMap(grid, counts[None], *at, speed_scale=scale)
    X = np.array([[0.5, 0.5], [3.0, 1.5], [0.5, 7.0]])  # a full bin, an empty one, beyond
    broad = np.sqrt(2 / np.pi) / scale * np.exp(-0.5 * (X[:, 1] / scale) ** 2) / TWO_PI
    got = hmap.logpdf(np.zeros(3, dtype=int), X)
    full = (1 - FLOOR_WEIGHT) / (np.pi / 2 * 1.0)  # all the counts in one bin of π/2 × 1
    np.testing.assert_allclose(got, np.log([full, 0, 0] + FLOOR_WEIGHT * broad))
    assert np.isneginf(histogram_logpdf(grid, counts, X, scale, floor_weight=0.0)[1:]).all()
    assert np.isnan(HistogramMap(grid, 0 * counts[None], *at, scale).logpdf([0], X[:1]))


@pytest.mark.slow
def test_reconstructions_are_scored_off_the_sub_grid(evaluation):
    dense = evaluation.dense["in-sample"]
    kept = sparse_map(dense, 1.0)
    kept_xy = set(zip(np.round(kept.x, 6), np.round(kept.y, 6), strict=True))
    rows = evaluation.results[evaluation.results["method"].isin(["mc", "nw", "hist_interp"])]
    scored_xy = set(zip(np.round(rows["x"], 6), np.round(rows["y"], 6), strict=True))
    assert scored_xy
    assert not scored_xy & kept_xy
    # sparse_map must leave the dense map as it was (xarray's isel shares attrs)
    assert dense.dataset.attrs["step"] == 0.5


@pytest.mark.slow
def test_scores_rank_the_models_as_the_data_say(evaluation):
    def means(protocol, judge="mean_divergence_bits"):
        rows = evaluation.results[evaluation.results["protocol"] == protocol]
        return summary(rows).set_index("method")[judge]

    held_out, in_sample = means("held-out"), means("in-sample")
    # a two-component flow: the mixture generalises; a coarse histogram (1 m/s bins) does not
    assert held_out["cliff"] < held_out["histogram"] - 1.0
    nats = means("held-out", "mean_loglik_nats")
    assert nats["cliff"] > nats["histogram"] + 1.0
    # in-sample the fitted mixture is close to its own data, closer than to other tracks
    assert in_sample["cliff"] < 0.2 < held_out["cliff"]
    # Monte Carlo keeps both flows where they cross; NW's averages blur them
    assert in_sample["mc"] < in_sample["nw"]


@pytest.mark.slow
def test_summary_and_table_one_shapes(evaluation):
    table = summary(evaluation.results)
    assert list(table.columns) == SUMMARY_COLUMNS
    rows = evaluation.results
    cliff = rows[(rows["method"] == "cliff") & rows["divergence_bits"].notna()]
    got = table[table["method"] == "cliff"]["n_locations"].sum()
    assert got == len(cliff)
    one = table_one(summary(rows[rows["protocol"] == "in-sample"]), kernel=0.5)
    assert list(one.index) == ["synthetic", "Mean"]
    assert list(one.columns) == ["CLiFF", "Hist.", "Hist. interp 1m", "MC 1m", "NW 1m"]
    assert one.loc["Mean", "CLiFF"] == pytest.approx(
        cliff[cliff["protocol"] == "in-sample"]["divergence_bits"].mean()
    )
    nats = table_one(summary(rows[rows["protocol"] == "in-sample"]), 0.5, "mean_loglik_nats")
    assert list(nats.columns) == list(one.columns)
    assert nats.loc["Mean", "CLiFF"] == pytest.approx(
        cliff[cliff["protocol"] == "in-sample"]["loglik_nats"].mean()
    )


def test_station_data_scores_empty_observations():
    rng = np.random.default_rng(3)
    n = 400
    stations = np.repeat(np.arange(4), n)
    moving = rng.random(4 * n) < np.repeat([0.9, 0.6, 0.3, 0.8], n)
    frame = pd.DataFrame(
        {
            "time": np.tile(np.arange(n, dtype=float), 4),
            "x": np.repeat([0.0, 3.0, 0.0, 3.0], n),
            "y": np.repeat([0.0, 0.0, 3.0, 3.0], n),
            "theta": rng.normal(1.0, 0.2, 4 * n) % TWO_PI,
            "speed": np.where(moving, rng.normal(0.5, 0.05, 4 * n), 0.0),
            "station_id": stations,
        }
    )
    frame.attrs.update(sensor="stations", period=1.0)
    result = evaluate_day(frame, Protocol(protocols=("in-sample",)), day="wind").results
    assert set(result["method"]) == {"cliff", "histogram"}  # no grid: nothing to rebuild
    cliff = result[result["method"] == "cliff"]
    assert len(cliff) == 4
    assert (cliff["n_observations"] == n).all()
    assert cliff["divergence_bits"].max() < 0.5  # empties matched by p̄
    assert np.isfinite(result["loglik_nats"]).all()  # of the moving observations


@pytest.mark.slow
def test_evaluate_command(tmp_path, day):
    csv = tmp_path / "day1.csv"
    small = day[day["track_id"].isin([f"t{i}" for i in range(120)])]
    vx, vy = small["speed"] * np.cos(small["theta"]), small["speed"] * np.sin(small["theta"])
    small.assign(vx=vx, vy=vy).to_csv(csv, index=False)
    out = tmp_path / "report"
    runner = CliRunner()
    base = [
        "evaluate",
        str(csv),
        "--format",
        "csv",
        "--option",
        "t=time",
        "--option",
        "vx=vx",
        "--option",
        "vy=vy",
        "--option",
        "track=track_id",
        "-o",
        str(out),
        "-q",
        "--spacings",
        "1",
        "--kernels",
        "0.5",
        "--min-samples",
        "100",
        "--virtual-samples",
        "100",
    ]
    bad = runner.invoke(cli, [*base, "--table-kernel", "2"])
    assert bad.exit_code == 2
    assert "--table-kernel" in bad.output
    assert not out.exists()
    result = runner.invoke(cli, [*base, "--table-kernel", "0.5"])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "summary.csv")
    assert list(table.columns) == SUMMARY_COLUMNS
    assert set(table["method"]) == {"cliff", "histogram", "hist_interp", "mc", "nw"}
    assert (table.loc[table["method"] == "cliff", "spacing_m"] == 0.5).all()
    assert (table["day"] == "day1").all()
    for name in (
        "summary_heldout.csv",
        "table1.md",
        "REPORT.md",
        "divergence.csv",
        "day1/kernels_in-sample.png",
        "day1/divergence_dense.png",
        "day1/divergence_1m.png",
        "day1/reconstruction_1m.png",
    ):
        assert (out / name).stat().st_size > 0, name
    report = (out / "REPORT.md").read_text()
    assert "dequantized" in report
    assert "## Which judge decides" in report
    for _, title in JUDGES.values():
        assert report.count(title) == 2  # both protocols
        assert title in (out / "table1_heldout.md").read_text()
    one = pd.read_csv(out / "table1_heldout.csv")
    assert list(one.columns[:2]) == ["judge", "day"]
    assert list(one["judge"].unique()) == ["divergence_bits", "loglik_nats"]
    assert "loglik_nats" in pd.read_csv(out / "divergence.csv").columns


def test_summary_compares_models_on_the_locations_all_of_them_scored():
    def rows(method, spacing, kernel, bits):
        bits = np.asarray(bits)
        return pd.DataFrame(
            {
                "day": "d",
                "protocol": "held-out",
                "method": method,
                "spacing_m": spacing,
                "kernel_m": kernel,
                "location": np.arange(len(bits)),
                "x": 0.0,
                "y": 0.0,
                "n_observations": 10,
                "n_samples": 500,
                "divergence_bits": bits,
                "loglik_nats": -bits,
            }
        )

    results = pd.concat(
        [
            rows("cliff", 0.5, np.nan, [1.0, np.nan, 1.0]),  # no mixture at location 1
            rows("histogram", 0.5, np.nan, [2.0, 9.0, 2.0]),
            rows("mc", 1.0, 0.5, [1.0, 1.0, np.nan]),
            rows("mc", 1.0, 1.0, [3.0, 3.0, 3.0]),
        ]
    )
    table = summary(results).set_index(["method", "kernel_m"])
    assert table.loc[("histogram", np.nan), "mean_divergence_bits"] == 2.0
    assert table.loc[("mc", 1.0), "mean_divergence_bits"] == 3.0
    assert (table["n_locations"] == 2).all()
    np.testing.assert_array_equal(table["mean_loglik_nats"], -table["mean_divergence_bits"])
    alone = summary(results, common=False).set_index(["method", "kernel_m"])
    assert alone.loc[("histogram", np.nan), "mean_divergence_bits"] == pytest.approx(13 / 3)


@pytest.mark.slow
def test_a_sub_grid_with_no_distribution_is_skipped_with_a_note(day, capsys):
    """An area smaller than the sub-grid: MC and NW have nothing to rebuild from, and say so."""
    away = day[(day["x"] > 1.5) | (day["y"] > 1.5)]  # nothing near the sub-grid's corner
    away.attrs.update(day.attrs)
    protocol = Protocol(
        spacings=(8.0,), kernels=(0.5,), min_samples=100, virtual_samples=100,
        protocols=("in-sample",), method="paper",
    )  # fmt: skip
    results = evaluate_day(away, protocol, day="corner").results
    assert "hist_interp" in set(results["method"])
    assert not {"mc", "nw"} & set(results["method"])
    assert "no location of the 8 m sub-grid has a distribution" in capsys.readouterr().err
