"""One Spot driver bag (ROS 1 ``.bag``, ROS 2 folder, ``.db3`` or ``.mcap``) → an unlabelled recording.

Streams are found by message type (``sensor_msgs/JointState``, ``spot_msgs/FootStateArray``,
``nav_msgs/Odometry``, ``geometry_msgs/TwistWithCovarianceStamped``), preferring the driver's topic names when
a type appears on several topics; ``topics={"joints": ...}`` overrides by name. Humble-era sqlite3 bags embed
no definitions, and then the shipped :mod:`proprioterrain.spot.msgs` ones are used. ROS 1 bags are read with the
indexed scanner (:mod:`~proprioterrain.spot.ingest.ros1_scan`), everything else through rosbags' readers.
"""

from __future__ import annotations

import os
import sqlite3
import struct
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys.store import Typestore

from proprioterrain.errors import InputError, first_line
from proprioterrain.schema import MSGTYPES, ROS1_TOPICS, ROS2_TOPICS, STREAMS
from proprioterrain.signals import Recording
from proprioterrain.spot.ingest import ros1_scan
from proprioterrain.spot.ingest.assemble import assemble, check_exists, finish
from proprioterrain.spot.ingest.decode import LayoutError, RawMessages, Stream, decode
from proprioterrain.spot.msgs import typestore_for

__all__ = ["BAG_SUFFIXES", "read_bag"]

BAG_SUFFIXES = (".bag", ".mcap", ".db3")

try:  # the zstd rosbags' MCAP reader uses (Python 3.14+, else its backport)
    from compression.zstd import ZstdError  # type: ignore[import-not-found,unused-ignore]
except ImportError:
    from backports.zstd import ZstdError  # type: ignore[import-not-found,no-redef,unused-ignore]

_OPEN_ERRORS = (AnyReaderError, OSError)
"""What ``AnyReader`` raises for an unreadable bag: it wraps its readers' and typesys errors; OSError for access."""
_READ_ERRORS = (
    *_OPEN_ERRORS,
    Ros1ReaderError,
    Ros2ReaderError,
    ZstdError,
    sqlite3.Error,
    struct.error,
    EOFError,
    RuntimeError,
    ValueError,
)
"""What reading damaged messages raises: rosbags' readers, then bz2 (OSError), lz4 (RuntimeError), zstd, sqlite3
and struct below them, and UnicodeDecodeError (a ValueError) for a damaged connection header."""
_DESERIALIZE_ERRORS = (SerdeError, struct.error, IndexError, KeyError, ValueError)
"""What rosbags' deserializers raise for malformed message bytes (they read them with struct and slicing)."""


def _choose_topics(
    path: Path, connections: Sequence[Any], overrides: Mapping[str, str]
) -> tuple[dict[str, list[Any]], str]:
    """The connections of each stream's topic, by type (or the name the user chose); also the driver kind.

    A topic may have several connections (a ROS 1 driver restarted during the recording): they are read as one.
    """
    unknown = set(overrides) - set(STREAMS)
    if unknown:
        raise InputError(f"{path}: unknown stream {sorted(unknown)[0]!r} (use {', '.join(STREAMS)})")
    by_topic: dict[str, list[Any]] = {}
    for c in connections:
        by_topic.setdefault(c.topic, []).append(c)
    chosen: dict[str, list[Any]] = {}
    for stream in STREAMS:
        want = MSGTYPES[stream]
        if stream in overrides:
            topic = overrides[stream]
            if topic not in by_topic:
                raise InputError(f"{path}: no topic {topic} (topics: {', '.join(sorted(by_topic)) or 'none'})")
            other = sorted({c.msgtype for c in by_topic[topic] if c.msgtype != want})
            if other:
                raise InputError(f"{path}: topic {topic} has message type {other[0]}, expected {want}")
            chosen[stream] = by_topic[topic]
            continue
        cands = [
            t
            for t, conns in by_topic.items()
            if all(c.msgtype == want for c in conns) and sum(max(int(c.msgcount), 0) for c in conns) > 0
        ]
        if len(cands) > 1:
            preferred = [
                t
                for t in cands
                if t == ROS1_TOPICS[stream] or t.endswith("/" + ROS2_TOPICS[stream]) or t == ROS2_TOPICS[stream]
            ]
            exact = [t for t in preferred if t in (ROS1_TOPICS[stream], "/" + ROS2_TOPICS[stream])]
            cands = exact if len(exact) == 1 else preferred
        if len(cands) > 1:
            raise InputError(
                f"{path}: several {want} topics ({', '.join(sorted(cands))}); choose one with --topic-{stream}"
            )
        if cands:
            chosen[stream] = by_topic[cands[0]]
    if "joints" not in chosen:
        topics = ", ".join(sorted(by_topic)) or "none"
        raise InputError(f"{path}: no {MSGTYPES['joints']} messages (topics: {topics})")
    return chosen, "ros1" if path.suffix == ".bag" else "ros2"


def _merge(parts: Sequence[tuple[RawMessages, NDArray[np.int64]]]) -> tuple[RawMessages, NDArray[np.int64]]:
    """Messages of several connections of one topic as one stream, in receive order."""
    if len(parts) == 1:
        return parts[0]
    receive = np.concatenate([t for _, t in parts])
    order = np.argsort(receive, kind="stable")
    raws = [raw.get(i) for raw, _ in parts for i in range(len(raw))]
    return RawMessages.from_list([raws[i] for i in order]), receive[order]


def _bag_definitions_missing(err: AnyReaderError) -> bool:
    return "no type definitions" in str(err).lower()


