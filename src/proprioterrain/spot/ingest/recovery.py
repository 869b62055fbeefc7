"""Crashed recordings made readable again: ``rosbag reindex`` / ``mcap recover`` behaviour, on copies.

A recorder that dies (battery out, ``kill -9``, power cut) leaves a recording its readers refuse or misread:

- ROS 1: a ``.bag`` (often still named ``.bag.active``) whose header has ``index_pos`` 0 or pointing past the end
  of the file: no index, connection or chunk-info records at the end, and maybe a last chunk still open
  (``rosbag record`` writes an open chunk's records straight after a chunk header of size 0) or cut short;
- ROS 2 MCAP: no summary and no footer, maybe a torn last record;
- ROS 2 sqlite3: committed messages still in an un-checkpointed ``-wal`` file beside the ``.db3`` (rosbags opens
  the database immutable and would not see them), and maybe no ``metadata.yaml`` in the bag folder.

:func:`detect` names the damage from a few bytes (``None`` for anything else, including real corruption, which
the readers refuse as before). :func:`readable` yields a path the normal readers accept: the input itself when
undamaged, otherwise a repaired copy in a temporary folder, written with rosbags' ROS 1 writer, the ``mcap``
writer, or sqlite's own WAL recovery. The damaged original is only ever read.
"""

from __future__ import annotations

import bz2
import contextlib
import io
import os
import shutil
import sqlite3
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from proprioterrain.errors import InputError, first_line

__all__ = ["Damage", "Recovery", "detect", "readable", "repair"]

_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_MSGDATA, _OP_BAGHEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNKINFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_MCAP_RECORD = struct.Struct("<BQ")
_MCAP_FOOTER, _MCAP_SCHEMA, _MCAP_CHANNEL, _MCAP_MESSAGE, _MCAP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06


@dataclass(frozen=True)
class Damage:
    """What is wrong with a recording: ``kind`` (``ros1``, ``mcap``, ``sqlite3``), the storage file to repair,
    and a short phrase for messages."""

    kind: str
    storage: Path
    what: str


@dataclass(frozen=True)
class Recovery:
    """What a repair kept: messages, their bag-time span (ns) and the bytes of the torn tail it dropped."""

    source: Path
    damage: str
    messages: int
    t0_ns: int
    t1_ns: int
    lost_bytes: int | None  # None: not measurable (uncommitted WAL frames are discarded by sqlite itself)

    def line(self) -> str:
        """``recovered N messages (t0–t1), lost the torn tail after t1`` (times in s of bag time)."""
        t0, t1 = self.t0_ns / 1e9, self.t1_ns / 1e9
        lost = "" if self.lost_bytes is None else f" ({self.lost_bytes} bytes)"
        return f"recovered {self.messages} messages ({t0:.3f}–{t1:.3f} s), lost the torn tail after {t1:.3f} s{lost}"


# ====================================================================================== detection
def _storage_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in (".db3", ".mcap"))


def detect(path: Path) -> Damage | None:
    """The crash damage of the recording at ``path``, or ``None`` when it shows none (or is not a recording)."""
    if path.is_dir():
        files = _storage_files(path)
        no_meta = not (path / "metadata.yaml").is_file()
        if not files:
            return None
        if len(files) > 1:
            if no_meta:
                raise InputError(f"{path}: split bag ({len(files)} storage files) without metadata.yaml")
            return None
        inner = detect(files[0])
        if inner is not None or not no_meta:
            return inner
        kind = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
        return Damage(kind, files[0], "ROS 2 bag folder without metadata.yaml")
    if not path.is_file():
        return None
    name = path.name.lower()
    if name.endswith((".bag", ".bag.active")):
        return _detect_ros1(path, active=name.endswith(".active"))
    if path.suffix == ".mcap":
        return _detect_mcap(path)
    if path.suffix == ".db3":
        wal = path.with_name(path.name + "-wal")
        if wal.is_file() and wal.stat().st_size > 0:
            return Damage("sqlite3", path, f"un-checkpointed write-ahead log {wal.name}")
    return None


