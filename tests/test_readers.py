"""Tests of the observation readers (cliffmap.io) on the real data and on hostile input."""

from __future__ import annotations

import gzip
import random
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cliffmap.errors import InputError
from cliffmap.io import FORMATS, detect_format, read
from cliffmap.io.observations.edinburgh import MAX_SPEED
from conftest import data_path, data_root

DATA = data_root()
PIXEL = 0.0247
FPS = 9.0
data = data_path


def write(tmp_path: Path, content: str | bytes, name: str = "obs.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def raises_at(path: Path, fmt: str, row: int | None, column: str | None, **options) -> str:
    """Read ``path``, expecting an InputError at ``row`` and ``column``; its message."""
    with pytest.raises(InputError) as info:
        read(path, fmt, **options)
    error = info.value
    assert error.path == str(path)
    assert str(path) in str(error)
    assert error.row == row, str(error)
    assert error.column == column, str(error)
    return error.message


def check_table(frame: pd.DataFrame, fmt: str, path: Path, *, sensor: str = "fixed") -> None:
    """The common contract of every reader's result."""
    assert list(frame.columns[:5]) == ["time", "x", "y", "theta", "speed"]
    assert all(frame[c].dtype == np.float64 for c in frame.columns[:5])
    assert frame.index.name == "row"
    assert frame.index.min() >= 1
    assert np.all(np.isfinite(frame[list(frame.columns[:5])].to_numpy()))
    assert frame["theta"].between(0, 2 * np.pi, inclusive="left").all()
    assert (frame["speed"] >= 0).all()
    assert frame.attrs["sensor"] == sensor
    assert frame.attrs["format"] == fmt
    assert frame.attrs["source"] == str(Path(path).resolve())
    assert frame.attrs["period"] > 0
    assert isinstance(frame.attrs["dequantized"], bool)


# --------------------------------------------------------------------------- real data


def test_formats_names():
    assert list(FORMATS) == [
        "auto",
        "csv",
        "edinburgh",
        "atc",
        "thor",
        "thor-magni",
        "lhmp",
        "eth-ucy",
        "station",
        "rosbag",
    ]
    assert FORMATS["lhmp"] is FORMATS["thor"]


@pytest.mark.slow
def test_edinburgh_first_velocity_by_hand():
    path = data("edinburgh-forum/tracks.26Aug.txt")
    frame = read(path, "edinburgh", dequantize=False)
    check_table(frame, "edinburgh", path)
    assert frame.attrs["dequantized"] is False
    # TRACK.R1 on line 4 starts [624 386 922];[626 380 923];[624 375 924]
    first = frame.iloc[0]
    assert frame.index[0] == 4
    assert first["track_id"] == 1
    vx, vy = 2 * PIXEL * FPS, 6 * PIXEL * FPS  # y flipped: 386 -> 380 px is upwards
    assert first["time"] == pytest.approx((922 + 923) / 2 / FPS)
    assert first["x"] == pytest.approx(625 * PIXEL)
    assert first["y"] == pytest.approx((480 - 383) * PIXEL)
    assert first["speed"] == pytest.approx(np.hypot(vx, vy))
    assert first["theta"] == pytest.approx(np.arctan2(vy, vx))
    second = frame.iloc[1]  # (626, 380) -> (624, 375): left and up
    assert second["theta"] == pytest.approx(np.arctan2(5, -2))
    assert frame.attrs["period"] == pytest.approx(1 / FPS)


@pytest.mark.slow
def test_edinburgh_24aug_quirks_rows_and_zero_speed():
    # no '%' on line 1, ']; [' separators, a blank line between tracks, R56/R57 absent
    path = data("edinburgh-forum/tracks.24Aug.txt")
    frame = read(path)
    check_table(frame, "edinburgh", path)
    assert frame.attrs["dequantized"] is True
    assert set(frame.loc[4, "track_id"]) == {1}
    assert set(frame.loc[7, "track_id"]) == {2}
    assert not {56, 57} & set(frame["track_id"])
    # R1 starts [468 8 60]; [468 8 61]: no pixel motion, kept as a zero-speed observation
    assert frame.iloc[0]["speed"] == 0.0
    assert frame.iloc[0]["time"] == pytest.approx(60.5 / FPS)
    assert frame.attrs["dropped"]["jumps"] > 0


@pytest.mark.slow
def test_edinburgh_dequantize_and_max_speed():
    path = data("edinburgh-forum/tracks.04Jan.txt")
    raw = read(path, dequantize=False, max_speed=None)
    dithered = read(path, max_speed=None)
    assert dithered.equals(read(path, max_speed=None, random_state=0))
    assert not dithered.equals(read(path, max_speed=None, random_state=1))
    assert raw.index.equals(dithered.index)
    # each coordinate moves by at most half a pixel at both ends: |Δv| <= 1 px / frame
    for component in (np.cos, np.sin):
        delta = component(dithered["theta"]) * dithered["speed"]
        delta -= component(raw["theta"]) * raw["speed"]
        assert np.abs(delta).max() <= PIXEL * FPS + 1e-9
    distinct = [len(f[["theta", "speed"]].drop_duplicates()) / len(f) for f in (raw, dithered)]
    assert distinct[0] < 0.5 < 0.9 < distinct[1]
    limited = read(path)
    assert limited["speed"].max() <= MAX_SPEED
    assert len(limited) + limited.attrs["dropped"]["jumps"] == len(dithered)


@pytest.mark.slow
def test_edinburgh_gz_and_speed(tmp_path):
    path = data("edinburgh-forum/tracks.04Jan.txt")
    packed = tmp_path / "tracks.04Jan.txt.gz"
    packed.write_bytes(gzip.compress(path.read_bytes()))
    assert detect_format(packed) == "edinburgh"
    assert read(packed).equals(read(path))
    biggest = data("edinburgh-forum/tracks.27Aug.txt")
    start = time.perf_counter()
    read(biggest)
    assert time.perf_counter() - start < 5.0  # about 0.3 s on a laptop


def test_atc_1hz_values():
    path = data("atc-20121024-1hz/split_data_random/atc-1024-9_train.csv")
    frame = read(path, "atc")
    check_table(frame, "atc", path)
    raw = pd.read_csv(path, header=None)
    assert len(frame) == len(raw) == 14942
    assert list(frame.index[:3]) == [1, 2, 3]
    # line 1: 1351038020.969,9190600,-37.262,-3.161,0.903,2.798
    assert frame.loc[1, ["time", "x", "y", "speed", "theta"]].tolist() == pytest.approx(
        [1351038020.969, -37.262, -3.161, 0.903, 2.798]
    )
    assert frame.loc[1, "track_id"] == 9190600
    negative = np.flatnonzero(raw[5] < 0)[0]
    assert frame.iloc[negative]["theta"] == pytest.approx(raw[5].iloc[negative] + 2 * np.pi)
    assert frame.attrs["period"] == pytest.approx(1.0, abs=0.01)


def test_atc_full_rate_layout_in_millimetres(tmp_path):
    lines = [
        "1351065600.012,100,1000,-2000,1700,1200,-1.5708,0.1",
        "1351065600.045,100,1040,-2000,1700,1210,0.0,0.1",
    ]
    path = write(tmp_path, "\n".join(lines) + "\n")
    assert detect_format(path) == "atc"
    frame = read(path)
    check_table(frame, "atc", path)
    assert frame["x"].tolist() == pytest.approx([1.0, 1.04])
    assert frame["y"].tolist() == pytest.approx([-2.0, -2.0])
    assert frame["speed"].tolist() == pytest.approx([1.2, 1.21])
    assert frame["theta"].tolist() == pytest.approx([2 * np.pi - 1.5708, 0.0])


def test_thor_and_lhmp():
    path = data("thor-cliff-lhmp/trajectories/thor1_exp-1-run-2.csv")
    assert not path.read_bytes().endswith(b"\n")
    frame = read(path, "thor")
    check_table(frame, "thor", path)
    raw = pd.read_csv(path, header=None)
    assert len(frame) == len(raw) == 2180
    # line 3: 0.84,12001,-0.069,-3.509,0.0,0.0 -- standing still, kept
    assert frame.loc[3, "speed"] == 0.0
    assert (frame["speed"] == 0).sum() == (raw[4] == 0).sum() > 0
    assert frame.attrs["period"] == pytest.approx(0.41, abs=0.01)
    assert read(path, "lhmp").attrs["format"] == "lhmp"


def test_tracker_glitches_in_given_speeds_are_dropped_and_counted():
    path = data("thor-cliff-lhmp/trajectories/thor3_exp-3-run-2.csv")
    frame = read(path, "thor")
    assert frame.attrs["dropped"] == {"speeds above 10 m/s": 2}  # rows at 432 and 189 m/s
    assert 1614 not in frame.index
    assert 2131 not in frame.index
    stricter = read(path, "thor", max_speed=5)
    assert stricter.attrs["dropped"]["speeds above 5 m/s"] > 2
    with pytest.raises(InputError, match=r"row 1614, column speed.*wrong units"):
        read(path, "thor", max_speed=1000)  # what is left above 100 m/s is refused


@pytest.mark.slow
def test_thor_magni():
    path = data("thor-magni-sc1/A.csv")
    frame = read(path, "thor-magni")
    check_table(frame, "thor-magni", path)
    raw = pd.read_csv(path)
    raw.index = raw.index + 2  # line 1 is the header
    # one velocity per step of an agent: not at its first row, not across a gap or a jump
    first_rows = raw.sort_values(["ag_id", "Time"]).groupby("ag_id").head(1).index
    assert not set(first_rows) & set(frame.index)
    assert 0.98 * len(raw) < len(frame) < len(raw)
    later = raw.loc[frame.index]
    # the file's velocity is the backward difference at the later row: the same numbers,
    # except after a skipped sample, where the file says 0
    regular = (later["speed"] > 0).to_numpy()
    assert regular.mean() > 0.95
    np.testing.assert_allclose(frame["speed"][regular], later["speed"][regular], atol=2e-5)
    expected = np.mod(np.arctan2(later["y_speed"], later["x_speed"]), 2 * np.pi)
    moving = regular & (frame["speed"] > 1e-3).to_numpy()
    np.testing.assert_allclose(
        np.angle(np.exp(1j * (frame["theta"][moving] - expected[moving]))), 0, atol=1e-3
    )
    assert (frame["x"] != later["x"]).mean() > 0.5  # placed at the step's midpoint
    assert frame["speed"].max() <= 4.5
    assert frame["track_id"].iloc[0].startswith("Helmet_")
    assert frame.attrs["period"] == pytest.approx(0.4, abs=1e-6)


def test_eth_ucy_frame_rate():
    path = data("eth-ucy/ETH/seq_eth/obsmat.txt")
    frame = read(path, "eth-ucy")
    check_table(frame, "eth-ucy", path)
    # line 1: 780 1 8.4568443 0 3.5880664 1.6717144 0 0.17629183; frame step 6 -> 15 fps
    first = frame.loc[1]
    assert first["time"] == pytest.approx(780 / 15)
    assert first[["x", "y"]].tolist() == pytest.approx([8.4568443, 3.5880664])
    assert first["speed"] == pytest.approx(np.hypot(1.6717144, 0.17629183))
    assert first["theta"] == pytest.approx(np.arctan2(0.17629183, 1.6717144))
    assert frame.attrs["period"] == pytest.approx(0.4)
    assert read(path, frame_rate=25)["time"].iloc[0] == pytest.approx(780 / 25)
    hotel = read(data("eth-ucy/ETH/seq_hotel/obsmat.txt"))
    assert hotel.attrs["period"] == pytest.approx(0.4)


def test_station():
    path = data("wind-wada2010/air.csv")
    frame = read(path, "station")
    check_table(frame, "station", path, sensor="stations")
    assert "station_id" in frame
    assert "track_id" not in frame
    # line 1: 74752,0.45,0.42,-0.02,-0.05,1
    first = read(path, "station", dequantize=False).loc[1]
    assert first["time"] == pytest.approx(74.752)
    assert first["speed"] == pytest.approx(np.hypot(-0.02, -0.05))
    assert first["theta"] == pytest.approx(np.arctan2(-0.05, -0.02) + 2 * np.pi)
    assert first["station_id"] == 1
    # dithered: within ±0.005 m/s of the reading in u and v, calm stays calm
    dithered = frame.loc[1]
    u, v = (
        dithered["speed"] * np.cos(dithered["theta"]),
        dithered["speed"] * np.sin(dithered["theta"]),
    )
    assert abs(u + 0.02) <= 0.005
    assert abs(v + 0.05) <= 0.005
    assert frame.attrs["dequantized"]
    raw = read(path, "station", dequantize=False)
    assert ((raw["speed"] == 0) == (frame["speed"] == 0)).all()
    assert raw["speed"].nunique() < 200 < frame["speed"].nunique()
    assert frame["station_id"].nunique() == 30
    assert frame.attrs["period"] == pytest.approx(0.25, abs=0.01)
    assert read(path, time_unit="s")["time"].iloc[0] == 74752.0


def _real_files() -> list:
    """(file, expected format or None for a file auto must refuse)."""
    if DATA is None:
        return []
    expected = {
        "edinburgh-forum/tracks.*.txt": "edinburgh",
        "atc-20121024-1hz/split_data_random/*.csv": "atc",
        "thor-cliff-lhmp/trajectories/*.csv": "thor",
        "thor-magni-sc1/*.csv": "thor-magni",
        "eth-ucy/*/*/obsmat.txt": "eth-ucy",
        "wind-wada2010/*.csv": "station",
        "thor-cliff-lhmp/reference_cliffmaps/*.csv": None,
        "atc-20121024-1hz/reference_cliffmaps_online/*.csv": None,
        "pedsim-cliffmap-matlab/*.csv": None,
    }
    # reading a whole file of more than 1 MB (all but the Edinburgh days, which are
    # only detected here) takes a quarter of a second or more: those are slow
    return [
        pytest.param(
            str(path.relative_to(DATA)),
            fmt,
            marks=[pytest.mark.slow] if fmt not in (None, "edinburgh") and big else [],
        )
        for pattern, fmt in expected.items()
        for path in sorted(DATA.glob(pattern))
        for big in [path.stat().st_size > 1_000_000]
    ]


@pytest.mark.parametrize(("relative", "fmt"), _real_files() or [("missing", None)])
def test_auto_detects_every_real_file(relative, fmt):
    path = data(relative)
    if fmt is None:
        with pytest.raises(InputError, match=r"CLiFF-map|cannot tell the format"):
            detect_format(path)
        return
    assert detect_format(path) == fmt
    if "edinburgh" not in relative:  # Edinburgh days are read by the tests above
        assert read(path).attrs["format"] == fmt


# --------------------------------------------------------------------------- hostile input

# one valid line per headerless format, the names of its fields, its delimiter
LAYOUTS = {
    "atc": (
        "1351038020.969,9190600,-37.262,-3.161,0.903,2.798",
        ("time", "person_id", "x", "y", "speed", "motion_angle"),
    ),
    "thor": (
        "0.02,12001,-0.046,-3.443,0.141,2.356",
        ("time", "person_id", "x", "y", "speed", "motion_angle"),
    ),
    "lhmp": (
        "0.43,12001,-0.077,-3.491,0.1,-1.571",
        ("time", "person_id", "x", "y", "speed", "motion_angle"),
    ),
    "station": ("74752,0.45,0.42,-0.02,-0.05,1", ("time", "x", "y", "u", "v", "location_id")),
    "eth-ucy": (
        "   7.8000000e+02   1.0000000e+00   8.4568443e+00   0.0000000e+00"
        "   3.5880664e+00   1.6717144e+00   0.0000000e+00   1.7629183e-01",
        ("frame", "pedestrian_id", "pos_x", "pos_z", "pos_y", "v_x", "v_z", "v_y"),
    ),
}


def _fields(fmt: str) -> list[str]:
    line, _ = LAYOUTS[fmt]
    return line.split() if fmt == "eth-ucy" else line.split(",")


def _join(fmt: str, fields: list[str]) -> str:
    return "   ".join(fields) if fmt == "eth-ucy" else ",".join(fields)


def _corrupt(fmt: str, index: int, token: str) -> str:
    fields = _fields(fmt)
    fields[index] = token
    return _join(fmt, fields)


def _file(fmt: str, bad: str, at: int = 3) -> str:
    """Four valid lines with line ``at`` (1-based) replaced by ``bad``."""
    lines = [LAYOUTS[fmt][0]] * 4
    lines[at - 1] = bad
    return "\n".join(lines) + "\n"


HEADERLESS = list(LAYOUTS)


@pytest.mark.parametrize("fmt", HEADERLESS)
def test_headerless_valid_file_and_blank_lines(tmp_path, fmt):
    good = LAYOUTS[fmt][0]
    path = write(tmp_path, f"{good}\n\n{good}\n   \n{good}")
    frame = read(path, fmt)
    assert list(frame.index) == [1, 3, 5]


@pytest.mark.parametrize("fmt", HEADERLESS)
def test_headerless_gzip_and_crlf(tmp_path, fmt):
    content = _file(fmt, LAYOUTS[fmt][0])
    plain = read(write(tmp_path, content), fmt)
    packed = write(tmp_path, gzip.compress(content.replace("\n", "\r\n").encode()), "o.gz")
    assert read(packed, fmt).equals(plain)
    assert detect_format(packed) == ("thor" if fmt == "lhmp" else fmt)
    lone = write(tmp_path, content.replace("\n", "\r", 1))
    assert "carriage return" in raises_at(lone, fmt, 1, LAYOUTS[fmt][1][-1])


@pytest.mark.parametrize("fmt", HEADERLESS)
@pytest.mark.parametrize(
    ("case", "column_index", "message"),
    [
        ("text", 2, "'abc' is not a number"),
        ("nan", 3, "not finite"),
        ("inf", 0, "not finite"),
        ("short", None, "fields, expected"),
        ("long", None, "fields, expected"),
    ],
)
def test_headerless_malformed_line(tmp_path, fmt, case, column_index, message):
    names = LAYOUTS[fmt][1]
    fields = _fields(fmt)
    if case == "short":
        bad, column = _join(fmt, fields[:-1]), names[-1]
    elif case == "long":
        bad, column = _join(fmt, [*fields, "1"]), str(len(names) + 1)
    else:
        token = {"text": "abc", "nan": "nan", "inf": "-inf"}[case]
        bad, column = _corrupt(fmt, column_index, token), names[column_index]
    path = write(tmp_path, _file(fmt, "\n" + bad))  # a blank line before: bad line is 4
    assert message in raises_at(path, fmt, 4, column)


@pytest.mark.parametrize("fmt", HEADERLESS)
def test_headerless_first_line_wrong(tmp_path, fmt):
    names = LAYOUTS[fmt][1]
    header = ",".join(names) if fmt != "eth-ucy" else " ".join(names)
    path = write(tmp_path, _file(fmt, header, at=1))
    assert "is not a number" in raises_at(path, fmt, 1, names[0])
    wrong = ";".join(_fields(fmt)) if fmt != "eth-ucy" else ",".join(_fields(fmt))
    path = write(tmp_path, _file(fmt, wrong, at=1))
    assert "1 field, expected" in raises_at(path, fmt, 1, names[1])


@pytest.mark.parametrize("fmt", HEADERLESS)
def test_headerless_missing_value_and_non_utf8(tmp_path, fmt):
    names = LAYOUTS[fmt][1]
    good = LAYOUTS[fmt][0]
    if fmt != "eth-ucy":
        path = write(tmp_path, _file(fmt, _corrupt(fmt, 2, "")))
        assert raises_at(path, fmt, 3, names[2]) == "value is missing"
    bad = _corrupt(fmt, 3, "1\xff2").encode("latin-1")
    path = write(tmp_path, (good + "\n").encode() + bad + b"\n")
    assert "not UTF-8" in raises_at(path, fmt, 2, names[3])


@pytest.mark.parametrize("fmt", [*HEADERLESS, "thor-magni", "edinburgh", "csv"])
def test_empty_missing_and_directory(tmp_path, fmt):
    options = {"vx": "vx", "vy": "vy"} if fmt == "csv" else {}
    for content in ("", "\n \n"):
        assert raises_at(write(tmp_path, content), fmt, None, None, **options) == "file is empty"
    assert raises_at(tmp_path / "absent.csv", fmt, None, None, **options) == "no such file"
    assert raises_at(tmp_path, fmt, None, None, **options) == "is a directory, not a file"


@pytest.mark.parametrize("fmt", ["atc", "thor"])
def test_speed_angle_values(tmp_path, fmt):
    path = write(tmp_path, _file(fmt, _corrupt(fmt, 4, "-0.5")))
    assert raises_at(path, fmt, 3, "speed") == "negative speed"
    path = write(tmp_path, _file(fmt, _corrupt(fmt, 5, "135.0")))
    assert "degrees?" in raises_at(path, fmt, 3, "motion_angle")
    path = write(tmp_path, _file(fmt, _corrupt(fmt, 1, "12.5")))
    assert "whole number" in raises_at(path, fmt, 3, "person_id")


def test_station_and_eth_ids_and_options(tmp_path):
    path = write(tmp_path, _file("station", _corrupt("station", 5, "2.5")))
    assert "whole number" in raises_at(path, "station", 3, "location_id")
    path = write(tmp_path, _file("station", LAYOUTS["station"][0]))
    assert "time_unit" in raises_at(path, "station", None, None, time_unit="h")
    path = write(tmp_path, _file("eth-ucy", _corrupt("eth-ucy", 1, "1.5")))
    assert "whole number" in raises_at(path, "eth-ucy", 3, "pedestrian_id")
    path = write(tmp_path, _file("eth-ucy", LAYOUTS["eth-ucy"][0]))
    assert "frame_rate" in raises_at(path, "eth-ucy", None, None, frame_rate=-1)


MAGNI_HEADER = "Time,ag_id,x,y,speed,x_speed,y_speed,theta_delta,data_label"
MAGNI_LINE = "0.01,Helmet_1,-7.991089,-1.329348,0.5,0.3,-0.4,-0.927295,Visitors-Alone"


@pytest.mark.parametrize(
    ("content", "row", "column", "message"),
    [
        (MAGNI_HEADER.replace(",y_speed", "") + "\n" + MAGNI_LINE, 1, "y_speed", "missing"),
        (MAGNI_HEADER + "\n", 2, None, "a header but no data rows"),
        (MAGNI_HEADER + "\n" + MAGNI_LINE.replace("0.5", "-0.5"), 2, "speed", "negative speed"),
        (MAGNI_HEADER + "\n" + MAGNI_LINE.replace("0.5", "fast"), 2, "speed", "not a number"),
        (MAGNI_HEADER + "\n" + MAGNI_LINE.replace("0.3", "NaN"), 2, "x_speed", "not finite"),
        (MAGNI_HEADER + f"\n{MAGNI_LINE}\n\n" + MAGNI_LINE[:-15], 4, "data_label", "8 fields"),
        (MAGNI_HEADER.replace(",", ";") + "\n" + MAGNI_LINE, 1, "Time", "missing"),
    ],
)
def test_thor_magni_hostile(tmp_path, content, row, column, message):
    path = write(tmp_path, content)
    assert message in raises_at(path, "thor-magni", row, column)


def test_thor_magni_non_utf8_id(tmp_path):
    path = write(
        tmp_path, (MAGNI_HEADER + "\n" + MAGNI_LINE.replace("_1", "\xe9")).encode("cp1252")
    )
    assert "not UTF-8" in raises_at(path, "thor-magni", 2, "ag_id")


def test_thor_magni_valid(tmp_path):
    """Velocities from the positions: (0.12, -0.16) m in 0.4 s, at the midpoint."""
    second = "0.41,Helmet_1,-7.871089,-1.489348,0.5,0.3,-0.4,-0.927295,Visitors-Alone"
    path = write(tmp_path, f"{MAGNI_HEADER}\n{MAGNI_LINE}\n\n{second}\n")
    frame = read(path)
    assert list(frame.index) == [4]
    assert frame["theta"].iloc[0] == pytest.approx(2 * np.pi - 0.927295, abs=1e-6)
    assert frame["speed"].iloc[0] == pytest.approx(0.5)
    assert frame["x"].iloc[0] == pytest.approx(-7.931089)
    single = write(tmp_path, f"{MAGNI_HEADER}\n{MAGNI_LINE}\n")
    with pytest.raises(InputError, match="no velocity"):
        read(single)


# --------------------------------------------------------------------------- generic csv


def test_csv_components_and_sniffed_delimiter(tmp_path):
    for delimiter in (",", ";", "\t"):
        content = "t,x,y,vx,vy\n0,1,2,1,0\n\n1,2,2,0,-1\n".replace(",", delimiter)
        path = write(tmp_path, content)
        frame = read(path, "csv", vx="vx", vy="vy")
        check_table(frame, "csv", path)
        assert list(frame.index) == [2, 4]
        assert frame["theta"].tolist() == pytest.approx([0.0, 1.5 * np.pi])
        assert frame["speed"].tolist() == pytest.approx([1.0, 1.0])
        assert frame.attrs["period"] == 1.0
    assert detect_format(path) == "csv"


def test_csv_units_and_compass_angles(tmp_path):
    path = write(tmp_path, "time,px,py,spd,heading\n0,100,200,3.6,90\n1000,100,200,36,0\n")
    frame = read(
        path,
        "csv",
        t="time",
        x="px",
        y="py",
        speed="spd",
        angle="heading",
        time_unit="ms",
        position_unit="cm",
        speed_unit="km/h",
        angle_unit="deg",
        angle_convention="cw-from-north",
    )
    assert frame["time"].tolist() == [0.0, 1.0]
    assert frame[["x", "y"]].iloc[0].tolist() == pytest.approx([1.0, 2.0])
    assert frame["speed"].tolist() == pytest.approx([1.0, 10.0])
    assert frame["theta"].tolist() == pytest.approx([0.0, np.pi / 2])  # east, north
    assert "wrong angle_unit" in raises_at(
        path, "csv", 2, "heading", t="time", x="px", y="py", speed="spd", angle="heading"
    )


def test_csv_tracks_differenced(tmp_path):
    content = "t,x,y,id\n0,0,0,a\n1,1,0,a\n2,3,0,a\n0,5,5,b\n0.5,5,6,b\n0.5,5,6,b\n"
    frame = read(write(tmp_path, content), "csv", track="id", position_unit="mm")
    assert list(frame.index) == [3, 4, 6]  # the line of the later detection
    assert frame["track_id"].tolist() == ["a", "a", "b"]
    assert frame["speed"].tolist() == pytest.approx([1e-3, 2e-3, 2e-3])
    assert frame.attrs["dropped"]["duplicate detections"] == 1
    assert frame.attrs["period"] == 1.0  # median of the steps 1, 1, 0.5 s


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"vx": "vx"}, "option vx is given but not vy"),
        ({"speed": "s"}, "option speed is given but not angle"),
        ({"vx": "vx", "vy": "vy", "speed": "s", "angle": "a"}, "not both"),
        ({}, "no velocity"),
        ({"vx": "vx", "vy": "vy", "position_unit": "ft"}, "unknown position_unit 'ft'"),
        ({"vx": "vx", "vy": "vy", "speed_unit": "mph"}, "unknown speed_unit"),
        ({"vx": "vx", "vy": "vy", "time_unit": "min"}, "unknown time_unit"),
        ({"vx": "vx", "vy": "vy", "angle_unit": "grad"}, "unknown angle_unit"),
        ({"vx": "vx", "vy": "vy", "angle_convention": "cw"}, "unknown angle_convention"),
        ({"track": "id", "max_speed": 0}, "option max_speed must be a positive number"),
    ],
)
def test_csv_bad_options(tmp_path, options, message):
    path = write(tmp_path, "t,x,y,vx,vy,id\n0,1,2,1,0,a\n")
    assert message in raises_at(path, "csv", None, None, **options)


