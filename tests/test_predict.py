"""CLiFF-LHMP rollouts, the constant-velocity baseline, and the ADE/FDE definitions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cliffmap.circular import angle_difference
from cliffmap.map import CliffMap
from cliffmap.use.predict import (
    Rollouts,
    constant_velocity,
    current_motion,
    displacement_errors,
    evaluate,
    predict,
    rollout,
    split_tracks,
)


def uniform_flow(theta: float, extent: float = 20.0, sd: float = 0.05) -> CliffMap:
    """One flow of orientation ``theta`` on a 0.5 m grid over [-extent, extent]²."""
    g = np.arange(-extent, extent + 0.25, 0.5)
    gx, gy = np.meshgrid(g, g)
    n = gx.size
    return CliffMap.from_components(
        gx.ravel(), gy.ravel(), [[1.0]] * n, [[[theta, 1.0]]] * n,
        [[np.diag([sd**2, 0.01])]] * n, np.ones(n), np.ones(n),
        attrs={"step": 0.5, "radius": 0.5},
    )  # fmt: skip


def straight_track(track_id, x0, y0, theta, speed, n=9, dt=0.4, t0=0.0) -> pd.DataFrame:
    t = t0 + dt * np.arange(n)
    return pd.DataFrame(
        {
            "time": t,
            "x": x0 + speed * np.cos(theta) * (t - t0),
            "y": y0 + speed * np.sin(theta) * (t - t0),
            "theta": np.full(n, theta % (2 * np.pi)),
            "speed": np.full(n, speed),
            "track_id": track_id,
        }
    )


def start_state(theta, speed=1.0, x=0.0, y=0.0, track_id=1) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "track_id": [track_id],
            "time": [0.0],
            "x": [x],
            "y": [y],
            "speed": [speed],
            "theta": [theta],
        }
    )


def test_current_motion_weights_the_history_by_age():
    t = np.array([0.0, 0.4, 0.8, 1.2])
    track = pd.DataFrame(
        {
            "time": t,
            "x": [0.0, 0.1, 0.2, 0.3],
            "y": 0.0,
            "theta": [np.pi / 2, 0.0, 0.0, 0.3],
            "speed": [2.0, 0.0, 1.0, 1.5],
            "track_id": 7,
        }
    )
    got = current_motion(track, sigma=0.6).iloc[0]
    g = np.exp(-0.5 * ((1.2 - t) / 0.6) ** 2)
    assert got["speed"] == pytest.approx(np.sum(g * track["speed"]) / g.sum())
    v = g * track["speed"].to_numpy()
    heading = np.arctan2(np.sum(v * np.sin(track["theta"])), np.sum(v * np.cos(track["theta"])))
    assert got["theta"] == pytest.approx(heading)
    assert (got["x"], got["time"]) == (0.3, 1.2)
    only_recent = current_motion(track, history=0.5).iloc[0]  # the rows at 0.8 and 1.2 s
    g2 = g[2:]
    assert only_recent["speed"] == pytest.approx(np.sum(g2 * [1.0, 1.5]) / g2.sum())


def test_standing_still_samples_do_not_turn_the_heading():
    track = straight_track(1, 0.0, 0.0, 2.0, 1.0)
    track.loc[3, ["speed", "theta"]] = 0.0  # a THÖR row "0.0,0.0": no motion, angle 0
    assert current_motion(track)["theta"].iloc[0] == pytest.approx(2.0)


def test_constant_velocity_is_exact():
    tracks = pd.concat(
        [straight_track(1, 0.0, 0.0, 0.7, 1.3), straight_track(2, 5.0, -1.0, 4.0, 0.6, t0=10.0)]
    )
    predicted = predict(None, tracks, 4.0, predictor="cv", time_step=0.4)
    assert predicted.xy.shape == (2, 1, 11, 2)
    for i, (x0, y0, theta, speed, t0) in enumerate(
        [(0, 0, 0.7, 1.3, 0.0), (5, -1, 4.0, 0.6, 10.0)]
    ):
        t = 3.2 + 0.4 * np.arange(11)  # continues the track from its last detection at 3.2 s
        expected = np.column_stack([x0 + speed * np.cos(theta) * t, y0 + speed * np.sin(theta) * t])
        np.testing.assert_allclose(predicted.xy[i, 0], expected, atol=1e-12)
        np.testing.assert_allclose(predicted.time[i], t0 + t)


def test_rollouts_turn_into_a_uniform_flow_near_the_current_heading():
    """Heading 0.4 rad off a northward flow: the kernel follows the flow within a few steps."""
    flow_map = uniform_flow(np.pi / 2)
    start = start_state(np.pi / 2 - 0.4, speed=1.2)
    out = rollout(flow_map, start, 8.0, n_samples=50, random_state=1)
    steps = np.diff(out.xy[0], axis=1)
    heading = np.arctan2(steps[..., 1], steps[..., 0])
    late = angle_difference(heading[:, 10:], np.pi / 2)
    assert np.abs(late).mean() < 0.1
    np.testing.assert_allclose(np.hypot(steps[..., 0], steps[..., 1]), 1.2 * 0.4)  # speed kept
    assert np.abs(angle_difference(heading[:, 0], np.pi / 2)).mean() < 0.4  # turned at step 1


def test_rollouts_ignore_a_flow_against_the_current_heading():
    """β = 1: λ = exp(-π²) ≈ 5e-5 for a flow opposite to the walker, so it walks on."""
    flow_map = uniform_flow(np.pi / 2)
    out = rollout(flow_map, start_state(-np.pi / 2), 4.0, n_samples=20, random_state=2)
    cv = constant_velocity(start_state(-np.pi / 2), 4.0)
    assert np.abs(out.xy[0] - cv.xy[0]).max() < 0.05


def test_outside_the_map_constant_keeps_going_and_stop_ends_the_rollout():
    flow_map = uniform_flow(0.0, extent=1.0)  # fitted locations only within 1 m of the origin
    start = start_state(0.0, speed=1.0)
    kept = rollout(flow_map, start, 4.0, n_samples=5, outside="constant", random_state=0)
    assert np.isfinite(kept.xy).all()
    np.testing.assert_allclose(kept.xy[0, :, -1], [[4.0, 0.0]] * 5, atol=0.3)
    stopped = rollout(flow_map, start, 4.0, n_samples=5, random_state=0)  # the default
    assert np.isnan(stopped.xy[0, :, -1]).all()
    assert np.isfinite(stopped.xy[0, :, 1]).all()
    # the published code's break: the first position with no location within 0.5 m is not kept
    last = np.isfinite(stopped.xy[0, :, :, 0]).sum(axis=1) - 1
    reached = stopped.xy[0, np.arange(5), last]
    assert (np.abs(reached).max(axis=1) <= 1.5).all()
    frame = stopped.to_frame()
    assert frame["x"].max() < 2.0
    assert np.isfinite(frame[["x", "y"]].to_numpy()).all()


def test_rollouts_sample_where_observation_ratio_is_highest():
    """Two locations within the radius: the flow of the better observed one is followed."""
    flow_map = CliffMap.from_components(
        x=[0.0, 0.3], y=[0.0, 0.0], weights=[[1.0], [1.0]],
        means=[[[0.5, 1.0]], [[-0.5 % (2 * np.pi), 1.0]]],
        covariances=[[np.diag([1e-6, 0.01])]] * 2, motion_probability=[1.0, 1.0],
        observation_ratio=[0.2, 0.9], attrs={"step": 1.0},
    )  # fmt: skip
    out = rollout(flow_map, start_state(0.0, speed=0.01), 0.4, n_samples=3, random_state=0)
    step = out.xy[0, :, 1] - out.xy[0, :, 0]
    lam = np.exp(-0.25)
    expected = np.arctan2(lam * np.sin(-0.5), lam * np.cos(-0.5) + 1 - lam)
    np.testing.assert_allclose(np.arctan2(step[:, 1], step[:, 0]), expected, atol=1e-3)


def test_rollouts_are_seeded():
    flow_map = uniform_flow(np.pi / 4, sd=0.5)
    start = pd.concat([start_state(0.3), start_state(1.0, track_id=2)], ignore_index=True)
    a = rollout(flow_map, start, 4.0, random_state=11).xy
    b = rollout(flow_map, start, 4.0, random_state=11).xy
    c = rollout(flow_map, start, 4.0, random_state=12).xy
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_displacement_error_definitions():
    k = np.arange(6)
    truth = np.zeros((2, 6, 2))
    truth[1, 4:] = np.nan  # the second track's truth ends after 3 steps
    xy = np.zeros((2, 2, 6, 2))
    xy[:, 0, :, 0] = 0.1 * k  # sample 0: error grows by 0.1 per step
    xy[:, 1, :, 1] = 1.0  # sample 1: 1 m off throughout
    rollouts = Rollouts(np.array([1, 2]), 0.4 * np.tile(k, (2, 1)), xy)
    table = displacement_errors(rollouts, truth, [0.8, 2.0], 0.4).set_index("horizon")
    at = table.loc[0.8]  # K = 2: errors (0.1, 0.2) and (1, 1), on both tracks
    assert at["tracks"] == 2
    assert at["samples"] == 4
    assert at["ADE"] == pytest.approx((0.15 + 1.0) / 2)
    assert at["FDE"] == pytest.approx((0.2 + 1.0) / 2)
    assert at["minADE"] == pytest.approx(0.15)
    assert at["minFDE"] == pytest.approx(0.2)
    at = table.loc[2.0]  # K = 5: only the first track
    assert at["tracks"] == 1
    assert at["ADE"] == pytest.approx((0.3 + 1.0) / 2)
    assert at["FDE"] == pytest.approx(0.75)
    with pytest.raises(ValueError, match="not within"):
        displacement_errors(rollouts, truth, [2.4], 0.4)


def test_split_tracks_takes_3_2_s_of_history_and_drops_idle_and_short_tracks():
    walking = straight_track(1, 0.0, 0.0, 0.0, 1.0, n=20)
    idle = straight_track(2, 0.0, 0.0, 0.0, 0.1, n=20)
    short = straight_track(3, 0.0, 0.0, 0.0, 1.0, n=9)
    history, future = split_tracks(pd.concat([walking, idle, short]))
    assert set(history["track_id"]) == {1}
    assert len(history) == 9
    assert len(future) == 11
    assert history["time"].max() == pytest.approx(3.2)


def test_evaluate_straight_walkers_in_their_own_flow_have_no_error():
    flow_map = uniform_flow(0.0, sd=1e-4)
    tracks = pd.concat([straight_track(i, -15.0, -5.0 + i, 0.0, 1.0, n=30) for i in range(5)])
    table = evaluate(flow_map, tracks, np.array([2.0, 4.0]), random_state=0)
    assert set(table["method"]) == {"cliff", "cv"}
    np.testing.assert_allclose(table[["ADE", "FDE"]].to_numpy(), 0.0, atol=1e-3)
    assert (table["tracks"] == 5).all()


@pytest.mark.slow
def test_evaluate_on_thor_with_the_reference_map(data_dir):
    from cliffmap.io import read
    from cliffmap.io.maps.csv import read_csv

    root = data_dir / "thor-cliff-lhmp"
    flow_map = read_csv(root / "reference_cliffmaps" / "thor1_cliff.csv", invalid="drop")
    tracks = read(root / "trajectories" / "thor1_exp-1-run-2.csv", format="thor")
    table = evaluate(flow_map, tracks, np.array([2.0, 6.0]), radius=0.5, random_state=0)
    table = table.set_index(["method", "horizon"])
    assert table.loc[("cliff", 2.0), "tracks"] == table.loc[("cv", 2.0), "tracks"] > 20
    # errors grow with the horizon; sampling 20 rollouts, the best is closer than constant velocity
    assert table.loc[("cv", 6.0), "ADE"] > table.loc[("cv", 2.0), "ADE"]
    assert table.loc[("cliff", 6.0), "minADE"] < table.loc[("cv", 6.0), "ADE"]


@pytest.mark.slow
def test_cli_predict_writes_seeded_rollouts_and_refuses_bad_input(tmp_path):
    from click.testing import CliRunner

    from cliffmap.cli.commands import cli
    from cliffmap.io.maps.csv import write_csv

    map_nc, map_csv = tmp_path / "flow.nc", tmp_path / "flow.csv"
    uniform_flow(0.3, extent=5.0).save(map_nc)
    write_csv(uniform_flow(0.3, extent=5.0), map_csv)
    tracks = pd.concat([straight_track(10 + i, -4.0, i - 1.0, 0.2, 1.0) for i in range(3)])
    thor = tracks[["time", "track_id", "x", "y", "speed", "theta"]]
    track_file = tmp_path / "tracks.csv"
    thor.to_csv(track_file, header=False, index=False)
    runner = CliRunner()

    def run(map_file, out, *extra):
        args = ["predict", str(map_file), str(track_file), "--format", "thor", "--horizon", "2"]
        return runner.invoke(cli, [*args, "-o", str(out), *extra])

    assert run(map_nc, tmp_path / "cv.csv", "--predictor", "cv").exit_code == 0
    cv = pd.read_csv(tmp_path / "cv.csv")
    expected = constant_velocity(current_motion(tracks), 2.0).to_frame()
    pd.testing.assert_frame_equal(cv, expected, check_dtype=False)
    for name, map_file in (("a.csv", map_nc), ("b.csv", map_nc), ("c.csv", map_csv)):
        assert run(map_file, tmp_path / name, "--seed", "3").exit_code == 0
    a, b, c = (pd.read_csv(tmp_path / n) for n in ("a.csv", "b.csv", "c.csv"))
    assert len(a) == 3 * 20 * 5
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(a, c)  # the CSV map: same flows, same spacing, same rollouts
    bad = run(map_nc, tmp_path / "bad.csv", "--horizon", "0.1")
    assert bad.exit_code == 2
    assert "horizon must be at least one step" in bad.output
    assert not (tmp_path / "bad.csv").exists()


def test_sampler_locations_match_brute_force():
    """Highest q̄ within the radius, ties by distance, over random points and a random map."""
    from cliffmap.use.predict import _Sampler

    rng = np.random.default_rng(5)
    n = 60
    flow_map = CliffMap.from_components(
        rng.uniform(0, 5, n), rng.uniform(0, 5, n),
        [[1.0] if k % 4 else [] for k in range(n)],
        [[[0.0, 1.0]] if k % 4 else [] for k in range(n)],
        [[np.diag([0.1, 0.1])] if k % 4 else [] for k in range(n)],
        np.ones(n), rng.choice([0.2, 0.5, 1.0], n),
    )  # fmt: skip
    points = rng.uniform(-0.5, 5.5, (300, 2))
    got = _Sampler(flow_map, 0.6).locations(points)
    fitted = flow_map.dataset["n_components"].to_numpy() > 0
    q = flow_map.dataset["observation_ratio"].to_numpy()
    for point, answer in zip(points, got, strict=True):
        d = np.hypot(flow_map.x - point[0], flow_map.y - point[1])
        near = np.flatnonzero(fitted & (d <= 0.6))
        expected = near[np.lexsort((d[near], -q[near]))[0]] if near.size else -1
        assert answer == expected
    assert _Sampler(flow_map, 0.6).locations(np.empty((0, 2))).size == 0


def test_a_map_without_distributions_is_refused():
    empty = CliffMap.from_components([0.0, 1.0], [0.0, 0.0], [[], []], [[], []], [[], []],
                                     [0.5, 0.5], [1.0, 1.0], attrs={"step": 1.0})  # fmt: skip
    with pytest.raises(ValueError, match="no location with a distribution"):
        rollout(empty, start_state(0.0), 2.0)


def test_horizons_that_are_not_multiples_of_the_step_are_refused():
    """At Δt = 0.4 s a 1 s horizon would be scored at 0.8 s (round(2.5) = 2) under "1.0"."""
    rollouts = constant_velocity(start_state(0.0), 2.0)
    truth = np.zeros((1, 6, 2))
    with pytest.raises(ValueError, match="not a multiple of the step"):
        displacement_errors(rollouts, truth, [1.0], 0.4)
    assert displacement_errors(rollouts, truth, [1.2], 0.4)["FDE"].iloc[0] == pytest.approx(1.2)


def test_rollouts_count_the_steps_guided_by_the_map():
    flow_map = uniform_flow(0.0, extent=1.0)  # fitted locations only within 1 m of the origin
    out = rollout(flow_map, start_state(0.0, speed=1.0), 4.0, n_samples=3, random_state=0)
    # positions 0, 0.4, ..., 1.2 m are within 0.5 m of a location on [-1, 1]²: 4 guided steps
    np.testing.assert_array_equal(out.guided, [[4, 4, 4]])
    assert constant_velocity(start_state(0.0), 4.0).guided is None


@pytest.mark.slow
def test_cli_predict_refuses_an_empty_map_and_notes_tracks_off_the_map(tmp_path):
    from click.testing import CliRunner

    from cliffmap.cli.commands import cli

    empty = CliffMap.from_components([0.0, 1.0], [0.0, 0.0], [[], []], [[], []], [[], []],
                                     [0.5, 0.5], [1.0, 1.0], attrs={"step": 1.0})  # fmt: skip
    empty_nc, flow_nc = tmp_path / "empty.nc", tmp_path / "flow.nc"
    empty.save(empty_nc)
    uniform_flow(0.3, extent=5.0).save(flow_nc)
    tracks = pd.concat([straight_track(1, -4.0, 0.0, 0.2, 1.0), straight_track(2, 500, 0, 0, 1)])
    track_file = tmp_path / "tracks.csv"
    tracks[["time", "track_id", "x", "y", "speed", "theta"]].to_csv(
        track_file, header=False, index=False
    )
    runner = CliRunner()

    def run(map_file, *extra):
        args = ["predict", str(map_file), str(track_file), "--format", "thor", *extra]
        return runner.invoke(cli, [*args, "-o", str(tmp_path / "out.csv")])

    refused = run(empty_nc)
    assert refused.exit_code == 2
    assert refused.output.count("\n") == 1
    assert f"{empty_nc}: the map has no location with a distribution" in refused.output
    assert not (tmp_path / "out.csv").exists()
    stopped = run(flow_nc, "--outside", "stop", "--horizon", "2")
    assert stopped.exit_code == 0, stopped.output
    assert "note: 1 of 2 tracks never came within the sampling radius" in stopped.output
    assert "they stopped there" in stopped.output
    assert set(pd.read_csv(tmp_path / "out.csv")["track_id"]) == {1}


def band_flow(theta: float, x_band=(1.0, 3.0), sd=0.05, extra=None) -> CliffMap:
    """One strong flow of orientation ``theta`` on the 0.5 m locations of a band x in x_band."""
    g = np.arange(-10.0, 10.25, 0.5)
    gx, gy = np.meshgrid(np.arange(x_band[0], x_band[1] + 0.25, 0.5), g)
    n = gx.size
    weights, means, covs = [[1.0]] * n, [[[theta, 1.0]]] * n, [[np.diag([sd**2, 0.01])]] * n
    if extra is not None:  # a second, broad component beside the strong flow
        weights = [[0.5, 0.5]] * n
        means = [[[theta, 1.0], [extra, 1.0]]] * n
        covs = [[np.diag([sd**2, 0.01]), np.diag([1.0, 0.01])]] * n
    return CliffMap.from_components(gx.ravel(), gy.ravel(), weights, means, covs, np.ones(n),
                                    np.ones(n), attrs={"step": 0.5, "radius": 0.5})  # fmt: skip


def test_a_strong_flow_bends_the_rollout_onto_it():
    """Walking 0.6 rad right of a northward flow into its band: the rollouts turn north."""
    flow_map = band_flow(np.pi / 2)
    start = start_state(np.pi / 2 - 0.6, speed=1.0, x=1.5, y=-6.0)
    out = rollout(flow_map, start, 6.0, n_samples=20, random_state=3)
    cv = constant_velocity(start, 6.0)
    steps = np.diff(out.xy[0], axis=1)
    late = np.arctan2(steps[:, 8:, 1], steps[:, 8:, 0])  # after 3.2 s
    finite = np.isfinite(late)
    assert finite.any()
    off = np.abs(angle_difference(late[finite], np.pi / 2))  # constant velocity: 0.6 rad
    assert off.mean() < 0.06
    assert off.max() < 0.25
    # on the flow, left of where constant velocity would have taken the walker
    reached = out.xy[0, :, 8]
    assert np.all(reached[:, 0] < cv.xy[0, 0, 8, 0] - 0.5)


def test_the_ranking_puts_the_rollout_along_the_flow_first():
    """Half the mass a tight northward flow, half a broad eastward one: rank 1 goes north."""
    flow_map = band_flow(np.pi / 2, x_band=(-10.0, 10.0), extra=0.0)
    start = start_state(np.pi / 2, speed=1.0)
    out = rollout(flow_map, start, 4.0, n_samples=40, beta=4.0, random_state=5)
    steps = np.diff(out.xy[0], axis=1)
    off = np.abs(angle_difference(np.arctan2(steps[..., 1], steps[..., 0]), np.pi / 2)).mean(axis=1)
    rank = out.rank()[0]
    assert sorted(rank) == list(range(1, 41))
    assert off[rank == 1][0] <= np.percentile(off, 10)
    assert off[rank == 1][0] < off[rank == 40][0]
    best = out.most_likely()
    np.testing.assert_array_equal(best.xy[0, 0], out.xy[0, rank == 1][0])
    frame = out.to_frame()
    assert set(frame.loc[frame["rank"] == 1, "sample"]) == {int(np.flatnonzero(rank == 1)[0])}


def test_current_motion_as_the_published_code_takes_it():
    """History without the start row, heading the circular mean of the angles (0 when idle)."""
    track = straight_track(1, 0.0, 0.0, 1.0, 1.0)
    track.loc[8, ["speed", "theta"]] = [5.0, 3.0]  # the start row: left out
    track.loc[7, ["speed", "theta"]] = 0.0  # standing still, angle 0: counted as a heading
    got = current_motion(track, heading="angles", include_last=False, sigma=0.6).iloc[0]
    age = 3.2 - track["time"].to_numpy()[:8]
    g = np.exp(-0.5 * (age / 0.6) ** 2)
    theta = track["theta"].to_numpy()[:8]
    assert got["speed"] == pytest.approx(np.sum(g * track["speed"].to_numpy()[:8]) / g.sum())
    assert got["theta"] == pytest.approx(np.arctan2(g @ np.sin(theta), g @ np.cos(theta)))
    assert got["x"] == pytest.approx(track["x"].iloc[8])


def test_choose_first_takes_ties_in_map_order_and_nearest_ignores_the_ratio():
    from cliffmap.use.predict import _Sampler

    flow_map = CliffMap.from_components(
        x=[0.0, 0.3, 0.6], y=[0.0, 0.0, 0.0], weights=[[1.0]] * 3, means=[[[0.0, 1.0]]] * 3,
        covariances=[[np.diag([0.1, 0.1])]] * 3, motion_probability=[1.0] * 3,
        observation_ratio=[0.5, 0.5, 0.9], attrs={"step": 1.0},
    )  # fmt: skip
    point = np.array([[0.35, 0.0]])
    assert _Sampler(flow_map, 0.2, "first").locations(point)[0] == 1  # only 0.3 is near
    assert _Sampler(flow_map, 0.4, "first").locations(point)[0] == 2  # highest ratio
    flat = flow_map.dataset.assign(observation_ratio=("location", [0.5, 0.5, 0.5]))
    tied = CliffMap(flat)
    assert _Sampler(tied, 0.4, "first").locations(point)[0] == 0  # first of the tie
    assert _Sampler(tied, 0.4, "best").locations(point)[0] == 1  # nearest of the tie
    assert _Sampler(flow_map, 0.4, "nearest").locations(point)[0] == 1


def _thor_file(tracks: pd.DataFrame, path) -> None:
    tracks[["time", "track_id", "x", "y", "speed", "theta"]].to_csv(path, header=False, index=False)


@pytest.fixture
def truth_case(tmp_path):
    """A map of one flow, the first 3.2 s of three walkers and their whole tracks."""
    map_nc = tmp_path / "flow.nc"
    uniform_flow(0.2, extent=8.0).save(map_nc)
    whole = pd.concat([straight_track(10 + i, -6.0, i - 1.0, 0.2, 1.0, n=20) for i in range(3)])
    observed = whole.groupby("track_id").head(9)
    _thor_file(observed, tmp_path / "observed.csv")
    _thor_file(whole, tmp_path / "whole.csv")
    return map_nc, tmp_path


def _predict_cli(tmp_path, map_nc, *extra):
    from click.testing import CliRunner

    from cliffmap.cli.commands import cli

    args = ["predict", str(map_nc), str(tmp_path / "observed.csv"), "--format", "thor",
            "--horizon", "4", "-o", str(tmp_path / "out.csv"), *map(str, extra)]  # fmt: skip
    return CliRunner().invoke(cli, args)


def test_cli_predict_scores_against_the_truth_and_plots(truth_case):
    map_nc, tmp_path = truth_case
    done = _predict_cli(tmp_path, map_nc, "--truth", tmp_path / "whole.csv",
                        "--plot", tmp_path / "p.png", "--seed", "1")  # fmt: skip
    assert done.exit_code == 0, done.output
    lines = [line.split() for line in done.stdout.splitlines()]
    assert lines[0][:4] == ["horizon", "[s]", "tracks", "ADE"]
    rows = np.array([[float(v) for v in line] for line in lines[1:]])
    np.testing.assert_allclose(rows[:, 0], [0.8, 2.0, 2.8, 4.0])  # quarters of 4 s, in steps
    assert (rows[:, 1] == 3).all()
    assert (rows[:, 2:] < 0.1).all()  # walkers in their own flow (σθ = 0.05 rad)
    assert (rows[:, 4] <= rows[:, 2]).all()
    assert (rows[:, 5] <= rows[:, 3]).all()
    assert " ".join(lines[0][-6:]) == "mean path, then CV ADE FDE"
    assert rows.shape[1] == 12
    np.testing.assert_allclose(rows[:, 10:], rows[:, 8:10])  # no rollout left the map
    assert (tmp_path / "p.png").stat().st_size > 10_000
    out = pd.read_csv(tmp_path / "out.csv")
    assert list(out.columns) == ["track_id", "sample", "rank", "step", "time", "x", "y"]
    assert (out.groupby(["track_id", "rank"])["sample"].nunique() == 1).all()


def test_cli_predict_refuses_a_bad_truth_in_one_line(truth_case):
    map_nc, tmp_path = truth_case
    missing = _predict_cli(tmp_path, map_nc, "--truth", tmp_path / "nope.csv")
    assert missing.exit_code == 2
    assert missing.output.count("\n") == 1
    assert "nope.csv" in missing.output
    others = tmp_path / "others.csv"
    _thor_file(straight_track(99, 0.0, 0.0, 0.0, 1.0, n=20), others)
    unrelated = _predict_cli(tmp_path, map_nc, "--truth", others)
    assert unrelated.exit_code == 2
    assert unrelated.output.count("\n") == 1
    assert f"{others}: no track of the truth goes on" in unrelated.output
    assert not (tmp_path / "out.csv").exists()  # nothing written for a truth that scores nothing
    nowhere = tmp_path / "no-such-folder" / "p.png"
    unplottable = _predict_cli(tmp_path, map_nc, "--plot", nowhere)
    assert unplottable.exit_code == 2
    assert unplottable.output.count("\n") == 1
    assert "no-such-folder" in unplottable.output
    assert not (tmp_path / "out.csv").exists()  # refused before any work
    assert "Traceback" not in missing.output + unrelated.output + unplottable.output


@pytest.mark.slow
def test_cli_predict_with_the_progress_display_on(truth_case):
    """As a user runs it (no -q, bars redrawn at every update): the table, the figure, no noise."""
    import os
    import subprocess
    import sys

    map_nc, tmp_path = truth_case
    args = [sys.executable, "-m", "cliffmap", "predict", map_nc, tmp_path / "observed.csv",
            "--format", "thor", "--horizon", "4", "--truth", tmp_path / "whole.csv",
            "--plot", tmp_path / "p.svg", "-o", tmp_path / "o.csv"]  # fmt: skip
    env = {**os.environ, "TQDM_MININTERVAL": "0"}
    done = subprocess.run(list(map(str, args)), capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0].startswith("horizon [s]")
    assert len(done.stdout.splitlines()) == 5  # the header and four horizons
    assert "Traceback" not in done.stderr
    assert "Warning" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith(f"{tmp_path / 'o.csv'}: 3 tracks")
    assert (tmp_path / "p.svg").read_text().startswith("<?xml")


def test_mean_path_averages_the_rollouts_still_running():
    xy = np.zeros((1, 2, 4, 2))
    xy[0, 0, :, 0] = [0.0, 1.0, 2.0, 3.0]
    xy[0, 1, :, 0] = [0.0, 3.0, np.nan, np.nan]  # stopped after one step
    rollouts = Rollouts(np.array([7]), np.tile(np.arange(4.0), (1, 1)), xy)
    np.testing.assert_allclose(rollouts.mean_path().xy[0, 0, :, 0], [0.0, 2.0, 2.0, 3.0])
    xy[0, :, 2:] = np.nan
    assert np.isnan(Rollouts(rollouts.track_id, rollouts.time, xy).mean_path().xy[0, 0, 2:]).all()


def test_speed_blend_moves_to_the_maps_speed_and_mode_follows_the_nearest_component():
    """A flow at the walker's heading at 1 m/s: blended, a 0.5 m/s walker speeds up to it."""
    flow_map = uniform_flow(0.0, sd=0.01)
    start = start_state(0.0, speed=0.5)
    kept = rollout(flow_map, start, 4.0, n_samples=5, random_state=0)
    blended = rollout(flow_map, start, 4.0, n_samples=5, speed="blend", random_state=0)

    def pace(r):
        return np.hypot(*np.diff(r.xy[0], axis=1).transpose(2, 0, 1))

    np.testing.assert_allclose(pace(kept), 0.5 * 0.4)
    assert pace(blended)[:, -1].mean() == pytest.approx(1.0 * 0.4, abs=0.03)
    two = CliffMap.from_components(
        x=[0.0], y=[0.0], weights=[[0.7, 0.3]], means=[[[np.pi, 1.0], [0.3, 1.0]]],
        covariances=[[np.diag([0.5, 0.01])] * 2], motion_probability=[1.0],
        observation_ratio=[1.0], attrs={"step": 1.0},
    )  # fmt: skip
    mode = rollout(two, start_state(0.0, speed=0.01), 0.4, n_samples=4, draw="mode",
                   radius=0.5, random_state=0)  # fmt: skip
    step = mode.xy[0, :, 1] - mode.xy[0, :, 0]
    lam = np.exp(-(0.3**2))  # the component at 0.3 rad: π_j exp(-β Δθ²) beats the heavier one at π
    expected = np.arctan2(lam * np.sin(0.3), lam * np.cos(0.3) + 1 - lam)
    np.testing.assert_allclose(np.arctan2(step[:, 1], step[:, 0]), expected, atol=1e-9)