def _detect_ros1(path: Path, *, active: bool) -> Damage | None:
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(8192)
    if not head.startswith(_ROS1_MAGIC):
        return None
    try:
        header, _, _ = _ros1_record(head, len(_ROS1_MAGIC))
        index_pos = _U64.unpack(header[b"index_pos"])[0] if header.get(b"op") == bytes([_OP_BAGHEADER]) else None
    except (KeyError, struct.error, ValueError):
        return None
    if index_pos == 0:
        return Damage("ros1", path, "unindexed ROS 1 bag (its recorder never closed it)")
    if index_pos is not None and (index_pos >= size or not _whole_records(path, index_pos)):
        return Damage("ros1", path, f"ROS 1 bag cut short (index at byte {index_pos}, file ends at {size})")
    if active:
        return Damage("ros1", path, "ROS 1 bag left .active by its recorder")
    return None


def _whole_records(path: Path, pos: int) -> bool:
    """Whether the records from ``pos`` (the index section of a closed bag) run whole to the end of the file."""
    with path.open("rb") as fh:
        fh.seek(pos)
        tail = fh.read()
    pos = 0
    try:
        while pos < len(tail):
            _, _, pos = _ros1_record(tail, pos)
    except (ValueError, struct.error):
        return False
    return True


def _detect_mcap(path: Path) -> Damage | None:
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(8)
        fh.seek(max(size - 8, 0))
        tail = fh.read(8)
    if head != _MCAP_MAGIC or size < 16:
        return None
    if tail != _MCAP_MAGIC:
        return Damage("mcap", path, "MCAP without summary or footer (its recorder never closed it)")
    return None


# ====================================================================================== repair
@contextlib.contextmanager
def readable(path: Path, *, strict: bool = False) -> Iterator[tuple[Path, Recovery | None]]:
    """Yield ``(path to read, recovery report)``: ``path`` itself and ``None`` when undamaged, else a repaired copy.

    ``strict`` refuses a damaged recording instead. A one-line :class:`InputError` raised inside the block that
    names the copy is re-raised naming ``path``.
    """
    damage = detect(path)
    if damage is None:
        yield path, None
        return
    if strict:
        raise InputError(f"{path}: {damage.what}; not recovered (strict)")
    with tempfile.TemporaryDirectory(prefix="proprioterrain-recover-") as tmp:
        copy, report = repair(path, damage, Path(tmp))
        try:
            yield copy, report
        except InputError as err:
            raise type(err)(str(err).replace(str(copy), str(path))) from None


def repair(path: Path, damage: Damage, folder: Path) -> tuple[Path, Recovery]:
    """Write a readable copy of the damaged recording ``path`` into ``folder``; return it and what it kept."""
    stem = damage.storage.name.split(".")[0] or "recovered"
    if damage.kind == "ros1":
        copy = folder / f"{stem}.bag"
        messages, t0, t1, lost = _repair_ros1(damage.storage, copy)
    elif damage.kind == "mcap":
        copy = folder / f"{stem}.mcap"
        messages, t0, t1, lost = _repair_mcap(damage.storage, copy)
    else:
        copy = folder / f"{stem}.db3"
        messages, t0, t1 = _repair_sqlite(damage.storage, copy)
        lost = None
    if not messages:
        raise InputError(f"{path}: {damage.what}, and no complete message in it")
    return copy, Recovery(path, damage.what, messages, t0, t1, lost)


# -------------------------------------------------------------------------------------- ROS 1
def _ros1_fields(buf: bytes | memoryview, pos: int, end: int) -> dict[bytes, bytes]:
    fields = {}
    while pos < end:
        (size,) = _U32.unpack_from(buf, pos)
        if pos + 4 + size > end:
            raise ValueError("record header field runs past its header")
        name, sep, value = bytes(buf[pos + 4 : pos + 4 + size]).partition(b"=")
        if not sep:
            raise ValueError("record header field without '='")
        fields[name] = value
        pos += 4 + size
    return fields