@pytest.mark.parametrize(
    ("content", "row", "column", "message"),
    [
        ("t,x,y,vx\n0,1,2,1\n", 1, "vy", "missing column(s) 'vy'"),
        ("t,x,y,vx,vy\n", 2, None, "a header but no data rows"),
        ("t,x,y,vx,vy\n0,1,2,1,0\n1,2,2,0\n", 3, "vy", "4 fields, expected 5"),
        ("t,x,y,vx,vy\n0,1,2,1,0\n1,2,2,0,0,0\n", 3, "6", "6 fields, expected 5"),
        ("t,x,y,vx,vy\n0,1,2,1,0\n\n1,two,2,0,0\n", 4, "x", "'two' is not a number"),
        ("t,x,y,vx,vy\n0,1,2,1,inf\n", 2, "vy", "not finite"),
        ("t,x,y,vx,vy\n0,,2,1,0\n", 2, "x", "value is missing"),
        ("t x y vx vy\n0 1 2 1 0\n", 1, "t", "missing column(s)"),
        (b"t,x,y,vx,vy\n0,1,2,1,0\n1,2\xfc,2,0,0\n", 3, "x", "not UTF-8"),
        (b"t;x;y;vx;vy\n0;1;2;1;0\n1;2;2;0;0\xfc\n", 3, "vy", "not UTF-8"),
    ],
)
def test_csv_hostile(tmp_path, content, row, column, message):
    path = write(tmp_path, content)
    assert message in raises_at(path, "csv", row, column, vx="vx", vy="vy")