def test_rollouts_draw_headings_from_the_flows_not_the_background_unless_asked():
    """One flow (π 0.7) and the background (0.3): every draw is the flow's; ``draw="all"``
    (the published code's sampling) also draws the background, about 0.3 of 4000 draws,
    spread over the circle."""
    from cliffmap.swgmm import UNDIRECTED
    from cliffmap.use.predict import _Sampler

    flow_map = CliffMap.from_components(
        [0.0], [0.0], [[0.7, 0.3]], [[[1.0, 1.0], [0.0, 1.0]]],
        [[np.diag([0.05**2, 0.01]), np.diag([UNDIRECTED**2, 0.25])]], np.ones(1), np.ones(1),
    )  # fmt: skip
    sampler, where = _Sampler(flow_map, 0.5), np.zeros(4000, dtype=np.int64)
    theta, _ = sampler.velocities(where, np.random.default_rng(0))
    assert np.abs(angle_difference(theta, 1.0)).max() < 5 * 0.05
    theta, _ = sampler.velocities(where, np.random.default_rng(0), flows_only=False)
    away = np.abs(angle_difference(theta, 1.0)) > 5 * 0.05
    # a uniform draw lands outside the arc of 0.5 rad about the flow with probability 1 - 0.5/2π
    assert away.mean() == pytest.approx(0.3 * (1 - 0.5 / (2 * np.pi)), abs=0.02)
    quarters = np.histogram(angle_difference(theta[away], 1.0), bins=4, range=(-np.pi, np.pi))[0]
    assert quarters.min() > 200  # about 300, 255, 255, 300: the whole circle
    with pytest.raises(ValueError, match="draw must be one of"):
        rollout(flow_map, start_state(0.0), 0.4, draw="everything")


