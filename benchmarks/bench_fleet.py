"""Benchmark: training on a simulated fleet of ``--hours`` recording hours on a local Dask cluster (SIMULATED data).

The fleet: one short MuJoCo run per terrain (``--base-seconds``), tiled into recordings of ``--part-hours`` hours,
each tile shifted in time and with fresh sensor noise at Spot's specifications (``proprioterrain.sim.fleet``), so
every window is distinct. Nothing is written to disk but the base runs: each worker derives its recording and
computes its features (``--families``, rich by default: every kind over every signal). ``train_partitioned``
runs one pass-1 task per recording and sums their statistics in a fixed tree of merges on the workers (one
``p × p`` total reaches the client), then one pass-2 task per recording computing only the selected columns.
Each configuration runs in a fresh process (its own cluster; the workers' imports and base runs are loaded
before the timing), so peak memory is that configuration's:

- throughput: recording hours trained per wall second with 2 workers vs 1, on the same ``--throughput-hours``
  (goal ≥ 1.7× on 2 cores; only meaningful on a quiet machine);
- peak RSS per worker at ``--small-hours`` vs ``--hours`` (goal: flat within 20 %: a worker holds one partition);
- peak RSS of the training process (the client) at ``--hours`` (goal < 4 GB).

Every task's thread CPU and wall seconds are recorded (``Executor(record=True)``): the JSON's ``accounting``
gives per pass the tasks' CPU, the serial rest (wall with no task running: the client's fit, scheduling, the
root's transfer), the client's fit CPU, pass 1's critical path and the wall predicted for 1 and 2 workers by
list-scheduling the tasks' CPU seconds plus the fit; that prediction does not depend on the machine's load (it
leaves out transfers, scheduling latency and the two cores slowing each other), the measured ratio does.

    nice -n 19 .venv/bin/python benchmarks/bench_fleet.py          # the acceptance run: 100 h, throughput at 20 h
    nice -n 19 .venv/bin/python benchmarks/bench_fleet.py --quick  # 8 h, throughput at 4 h: a few minutes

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


def _warm(bases: str) -> None:
    """A worker's start: the base runs read and the modules imported once, outside the timing."""
    import proprioterrain.model  # noqa: F401  (scikit-learn and the rest: ~1 s per process)
    from proprioterrain.sim.fleet import read_bases

    read_bases(bases, TERRAINS)


def tree_nodes(n: int) -> list[tuple[int, int]]:
    """The nodes ``(lo, hi)`` of the reduction tree of ``n`` parts in depth-first post-order: the order the
    executor submits (and prioritises) them."""
    from proprioterrain.stats import tree_split

    out: list[tuple[int, int]] = []

    def walk(lo: int, hi: int) -> None:
        if hi - lo > 1:
            mid = tree_split(lo, hi)
            walk(lo, mid)
            walk(mid, hi)
        out.append((lo, hi))

    walk(0, n)
    return out


def makespan(durations: dict[tuple[int, int], float], n: int, workers: int) -> float:
    """Wall seconds of the tree of ``n`` parts (leaf and merge durations) on ``workers`` workers, each taking the
    first ready node in priority order, as the scheduler does (transfers not counted)."""
    import heapq

    from proprioterrain.stats import tree_split

    order = tree_nodes(n)
    rank = {node: i for i, node in enumerate(order)}
    parent = {}
    for lo, hi in order:
        if hi - lo > 1:
            mid = tree_split(lo, hi)
            parent[(lo, mid)] = parent[(mid, hi)] = (lo, hi)
    waiting = {node: 2 for node in order if node[1] - node[0] > 1}
    ready = [rank[node] for node in order if node[1] - node[0] == 1]
    heapq.heapify(ready)
    running: list[tuple[float, int]] = []
    now, idle = 0.0, workers
    while ready or running:
        while idle and ready:
            i = heapq.heappop(ready)
            heapq.heappush(running, (now + durations[order[i]], i))
            idle -= 1
        now, i = heapq.heappop(running)
        idle += 1
        up = parent.get(order[i])
        if up is not None:
            waiting[up] -= 1
            if waiting[up] == 0:
                heapq.heappush(ready, rank[up])
    return now


def list_makespan(durations: list[float], workers: int) -> float:
    """Wall seconds of independent tasks, in this order, on ``workers`` workers (each takes the next when free)."""
    free = [0.0] * workers
    for d in durations:
        free[free.index(min(free))] += d
    return max(free, default=0.0)


