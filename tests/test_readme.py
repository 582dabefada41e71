"""The README's Use section, run as written: every command of its bash block and its Python snippet.

The commands and the snippet are read from README.md, not copied here: when the README changes,
this test follows it.  Each command runs as ``python -m cliffmap ...`` (the ``cliffmap`` console
script) in one working folder, in the README's order, with the default progress display on.
Its placeholder file names are made there from small real data (:data:`INPUTS`): the bundled
Edinburgh day, the shared data folder (wind, ATC), and files written here (a CSV log, a ROS bag,
an occupancy map).  Files an earlier command writes (``forum.nc``, ``atc.store``) are the next
commands' inputs.  A command naming a file the test cannot make, or written in a way the test
does not know how to run, fails, naming the command.
"""

from __future__ import annotations

import ast
import builtins
import fnmatch
import gzip
import os
import re
import shlex
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner
from PIL import Image

import cliffmap
from conftest import data_path, flow

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## Use"
PACKAGE_ROOT = Path(cliffmap.__file__).resolve().parents[1]  # the cliffmap the test imported
OUTPUT_OPTIONS = ("-o", "--output", "--out", "--csv")
TIMEOUT = 900  # s per command
PIXEL = 0.0247  # m per Edinburgh pixel


# ------------------------------------------------------------------------- the README
def use_section(text: str | None = None) -> str:
    """The text of the README's Use section (up to the next ``## `` heading)."""
    text = README.read_text(encoding="utf-8") if text is None else text
    match = re.search(rf"^{re.escape(SECTION)}[ \t]*\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert match, f"README.md has no {SECTION!r} section"
    return match.group(1)


def code_blocks(section: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}[ \t]*\n(.*?)^```", section, re.M | re.S)


def readme_commands(text: str | None = None) -> list[str]:
    """The lines of the Use section's first bash block, without comments."""
    blocks = code_blocks(use_section(text), "bash")
    assert blocks, f"README.md's {SECTION} section has no ```bash block"
    commands = []
    for line in blocks[0].splitlines():
        words = shlex.split(line, comments=True)
        if words:
            commands.append(shlex.join(words))
    assert commands, "the README's bash block has no command"
    return commands


def readme_snippet() -> str:
    blocks = code_blocks(use_section(), "python")
    assert len(blocks) == 1, f"expected one ```python block in {SECTION}, found {len(blocks)}"
    return blocks[0]


# ------------------------------------------------------------------ small real inputs
def _bundled_text() -> str:
    return gzip.decompress(Path(cliffmap.example_path()).read_bytes()).decode()


def _edinburgh_tracks(text: str) -> list[np.ndarray]:
    """Each ``TRACK.Ri=[[x y frame];...]`` line of an Edinburgh file as an (n, 3) int array."""
    tracks = []
    for body in re.findall(r"^\s*TRACK\.R\d+\s*=\s*\[(.*)\]\s*;?\s*$", text, re.M):
        points = re.findall(r"\[\s*(\d+)\s+(\d+)\s+(\d+)\s*\]", body)
        tracks.append(np.array(points, dtype=np.int64).reshape(-1, 3))
    return tracks


def _write_edinburgh(path: Path, tracks: list[np.ndarray]) -> None:
    lines = [f"% Total number of trajectories in file are {len(tracks)}"]
    for k, track in enumerate(tracks, 1):
        points = ";".join(f"[{x} {y} {f}]" for x, y, f in track)
        lines.append(f"TRACK.R{k}=[{points}];")
    path.write_text("\n".join(lines) + "\n")


def _cropped(tracks: list[np.ndarray], x_px, y_px) -> list[np.ndarray]:
    """The runs of consecutive detections inside a pixel box, each a track of its own."""
    pieces = []
    for track in tracks:
        inside = (
            (track[:, 0] >= x_px[0])
            & (track[:, 0] <= x_px[1])
            & (track[:, 1] >= y_px[0])
            & (track[:, 1] <= y_px[1])
        )
        bounds = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
        pieces += [track[a:b] for a, b in zip(bounds[::2], bounds[1::2], strict=True) if b - a > 1]
    return pieces


def forum_day(path: Path) -> None:
    """The bundled Edinburgh day (25 Aug 2009), uncompressed, under the README's day name."""
    path.write_text(_bundled_text())


def forum_days(pattern: Path) -> list[Path]:
    """The days of the evaluation: 2.5 m x 2.5 m of the bundled day (x, y in 3.5-6 m).

    A whole day takes ten minutes; this corner is large enough that the evaluation's
    4 m sub-grid keeps a fitted location.
    """
    tracks = _edinburgh_tracks(_bundled_text())
    box_x = (round(3.5 / PIXEL), round(6.0 / PIXEL))
    box_y = (round(480 - 6.0 / PIXEL), round(480 - 3.5 / PIXEL))
    day = pattern.parent / "tracks.25Aug.txt"
    _write_edinburgh(day, _cropped(tracks, box_x, box_y))
    return [day]


def forum_more(path: Path) -> None:
    """More of the forum: every third track of the bundled day, in its own Edinburgh file."""
    _write_edinburgh(path, _edinburgh_tracks(_bundled_text())[::3])


def wind_session(name: str) -> Callable[[Path], None]:
    def make(path: Path) -> None:
        path.write_bytes(data_path("wind-wada2010", name).read_bytes())

    return make


def wind_session_map(name: str) -> Callable[[Path], None]:
    """One wind session built as the README's wind command builds air.csv: at its stations.

    Two sessions' stations are the same ones a few centimetres apart, which ``stability``
    compares station by station (issue 12 point 5).
    """

    def make(path: Path) -> None:
        observations = cliffmap.read(data_path("wind-wada2010", name), "station")
        flow_map = cliffmap.build_map(observations, step=0.5, radius=0.5, locations="stations")
        flow_map.save(path)

    return make


ATC_HOURS = ("atc-1024-19_test.csv", "atc-1024-20_test.csv")  # the smallest ATC files


def atc_hours(path: Path) -> None:
    """Two clock hours of the ATC centre (20:00-21:00 JST and the hour before), one file."""
    folder = data_path("atc-20121024-1hz", "split_data_random")
    path.write_bytes(b"".join((folder / name).read_bytes() for name in ATC_HOURS))


def atc_folder(pattern: Path) -> list[Path]:
    """The two ATC hours of :func:`atc_hours` as two files in the pattern's folder."""
    source = data_path("atc-20121024-1hz", "split_data_random")
    folder = pattern.parent
    folder.mkdir(exist_ok=True)
    for name in ATC_HOURS:
        (folder / name).write_bytes((source / name).read_bytes())
    return [folder / name for name in ATC_HOURS]


def velocity_log(path: Path, n: int = 3000) -> None:
    """A logger's CSV: position x, y [m], velocity u, v [m/s], time [ms] at 10 Hz; two flows."""
    rng = np.random.default_rng(5)
    theta_speed = np.vstack([flow(rng, n // 2, 0.3, 1.0), flow(rng, n - n // 2, 3.5, 0.6)])
    frame = pd.DataFrame(
        {
            "time": np.arange(n) * 100,
            "x": rng.uniform(0, 4, n),
            "y": rng.uniform(0, 4, n),
            "u": theta_speed[:, 1] * np.cos(theta_speed[:, 0]),
            "v": theta_speed[:, 1] * np.sin(theta_speed[:, 0]),
        }
    )
    frame.to_csv(path, index=False, float_format="%.4f")


def people_bag(path: Path) -> None:
    """A ROS1 bag of people_msgs/People on /people: two crossing flows (tests/test_rosbag.py)."""
    pytest.importorskip("rosbags")
    from test_rosbag import Bag, crossing_flows

    bag = Bag(path.with_suffix(""), "ros1")
    assert bag.path == path
    for stamp, persons in crossing_flows(np.random.default_rng(11), n_people=20):
        bag.write("/people", bag.people(stamp, persons), stamp)
    bag.close()


def lhmp_tracks(path: Path, n_tracks: int = 60) -> None:
    """Forum people in CLiFF-LHMP's (THÖR) CSV: time, person id, x, y, speed, motion angle."""
    observations = cliffmap.read(cliffmap.example_path())
    lengths = observations.groupby("track_id").size()
    keep = lengths.index[lengths >= 40][:n_tracks]
    people = observations[observations["track_id"].isin(keep)]
    table = pd.DataFrame(
        {
            "time": people["time"] - observations["time"].min(),
            "person": pd.factorize(people["track_id"])[0] + 1,
            "x": people["x"],
            "y": people["y"],
            "speed": people["speed"],
            "angle": people["theta"],
        }
    )
    table.to_csv(path, index=False, header=False, float_format="%.4f")


def building(path: Path) -> None:
    """A ROS map_server map of the forum (0.1 m cells): free floor, a 1 m x 1 m pillar."""
    resolution, origin = 0.1, (-0.5, 0.0)
    pixels = np.full((130, 175), 254, dtype=np.uint8)  # rows: y from 13 m (top) down to 0
    pixels[65:75, 80:90] = 0  # x 7.5-8.5 m, y 5.5-6.5 m
    image = path.with_suffix(".pgm")
    Image.fromarray(pixels).save(image)
    meta = {
        "image": image.name,
        "resolution": resolution,
        "origin": [*origin, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    path.write_text(yaml.safe_dump(meta))


#: README file names → how the test makes them: ``maker(folder / name)``.  A maker of a glob
#: pattern makes files beside ``folder / pattern`` and returns them (each must match it).
INPUTS: dict[str, Callable[[Path], object]] = {
    "tracks.27Aug.txt": forum_day,
    "tracks.2[4-8]Aug.txt": forum_days,
    "more.txt": forum_more,
    "air.csv": wind_session("air.csv"),
    "day1.nc": wind_session_map("air.csv"),
    "day2.nc": wind_session_map("air_1.csv"),
    "log.csv": velocity_log,
    "big.csv": velocity_log,
    "people.bag": people_bag,
    "tracks.csv": lhmp_tracks,
    "building.yaml": building,
    "atc.csv": atc_hours,
    "atc/*.csv": atc_folder,
}

#: What ``...`` stands for in a README command, by the command's first input.
ELISIONS = {"big.csv": "--format csv --option vx=u --option vy=v --option time_unit=ms"}

#: README commands known to fail, with the reason (strict: an xpass fails, to be removed here).
XFAIL: dict[str, str] = {}

#: Values of the snippet's free names (those it uses without assigning).
_rng = np.random.default_rng(3)
SNIPPET_VALUES = {
    "x": np.array([3.0, 8.0, 12.5]),
    "y": np.array([4.5, 6.0, 9.0]),
    "theta": np.array([1.6, 4.7, 0.3]),
    "speed": np.array([1.2, 1.0, 0.8]),
    "X": np.vstack([flow(_rng, 300, 1.0, 1.2), flow(_rng, 300, 4.0, 0.8)]),
    "track_ids": np.repeat(np.arange(30), 20),
}


# --------------------------------------------------------------------- running them
def _is_file_name(word: str) -> bool:
    """Whether a command word names a file (a name with a suffix, or a glob), not a value."""
    if word.startswith("-") or "=" in word or "://" in word:
        return False
    try:
        float(word)
    except ValueError:
        return bool(re.search(r"[*?\[]|\.[A-Za-z]\w*$|/$", word))
    return False


def _outputs(words: list[str]) -> list[str]:
    return [words[i + 1] for i, word in enumerate(words[:-1]) if word in OUTPUT_OPTIONS]


def check_output(path: Path, command: str) -> None:
    """The file (or folder) a command wrote exists, is not empty, and loads."""
    assert path.exists(), f"{command!r} did not write {path.name}"
    if path.is_dir():
        files = [p for p in path.rglob("*") if p.is_file()]
        assert files, f"{command!r} wrote an empty folder {path.name}"
        assert all(p.stat().st_size > 0 for p in files), f"{command!r}: an empty file in {path}"
        if path.suffix == ".store":
            assert any(p.suffix == ".parquet" for p in files), f"{path}: no Parquet file"
        else:  # the evaluation's report
            assert (path / "REPORT.md").is_file(), f"{path}: no REPORT.md"
        return
    assert path.stat().st_size > 0, f"{command!r} wrote an empty {path.name}"
    suffix = path.suffix.lower()
    if suffix == ".nc":
        from cliffmap.use.temporal import load_any

        load_any(path)
    elif suffix == ".png":
        with Image.open(path) as image:
            image.verify()
    elif suffix == ".csv":
        assert len(pd.read_csv(path, header=None)) > 1, f"{path}: no rows"
    elif suffix == ".xml":
        ET.parse(path)
    elif suffix == ".html":
        assert "plotly" in path.read_text(encoding="utf-8", errors="replace")
    else:
        pytest.fail(f"{command!r}: the test does not know how to check a {suffix} file")


class Session:
    """The README's commands run in one folder, each once, earlier outputs made first."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.commands = readme_commands()
        self.made: dict[str, list[str]] = {}
        self.results: dict[int, subprocess.CompletedProcess] = {}

    def producer(self, name: str, before: int) -> int | None:
        """The last README command before ``before`` that writes ``name``."""
        for index in range(before - 1, -1, -1):
            words = shlex.split(self.commands[index])
            if name in (w.rstrip("/") for w in _outputs(words)):
                return index
        return None

    def provide(self, word: str, index: int) -> list[str]:
        """The command words a README file name stands for, made in the folder if needed."""
        if word in self.made:
            return self.made[word]
        if word in INPUTS:
            made = INPUTS[word](self.folder / word)
            if made is None:
                names = [word]
            else:
                names = [str(Path(p).relative_to(self.folder)) for p in made]
                unmatched = [n for n in names if not fnmatch.fnmatch(n, word)]
                assert not unmatched, f"INPUTS[{word!r}] made {unmatched}, not matching it"
            self.made[word] = names
            return names
        producer = self.producer(word.rstrip("/"), index)
        if producer is not None:
            self.run(producer)
            return [word]
        if (self.folder / word).exists():
            return [word]
        pytest.fail(
            f"README command {self.commands[index]!r}: the test has no input for {word!r} "
            "(add it to INPUTS in tests/test_readme.py)"
        )
        return []

    def words(self, index: int) -> list[str]:
        """The command's arguments after ``cliffmap``, as the test runs them."""
        command = self.commands[index]
        words = shlex.split(command)
        if words[0] != "cliffmap" or len(words) < 2:
            pytest.fail(f"README command {command!r}: not a cliffmap command")
        words = [w for w in words[1:] if w not in ("-q", "--quiet")]  # progress display on
        outputs = set(_outputs(words))
        args: list[str] = []
        for word in words:
            if word == "...":
                first = next((w for w in words[1:] if _is_file_name(w)), None)
                if first not in ELISIONS:
                    pytest.fail(
                        f"README command {command!r}: the test does not know what '...' "
                        "stands for (add it to ELISIONS in tests/test_readme.py)"
                    )
                args += shlex.split(ELISIONS[first])
            elif word not in outputs and _is_file_name(word):
                args += self.provide(word, index)
            else:
                args.append(word)
        return args

    def run(self, index: int) -> subprocess.CompletedProcess:
        command = self.commands[index]
        if index in self.results:
            if self.results[index].returncode != 0:
                pytest.fail(f"README command {command!r} failed (above); this one needs it")
            return self.results[index]
        args = self.words(index)
        if "--resume" in args:
            self.interrupt([a for a in args if a != "--resume"])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(PACKAGE_ROOT), *filter(None, [env.get("PYTHONPATH")])]
        )
        result = subprocess.run(
            [sys.executable, "-m", "cliffmap", *args],
            cwd=self.folder,
            env=env,
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
            check=False,
        )
        self.results[index] = result
        report = f"README command {command!r}\nran: {shlex.join(args)}\n{result.stderr[-3000:]}"
        assert result.returncode == 0, f"exit status {result.returncode}\n{report}"
        assert "Traceback" not in result.stderr + result.stdout, report
        for output in _outputs(args):
            check_output(self.folder / output, command)
        if not _outputs(args):  # cliffmap info: it prints
            assert result.stdout.strip(), f"{command!r} printed nothing"
        if "--resume" in args:
            from cliffmap.build.checkpoint import checkpoint_dir

            output = self.folder / _outputs(args)[0]
            assert not checkpoint_dir(output).exists(), f"{command!r} left its checkpoint"
        return result

    def interrupt(self, args: list[str]) -> None:
        """Run the build of ``args`` in this process, stopped by Ctrl-C after its first tiles,
        so that a ``--resume`` has a checkpoint to resume from."""
        from cliffmap.build import driver
        from cliffmap.build.checkpoint import checkpoint_dir
        from cliffmap.cli.commands import cli

        calls = []
        real = driver._fit_tiles

        def interrupted(tiles, params):
            calls.append(len(tiles))
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real(tiles, params)

        here = Path.cwd()
        os.chdir(self.folder)
        driver._fit_tiles = interrupted
        try:
            result = CliRunner().invoke(cli, [*args, "-q"])
        finally:
            driver._fit_tiles = real
            os.chdir(here)
        assert result.exit_code == 130, (args, result.output)
        tiles = list(checkpoint_dir(self.folder / _outputs(args)[0]).glob("tile-*.npz"))
        assert tiles, f"the interrupted build {args} left no tiles to resume from"


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Session:
    return Session(tmp_path_factory.mktemp("readme"))


def _cases() -> list:
    """One case per README command, named by it; those in XFAIL expected to fail."""
    cases = []
    for index, command in enumerate(readme_commands()):
        known = [pytest.mark.xfail(reason=XFAIL[command], strict=True)] if command in XFAIL else []
        cases.append(pytest.param(index, id=command, marks=known))
    return cases


@pytest.mark.slow
@pytest.mark.parametrize("index", _cases())
def test_readme_command(session, index):
    session.run(index)


def test_every_xfail_is_a_readme_command():
    stale = set(XFAIL) - set(readme_commands())
    assert not stale, f"XFAIL names commands the README no longer has: {stale}"


def test_the_parser_reads_blocks_comments_and_globs():
    text = (
        "# t\n\n## Use\n\n```bash\ncliffmap a x.nc   # c\n\n"
        "cliffmap b tracks.2[4-8]Aug.txt --out r/\n```\n\n```python\nimport os\n```\n## Next\n"
    )
    assert code_blocks(use_section(text), "python") == ["import os\n"]
    assert readme_commands(text) == [
        "cliffmap a x.nc",
        "cliffmap b 'tracks.2[4-8]Aug.txt' --out r/",
    ]
    assert [w for w in ("x.nc", "r/", "0.5", "vx=u", "--out", "modes") if _is_file_name(w)] == [
        "x.nc",
        "r/",
    ]


def _free_names(code: str) -> set[str]:
    """Names the snippet reads but never binds (nor imports), builtins aside."""
    tree = ast.parse(code)
    bound, read = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            (read if isinstance(node.ctx, ast.Load) else bound).add(node.id)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            bound.update((a.asname or a.name).split(".")[0] for a in node.names)
    return read - bound - set(dir(builtins))


@pytest.mark.slow
def test_readme_snippet(tmp_path, monkeypatch):
    code = readme_snippet()
    free = _free_names(code)
    unknown = free - set(SNIPPET_VALUES)
    assert not unknown, f"the README snippet uses {sorted(unknown)}: give them SNIPPET_VALUES"
    for literal in ast.walk(ast.parse(code)):
        if isinstance(literal, ast.Constant) and literal.value in INPUTS:
            INPUTS[literal.value](tmp_path / literal.value)
    monkeypatch.chdir(tmp_path)
    namespace = {name: SNIPPET_VALUES[name] for name in free}
    exec(compile(code, f"{README.name} ({SECTION} snippet)", "exec"), namespace)
    assert isinstance(namespace["flow_map"], cliffmap.CliffMap)
    assert namespace["weights"].size > 0  # the location the snippet picks has a distribution
    assert (tmp_path / "forum.nc").stat().st_size > 0