def test_csv_negative_speed(tmp_path):
    path = write(tmp_path, "t,x,y,s,a\n0,1,2,1,0\n1,1,2,-1,0\n")
    assert raises_at(path, "csv", 3, "s", speed="s", angle="a") == "negative speed"


# --------------------------------------------------------------------------- edinburgh

EDINBURGH_OK = (
    "% Total number of trajectories in file are 2\n"
    "\n"
    "Properties.R1=[3 10 12 100.0 20.0 20.0 1.0 2.0];\n"
    " TRACK.R1=[[100 200 10];[110 200 11];[110 190 12]];\n"
    "Properties.R2=[2 5 6 100.0 20.0 20.0 1.0 2.0];\n"
    " TRACK.R2=[[300 100 5]; [300 100 6]];\n"
)


def test_edinburgh_small_file(tmp_path):
    path = write(tmp_path, EDINBURGH_OK, "day.txt")
    assert detect_format(path) == "edinburgh"
    frame = read(path, dequantize=False)
    assert list(frame.index) == [4, 4, 6]
    assert frame["track_id"].tolist() == [1, 1, 2]
    assert frame["speed"].tolist() == pytest.approx([10 * PIXEL * FPS, 10 * PIXEL * FPS, 0.0])
    assert frame["theta"].tolist() == pytest.approx([0.0, np.pi / 2, 0.0])  # right, then up
    slow = read(path, dequantize=False, frame_rate=4.5, pixel_size=0.05)
    assert slow["speed"].iloc[0] == pytest.approx(10 * 0.05 * 4.5)
    assert slow["y"].iloc[0] == pytest.approx((480 - 200) * 0.05)


