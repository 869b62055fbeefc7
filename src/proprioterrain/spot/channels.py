"""Every channel of a replay as ROS 2 messages: the driver's topics plus the terrain outputs, in time order.

One message stream feeds both the MCAP writer (:func:`write_mcap`, for the Foxglove app and any ROS 2 tool) and
the live view (:mod:`proprioterrain.spot.live`), so a recording and a live session show the same topics, types
and message paths and one Foxglove layout serves both.

Driver topics: a ROS 2 bag (``.mcap``, ``.db3``, bag folder) has its raw messages and definitions copied as they
are (time = the bag's receive time); a ROS 1 bag's are converted to CDR by rosbags' bag converter (the ROS 1
definitions, FootState's terrain block included, with the ROS 2 header); any other source (a recording, an SDK log)
has the ``spot_ros2`` driver's messages regenerated from the samples as :mod:`proprioterrain.spot.bags` writes
them.

Terrain outputs are the registry :data:`TERRAIN_CHANNELS`: a topic under the namespace, a ROS 2 message type and a
function from the replay's per-sample outputs to ``(sample index, message)`` pairs; each message is stamped with
its sample's recorded time (4 µs after that sample's driver messages). Topics and messages are the nodes': the
same topic names (:mod:`proprioterrain.spot.ros.common`), the mobility decisions of the same
:class:`~proprioterrain.mobility.HintDecider` (hint JSON and ``nav2_msgs/SpeedLimit`` on each), and the map grids
(``nav_msgs/OccupancyGrid``, at the map rate) built by the nodes' own builders.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.convert import ConverterError, convert
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys.store import Typestore

from proprioterrain.errors import InputError, first_line
from proprioterrain.io import atomic_path
from proprioterrain.mobility import Decision
from proprioterrain.replay import Timeline
from proprioterrain.signals import Recording
from proprioterrain.spot.bags import driver_messages
from proprioterrain.spot.msgs import blank_message, typestore_for
from proprioterrain.spot.ros.common import (
    DEFAULT_SPEED_LIMIT_TOPIC,
    MAP_TOPICS,
    MOBILITY_TOPICS,
    OUTPUT_TOPICS,
    Grid,
    grid_message,
    mobility_hint_json,
    probability_layout,
    speed_limit_message,
)
from proprioterrain.streaming import UNKNOWN

__all__ = [
    "NAMESPACE",
    "TERRAIN_CHANNELS",
    "Channel",
    "MessageStream",
    "OutputChannel",
    "ReplayOutputs",
    "message_stream",
    "terrain_topics",
    "write_mcap",
]

NAMESPACE = "spot"
"""Namespace of the terrain outputs (and of regenerated driver topics), as ``spot_ros2`` names its robot."""
OUTPUT_OFFSET_NS = 4000
"""Terrain outputs of a sample come after its driver messages (joint states at +0, twist at +3 µs)."""


Message = tuple[int, int, bytes]
"""(log time ns, channel index, CDR bytes)."""


@dataclass(frozen=True)
class ReplayOutputs:
    """What a channel producer may use: the replayed recording, what the classifier said per sample, the
    mobility decisions taken on it, and the map's grids as published at the map rate (sample index, cost grid,
    class grid)."""

    recording: Recording
    timeline: Timeline
    decisions: Sequence[Decision] = ()
    grids: Sequence[tuple[int, Grid, Grid]] = ()


Producer = Callable[[ReplayOutputs, Typestore], Iterable[tuple[int, Any]]]
"""Replay outputs, typestore → ``(sample index, message object)`` in sample order."""


@dataclass(frozen=True)
class OutputChannel:
    """One terrain output: ``topic`` relative to the namespace, its ROS 2 type and what produces its messages."""

    topic: str
    msgtype: str
    produce: Producer


@dataclass(frozen=True)
class Channel:
    """A channel of the stream: absolute topic, ROS 2 type and its ``ros2msg`` definition (with dependencies)."""

    topic: str
    msgtype: str
    msgdef: str
    rihs01: str


@dataclass(frozen=True)
class MessageStream:
    """Channels and their CDR messages as ``(log time ns, channel index, bytes)``, sorted by time."""

    channels: tuple[Channel, ...]
    messages: tuple[Message, ...]

    def counts(self) -> dict[str, int]:
        """Messages per topic."""
        n = np.bincount([m[1] for m in self.messages], minlength=len(self.channels))
        return {c.topic: int(k) for c, k in zip(self.channels, n, strict=True)}


def _label(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
    String = store.types["std_msgs/msg/String"]
    for i, (got, label) in enumerate(zip(out.timeline.predicted.tolist(), out.timeline.label.tolist(), strict=True)):
        yield i, String(data=label if got else UNKNOWN)  # as the nodes: "unknown" while there is no prediction


def _reason(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
    String = store.types["std_msgs/msg/String"]
    for i, reason in enumerate(out.timeline.reason.tolist()):
        yield i, String(data=reason)


def _predicted(out: ReplayOutputs) -> list[int]:
    return np.flatnonzero(out.timeline.predicted).tolist()


def _probabilities(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
    T = store.types
    tl = out.timeline
    n = len(tl.classes)
    dim = T["std_msgs/msg/MultiArrayDimension"](label=probability_layout(tl.classes), size=n, stride=n)
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    for i in _predicted(out):
        yield i, T["std_msgs/msg/Float32MultiArray"](layout=layout, data=tl.probabilities[i].astype(np.float32))


def _scalar(field: str) -> Producer:
    def produce(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
        Float32 = store.types["std_msgs/msg/Float32"]
        values = getattr(out.timeline, field)
        for i in _predicted(out):
            yield i, Float32(data=float(values[i]))

    return produce


def _decision_samples(out: ReplayOutputs) -> list[int]:
    """The sample each decision was taken on (its time is that sample's)."""
    times = out.timeline.time
    return np.searchsorted(times, [d.time for d in out.decisions]).tolist()


def _mobility_hint(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
    String = store.types["std_msgs/msg/String"]
    for i, d in zip(_decision_samples(out), out.decisions, strict=True):
        yield i, String(data=mobility_hint_json(d))  # as the ROS 2 node: no service is called offline


def _speed_limit(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
    for i, d in zip(_decision_samples(out), out.decisions, strict=True):
        yield i, speed_limit_message(blank_message(store, SPEED_LIMIT), d)


def _grid(layer: int) -> Producer:
    def produce(out: ReplayOutputs, store: Typestore) -> Iterator[tuple[int, Any]]:
        times = out.timeline.time
        for i, *grids in out.grids:
            yield i, grid_message(blank_message(store, OCCUPANCY_GRID), grids[layer], float(times[i]))

    return produce


SPEED_LIMIT = "nav2_msgs/msg/SpeedLimit"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"

TERRAIN_CHANNELS: tuple[OutputChannel, ...] = (
    OutputChannel(OUTPUT_TOPICS["label"], "std_msgs/msg/String", _label),
    OutputChannel(OUTPUT_TOPICS["probabilities"], "std_msgs/msg/Float32MultiArray", _probabilities),
    OutputChannel(OUTPUT_TOPICS["cost"], "std_msgs/msg/Float32", _scalar("cost")),
    OutputChannel(OUTPUT_TOPICS["reason"], "std_msgs/msg/String", _reason),
    OutputChannel("terrain/novelty", "std_msgs/msg/Float32", _scalar("novelty")),
    OutputChannel(MOBILITY_TOPICS["mobility_hint"], "std_msgs/msg/String", _mobility_hint),
    OutputChannel(DEFAULT_SPEED_LIMIT_TOPIC, SPEED_LIMIT, _speed_limit),
    OutputChannel(MAP_TOPICS["cost"], OCCUPANCY_GRID, _grid(0)),
    OutputChannel(MAP_TOPICS["class"], OCCUPANCY_GRID, _grid(1)),
)
"""The terrain outputs written to an MCAP and served live: label (``unknown`` while the buffer fills) and reason
for every sample; probabilities (class order in the dimension's label), cost and novelty for every prediction;
the mobility hint (JSON) and speed limit on each decision; the cost and class grids of the map at the map rate.
A topic starting with ``/`` is absolute (``/speed_limit``, where Nav2 listens), the others are under the
namespace."""


def terrain_topics(channels: Sequence[OutputChannel] = TERRAIN_CHANNELS, namespace: str = NAMESPACE) -> list[str]:
    """The absolute topics of ``channels`` under ``namespace`` (absolute ones as they are)."""
    ns = namespace.strip("/")
    return [c.topic if c.topic.startswith("/") else f"/{ns}/{c.topic}" if ns else f"/{c.topic}" for c in channels]


def _channel(store: Typestore, topic: str, msgtype: str) -> Channel:
    return Channel(topic, msgtype, store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype))


def _bag_source(path: Path) -> bool:
    return path.is_dir() or path.suffix in (".mcap", ".db3", ".bag")


def _copied(source: Path) -> tuple[list[Channel], list[Message]]:
    """Every connection and raw message of a bag; a ROS 1 bag's converted to CDR by rosbags' own bag converter
    (ROS 1 definitions kept, with the ROS 2 header)."""
    if source.suffix == ".bag":
        with tempfile.TemporaryDirectory(prefix=".proprioterrain-convert.") as tmpdir:
            converted = Path(tmpdir) / "ros2"
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # it says each type it migrates
                    convert([source], converted, "mcap", 9, None, "file", None, None, [], [], [], [])
            except ConverterError as err:
                raise InputError(f"{source}: cannot convert the bag's messages to CDR ({first_line(err)})") from err
            return _copied(converted)
    try:
        with AnyReader([source], default_typestore=typestore_for("ros2")) as reader:
            channels: list[Channel] = []
            index: dict[int, int] = {}
            for c in reader.connections:  # one channel per topic and type, however many connections had it
                known = [k for k, ch in enumerate(channels) if (ch.topic, ch.msgtype) == (c.topic, c.msgtype)]
                if not known:
                    embedded = c.msgdef.data and c.digest.startswith("RIHS01_")  # a Humble bag embeds none
                    channels.append(
                        Channel(c.topic, c.msgtype, c.msgdef.data, c.digest)
                        if embedded
                        else _channel(reader.typestore, c.topic, c.msgtype)
                    )
                index[c.id] = known[0] if known else len(channels) - 1
            messages = [(ts, index[c.id], bytes(raw)) for c, ts, raw in reader.messages()]
    except (AnyReaderError, OSError) as err:
        raise InputError(f"{source}: cannot copy the bag's messages ({first_line(err)})") from err
    messages.sort(key=lambda m: m[0])
    return channels, messages


def _regenerated(rec: Recording, store: Typestore, namespace: str) -> tuple[list[Channel], list[Message]]:
    topics, stream = driver_messages(rec, store, driver="ros2", namespace=namespace)
    keys = list(topics)
    channels = [_channel(store, topic, msgtype) for topic, msgtype in topics.values()]
    return channels, [(ns, keys.index(key), bytes(data)) for ns, key, data in stream]


def message_stream(
    outputs: ReplayOutputs,
    *,
    source: str | os.PathLike[str] | None = None,
    channels: Sequence[OutputChannel] = TERRAIN_CHANNELS,
    namespace: str = NAMESPACE,
) -> MessageStream:
    """The driver topics (copied from ``source`` when it is a bag, else regenerated) and every output channel,
    merged in time order. Output topics the bag already has (a node's, an earlier replay's) are replaced."""
    store = typestore_for("ros2")
    src = None if source is None else Path(source)
    if src is not None and _bag_source(src):
        driver, driver_msgs = _copied(src)
    else:
        driver, driver_msgs = _regenerated(outputs.recording, store, namespace)
    stamps = np.rint(outputs.timeline.time * 1e9).astype(np.int64) + OUTPUT_OFFSET_NS
    if stamps.size and stamps[0] < 0:
        raise InputError(f"{outputs.recording.meta.source or 'recording'}: sample times before 0 cannot be MCAP time")
    terrain = [
        _channel(store, topic, c.msgtype)
        for topic, c in zip(terrain_topics(channels, namespace), channels, strict=True)
    ]
    ours = {c.topic for c in terrain}
    if any(c.topic in ours for c in driver):  # a bag with a node's (or an earlier replay's) outputs: ours replace them
        keep = [k for k, c in enumerate(driver) if c.topic not in ours]
        renumber = {old: new for new, old in enumerate(keep)}
        driver = [driver[k] for k in keep]
        driver_msgs = [(ns, renumber[k], data) for ns, k, data in driver_msgs if k in renumber]
    first = len(driver)
    runs: list[list[Message]] = [driver_msgs]
    for k, c in enumerate(channels):
        runs.append(
            [
                (int(stamps[i]), first + k, bytes(store.serialize_cdr(msg, c.msgtype)))
                for i, msg in c.produce(outputs, store)
            ]
        )
    merged = heapq.merge(*runs, key=lambda m: (m[0], m[1]))
    return MessageStream((*driver, *terrain), tuple(merged))


def write_mcap(stream: MessageStream, path: str | os.PathLike[str]) -> Path:
    """Write ``stream`` as one ROS 2 MCAP file (rosbags' writer: CDR messages, ``ros2msg`` schemas), atomically."""
    target = Path(path)
    if target.suffix != ".mcap":
        raise InputError(f"{target}: an MCAP output must end in .mcap")
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{target.name}.", dir=target.parent) as tmpdir:
        folder = Path(tmpdir) / target.stem
        with Writer2(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = [
                writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef, rihs01=c.rihs01) for c in stream.channels
            ]
            for ns, k, data in stream.messages:
                writer.write(conns[k], ns, data)
        with atomic_path(target) as tmp:
            os.replace(folder / f"{folder.name}.mcap", tmp)
    return target
