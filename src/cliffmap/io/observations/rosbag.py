"""Reader of people tracks in ROS1 and ROS2 bags (the ``rosbags`` package; no ROS install).

A bag is a ROS1 ``.bag`` file or a ROS2 bag folder (``metadata.yaml`` with
sqlite3 ``.db3`` or ``.mcap`` storage), opened by ``rosbags``'
:class:`~rosbags.highlevel.AnyReader`.  Message definitions embedded in the
bag are used; for bags without them (ROS2 before Iron) the latest ROS2
standard types plus the people-tracking types below are assumed.

Supported message types (:data:`MESSAGE_TYPES`), one track per id:

* ``people_msgs/People`` (``wg-perception/people``: leg_detector,
  people_tracking_filter): ``name`` is the track id, ``position`` and
  ``velocity`` the person's state;
* ``spencer_tracking_msgs/TrackedPersons`` (SPENCER): ``track_id``,
  ``pose.pose.position``, ``twist.twist.linear``;
* ``visualization_msgs/MarkerArray``: one person per marker, track id
  ``ns/id``; markers with an action other than ADD (DELETE, DELETEALL) are
  skipped; each marker has its own header;
* ``geometry_msgs/PoseStamped``, ``nav_msgs/Odometry``: one tracked object per
  topic (the topic is the track).

Track ids are prefixed with the topic (``"/people:alice"``), so tracks of
different topics never merge.  Positions are taken as they are in the
message's ``header.frame_id``: no TF transform is applied, so all the topics
read must be in one frame (else an InputError lists the frames).

Velocities are, by default, the finite differences of consecutive positions
of each track (:func:`~cliffmap.observations.velocities_from_tracks`, as for
every other track format), not the message's own velocity fields, which
many trackers leave at zero or fill with a lagging Kalman estimate;
``velocity="message"`` uses those fields instead (People and TrackedPersons
only; Odometry's twist is in the body frame).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cliffmap.errors import InputError, reason
from cliffmap.io.observations._common import PEDESTRIAN_MAX_SPEED, choice, finish, positive
from cliffmap.observations import estimate_period, from_velocity_components, velocities_from_tracks

__all__ = ["MESSAGE_TYPES", "PEOPLE_DEFINITIONS", "bag_path", "looks_like_rosbag", "read_rosbag"]

ROSBAG1_MAGIC = b"#ROSBAG V2.0"
INSTALL_HINT = "reading ROS bags needs the rosbags package: pip install 'cliffmap[ros]'"

PEOPLE_DEFINITIONS = {
    "people_msgs/msg/Person": (
        "string name\ngeometry_msgs/Point position\ngeometry_msgs/Point velocity\n"
        "float64 reliability\nstring[] tagnames\nstring[] tags\n"
    ),
    "people_msgs/msg/People": "std_msgs/Header header\npeople_msgs/Person[] people\n",
    "spencer_tracking_msgs/msg/TrackedPerson": (
        "uint64 track_id\nbool is_occluded\nbool is_matched\nuint64 detection_id\n"
        "builtin_interfaces/Duration age\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
    ),
    "spencer_tracking_msgs/msg/TrackedPersons": (
        "std_msgs/Header header\nspencer_tracking_msgs/TrackedPerson[] tracks\n"
    ),
}
"""Definitions (ROS ``.msg`` text) registered for bags that carry none."""

Row = tuple[Any, str, float, float, float, float]
"""``(header, id, x, y, vx, vy)`` of one person in one message (NaN: no velocity)."""

_NO_VELOCITY = (np.nan, np.nan)


def _people(msg: Any) -> Iterator[Row]:
    for person in msg.people:
        p, v = person.position, person.velocity
        yield msg.header, person.name, p.x, p.y, v.x, v.y


def _tracked_persons(msg: Any) -> Iterator[Row]:
    for track in msg.tracks:
        p, v = track.pose.pose.position, track.twist.twist.linear
        yield msg.header, str(track.track_id), p.x, p.y, v.x, v.y


def _marker_array(msg: Any) -> Iterator[Row]:
    for marker in msg.markers:
        if marker.action == 0:  # ADD (also MODIFY); DELETE = 2, DELETEALL = 3
            p = marker.pose.position
            yield marker.header, f"{marker.ns}/{marker.id}", p.x, p.y, *_NO_VELOCITY


def _pose_stamped(msg: Any) -> Iterator[Row]:
    p = msg.pose.position
    yield msg.header, "", p.x, p.y, *_NO_VELOCITY


def _odometry(msg: Any) -> Iterator[Row]:
    p = msg.pose.pose.position  # twist is in child_frame_id (the body): not usable here
    yield msg.header, "", p.x, p.y, *_NO_VELOCITY


MESSAGE_TYPES: dict[str, Callable[[Any], Iterator[Row]]] = {
    "people_msgs/msg/People": _people,
    "spencer_tracking_msgs/msg/TrackedPersons": _tracked_persons,
    "visualization_msgs/msg/MarkerArray": _marker_array,
    "geometry_msgs/msg/PoseStamped": _pose_stamped,
    "nav_msgs/msg/Odometry": _odometry,
}
"""Message type → the persons of one message."""

_WITH_VELOCITY = {"people_msgs/msg/People", "spencer_tracking_msgs/msg/TrackedPersons"}
_TIMES = {"header": "header", "bag": "bag"}
_VELOCITIES = {"positions": "positions", "message": "message"}


def looks_like_rosbag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS1 bag (by its magic bytes) or a ROS2 bag folder or file.

    Parameters
    ----------
    path : str or pathlib.Path
        The file or folder.
    """
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.suffix in (".db3", ".mcap"):
        return (path.parent / "metadata.yaml").is_file()
    return _is_ros1(path)


