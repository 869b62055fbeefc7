"""Crashed recordings: each kind is made from a properly closed bag (index stripped, last chunk left open, file cut,
a real recorder process killed) and what ingest recovers is checked value by value against the closed bag."""

from __future__ import annotations

import bz2
import hashlib
import os
import shutil
import signal
import sqlite3
import struct
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Iterator
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
from mcap.reader import make_reader

from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.signals import Recording
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.ingest import describe, read_bag
from proprioterrain.spot.ingest.recovery import detect
from test_bags import small_recording

from conftest import IN_CI

U32 = struct.Struct("<I")
MSGS_PER_SAMPLE = 4  # joint states, feet, odometry, twist: written in that order, sample by sample
N = 2000  # 4-5 MB: several 1 MiB chunks in every format


@pytest.fixture(scope="module")
def closed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Recording]]:
    """Properly closed bags of one recording (uncompressed and bz2 ROS 1, MCAP, sqlite3) and what ingest reads."""
    folder = tmp_path_factory.mktemp("closed")
    rec = small_recording(N)
    out = {}
    for name, kwargs in {"run.bag": {}, "bz2.bag": {"compression": "bz2"}, "run.mcap": {}, "run.db3": {}}.items():
        path = write_spot_bag(rec, folder / name, **kwargs)  # type: ignore[arg-type]
        out[name] = (path, read_bag(path))
    return out


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def assert_prefix(got: Recording, ref: Recording, samples: int) -> None:
    """``got`` is exactly the first ``samples`` samples of ``ref``: same names, times and every value."""
    assert len(got) == samples and got.names == ref.names
    np.testing.assert_array_equal(got.time, ref.time[:samples])
    np.testing.assert_array_equal(got.values, ref.values[:samples])


def recovered_line(rec: Recording) -> str:
    line = rec.meta.extra["recovered"]
    assert isinstance(line, str) and line in describe(rec)
    return line


# ------------------------------------------------------------------------------------------ ROS 1 fixtures
def ros1_records(buf: bytes, pos: int, end: int) -> Iterator[tuple[int, dict[bytes, bytes], int, int]]:
    """(record start, header fields, data start, data end) of the ROS 1 records in ``buf[pos:end]``."""
    while pos < end:
        (hlen,) = U32.unpack_from(buf, pos)
        fields, p = {}, pos + 4
        while p < pos + 4 + hlen:
            (flen,) = U32.unpack_from(buf, p)
            name, _, value = buf[p + 4 : p + 4 + flen].partition(b"=")
            fields[name] = value
            p += 4 + flen
        (dlen,) = U32.unpack_from(buf, pos + 4 + hlen)
        start = pos + 8 + hlen
        yield pos, fields, start, start + dlen
        pos = start + dlen


def ros1_record(fields: dict[bytes, bytes], data: bytes) -> bytes:
    header = b"".join(U32.pack(len(k) + 1 + len(v)) + k + b"=" + v for k, v in fields.items())
    return U32.pack(len(header)) + header + U32.pack(len(data)) + data


def chunk_messages(body: bytes) -> list[tuple[int, int]]:
    """(start, end) of each message data record in a chunk body."""
    return [(s, e) for s, f, _, e in ros1_records(body, 0, len(body)) if f[b"op"] == b"\x02"]


