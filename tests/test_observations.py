"""Velocities from tracks: real time steps, midpoints, duplicates, unsorted rows, jumps, gaps."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cliffmap.errors import InputError
from cliffmap.observations import concatenate, validate, velocities_from_tracks


def _tracks(rows):
    frame = pd.DataFrame(rows, columns=["track_id", "time", "x", "y"])
    frame.index = pd.RangeIndex(1, len(frame) + 1, name="row")
    return frame


def test_real_time_step_and_midpoint():
    obs = velocities_from_tracks(_tracks([(1, 0.0, 0.0, 0.0), (1, 2.0, 2.0, 2.0)]))
    assert obs["speed"].iloc[0] == pytest.approx(np.sqrt(2))
    assert obs["theta"].iloc[0] == pytest.approx(np.pi / 4)
    assert obs[["time", "x", "y"]].iloc[0].tolist() == [1.0, 1.0, 1.0]
    assert obs.index.tolist() == [2]


def test_unsorted_rows_duplicates_and_zero_steps():
    rows = [
        (2, 1.0, 5.0, 1.0),
        (1, 1.0, 1.0, 0.0),
        (1, 0.0, 0.0, 0.0),
        (1, 1.0, 1.0, 0.0),  # duplicate detection
        (1, 2.0, 1.0, 1.0),
        (1, 2.0, 1.0, 1.5),  # same time, another place: a zero time step
        (2, 0.0, 6.0, 1.0),
    ]
    obs = velocities_from_tracks(_tracks(rows))
    assert obs.attrs["dropped"]["duplicate detections"] == 1
    assert obs.attrs["dropped"]["zero time steps"] == 1
    by_track = obs.groupby("track_id")["theta"].apply(list)
    np.testing.assert_allclose(by_track[1], [0.0, np.pi / 2])
    np.testing.assert_allclose(by_track[2], [np.pi])
    assert np.isfinite(obs.to_numpy(dtype=float)).all()


def test_jumps_and_gaps_give_no_velocity():
    rows = [(1, 0.0, 0.0, 0.0), (1, 1.0, 1.0, 0.0), (1, 2.0, 50.0, 0.0), (1, 30.0, 51.0, 0.0)]
    obs = velocities_from_tracks(_tracks(rows), max_speed=5.0, max_gap=10.0)
    assert len(obs) == 1
    assert obs.attrs["dropped"] == {
        "duplicate detections": 0, "zero time steps": 0, "jumps": 1, "gaps": 1,
    }  # fmt: skip


def test_dithering_keeps_standing_still_as_no_motion():
    rows = [(1, 0.0, 0.0, 0.0), (1, 1.0, 0.0, 0.0), (1, 2.0, 1.0, 0.0)]
    obs = velocities_from_tracks(_tracks(rows), resolution=0.1, random_state=0)
    assert obs["speed"].iloc[0] == 0.0
    assert obs["speed"].iloc[1] == pytest.approx(1.0, abs=0.1)
    assert obs["speed"].iloc[1] != 1.0


def test_validate_names_the_row_of_a_bad_value():
    frame = pd.DataFrame(
        {"time": [0.0, 1, 2], "x": [0.0, 1, 2], "y": [0.0, 0, 0], "theta": [0.0, 1, 2],
         "speed": [1.0, 250.0, 1.0]},
        index=pd.Index([10, 11, 12], name="row"),
    )  # fmt: skip
    with pytest.raises(InputError, match=r"f\.csv, row 11, column speed: .*wrong units"):
        validate(frame, "f.csv", max_speed=100.0)
    frame.loc[12, "x"] = np.inf
    with pytest.raises(InputError, match="row 12, column x"):
        validate(frame, "f.csv")


def test_concatenated_epoch_sessions_keep_their_times():
    """Unix epoch times are one clock: kept; relative clocks follow every epoch session."""

    def session(start):
        frame = pd.DataFrame({"time": [start, start + 10.0], "x": 0.0, "y": 0.0, "theta": 0.0,
                              "speed": 1.0, "track_id": [1, 1]})  # fmt: skip
        frame.attrs.update(sensor="fixed", period=0.5, source="s")
        return frame

    nine, one_pm, run = session(1.35e9 + 9 * 3600), session(1.35e9 + 13 * 3600), session(0.0)
    joined = concatenate([nine, one_pm])
    assert joined["time"].tolist() == [*nine["time"], *one_pm["time"]]
    assert joined.attrs["shifts"] == [0.0, 0.0]
    joined = concatenate([run, nine, one_pm])  # the run after the last epoch session
    assert joined["time"].tolist()[:2] == [1.35e9 + 13 * 3600 + 10.5, 1.35e9 + 13 * 3600 + 20.5]
    assert joined.attrs["shifts"][1:] == [0.0, 0.0]


def test_concatenated_sessions_do_not_overlap_in_time():
    a = pd.DataFrame({"time": [0.0, 10.0], "x": 0.0, "y": 0.0, "theta": 0.0, "speed": 1.0,
                      "track_id": [1, 1]})  # fmt: skip
    b = a.copy()
    for f in (a, b):
        f.attrs.update(sensor="fixed", period=0.5, source="s")
    both = concatenate([a, b])
    assert both["time"].tolist() == [0.0, 10.0, 10.5, 20.5]
    assert both.attrs["shifts"] == [0.0, 10.5]
    assert both["track_id"].nunique() == 2
    b.attrs["sensor"] = "stations"
    with pytest.raises(InputError, match="different sensors"):
        concatenate([a, b])
