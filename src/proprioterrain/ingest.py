"""Real Spot recordings in: driver bags and SDK logs → labelled :class:`~proprioterrain.signals.Recording`.

Sources (see the Spot interface notes, followed to the letter):

- ROS 1 ``spot_ros`` ``.bag`` files, with either FootState layout (with or without the terrain block; the layout
  is read from the bag's own definitions);
- ROS 2 ``spot_ros2`` bags (folders, or bare ``.db3``/``.mcap`` files) with a robot namespace and optionally
  prefixed joint names; Humble-era sqlite3 bags embed no definitions, and then the shipped
  :mod:`proprioterrain.spot_msgs` ones are used;
- Boston Dynamics SDK ``RobotState`` logs (``.bddf``; needs the optional ``bosdyn`` extra).

How a bag becomes a recording:

- streams are found by message type (``sensor_msgs/JointState``, ``spot_msgs/FootStateArray``,
  ``nav_msgs/Odometry``, ``geometry_msgs/TwistWithCovarianceStamped``), preferring the driver's topic names when
  a type appears on several topics; ``topics={"joints": ...}`` overrides by name;
- joints are matched by name (``front_left_hip_x`` ... with or without a ``<robot>/`` prefix); arm joints are
  ignored; ``effort`` is the SDK ``load``;
- the clock is the joint-states header stamp. Feet messages carry no stamp: each is given to the joint-states
  message received nearest to it (within half a period: the same driver callback). Odometry and twist are
  matched by their stamps (by receive time if their stamps are on another clock). A sample lacking a message of
  a present stream is dropped and counted;
- ``body.odom.*`` (or ``body.vision.*`` when the odometry frame is ``vision``) is the odometry pose;
  ``body.vel_odom.*`` is the twist topic (else the odometry twist), both odom-frame as the drivers publish them;
  ``body.vel_body.*`` is that velocity rotated into the body frame by the inverse of the odometry orientation;
- the measured rate (median step) becomes ``meta.rate_hz``, so :meth:`Recording.segments` never spans a gap;
  every step longer than two periods is listed in ``meta.extra["gaps"]``;
- signal groups a source lacks (e.g. the terrain block in ROS 2) are listed in ``meta.extra["missing"]`` and left
  out, never zero-filled.

Decoding is the fast part: messages of one topic that share a byte layout (same length, same strings and
sequence lengths — the normal case for a driver) are decoded together with numpy at offsets computed from the
bag's own message definition, checked against rosbags' deserializer on the first message of each layout.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from proprioterrain.errors import InputError
from proprioterrain.signals import Recording, RecordingError, RecordingMeta
from proprioterrain.spot_msgs import DOFS, DRIVER_JOINTS, LEGS, ROS1_TOPICS, ROS2_TOPICS, typestore_for

__all__ = [
    "BAG_SUFFIXES",
    "INPUT_SUFFIXES",
    "Interval",
    "Labels",
    "describe",
    "expand_inputs",
    "ingest",
    "label_recordings",
    "output_name",
    "read_bag",
    "read_bddf",
    "read_input",
    "read_labels",
]

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
INPUT_SUFFIXES = (*BAG_SUFFIXES, ".bddf")
STREAMS = ("joints", "feet", "odometry", "twist")
MSGTYPES = {
    "joints": "sensor_msgs/msg/JointState",
    "feet": "spot_msgs/msg/FootStateArray",
    "odometry": "nav_msgs/msg/Odometry",
    "twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
}
JOINT_QUANTITIES = ("position", "velocity", "acceleration", "load")
TERRAIN_FIELDS = {
    "ground_mu_est": "ground_mu_est",
    "slip_distance": "foot_slip_distance_rt_frame",
    "slip_velocity": "foot_slip_velocity_rt_frame",
    "contact_normal": "ground_contact_normal_rt_frame",
    "penetration_mean": "visual_surface_ground_penetration_mean",
    "penetration_std": "visual_surface_ground_penetration_std",
}
_VECTOR_TERRAIN = ("slip_distance", "slip_velocity", "contact_normal")
_MAX_SCANNED_LAYOUTS = 16
_U32 = struct.Struct("<I")

Columns = dict[str, NDArray[np.float64]]


# ====================================================================================== fixed-layout decoding
_PRIMITIVES = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}


class _LayoutError(Exception):
    """A message cannot be decoded at fixed offsets (unsupported field type or a layout mismatch)."""


@dataclass
class _Layout:
    """Byte offsets of every numeric leaf of one message, and the byte ranges that must match to share it."""

    size: int
    leaves: dict[str, tuple[int, str, int]]  # path → (offset, dtype, count; -1 = scalar)
    const: list[tuple[int, int]]


def _field(obj: Any, name: str) -> Any:
    try:
        return getattr(obj, name)
    except AttributeError:
        return getattr(obj, name + "_")


class _Walker:
    """Computes a message's :class:`_Layout` from its type definition and one deserialized instance."""

    def __init__(self, store: Typestore, *, ros1: bool, align_empty: bool = False) -> None:
        self.store, self.ros1, self.align_empty = store, ros1, align_empty

    def layout(self, typename: str, obj: Any) -> _Layout:
        self.leaves: dict[str, tuple[int, str, int]] = {}
        self.const: list[tuple[int, int]] = [] if self.ros1 else [(0, 4)]
        end = self._walk(typename, obj, 0 if self.ros1 else 4, "")
        return _Layout(end, self.leaves, self.const)

    def _align(self, pos: int, size: int) -> int:
        return pos if self.ros1 else pos + (-(pos - 4)) % size

    def _string(self, value: str, pos: int) -> int:
        pos = self._align(pos, 4)
        end = pos + 4 + len(value.encode()) + (0 if self.ros1 else 1)
        self.const.append((pos, end))
        return end

    def _walk(self, typename: str, obj: Any, pos: int, prefix: str) -> int:
        fields: Any = self.store.fielddefs[typename][1]
        for name, (kind, args) in fields:
            path, value = prefix + name, _field(obj, name)
            if kind == Nodetype.BASE:
                if args[0] == "string":
                    pos = self._string(value, pos)
                    continue
                dtype = self._dtype(args[0])
                pos = self._align(pos, np.dtype(dtype).itemsize)
                self.leaves[path] = (pos, dtype, -1)
                pos += np.dtype(dtype).itemsize
            elif kind == Nodetype.NAME:
                pos = self._walk(args, value, pos, path + ".")
            elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                (sub_kind, sub_args), _ = args
                count = len(value)
                if kind == Nodetype.SEQUENCE:
                    pos = self._align(pos, 4)
                    self.const.append((pos, pos + 4))
                    pos += 4
                if sub_kind == Nodetype.BASE and sub_args[0] == "string":
                    for item in value:
                        pos = self._string(item, pos)
                elif sub_kind == Nodetype.BASE:
                    dtype = self._dtype(sub_args[0])
                    size = np.dtype(dtype).itemsize
                    if count or self.align_empty:
                        pos = self._align(pos, size)
                    self.leaves[path] = (pos, dtype, count)
                    pos += count * size
                elif sub_kind == Nodetype.NAME:
                    for k, item in enumerate(value):
                        pos = self._walk(sub_args, item, pos, f"{path}.{k}.")
                else:
                    raise _LayoutError(f"nested arrays in {typename}.{name}")
            else:
                raise _LayoutError(f"field kind {kind} in {typename}.{name}")
        return pos

    @staticmethod
    def _dtype(name: str) -> str:
        try:
            return _PRIMITIVES[name]
        except KeyError:
            raise _LayoutError(f"field type {name}") from None