def test_edinburgh_options_as_text(tmp_path):
    path = write(tmp_path, EDINBURGH_OK, "day.txt")
    as_text = read(path, frame_rate="9", dequantize="true", random_state="0", max_speed="4.5")
    assert as_text.equals(read(path))
    assert "must be true or false" in raises_at(path, "edinburgh", None, None, dequantize="maybe")
    assert "non-negative integer" in raises_at(path, "edinburgh", None, None, random_state="x")
    assert "frame_rate" in raises_at(path, "edinburgh", None, None, frame_rate="fast")


def test_edinburgh_jump_is_dropped(tmp_path):
    # 40 px in one frame is 8.9 m/s: a tracking jump
    path = write(tmp_path, " TRACK.R1=[[100 200 10];[102 200 11];[142 200 12];[144 200 13]];\n")
    frame = read(path, "edinburgh", dequantize=False)
    assert frame["speed"].tolist() == pytest.approx([2 * PIXEL * FPS] * 2)
    assert frame.attrs["dropped"]["jumps"] == 1
    assert len(read(path, "edinburgh", max_speed=None)) == 3


@pytest.mark.parametrize(
    ("content", "row", "column", "message"),
    [
        (EDINBURGH_OK.replace("110 190", "110 1x0"), 4, "y of point 3", "not a whole number"),
        (EDINBURGH_OK.replace("12]];", "12]"), 4, "point 3", "does not end with"),
        (EDINBURGH_OK.replace("12]];", "12"), 4, "point 3", "not closed"),
        (EDINBURGH_OK.replace("10];[110", "10][110"), 4, "point 2", "expected ';'"),
        (EDINBURGH_OK.replace("[110 200 11]", "[110 11]"), 4, "point 2", "2 values"),
        (EDINBURGH_OK.replace("[110 200 11]", "[110 200 11 5]"), 4, "point 2", "4 values"),
        (EDINBURGH_OK.replace("-1", "-1").replace("R2=[[", "R1=[["), 6, "TRACK", "again"),
        (EDINBURGH_OK.replace(" TRACK.R2", "TRAK.R2"), 6, "character 1", "expected a"),
        (EDINBURGH_OK + "hello\n", 7, "character 1", "expected a"),
        (EDINBURGH_OK.replace("TRACK.R2=", "TRACK.Rx="), 6, "character 1", "expected 'TRACK"),
        ("% Total number of trajectories in file are 0\n", None, None, "no TRACK lines"),
    ],
)
def test_edinburgh_hostile(tmp_path, content, row, column, message):
    path = write(tmp_path, content, "tracks.01Jan.txt")
    assert message in raises_at(path, "edinburgh", row, column)


