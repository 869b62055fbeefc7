"""Study, on development seeds only: the knobs of the speed benchmark's Bayes filter for its robust model.

For each development seed (20 and 21 by default, never the benchmark's), the benchmark's runs are simulated and
its robust model trained as :func:`proprioterrain.speed_benchmark.run_speed_benchmark` trains it (the candidate
that wins leave-one-training-seed-out validation). Flips are counted on the seed's 12 uniform test runs (3 terrains
× 0.3-1.5 m/s), lags and accuracy on mixed courses: the seed's own and courses 21-25. Every setting of the grid
filters the same per-window probabilities (:func:`proprioterrain.smoothing.forward_filter`, as the streaming
classifier does); the rule keeps the fewest flips per minute among the settings whose median lag is ≤ 0.5 s, ties
to the better mixed accuracy (docs/smoothing.md, "The robust pipeline's filter").

    nice -n 19 .venv/bin/python benchmarks/study_speed_filter.py --seeds 20,21 \
        --json benchmarks/results/speed_filter.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.demo import plan_jobs, simulate_with_mujoco
from proprioterrain.evaluation import flips_per_minute, median_lag, transition_lags
from proprioterrain.model import TerrainModel
from proprioterrain.signals import UNLABELLED, Recording
from proprioterrain.smoothing import forward_filter, window_distances
from proprioterrain.speed_benchmark import SPEEDS, SpeedPlan, _hold, _validate, candidates

LAMBDAS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.4)
METRES = (0.2, 0.3, 0.4, 0.6, 0.8, 1.2, 1.6, 2.4)
FLOORS = (0.0005, 0.001, 0.005, 0.02, 0.05, 0.1)
COURSES = (21, 22, 23, 24, 25)
MAX_LAG_S = 0.5


def _prepared(model: TerrainModel, rec: Recording) -> dict[str, Any]:
    """A run's per-window probabilities, metres between windows and the samples they are classified at."""
    win = model.windows([rec], stride=1)
    _, proba = model.predict_windows(win)
    metres = window_distances([rec], win.groups, win.end)
    truth = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
    return {"proba": proba, "metres": metres, "at": win.end, "rec": rec, "truth": truth}


def _labels(run: dict[str, Any], classes: NDArray[np.str_], knobs: tuple[float, float, float]) -> NDArray[np.str_]:
    lam, metres, floor = knobs
    post = forward_filter(run["proba"], run["metres"], change_per_metre=lam, evidence_metres=metres, floor=floor)
    return _hold(len(run["rec"]), run["at"], classes[post.argmax(axis=1)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="20,21")
    parser.add_argument("--json", required=True)
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    plan = SpeedPlan(seeds=tuple(seeds))
    jobs: list[dict[str, Any]] = []
    for seed in seeds:
        for job in plan_jobs(plan.demo_plan(seed)):
            if job["role"] == "train" or job["role"].startswith("test-") or job["role"] == "mixed":
                jobs.append({**job, "owner": seed})
        for course in COURSES:
            jobs.append({"role": "mixed", "terrain": "mixed", "speed": 1.0, "duration": plan.course_seconds,
                         "seed": course, "owner": seed})  # fmt: skip
    started = time.perf_counter()
    recs = simulate_with_mujoco(jobs, plan.workers)
    uniform: list[tuple[NDArray[np.str_], dict[str, Any]]] = []
    mixed: list[tuple[NDArray[np.str_], dict[str, Any]]] = []
    chosen = {}
    for seed in seeds:
        mine = [(j, r) for j, r in zip(jobs, recs, strict=True) if j["owner"] == seed]
        train_recs = [r for j, r in mine if j["role"] == "train"]
        scored = [(_validate(c, train_recs), -i, c) for i, c in enumerate(candidates())]
        _, _, best = max(scored, key=lambda t: (t[0], t[1]))
        chosen[seed] = best.name
        model = best.train(train_recs)
        classes = np.asarray(model.classes)
        for j, r in mine:
            if j["role"].startswith("test-") and float(j["role"][5:]) in SPEEDS:
                uniform.append((classes, _prepared(model, r)))
            elif j["role"] == "mixed":
                mixed.append((classes, _prepared(model, r)))
    rows = []
    for knobs in itertools.product(LAMBDAS, METRES, FLOORS):
        flips = []
        for classes, run in uniform:
            f = flips_per_minute(run["rec"].time, run["truth"], _labels(run, classes, knobs))
            flips.extend([] if f is None else [f])
        lags: list[dict[str, Any]] = []
        right = total = 0
        for classes, run in mixed:
            held = _labels(run, classes, knobs)
            shown = (held != "") & (run["truth"] != UNLABELLED)
            lags.extend(transition_lags(run["rec"].time[shown], run["truth"][shown], held[shown]))
            right += int(np.sum(held[shown] == run["truth"][shown]))
            total += int(shown.sum())
        spelling = "bayes:{:g}:{:g}:{:g}".format(*knobs)
        rows.append({"smoothing": spelling, "flips_per_min": float(np.mean(flips)), "lag_s": median_lag(lags),
                     "n_transitions": len(lags), "mixed": right / max(1, total)})  # fmt: skip
    ok = [r for r in rows if r["lag_s"] is not None and r["lag_s"] <= MAX_LAG_S]
    best_row = min(ok, key=lambda r: (r["flips_per_min"], -r["mixed"])) if ok else None
    out = {"seeds": seeds, "chosen_models": chosen, "rule": f"fewest flips with median lag <= {MAX_LAG_S} s",
           "best": best_row, "rows": rows, "seconds": time.perf_counter() - started}  # fmt: skip
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=1)
    for r in sorted(ok, key=lambda r: (r["flips_per_min"], -r["mixed"]))[:8]:
        print(r)
    print("best:", best_row)


if __name__ == "__main__":
    main()