def critical_path(durations: dict[tuple[int, int], float], n: int) -> float:
    """The longest chain of the tree: a leaf, then every merge above it."""
    from proprioterrain.stats import tree_split

    def path(lo: int, hi: int) -> float:
        if hi - lo == 1:
            return durations[(lo, hi)]
        mid = tree_split(lo, hi)
        return durations[(lo, hi)] + max(path(lo, mid), path(mid, hi))

    return path(0, n)


def busy_seconds(records: list[dict[str, Any]], start: float, stop: float) -> float:
    """Wall seconds of ``[start, stop]`` during which at least one task ran (on any worker)."""
    spans = sorted((max(r["start"], start), min(r["stop"], stop)) for r in records)
    busy, edge = 0.0, start
    for a, b in spans:
        if b > edge:
            busy += b - max(a, edge)
            edge = b
    return busy


def accounting(
    records: list[dict[str, Any]], n_parts: int, wall: float, start: float, workers: int, client_fit_cpu: float
) -> dict[str, Any]:
    """Where the wall time went: per-task thread CPU and wall seconds of pass 1 (leaves, merges) and pass 2, the
    serial rest (wall with no task running: the client's fit, scheduling, the root's transfer), pass 1's critical
    path, and the wall predicted for 1 and 2 workers from CPU seconds alone, which the machine's load does not
    inflate: the tasks list-scheduled as above, plus the client's own fit (its main thread's CPU outside the two
    passes; the transfers and the scheduler's latency are left out)."""
    kinds: dict[str, list[dict[str, Any]]] = {"leaf": [], "merge": [], "map": []}
    for r in records:
        kinds[r["kind"]].append(r)
    tree = {(r["lo"], r["hi"]): r["cpu_s"] for r in kinds["leaf"] + kinds["merge"]}
    pass2 = [r["cpu_s"] for r in sorted(kinds["map"], key=lambda r: r["start"])]
    serial = wall - busy_seconds(records, start, start + wall)
    predicted = {
        str(k): round(makespan(tree, n_parts, k) + list_makespan(pass2, k) + client_fit_cpu, 2) for k in (1, 2)
    }

    def total(rs: list[dict[str, Any]], key: str) -> float:
        return round(sum(r[key] for r in rs), 2)

    return {
        "tasks": {k: len(v) for k, v in kinds.items()},
        "cpu_s": {k: total(v, "cpu_s") for k, v in kinds.items()},
        "task_wall_s": {k: round(sum(r["stop"] - r["start"] for r in v), 2) for k, v in kinds.items()},
        "largest_task_cpu_s": {k: round(max((r["cpu_s"] for r in v), default=0.0), 2) for k, v in kinds.items()},
        "serial_wall_s": round(serial, 2),
        "client_fit_cpu_s": round(client_fit_cpu, 2),
        "pass1_critical_path_cpu_s": round(critical_path(tree, n_parts), 2),
        "worker_utilisation": round(sum(r["stop"] - r["start"] for r in records) / (workers * wall), 3),
        "predicted_wall_s": predicted,
        "predicted_speedup_2_vs_1": round(predicted["1"] / predicted["2"], 3),
    }