def test_edinburgh_non_utf8_and_bad_gzip(tmp_path):
    content = EDINBURGH_OK.replace("110 190", "110 1\xb00").encode("latin-1")
    path = write(tmp_path, content, "tracks.01Jan.txt")
    assert "not UTF-8" in raises_at(path, "edinburgh", 4, "point 3")
    broken = write(tmp_path, gzip.compress(EDINBURGH_OK.encode())[:30], "tracks.02Jan.txt.gz")
    assert "corrupt gzip" in raises_at(broken, "edinburgh", None, None)


def test_edinburgh_only_single_detections(tmp_path):
    path = write(tmp_path, " TRACK.R1=[[100 200 10]];\n TRACK.R2=[];\n", "tracks.01Jan.txt")
    assert raises_at(path, "edinburgh", None, None) == "no observations"


# --------------------------------------------------------------------------- read / auto


def test_read_unknown_format_and_option(tmp_path):
    path = write(tmp_path, LAYOUTS["thor"][0])
    assert "unknown format 'bogus'" in raises_at(path, "bogus", None, None)
    message = raises_at(path, "thor", None, None, frame_rate=9)
    assert "no option frame_rate" in message
    message = raises_at(path, "auto", None, None, frame_rate=9)
    assert "no option frame_rate" in message


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("<?xml version='1.0'?>\n<map version=\"0.1\"><parameters/></map>\n", "XML"),
        (b"CDF\x01\x00\x00\x00\x00", "netCDF"),
        (b"\x89HDF\r\n\x1a\n\x00\x00", "netCDF-4/HDF5"),
        ("1,1,1,1,1,1,1,1,1,1,1\n", "CLiFF-map CSV"),
        ("x,y,theta,rho,cov1,cov2,cov3,cov4,weight,p,q\n1,1,1,1,1,1,1,1,1,1,1\n", "CLiFF-map"),
    ],
)
def test_map_files_are_refused(tmp_path, content, message):
    path = write(tmp_path, content)
    assert message in raises_at(path, "auto", None, None)
    if not str(content).startswith(("1,", "x,")):
        assert message in raises_at(path, "atc", None, None)


