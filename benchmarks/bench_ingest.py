"""Benchmark: ``proprioterrain.spot.ingest.read_bag`` against ``rosbags.dataframe.get_dataframe`` on one bag.

The bag holds one hour (default) of 16.7 Hz ``spot_ros`` driver data — ``/joint_states``, ``/spot/status/feet``
(with the terrain block), ``/spot/odometry`` and ``/spot/odometry/twist`` — written with
``proprioterrain.spot.bags.write_spot_bag`` from a synthetic gait-like recording. In the same run, on one pinned
core, we time:

- ours: ``read_bag`` → a validated 119-column :class:`Recording` (feet aligned, odometry matched, gaps found);
- baseline: ``rosbags-dataframe`` reading the same four topics into pandas (every leaf field the ingest uses;
  the feet as their ``states`` lists, since ``get_dataframe`` cannot index into arrays).

    .venv/bin/python benchmarks/bench_ingest.py                     # one hour
    .venv/bin/python benchmarks/bench_ingest.py --minutes 1 --json /tmp/ingest.json   # smoke

Wall-clock medians are the headline figures; CPU times are recorded too, since the machine may be shared.
Goals: ≥ 2x faster than the baseline and one hour in ≤ 15 s. Exit status 0 when the recording matches what
was written, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from proprioterrain.io import write_json
from proprioterrain.schema import DOFS, LEGS
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.spot.bags import write_spot_bag

DEFAULT_JSON = Path(__file__).parent / "results" / "ingest.json"
RATE = 50.0 / 3.0
T0 = 1_700_000_000.0

BASELINE_KEYS = {
    "/joint_states": ["header.stamp.sec", "header.stamp.nanosec", "name", "position", "velocity", "effort"],
    "/spot/status/feet": ["states"],
    "/spot/odometry": [
        "header.stamp.sec",
        "header.stamp.nanosec",
        *[f"pose.pose.position.{a}" for a in "xyz"],
        *[f"pose.pose.orientation.{a}" for a in "xyzw"],
        *[f"twist.twist.{k}.{a}" for k in ("linear", "angular") for a in "xyz"],
    ],
    "/spot/odometry/twist": [
        "header.stamp.sec",
        "header.stamp.nanosec",
        *[f"twist.twist.{k}.{a}" for k in ("linear", "angular") for a in "xyz"],
    ],
}


def driver_recording(seconds: float, seed: int = 0) -> Recording:
    """Gait-like signals for everything a ``spot_ros`` bag carries (contact 0/1, unit quaternions)."""
    rng = np.random.default_rng(seed)
    n = round(seconds * RATE)
    t = T0 + np.arange(n) / RATE
    phase = 2 * np.pi * 1.8 * (t - T0)
    cols: dict[str, Any] = {}
    for k, leg in enumerate(LEGS):
        for j, dof in enumerate(DOFS):
            base = np.sin(phase + k * np.pi / 2 + j)
            cols[f"joint.{leg}_{dof}.position"] = 0.3 * base + rng.normal(0, 0.01, n)
            cols[f"joint.{leg}_{dof}.velocity"] = 2.0 * np.cos(phase + k) + rng.normal(0, 0.05, n)
            cols[f"joint.{leg}_{dof}.load"] = 20 * base + rng.normal(0, 1, n)
    for k, leg in enumerate(LEGS):
        stance = np.sin(phase + k * np.pi / 2) > 0
        for a in "xyz":
            cols[f"foot.{leg}.position_rt_body.{a}"] = rng.normal(0, 0.1, n)
        cols[f"foot.{leg}.contact"] = stance.astype(float)
        cols[f"foot.{leg}.ground_mu_est"] = np.float32(0.8) * np.ones(n)
        for v in ("slip_distance", "slip_velocity", "contact_normal"):
            for a in "xyz":
                cols[f"foot.{leg}.{v}.{a}"] = rng.normal(0, 0.01, n)
        cols[f"foot.{leg}.penetration_mean"] = rng.normal(0, 0.01, n).astype(np.float32)
        cols[f"foot.{leg}.penetration_std"] = np.abs(rng.normal(0, 0.01, n)).astype(np.float32)
    yaw = 0.01 * (t - T0)
    for a, v in zip("xyz", (np.cos(yaw) * (t - T0), np.sin(yaw) * (t - T0), 0.5 + 0 * t), strict=True):
        cols[f"body.odom.position.{a}"] = v
    for a, v in zip("xyzw", (0 * t, 0 * t, np.sin(yaw / 2), np.cos(yaw / 2)), strict=True):
        cols[f"body.odom.orientation.{a}"] = v
    for kind in ("linear", "angular"):
        for a in "xyz":
            cols[f"body.vel_odom.{kind}.{a}"] = rng.normal(0, 0.1, n)
    return Recording.from_arrays(t, cols, meta=RecordingMeta(rate_hz=RATE))


def run_ours(path: Path) -> tuple[float, float, Recording]:
    """Wall and CPU seconds of one ``read_bag``, and its recording."""
    from proprioterrain.spot.ingest import read_bag

    start, cpu = time.perf_counter(), time.process_time()
    rec = read_bag(path)
    return time.perf_counter() - start, time.process_time() - cpu, rec


def run_baseline(path: Path) -> tuple[float, float, int]:
    """Wall and CPU seconds of reading the four topics with ``get_dataframe``, and the rows read."""
    from rosbags.dataframe import get_dataframe
    from rosbags.highlevel import AnyReader

    start, cpu = time.perf_counter(), time.process_time()
    rows = 0
    with AnyReader([path]) as reader:
        for topic, keys in BASELINE_KEYS.items():
            rows += len(get_dataframe(reader, topic, keys))
    return time.perf_counter() - start, time.process_time() - cpu, rows


def check(rec: Recording, src: Recording) -> list[str]:
    """Names of the written signals whose read-back differs (float32 fields within float32 rounding)."""
    bad = []
    for name in src.names:
        a, b = rec.signal(name), src.signal(name)
        if len(a) != len(b) or not np.allclose(a, b, rtol=1e-6, atol=1e-9):
            bad.append(name)
    if len(rec) != len(src) or not np.allclose(rec.time, src.time, rtol=0, atol=1e-6):
        bad.append("time")
    return bad


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the bag (default 60)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs of each reader (median reported)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"results file (default {DEFAULT_JSON})")
    parser.add_argument("--cpu", type=int, default=None, help="core to pin to (default: the first allowed)")
    args = parser.parse_args(argv)
    console = Console()
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if args.cpu is None else args.cpu
    os.sched_setaffinity(0, {cpu})

    src = driver_recording(args.minutes * 60.0)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "spot.bag"
        start = time.perf_counter()
        write_spot_bag(src, bag, driver="ros1", footstate_layout="terrain")
        write_s = time.perf_counter() - start
        n_msgs = 4 * len(src)
        size_mb = bag.stat().st_size / 1e6
        console.print(f"bag: {len(src)} samples, {n_msgs} messages, {size_mb:.1f} MB (written in {write_s:.1f} s)")
        ours, base, ours_cpu, base_cpu = [], [], [], []
        rec: Recording | None = None
        base_rows = 0
        for i in range(args.repeats):
            wall, cpu_s, rec = run_ours(bag)
            ours.append(wall)
            ours_cpu.append(cpu_s)
            wall, cpu_s, base_rows = run_baseline(bag)
            base.append(wall)
            base_cpu.append(cpu_s)
            console.print(
                f"run {i + 1}: ours {ours[-1]:.2f} s (cpu {ours_cpu[-1]:.2f} s), "
                f"rosbags-dataframe {base[-1]:.2f} s (cpu {base_cpu[-1]:.2f} s)"
            )
    assert rec is not None
    bad = check(rec, src)
    ours_s, base_s = statistics.median(ours), statistics.median(base)
    ours_c, base_c = statistics.median(ours_cpu), statistics.median(base_cpu)
    per_hour = ours_s * 60.0 / args.minutes
    result = {
        "benchmark": "ingest",
        "minutes": args.minutes,
        "samples": len(src),
        "messages": n_msgs,
        "bag_mb": round(size_mb, 2),
        "ours_seconds": ours,
        "baseline_seconds": base,
        "ours_cpu_seconds": ours_cpu,
        "baseline_cpu_seconds": base_cpu,
        "ours_median_s": ours_s,
        "baseline_median_s": base_s,
        "ours_median_cpu_s": ours_c,
        "baseline_median_cpu_s": base_c,
        "speedup_cpu": base_c / ours_c,
        "ours_msgs_per_s": n_msgs / ours_s,
        "baseline_msgs_per_s": n_msgs / base_s,
        "speedup": base_s / ours_s,
        "ours_seconds_per_hour": per_hour,
        "baseline_rows": base_rows,
        "columns": rec.n_signals,
        "mismatched_signals": bad,
        "cpu": cpu,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    write_json(result, args.json)
    console.print(
        f"ours {n_msgs / ours_s:,.0f} msgs/s ({ours_s:.2f} s), rosbags-dataframe {n_msgs / base_s:,.0f} msgs/s "
        f"({base_s:.2f} s): [bold]{base_s / ours_s:.1f}x[/] faster; {per_hour:.1f} s per hour of data "
        f"(goals ≥2x, ≤15 s); CPU time {ours_c:.2f} s vs {base_c:.2f} s ({base_c / ours_c:.1f}x); "
        f"{rec.n_signals} columns; results in {args.json}"
    )
    if bad:
        console.print(f"[red]read-back differs in {len(bad)} signals: {', '.join(bad[:5])}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
