"""Benchmark (SIMULATED): the Bayes filter per metre walked on the paper pipeline — λ by validation, then test.

Trains the paper's model as ``make demo`` does (3 terrains × 3 seeds × 12 s at 1 m/s, N = 9, 22 features, 65 %
variance, k = 5) on seeds offset by ``--seed-offset`` (default 7000, which no test uses), then:

1. **validation** (seeds of their own, never the test runs'): ``--val-mixed`` mixed courses (concrete → grass →
   rocks …, 1 m/s) and one uniform run per terrain (60 s); every (λ, metres per window, floor) of the grid is
   scored offline (:func:`~proprioterrain.smoothing.forward_filter` over the stride-1 windows, what the streaming
   filter gives). The chosen setting has the fewest flips per minute on the uniform runs among those whose
   median transition lag on the mixed courses is ≤ ``--max-lag`` s (ties: the more accurate on them);
2. **test** on other seeds: ``--test-uniform`` uniform runs of each terrain (60 s at 1 m/s) and ``--test-mixed``
   mixed courses, replayed sample by sample through :class:`~proprioterrain.streaming.StreamingClassifier` with
   and without the chosen filter: flips per minute on uniform terrain, accuracy and median lag (over every
   transition of the courses) on the mixed courses.

Novelty ("unknown") is off on both sides, as in the demo's online phase. Writes ``benchmarks/results/filter.json``.

    nice -n 19 .venv/bin/python benchmarks/bench_filter.py
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from proprioterrain.demo import TERRAINS, simulate_with_mujoco
from proprioterrain.evaluation import stability_metrics
from proprioterrain.io import write_json
from proprioterrain.model import PAPER, train
from proprioterrain.replay import replay, summarize
from proprioterrain.signals import Recording
from proprioterrain.smoothing import BayesFilter, forward_filter, window_distances
from proprioterrain.streaming import StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "filter.json"
LAMBDAS = (0.05, 0.1, 0.2, 0.4, 0.8)
METRES = (0.1, 0.2, 0.4, 0.8)
FLOORS = (0.02, 0.1)


def _jobs(offset: int, args: argparse.Namespace) -> dict[str, list[dict[str, Any]]]:
    def job(terrain: str, duration: float, seed: int) -> dict[str, Any]:
        return {"terrain": terrain, "speed": 1.0, "duration": duration, "seed": offset + seed}

    return {
        "train": [job(t, 12.0, s) for t in TERRAINS for s in (1, 2, 3)],
        "val": [job("mixed", args.mixed_seconds, 201 + i) for i in range(args.val_mixed)],
        "val_uniform": [job(t, 60.0, 161) for t in TERRAINS],
        "uniform": [job(t, 60.0, 111 + i) for t in TERRAINS for i in range(args.test_uniform)],
        "mixed": [job("mixed", args.mixed_seconds, 251 + i) for i in range(args.test_mixed)],
    }


class _Offline:
    """The stride-1 windows of some recordings, their raw probabilities and distances, computed once."""

    def __init__(self, model: Any, recs: list[Recording]) -> None:
        self.classes = np.asarray(model.classes)
        self.parts = []
        for rec in recs:
            win = model.windows(rec, stride=1)
            _, proba = model.predict_windows(win)
            self.parts.append((win, proba, window_distances([rec], win.groups, win.end)))

    def scores(self, bayes: BayesFilter | None) -> dict[str, Any]:
        """Accuracy, mean/median lag and flips per minute pooled over the recordings (laid end to end, apart)."""
        times, truth, labels = [], [], []
        t0 = 0.0
        for win, proba, metres in self.parts:
            if bayes is not None:
                opts = {"floor": bayes.floor, "evidence_metres": bayes.evidence_metres}
                proba = forward_filter(proba, metres, change_per_metre=bayes.change_per_metre, **opts)
            times.append(win.time - win.time[0] + t0)
            t0 = float(times[-1][-1]) + 100.0  # no transition across recordings
            truth.append(win.labels)
            labels.append(self.classes[proba.argmax(axis=1)])
        return stability_metrics(np.concatenate(times), np.concatenate(truth), np.concatenate(labels))


def _replayed(model: Any, recs: list[Recording], smoothing: str | None) -> list[dict[str, Any]]:
    out = []
    for rec in recs:
        s = summarize(replay(StreamingClassifier(model, smoothing=smoothing, unknown_threshold=None), rec))
        keys = ("accuracy", "lag_s", "median_lag_s", "flips_per_min")
        out.append(
            {k: s[k] for k in keys} | {"source": rec.meta.source, "lags": [x["lag_s"] for x in s["transitions"]]}
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed-offset", type=int, default=7000, help="added to every simulation seed (7000)")
    parser.add_argument("--val-mixed", type=int, default=2, help="validation mixed courses (2)")
    parser.add_argument("--test-mixed", type=int, default=3, help="test mixed courses (3)")
    parser.add_argument("--test-uniform", type=int, default=2, help="test uniform runs (60 s) per terrain (2)")
    parser.add_argument("--mixed-seconds", type=float, default=60.0, help="length of a mixed course (60)")
    parser.add_argument("--max-lag", type=float, default=0.5, help="validation median lag allowed, s (0.5)")
    parser.add_argument("--workers", type=int, default=1, help="simulation processes (1)")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    started = time.process_time()

    plan = _jobs(args.seed_offset, args)
    flat = [j for role in plan.values() for j in role]
    recs = simulate_with_mujoco(flat, args.workers)
    by_role: dict[str, list[Recording]] = {}
    it = iter(recs)
    for role, jobs in plan.items():
        by_role[role] = [next(it) for _ in jobs]
    kwargs = {k: PAPER[k] for k in ("window", "n_features", "variance", "n_neighbors")}
    model = train(by_role["train"], **kwargs)

    val_mixed, val_uniform = _Offline(model, by_role["val"]), _Offline(model, by_role["val_uniform"])
    grid = []
    for lam, metres, floor in itertools.product(LAMBDAS, METRES, FLOORS):
        bayes = BayesFilter(lam, evidence_metres=metres, floor=floor)
        mixed, uniform = val_mixed.scores(bayes), val_uniform.scores(bayes)
        grid.append({"spec": bayes.spec, "mixed": mixed, "uniform_flips_per_min": uniform["flips_per_min"]})
        print(f"validation {bayes.spec}: uniform {uniform['flips_per_min']:.2f} flips/min; mixed {mixed}", flush=True)
    raw_val = {"mixed": val_mixed.scores(None), "uniform_flips_per_min": val_uniform.scores(None)["flips_per_min"]}
    lag_ok = [g for g in grid if (g["mixed"]["median_lag_s"] or np.inf) <= args.max_lag] or grid
    best = min(lag_ok, key=lambda g: (g["uniform_flips_per_min"], -g["mixed"]["accuracy"]))
    lam, metres, floor = (float(v) for v in best["spec"].split(":")[1:])
    chosen = BayesFilter(lam, evidence_metres=metres, floor=floor)
    print(f"chosen on validation: {chosen.spec} ({best}); raw on validation: {raw_val}", flush=True)

    test: dict[str, Any] = {}
    for name, smoothing in (("raw", None), ("filtered", chosen.spec)):
        uni_runs = _replayed(model, by_role["uniform"], smoothing)
        mix_runs = _replayed(model, by_role["mixed"], smoothing)
        lags = [lag for r in mix_runs for lag in r["lags"] if lag is not None]
        test[name] = {
            "uniform_flips_per_min": float(np.mean([r["flips_per_min"] for r in uni_runs])),
            "uniform_accuracy": float(np.mean([r["accuracy"] for r in uni_runs])),
            "mixed_accuracy": float(np.mean([r["accuracy"] for r in mix_runs])),
            "mixed_median_lag_s": float(np.median(lags)) if lags else None,
            "mixed_mean_lag_s": float(np.mean(lags)) if lags else None,
            "mixed_unrecognised_transitions": sum(lag is None for r in mix_runs for lag in r["lags"]),
            "mixed_flips_per_min": float(np.mean([r["flips_per_min"] for r in mix_runs])),
            "uniform_runs": uni_runs,
            "mixed_runs": mix_runs,
        }
    targets = {"mixed_accuracy": 0.95, "mixed_median_lag_s": 0.5, "uniform_flips_per_min": 1.0}
    f = test["filtered"]
    met = {
        "mixed_accuracy": f["mixed_accuracy"] >= 0.95,
        "mixed_median_lag_s": f["mixed_median_lag_s"] is not None and f["mixed_median_lag_s"] <= 0.5,
        "uniform_flips_per_min": f["uniform_flips_per_min"] <= 1.0,
    }
    for name in ("raw", "filtered"):
        r = test[name]
        print(
            f"SIMULATED test, paper pipeline {name:8s}: uniform {r['uniform_flips_per_min']:.2f} flips/min "
            f"(accuracy {r['uniform_accuracy']:.3f}); mixed accuracy {r['mixed_accuracy']:.3f}, median lag "
            f"{r['mixed_median_lag_s']:.2f} s, {r['mixed_flips_per_min']:.2f} flips/min",
            flush=True,
        )
    result = {
        "benchmark": "filter",
        "simulated": True,
        "note": "SIMULATED data (MuJoCo Spot): the paper pipeline, raw and with the Bayes filter per metre",
        "seed_offset": args.seed_offset,
        "chosen": best,
        "raw_validation": raw_val,
        "grid": grid,
        "test": test,
        "targets_robust_pipeline": targets,
        "targets_met_by_paper_pipeline_filtered": met,
        "main_process_cpu_s": time.process_time() - started,
        "load_average": os.getloadavg(),
    }
    write_json(result, args.json)
    print(f"written {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