@pytest.mark.parametrize(
    "content",
    [
        "a b c\n",
        "1,2,3\n",
        "1.5,2.5,3,4,5,6.5\n",  # no integer id in column 2 or 6
        "0,1467718789217051300,49.15,5.83,-0.87,0.036\n",  # the pedsim layout
    ],
)
def test_auto_refuses_to_guess(tmp_path, content):
    message = raises_at(write(tmp_path, content), "auto", None, None)
    assert "cannot tell the format" in message
    assert "--format" in message
    assert "eth-ucy" in message


@pytest.mark.parametrize(
    ("name", "content", "fmt"),
    [
        ("obsmat.txt", LAYOUTS["eth-ucy"][0], "eth-ucy"),
        ("walk.txt", LAYOUTS["eth-ucy"][0], "eth-ucy"),
        ("walk.txt", "Total number of trajectories in file are 1\n", "edinburgh"),
        ("m.csv", MAGNI_HEADER + "\n" + MAGNI_LINE, "thor-magni"),
        ("a.csv", LAYOUTS["atc"][0], "atc"),
        ("t.csv", LAYOUTS["thor"][0], "thor"),
        ("w.csv", LAYOUTS["station"][0], "station"),
        ("g.csv", "t,x,y\n0,0,0\n", "csv"),
    ],
)
def test_auto_detection_by_content(tmp_path, name, content, fmt):
    assert detect_format(write(tmp_path, content, name)) == fmt