def _resolve(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = obj[int(part)] if part.isdigit() else _field(obj, part)
    return obj


@dataclass
class _Group:
    """Messages of one topic that share a layout: their row indices, decoded leaves and one of them decoded."""

    rows: NDArray[np.intp]
    values: dict[str, NDArray[Any]]
    ref: Any


def _extract(block: NDArray[np.uint8], layout: _Layout) -> dict[str, NDArray[Any]]:
    out: dict[str, NDArray[Any]] = {}
    for path, (off, dtype, count) in layout.leaves.items():
        size = np.dtype(dtype).itemsize
        width = size * max(count, 1)
        cols = np.ascontiguousarray(block[:, off : off + width]).view(dtype)
        out[path] = cols[:, 0] if count == -1 else cols
    return out


def _layout_for(store: Typestore, typename: str, raw: bytes, ref: Any, ros1: bool) -> _Layout:
    """The layout of ``raw`` (decoded as ``ref``), verified by decoding ``raw`` with it."""
    row = np.frombuffer(raw, dtype=np.uint8)[None, :]
    for align_empty in (False, True):
        layout = _Walker(store, ros1=ros1, align_empty=align_empty).layout(typename, ref)
        if layout.size != len(raw):
            continue
        values = _extract(row, layout)
        if all(
            np.array_equal(np.asarray(_resolve(ref, p), dtype=v.dtype).ravel(), v[0].ravel(), equal_nan=True)
            for p, v in values.items()
        ):
            return layout
    raise _LayoutError(f"cannot map the byte layout of {typename}")


@dataclass
class _Raw:
    """Serialized messages of one topic: message ``i`` is ``buf[starts[i] : starts[i] + lengths[i]]``."""

    buf: bytes
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]

    @classmethod
    def from_list(cls, raws: Sequence[bytes]) -> _Raw:
        lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
        starts = np.zeros(len(raws), dtype=np.int64)
        np.cumsum(lengths[:-1], out=starts[1:])
        return cls(b"".join(raws), starts, lengths)

    def __len__(self) -> int:
        return int(self.starts.size)

    def get(self, i: int) -> bytes:
        start = int(self.starts[i])
        return self.buf[start : start + int(self.lengths[i])]

    def block(self, rows: NDArray[np.intp], size: int) -> NDArray[np.uint8]:
        """Messages ``rows`` (all ``size`` bytes long) as a ``(len(rows), size)`` byte matrix."""
        view = memoryview(self.buf)
        joined = b"".join([view[s : s + size] for s in self.starts[rows].tolist()])
        return np.frombuffer(joined, dtype=np.uint8).reshape(rows.size, size)


def _decode(store: Typestore, typename: str, raws: _Raw, *, ros1: bool) -> list[_Group]:
    """Decode messages of one type into groups of identical layout (usually one group)."""
    deserialize = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    lengths = raws.lengths
    remaining = np.arange(len(raws))
    groups: list[_Group] = []
    scans = 0
    while remaining.size:
        first = int(remaining[0])
        raw = raws.get(first)
        ref = deserialize(raw, typename)
        # big-endian CDR (never seen from a driver) is decoded one message at a time
        big_endian = not ros1 and raw[1] != 1
        layout = None if big_endian else _layout_for(store, typename, raw, ref, ros1)
        if layout is None or scans >= _MAX_SCANNED_LAYOUTS:
            rows = remaining[:1]
            values = _object_values(ref, layout, store, typename, ros1)
        else:
            scans += 1
            cand = remaining[lengths[remaining] == layout.size]
            block = raws.block(cand, layout.size)
            ok = np.ones(cand.size, dtype=bool)
            if layout.const:
                idx = np.concatenate([np.arange(a, b) for a, b in layout.const])
                if idx.size:
                    ok = np.all(block[:, idx] == block[0, idx], axis=1)
            rows = cand[ok]
            values = _extract(block[ok] if not ok.all() else block, layout)
        groups.append(_Group(rows=rows, values=values, ref=ref))
        remaining = np.setdiff1d(remaining, rows, assume_unique=True)
    return groups


def _object_values(
    ref: Any, layout: _Layout | None, store: Typestore, typename: str, ros1: bool
) -> dict[str, NDArray[Any]]:
    """Leaves of one message as a group of one row (the path for irregular or big-endian messages)."""
    if layout is None:
        layout = _Walker(store, ros1=ros1).layout(typename, ref)  # offsets unused: only the leaf paths
    out: dict[str, NDArray[Any]] = {}
    for path, (_, dtype, count) in layout.leaves.items():
        value = np.asarray(_resolve(ref, path), dtype=dtype)
        out[path] = value.reshape(1) if count == -1 else value.reshape(1, -1)
    return out


def _gather(groups: list[_Group], n: int, path: str) -> NDArray[np.float64]:
    """One scalar leaf across all groups, as float64."""
    out = np.zeros(n)
    for g in groups:
        out[g.rows] = g.values[path]
    return out


# ====================================================================================== bag → streams
@dataclass
class _Stream:
    topic: str
    receive_ns: NDArray[np.int64]
    groups: list[_Group]

    @property
    def n(self) -> int:
        return int(self.receive_ns.size)


def _stamp_ns(groups: list[_Group], n: int) -> NDArray[np.int64]:
    out = np.zeros(n, dtype=np.int64)
    for g in groups:
        sec = g.values["header.stamp.sec"].astype(np.int64)
        out[g.rows] = sec * 1_000_000_000 + g.values["header.stamp.nanosec"].astype(np.int64)
    return out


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


def _merge(parts: Sequence[tuple[_Raw, NDArray[np.int64]]]) -> tuple[_Raw, NDArray[np.int64]]:
    """Messages of several connections of one topic as one stream, in receive order."""
    if len(parts) == 1:
        return parts[0]
    receive = np.concatenate([t for _, t in parts])
    order = np.argsort(receive, kind="stable")
    raws = [raw.get(i) for raw, _ in parts for i in range(len(raw))]
    return _Raw.from_list([raws[i] for i in order]), receive[order]