def _read_streams(
    path: Path, overrides: Mapping[str, str], progress: bool
) -> tuple[dict[str, Stream], Typestore, str, dict[str, Any]]:
    """Open a bag and read the raw messages of the chosen topics, decoding them by layout."""

    def open_reader(default: Typestore | None) -> Any:
        reader = AnyReader([path], default_typestore=default)
        reader.open()
        return reader

    info: dict[str, Any] = {}
    try:
        try:
            reader = open_reader(None)
        except AnyReaderError as err:
            if not _bag_definitions_missing(err):
                raise
            reader = open_reader(typestore_for("ros2"))
            info["definitions"] = "shipped spot_msgs (bag embeds none)"
    except _OPEN_ERRORS as err:
        raise InputError(f"{path}: not a readable bag ({first_line(err)})") from err
    try:
        if not reader.connections or reader.message_count == 0:
            raise InputError(f"{path}: bag holds no messages")
        chosen, driver = _choose_topics(path, reader.connections, overrides)
        store: Typestore = reader.typestore
        conns = [c for group in chosen.values() for c in group]
        wanted = {c.id: int(c.msgcount) for c in conns}
        loaded = None
        if driver == "ros1":
            try:
                loaded = ros1_scan.scan(path, wanted)
            except LayoutError:
                loaded = None  # unusual bag: rosbags' reader below handles it
        if loaded is None:
            loaded = _read_with_rosbags(path, reader, conns, progress)
    finally:
        reader.close()
    ros1 = driver == "ros1"
    streams: dict[str, Stream] = {}
    for stream, group in chosen.items():
        raws, receive = _merge([loaded[c.id] for c in group])
        topic, msgtype = group[0].topic, group[0].msgtype
        if not len(raws):
            continue
        try:
            groups = decode(store, msgtype, raws, ros1=ros1)
        except LayoutError as err:
            raise InputError(f"{path}: topic {topic}: unsupported message layout ({err})") from err
        except _DESERIALIZE_ERRORS as err:
            raise InputError(f"{path}: topic {topic}: undecodable message ({first_line(err)})") from err
        streams[stream] = Stream(topic, receive, groups)
    if "joints" not in streams:
        raise InputError(f"{path}: no {MSGTYPES['joints']} messages")
    info["driver"] = driver
    info["topics"] = {s: st.topic for s, st in streams.items()}
    return streams, store, driver, info


def _read_with_rosbags(
    path: Path, reader: Any, conns: Sequence[Any], progress: bool
) -> dict[int, tuple[RawMessages, NDArray[np.int64]]]:
    """Raw messages and receive times of ``conns`` through rosbags' own readers (any format)."""
    from proprioterrain.progress import progress_bar

    raws: dict[int, list[bytes]] = {c.id: [] for c in conns}
    times: dict[int, list[int]] = {c.id: [] for c in conns}
    total = sum(max(int(c.msgcount), 0) for c in conns)
    try:
        with progress_bar(enabled=progress, transient=True) as bar:
            task = bar.add_task(f"reading {path.name}", total=total or None)
            for k, (conn, ts, raw) in enumerate(reader.messages(connections=conns)):
                raws[conn.id].append(bytes(raw))
                times[conn.id].append(ts)
                if k % 8192 == 8191:
                    bar.advance(task, 8192)
    except _READ_ERRORS as err:
        raise InputError(f"{path}: unreadable bag ({first_line(err)})") from err
    return {cid: (RawMessages.from_list(raws[cid]), np.asarray(times[cid], dtype=np.int64)) for cid in raws}


def read_bag(
    path: str | os.PathLike[str],
    *,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    speed: float | None = None,
    progress: bool = False,
    strict: bool = False,
) -> Recording:
    """Read one Spot driver bag (``.bag``, ``.mcap``, ``.db3`` or a ROS 2 bag folder) into an unlabelled recording.

    ``topics`` maps streams (``joints``, ``feet``, ``odometry``, ``twist``) to topic names, overriding the
    search by message type. ``joint_prefix`` (e.g. ``"spot/"``) requires exactly that joint-name prefix;
    by default names match with or without any ``<robot>/`` prefix. Raises :class:`InputError` (one line naming
    the file) on anything unusable. A recording its recorder never closed
    (:mod:`proprioterrain.spot.ingest.recovery`) is read from a repaired copy, and ``meta.extra["recovered"]``
    says what was kept; ``strict`` refuses it instead.
    """
    from proprioterrain.spot.ingest.recovery import readable

    src = Path(path)
    with readable(src, strict=strict) as (copy, recovered):
        if recovered is None:
            check_exists(src)
            if src.is_file() and src.suffix not in BAG_SUFFIXES:
                raise InputError(f"{src}: not a bag (expected .bag, .mcap, .db3 or a ROS 2 bag folder)")
        streams, _, driver, info = _read_streams(copy, topics or {}, progress)
    if recovered is not None:
        info["recovered"] = recovered.line()
    try:
        assembled = assemble(src, streams, joint_prefix)
    except (KeyError, AttributeError) as err:  # the bag defines a driver type without a field the driver's has
        field = err.args[0] if isinstance(err, KeyError) else getattr(err, "name", None) or first_line(err)
        raise InputError(f"{src}: a message definition in the bag lacks the field {field!r}") from err
    kind = {"ros1": "ros1 bag"}.get(driver, f"ros2 {_ros2_storage(src)}")
    return finish(src, assembled.time, assembled.columns, {**info, **assembled.extra}, speed=speed, source_kind=kind)


def _ros2_storage(path: Path) -> str:
    if path.suffix in (".mcap", ".db3"):
        return "mcap" if path.suffix == ".mcap" else "sqlite3"
    return "mcap" if any(path.glob("*.mcap")) else "sqlite3"
