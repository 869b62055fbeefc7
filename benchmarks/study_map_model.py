"""Study, on validation courses only: which map model, and which spatial prior β, for the terrain map?

The map model's training runs are :func:`proprioterrain.demo.map_training_jobs` (the test's: operator runs on
each terrain, seeds 1-3 with the family drawn and pinned at 0 / 0.5 / 1); it is scored on the validation
courses, never the test's: six operator runs over the 5 m patchwork (seeds 11-16) and mixed course 21, 60 s
each. Each candidate's streaming classifier (novelty check on, as the nodes run it) replays every course; the
map fuses at 0.5 m cells (:func:`proprioterrain.replay.map_timeline`), and ``map_cell_accuracy``
(:func:`proprioterrain.replay.map_accuracy`) is the share of visited cells whose class is the majority true label
there. The rule: the best mean over the six operator runs.

    nice -n 19 .venv/bin/python benchmarks/study_map_model.py --json benchmarks/results/map_model.json
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from proprioterrain.demo import map_training_jobs
from proprioterrain.model import PAPER, train
from proprioterrain.replay import map_accuracy, map_timeline, replay, summarize
from proprioterrain.sim import SimJob, simulate_many
from proprioterrain.streaming import StreamingClassifier
from proprioterrain.terrain_map import DEFAULT_SPATIAL

TRAIN_JOBS = map_training_jobs()
COURSES = {**{f"operator {s}": SimJob("operator", 1.0, 60.0, seed=s) for s in range(11, 17)},
           "mixed 21": SimJob("mixed", 1.0, 60.0, seed=21)}  # fmt: skip
HEAD = {"window": PAPER["window"], "variance": 0.99}
CANDIDATES: dict[str, dict[str, Any]] = {
    "paper features, ens": {**HEAD, "n_features": PAPER["n_features"], "classifier": "ens"},
    "every family K=60, ens": {**HEAD, "n_features": 60, "classifier": "ens", "families": "rich"},
    "every family K=125, ens": {**HEAD, "n_features": 125, "classifier": "ens", "families": "rich"},
    "every family K=60, ens, heading-free": {**HEAD, "n_features": 60, "classifier": "ens", "families": "rich",
                                             "heading_free": True},
    "every family K=125, svm, heading-free": {**HEAD, "n_features": 125, "classifier": "svm", "families": "rich",
                                              "heading_free": True},
}  # fmt: skip
BETAS = (0.0, 0.25, 0.5, 1.0, 2.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    started = time.perf_counter()
    recs = simulate_many([*TRAIN_JOBS, *COURSES.values()], workers=args.workers)
    train_recs, courses = recs[: len(TRAIN_JOBS)], dict(zip(COURSES, recs[len(TRAIN_JOBS) :], strict=True))
    rows = []
    for name, kwargs in CANDIDATES.items():
        clf = StreamingClassifier(train(train_recs, **kwargs))
        timelines = {course: replay(clf, rec) for course, rec in courses.items()}
        per_sample = {course: summarize(tl)["accuracy"] for course, tl in timelines.items()}
        for beta in BETAS if name == "every family K=125, ens" else (DEFAULT_SPATIAL,):
            cells = {}
            for course, rec in courses.items():
                tmap, feet = map_timeline(timelines[course], rec, clf, resolution=0.5, width=200.0, height=200.0,
                                          spatial=beta)  # fmt: skip
                cells[course] = map_accuracy(tmap.layers(), feet, timelines[course])
            operator = [v for k, v in cells.items() if k.startswith("operator")]
            row = {"model": name, "spatial": beta, "operator_mean": float(np.mean(operator)),
                   "operator_range": [min(operator), max(operator)], "mixed": cells["mixed 21"],
                   "cells": cells, "per_sample": per_sample}  # fmt: skip
            rows.append(row)
            print(f"{name}, β = {beta:g}: operator runs {row['operator_mean']:.3f} "
                  f"[{min(operator):.3f}, {max(operator):.3f}], mixed {row['mixed']:.3f}", flush=True)  # fmt: skip
    best = max(rows, key=lambda r: r["operator_mean"])
    out = {"simulated": True, "rule": "best mean map cell accuracy over operator runs 11-16", "best": best,
           "rows": rows, "seconds": time.perf_counter() - started}  # fmt: skip
    with open(args.json, "w") as fh:
        json.dump(out, fh, indent=1)
    print("best:", best["model"], best["spatial"])


if __name__ == "__main__":
    main()
