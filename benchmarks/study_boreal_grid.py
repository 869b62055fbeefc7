"""Study, on inner validation only: where should the rich heads' grid reach on BorealTC?

For each outer fold asked for, of the published protocol (5 s partitions) or ``--protocol runs`` (whole runs),
only its training side is read, split into the benchmark's 3 stratified group folds (the nested search's own
folds); the test fold is never read. Each grid is scored by :func:`proprioterrain.tuning.search_heads` (FCQ K, SVM,
LightGBM and their best ``ens`` pair per K) on the 250 rich candidates, accuracy pooled over the 3 folds:

- ``previous``: the grid before this study, K ∈ {60, 125, 250}, C ∈ {1, 3}, γ ∈ {0.25, 0.5}/K, 15 leaves;
- ``wide``: its edges pushed out, K = 30 too, C = 0.3 too, γ = 0.125/K too, 7 leaves too;
- ``leaves``: the trees alone at 3, 5 and 7 leaves;
- ``current``: :data:`proprioterrain.tuning.DEFAULT_HEAD_GRID`.

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/study_boreal_grid.py \
        --runs published:0,1 runs:0,1,2 --json benchmarks/results/borealtc-grid.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

from proprioterrain.borealtc import (
    BenchmarkPlan,
    _balanced_strides,
    _group_folds,
    _setup,
    _take,
    _windowed,
    load_borealtc,
)
from proprioterrain.tuning import DEFAULT_HEAD_GRID, search_heads

TREES = {"learning_rate": (0.1,), "n_rounds": (600,)}
GRIDS: dict[str, dict[str, Any]] = {
    "previous": {"features": (60, 125, 250), "svm": {"C": (1.0, 3.0), "gamma": (0.25, 0.5)},
                 "gbt": {**TREES, "num_leaves": (15,)}},
    "wide": {"features": (30, 60, 125, 250), "svm": {"C": (0.3, 1.0, 3.0), "gamma": (0.125, 0.25, 0.5)},
             "gbt": {**TREES, "num_leaves": (7, 15)}},
    "leaves": {"features": (60, 125, 250), "svm": {"C": (1.0,), "gamma": (0.25,)},
               "gbt": {**TREES, "num_leaves": (3, 5, 7)}},
    "current": DEFAULT_HEAD_GRID,
}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/borealtc")
    ap.add_argument("--runs", nargs="+", default=["published:0,1", "runs:0,1,2"], help="PROTOCOL:FOLD,FOLD …")
    ap.add_argument("--grids", default="previous,wide,leaves", help=f"comma-separated among {', '.join(GRIDS)}")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    data = load_borealtc(args.data)
    out: dict[str, Any] = {"load_average": os.getloadavg(), "grids": {g: GRIDS[g] for g in args.grids.split(",")},
                           "results": []}  # fmt: skip
    for item in args.runs:
        protocol, _, folds = item.partition(":")
        setup = _setup(data, BenchmarkPlan(pipelines=("rich",), protocol=protocol))
        parts = _windowed(setup, protocol)
        for fold in (int(f) for f in folds.split(",")):
            tr, _ = setup.outer[fold]  # the training side only; the test side is never used
            train = _take(parts, tr, _balanced_strides(parts, tr, setup.stride))
            masks = _group_folds(train, 21)
            splits = [(train.X[m], train.labels[m], train.X[~m], train.labels[~m]) for m in masks]
            for name in args.grids.split(","):
                t0 = time.process_time()
                heads = ("gbt",) if name == "leaves" else ("svm", "gbt", "ens")
                found = search_heads(splits, names=list(train.names), classifiers=heads, grid=GRIDS[name])
                best = found.best()
                print(
                    f"{protocol} fold {fold} {name}: pooled best {best['validation_accuracy']:.4f} "
                    f"({best['classifier']}, K {best['n_features']}, C {best.get('C')}, γ {best.get('gamma')}/K, "
                    f"{best.get('num_leaves')} leaves)"
                )
                out["results"].append({"protocol": protocol, "fold": fold, "grid": name, "best": best,
                                       "rows": found.rows, "cpu_s": time.process_time() - t0})  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