def _is_ros1(path: Path) -> bool:
    """A ROS1 bag file, by its magic bytes (whatever its name)."""
    try:
        with open(path, "rb") as stream:
            return stream.read(len(ROSBAG1_MAGIC)) == ROSBAG1_MAGIC
    except OSError:
        return False


def bag_path(path: str | Path) -> Path:
    """What ``AnyReader`` opens: the ROS2 bag folder for one of its storage files.

    Parameters
    ----------
    path : str or pathlib.Path
        A ROS1 bag, a ROS2 bag folder, or a storage file inside one.
    """
    path = Path(path)
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def _default_typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.LATEST)
    types: dict[str, Any] = {}
    for name, text in PEOPLE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _topic_list(topics: str | Sequence[str] | None, path: object) -> list[str] | None:
    """The topic names asked for; an empty request is refused (rosbags would read every topic)."""
    if topics is None:
        return None
    names = topics.split(",") if isinstance(topics, str) else list(topics)
    chosen = [name.strip() for name in names if name.strip()]
    if not chosen:
        raise InputError(f"option topics names no topic ({topics!r})", path)
    return chosen


def _connections(reader: Any, topics: list[str] | None, path: object) -> list[Any]:
    """The bag's connections to read: the chosen topics, or every topic of a supported type."""
    available = {name: info.msgtype for name, info in reader.topics.items()}
    listing = ", ".join(f"{name} ({kind})" for name, kind in sorted(available.items())) or "none"
    if topics is None:
        topics = [name for name, kind in available.items() if kind in MESSAGE_TYPES]
        if not topics:
            raise InputError(
                f"no topic of a supported type ({', '.join(MESSAGE_TYPES)}); "
                f"the bag has: {listing}",
                path,
            )
    for name in topics:
        if name not in available:
            raise InputError(f"no topic {name!r} in the bag; it has: {listing}", path)
        if available[name] not in MESSAGE_TYPES:
            raise InputError(
                f"topic {name!r} is of type {available[name]}, not one of "
                f"{', '.join(MESSAGE_TYPES)}",
                path,
            )
    return [c for c in reader.connections if c.topic in topics]


@contextlib.contextmanager
def _open(path: Path) -> Iterator[Any]:
    """An open ``AnyReader`` of the bag.

    ``AnyReader`` tells ROS1 from ROS2 by the ``.bag`` suffix, so a ROS1 bag
    of another name (recognised by its magic bytes) is opened through a
    ``.bag`` symbolic link in a temporary folder.
    """
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise InputError(INSTALL_HINT, path) from None
    if not path.exists():
        raise InputError("no such file", path)
    ros1 = _is_ros1(path)  # a ROS1 bag always carries its message definitions
    store = None if ros1 else _default_typestore()
    with contextlib.ExitStack() as stack:
        if ros1 and path.suffix != ".bag":
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cliffmap-")))
            (folder / "bag.bag").symlink_to(path.resolve())
            path = folder / "bag.bag"
        with AnyReader([path], default_typestore=store) as reader:
            yield reader


def _messages(path: Path, topics: list[str] | None) -> tuple[list[list[Any]], set[str]]:
    """One ``[message number, topic, bag time ns, stamp ns, frame, id, x, y, vx, vy]`` a person.

    Also returns the message types read.
    """
    rows: list[list[Any]] = []
    try:
        with _open(path) as reader:
            connections = _connections(reader, topics, path)
            kinds = {c.msgtype for c in connections}
            for number, (connection, bag_time, raw) in enumerate(
                reader.messages(connections=connections), 1
            ):
                try:
                    msg = reader.deserialize(raw, connection.msgtype)
                except Exception as exc:  # a corrupt message: rosbags raises many types
                    raise InputError(
                        f"cannot decode this {connection.msgtype} message ({reason(exc)})",
                        path,
                        number,
                        connection.topic,
                    ) from None
                for header, name, *values in MESSAGE_TYPES[connection.msgtype](msg):
                    stamp = header.stamp.sec * 10**9 + header.stamp.nanosec
                    frame = header.frame_id.lstrip("/")
                    rows.append([number, connection.topic, bag_time, stamp, frame, name, *values])
    except InputError:
        raise
    except Exception as exc:  # a corrupt bag: AssertionError, KeyError, UnicodeDecodeError, ...
        raise InputError(f"not a readable ROS bag ({reason(exc)})", path) from None
    return rows, kinds


