"""Benchmark: the full simulation loop (``proprioterrain.sim.simulate``) against real time and physics alone.

For each terrain, one run of ``--duration`` simulated seconds (default 30, plus the 1.5 s warm-up) in this one
process, timed as a whole: building the model, physics at 500 Hz, controller and foot estimator at 100 Hz,
driver-like sampling at 16.7 Hz, the recording. In the same run the baselines:

- real time: the figure of merit is simulated seconds per CPU second of this process (goal ≥ 10× on one core,
  i.e. at most 0.1 CPU s per simulated s; both are printed);
- physics alone: MuJoCo's own ``mj_step`` timer inside that run, i.e. what the loop would cost with a free
  controller — the ratio shows how much the Python side adds.

CPU time of this process is the headline (the machine's cores are shared, so wall time is inflated by other
work); wall time is recorded too.

    .venv/bin/python benchmarks/bench_sim.py                                  # 30 s per terrain
    .venv/bin/python benchmarks/bench_sim.py --variety narrow                 # the first simulator's terrains
    .venv/bin/python benchmarks/bench_sim.py --duration 1 --terrains concrete --json /tmp/sim.json   # smoke

Exit status 0 when every run reached 10× real time in CPU time, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from proprioterrain.io import write_json
from proprioterrain.sim import TERRAINS
from proprioterrain.sim import run as sim_run

DEFAULT_JSON = Path(__file__).parent / "results" / "sim.json"
GOAL = 10.0


def one_run(what: str, duration: float, seed: int, variety: str = "wide") -> dict[str, Any]:
    """Time one simulation in this process (model build included)."""
    import mujoco

    opt = sim_run.SimOptions(variety=variety)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    run = sim_run._Run(what, 1.0, duration, seed, opt, sim_run._layout(what, 1.0, duration, opt, seed))
    rec = run.run(None)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    physics = float(run.d.timer[mujoco.mjtTimer.mjTIMER_STEP].duration)  # wall clock inside mj_step
    simulated = duration + opt.warmup
    return {
        "terrain": what,
        "simulated_s": simulated,
        "samples": len(rec),
        "falls": len(rec.meta.extra["falls"]),
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "physics_wall_s": round(physics, 3),
        "cpu_s_per_simulated_s": round(cpu / simulated, 4),
        "realtime_factor_cpu": round(simulated / cpu, 2),
        "realtime_factor_wall": round(simulated / wall, 2),
        "physics_only_factor": round(simulated / physics, 2) if physics > 0 else None,
        "python_share_of_wall": round(1.0 - physics / wall, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="recorded seconds per run (default 30)")
    parser.add_argument("--terrains", nargs="+", default=[*TERRAINS, "mixed", "operator"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variety", choices=("wide", "narrow"), default="wide")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    console = Console()
    runs = [one_run(what, args.duration, args.seed, args.variety) for what in args.terrains]
    table = Table(title=f"simulation loop ({args.variety} variety), {args.duration:g} s per run, one process")
    columns = (
        "run",
        "CPU s per sim s",
        "× real time (CPU)",
        "× real time (wall)",
        "physics alone ×",
        "Python share",
        "falls",
    )
    for col in columns:
        table.add_column(col, justify="right")
    for r in runs:
        table.add_row(
            r["terrain"],
            f"{r['cpu_s_per_simulated_s']:.3f}",
            f"{r['realtime_factor_cpu']:.1f}",
            f"{r['realtime_factor_wall']:.1f}",
            f"{r['physics_only_factor']:.1f}" if r["physics_only_factor"] else "—",
            f"{r['python_share_of_wall']:.0%}",
            str(r["falls"]),
        )
    console.print(table)
    slowest = min(r["realtime_factor_cpu"] for r in runs)
    console.print(f"slowest: {slowest:.1f}× real time on one core (goal ≥ {GOAL:g}×)")
    result = {
        "benchmark": "sim",
        "goal_realtime_factor": GOAL,
        "variety": args.variety,
        "slowest_realtime_factor_cpu": slowest,
        "runs": runs,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()},
    }
    write_json(result, args.json)
    console.print(f"written {args.json}")
    return 0 if slowest >= GOAL else 1


if __name__ == "__main__":
    raise SystemExit(main())