def test_a_location_with_no_directed_component_is_drawn_from_as_it_is():
    """Every component undirected (a flow widened past σθ = 2π): headings anywhere, never NaN."""
    from cliffmap.swgmm import UNDIRECTED
    from cliffmap.use.predict import _Sampler

    wide, flat = np.diag([1.2 * UNDIRECTED**2, 0.01]), np.diag([UNDIRECTED**2, 0.25])
    narrow = np.diag([0.01, 0.01])
    flow_map = CliffMap.from_components(
        [0.0, 5.0],
        [0.0, 0.0],
        [[0.86, 0.14, 0.0], [0.5, 0.36, 0.14]],
        [[[1.0, 1.0], [0.0, 1.0], [0.0, 0.0]], [[1.0, 1.0], [2.0, 1.0], [0.0, 1.0]]],
        [[wide, flat, np.full((2, 2), np.nan)], [narrow, narrow, flat]],
        np.ones(2),
        np.ones(2),
    )  # fmt: skip  the second location pads the first to three components
    theta, rho = _Sampler(flow_map, 0.5).velocities(
        np.zeros(2000, dtype=np.int64), np.random.default_rng(0)
    )
    assert np.isfinite(theta).all()
    assert np.isfinite(rho).all()
    assert np.histogram(theta, bins=4, range=(0, 2 * np.pi))[0].min() > 400
    paths = rollout(flow_map, start_state(0.0, speed=0.1), 2.0, radius=0.5, random_state=0)
    assert np.isfinite(paths.xy).all()


def test_continued_goes_on_from_where_the_rollout_stopped_with_the_other_steps():
    """A path stopped after step 1 goes on by the baseline's later steps; one never moved is it."""
    from cliffmap.use.predict import Rollouts

    times = np.array([[0.0, 1.0, 2.0, 3.0]] * 2)
    path = np.array(
        [
            [[0, 0], [1, 1], [np.nan, np.nan], [np.nan, np.nan]],
            [[5, 5], [np.nan, np.nan], [np.nan, np.nan], [np.nan, np.nan]],
        ],
        float,
    )
    path[1, 0] = np.nan  # never moved at all
    line = np.array([[[0, 0], [1, 0], [2, 0], [3, 0]], [[5, 5], [5, 6], [5, 7], [5, 8]]], float)
    out = Rollouts(np.array([1, 2]), times, path[:, None]).continued(
        Rollouts(np.array([1, 2]), times, line[:, None])
    )
    np.testing.assert_allclose(out.xy[0, 0], [[0, 0], [1, 1], [2, 1], [3, 1]])
    np.testing.assert_allclose(out.xy[1, 0], line[1])