def _ros1_record(buf: bytes | memoryview, pos: int) -> tuple[dict[bytes, bytes], int, int]:
    """Header fields, data start and data end of the complete record at ``pos`` (``ValueError`` if torn)."""
    (hlen,) = _U32.unpack_from(buf, pos)
    if pos + 8 + hlen > len(buf):
        raise ValueError("torn record header")
    header = _ros1_fields(buf, pos + 4, pos + 4 + hlen)
    (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
    start = pos + 8 + hlen
    if start + dlen > len(buf):
        raise ValueError("torn record data")
    return header, start, start + dlen


class _Ros1Salvage:
    """Connections and complete messages collected from a ROS 1 bag's records, in file order."""

    def __init__(self) -> None:
        self.connections: dict[int, dict[bytes, bytes]] = {}
        self.messages: list[tuple[int, int, bytes]] = []  # (conn, time ns, data)

    def take(self, buf: bytes | memoryview, pos: int, end: int) -> tuple[int, bytes | None]:
        """Take the connection and message records of ``buf[pos:end]``; return where the complete ones end, and
        the compression of the open chunk (header of size 0, its data following) that starts there, if any."""
        view = memoryview(buf)[:end]
        while pos < end:
            try:
                header, start, stop = _ros1_record(view, pos)
                op = header[b"op"][0]
            except (KeyError, IndexError, ValueError, struct.error):
                return pos, None
            if op == _OP_CONNECTION:
                (conn,) = _U32.unpack(header[b"conn"])
                fields = _ros1_fields(view, start, stop)
                self.connections.setdefault(conn, {**fields, b"topic": header.get(b"topic", fields.get(b"topic", b""))})
            elif op == _OP_MSGDATA:
                (conn,) = _U32.unpack(header[b"conn"])
                sec, nsec = struct.unpack("<II", header[b"time"])
                self.messages.append((conn, sec * 1_000_000_000 + nsec, bytes(view[start:stop])))
            elif op == _OP_CHUNK and stop == start:
                return stop, header.get(b"compression", b"none")
            elif op not in (_OP_BAGHEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNKINFO):
                return pos, None
            if op == _OP_CHUNK:
                body = _ros1_chunk_body(header.get(b"compression", b"none"), bytes(view[start:stop]))
                if body is None:
                    return pos, None
                done, _ = self.take(body, 0, len(body))
                if done < len(body):
                    return pos, None  # a closed chunk that does not parse whole: damaged, not torn
            pos = stop
        return pos, None


def _ros1_chunk_body(kind: bytes, data: bytes) -> bytes | None:
    try:
        if kind == b"bz2":
            return bz2.decompress(data)
        if kind == b"lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except (OSError, ValueError, RuntimeError):
        return None
    return data if kind == b"none" else None


def _ros1_open_chunk(kind: bytes, data: bytes) -> bytes:
    """What can be decompressed of an open chunk's (unterminated) compressed stream."""
    try:
        if kind == b"bz2":
            return bz2.BZ2Decompressor().decompress(data)
        if kind == b"lz4":
            import lz4.frame

            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
    except (OSError, ValueError, RuntimeError, EOFError):
        return b""
    return b""


def _msgtype(ros1_type: bytes) -> str:
    """``sensor_msgs/JointState`` → ``sensor_msgs/msg/JointState`` (rosbags' names)."""
    pkg, _, name = ros1_type.decode().rpartition("/")
    return name if not pkg else f"{pkg.removesuffix('/msg')}/msg/{name}"


def _repair_ros1(src: Path, dst: Path) -> tuple[int, int, int, int | None]:
    """Every complete message of an unindexed or cut ROS 1 bag, rewritten as an indexed bag (``rosbag reindex``)."""
    from rosbags.rosbag1 import Writer, WriterError

    data = src.read_bytes()
    salvage = _Ros1Salvage()
    pos, lost = len(_ROS1_MAGIC), None
    while True:
        pos, open_kind = salvage.take(data, pos, len(data))
        if open_kind is None:
            lost = len(data) - pos
            break
        if open_kind != b"none":
            # an open compressed chunk: what its unterminated stream yields; the torn part is not measurable
            body = _ros1_open_chunk(open_kind, data[pos:])
            salvage.take(body, 0, len(body))
            break
        # an open uncompressed chunk: its records follow at top level, read on
    messages = [m for m in salvage.messages if m[0] in salvage.connections]
    if not messages:
        return 0, 0, 0, lost
    with Writer(dst) as writer:
        conns: dict[int, Any] = {}
        known: dict[tuple[bytes, ...], Any] = {}
        for cid, fields in sorted(salvage.connections.items()):
            key = tuple(fields.get(k, b"") for k in (b"topic", b"type", b"md5sum", b"callerid", b"latching"))
            if key not in known:
                try:
                    known[key] = writer.add_connection(
                        fields[b"topic"].decode(),
                        _msgtype(fields[b"type"]),
                        msgdef=fields[b"message_definition"].decode(),
                        md5sum=fields[b"md5sum"].decode(),
                        callerid=fields[b"callerid"].decode() if b"callerid" in fields else None,
                        latching=int(fields[b"latching"]) if fields.get(b"latching", b"").isdigit() else None,
                    )
                except (KeyError, UnicodeDecodeError, WriterError) as err:
                    raise InputError(f"{src}: unusable connection record {cid} ({first_line(err)})") from None
            conns[cid] = known[key]
        for cid, ns, raw in messages:
            writer.write(conns[cid], ns, raw)
    times = [ns for _, ns, _ in messages]
    return len(messages), min(times), max(times), lost


# -------------------------------------------------------------------------------------- MCAP
def _repair_mcap(src: Path, dst: Path) -> tuple[int, int, int, int]:
    """Every complete record of an MCAP without summary/footer, rewritten with a summary (``mcap recover``)."""
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Header, Message, Schema
    from mcap.stream_reader import breakup_chunk
    from mcap.writer import CompressionType, Writer

    data = src.read_bytes()
    pos, header = len(_MCAP_MAGIC), None
    records: list[Any] = []
    while pos + _MCAP_RECORD.size <= len(data):
        opcode, length = _MCAP_RECORD.unpack_from(data, pos)
        start, end = pos + _MCAP_RECORD.size, pos + _MCAP_RECORD.size + length
        if end > len(data) or opcode == _MCAP_FOOTER:
            break
        stream = ReadDataStream(io.BytesIO(data[start:end]))
        try:
            if opcode == 0x01:
                header = Header.read(stream)
            elif opcode in (_MCAP_SCHEMA, _MCAP_CHANNEL):
                records.append((Schema if opcode == _MCAP_SCHEMA else Channel).read(stream))
            elif opcode == _MCAP_MESSAGE:
                records.append(Message.read(stream, length))
            elif opcode == _MCAP_CHUNK:
                records.extend(breakup_chunk(Chunk.read(stream), validate_crc=True))
        except (McapError, ValueError, struct.error, EOFError, RuntimeError):
            break  # corrupt rather than torn: everything from here on is lost
        pos = end
    schemas = {r.id: r for r in records if isinstance(r, Schema)}
    messages = [r for r in records if isinstance(r, Message)]
    channels = {r.id: r for r in records if isinstance(r, Channel)}
    messages = [m for m in messages if m.channel_id in channels]
    if header is None or not messages:
        return 0, 0, 0, len(data) - pos
    with dst.open("wb") as fh:
        writer = Writer(fh, compression=CompressionType.NONE)
        writer.start(profile=header.profile, library=header.library)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in schemas.items() if sid != 0}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata))
            for cid, c in channels.items()
        }
        for m in messages:
            writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
    times = [m.log_time for m in messages]
    return len(messages), min(times), max(times), len(data) - pos


# -------------------------------------------------------------------------------------- sqlite3
def _repair_sqlite(src: Path, dst: Path) -> tuple[int, int, int]:
    """A killed recorder's ``.db3`` with its WAL checkpointed into a copy (sqlite's own recovery), journal off."""
    shutil.copyfile(src, dst)
    wal = src.with_name(src.name + "-wal")
    if wal.is_file():
        shutil.copyfile(wal, dst.with_name(dst.name + "-wal"))
    try:
        con = sqlite3.connect(dst)
        try:
            con.execute("PRAGMA journal_mode=DELETE")
            row = con.execute("SELECT count(*), min(timestamp), max(timestamp) FROM messages").fetchone()
        finally:
            con.close()
    except sqlite3.Error as err:
        raise InputError(f"{src}: unrecoverable sqlite3 bag ({first_line(err)})") from None
    count, t0, t1 = row
    for leftover in (dst.with_name(dst.name + "-wal"), dst.with_name(dst.name + "-shm")):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(leftover)
    return int(count), int(t0 or 0), int(t1 or 0)
