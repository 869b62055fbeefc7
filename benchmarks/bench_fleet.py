"""Benchmark: training on a simulated fleet of ``--hours`` recording hours on a local Dask cluster (SIMULATED data).

The fleet: one short MuJoCo run per terrain (``--base-seconds``), tiled into recordings of ``--part-hours`` hours,
each tile shifted in time and with fresh sensor noise at Spot's specifications (``proprioterrain.sim.fleet``), so
every window is distinct. Nothing is written to disk but the base runs: each worker derives its recording and
computes its features (``--families``, rich by default: every kind over every signal), and ``train_partitioned``
brings back only per-partition statistics and the selected columns. Each configuration runs in a fresh process
(its own cluster), so peak memory is that configuration's:

- throughput: recording hours trained per wall second with 2 workers vs 1, on the same ``--throughput-hours``
  (goal ≥ 1.7× on 2 cores; only meaningful on a quiet machine: worker CPU seconds are recorded too);
- peak RSS per worker at ``--small-hours`` vs ``--hours`` (goal: flat within 20 %: a worker holds one partition);
- peak RSS of the training process (the client) at ``--hours`` (goal < 4 GB).

    nice -n 19 .venv/bin/python benchmarks/bench_fleet.py                     # 100 h (≈ 15 min, quiet 2 cores)
    nice -n 19 .venv/bin/python benchmarks/bench_fleet.py --hours 10 --small-hours 2 --throughput-hours 4 \\
        --part-hours 1 --json /tmp/fleet.json                                 # a small run

Exit status 0 when every goal is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from proprioterrain.io import write_json

DEFAULT_JSON = Path(__file__).parent / "results" / "fleet.json"
TERRAINS = ("concrete", "grass", "rocks")
GOAL_SPEEDUP, GOAL_FLAT, GOAL_RSS_GB = 1.7, 0.20, 4.0


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def measure(bases: str, hours: float, part_hours: float, workers: int, families: str, window: int) -> dict[str, Any]:
    """One configuration in this (fresh) process: train on ``hours`` with ``workers`` local workers."""
    from proprioterrain.cluster import executor
    from proprioterrain.model import candidate_spec, common_rate, train_partitioned
    from proprioterrain.sim.fleet import FleetPart, fleet_windows, read_bases

    recs = read_bases(bases, TERRAINS)
    spec, rate = candidate_spec(recs, families), common_rate(recs)
    n_parts = max(1, round(hours / part_hours))
    parts = [FleetPart(bases, TERRAINS, hours / n_parts, seed, families, window) for seed in range(n_parts)]
    with executor(workers=workers) as ex:
        ex.client.run(read_bases, bases, TERRAINS)  # the base runs read once per worker, outside the timing
        cpu0 = ex.client.run(time.process_time)
        wall0 = time.perf_counter()
        model = train_partitioned(parts, fleet_windows, mapper=ex.map, window=window, rate_hz=rate, spec=spec)
        wall = time.perf_counter() - wall0
        cpu1 = ex.client.run(time.process_time)
        worker_rss = ex.client.run(_peak_rss_mb)
    return {
        "hours": hours,
        "parts": n_parts,
        "workers": workers,
        "families": families,
        "candidates": len(spec.names),
        "train_windows": model.info.get("n_train_windows"),
        "selected_features": len(model.features),
        "wall_s": round(wall, 2),
        "worker_cpu_s": round(sum(cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0), 2),
        "hours_per_wall_s": round(hours / wall, 4),
        "worker_peak_rss_mb": round(max(worker_rss.values()), 1),
        "client_peak_rss_mb": round(_peak_rss_mb(), 1),
    }


def _in_subprocess(bases: str, hours: float, args: argparse.Namespace, workers: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--measure", bases, "--hours", str(hours), "--part-hours", str(args.part_hours),
           "--workers", str(workers), "--families", args.families, "--window", str(args.window)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def simulate_bases(folder: Path, seconds: float) -> dict[str, float]:
    """One straight run per terrain at 1 m/s, written as recordings; CPU seconds each."""
    from proprioterrain.io import write_recording
    from proprioterrain.sim import simulate

    cpu = {}
    for seed, terrain in enumerate(TERRAINS):
        t0 = time.process_time()
        write_recording(simulate(terrain, 1.0, seconds, seed), folder / f"{terrain}.parquet")
        cpu[terrain] = round(time.process_time() - t0, 2)
    return cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=100.0, help="the fleet's recording hours (100)")
    parser.add_argument("--small-hours", type=float, default=10.0, help="the small fleet of the memory check (10)")
    parser.add_argument("--throughput-hours", type=float, default=20.0, help="hours timed with 1 and 2 workers (20)")
    parser.add_argument(
        "--part-hours",
        type=float,
        default=1.0,
        help="hours per derived recording, i.e. per feature task (1)",
    )
    parser.add_argument("--base-seconds", type=float, default=60.0, help="simulated seconds per terrain (60)")
    parser.add_argument("--families", default="rich", help="candidate features (rich)")
    parser.add_argument("--window", type=int, default=9, help="window N in samples (9)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--workers", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--measure", metavar="BASES", help=argparse.SUPPRESS)  # one configuration, JSON on stdout
    args = parser.parse_args(argv)
    if args.measure:
        res = measure(args.measure, args.hours, args.part_hours, args.workers, args.families, args.window)
        print(json.dumps(res))
        return 0

    console = Console(width=150)
    with tempfile.TemporaryDirectory(prefix="bench_fleet.") as tmp:
        sim_cpu = simulate_bases(Path(tmp), args.base_seconds)
        console.print(f"SIMULATED base runs: {args.base_seconds:g} s per terrain ({sim_cpu} CPU s)")
        runs = {}
        for key, hours, workers in (
            ("throughput_1", args.throughput_hours, 1),
            ("throughput_2", args.throughput_hours, 2),
            ("small_2", args.small_hours, 2),
            ("fleet_2", args.hours, 2),
        ):
            if key != "throughput_2" and hours == args.throughput_hours and workers == 2:
                runs[key] = runs["throughput_2"]  # the same configuration
                continue
            console.print(f"training on {hours:g} h with {workers} worker(s) ...")
            runs[key] = _in_subprocess(tmp, hours, args, workers)
    speedup = runs["throughput_2"]["hours_per_wall_s"] / runs["throughput_1"]["hours_per_wall_s"]
    small, big = runs["small_2"]["worker_peak_rss_mb"], runs["fleet_2"]["worker_peak_rss_mb"]
    growth = big / small - 1.0
    client_gb = runs["fleet_2"]["client_peak_rss_mb"] / 1024.0
    worker_gb = big / 1024.0
    goals = {
        "speedup_2_vs_1": speedup >= GOAL_SPEEDUP,
        "worker_rss_flat": abs(growth) <= GOAL_FLAT,
        "rss_under_4gb": max(client_gb, worker_gb) < GOAL_RSS_GB,
    }
    table = Table(title=f"SIMULATED fleet: train_partitioned on a local Dask cluster, {args.families} features")
    for col in ("run", "hours", "parts", "workers", "wall s", "worker CPU s", "h / wall s", "worker RSS MB",
                "client RSS MB"):  # fmt: skip
        table.add_column(col, justify="right" if col != "run" else "left")
    for key, r in runs.items():
        table.add_row(key, f"{r['hours']:g}", str(r["parts"]), str(r["workers"]), f"{r['wall_s']:.1f}",
                      f"{r['worker_cpu_s']:.1f}", f"{r['hours_per_wall_s']:.3f}", f"{r['worker_peak_rss_mb']:.0f}",
                      f"{r['client_peak_rss_mb']:.0f}")  # fmt: skip
    console.print(table)
    console.print(
        f"2 workers vs 1: {speedup:.2f}× (goal ≥ {GOAL_SPEEDUP}); worker peak RSS {args.small_hours:g} h → "
        f"{args.hours:g} h: {growth:+.1%} (goal within ±{GOAL_FLAT:.0%}); peak RSS at {args.hours:g} h: client "
        f"{client_gb:.2f} GB, worker {worker_gb:.2f} GB (goal < {GOAL_RSS_GB:g} GB)"
    )
    write_json(
        {
            "benchmark": "fleet",
            "simulated": True,
            "settings": {k: v for k, v in vars(args).items() if k not in ("json", "measure", "workers")},
            "base_sim_cpu_s": sim_cpu,
            "runs": runs,
            "speedup_2_vs_1": round(speedup, 3),
            "worker_rss_growth": round(growth, 4),
            "client_peak_rss_gb": round(client_gb, 3),
            "goals": goals,
            "load_average": os.getloadavg(),
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        },
        args.json,
    )
    console.print(f"results written to {args.json}")
    return 0 if all(goals.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