@pytest.mark.parametrize("fmt", [*HEADERLESS, "thor-magni", "edinburgh"])
def test_random_damage_gives_input_error_only(tmp_path, fmt):
    """Random byte edits of a valid file: a table or an InputError, nothing else."""
    if fmt == "thor-magni":
        content = "\n".join([MAGNI_HEADER, MAGNI_LINE, MAGNI_LINE]) + "\n"
    elif fmt == "edinburgh":
        content = EDINBURGH_OK
    else:
        content = _file(fmt, LAYOUTS[fmt][0])
    rng = random.Random(0)
    alphabet = b"0123456789.,;-+e []\n\t\xffxnaif"
    for trial in range(40):
        damaged = bytearray(content.encode())
        for _ in range(rng.randint(1, 4)):
            damaged[rng.randrange(len(damaged))] = rng.choice(alphabet)
        path = write(tmp_path, bytes(damaged), f"damaged{trial}.txt")
        try:
            frame = read(path, fmt)
        except InputError as error:
            problem = error
        else:
            check_table(frame, fmt, path, sensor="stations" if fmt == "station" else "fixed")
            continue
        assert problem.path == str(path)


def test_generic_csv_finds_a_time_column_and_counts_frames(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("time,x,y,vx,vy\n0,1,1,1,0\n1,1.5,1,1,0.1\n2,2,1.1,0.9,0\n")
    assert read(path, format="csv", vx="vx", vy="vy")["time"].tolist() == [0.0, 1.0, 2.0]
    frames = tmp_path / "frames.csv"
    frames.write_text("frame,x,y,vx,vy\n0,1,1,1,0\n9,1.5,1,1,0.1\n18,2,1.1,0.9,0\n")
    got = read(frames, format="csv", t="frame", vx="vx", vy="vy", frame_rate=9)
    assert got["time"].tolist() == [0.0, 1.0, 2.0]
    nameless = tmp_path / "when.csv"
    nameless.write_text("when,x,y,vx,vy\n0,1,1,1,0\n")
    with pytest.raises(InputError, match=r"when.csv.*missing column\(s\) 't'"):
        read(nameless, format="csv", vx="vx", vy="vy")


def test_the_format_names_are_the_readers():
    """`--format`'s choices (cliffmap.io.FORMAT_NAMES, light) are the keys of FORMATS."""
    from cliffmap.io import FORMAT_NAMES

    assert tuple(FORMATS) == FORMAT_NAMES