def as_killed_recording(
    closed: Path, dst: Path, *, open_last: bool, cut_message: int | None = None, lz4_open: bool = False
) -> int:
    """Write ``closed`` as ``rosbag record`` leaves it when killed: header ``index_pos`` 0, no index section, and
    (``open_last``) the last chunk still open: a chunk header of size 0 with its records following, cut inside
    its message number ``cut_message`` (``lz4_open``: its records as an lz4 stream of 64 KiB blocks, cut in the
    middle). Returns how many messages are complete in the result."""
    data = closed.read_bytes()
    magic = len(b"#ROSBAG V2.0\n")
    _, bag_header, _, _ = next(ros1_records(data, magic, len(data)))
    (index_pos,) = struct.unpack("<Q", bag_header[b"index_pos"])
    records = list(ros1_records(data, magic, index_pos))
    chunks = [(s, f, a, b) for s, f, a, b in records if f[b"op"] == b"\x05"]
    bodies = [bz2.decompress(data[a:b]) if f[b"compression"] == b"bz2" else data[a:b] for _, f, a, b in chunks]
    out = bytearray(data[:index_pos])
    field = out.index(b"index_pos=") + len(b"index_pos=")
    out[field : field + 8] = bytes(8)
    complete = sum(len(chunk_messages(b)) for b in bodies)
    if open_last:
        last_start, fields, _, _ = chunks[-1]
        assert fields[b"compression"] == b"none"
        body = bodies[-1]
        del out[last_start:]
        if lz4_open:
            stream = lz4.frame.compress(body, block_size=lz4.frame.BLOCKSIZE_MAX64KB, content_checksum=True)
            stream = stream[: len(stream) // 2]
            readable = lz4.frame.LZ4FrameDecompressor().decompress(stream)
            out += ros1_record({b"op": b"\x05", b"compression": b"lz4", b"size": U32.pack(0)}, b"") + stream
            kept = [m for m in chunk_messages(body) if m[1] <= len(readable)]
            assert 0 < len(kept) < len(chunk_messages(body))
            dst.write_bytes(bytes(out))
            return complete - len(chunk_messages(body)) + len(kept)
        out += ros1_record({b"op": b"\x05", b"compression": b"none", b"size": U32.pack(0)}, b"") + body
        if cut_message is not None:
            messages = chunk_messages(body)
            start, end = messages[cut_message]
            del out[len(out) - len(body) + (start + end) // 2 :]
            complete -= len(messages) - cut_message
    dst.write_bytes(bytes(out))
    return complete


@pytest.mark.parametrize("name", ["run.bag", "bz2.bag"])
def test_unindexed_ros1_bag_reads_like_the_closed_one(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]], name: str
) -> None:
    path, ref = closed[name]
    bad = tmp_path / "killed.bag.active"
    complete = as_killed_recording(path, bad, open_last=False)
    assert complete == N * MSGS_PER_SAMPLE
    before = digest(bad)
    rec = read_bag(bad)
    assert_prefix(rec, ref, N)
    assert rec.meta.source == str(bad)
    assert recovered_line(rec).startswith(f"recovered {complete} messages (")
    assert digest(bad) == before and sorted(p.name for p in tmp_path.iterdir()) == ["killed.bag.active"]


@pytest.mark.parametrize("cut_message", [None, 0, 57])
def test_open_last_chunk_keeps_every_complete_message(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]], cut_message: int | None
) -> None:
    path, ref = closed["run.bag"]
    bad = tmp_path / "killed.bag"
    complete = as_killed_recording(path, bad, open_last=True, cut_message=cut_message)
    rec = read_bag(bad)
    assert_prefix(rec, ref, complete // MSGS_PER_SAMPLE)
    t1 = (ref.time[(complete - 1) // MSGS_PER_SAMPLE] * 1e9 + [0, 1000, 2000, 3000][(complete - 1) % 4]) / 1e9
    line = recovered_line(rec)
    assert line.startswith(f"recovered {complete} messages ({ref.time[0]:.3f}–{t1:.3f} s)"), line
    assert f"lost the torn tail after {t1:.3f} s" in line
    if cut_message is None:
        assert complete == N * MSGS_PER_SAMPLE and line.endswith("(0 bytes)")
    else:
        assert complete < N * MSGS_PER_SAMPLE and not line.endswith("(0 bytes)")


def test_open_lz4_chunk_keeps_what_its_stream_yields(tmp_path: Path, closed: dict[str, tuple[Path, Recording]]) -> None:
    path, ref = closed["run.bag"]
    bad = tmp_path / "killed.bag"
    complete = as_killed_recording(path, bad, open_last=True, lz4_open=True)
    rec = read_bag(bad)
    assert_prefix(rec, ref, complete // MSGS_PER_SAMPLE)
    line = recovered_line(rec)
    assert line.startswith(f"recovered {complete} messages (") and line.endswith(" s"), line


def test_closed_ros1_bag_cut_inside_its_index_loses_nothing(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]]
) -> None:
    path, ref = closed["run.bag"]
    data = path.read_bytes()
    bad = tmp_path / "cut.bag"
    bad.write_bytes(data[:-100])  # the chunk-info records at the end are gone; every chunk is whole
    assert detect(bad) is not None
    assert_prefix(read_bag(bad), ref, N)


# ------------------------------------------------------------------------------------------ MCAP
def mcap_data_end(path: Path) -> int:
    """Offset of the Data End record: everything from it on is the summary, its offsets and the footer."""
    data, pos = path.read_bytes(), 8
    while data[pos] != 0x0F:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    return pos


def test_mcap_without_summary_or_footer_reads_like_the_closed_one(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]]
) -> None:
    path, ref = closed["run.mcap"]
    bad = tmp_path / "killed.mcap"
    bad.write_bytes(path.read_bytes()[: mcap_data_end(path)])
    rec = read_bag(bad)
    assert_prefix(rec, ref, N)
    assert recovered_line(rec).startswith(f"recovered {N * MSGS_PER_SAMPLE} messages")


