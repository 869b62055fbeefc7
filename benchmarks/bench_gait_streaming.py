"""Benchmark: per-sample latency of the streaming classifier with gait-cycle windows, beside the paper's fixed N.

Both models are trained here on the same simulated 1.0 m/s runs (MuJoCo Spot, all 144 signals, the paper's 22
features, 65 % variance, k = 5): the paper's N = 9 windows, and gait windows (2 cycles of the front left foot,
energy per metre, speed features), the latter also with the Bayes filter; and the speed benchmark's rich robust
candidate (every feature family, heading-free, K and the SVM/LightGBM head chosen on a grouped split) with its
filter (``speed_benchmark.ROBUST_FILTER``). A simulated mixed course is streamed
through each, sample by sample (:meth:`StreamingClassifier.update_array`), ``--repeats`` times; every call is
timed in CPU time of the thread (``time.thread_time_ns``, which leaves out the time other processes hold the
core on this shared machine). A gait model does the work of a window only at a touchdown, so its p99 is the
cost of the touchdown samples. The budget of the rich-accuracy issue is p99 ≤ 1 ms.

    .venv/bin/python benchmarks/bench_gait_streaming.py
    .venv/bin/python benchmarks/bench_gait_streaming.py --repeats 1 --seconds 20  # smoke
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from proprioterrain.demo import paper_kwargs
from proprioterrain.gait import GaitWindowing
from proprioterrain.io import write_json
from proprioterrain.model import TerrainModel, train
from proprioterrain.signals import Recording
from proprioterrain.sim import SimJob, simulate_many
from proprioterrain.speed_benchmark import ROBUST_FILTER, Candidate
from proprioterrain.streaming import StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "gait_streaming.json"
BUDGET_US = 1000.0


def _times(model: TerrainModel, run: Recording, repeats: int, smoothing: str | None) -> dict[str, float]:
    clf = StreamingClassifier(model, unknown_threshold=None, smoothing=smoothing)
    values = np.ascontiguousarray(run.values[:, run.index_of(clf.signals)])
    stamps = run.time.tolist()
    out: list[int] = []
    for r in range(repeats):
        clf.reset()
        offset = r * (stamps[-1] - stamps[0] + 1.0)
        for t, v in zip(stamps, values, strict=True):
            t0 = time.thread_time_ns()
            clf.update_array(t + offset, v)
            out.append(time.thread_time_ns() - t0)
    us = np.array(out) / 1000.0
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=10, help="passes over the mixed course (10)")
    parser.add_argument("--seconds", type=float, default=60.0, help="mixed course length, s (60)")
    parser.add_argument("--seed", type=int, default=5100)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    jobs = [SimJob(t, 1.0, 12.0, args.seed + s) for t in ("concrete", "grass", "rocks") for s in (1, 2, 3)]
    jobs.append(SimJob("mixed", 1.0, args.seconds, args.seed + 9))
    recs = simulate_many(jobs, workers=2, progress=False)
    train_recs, run = recs[:-1], recs[-1]
    paper = train(train_recs, **paper_kwargs())
    gait = train(train_recs, **paper_kwargs(), gait=GaitWindowing(cycles=2, energy_per="metre"), speed_features=True)
    rich = Candidate(None, False, rich=True).train(train_recs)
    res: dict[str, Any] = {
        "paper_fixed_n": _times(paper, run, args.repeats, None),
        "gait": _times(gait, run, args.repeats, None),
        "gait_bayes": _times(gait, run, args.repeats, "bayes"),
        "robust_rich_bayes": _times(rich, run, args.repeats, ROBUST_FILTER),
    }
    res["robust_rich_bayes"]["model"] = {"classifier": rich.classifier, "n_features": len(rich.features),
                                         "smoothing": ROBUST_FILTER}  # fmt: skip
    base = res["paper_fixed_n"]["p99_us"]
    for name in ("gait", "gait_bayes", "robust_rich_bayes"):
        res[name]["p99_ratio_to_paper"] = res[name]["p99_us"] / base
        res[name]["p99_within_budget"] = res[name]["p99_us"] <= BUDGET_US
    res["budget_p99_us"] = BUDGET_US
    res["load_average"] = list(os.getloadavg())
    res["machine"] = {"python": platform.python_version(), "processor": platform.processor(), "cpus": os.cpu_count()}
    res["niceness"] = os.nice(0)
    for name in ("paper_fixed_n", "gait", "gait_bayes", "robust_rich_bayes"):
        r = res[name]
        ratio = f", p99 {r['p99_ratio_to_paper']:.2f}× the paper's" if "p99_ratio_to_paper" in r else ""
        met = "" if name == "paper_fixed_n" else (" (budget met)" if r["p99_within_budget"] else " (OVER budget)")
        print(f"{name}: p50 {r['p50_us']:.0f} µs, p99 {r['p99_us']:.0f} µs, max {r['max_us']:.0f} µs{ratio}{met}")
    write_json(res, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
