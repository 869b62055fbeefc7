"""The indexed ROS 1 reader: raw messages of a ``.bag`` located with its chunk indexes, sliced out with numpy."""

from __future__ import annotations

import struct
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from proprioterrain.spot.ingest.decode import LayoutError, RawMessages

__all__ = ["scan"]

_U32 = struct.Struct("<I")
_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_OP_MSGDATA, _OP_INDEX, _OP_CHUNK = 0x02, 0x04, 0x05


def _ros1_header(buf: bytes, pos: int, end: int) -> dict[bytes, bytes]:
    fields = {}
    while pos < end:
        (size,) = _U32.unpack_from(buf, pos)
        field = buf[pos + 4 : pos + 4 + size]
        name, sep, value = field.partition(b"=")
        if not sep:
            raise LayoutError("record header field without '='")
        fields[name] = value
        pos += 4 + size
    return fields


def _gather_u32(buf: NDArray[np.uint8], offsets: NDArray[np.int64]) -> NDArray[np.int64]:
    if offsets.size and (offsets.min() < 0 or offsets.max() + 4 > buf.size):
        raise LayoutError("record offset outside its chunk")
    return buf[offsets[:, None] + np.arange(4)].copy().view("<u4")[:, 0].astype(np.int64)


def scan(path: Path, wanted: Mapping[int, int]) -> dict[int, tuple[RawMessages, NDArray[np.int64]]]:
    """Raw messages of the ``wanted`` connections of a ROS 1 bag, located with the bag's chunk indexes.

    The per-chunk index records give every message's time and offset, so each chunk is decompressed once and
    its messages are sliced out with numpy, without a Python step per message. Raises :class:`LayoutError`
    on anything unexpected (the caller then uses rosbags' reader, which reports real damage).
    """
    import bz2

    data = path.read_bytes()
    if not data.startswith(_ROS1_MAGIC):
        raise LayoutError("not a ROS 1 bag v2.0")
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
                raise LayoutError("record runs past the end of the file")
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
                    raise LayoutError(f"chunk compression {kind!r}")
                chunks.append(body)
            elif op == _OP_INDEX and chunks:
                (cid,) = _U32.unpack_from(header[b"conn"])
                if cid in entries:
                    (count,) = _U32.unpack_from(header[b"count"])
                    table = np.frombuffer(data, dtype="<u4", count=3 * count, offset=dpos).reshape(count, 3)
                    entries[cid].append((len(chunks) - 1, table))
    except (KeyError, IndexError, ValueError, struct.error, OSError) as err:
        raise LayoutError(f"bag structure ({err})") from None
    bases = np.zeros(len(chunks) + 1, dtype=np.int64)
    np.cumsum([len(c) for c in chunks], out=bases[1:])
    flat = b"".join(chunks)
    arr = np.frombuffer(flat, dtype=np.uint8)
    out: dict[int, tuple[RawMessages, NDArray[np.int64]]] = {}
    for cid, tables in entries.items():
        if not tables:
            starts = np.zeros(0, dtype=np.int64)
            times = np.zeros(0, dtype=np.int64)
        else:
            starts = np.concatenate([bases[c] + t[:, 2].astype(np.int64) for c, t in tables])
            times = np.concatenate([t[:, 0].astype(np.int64) * 1_000_000_000 + t[:, 1] for _, t in tables])
        if starts.size != wanted[cid]:
            raise LayoutError("index counts disagree with the connection's message count")
        hlen = _gather_u32(arr, starts)
        dlen = _gather_u32(arr, starts + 4 + hlen)
        data_starts = starts + 8 + hlen
        if data_starts.size and (data_starts + dlen).max() > arr.size:
            raise LayoutError("message runs past its chunk")
        order = np.argsort(times, kind="stable")
        out[cid] = (RawMessages(flat, data_starts[order], dlen[order]), times[order])
    return out