def _bag_definitions_missing(err: Exception) -> bool:
    return "no type definitions" in str(err).lower()


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _read_streams(
    path: Path, overrides: Mapping[str, str], progress: bool
) -> tuple[dict[str, _Stream], Typestore, str, dict[str, Any]]:
    """Open a bag and read the raw messages of the chosen topics, decoding them by layout."""
    from rosbags.highlevel import AnyReader

    def open_reader(default: Typestore | None) -> Any:
        reader = AnyReader([path], default_typestore=default)
        reader.open()
        return reader

    info: dict[str, Any] = {}
    try:
        try:
            reader = open_reader(None)
        except Exception as err:  # rosbags raises several unrelated types for unreadable input
            if not _bag_definitions_missing(err):
                raise
            reader = open_reader(typestore_for("ros2"))
            info["definitions"] = "shipped spot_msgs (bag embeds none)"
    except InputError:
        raise
    except Exception as err:
        raise InputError(f"{path}: not a readable bag ({_first_line(err)})") from None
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
                loaded = _scan_ros1(path, wanted)
            except _LayoutError:
                loaded = None  # unusual bag: rosbags' reader below handles it
        if loaded is None:
            loaded = _read_with_rosbags(path, reader, conns, progress)
    finally:
        reader.close()
    ros1 = driver == "ros1"
    streams: dict[str, _Stream] = {}
    for stream, group in chosen.items():
        raws, receive = _merge([loaded[c.id] for c in group])
        topic, msgtype = group[0].topic, group[0].msgtype
        if not len(raws):
            continue
        try:
            groups = _decode(store, msgtype, raws, ros1=ros1)
        except _LayoutError as err:
            raise InputError(f"{path}: topic {topic}: unsupported message layout ({err})") from None
        except Exception as err:
            raise InputError(f"{path}: topic {topic}: undecodable message ({_first_line(err)})") from None
        streams[stream] = _Stream(topic, receive, groups)
    if "joints" not in streams:
        raise InputError(f"{path}: no {MSGTYPES['joints']} messages")
    info["driver"] = driver
    info["topics"] = {s: st.topic for s, st in streams.items()}
    return streams, store, driver, info


def _read_with_rosbags(
    path: Path, reader: Any, conns: Sequence[Any], progress: bool
) -> dict[int, tuple[_Raw, NDArray[np.int64]]]:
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
    except Exception as err:  # damaged data surfaces here as struct, zstd, sqlite or rosbags errors
        raise InputError(f"{path}: unreadable bag ({_first_line(err)})") from None
    return {cid: (_Raw.from_list(raws[cid]), np.asarray(times[cid], dtype=np.int64)) for cid in raws}


_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_OP_MSGDATA, _OP_INDEX, _OP_CHUNK = 0x02, 0x04, 0x05


def _ros1_header(buf: bytes, pos: int, end: int) -> dict[bytes, bytes]:
    fields = {}
    while pos < end:
        (size,) = _U32.unpack_from(buf, pos)
        field = buf[pos + 4 : pos + 4 + size]
        name, sep, value = field.partition(b"=")
        if not sep:
            raise _LayoutError("record header field without '='")
        fields[name] = value
        pos += 4 + size
    return fields


def _gather_u32(buf: NDArray[np.uint8], offsets: NDArray[np.int64]) -> NDArray[np.int64]:
    if offsets.size and (offsets.min() < 0 or offsets.max() + 4 > buf.size):
        raise _LayoutError("record offset outside its chunk")
    return buf[offsets[:, None] + np.arange(4)].copy().view("<u4")[:, 0].astype(np.int64)


def _scan_ros1(path: Path, wanted: Mapping[int, int]) -> dict[int, tuple[_Raw, NDArray[np.int64]]]:
    """Raw messages of the ``wanted`` connections of a ROS 1 bag, located with the bag's chunk indexes.

    The per-chunk index records give every message's time and offset, so each chunk is decompressed once and
    its messages are sliced out with numpy, without a Python step per message. Raises :class:`_LayoutError`
    on anything unexpected (the caller then uses rosbags' reader, which reports real damage).
    """
    import bz2

    data = path.read_bytes()
    if not data.startswith(_ROS1_MAGIC):
        raise _LayoutError("not a ROS 1 bag v2.0")
    chunks: list[bytes] = []
    entries: dict[int, list[tuple[int, NDArray[np.uint32]]]] = {cid: [] for cid in wanted}
    pos, size = len(_ROS1_MAGIC), len(data)
    try:
        while pos < size:
            (hlen,) = _U32.unpack_from(data, pos)
            header = _ros1_header(data, pos + 4, pos + 4 + hlen)
            pos += 4 + hlen
            (dlen,) = _U32.unpack_from(data, pos)
            dpos, pos = pos + 4, pos + 4 + dlen
            if pos > size:
                raise _LayoutError("record runs past the end of the file")
            op = header.get(b"op", b"\xff")[0]
            if op == _OP_CHUNK:
                kind = header.get(b"compression", b"none")
                body = data[dpos:pos]
                if kind == b"bz2":
                    body = bz2.decompress(body)
                elif kind == b"lz4":
                    import lz4.frame

                    body = lz4.frame.decompress(body)
                elif kind != b"none":
                    raise _LayoutError(f"chunk compression {kind!r}")
                chunks.append(body)
            elif op == _OP_INDEX and chunks:
                (cid,) = _U32.unpack_from(header[b"conn"])
                if cid in entries:
                    (count,) = _U32.unpack_from(header[b"count"])
                    table = np.frombuffer(data, dtype="<u4", count=3 * count, offset=dpos).reshape(count, 3)
                    entries[cid].append((len(chunks) - 1, table))
    except (KeyError, IndexError, ValueError, struct.error, OSError) as err:
        raise _LayoutError(f"bag structure ({err})") from None
    bases = np.zeros(len(chunks) + 1, dtype=np.int64)
    np.cumsum([len(c) for c in chunks], out=bases[1:])
    flat = b"".join(chunks)
    arr = np.frombuffer(flat, dtype=np.uint8)
    out: dict[int, tuple[_Raw, NDArray[np.int64]]] = {}
    for cid, tables in entries.items():
        if not tables:
            starts = np.zeros(0, dtype=np.int64)
            times = np.zeros(0, dtype=np.int64)
        else:
            starts = np.concatenate([bases[c] + t[:, 2].astype(np.int64) for c, t in tables])
            times = np.concatenate([t[:, 0].astype(np.int64) * 1_000_000_000 + t[:, 1] for _, t in tables])
        if starts.size != wanted[cid]:
            raise _LayoutError("index counts disagree with the connection's message count")
        hlen = _gather_u32(arr, starts)
        dlen = _gather_u32(arr, starts + 4 + hlen)
        data_starts = starts + 8 + hlen
        if data_starts.size and (data_starts + dlen).max() > arr.size:
            raise _LayoutError("message runs past its chunk")
        order = np.argsort(times, kind="stable")
        out[cid] = (_Raw(flat, data_starts[order], dlen[order]), times[order])
    return out


# ====================================================================================== streams → columns
def _joint_index(path: Path, names: Sequence[str], prefix: str | None) -> NDArray[np.intp]:
    """Index into ``names`` of each driver leg joint, in driver order; arm joints are ignored."""
    index = []
    missing = []
    for driver_name in DRIVER_JOINTS:
        if prefix is not None:
            hits = [i for i, n in enumerate(names) if n == prefix + driver_name]
        else:
            hits = [i for i, n in enumerate(names) if n == driver_name or n.endswith("/" + driver_name)]
        if len(hits) != 1:
            missing.append(driver_name)
        else:
            index.append(hits[0])
    if missing:
        more = f" (+{len(missing) - 2} more)" if len(missing) > 2 else ""
        pre = f" with prefix {prefix!r}" if prefix else ""
        raise InputError(
            f"{path}: joint_states lack leg joints{pre} {', '.join(missing[:2])}{more} "
            f"(names: {', '.join(names[:4])}...)"
        )
    return np.asarray(index, dtype=np.intp)