def _one_frame(table: pd.DataFrame, path: object) -> str:
    frames = sorted(set(table["frame"]))
    if len(frames) > 1:
        by_topic = table.groupby("topic")["frame"].unique()
        where = "; ".join(f"{topic}: {', '.join(f)}" for topic, f in by_topic.items())
        raise InputError(
            f"positions are in several frames ({where}); no TF transform is applied, "
            "so read topics of one frame (option topics=...)",
            path,
        )
    return frames[0]


def read_rosbag(
    path: str | Path,
    *,
    topics: str | Sequence[str] | None = None,
    time: str = "header",
    velocity: str = "positions",
    max_speed: float = PEDESTRIAN_MAX_SPEED,
    max_gap: float = 1.0,
) -> pd.DataFrame:
    """Read people tracks from a ROS1 ``.bag`` or a ROS2 bag folder (module docstring).

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.bag`` file, the ROS2 bag folder, or its ``.db3``/``.mcap`` file.
    topics : str or sequence of str, optional
        The topics to read (a comma-separated string on the command line:
        ``--option topics=/people,/tracks``).  Default: every topic of a
        supported type (:data:`MESSAGE_TYPES`).
    time : {"header", "bag"}
        ``"header"``: the message's ``header.stamp`` (when the tracker saw the
        person); ``"bag"``: when the message was recorded (adds transport
        latency and jitter; for trackers that leave the stamp at 0).
    velocity : {"positions", "message"}
        ``"positions"``: ``(p_{i+1} - p_i) / (t_{i+1} - t_i)`` of consecutive
        positions of a track, placed at the midpoint
        (:func:`~cliffmap.observations.velocities_from_tracks`);
        ``"message"``: the message's velocity at its position.
    max_speed : float
        Velocities faster than this (m/s) are tracking jumps: left out.
    max_gap : float
        When differencing, a longer step (s) is a lost and re-found track and
        gives no velocity.

    Returns
    -------
    pandas.DataFrame
        Observations ``time [s], x, y [m], theta [rad], speed [m/s],
        track_id`` (``"<topic>:<id>"``), indexed by ``"row"``: the 1-based
        number of the message in the bag, counting the topics read.
        ``attrs["frame"]`` is the frame the positions are in,
        ``attrs["message_types"]`` the types read.

    Raises
    ------
    InputError
        No rosbags package, not a bag, an unknown topic or one of an
        unsupported type, a message that cannot be decoded (row = message
        number, column = topic), several frames, a zero header stamp with
        ``time="header"``, no velocity in the message for
        ``velocity="message"``, or no two positions of one track.
    """
    path = Path(path)
    when = choice("time", time, _TIMES, path)
    how = choice("velocity", velocity, _VELOCITIES, path)
    max_speed = positive("max_speed", max_speed, path)
    max_gap = positive("max_gap", max_gap, path)
    rows, kinds = _messages(bag_path(path), _topic_list(topics, path))
    columns = ["row", "topic", "bag_time", "stamp", "frame", "id", "x", "y", "vx", "vy"]
    table = pd.DataFrame(rows, columns=columns).set_index("row")
    if table.empty:
        raise InputError("the topics read hold no person", path)
    frame_id = _one_frame(table, path)
    if when == "header":
        unset = table["stamp"].to_numpy() == 0
        if unset.any():
            raise InputError(
                "header stamp is 0 (not set by the tracker); use option time=bag",
                path,
                int(table.index[unset][0]),
                str(table["topic"][unset].iloc[0]),
            )
    tracks = pd.DataFrame(
        {
            "track_id": table["topic"] + ":" + table["id"].astype(str),
            "time": table["stamp" if when == "header" else "bag_time"].to_numpy() * 1e-9,
            "x": table["x"],
            "y": table["y"],
        },
        index=table.index,
    )
    period = estimate_period(tracks["time"].to_numpy(), tracks["track_id"].to_numpy())
    if how == "message":
        without = sorted(kinds - _WITH_VELOCITY)
        if without:
            raise InputError(
                f"{', '.join(without)} messages carry no velocity in the message frame; "
                "use option velocity=positions",
                path,
            )
        tracks["theta"], tracks["speed"] = from_velocity_components(table["vx"], table["vy"])
        observations = finish(tracks, path, "rosbag", period=period, max_speed=max_speed)
    else:
        differenced = velocities_from_tracks(tracks, max_speed=max_speed, max_gap=max_gap)
        if differenced.empty:
            raise InputError("no two consecutive positions of one track: no velocity", path)
        observations = finish(differenced.sort_index(), path, "rosbag", period=period)
    observations.attrs.update(frame=frame_id, message_types=sorted(kinds))
    return observations
