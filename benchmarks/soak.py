"""Soak (issue 15, item 3): a day's driver data, as fast as possible, through the streaming classifier and each node
(ROS 2, ROS 1) with real middleware; does anything grow, slow down, drift or escape?

The stream is ``--samples`` samples (default 10⁶ ≈ 17 h at 16.7 Hz) of the synthetic Spot-like recording of
``bench_streaming.py`` (terrain segments of 200-800 samples, 3 terrains), with faults mixed in:

- a stamp gap of 3 s every ``--gap-every`` samples (the window must reset, as offline);
- every ``--bad-every`` samples one bad message on top of the good ones, in turn: a NaN value, a missing
  signal, a repeated stamp, an earlier stamp, a value that is not a number, a sample that is not a mapping
  (the node: a ``joint_states`` with mismatched array lengths instead of the last two);
- for the node, the clock jumps back by 60 s every ``--jump-every`` samples (a bag played in a loop).

Measured, each for the classifier (``update`` with a name → value mapping, the nodes' path) and the node
(``proprioterrain ros2`` / ``ros1`` in its own process, with real middleware):

- resident memory (VmRSS) after warm-up (the first 10 %) and its largest growth after it: goal ≤ 2 MB;
- per-sample latency, p99 of the last 10 % of the run over p99 of the first 10 %: goal ≤ 1.2. The classifier: the
  ``update`` call, wall clock (judged) and CPU time of the thread. The node: judged on the CPU time of its own
  ``joint_states`` callback (``time.thread_time_ns`` around conversion, classification and the four publishes,
  measured inside the node process by :func:`node_wrapper`), because on a machine shared with other developers
  the wall clock mostly measures their load: the wall-clock publish → label latency is reported beside it
  (``wall_latency_*``), not judged;
- labels: every good sample's label equals the offline pipeline's (``model.windows(segment, stride=1)`` of each
  gap-free segment, projected, k nearest neighbours, vote fractions, the novelty rule), and every bad message
  gives ``unknown`` with a reason;
- exceptions escaped: calls that raised (classifier) or a node that died / lost an output: goal 0.

Throughput of the node soak: waiting for each label before the next message paid a full round trip per sample
(ROS 2 ≈ 100 samples/s under load: 10⁶ would take ~3 h). The driver instead keeps at most ``--in-flight``
messages ahead of the labels received, which keeps "nothing dropped" without the round trip: the ROS 2 node reads
``joint_states`` best effort keeping the last 5 (sensor-data QoS), so with ≤ 5 unanswered messages none can be
overwritten in its queue; the ROS 1 node's queues are 20 (subscriber) and 10 (publishers) over TCP, so ≤ 10.
Labels come back reliably and in order, one per ``joint_states``, so the k-th label is the k-th message's (the
label message has no stamp to match by); a missing one shows as a timeout (``outputs_lost``) and shifted labels.
The node's fault detection sees the same stamps as before; arriving faster than the stamps advance it says a
burst of queued messages (a warning only: nothing is reset). ``--stop-at HH:MM`` ends a node's soak early and
reports the samples reached (``samples`` versus ``samples_planned``).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/soak.py                          # 10⁶ samples, both
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/soak.py --samples 20000 --node-samples 2000   # smoke

The JSON result goes to ``benchmarks/results/soak.json``. The ROS 1 node is driven from this script run again
under the ROS 1 interpreter (``--ros1-driver``), against its own ``roscore``.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console

from bench_streaming import make_recording
from proprioterrain.io import save_model, write_json
from proprioterrain.model import TerrainModel, train
from proprioterrain.schema import DRIVER_JOINTS, JOINT_STATE_FIELDS
from proprioterrain.signals import Recording
from proprioterrain.streaming import UNKNOWN, StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "soak.json"
GOAL_RSS_MB, GOAL_P99_RATIO = 2.0, 1.2
BAD_KINDS = ("nan", "missing", "repeated", "earlier", "not_a_number", "not_a_mapping")
NODE_BAD_KINDS = ("nan", "missing", "repeated", "earlier", "bad_lengths")
GAP_S, JUMP_S = 3.0, 60.0
ANSWER_TIMEOUT = 10.0  # s without a label before a message counts as lost (a loaded machine stalls for seconds)
PROFILE_ENV = "PROPRIOTERRAIN_SOAK_PROFILE"  # a file: cProfile the node's main thread into it
ROS1_NODE_QUEUE = 10  # the ROS 1 node's output publishers queue 10 messages (its joint_states subscriber 20)


def rss_bytes(pid: int | str = "self") -> int:
    """Resident set size of a process, from /proc (VmRSS)."""
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def process_cpu(pid: int) -> float:
    """CPU seconds (user + system) a process has used so far, from /proc (0 when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Stream:
    """The good samples (signals in the model's order) with their stamps and where the window must restart."""

    time: NDArray[np.float64]
    values: NDArray[np.float64]
    starts: list[int]  # sample indices where a gap or a jump back starts a new segment


def make_stream(model: TerrainModel, n: int, seed: int, gap_every: int, jump_every: int | None) -> Stream:
    rec = make_recording(n, seed).select(model.signals)
    t = rec.time.copy()
    starts = [0]
    for i in range(gap_every, n, gap_every):
        t[i:] += GAP_S
        starts.append(i)
    if jump_every:
        for i in range(jump_every, n, jump_every):
            t[i:] -= JUMP_S
            starts.append(i)
    return Stream(t, np.ascontiguousarray(rec.values), sorted(set(starts)))


def offline_labels(model: TerrainModel, stream: Stream) -> tuple[list[str | None], list[str | None]]:
    """Per good sample, the offline pipeline's (label, knn label) of the window it ends (None while it fills)."""
    n = len(stream.time)
    labels: list[str | None] = [None] * n
    knn: list[str | None] = [None] * n
    classes = np.asarray(model.classes)
    bounds = [*stream.starts, n]
    for a, b in itertools.pairwise(bounds):
        if b - a < model.window:
            continue
        seg = Recording.from_arrays(stream.time[a:b] - stream.time[a], values=stream.values[a:b], names=model.signals)
        seg = seg.with_meta(rate_hz=model.rate_hz)
        X = model.windows(seg, stride=1).columns(model.features)
        dist, idx = model.kneighbors(model.project(X))
        best = classes[np.argmax(model.vote_fractions(idx), axis=1)]
        novel = model.novelty(dist) > 1.0
        for j in range(len(best)):
            i = a + model.window - 1 + j
            knn[i] = str(best[j])
            labels[i] = UNKNOWN if novel[j] else str(best[j])
    return labels, knn


def bad_items(kind: str, t: float, last_t: float, names: tuple[str, ...], row: NDArray[np.float64]) -> Any:
    """A bad sample of ``kind`` (stamp, sample) to feed the classifier between good samples."""
    sample: Any = dict(zip(names, row.tolist(), strict=True))
    if kind == "nan":
        sample[names[0]] = math.nan
        return t + 1e-4, sample
    if kind == "missing":
        del sample[names[-1]]
        return t + 1e-4, sample
    if kind == "repeated":
        return last_t, sample
    if kind == "earlier":
        return last_t - 0.2, sample
    if kind == "not_a_number":
        sample[names[0]] = "x"
        return t + 1e-4, sample
    return t + 1e-4, row.tolist()


def summary(ns: NDArray[np.int64]) -> dict[str, float | int]:
    if not ns.size:  # a run stopped before it measured anything
        return {"n": 0, "p50_us": math.nan, "p99_us": math.nan, "max_us": math.nan}
    us = ns / 1000.0
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def verdict(
    name: str,
    latency: NDArray[np.int64],
    rss: NDArray[np.int64],
    rss_at: NDArray[np.int64],
    n: int,
    mismatches: int,
    bad_not_unknown: int,
    escaped: int,
    checked: int,
) -> dict[str, Any]:
    tenth = max(len(latency) // 10, 1)
    first, last = summary(latency[:tenth]), summary(latency[-tenth:])
    after = rss[rss_at >= n // 10]
    growth = float(after.max() - after[0]) / 2**20 if after.size else math.nan
    ratio = last["p99_us"] / first["p99_us"]
    goals: dict[str, bool] = {
        f"resident memory grows ≤ {GOAL_RSS_MB:g} MB after warm-up": growth <= GOAL_RSS_MB,
        f"p99 latency of the last 10 % ≤ {GOAL_P99_RATIO:g}× the first 10 %": ratio <= GOAL_P99_RATIO,
        "labels identical to the offline pipeline's": mismatches == 0 and checked > 0,
        "every bad message gives unknown": bad_not_unknown == 0,
        "zero exceptions escaped": escaped == 0,
    }
    return {
        "name": name,
        "samples": n,
        "labels_checked": int(checked),
        "label_mismatches": int(mismatches),
        "bad_not_unknown": int(bad_not_unknown),
        "exceptions_escaped": int(escaped),
        "latency_first_10pct": first,
        "latency_last_10pct": last,
        "p99_ratio_last_over_first": float(ratio),
        "rss_after_warmup_mb": float(after[0]) / 2**20 if after.size else math.nan,
        "rss_growth_after_warmup_mb": growth,
        "rss_samples_mb": [round(float(x) / 2**20, 3) for x in rss],
        "goals": goals,
    }


# ---------------------------------------------------------------------------------------------------- classifier
def soak_classifier(model: TerrainModel, args: argparse.Namespace, console: Console) -> dict[str, Any]:
    n = args.samples
    stream = make_stream(model, n, args.seed + 1, args.gap_every, None)
    want, want_knn = offline_labels(model, stream)
    clf = StreamingClassifier(model)
    names = clf.signals
    classes = [*clf.classes, UNKNOWN]
    code = {c: i for i, c in enumerate(classes)}
    got = np.full(n, -1, dtype=np.int8)  # -1: no prediction (buffer filling)
    got_knn = np.full(n, -1, dtype=np.int8)
    # written now: pages of np.empty would be mapped as the loop reaches them and count as growth
    latency = np.full(n, -1, dtype=np.int64)
    cpu = np.full(n, -1, dtype=np.int64)
    every = max(n // 200, 1)
    rss = np.zeros((n - 1) // every + 1, dtype=np.int64)
    rss_at = np.zeros_like(rss)
    escaped = bad_not_unknown = bad_count = 0
    times, values = stream.time.tolist(), stream.values
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    gc.collect()
    start = time.perf_counter()
    for i in range(n):
        row = dict(zip(names, values[i].tolist(), strict=True))
        c0 = cpu_clock()
        t0 = clock()
        try:
            pred = clf.update(times[i], row)
        except Exception:
            escaped += 1
            pred = None
        latency[i] = clock() - t0
        cpu[i] = cpu_clock() - c0
        if pred is not None:
            got[i], got_knn[i] = code.get(pred.label, -2), code.get(pred.knn_label, -2)
        if i % args.bad_every == args.bad_every - 1:
            kind = BAD_KINDS[bad_count % len(BAD_KINDS)]
            bad_count += 1
            bt, sample = bad_items(kind, times[i], times[i], names, values[i])
            try:
                bad = clf.update(bt, sample)
                if bad is None or bad.label != UNKNOWN or not bad.reason:
                    bad_not_unknown += 1
            except Exception:
                escaped += 1
        if i % every == 0:
            rss[i // every], rss_at[i // every] = rss_bytes(), i
    elapsed = time.perf_counter() - start
    mismatches = checked = 0
    for i in range(n):
        if want[i] is None:  # the window fills: nothing, or unknown for the sample that reset it
            mismatches += got[i] not in (-1, code[UNKNOWN])
            continue
        checked += 1
        mismatches += got[i] != code[str(want[i])] or got_knn[i] != code[str(want_knn[i])]
    out = verdict("streaming", latency, rss, rss_at, n, mismatches, bad_not_unknown, escaped, checked)
    tenth = n // 10
    out |= {
        "bad_messages": bad_count,
        "gaps": len(stream.starts) - 1,
        "seconds": elapsed,
        # CPU time of the thread: without the time other processes hold the (shared) cores
        "cpu_latency_first_10pct": summary(cpu[:tenth]),
        "cpu_latency_last_10pct": summary(cpu[-tenth:]),
    }
    console.print(f"classifier: {n} samples in {elapsed:.0f} s", highlight=False)
    return out


# ---------------------------------------------------------------------------------------------------- ROS 2 node
def _joint_model(args: argparse.Namespace, path: Path) -> TerrainModel:
    """A model reading joint signals only (what ``joint_states`` carries), saved for the node."""
    rec = make_recording(args.train_windows * args.window, args.seed)
    rec = rec.select([s for s in rec.names if s.startswith("joint.")])
    model = train([rec], window=args.window, n_features=args.features, variance=args.variance)
    save_model(model, path)
    return model


def _joint_state(js_type: Any, names: tuple[str, ...], t: float, row: NDArray[np.float64], kind: str = "") -> Any:
    """A ``sensor_msgs/JointState`` (rclpy's or rospy's class) carrying ``row``, or the bad message ``kind``."""
    msg = js_type()
    ns = round(t * 1e9)
    stamp = msg.header.stamp
    if hasattr(stamp, "nanosec"):
        stamp.sec, stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
    else:
        stamp.secs, stamp.nsecs = ns // 1_000_000_000, ns % 1_000_000_000
    values = dict(zip(names, row.tolist(), strict=True))
    driver = list(DRIVER_JOINTS)
    msg.name = driver
    for quantity, field in JOINT_STATE_FIELDS.items():
        setattr(msg, field, [values.get(f"joint.{DRIVER_JOINTS[j]}.{quantity}", 0.0) for j in driver])
    if kind == "nan":
        msg.position = [math.nan] * len(driver)
    elif kind == "missing":
        msg.name = driver[1:]
        msg.position, msg.velocity, msg.effort = msg.position[1:], msg.velocity[1:], msg.effort[1:]
    elif kind == "bad_lengths":
        msg.velocity = msg.velocity[:-1]
    return msg


class _Answers:
    """Labels and reasons as they arrive (any thread), consumed in order by :func:`pipelined`."""

    def __init__(self) -> None:
        self.labels: deque[tuple[int, str]] = deque()
        self.reasons: deque[str] = deque()
        self.cond = threading.Condition()

    def label(self, data: str) -> None:
        received = time.perf_counter_ns()
        with self.cond:
            self.labels.append((received, data))
            self.cond.notify_all()

    def reason(self, data: str) -> None:
        with self.cond:
            self.reasons.append(data)
            self.cond.notify_all()

    def ready(self) -> bool:
        return bool(self.labels) and bool(self.reasons)


def pipelined(
    times: list[float],
    values: NDArray[np.float64],
    names: tuple[str, ...],
    classes: list[str],
    bad_every: int,
    js_type: Any,
    publish: Callable[[Any], None],
    answers: _Answers,
    window: int,
    node_pid: int,
    stop_at: float,
) -> dict[str, Any]:
    """Publish each sample's ``joint_states`` (a bad message after every ``bad_every`` samples) at most ``window``
    messages ahead of the labels received; each label is matched to its message by order (one label per
    ``joint_states``, delivered reliably and in order) and timed from that message's publish. Stops early at
    ``stop_at`` (``time.time()``) or when an answer does not come within ``ANSWER_TIMEOUT`` s (lost; the rest is
    not sent)."""
    n = len(times)
    code = {c: i for i, c in enumerate([*classes, UNKNOWN])}
    got = np.full(n, -1, dtype=np.int8)
    latency = np.zeros(n, dtype=np.int64)
    every = max(n // 200, 1)
    rss = np.zeros((n - 1) // every + 1, dtype=np.int64)
    rss_at = np.zeros_like(rss)
    lost = bad_not_unknown = bad_count = 0
    flight: deque[tuple[int, int]] = deque()  # (sample index, or -1 for a bad message; publish time ns)

    def settle(limit: int) -> bool:
        """Take answers until at most ``limit`` messages are in flight; False when one is lost."""
        nonlocal bad_not_unknown
        while len(flight) > limit:
            with answers.cond:
                if not answers.cond.wait_for(answers.ready, ANSWER_TIMEOUT):
                    return False
                received, label = answers.labels.popleft()
                reason = answers.reasons.popleft()
            i, t0 = flight.popleft()
            if i >= 0:
                got[i], latency[i] = code.get(label, -2), received - t0
            elif label != UNKNOWN or not reason:
                bad_not_unknown += 1
        return True

    def send(i: int, msg: Any) -> bool:
        if not settle(window - 1):
            return False
        flight.append((i, time.perf_counter_ns()))
        publish(msg)
        return True

    start, driver_cpu, node_cpu = time.perf_counter(), time.process_time(), process_cpu(node_pid)
    reached = 0
    for i in range(n):
        if time.time() > stop_at or not send(i, _joint_state(js_type, names, times[i], values[i])):
            break
        if i % bad_every == bad_every - 1:
            kind = NODE_BAD_KINDS[bad_count % len(NODE_BAD_KINDS)]
            bad_count += 1
            bt = {"repeated": times[i], "earlier": times[i] - 0.2}.get(kind, times[i] + 1e-4)
            if not send(-1, _joint_state(js_type, names, bt, values[i], kind)):
                break
        reached = i + 1
        if i % every == 0:
            rss[i // every], rss_at[i // every] = rss_bytes(node_pid), i
    if not settle(0):
        lost = len(flight)
    elif reached < n and time.time() <= stop_at:
        lost = 1  # an answer never came: the node died or dropped a message
    return {
        "got": got[:reached],
        "latency": latency[:reached],
        "rss": rss[: (reached - 1) // every + 1] if reached else rss[:0],
        "rss_at": rss_at[: (reached - 1) // every + 1] if reached else rss_at[:0],
        "lost": lost,
        "bad_not_unknown": bad_not_unknown,
        "bad_count": bad_count,
        "reached": reached,
        "seconds": time.perf_counter() - start,
        "driver_cpu_seconds": time.process_time() - driver_cpu,
        "node_cpu_seconds": process_cpu(node_pid) - node_cpu,
    }


def node_verdict(
    name: str,
    model: TerrainModel,
    stream: Stream,
    res: dict[str, Any],
    exit_status: int | None,
    log: Path,
    cpu_file: Path,
) -> dict[str, Any]:
    """The goals over the samples reached; the latency goal on the node's own CPU time per ``joint_states``
    (``cpu_file``, from :func:`node_wrapper`), the wall-clock publish → label latency reported beside it."""
    n = int(res["reached"])
    cut = [s for s in stream.starts if s < n]
    part = Stream(stream.time[:n], stream.values[:n], cut)
    want, _ = offline_labels(model, part)
    code = {c: i for i, c in enumerate([*model.classes, UNKNOWN])}
    got = res["got"]
    mismatches = checked = 0
    for i in range(n):
        if want[i] is None:
            mismatches += got[i] not in (-1, code[UNKNOWN])
            continue
        checked += 1
        mismatches += got[i] != code[str(want[i])]
    escaped = res["lost"] + int(exit_status not in (0, None))
    wall = res["latency"][res["latency"] > 0]
    cpu = np.load(cpu_file) if cpu_file.exists() else np.zeros(0, dtype=np.int64)
    cpu = cpu[cpu >= 0]
    judged = cpu if cpu.size >= 10 else wall
    out = verdict(name, judged, res["rss"], res["rss_at"], n, mismatches, res["bad_not_unknown"], escaped, checked)
    tenth = max(wall.size // 10, 1)
    wall_first, wall_last = summary(wall[:tenth]), summary(wall[-tenth:])
    text = log.read_text()
    return out | {
        "samples_planned": len(stream.time),
        "latency_judged_on": "node callback CPU time" if judged is cpu else "wall clock (no CPU times from the node)",
        "node_callback_messages": int(cpu.size),
        "wall_latency_first_10pct": wall_first,
        "wall_latency_last_10pct": wall_last,
        "wall_p99_ratio_last_over_first": wall_last["p99_us"] / wall_first["p99_us"],
        "in_flight": res["window"],
        "samples_per_second": n / res["seconds"] if res["seconds"] else math.nan,
        # CPU per message, all threads: who limits the throughput, the node or the soak's driver?
        "node_cpu_ms_per_message": 1e3 * float(res["node_cpu_seconds"]) / max(n + res["bad_count"], 1),
        "driver_cpu_ms_per_message": 1e3 * float(res["driver_cpu_seconds"]) / max(n + res["bad_count"], 1),
        "bad_messages": res["bad_count"],
        "segments": len(cut),
        "outputs_lost": res["lost"],
        "node_exit_status": exit_status,
        "seconds": res["seconds"],
        "node_said": [line for line in text.splitlines() if "WARN" in line or "problems seen" in line][:40],
    }


def _stop(node: subprocess.Popen[bytes]) -> int | None:
    node.send_signal(signal.SIGINT)
    try:
        return node.wait(30)
    except subprocess.TimeoutExpired:
        node.kill()
        node.wait()
        return None


def node_wrapper(cpu_file: Path, capacity: int, argv: list[str]) -> int:
    """The node (``proprioterrain ros2|ros1 ...``) run by this script, timing each ``joint_states`` callback in
    CPU time of its thread (``time.thread_time_ns``: the node's own work — conversion, classification, the four
    publishes — without the time other processes hold the shared cores), saved to ``cpu_file`` at exit.

    Soak-only: the subscription callbacks the node builds with ``NodeCore.guard`` are wrapped here, so the node's
    code is measured unchanged. The array is written (-1) before the node starts so that filling it does not
    count as resident memory growth.
    """
    import atexit

    from proprioterrain.cli import main as cli_main
    from proprioterrain.spot.ros import common

    cpu = np.full(capacity, -1, dtype=np.int64)
    count = 0
    original = common.NodeCore.guard

    def guard(self: common.NodeCore, kind: str, callback: Callable[..., None]) -> Callable[..., None]:
        guarded = original(self, kind, callback)
        if not kind.endswith("joint_states"):
            return guarded

        def timed(*args: Any) -> None:
            nonlocal count
            c0 = time.thread_time_ns()
            guarded(*args)
            if count < capacity:
                cpu[count] = time.thread_time_ns() - c0
            count += 1

        return timed

    common.NodeCore.guard = guard  # type: ignore[method-assign]
    atexit.register(lambda: np.save(cpu_file, cpu[: min(count, capacity)]))
    profile_file = os.environ.get(PROFILE_ENV)
    if profile_file:  # where the node's main thread (the rclpy executor) spends its time
        import cProfile

        profile = cProfile.Profile()
        atexit.register(lambda: profile.dump_stats(profile_file))
        profile.enable()
    return cli_main(argv)


def _wrapped(python: str, cpu_file: Path, samples: int, bad_every: int, argv: list[str]) -> list[str]:
    capacity = samples + samples // bad_every + 100
    return [python, __file__, "--node-wrapper", str(cpu_file), str(capacity), "--", *argv]


def soak_ros2_node(args: argparse.Namespace, console: Console, tmp: Path) -> dict[str, Any]:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    model_path = tmp / "soak-joint-model.npz"
    model = _joint_model(args, model_path)
    stream = make_stream(model, args.node_samples, args.seed + 2, args.gap_every, args.jump_every)
    log, cpu_file = tmp / "soak-ros2-node.log", tmp / "soak-ros2-cpu.npy"
    cpu_file.unlink(missing_ok=True)
    domain = {"ROS_DOMAIN_ID": str(20 + os.getpid() % 80), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(domain)
    argv = ["ros2", "--model", str(model_path), "--namespace", "/soak"]
    with log.open("wb") as fh:
        wrapped = _wrapped(sys.executable, cpu_file, args.node_samples, args.bad_every, argv)
        node = subprocess.Popen(wrapped, env=dict(os.environ), stdout=fh, stderr=subprocess.STDOUT)
    rclpy.init()
    me = rclpy.create_node("soak_driver")
    # the C++ events executor: rclpy's Python executor rebuilds its wait set for every callback, two per sample
    # here (label, reason), which made the driver, not the node, the bottleneck
    executor = EventsExecutor()
    executor.add_node(me)
    answers = _Answers()
    # the node reads joint_states best effort, keeping the last 5: at most 5 in flight, nothing is overwritten
    window = min(args.in_flight, qos_profile_sensor_data.depth)
    pub = me.create_publisher(JointState, "/soak/joint_states", qos_profile_sensor_data)
    me.create_subscription(String, "/soak/terrain/label", lambda m: answers.label(m.data), QoSProfile(depth=50))
    me.create_subscription(String, "/soak/terrain/reason", lambda m: answers.reason(m.data), QoSProfile(depth=50))
    spinning = threading.Event()

    def spin() -> None:
        while not spinning.is_set():
            executor.spin_once(timeout_sec=0.05)

    def wait_for(done: Any, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline or node.poll() is not None:
                return False
            time.sleep(0.01)
        return True

    spinner = threading.Thread(target=spin, name="soak-spin", daemon=True)
    spinner.start()
    try:
        if not wait_for(lambda: pub.get_subscription_count() > 0 and me.count_publishers("/soak/terrain/label"), 60):
            raise RuntimeError(f"the ROS 2 node never matched: {log.read_text()}")
        time.sleep(1.0)  # let the reverse matches settle (matching is not symmetric in time)
        res = pipelined(
            stream.time.tolist(), stream.values, tuple(model.signals), list(model.classes), args.bad_every,
            JointState, pub.publish, answers, window, node.pid, args.stop_at,
        )  # fmt: skip
        res["window"] = window
    finally:
        spinning.set()
        spinner.join(5)
        me.destroy_node()
        rclpy.try_shutdown()
        status = _stop(node)
    console.print(f"ROS 2 node: {res['reached']} samples in {res['seconds']:.0f} s", highlight=False)
    return node_verdict("ros2_node", model, stream, res, status, log, cpu_file)


# ---------------------------------------------------------------------------------------------------- ROS 1 node
def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def soak_ros1_node(args: argparse.Namespace, console: Console, tmp: Path) -> dict[str, Any]:
    """roscore on a free port, the ROS 1 node (under the ROS 1 interpreter, through :func:`node_wrapper`), and
    this script again under the ROS 1 interpreter as the driver (``--ros1-driver``: rospy imports only there),
    the stream and its results passed as ``.npz``."""
    from proprioterrain.spot.ros.ros1_node import find_ros1_python, ros1_environment

    python = find_ros1_python()
    if python is None:
        raise RuntimeError("no ROS 1 interpreter (make ros1)")
    model_path = tmp / "soak-joint-model-ros1.npz"
    model = _joint_model(args, model_path)
    stream = make_stream(model, args.node_samples, args.seed + 2, args.gap_every, args.jump_every)
    stream_file, result_file = tmp / "soak-ros1-stream.npz", tmp / "soak-ros1-result.npz"
    np.savez(stream_file, time=stream.time, values=stream.values, names=np.array(model.signals),
             classes=np.array(model.classes))  # fmt: skip
    port = _free_port()
    env = ros1_environment(os.environ)
    env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp / "ros"))
    log, cpu_file = tmp / "soak-ros1-node.log", tmp / "soak-ros1-cpu.npy"
    cpu_file.unlink(missing_ok=True)
    with (tmp / "soak-roscore.log").open("wb") as fh:
        core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=fh, stderr=subprocess.STDOUT)
    node = None
    try:
        time.sleep(3.0)  # the master comes up (the driver below waits for the node's topics anyway)
        argv = ["ros1", "--model", str(model_path)]
        with log.open("wb") as fh:
            wrapped = _wrapped(str(python), cpu_file, args.node_samples, args.bad_every, argv)
            node = subprocess.Popen(wrapped, env=env, stdout=fh, stderr=subprocess.STDOUT)
        driver = [str(python), __file__, "--ros1-driver", str(stream_file), str(result_file), str(node.pid)]
        options = ["--bad-every", str(args.bad_every), "--in-flight", str(args.in_flight)]
        options += ["--stop-at", str(args.stop_at)]
        run = subprocess.run([*driver, *options], env=env, capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"the ROS 1 driver failed: {run.stderr.strip()}\n{log.read_text()}")
        with np.load(result_file) as data:
            res = {k: data[k] for k in data.files}
        for key in ("lost", "bad_not_unknown", "bad_count", "reached", "window"):
            res[key] = int(res[key])
        for key in ("seconds", "driver_cpu_seconds", "node_cpu_seconds"):
            res[key] = float(res[key])
    finally:
        status = _stop(node) if node is not None else None
        _stop(core)
    console.print(f"ROS 1 node: {res['reached']} samples in {res['seconds']:.0f} s", highlight=False)
    return node_verdict("ros1_node", model, stream, res, status, log, cpu_file)


def ros1_driver(stream_file: Path, result_file: Path, node_pid: int, args: argparse.Namespace) -> int:
    """Under the ROS 1 interpreter: publishing on ``/joint_states`` (TCP, queues of 100 on the driver's side and
    20 on the node's: at most ``--in-flight`` ≤ 10 messages ahead, the node's label queue, so nothing is
    dropped), labels from ``/spot/terrain/*``."""
    import rospy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    with np.load(stream_file) as data:
        times, values = data["time"].tolist(), data["values"]
        names, classes = tuple(str(x) for x in data["names"]), [str(x) for x in data["classes"]]
    rospy.init_node("soak_driver", disable_signals=True)
    answers = _Answers()
    pub = rospy.Publisher("/joint_states", JointState, queue_size=100, tcp_nodelay=True)
    subs = [
        rospy.Subscriber("/spot/terrain/label", String, lambda m: answers.label(m.data), queue_size=100,
                         tcp_nodelay=True),
        rospy.Subscriber("/spot/terrain/reason", String, lambda m: answers.reason(m.data), queue_size=100,
                         tcp_nodelay=True),
    ]  # fmt: skip
    deadline = time.monotonic() + 60
    while pub.get_num_connections() == 0 or not all(s.get_num_connections() for s in subs):
        if time.monotonic() > deadline:
            print("the ROS 1 node never connected", file=sys.stderr)
            return 3
        time.sleep(0.05)
    time.sleep(1.0)
    window = min(args.in_flight, ROS1_NODE_QUEUE)
    res = pipelined(
        times, values, names, classes, args.bad_every, JointState, pub.publish, answers, window, node_pid,
        args.stop_at,
    )  # fmt: skip
    np.savez(result_file, **res, window=window)
    rospy.signal_shutdown("done")
    return 0


def kept_runs(path: Path, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``runs`` with the runs of ``path`` that were not measured again (``--keep``: the classifier and the two
    nodes soaked by separate invocations, side by side, into one file), in the order classifier, ROS 1, ROS 2."""
    names = {run["name"] for run in runs}
    old = json.loads(path.read_text())["runs"] if path.exists() else []
    merged = [run for run in old if run["name"] not in names] + runs
    order = ["streaming", "ros1_node", "ros2_node"]
    return sorted(merged, key=lambda run: order.index(run["name"]) if run["name"] in order else len(order))


def _clock_time(text: str) -> float:
    """``HH:MM`` today (local time) as ``time.time()``; a plain number is taken as such."""
    try:
        return float(text)
    except ValueError:
        pass
    hours, minutes = (int(x) for x in text.split(":"))
    now = time.localtime()
    return time.mktime((now.tm_year, now.tm_mon, now.tm_mday, hours, minutes, 0, 0, 0, -1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=1_000_000, help="samples through the classifier (10⁶)")
    parser.add_argument("--node-samples", type=int, default=1_000_000, help="samples through the node (10⁶; 0: off)")
    parser.add_argument("--gap-every", type=int, default=50_000)
    parser.add_argument("--jump-every", type=int, default=120_000)
    parser.add_argument("--bad-every", type=int, default=997)
    parser.add_argument("--train-windows", type=int, default=20_000)
    parser.add_argument("--features", type=int, default=22)
    parser.add_argument("--variance", type=float, default=0.65)
    parser.add_argument("--window", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--tmp", type=Path, default=Path("/tmp"))
    parser.add_argument("--nodes", default="ros2,ros1", help="which nodes to soak (comma-separated)")
    parser.add_argument("--keep", action="store_true", help="keep the runs of --json not measured again")
    parser.add_argument("--in-flight", type=int, default=5, help="messages ahead of the labels (ROS 2: ≤ 5)")
    parser.add_argument("--stop-at", type=_clock_time, default=math.inf, help="HH:MM: stop a node's soak there")
    parser.add_argument("--ros1-driver", nargs=3, metavar=("STREAM", "RESULT", "PID"), help=argparse.SUPPRESS)
    parser.add_argument("--node-wrapper", nargs=2, metavar=("CPU_FILE", "CAPACITY"), help=argparse.SUPPRESS)
    parser.add_argument("node_argv", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.node_wrapper:
        return node_wrapper(Path(args.node_wrapper[0]), int(args.node_wrapper[1]), args.node_argv)
    if args.ros1_driver:
        stream_file, result_file, pid = args.ros1_driver
        return ros1_driver(Path(stream_file), Path(result_file), int(pid), args)
    console = Console(soft_wrap=True)
    load_before = os.getloadavg()
    model = train(
        [make_recording(args.train_windows * args.window, args.seed)],
        window=args.window,
        n_features=args.features,
        variance=args.variance,
    )
    runs = [soak_classifier(model, args, console)] if args.samples else []
    nodes = {"ros2": soak_ros2_node, "ros1": soak_ros1_node}
    for name in args.nodes.split(",") if args.node_samples else []:
        runs.append(nodes[name](args, console, args.tmp))
    ok = True
    for run in runs:
        for goal, met in run["goals"].items():
            ok = ok and bool(met)
            console.print(f"{run['name']}: goal {goal}: {'[green]met[/]' if met else '[red]not met[/]'}")
        console.print(
            f"{run['name']}: rss growth {run['rss_growth_after_warmup_mb']:.3f} MB, p99 first "
            f"{run['latency_first_10pct']['p99_us']:.1f} µs last {run['latency_last_10pct']['p99_us']:.1f} µs "
            f"({run['p99_ratio_last_over_first']:.2f}×), {run['label_mismatches']} label mismatches of "
            f"{run['labels_checked']}, {run['exceptions_escaped']} escaped",
            highlight=False,
        )
    config = vars(args) | {"json": str(args.json), "tmp": str(args.tmp)}
    load = {"before": load_before[0], "after": os.getloadavg()[0]}
    for run in runs:
        run["config"], run["load_average"] = config, load
    result = {
        "benchmark": "soak",
        "config": config,
        "runs": kept_runs(args.json, runs) if args.keep else runs,
        "load_average": load,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": sys.version.split()[0]},
    }
    write_json(result, args.json)
    console.print(f"results written to {args.json}", highlight=False)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