def _joints(path: Path, st: _Stream, prefix: str | None) -> tuple[NDArray[np.int64], dict[str, Columns | None]]:
    """Stamps and per-quantity ``(n, 12)`` arrays (``None`` when the bag's joint states leave it empty)."""
    n = st.n
    stamps = _stamp_ns(st.groups, n)
    fields = {"position": "position", "velocity": "velocity", "load": "effort"}
    out: dict[str, Columns | None] = {}
    present: dict[str, int] = dict.fromkeys(fields, 0)
    arrays = {q: np.zeros((n, len(DRIVER_JOINTS))) for q in fields}
    for g in st.groups:
        names = list(g.ref.name)
        idx = _joint_index(path, names, prefix)
        for quantity, field in fields.items():
            values = g.values[field]
            if values.shape[1] == 0:
                continue
            if values.shape[1] != len(names):
                raise InputError(
                    f"{path}: joint_states {field} has {values.shape[1]} entries for {len(names)} joint names"
                )
            arrays[quantity][g.rows] = values[:, idx]
            present[quantity] += g.rows.size
    for quantity in fields:
        if present[quantity] == 0:
            out[quantity] = None
        elif present[quantity] != n:
            raise InputError(f"{path}: joint_states {fields[quantity]} is empty in {n - present[quantity]} messages")
        else:
            out[quantity] = {
                f"joint.{ours}.{quantity}": arrays[quantity][:, j] for j, ours in enumerate(DRIVER_JOINTS.values())
            }
    return stamps, out


def _feet(path: Path, st: _Stream) -> tuple[Columns, Columns | None]:
    """Position + contact columns, and the terrain block's columns when the bag's FootState has it."""
    n = st.n
    for g in st.groups:
        if len(g.ref.states) != len(LEGS):
            raise InputError(f"{st.topic} in {path}: FootStateArray has {len(g.ref.states)} feet, expected 4")
    has_terrain = all("states.0.terrain.ground_mu_est" in g.values for g in st.groups)
    basic: Columns = {}
    terrain: Columns = {}
    for k, leg in enumerate(LEGS):
        pre = f"states.{k}."
        for axis in "xyz":
            basic[f"foot.{leg}.position_rt_body.{axis}"] = _gather(st.groups, n, f"{pre}foot_position_rt_body.{axis}")
        basic[f"foot.{leg}.contact"] = _gather(st.groups, n, f"{pre}contact")
        if has_terrain:
            for ours, field in TERRAIN_FIELDS.items():
                if ours in _VECTOR_TERRAIN:
                    for axis in "xyz":
                        terrain[f"foot.{leg}.{ours}.{axis}"] = _gather(st.groups, n, f"{pre}terrain.{field}.{axis}")
                else:
                    terrain[f"foot.{leg}.{ours}"] = _gather(st.groups, n, f"{pre}terrain.{field}")
    return basic, terrain if has_terrain else None


def _frame_kind(frame_id: str) -> str:
    """``vision`` or ``odom`` from a header frame id (prefixes like ``spot/`` ignored)."""
    return "vision" if frame_id.rsplit("/", 1)[-1] == "vision" else "odom"


