"""ROS bags of people tracks → observations → map → cliffmap_ros XML, with bags written here."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cliffmap.circular import angle_difference
from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.io import detect_format, read
from cliffmap.io.maps.netcdf import load
from cliffmap.io.maps.xml import read_xml
from cliffmap.io.observations.rosbag import PEOPLE_DEFINITIONS

rosbags = pytest.importorskip(
    "rosbags", reason="rosbags not installed: pip install 'cliffmap[ros]'"
)
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

KINDS = ("ros1", "sqlite3", "mcap")
PEOPLE = "people_msgs/msg/People"
RATE = 10.0  # Hz


class Bag:
    """A small bag written message by message, in ROS1 or ROS2 (sqlite3 or mcap) storage."""

    def __init__(self, path: Path, kind: str) -> None:
        self.kind = kind
        self.store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.LATEST)
        types = {}
        for name, text in PEOPLE_DEFINITIONS.items():
            types.update(get_types_from_msg(text, name))
        self.store.register(types)
        self.path = path.with_suffix(".bag") if kind == "ros1" else path
        if kind == "ros1":
            self.writer = Writer1(self.path)
        else:
            plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
            self.writer = Writer2(self.path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.connections = {}

    def make(self, msgtype: str, /, **given):
        """A ``msgtype`` message (``"geometry_msgs/msg/Point"``), unset fields zero or empty."""
        fields = {}
        for field, (node, detail) in self.store.fielddefs[msgtype][1]:
            if field in given:
                fields[field] = given[field]
            elif node == 1:  # a base type
                fields[field] = "" if detail[0] == "string" else False if detail[0] == "bool" else 0
            elif node == 2:  # a message
                fields[field] = self.make(detail)
            else:  # a fixed array (3) or a sequence (4)
                (inner, kind), size = detail
                numeric = inner == 1 and kind[0] != "string"
                fields[field] = np.zeros(size, kind[0]) if numeric else []
        return self.store.types[msgtype](**fields)

    def header(self, stamp_ns: int, frame: str = "map"):
        stamp = self.make(
            "builtin_interfaces/msg/Time", sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9
        )
        return self.make("std_msgs/msg/Header", stamp=stamp, frame_id=frame)

    def point(self, x: float, y: float):
        return self.make("geometry_msgs/msg/Point", x=float(x), y=float(y))

    def pose(self, x: float, y: float):
        return self.make("geometry_msgs/msg/Pose", position=self.point(x, y))

    def people(self, stamp_ns: int, persons, frame: str = "map"):
        """A People message; ``persons`` is ``(name, x, y, vx, vy)``."""
        people = [
            self.make(
                "people_msgs/msg/Person",
                name=name,
                position=self.point(x, y),
                velocity=self.point(vx, vy),
            )
            for name, x, y, vx, vy in persons
        ]
        return self.make(PEOPLE, header=self.header(stamp_ns, frame), people=people)

    def write(self, topic: str, msg, bag_time_ns: int) -> None:
        msgtype = msg.__msgtype__
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.store
            )
        serialize = self.store.serialize_ros1 if self.kind == "ros1" else self.store.serialize_cdr
        self.writer.write(self.connections[topic], bag_time_ns, serialize(msg, msgtype))

    def close(self) -> Path:
        self.writer.close()
        return self.path


def crossing_flows(rng: np.random.Generator, n_people: int = 30) -> list[tuple]:
    """People walking east (1.0 m/s) and north (1.5 m/s) across [0, 4]², 1 cm position noise.

    Returns ``(stamp_ns, [(name, x, y, vx, vy), ...])`` per 10 Hz frame.
    """
    frames: dict[int, list] = {}
    for k in range(2 * n_people):
        east = k % 2 == 0
        speed = 1.0 if east else 1.5
        start = int(rng.integers(0, 600)) + 100  # frame index
        lane = rng.uniform(0.3, 3.7)
        steps = np.arange(int(4.0 / speed * RATE) + 1)
        along = steps * speed / RATE
        x, y = (along, np.full_like(along, lane)) if east else (np.full_like(along, lane), along)
        x = x + rng.normal(0, 0.01, x.size)
        y = y + rng.normal(0, 0.01, y.size)
        vx, vy = (speed, 0.0) if east else (0.0, speed)
        for s, xi, yi in zip(steps, x, y, strict=True):
            frames.setdefault(start + int(s), []).append((f"p{k}", xi, yi, vx, vy))
    return [(int(f * 1e8), persons) for f, persons in sorted(frames.items())]


def people_bag(tmp_path: Path, kind: str, frames, topic: str = "/people") -> Path:
    bag = Bag(tmp_path / f"people-{kind}", kind)
    for stamp, persons in frames:
        bag.write(topic, bag.people(stamp, persons), stamp + 3_000_000)  # recorded 3 ms later
    return bag.close()


@pytest.fixture(scope="module")
def flows():
    return crossing_flows(np.random.default_rng(11))


# -------------------------------------------------------------------- reading
@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_people_bag_gives_the_differenced_velocities(tmp_path, kind, flows):
    path = people_bag(tmp_path, kind, flows)
    assert detect_format(path) == "rosbag"
    obs = read(path)
    n_positions = sum(len(persons) for _, persons in flows)
    assert len(obs) == n_positions - 60  # one velocity fewer than positions per track
    assert obs.attrs["format"] == "rosbag"
    assert obs.attrs["frame"] == "map"
    assert obs.attrs["period"] == pytest.approx(0.1)
    assert set(obs["track_id"].str.split(":").str[0]) == {"/people"}
    east = obs["track_id"].str.extract(r"p(\d+)$")[0].astype(int) % 2 == 0
    # 1 cm noise per position at 10 Hz: velocity noise of sqrt(2) * 0.1 m/s per axis
    assert obs.loc[east.to_numpy(), "speed"].mean() == pytest.approx(1.0, abs=0.02)
    assert obs.loc[~east.to_numpy(), "speed"].mean() == pytest.approx(1.5, abs=0.02)
    north = angle_difference(obs.loc[~east.to_numpy(), "theta"].to_numpy(), np.pi / 2)
    assert np.abs(north).mean() < 0.15
    # header stamps, not bag time: the midpoints of 10 Hz stamps are k/10 + 0.05 s
    assert np.allclose((obs["time"] * 20) % 2, 1.0, atol=1e-6)
    bag_time = read(path, "rosbag", time="bag")
    assert np.allclose(bag_time["time"].to_numpy(), obs["time"].to_numpy() + 0.003)


@pytest.mark.slow
def test_ros2_storage_file_reads_as_its_bag(tmp_path, flows):
    folder = people_bag(tmp_path, "mcap", flows[:50])
    storage = next(folder.glob("*.mcap"))
    assert detect_format(storage) == "rosbag"
    assert read(storage).equals(read(folder))


@pytest.mark.slow
def test_message_velocities_on_request(tmp_path):
    bag = Bag(tmp_path / "v", "mcap")
    for k in range(5):  # positions move east at 1 m/s, the tracker says 2 m/s north-west
        bag.write("/people", bag.people(10**9 + k * 10**8, [("a", 0.1 * k, 0.0, -1.0, 1.0)]), 0)
    path = bag.close()
    obs = read(path, velocity="message")
    assert len(obs) == 5
    assert np.allclose(obs["speed"], np.sqrt(2))
    assert np.allclose(obs["theta"], 3 * np.pi / 4)
    assert np.allclose(obs["x"], 0.1 * np.arange(5))  # at the message's position
    differenced = read(path)
    assert np.allclose(differenced["speed"], 1.0)
    assert np.allclose(differenced["theta"], 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_tracked_persons_markers_poses_and_odometry(tmp_path, kind):
    bag = Bag(tmp_path / "mixed", kind)
    for k in range(4):
        stamp, header = 10**9 + k * 10**8, bag.header(10**9 + k * 10**8)
        twist = bag.make(
            "geometry_msgs/msg/Twist", linear=bag.make("geometry_msgs/msg/Vector3", x=2.0)
        )
        track = bag.make(
            "spencer_tracking_msgs/msg/TrackedPerson",
            track_id=7,
            pose=bag.make("geometry_msgs/msg/PoseWithCovariance", pose=bag.pose(0.2 * k, 1.0)),
            twist=bag.make("geometry_msgs/msg/TwistWithCovariance", twist=twist),
        )
        persons = bag.make(
            "spencer_tracking_msgs/msg/TrackedPersons", header=header, tracks=[track]
        )
        bag.write("/spencer", persons, stamp)
        markers = [  # leg 1 walks north at 0.5 m/s; leg 2 is being deleted (action 2)
            bag.make(
                "visualization_msgs/msg/Marker",
                header=header,
                ns="legs",
                id=leg,
                action=action,
                pose=bag.pose(3.0, 0.05 * k * leg),
            )
            for leg, action in ((1, 0), (2, 2))
        ]
        bag.write(
            "/markers", bag.make("visualization_msgs/msg/MarkerArray", markers=markers), stamp
        )
        pose = bag.make(
            "geometry_msgs/msg/PoseStamped", header=header, pose=bag.pose(0.0, -0.3 * k)
        )
        bag.write("/pose", pose, stamp)
        odom = bag.make(
            "nav_msgs/msg/Odometry",
            header=header,
            pose=bag.make("geometry_msgs/msg/PoseWithCovariance", pose=bag.pose(-0.1 * k, 0.0)),
        )
        bag.write("/odom", odom, stamp)
    path = bag.close()
    obs = read(path)
    assert sorted(obs.attrs["message_types"]) == [
        "geometry_msgs/msg/PoseStamped",
        "nav_msgs/msg/Odometry",
        "spencer_tracking_msgs/msg/TrackedPersons",
        "visualization_msgs/msg/MarkerArray",
    ]
    expected = {  # track → (speed, theta) from the positions
        "/spencer:7": (2.0, 0.0),
        "/markers:legs/1": (0.5, np.pi / 2),
        "/pose:": (3.0, 3 * np.pi / 2),
        "/odom:": (1.0, np.pi),
    }
    assert set(obs["track_id"]) == set(expected)
    for track, (speed, theta) in expected.items():
        one = obs[obs["track_id"] == track]
        assert len(one) == 3, track
        assert np.allclose(one["speed"], speed), track
        assert np.allclose(one["theta"], theta), track
    assert np.allclose(read(path, topics=["/spencer"], velocity="message")["speed"], 2.0)
    with pytest.raises(InputError, match=r"MarkerArray.*carry no velocity"):
        read(path, velocity="message")


@pytest.mark.slow
def test_max_gap_splits_a_lost_track(tmp_path):
    bag = Bag(tmp_path / "gap", "sqlite3")
    times = [0.0, 0.1, 0.2, 3.2, 3.3]  # lost for 3 s
    for t in times:
        stamp = int((100 + t) * 1e9)
        bag.write("/people", bag.people(stamp, [("a", t, 0.0, 0.0, 0.0)]), stamp)
    obs = read(bag.close())
    assert len(obs) == 3
    assert obs.attrs["dropped"]["gaps"] == 1
    assert np.allclose(obs["speed"], 1.0)


# --------------------------------------------------------------------- errors
def _errors_bag(tmp_path: Path) -> Path:
    bag = Bag(tmp_path / "errors", "mcap")
    for k in range(3):
        stamp = 10**9 + k * 10**8
        bag.write("/people", bag.people(stamp, [("a", 0.1 * k, 0.0, 0.0, 0.0)]), stamp)
        odom_frame = bag.people(stamp, [("b", 0.0, 0.1 * k, 0.0, 0.0)], frame="odom")
        bag.write("/odom_people", odom_frame, stamp)
        bag.write("/chatter", bag.make("std_msgs/msg/String", data="hi"), stamp)
        bag.write("/unstamped", bag.people(0, [("c", 0.1 * k, 0.0, 0.0, 0.0)]), stamp)
    return bag.close()


@pytest.mark.slow
def test_errors_name_the_topic_frame_or_message(tmp_path):
    path = _errors_bag(tmp_path)
    cases = [
        ({}, None, None, "several frames (/odom_people: odom; /people: map; /unstamped: map)"),
        ({"topics": "/nope"}, None, None, "no topic '/nope' in the bag; it has: /chatter "),
        ({"topics": "/chatter"}, None, None, "topic '/chatter' is of type std_msgs/msg/String"),
        ({"topics": "/people,/unstamped"}, 2, "/unstamped", "header stamp is 0"),
        ({"topics": "/people", "time": "wall"}, None, None, "unknown time 'wall'"),
        ({"topics": "/people", "velocity": "kalman"}, None, None, "unknown velocity"),
    ]
    for options, row, column, message in cases:
        with pytest.raises(InputError) as info:
            read(path, **options)
        assert (info.value.row, info.value.column) == (row, column), options
        assert info.value.path == str(path)
        assert message in info.value.message, info.value.message
    assert set(read(path, topics="/people")["track_id"]) == {"/people:a"}
    with pytest.raises(InputError, match="several frames"):
        read(path, topics="/people, /odom_people")
    assert len(read(path, topics="/unstamped", time="bag")) == 2


def test_not_a_bag_and_no_people(tmp_path):
    fake = tmp_path / "fake.bag"
    fake.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    assert detect_format(fake) == "rosbag"
    with pytest.raises(InputError, match="not a readable ROS bag"):
        read(fake)
    with pytest.raises(InputError, match="no such file"):
        read(tmp_path / "absent.bag", "rosbag")
    bag = Bag(tmp_path / "chat", "ros1")
    bag.write("/chatter", bag.make("std_msgs/msg/String", data="hi"), 1)
    with pytest.raises(InputError, match=r"no topic of a supported type.*/chatter \(std_msgs"):
        read(bag.close())


# ------------------------------------------------------------------ round trip
def cliffmap_server_read(path: Path) -> dict:
    """What cliffmap_ros' ``CLiFFMap::readFromXML`` and ``organizeAsGrid`` make of a file.

    The rules (OrebroUniversity/mod_ros, cliffmap_ros/src/cliffmap.cpp): the
    six parameters are required numbers; every child of ``<locations>`` is a
    location with an integer ``id``, ``pose/x``, ``pose/y``, optional ``p``/``q``
    (1 when missing or empty) and ``distribution``s with ``P``, ``M/th``,
    ``M/r``, ``Cov/e_11..e_22``; ``atId(id)`` is the ``id``-th location; the
    grid has ``round((max - min) / step) + 1`` columns and rows and every
    location must fall on its own cell.
    """
    root = ET.parse(path).getroot()
    params = {tag: float(root.find(f"parameters/{tag}").text) for tag in
              ("x_min", "y_min", "x_max", "y_max", "radious", "step")}  # fmt: skip
    locations = []
    for number, element in enumerate(root.find("locations"), 1):
        assert int(element.find("id").text) == number  # atId(id) = locations_[id - 1]

        def value(tag, element=element):
            found = element.find(tag)
            text = (found.text or "").strip() if found is not None else ""
            return float(text) if text else 1.0

        distributions = [
            (
                float(d.find("P").text),
                float(d.find("M/th").text),
                float(d.find("M/r").text),
                [float(d.find(f"Cov/e_{ij}").text) for ij in ("11", "12", "21", "22")],
            )
            for d in element.findall("distribution")
        ]
        pose = (float(element.find("pose/x").text), float(element.find("pose/y").text))
        locations.append({"pose": pose, "p": value("p"), "q": value("q"), "dist": distributions})
    step = params["step"]
    columns = round((params["x_max"] - params["x_min"]) / step) + 1
    rows = round((params["y_max"] - params["y_min"]) / step) + 1
    assert rows * columns == len(locations)
    cells = {
        (
            round((loc["pose"][1] - params["y_min"]) / step),
            round((loc["pose"][0] - params["x_min"]) / step),
        )
        for loc in locations
    }
    assert len(cells) == len(locations)
    assert all(0 <= r < rows and 0 <= c < columns for r, c in cells)
    return {"params": params, "locations": locations}


@pytest.mark.slow
def test_bag_to_map_to_cliffmap_ros_xml(tmp_path, flows):
    """A ROS2 bag folder through the command line: build, export --to xml, read as ROS does."""
    bag = people_bag(tmp_path, "mcap", flows)
    runner = CliRunner()
    map_path, xml_path = tmp_path / "map.nc", tmp_path / "map.xml"
    built = runner.invoke(
        cli,
        ["build", str(bag), "--option", "topics=/people", "--step", "1", "--radius", "1",
         "-q", "-o", str(map_path)],
    )  # fmt: skip
    assert built.exit_code == 0, built.output
    exported = runner.invoke(cli, ["export", str(map_path), "--to", "xml", "-o", str(xml_path)])
    assert exported.exit_code == 0, exported.output
    cliffmap = load(map_path)
    assert cliffmap.dataset.attrs["input_format"] == "rosbag"
    ros = cliffmap_server_read(xml_path)
    assert ros["params"]["step"] == 1.0
    assert ros["params"]["radious"] == 1.0
    centre = int(np.flatnonzero((cliffmap.x == 2.0) & (cliffmap.y == 2.0))[0])
    weights, means, covs = cliffmap.mixture(centre)
    # the two flows crossing at (2, 2): east at 1.0 m/s and north at 1.5 m/s
    big = means[weights > 0.2]
    assert len(big) == 2
    east, north = big[np.argsort(np.abs(angle_difference(big[:, 0], 0.0)))]
    assert abs(angle_difference(east[0], 0.0)) < 0.1
    assert east[1] == pytest.approx(1.0, abs=0.05)
    assert abs(angle_difference(north[0], np.pi / 2)) < 0.1
    assert north[1] == pytest.approx(1.5, abs=0.05)
    # what ROS reads at that location is the map's mixture, p and q included
    here = ros["locations"][centre]
    assert here["pose"] == (2.0, 2.0)
    assert np.allclose([d[0] for d in here["dist"]], weights)
    assert np.allclose([(d[1], d[2]) for d in here["dist"]], means)
    assert np.allclose([d[3] for d in here["dist"]], covs.reshape(-1, 4))
    assert here["p"] == pytest.approx(float(cliffmap.dataset["motion_probability"][centre]))
    back = read_xml(xml_path).dataset
    for name in ("x", "y", "n_components", "weight", "mean_theta", "mean_speed", "covariance"):
        assert np.array_equal(back[name], cliffmap.dataset[name], equal_nan=True), name


def test_cli_bag_error_is_one_line(tmp_path):
    path = _errors_bag(tmp_path)
    result = CliRunner().invoke(cli, ["build", str(path), "-o", str(tmp_path / "m.nc")])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1
    assert "several frames" in result.output
    assert not (tmp_path / "m.nc").exists()


@pytest.mark.slow
def test_ros1_bag_of_another_name_reads_as_a_bag(tmp_path, flows):
    """Detected by its magic bytes, so read like one (rosbags alone goes by the suffix)."""
    bag = people_bag(tmp_path, "ros1", flows[:60])
    renamed = tmp_path / "recording-2024"
    renamed.write_bytes(bag.read_bytes())
    assert detect_format(renamed) == "rosbag"
    assert read(renamed).equals(read(bag))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["people-ros1.bag", "recording-2024"]


def test_an_empty_topic_list_is_refused_not_read_as_every_topic(tmp_path):
    path = _errors_bag(tmp_path)  # has /chatter (std_msgs/String): reading it would fail
    for topics in ("", " , ", []):
        with pytest.raises(InputError, match="option topics names no topic"):
            read(path, topics=topics)
    result = CliRunner().invoke(
        cli, ["build", str(path), "--option", "topics=", "-o", str(tmp_path / "m.nc")]
    )
    assert result.exit_code == 2, result.output
    assert result.output.count("\n") == 1
    assert "option topics names no topic" in result.output


@pytest.mark.slow
def test_cli_predict_reads_a_ros2_bag_folder(tmp_path, flows):
    """Tracks from a bag folder, predicted on a map built from the same bag."""
    bag = people_bag(tmp_path, "sqlite3", flows)
    runner = CliRunner()
    map_path, out = tmp_path / "map.nc", tmp_path / "predicted.csv"
    built = runner.invoke(cli, ["build", str(bag), "--step", "1", "--radius", "1", "-q",
                                "-o", str(map_path)])  # fmt: skip
    assert built.exit_code == 0, built.output
    args = ["predict", str(map_path), str(bag), "--horizon", "0.8", "--time-step", "0.4"]
    # rollouts keep going off the map, so that every one has both steps
    options = ["--samples", "2", "--outside", "constant", "-o", str(out)]
    predicted = runner.invoke(cli, [*args, *options])
    assert predicted.exit_code == 0, predicted.output
    frame = pd.read_csv(out)
    assert frame["track_id"].nunique() == 60
    assert len(frame) == 60 * 2 * 2


# -------------------------------------------------------------------- fuzzed
@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_fuzzed_bags_succeed_or_name_the_file(tmp_path, flows, kind):
    """Flipped bytes, cuts and repeats in a bag: a map or one line naming it, never a traceback."""
    from conftest import mutants, succeeds_or_names

    bag = people_bag(tmp_path, kind, flows[:40])
    storage = bag if kind == "ros1" else next(bag.glob("*.mcap"))
    sample = storage.read_bytes()
    for k, mutant in enumerate(mutants(sample, seed=len(kind), count=25)):
        storage.write_bytes(mutant)
        succeeds_or_names(lambda: read(bag), bag)
