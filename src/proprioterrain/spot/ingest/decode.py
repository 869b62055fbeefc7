"""Fixed-layout decoding: messages of one topic that share a byte layout, decoded together with numpy.

Messages that share a byte layout (same length, same strings and sequence lengths — the normal case for a
driver) are decoded at offsets computed from the bag's own message definition, checked against rosbags'
deserializer on the first message of each layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

__all__ = ["ByteLayout", "Columns", "Group", "LayoutError", "RawMessages", "Stream", "decode", "gather", "stamp_ns"]

_MAX_SCANNED_LAYOUTS = 16

Columns = dict[str, NDArray[np.float64]]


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


class LayoutError(Exception):
    """A message cannot be decoded at fixed offsets (unsupported field type or a layout mismatch)."""


@dataclass
class ByteLayout:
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
    """Computes a message's :class:`ByteLayout` from its type definition and one deserialized instance."""

    def __init__(self, store: Typestore, *, ros1: bool, align_empty: bool = False) -> None:
        self.store, self.ros1, self.align_empty = store, ros1, align_empty

    def layout(self, typename: str, obj: Any) -> ByteLayout:
        self.leaves: dict[str, tuple[int, str, int]] = {}
        self.const: list[tuple[int, int]] = [] if self.ros1 else [(0, 4)]
        end = self._walk(typename, obj, 0 if self.ros1 else 4, "")
        return ByteLayout(end, self.leaves, self.const)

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
                    raise LayoutError(f"nested arrays in {typename}.{name}")
            else:
                raise LayoutError(f"field kind {kind} in {typename}.{name}")
        return pos

    @staticmethod
    def _dtype(name: str) -> str:
        try:
            return _PRIMITIVES[name]
        except KeyError:
            raise LayoutError(f"field type {name}") from None


def _resolve(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = obj[int(part)] if part.isdigit() else _field(obj, part)
    return obj


@dataclass
class Group:
    """Messages of one topic that share a layout: their row indices, decoded leaves and one of them decoded."""

    rows: NDArray[np.intp]
    values: dict[str, NDArray[Any]]
    ref: Any


def _extract(block: NDArray[np.uint8], layout: ByteLayout) -> dict[str, NDArray[Any]]:
    out: dict[str, NDArray[Any]] = {}
    for path, (off, dtype, count) in layout.leaves.items():
        size = np.dtype(dtype).itemsize
        width = size * max(count, 1)
        cols = np.ascontiguousarray(block[:, off : off + width]).view(dtype)
        out[path] = cols[:, 0] if count == -1 else cols
    return out


def _layout_for(store: Typestore, typename: str, raw: bytes, ref: Any, ros1: bool) -> ByteLayout:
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
    raise LayoutError(f"cannot map the byte layout of {typename}")


@dataclass
class RawMessages:
    """Serialized messages of one topic: message ``i`` is ``buf[starts[i] : starts[i] + lengths[i]]``."""

    buf: bytes
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]

    @classmethod
    def from_list(cls, raws: Sequence[bytes]) -> RawMessages:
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


def decode(store: Typestore, typename: str, raws: RawMessages, *, ros1: bool) -> list[Group]:
    """Decode messages of one type into groups of identical layout (usually one group)."""
    deserialize = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    lengths = raws.lengths
    remaining = np.arange(len(raws))
    groups: list[Group] = []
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
        groups.append(Group(rows=rows, values=values, ref=ref))
        remaining = np.setdiff1d(remaining, rows, assume_unique=True)
    return groups


def _object_values(
    ref: Any, layout: ByteLayout | None, store: Typestore, typename: str, ros1: bool
) -> dict[str, NDArray[Any]]:
    """Leaves of one message as a group of one row (the path for irregular or big-endian messages)."""
    if layout is None:
        layout = _Walker(store, ros1=ros1).layout(typename, ref)  # offsets unused: only the leaf paths
    out: dict[str, NDArray[Any]] = {}
    for path, (_, dtype, count) in layout.leaves.items():
        value = np.asarray(_resolve(ref, path), dtype=dtype)
        out[path] = value.reshape(1) if count == -1 else value.reshape(1, -1)
    return out


def gather(groups: list[Group], n: int, path: str) -> NDArray[np.float64]:
    """One scalar leaf across all groups, as float64."""
    out = np.zeros(n)
    for g in groups:
        out[g.rows] = g.values[path]
    return out


@dataclass
class Stream:
    """The decoded messages of one driver stream's topic, with their bag receive times."""

    topic: str
    receive_ns: NDArray[np.int64]
    groups: list[Group]

    @property
    def n(self) -> int:
        return int(self.receive_ns.size)


def stamp_ns(groups: list[Group], n: int) -> NDArray[np.int64]:
    """The header stamps of ``n`` messages, in nanoseconds."""
    out = np.zeros(n, dtype=np.int64)
    for g in groups:
        sec = g.values["header.stamp.sec"].astype(np.int64)
        out[g.rows] = sec * 1_000_000_000 + g.values["header.stamp.nanosec"].astype(np.int64)
    return out