def _twist_columns(st: _Stream, prefix: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n = st.n
    lin = np.column_stack([_gather(st.groups, n, f"{prefix}twist.linear.{a}") for a in "xyz"])
    ang = np.column_stack([_gather(st.groups, n, f"{prefix}twist.angular.{a}") for a in "xyz"])
    return lin, ang


def _stream_frame(path: Path, st: _Stream) -> str:
    kinds = {_frame_kind(str(g.ref.header.frame_id)) for g in st.groups}
    if len(kinds) > 1:
        raise InputError(f"{st.topic} in {path}: messages switch between the odom and vision frames")
    return kinds.pop()


def _rotate_into_body(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` (world frame) expressed in the body frame whose orientation in the world is ``q`` (x, y, z, w)."""
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    u, w = -qn[:, :3], qn[:, 3:4]  # conjugate rotation
    t = 2.0 * np.cross(u, v)
    rotated: NDArray[np.float64] = v + w * t + np.cross(u, t)
    return rotated


def _match(ref: NDArray[np.int64], query: NDArray[np.int64], tol_ns: float) -> NDArray[np.intp]:
    """For each ``ref`` time, the index of the nearest ``query`` time within ``tol_ns`` (each used once), or -1."""
    out = np.full(ref.size, -1, dtype=np.intp)
    if not ref.size or not query.size:
        return out
    order = np.argsort(ref, kind="stable")
    sref = ref[order]
    pos = np.searchsorted(sref, query)
    lo = np.clip(pos - 1, 0, sref.size - 1)
    hi = np.clip(pos, 0, sref.size - 1)
    d_lo = np.abs(query - sref[lo])
    d_hi = np.abs(query - sref[hi])
    nearest = np.where(d_hi < d_lo, hi, lo)
    dist = np.minimum(d_lo, d_hi)
    ok = dist <= tol_ns
    cand_q = np.flatnonzero(ok)
    # nearest query first, so the first claim of a sample is the best one
    cand_q = cand_q[np.argsort(dist[cand_q], kind="stable")]
    targets = nearest[cand_q]
    _, first = np.unique(targets, return_index=True)
    out[order[targets[first]]] = cand_q[first]
    return out


@dataclass
class _Assembled:
    time: NDArray[np.float64]
    columns: Columns
    extra: dict[str, Any]


def _group_names() -> dict[str, list[str]]:
    """The 144 signal names by group, in canonical order."""
    groups: dict[str, list[str]] = {}
    for q in JOINT_QUANTITIES:
        groups[f"joint.*.{q}"] = [f"joint.{leg}_{dof}.{q}" for leg in LEGS for dof in DOFS]
    groups["foot.*.position_rt_body"] = [f"foot.{leg}.position_rt_body.{a}" for leg in LEGS for a in "xyz"]
    groups["foot.*.contact"] = [f"foot.{leg}.contact" for leg in LEGS]
    terrain = []
    for leg in LEGS:
        for ours in TERRAIN_FIELDS:
            terrain += [f"foot.{leg}.{ours}.{a}" for a in "xyz"] if ours in _VECTOR_TERRAIN else [f"foot.{leg}.{ours}"]
    groups["foot.*.terrain"] = terrain
    for frame in ("odom", "vision"):
        groups[f"body.{frame}"] = [f"body.{frame}.position.{a}" for a in "xyz"] + [
            f"body.{frame}.orientation.{a}" for a in "xyzw"
        ]
    for frame in ("odom", "vision", "body"):
        groups[f"body.vel_{frame}"] = [f"body.vel_{frame}.{k}.{a}" for k in ("linear", "angular") for a in "xyz"]
    return groups


SIGNAL_GROUPS = _group_names()
SIGNALS = tuple(name for names in SIGNAL_GROUPS.values() for name in names)
"""The 144 signal names, in the canonical order ingested recordings use."""


def _ordered(columns: Columns) -> tuple[list[str], list[str]]:
    """Present names in canonical order, and the groups that are absent."""
    names = [n for n in SIGNALS if n in columns]
    missing = [g for g, members in SIGNAL_GROUPS.items() if not any(m in columns for m in members)]
    return names, missing


def _assemble(path: Path, streams: dict[str, _Stream], prefix: str | None) -> _Assembled:
    js = streams["joints"]
    stamps, joints = _joints(path, js, prefix)
    order = np.argsort(stamps, kind="stable")
    keep = np.ones(order.size, dtype=bool)
    keep[1:] = np.diff(stamps[order]) > 0
    extra: dict[str, Any] = {"duplicate_stamps_dropped": int((~keep).sum())}
    rows = order[keep]
    t_ns = stamps[rows]
    rx_ns = js.receive_ns[rows]
    if t_ns.size < 2:
        raise InputError(f"{path}: only {t_ns.size} joint_states sample(s); a recording needs at least 2")
    period_ns = float(np.median(np.diff(t_ns)))
    tol = 0.5 * period_ns
    columns: Columns = {}
    for values in joints.values():
        if values is not None:
            columns.update({k: v[rows] for k, v in values.items()})
    valid = np.ones(rows.size, dtype=bool)
    dropped: dict[str, int] = {}

    def take(name: str, query_stamp: NDArray[np.int64] | None, st: _Stream) -> NDArray[np.intp]:
        if query_stamp is not None:
            idx = _match(t_ns, query_stamp, tol)
            if (idx >= 0).mean() < 0.5:
                alt = _match(rx_ns, st.receive_ns, tol)
                if (alt >= 0).sum() > (idx >= 0).sum():
                    extra.setdefault("matched_by_receive_time", []).append(name)
                    idx = alt
        else:
            idx = _match(rx_ns, st.receive_ns, tol)
        dropped[name] = int((idx < 0).sum())
        valid[idx < 0] = False
        return idx

    if "feet" in streams:
        st = streams["feet"]
        basic, terrain = _feet(path, st)
        idx = take("feet", None, st)
        for block in (basic, terrain or {}):
            columns.update({k: v[np.maximum(idx, 0)] for k, v in block.items()})
    vel: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    orientation: dict[str, NDArray[np.float64]] = {}
    if "odometry" in streams:
        st = streams["odometry"]
        frame = _stream_frame(path, st)
        idx = np.maximum(take("odometry", _stamp_ns(st.groups, st.n), st), 0)
        for a in "xyz":
            columns[f"body.{frame}.position.{a}"] = _gather(st.groups, st.n, f"pose.pose.position.{a}")[idx]
        quat = np.column_stack([_gather(st.groups, st.n, f"pose.pose.orientation.{a}") for a in "xyzw"])[idx]
        for j, a in enumerate("xyzw"):
            columns[f"body.{frame}.orientation.{a}"] = quat[:, j]
        orientation[frame] = quat
        lin, ang = _twist_columns(st, "twist.")
        vel[frame] = (lin[idx], ang[idx])
    if "twist" in streams:
        st = streams["twist"]
        frame = _stream_frame(path, st)
        idx = np.maximum(take("twist", _stamp_ns(st.groups, st.n), st), 0)
        lin, ang = _twist_columns(st, "twist.")
        vel[frame] = (lin[idx], ang[idx])
        extra["velocity_from"] = st.topic
    elif "odometry" in streams:
        extra["velocity_from"] = streams["odometry"].topic
    for frame, (lin, ang) in vel.items():
        for a, j in zip("xyz", range(3), strict=True):
            columns[f"body.vel_{frame}.linear.{a}"] = lin[:, j]
            columns[f"body.vel_{frame}.angular.{a}"] = ang[:, j]
    _add_body_velocity(columns, vel, orientation, valid, extra)
    extra["dropped_unmatched"] = dropped
    if not valid.any():
        raise InputError(f"{path}: no joint_states sample has a matching message on every other stream")
    keep_rows = np.flatnonzero(valid)
    return _Assembled(
        time=t_ns[keep_rows] / 1e9,
        columns={k: np.asarray(v, dtype=np.float64)[keep_rows] for k, v in columns.items()},
        extra=extra,
    )


def _add_body_velocity(
    columns: Columns,
    vel: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]],
    orientation: Mapping[str, NDArray[np.float64]],
    valid: NDArray[np.bool_],
    extra: dict[str, Any],
) -> None:
    """``body.vel_body.*``: the odom (else vision) velocity rotated by the inverse of that frame's orientation."""
    for frame in ("odom", "vision"):
        if frame in vel and frame in orientation:
            quat = orientation[frame]
            norm = np.linalg.norm(quat, axis=1)
            if np.any(norm[valid] < 1e-6):
                extra["vel_body_skipped"] = f"{frame} orientation is not a unit quaternion"
                return
            quat = np.where(norm[:, None] < 1e-6, [[0.0, 0.0, 0.0, 1.0]], quat)
            lin = _rotate_into_body(quat, vel[frame][0])
            ang = _rotate_into_body(quat, vel[frame][1])
            for j, a in enumerate("xyz"):
                columns[f"body.vel_body.linear.{a}"] = lin[:, j]
                columns[f"body.vel_body.angular.{a}"] = ang[:, j]
            return


# ====================================================================================== finishing
def _gaps(time: NDArray[np.float64], rate: float) -> list[dict[str, float]]:
    steps = np.diff(time)
    idx = np.flatnonzero(steps > 2.0 / rate)
    return [{"after": float(time[i] - time[0]), "seconds": float(steps[i]), "at_time": float(time[i])} for i in idx]


def _finish(
    path: Path,
    time: NDArray[np.float64],
    columns: Columns,
    extra: dict[str, Any],
    *,
    speed: float | None,
    source_kind: str,
) -> Recording:
    names, missing = _ordered(columns)
    if time.size < 2:
        raise InputError(f"{path}: only {time.size} usable sample(s); a recording needs at least 2")
    rate = float(1.0 / np.median(np.diff(time)))
    gaps = _gaps(time, rate)
    extra = {"format": source_kind, **extra, "missing": missing, "gaps": gaps, "measured_rate_hz": rate}
    meta = RecordingMeta(robot="spot", source=str(path), rate_hz=rate, speed=speed, extra=extra)
    try:
        return Recording.from_arrays(time, values=np.column_stack([columns[n] for n in names]), names=names, meta=meta)
    except RecordingError as err:
        raise InputError(f"{path}: {err}") from None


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
    the file) on anything unusable. A recording its recorder never closed (:mod:`proprioterrain.recovery`) is
    read from a repaired copy, and ``meta.extra["recovered"]`` says what was kept; ``strict`` refuses it instead.
    """
    from proprioterrain.recovery import readable

    src = Path(path)
    with readable(src, strict=strict) as (copy, recovered):
        if recovered is None:
            _check_exists(src)
            if src.is_file() and src.suffix not in BAG_SUFFIXES:
                raise InputError(f"{src}: not a bag (expected .bag, .mcap, .db3 or a ROS 2 bag folder)")
        streams, _, driver, info = _read_streams(copy, topics or {}, progress)
    if recovered is not None:
        info["recovered"] = recovered.line()
    try:
        assembled = _assemble(src, streams, joint_prefix)
    except (KeyError, AttributeError) as err:  # the bag defines a driver type without a field the driver's has
        field = err.args[0] if isinstance(err, KeyError) else getattr(err, "name", None) or _first_line(err)
        raise InputError(f"{src}: a message definition in the bag lacks the field {field!r}") from None
    kind = {"ros1": "ros1 bag"}.get(driver, f"ros2 {_ros2_storage(src)}")
    return _finish(src, assembled.time, assembled.columns, {**info, **assembled.extra}, speed=speed, source_kind=kind)


def _ros2_storage(path: Path) -> str:
    if path.suffix in (".mcap", ".db3"):
        return "mcap" if path.suffix == ".mcap" else "sqlite3"
    return "mcap" if any(path.glob("*.mcap")) else "sqlite3"


def _check_exists(src: Path) -> None:
    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    if src.is_file() and src.stat().st_size == 0:
        raise InputError(f"{src}: file is empty")
    if src.is_dir() and not (src / "metadata.yaml").is_file():
        raise InputError(f"{src}: folder is not a ROS 2 bag (no metadata.yaml)")


# ====================================================================================== SDK .bddf
_ROBOT_STATE_TYPES = ("bosdyn.api.RobotState", "bosdyn.api.RobotStateResponse")


def _quat_mul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _quat_rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v)
    out: NDArray[np.float64] = v + w * t + np.cross(u, t)
    return out


Pose = tuple[NDArray[np.float64], NDArray[np.float64]]  # (position, quaternion x y z w): parent_tform_child


def _compose(a: Pose, b: Pose) -> Pose:
    return a[0] + _quat_rotate(a[1], b[0]), _quat_mul(a[1], b[1])


def _inverse(a: Pose) -> Pose:
    q = np.array([-a[1][0], -a[1][1], -a[1][2], a[1][3]])
    return -_quat_rotate(q, a[0]), q


def _frame_tform(snapshot: Any, a: str, b: str) -> Pose | None:
    """``a_tform_b`` from a bosdyn ``FrameTreeSnapshot``, or ``None`` when either frame is absent."""
    edges = snapshot.child_to_parent_edge_map

    def root_tform(frame: str) -> Pose | None:
        pose: Pose = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
        seen = set()
        while frame in edges and edges[frame].parent_frame_name and frame not in seen:
            seen.add(frame)
            e = edges[frame]
            p, r = e.parent_tform_child.position, e.parent_tform_child.rotation
            pose = _compose((np.array([p.x, p.y, p.z]), np.array([r.x, r.y, r.z, r.w])), pose)
            frame = e.parent_frame_name
        if frame not in edges:
            return None
        return pose

    ra, rb = root_tform(a), root_tform(b)
    if ra is None or rb is None:
        return None
    return _compose(_inverse(ra), rb)


def read_bddf(path: str | os.PathLike[str], *, speed: float | None = None, progress: bool = False) -> Recording:
    """Read the ``RobotState`` series of a Boston Dynamics SDK ``.bddf`` log into an unlabelled recording.

    All 144 signals are available: joints with acceleration, feet with the terrain block when the robot sent
    it, odom and vision poses (from the transforms snapshot) and velocities; ``body.vel_body.*`` is the odom
    velocity rotated into the body frame. The clock is ``kinematic_state.acquisition_timestamp``.
    """
    src = Path(path)
    _check_exists(src)
    try:
        from bosdyn.api import robot_state_pb2
        from bosdyn.bddf import DataReader, ProtobufReader
    except ImportError:
        raise InputError(
            f"{src}: reading .bddf logs needs bosdyn-core (pip install 'proprioterrain[bosdyn]')"
        ) from None
    try:
        with src.open("rb") as fh:
            data = DataReader(fh)
            reader = ProtobufReader(data)
            series = [
                (name, desc)
                for name, desc in reader.channel_name_to_series_descriptor.items()
                if desc.message_type.type_name in _ROBOT_STATE_TYPES
            ]
            if not series:
                raise InputError(f"{src}: log holds no bosdyn.api.RobotState series")
            name, desc = series[0]
            index = reader.series_index(name)
            is_response = desc.message_type.type_name.endswith("Response")
            cls = robot_state_pb2.RobotStateResponse if is_response else robot_state_pb2.RobotState
            states = []
            stamps = []
            from proprioterrain.progress import track

            count = data.num_data_blocks(index)
            for i in track(range(count), f"reading {src.name}", enabled=progress):
                _, ts, msg = reader.get_message(index, cls, i)
                states.append(msg.robot_state if is_response else msg)
                stamps.append(ts)
    except InputError:
        raise
    except Exception as err:  # bosdyn raises ParseError, struct.error, DecodeError... for damaged logs
        raise InputError(f"{src}: not a readable .bddf log ({_first_line(err)})") from None
    if not states:
        raise InputError(f"{src}: RobotState series {name!r} is empty")
    time, columns, extra = _robot_states(src, states, stamps)
    order = np.argsort(time, kind="stable")
    keep = np.ones(order.size, dtype=bool)
    keep[1:] = np.diff(time[order]) > 0
    rows = order[keep]
    extra["duplicate_stamps_dropped"] = int((~keep).sum())
    extra["series"] = name
    return _finish(
        src, time[rows], {k: v[rows] for k, v in columns.items()}, extra, speed=speed, source_kind="bosdyn bddf"
    )


def _robot_states(
    src: Path, states: Sequence[Any], stamps: Sequence[int]
) -> tuple[NDArray[np.float64], Columns, dict[str, Any]]:
    n = len(states)
    time = np.empty(n)
    cols: dict[str, NDArray[np.float64]] = {}
    present: dict[str, NDArray[np.bool_]] = {}

    def put(name: str, i: int, value: float) -> None:
        if name not in cols:
            cols[name] = np.zeros(n)
            present[name] = np.zeros(n, dtype=bool)
        cols[name][i] = value
        present[name][i] = True

    sdk_legs = {f"{leg}.{dof}": f"{leg}_{dof}" for leg in LEGS for dof in DOFS}
    for i, state in enumerate(states):
        ks = state.kinematic_state
        acq = ks.acquisition_timestamp
        time[i] = acq.seconds + acq.nanos * 1e-9 if ks.HasField("acquisition_timestamp") else stamps[i] / 1e9
        for js in ks.joint_states:
            ours = sdk_legs.get(js.name)
            if ours is None:
                continue  # arm joints
            for q in JOINT_QUANTITIES:
                if js.HasField(q):
                    put(f"joint.{ours}.{q}", i, getattr(js, q).value)
        if state.foot_state and len(state.foot_state) != len(LEGS):
            raise InputError(f"{src}: RobotState {i} has {len(state.foot_state)} feet, expected 4")
        for leg, foot in zip(LEGS, state.foot_state, strict=False):
            if foot.HasField("foot_position_rt_body"):
                p = foot.foot_position_rt_body
                for a in "xyz":
                    put(f"foot.{leg}.position_rt_body.{a}", i, getattr(p, a))
            put(f"foot.{leg}.contact", i, float(foot.contact))
            if foot.HasField("terrain"):
                ter = foot.terrain
                for ours, field in TERRAIN_FIELDS.items():
                    if ours in _VECTOR_TERRAIN:
                        vec = getattr(ter, field)
                        for a in "xyz":
                            put(f"foot.{leg}.{ours}.{a}", i, getattr(vec, a))
                    else:
                        put(f"foot.{leg}.{ours}", i, getattr(ter, field))
        snap = ks.transforms_snapshot
        for frame in ("odom", "vision"):
            pose = _frame_tform(snap, frame, "body")
            if pose is not None:
                for a, v in zip("xyz", pose[0], strict=True):
                    put(f"body.{frame}.position.{a}", i, float(v))
                for a, v in zip("xyzw", pose[1], strict=True):
                    put(f"body.{frame}.orientation.{a}", i, float(v))
            field = f"velocity_of_body_in_{frame}"
            if ks.HasField(field):
                vel = getattr(ks, field)
                for kind in ("linear", "angular"):
                    for a in "xyz":
                        put(f"body.vel_{frame}.{kind}.{a}", i, getattr(getattr(vel, kind), a))
    # a group present in only some states cannot be a column: report and leave it out
    partial = sorted(name for name, mask in present.items() if not mask.all())
    columns = {name: v for name, v in cols.items() if present[name].all()}
    extra: dict[str, Any] = {"driver": "bosdyn sdk"}
    if partial:
        extra["partial_signals_dropped"] = partial
    velocities: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    orientation: dict[str, NDArray[np.float64]] = {}
    for frame in ("odom", "vision"):
        lin_names = [f"body.vel_{frame}.linear.{a}" for a in "xyz"]
        ang_names = [f"body.vel_{frame}.angular.{a}" for a in "xyz"]
        quat_names = [f"body.{frame}.orientation.{a}" for a in "xyzw"]
        if all(nm in columns for nm in lin_names + ang_names + quat_names):
            velocities[frame] = (
                np.column_stack([columns[nm] for nm in lin_names]),
                np.column_stack([columns[nm] for nm in ang_names]),
            )
            orientation[frame] = np.column_stack([columns[nm] for nm in quat_names])
    _add_body_velocity(columns, velocities, orientation, np.ones(n, dtype=bool), extra)
    return time, columns, extra


# ====================================================================================== labels
@dataclass(frozen=True)
class Interval:
    """``[start, end)`` in seconds, labelled ``terrain``."""

    start: float
    end: float
    terrain: str


Clock = Literal["relative", "absolute"]


@dataclass(frozen=True)
class Labels:
    """Labelled intervals from a CSV or YAML file; ``clock`` says whether times count from each recording's
    start (``relative``) or are absolute bag time (``absolute``); ``None`` = detect."""

    path: Path
    intervals: tuple[Interval, ...]
    clock: Clock | None = None


def _clock(path: Path, value: Any) -> Clock | None:
    if value is None or value == "":
        return None
    text = str(value).strip().lower()
    aliases: dict[str, Clock] = {"relative": "relative", "start": "relative", "absolute": "absolute", "bag": "absolute"}
    if text not in aliases:
        raise InputError(f"{path}: clock must be 'relative' (seconds from the start) or 'absolute', got {value!r}")
    return aliases[text]


def read_labels(path: str | os.PathLike[str]) -> Labels:
    """Read an intervals file.

    CSV: a header with ``start,end,terrain`` and optionally ``clock`` (``relative``/``absolute``, the same on every
    row); ``#`` lines are comments. YAML: a list of ``{start, end, terrain}`` mappings, or a mapping with
    ``intervals:`` (that list) and optionally ``clock:``. Intervals must not overlap; one-line
    :class:`InputError` otherwise.
    """
    src = Path(path)
    if not src.is_file():
        raise InputError(f"{src}: no such labels file")
    suffix = src.suffix.lower()
    try:
        text = src.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{src}: unreadable labels file ({_first_line(err)})") from None
    clock: Clock | None = None
    rows: list[Mapping[str, Any]]
    if suffix == ".csv":
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        reader = csv.DictReader(lines, skipinitialspace=True)
        fields = [f.strip().lower() for f in reader.fieldnames or []]
        missing = {"start", "end", "terrain"} - set(fields)
        if missing:
            raise InputError(
                f"{src}: labels CSV needs columns start,end,terrain (missing {', '.join(sorted(missing))})"
            )
        rows = [{(k or "").strip().lower(): v for k, v in row.items()} for row in reader]
        clocks = {_clock(src, r.get("clock")) for r in rows} if "clock" in fields else {None}
        if len(clocks) > 1:
            raise InputError(f"{src}: rows disagree on the clock column")
        clock = clocks.pop() if clocks else None
    elif suffix in (".yaml", ".yml"):
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise InputError(f"{src}: not valid YAML ({_first_line(err)})") from None
        if isinstance(data, Mapping):
            clock = _clock(src, data.get("clock"))
            data = data.get("intervals")
        if not isinstance(data, list) or not all(isinstance(r, Mapping) for r in data):
            raise InputError(f"{src}: labels YAML must be a list of {{start, end, terrain}} or have 'intervals:'")
        rows = data
    else:
        raise InputError(f"{src}: unknown labels format {src.suffix or '(no suffix)'!r} (use .csv, .yaml or .yml)")
    intervals = []
    for k, row in enumerate(rows, start=1):
        try:
            start, end = float(row["start"]), float(row["end"])
            terrain = str(row["terrain"]).strip()
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{src}: interval {k} needs numeric start, end and a terrain") from None
        if not (math.isfinite(start) and math.isfinite(end)) or end <= start:
            raise InputError(f"{src}: interval {k} ({start:g}..{end:g} s) must have start < end")
        if not terrain or terrain == "None":
            raise InputError(f"{src}: interval {k} has no terrain name")
        intervals.append(Interval(start, end, terrain))
    if not intervals:
        raise InputError(f"{src}: labels file holds no intervals")
    intervals.sort(key=lambda iv: iv.start)
    for a, b in itertools.pairwise(intervals):
        if b.start < a.end:
            raise InputError(
                f"{src}: intervals overlap ({a.terrain} {a.start:g}..{a.end:g} s "
                f"and {b.terrain} {b.start:g}..{b.end:g} s)"
            )
    return Labels(src, tuple(intervals), clock)


def _fits(iv: Interval, lo: float, hi: float, slack: float) -> bool:
    return iv.start >= lo - slack and iv.end <= hi + slack


def label_recordings(recs: Sequence[Recording], labels: Labels) -> list[Recording]:
    """Label each recording from ``labels``; samples outside every interval stay unlabelled.

    Every interval must lie within one of the recordings (one period of slack at either end), in the labels'
    clock; when the file does not say which clock, the one under which all intervals fit is used (an error if
    both fit and differ, or neither does).
    """
    if not recs:
        return []
    spans = [(r.time[0], r.time[-1], 1.0 / r.rate) for r in recs]

    def all_fit(clock: Clock) -> Interval | None:
        for iv in labels.intervals:
            ok = any(_fits(iv, 0.0, hi - lo, p) if clock == "relative" else _fits(iv, lo, hi, p) for lo, hi, p in spans)
            if not ok:
                return iv
        return None

    def span(clock: Clock) -> str:
        parts = [f"0..{hi - lo:.3f}" if clock == "relative" else f"{lo:.3f}..{hi:.3f}" for lo, hi, _ in spans]
        where = "s from the start" if clock == "relative" else "s absolute bag time"
        return f"{', '.join(parts)} {where}"

    def out_of_range(bad: Interval, clocks: Sequence[Clock]) -> InputError:
        spans_text = " or ".join(span(c) for c in clocks)
        return InputError(
            f"{labels.path}: interval {bad.terrain} {bad.start:g}..{bad.end:g} s is out of range "
            f"(recording spans {spans_text})"
        )

    clock = labels.clock
    if clock is None:
        rel_bad, abs_bad = all_fit("relative"), all_fit("absolute")
        if rel_bad is None and abs_bad is None and any(lo != 0.0 for lo, _, _ in spans):
            raise InputError(
                f"{labels.path}: interval times fit both seconds-from-start and absolute bag time; "
                "say which with a clock column/key (relative or absolute)"
            )
        if rel_bad is not None and abs_bad is not None:
            raise out_of_range(rel_bad, ("relative", "absolute"))
        clock = "relative" if rel_bad is None else "absolute"
    bad = all_fit(clock)
    if bad is not None:
        raise out_of_range(bad, (clock,))
    out = []
    for rec in recs:
        t = rec.time - rec.time[0] if clock == "relative" else rec.time
        lab = np.full(len(rec), "", dtype=object)
        for iv in labels.intervals:
            lab[(t >= iv.start) & (t < iv.end)] = iv.terrain
        out.append(rec.with_labels(lab).with_meta(extra={**rec.meta.extra, "labels": str(labels.path), "clock": clock}))
    return out


# ====================================================================================== many files
def expand_inputs(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Inputs as given; folders that are not ROS 2 bags expanded (recursively, sorted) to the bags and logs
    inside (bag files and ROS 2 bag folders)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if p.is_file() or (p / "metadata.yaml").is_file():
            out.append(p)
            continue
        found: list[Path] = []
        bag_dirs = sorted(d.parent for d in p.rglob("metadata.yaml"))
        found.extend(bag_dirs)
        for f in sorted(p.rglob("*")):
            known = f.suffix in INPUT_SUFFIXES or f.name.endswith(".bag.active")
            if f.is_file() and known and not any(d in f.parents for d in bag_dirs):
                found.append(f)
        if not found:
            raise InputError(f"{p}: folder holds no bags or .bddf logs")
        out.extend(sorted(found))
    return out


def read_input(
    path: str | os.PathLike[str],
    *,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    speed: float | None = None,
    progress: bool = False,
    strict: bool = False,
) -> Recording:
    """:func:`read_bddf` for ``.bddf`` logs, :func:`read_bag` for everything else."""
    src = Path(path)
    if src.suffix == ".bddf":
        return read_bddf(src, speed=speed, progress=progress)
    return read_bag(src, topics=topics, joint_prefix=joint_prefix, speed=speed, progress=progress, strict=strict)


def output_name(path: Path) -> str:
    """``run.bag`` (or ``run.bag.active``) → ``run.parquet``; a ROS 2 bag folder ``run/`` → ``run.parquet``."""
    name = path.name.removesuffix(".active")
    return (name if path.is_dir() else Path(name).stem) + ".parquet"


def ingest(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    terrain: str | None = None,
    labels: str | os.PathLike[str] | None = None,
    speed: float | None = None,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    progress: bool = False,
    report: Callable[[Path, Recording, Path], None] | None = None,
    strict: bool = False,
) -> list[tuple[Path, Recording]]:
    """Read every input, label it, and write one Parquet per input into ``out_dir``.

    Everything is read and checked before anything is written, so a bad input leaves no output at all; each
    file is written atomically. ``strict`` refuses crashed recordings instead of recovering them. Returns
    ``(output path, recording)`` pairs.
    """
    from proprioterrain.io import write_recording

    if terrain is not None and labels is not None:
        raise InputError("give either a terrain for the whole file or a labels file, not both")
    if terrain is not None and not terrain.strip():
        raise InputError("terrain name is empty")
    if speed is not None and not math.isfinite(speed):
        raise InputError(f"speed must be a finite number of m/s, got {speed}")
    label_set = read_labels(labels) if labels is not None else None
    inputs = expand_inputs(paths)
    if not inputs:
        raise InputError("no inputs given")
    out = Path(out_dir)
    targets: dict[str, Path] = {}
    for p in inputs:
        name = output_name(p)
        if name in targets:
            raise InputError(f"{p}: output {name} would overwrite the one from {targets[name]}; rename one input")
        targets[name] = p
    recs = [
        read_input(p, topics=topics, joint_prefix=joint_prefix, speed=speed, progress=progress, strict=strict)
        for p in inputs
    ]
    if terrain is not None:
        recs = [r.with_labels(np.full(len(r), terrain.strip(), dtype=object)) for r in recs]
    elif label_set is not None:
        recs = label_recordings(recs, label_set)
    results = []
    for p, rec in zip(inputs, recs, strict=True):
        target = write_recording(rec, out / output_name(p))
        if report is not None:
            report(p, rec, target)
        results.append((target, rec))
    return results


def describe(rec: Recording, max_gaps: int = 5) -> str:
    """One line about an ingested recording: size, measured rate, gaps, missing groups, dropped samples."""
    extra = rec.meta.extra
    parts = [f"{len(rec)} samples, {rec.duration:.1f} s, {rec.measured_rate:.2f} Hz measured, {rec.n_signals} signals"]
    gaps = extra.get("gaps", [])
    if gaps:
        listed = ", ".join(f"at {g['after']:.2f} s ({g['seconds']:.2f} s)" for g in gaps[:max_gaps])
        more = f" +{len(gaps) - max_gaps} more" if len(gaps) > max_gaps else ""
        parts.append(f"{len(gaps)} gap(s) > 2 periods: {listed}{more}")
    else:
        parts.append("no gaps")
    dropped = {k: v for k, v in (extra.get("dropped_unmatched") or {}).items() if v}
    if dropped:
        parts.append("samples dropped (no matching message): " + ", ".join(f"{k} {v}" for k, v in dropped.items()))
    if extra.get("duplicate_stamps_dropped"):
        parts.append(f"{extra['duplicate_stamps_dropped']} duplicate stamps dropped")
    if extra.get("recovered"):
        parts.append(extra["recovered"])
    if extra.get("missing"):
        parts.append("absent: " + ", ".join(extra["missing"]))
    if extra.get("vel_body_skipped"):
        parts.append(f"no body.vel_body ({extra['vel_body_skipped']})")
    if rec.labels is not None:
        parts.append(
            "labels: " + (", ".join(rec.terrains()) or "none") + f" ({int((rec.labels == '').sum())} unlabelled)"
        )
    return "; ".join(parts)
