"""Study, on development seeds only: which robust pipeline for ``benchmark speeds``?

Validation at the one training speed cannot see speed robustness, so the family of the robust pipeline is a
design choice, measured here on development seeds (20-22 by default, never the benchmark's 7-8 or 30-31): the
whole speed benchmark (:func:`proprioterrain.speed_benchmark.run_speed_benchmark`) is run with each candidate as the
only one, and its figures are kept side by side (SIMULATED).

    nice -n 19 .venv/bin/python benchmarks/study_speed_candidates.py --seeds 20,21,22 \
        --json benchmarks/results/speed_candidates.json
"""

from __future__ import annotations

import argparse
import json
import time

from proprioterrain.speed_benchmark import KEYS, Candidate, SpeedPlan, run_speed_benchmark

CANDIDATES = {
    "rich, heading-free": Candidate(None, False, rich=True),
    "k-NN, paper features, heading-free, speed features": Candidate(None, True),
    "k-NN, paper features, heading-free": Candidate(None, False),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="20,21,22")
    parser.add_argument("--json", required=True)
    args = parser.parse_args()
    plan = SpeedPlan(seeds=tuple(int(s) for s in args.seeds.split(",")))
    started = time.perf_counter()
    out = {}
    for name, candidate in CANDIDATES.items():
        res = run_speed_benchmark(plan, log=lambda _: None, pool=[candidate])
        out[name] = {k: res[k] for k in ("robust", "robust_filtered", "operator_patchwork", "lag_s", "flips_per_min")}
        print(name, " / ".join(f"{k} {res['robust'][k]:.3f}" for k in KEYS), flush=True)
    with open(args.json, "w") as fh:
        json.dump({"simulated": True, "seeds": list(plan.seeds), "candidates": out,
                   "seconds": time.perf_counter() - started}, fh, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