def measure(bases: str, hours: float, part_hours: float, workers: int, families: str, window: int) -> dict[str, Any]:
    """One configuration in this (fresh) process: train on ``hours`` with ``workers`` local workers."""
    from proprioterrain.cluster import executor
    from proprioterrain.model import candidate_spec, common_rate, train_partitioned
    from proprioterrain.sim.fleet import FleetPart, fleet_columns, fleet_windows, read_bases

    recs = read_bases(bases, TERRAINS)
    spec, rate = candidate_spec(recs, families), common_rate(recs)
    n_parts = max(1, round(hours / part_hours))
    parts = [FleetPart(bases, TERRAINS, hours / n_parts, seed, families, window) for seed in range(n_parts)]
    in_passes = [0.0]  # the client's main-thread CPU seconds spent waiting in the two passes

    def timed(run: Any) -> Any:
        def wrapped(*args: Any) -> Any:
            t0 = time.thread_time()
            try:
                return run(*args)
            finally:
                in_passes[0] += time.thread_time() - t0

        return wrapped

    with executor(workers=workers, record=True) as ex:
        ex.client.run(_warm, bases)
        ex.progress = False  # no bar redrawn by the client, whose CPU the workers share
        cpu0 = ex.client.run(time.process_time)
        client_cpu0, thread0 = time.process_time(), time.thread_time()
        start, wall0 = time.time(), time.perf_counter()
        model = train_partitioned(parts, fleet_windows, load_columns=fleet_columns, mapper=timed(ex.map),
                                  reducer=timed(ex.map_reduce), window=window, rate_hz=rate, spec=spec)  # fmt: skip
        wall = time.perf_counter() - wall0
        client_cpu = time.process_time() - client_cpu0
        client_fit_cpu = time.thread_time() - thread0 - in_passes[0]
        cpu1 = ex.client.run(time.process_time)
        worker_rss = ex.client.run(_peak_rss_mb)
        records = ex.records()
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
        "client_cpu_s": round(client_cpu, 2),
        "hours_per_wall_s": round(hours / wall, 4),
        "worker_peak_rss_mb": round(max(worker_rss.values()), 1),
        "client_peak_rss_mb": round(_peak_rss_mb(), 1),
        "accounting": accounting(records, n_parts, wall, start, workers, client_fit_cpu),
        "load_average": os.getloadavg(),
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
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a small run (8 h, memory at 2 h, throughput at 4 h in 16 parts, 30 s base runs): minutes, "
        "for the accounting; the goals are judged at the defaults",
    )
    parser.add_argument("--workers", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--measure", metavar="BASES", help=argparse.SUPPRESS)  # one configuration, JSON on stdout
    args = parser.parse_args(argv)
    if args.quick:
        args.hours, args.small_hours, args.throughput_hours, args.part_hours = 8.0, 2.0, 4.0, 0.25
        args.base_seconds = 30.0
        if args.json == DEFAULT_JSON:
            args.json = DEFAULT_JSON.with_name("fleet-quick.json")
    if args.measure:
        res = measure(args.measure, args.hours, args.part_hours, args.workers, args.families, args.window)
        print(json.dumps(res))
        return 0

    console = Console(width=150)
    with tempfile.TemporaryDirectory(prefix="bench_fleet.") as tmp:
        sim_cpu = simulate_bases(Path(tmp), args.base_seconds)
        console.print(f"SIMULATED base runs: {args.base_seconds:g} s per terrain ({sim_cpu} CPU s)")
        runs: dict[str, dict[str, Any]] = {}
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
    cost = Table(title="where the time went (thread CPU s of the tasks; serial: wall with no task running)")
    for col in ("run", "pass 1 leaves", "merges", "pass 2", "largest leaf", "serial s", "client fit",
                "critical path", "utilisation", "predicted 1 → 2 workers s", "predicted 2v1"):  # fmt: skip
        cost.add_column(col, justify="right" if col != "run" else "left")
    for key, r in runs.items():
        a = r["accounting"]
        cost.add_row(key, f"{a['cpu_s']['leaf']:.1f} ({a['tasks']['leaf']})", f"{a['cpu_s']['merge']:.1f}",
                     f"{a['cpu_s']['map']:.1f} ({a['tasks']['map']})", f"{a['largest_task_cpu_s']['leaf']:.1f}",
                     f"{a['serial_wall_s']:.1f}", f"{a['client_fit_cpu_s']:.1f}",
                     f"{a['pass1_critical_path_cpu_s']:.1f}", f"{a['worker_utilisation']:.0%}",
                     f"{a['predicted_wall_s']['1']:.1f} → {a['predicted_wall_s']['2']:.1f}",
                     f"{a['predicted_speedup_2_vs_1']:.2f}×")  # fmt: skip
    console.print(cost)
    predicted = runs["throughput_1"]["accounting"]["predicted_speedup_2_vs_1"]
    inflation = runs["throughput_2"]["worker_cpu_s"] / max(runs["throughput_1"]["worker_cpu_s"], 1e-9)
    console.print(
        f"2 workers vs 1: {speedup:.2f}× (goal ≥ {GOAL_SPEEDUP}); worker peak RSS {args.small_hours:g} h → "
        f"{args.hours:g} h: {growth:+.1%} (goal within ±{GOAL_FLAT:.0%}); peak RSS at {args.hours:g} h: client "
        f"{client_gb:.2f} GB, worker {worker_gb:.2f} GB (goal < {GOAL_RSS_GB:g} GB)"
    )
    console.print(
        f"predicted from the 1-worker run's task CPU seconds: {predicted:.2f}× (perfect scheduling of these tasks "
        f"on 2 workers, plus the client's fit); worker CPU with 2 workers / with 1: {inflation:.2f} (above 1: the "
        f"two cores slow each other, or the machine is loaded: load average {os.getloadavg()[0]:.1f})"
    )
    write_json(
        {
            "benchmark": "fleet",
            "simulated": True,
            "settings": {k: v for k, v in vars(args).items() if k not in ("json", "measure", "workers", "quick")},
            "quick": args.quick,
            "base_sim_cpu_s": sim_cpu,
            "runs": runs,
            "speedup_2_vs_1": round(speedup, 3),
            "predicted_speedup_2_vs_1": predicted,
            "worker_cpu_2_over_1": round(inflation, 3),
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