def test_mcap_torn_last_chunk_keeps_the_complete_chunks(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]]
) -> None:
    path, ref = closed["run.mcap"]
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
        assert summary is not None
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    torn = chunks[2]
    bad = tmp_path / "torn.mcap"
    bad.write_bytes(path.read_bytes()[: torn.chunk_start_offset + torn.chunk_length // 2])
    with path.open("rb") as fh:
        complete = sum(1 for _, _, m in make_reader(fh).iter_messages() if m.log_time <= chunks[1].message_end_time)
    before = digest(bad)
    rec = read_bag(bad)
    assert_prefix(rec, ref, complete // MSGS_PER_SAMPLE)
    line = recovered_line(rec)
    assert (
        line.startswith(f"recovered {complete} messages (")
        and f"after {chunks[1].message_end_time / 1e9:.3f} s" in line
    )
    assert digest(bad) == before


MCAP_RECORDER = """
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from proprioterrain.spot.msgs import typestore_for
src, dst, stop = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
store = typestore_for("ros2")
with AnyReader([src]) as reader:
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections}
    for k, (conn, ts, raw) in enumerate(reader.messages()):
        writer.write(conns[conn.id], ts, raw)
        if k == stop:
            break
print("ready", flush=True)  # mid-chunk, never closed: the parent kills us now
sys.stdin.read()
"""


def test_killed_mcap_recorder_folder_without_metadata(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]]
) -> None:
    """A child process records the closed MCAP's messages with rosbags' writer and is SIGKILLed mid-chunk: the
    folder has no metadata.yaml, its MCAP no summary and no footer, and the chunk being filled is lost."""
    path, ref = closed["run.mcap"]
    folder = tmp_path / "killed"
    stop = int(N * MSGS_PER_SAMPLE * 0.6)
    kill_when_ready(MCAP_RECORDER, str(path), str(folder), str(stop))
    assert [p.name for p in folder.iterdir()] == ["killed.mcap"]
    rec = read_bag(folder)
    assert 0 < len(rec) < stop // MSGS_PER_SAMPLE
    assert_prefix(rec, ref, len(rec))
    assert recovered_line(rec).startswith("recovered "), rec.meta.extra


# ------------------------------------------------------------------------------------------ sqlite3 + WAL
RECORDER = """
import os, sqlite3, sys
src, dst, commits, batch = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
old = sqlite3.connect(src)
new = sqlite3.connect(dst, isolation_level=None)
new.execute("PRAGMA journal_mode=WAL")
new.execute("PRAGMA wal_autocheckpoint=0")
for (sql,) in old.execute("SELECT sql FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'"):
    new.execute(sql)
for (table,) in old.execute("SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'"):
    if table != "messages":
        for row in old.execute(f"SELECT * FROM {table}"):
            new.execute(f"INSERT INTO {table} VALUES ({','.join('?' * len(row))})", row)
new.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # tables and topics reach the database; messages stay in the WAL
rows = old.execute("SELECT * FROM messages ORDER BY id").fetchall()
for k in range(commits + 1):
    new.execute("BEGIN")
    for row in rows[k * batch : (k + 1) * batch]:
        new.execute("INSERT INTO messages VALUES (?, ?, ?, ?)", row)
    if k < commits:
        new.execute("COMMIT")
print("ready", flush=True)  # the last batch is still uncommitted: the parent kills us now
sys.stdin.read()
"""


def killed_sqlite_recorder(closed_db: Path, dst: Path, commits: int, batch: int) -> None:
    """Copy ``closed_db`` into ``dst`` in WAL mode from a child process, committing ``commits`` batches, and
    SIGKILL the child in the middle of the next one (nothing checkpointed)."""
    kill_when_ready(RECORDER, str(closed_db), str(dst), str(commits), str(batch))


def kill_when_ready(script: str, *args: str) -> None:
    """Run ``script`` in a child Python, SIGKILL it as soon as it prints ``ready`` (in the middle of its writing)."""
    proc = subprocess.Popen([sys.executable, "-c", script, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


def test_killed_sqlite3_recorder_with_its_wal(tmp_path: Path, closed: dict[str, tuple[Path, Recording]]) -> None:
    path, ref = closed["run.db3"]
    bad = tmp_path / "killed.db3"
    commits, batch = 7, 500
    killed_sqlite_recorder(path, bad, commits, batch)
    wal = tmp_path / "killed.db3-wal"
    assert wal.stat().st_size > 0
    before = {p.name: digest(p) for p in tmp_path.iterdir()}
    with sqlite3.connect(f"file:{bad}?immutable=1", uri=True) as con:  # what rosbags alone would see
        assert con.execute("SELECT count(*) FROM messages").fetchone() == (0,)
    rec = read_bag(bad)
    assert_prefix(rec, ref, commits * batch // MSGS_PER_SAMPLE)
    assert recovered_line(rec).startswith(f"recovered {commits * batch} messages (")
    assert {p.name: digest(p) for p in tmp_path.iterdir()} == before  # the original and its WAL untouched


def test_bag_folder_without_metadata_yaml(tmp_path: Path) -> None:
    src = small_recording(40)
    for storage in ("sqlite3", "mcap"):
        folder = write_spot_bag(src, tmp_path / f"run_{storage}", storage=storage)  # type: ignore[arg-type]
        ref = read_bag(folder)
        (folder / "metadata.yaml").unlink()
        rec = read_bag(folder)
        assert_prefix(rec, ref, 40)
        assert recovered_line(rec).startswith(f"recovered {40 * MSGS_PER_SAMPLE} messages (")


# ------------------------------------------------------------------------------------------ strict, CLI
def damaged(tmp_path: Path, closed: dict[str, tuple[Path, Recording]]) -> dict[str, tuple[Path, str]]:
    """One damaged recording of each kind and the damage its error must name."""
    bag = tmp_path / "a.bag.active"
    as_killed_recording(closed["run.bag"][0], bag, open_last=True, cut_message=3)
    mcap = tmp_path / "b.mcap"
    mcap.write_bytes(closed["run.mcap"][0].read_bytes()[: mcap_data_end(closed["run.mcap"][0])])
    db3 = tmp_path / "c.db3"
    killed_sqlite_recorder(closed["run.db3"][0], db3, 2, 100)
    return {
        "ros1": (bag, "unindexed ROS 1 bag"),
        "mcap": (mcap, "MCAP without summary or footer"),
        "sqlite3": (db3, "un-checkpointed write-ahead log c.db3-wal"),
    }


def test_strict_refuses_each_kind_in_one_line(tmp_path: Path, closed: dict[str, tuple[Path, Recording]]) -> None:
    for path, what in damaged(tmp_path, closed).values():
        with pytest.raises(InputError) as err:
            read_bag(path, strict=True)
        text = str(err.value)
        assert "\n" not in text and text.startswith(f"{path}: {what}") and "strict" in text, text


def test_cli_recovers_and_reports_or_refuses_with_strict(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]], capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "in").mkdir()
    cases = damaged(tmp_path / "in", closed)
    inputs = [str(p) for p, _ in cases.values()]
    out = tmp_path / "out"
    assert main(["ingest", *inputs, "--strict", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "a.bag.active: unindexed ROS 1 bag" in err and not out.exists()
    assert main(["ingest", str(tmp_path / "in"), "--terrain", "grass", "--out", str(out)]) == 0  # found in a folder
    printed = capsys.readouterr().out
    assert printed.count("recovered ") == 3 and printed.count("lost the torn tail after") == 3
    assert sorted(p.name for p in out.iterdir()) == ["a.parquet", "b.parquet", "c.parquet"]


def test_errors_about_a_repaired_copy_name_the_original(
    tmp_path: Path, closed: dict[str, tuple[Path, Recording]]
) -> None:
    bad = tmp_path / "killed.bag.active"
    as_killed_recording(closed["run.bag"][0], bad, open_last=True)
    with pytest.raises(InputError) as err:
        read_bag(bad, topics={"joints": "/nowhere"})
    assert str(err.value).startswith(f"{bad}: no topic /nowhere (topics: /joint_states, "), str(err.value)


def test_nothing_complete_is_still_a_one_line_error(tmp_path: Path, closed: dict[str, tuple[Path, Recording]]) -> None:
    path = closed["run.mcap"][0]
    bad = tmp_path / "stub.mcap"
    bad.write_bytes(path.read_bytes()[:300])  # header, then the first chunk torn
    with pytest.raises(
        InputError, match=r"stub\.mcap: MCAP without summary or footer .*, and no complete message in it$"
    ):
        read_bag(bad)


# ------------------------------------------------------------------------------------------ real rosbag record
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.ros1
def test_killed_rosbag_record_is_recovered(tmp_path: Path) -> None:
    """Debian's ``rosbag record`` records ``rosbag play`` of a closed bag and is SIGKILLed mid-play."""
    missing = [tool for tool in ("roscore", "rosbag") if shutil.which(tool) is None]
    if missing:
        if IN_CI:
            pytest.fail(f"CI=true but Debian ROS 1 tools {missing} are missing (sudo tools/setup_ros1.sh system)")
        pytest.skip(f"Debian ROS 1 tools {missing} are missing (sudo tools/setup_ros1.sh system)")
    from proprioterrain.spot.ros.ros1_node import ros1_environment

    ref_bag = write_spot_bag(small_recording(400), tmp_path / "ref.bag")
    ref = read_bag(ref_bag)
    port = _free_port()
    env = ros1_environment(os.environ)
    env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp_path / "ros"))
    procs: list[subprocess.Popen[bytes]] = []

    def start(*argv: str) -> subprocess.Popen[bytes]:
        with (tmp_path / f"{argv[0]}-{len(procs)}.log").open("wb") as log:
            proc = subprocess.Popen(
                argv, env=env, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        procs.append(proc)
        return proc

    active = tmp_path / "rec.bag.active"
    master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])

    def recorder_subscribed() -> bool:
        try:
            _, _, (_, subscribers, _) = master.getSystemState("/test")
        except OSError:
            return False
        return any(node.startswith("/record") for _, nodes in subscribers for node in nodes)

    try:
        start("roscore", "-p", str(port))
        recorder = start("rosbag", "record", "-a", "-O", "rec.bag")
        deadline = time.monotonic() + 60
        while not recorder_subscribed():
            assert time.monotonic() < deadline and recorder.poll() is None, "rosbag record did not start"
            time.sleep(0.1)
        start("rosbag", "play", "-r", "2", "-d", "3", str(ref_bag))
        while not active.exists() or active.stat().st_size < 300_000:  # about a third of the played bag
            assert time.monotonic() < deadline, "rosbag record wrote too little"
            time.sleep(0.02)
        os.killpg(recorder.pid, signal.SIGKILL)  # the wrapper and Debian's C++ recorder under it
        recorder.wait()
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    assert active.exists() and not (tmp_path / "rec.bag").exists()
    damage = detect(active)
    assert damage is not None and damage.what.startswith("unindexed ROS 1 bag")
    rec = read_bag(active)
    assert recovered_line(rec).startswith("recovered "), rec.meta.extra
    # the recorder heard the play from some sample on; from there every sample equals the closed bag's
    first = int(np.searchsorted(ref.time, rec.time[0]))
    assert 50 < len(rec) < len(ref) - 50 and rec.names == ref.names
    np.testing.assert_array_equal(rec.time, ref.time[first : first + len(rec)])
    np.testing.assert_array_equal(rec.values, ref.values[first : first + len(rec)])
