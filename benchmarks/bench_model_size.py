"""Benchmark: model file size and per-sample streaming p99 against training hours, with and without condensation.

SIMULATED data. A few MuJoCo runs per terrain (``proprioterrain.sim``, seeds 0..``--base-seeds``-1, 60 s each,
1 m/s) are the base of a fleet: hour ``h`` is :func:`proprioterrain.sim.fleet.fleet_recording` of the bases
(tiled, each tile shifted in time and with fresh sensor noise at Spot's specifications from its own seed), so
every window is distinct. The paper's pipeline (paper features, N = 9, K = 22, 65 %, k = 5) is trained with
:func:`proprioterrain.model.train_partitioned`, one part per hour, features computed from the derived hour in
each pass (nothing of 100 h is held but the selected columns), on the first 1, 10 and 100 h; each model is then
condensed to ``--condense`` prototypes (:func:`proprioterrain.model.condense_model`, the same as
``train_partitioned(condense=M)``).

For every model: the model file's size (``save_model``), the per-sample latency of
:meth:`StreamingClassifier.update_array` on one thread in CPU time of the thread (``time.thread_time_ns``; the
machine is shared), measured in interleaved rounds so that load changes hit every model alike, and the accuracy on
held-out simulated runs (other seeds, never derived from: straight runs and operator courses). Goals: condensed
at 100 h p99 ≤ 1.5× the 1 h (uncondensed) model's; condensed accuracy within 1 point of uncondensed at every size.

    nice -n 19 .venv/bin/python benchmarks/bench_model_size.py
    .venv/bin/python benchmarks/bench_model_size.py --hours 1 2 --condense 200 --rounds 2 --json /tmp/ms.json  # smoke
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import sklearn
from rich.console import Console

from bench_streaming import summary, time_streaming
from proprioterrain.features import FeatureSpec, Windows, window_features
from proprioterrain.io import save_model, write_json
from proprioterrain.model import Mapper, TerrainModel, candidate_spec, common_rate, condense_model, train_partitioned
from proprioterrain.progress import track
from proprioterrain.signals import Recording
from proprioterrain.sim import simulate
from proprioterrain.sim.fleet import fleet_recording
from proprioterrain.streaming import StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "model_size.json"
TERRAINS = ("concrete", "grass", "rocks")
GOAL_P99_RATIO, GOAL_ACCURACY_POINTS = 1.5, 1.0
HOUR_S = 3600.0


def simulate_runs(seeds: range, seconds: float, *, operator: bool = False) -> list[Recording]:
    """One straight run per terrain and seed, and with ``operator`` also one operator course (speed changes and
    turns on a patchwork of the terrains) per seed (SIMULATED)."""
    jobs = [(t, s) for s in seeds for t in (*TERRAINS, *(("operator",) if operator else ()))]
    return [simulate(t, 1.0, seconds, s) for t, s in track(jobs, f"simulating {len(jobs)} runs")]


def hour_loader(bases: list[Recording], spec: FeatureSpec, window: int, seed: int) -> Callable[[int], Windows]:
    """``load(h)``: the training windows of derived hour ``h`` (deterministic: its seed is ``seed + h``)."""

    def load(hour: int) -> Windows:
        rec = fleet_recording(bases, HOUR_S, seed + hour, source=f"fleet-hour-{hour}")
        return window_features([rec], spec, window).training()

    return load


def tracked_map(description: str) -> Mapper:
    """A mapper (as ``train_partitioned`` takes) with a progress bar over the parts."""

    def run(f: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        return [f(item) for item in track(items, description)]

    return run


def file_size(model: TerrainModel) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        return save_model(model, Path(tmp) / "model.npz").stat().st_size


def accuracy(model: TerrainModel, runs: list[Recording]) -> float:
    win = model.windows(runs).training()
    labels, _ = model.predict_windows(win)
    return float(np.mean(labels == win.labels))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=int, nargs="+", default=[1, 10, 100], help="training hours (1 10 100)")
    parser.add_argument("--condense", type=int, default=2000, help="prototypes of the condensed models (2000)")
    parser.add_argument("--base-seeds", type=int, default=3, help="simulated base runs per terrain (3)")
    parser.add_argument("--held-out-seeds", type=int, default=3, help="held-out runs per terrain (3)")
    parser.add_argument("--rounds", type=int, default=16, help="interleaved timing rounds (16)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the derived hours' noise (0)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    console = Console(soft_wrap=True)
    load_before = os.getloadavg()

    bases = simulate_runs(range(args.base_seeds), 60.0)
    held_out = simulate_runs(range(100, 100 + args.held_out_seeds), 60.0, operator=True)
    stream = fleet_recording(held_out, 60.0, 999, source="held-out stream")  # ~1,000 samples per round
    spec, rate = candidate_spec(bases, "paper"), common_rate(bases)
    load = hour_loader(bases, spec, 9, args.seed)

    models: dict[str, TerrainModel] = {}
    train_cpu: dict[str, float] = {}
    for hours in sorted(args.hours):
        start = time.process_time()
        full = train_partitioned(
            list(range(hours)), load, mapper=tracked_map(f"{hours} h"), window=9, rate_hz=rate, spec=spec
        )
        train_cpu[f"{hours}h"] = time.process_time() - start
        start = time.process_time()
        models[f"{hours}h"] = full
        models[f"{hours}h condensed"] = condense_model(full, args.condense, seed=args.seed)
        train_cpu[f"{hours}h condensed"] = time.process_time() - start
        console.print(
            f"{hours} h: {full.info['n_train_windows']} windows, {full.n_components} components "
            f"(fit {train_cpu[f'{hours}h']:.0f} CPU s, condensing {train_cpu[f'{hours}h condensed']:.0f} CPU s)",
            highlight=False,
        )

    clfs = {name: StreamingClassifier(m) for name, m in models.items()}
    times: dict[str, list[np.ndarray]] = {name: [] for name in models}
    for _ in track(range(args.rounds + 1), "timing (interleaved rounds)"):
        for name, clf in clfs.items():
            ns, _ = time_streaming(clf, stream, mapping=False, clock=time.thread_time_ns)
            times[name].append(ns)
    rows = {}
    for name, model in models.items():
        lat = summary(np.concatenate(times[name][1:]))  # round 0 warms up
        rows[name] = {
            "hours": int(name.split("h")[0]),
            "condensed": name.endswith("condensed"),
            "n_train_windows": int(model.info["n_train_windows"]),
            "index_points": int(model.train_points.shape[0]),
            "file_bytes": file_size(model),
            "accuracy_held_out": accuracy(model, held_out),
            "fit_cpu_s": train_cpu[name],
            "p50_us_cpu": lat["p50_us"],
            "p99_us_cpu": lat["p99_us"],
            "timed_samples": lat["n"],
        }
    base = rows[f"{min(args.hours)}h"]
    top = max(args.hours)
    condensed_top = rows[f"{top}h condensed"]
    ratio = condensed_top["p99_us_cpu"] / base["p99_us_cpu"]
    acc = {name: float(r["accuracy_held_out"]) for name, r in rows.items()}
    gaps = {h: 100 * (acc[f"{h}h"] - acc[f"{h}h condensed"]) for h in args.hours}
    goals = {
        f"condensed {top} h p99 ≤ {GOAL_P99_RATIO:g}× the {min(args.hours)} h model's": ratio <= GOAL_P99_RATIO,
        f"condensed accuracy within {GOAL_ACCURACY_POINTS:g} point of uncondensed (every size)": all(
            g <= GOAL_ACCURACY_POINTS for g in gaps.values()
        ),
    }
    load_after = os.getloadavg()
    console.print("SIMULATED data (MuJoCo Spot, derived hours)")
    console.print(f"{'model':<16}{'windows':>9}{'index':>9}{'file MB':>10}{'p50 µs':>9}{'p99 µs':>9}{'accuracy':>10}")
    for name, r in rows.items():
        console.print(
            f"{name:<16}{r['n_train_windows']:>9}{r['index_points']:>9}{r['file_bytes'] / 1e6:>10.2f}"
            f"{r['p50_us_cpu']:>9.1f}{r['p99_us_cpu']:>9.1f}{r['accuracy_held_out']:>10.4f}",
            highlight=False,
        )
    console.print(
        f"p99 condensed {top} h / {min(args.hours)} h: {ratio:.2f}×; accuracy cost of condensing (points): "
        + ", ".join(f"{h} h {g:+.2f}" for h, g in gaps.items())
        + f"; load average {load_before[0]:.1f} → {load_after[0]:.1f}",
        highlight=False,
    )
    for goal, met in goals.items():
        console.print(f"goal {goal}: {'[green]met[/]' if met else '[red]not met[/]'}")
    result = {
        "benchmark": "model_size",
        "simulated": True,
        "config": vars(args) | {"json": str(args.json)},
        "held_out_windows": len(models[f"{top}h"].windows(held_out).training()),
        "models": rows,
        "p99_ratio_condensed_top_vs_smallest": ratio,
        "accuracy_cost_points": {str(h): g for h, g in gaps.items()},
        "goals": goals,
        "load_average": {"before": load_before[0], "after": load_after[0]},
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "sklearn": sklearn.__version__,
        },
    }
    write_json(result, args.json)
    console.print(f"results written to {args.json}", highlight=False)
    return 0 if all(goals.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
