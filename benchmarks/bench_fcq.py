"""Benchmark: our FCQ mRMR (``proprioterrain.selection.FCQSelector``) against ``mrmr_selection.mrmr_classif``.

Spot-sized synthetic windows (default 20,000 windows x 250 candidate features, 3 classes, K = 22) with
correlated structure: class-dependent latent factors mixed sparsely into the features, half of them squared
(energy-like, skewed), each with its own offset and scale. Both selectors run in this one invocation on the
same data; the rankings must be identical. ``mrmr`` runs in a subprocess because importing it installs a
global ``warnings.filterwarnings("ignore")``; its time is measured inside that process, around the
``mrmr_classif`` call only. Ours is timed before and after every mrmr run (the machine is shared; the
median over all its fits is reported). Ours always uses one BLAS thread; so does mrmr with ``n_jobs=1``.

    .venv/bin/python benchmarks/bench_fcq.py                      # full size, mrmr with n_jobs=1
    .venv/bin/python benchmarks/bench_fcq.py --mrmr-jobs 1 -1     # also mrmr's default n_jobs=-1
    .venv/bin/python benchmarks/bench_fcq.py --windows 300 --features 20 --json /tmp/fcq.json   # smoke

Exit status 0 when every mrmr ranking equals ours, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console

from proprioterrain.io import write_json
from proprioterrain.selection import FCQSelector

DEFAULT_JSON = Path(__file__).parent / "results" / "fcq.json"

_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

# Runs in a fresh interpreter: reads the arrays, times mrmr_classif alone, prints the ranking as JSON.
_MRMR_SCRIPT = """
import json, sys, time
import numpy as np, pandas as pd
import mrmr
data = np.load(sys.argv[1])
X = pd.DataFrame(data["X"], columns=[f"f{i}" for i in range(data["X"].shape[1])])
y = pd.Series(data["y"], index=X.index)
k, n_jobs, repeats = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
times = []
for _ in range(repeats):
    start = time.perf_counter()
    selected = mrmr.mrmr_classif(X=X, y=y, K=k, n_jobs=n_jobs, show_progress=False)
    times.append(time.perf_counter() - start)
print(json.dumps({"ranking": [int(c[1:]) for c in selected], "seconds": times, "version": mrmr.__version__}))
"""


def make_windows(
    n_windows: int, n_features: int, n_classes: int, seed: int
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Synthetic feature windows with class signal, shared latent factors (correlated columns) and noise."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, n_classes, n_windows)
    n_latent = max(4, n_features // 10)
    latent = rng.normal(scale=0.6, size=(n_classes, n_latent))[y] + rng.normal(size=(n_windows, n_latent))
    mixing = rng.normal(size=(n_latent, n_features)) * (rng.random((n_latent, n_features)) < 0.25)
    noise = rng.normal(size=(n_windows, n_features)) * rng.uniform(0.3, 2.0, n_features)
    X = latent @ mixing + noise
    X[:, : n_features // 2] **= 2
    X = X * rng.uniform(0.01, 100.0, n_features) + rng.normal(scale=10.0, size=n_features)
    return X, y


def time_ours(X: NDArray[np.float64], y: NDArray[np.int64], k: int, repeats: int) -> tuple[list[int], list[float]]:
    """Fit ``FCQSelector`` ``repeats`` times; the ranking and each wall time in seconds."""
    times = []
    selector = FCQSelector(n_features=k)
    for _ in range(repeats):
        start = time.perf_counter()
        selector.fit(X, y)
        times.append(time.perf_counter() - start)
    return [int(i) for i in selector.ranking_], times


def time_mrmr(data_path: Path, k: int, n_jobs: int, repeats: int) -> dict[str, Any]:
    """Run ``mrmr_classif`` in a subprocess; its ranking (column indices) and wall times.

    With ``n_jobs=1`` the subprocess gets one BLAS/OpenMP thread, as ours uses: that is mrmr's fastest and
    steadiest setting on a shared machine (unlimited, it measured 9.4 s instead of 2.4 s under load).
    Other ``n_jobs`` run with the environment as it is (joblib limits its workers' threads itself).
    """
    cmd = [sys.executable, "-c", _MRMR_SCRIPT, str(data_path), str(k), str(n_jobs), str(repeats)]
    env = dict(os.environ)
    if n_jobs == 1:
        env.update({name: "1" for name in _THREAD_VARIABLES})
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if done.returncode != 0:
        raise SystemExit(f"mrmr subprocess failed: {done.stderr.strip().splitlines()[-1:]}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--windows", type=int, default=20_000, help="number of windows (rows)")
    parser.add_argument("--features", type=int, default=250, help="number of candidate features (columns)")
    parser.add_argument("--classes", type=int, default=3)
    parser.add_argument("--k", type=int, default=22, help="features to select")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=7, help="fits of ours per round (median over all reported)")
    parser.add_argument("--mrmr-repeats", type=int, default=1, help="fits of mrmr per n_jobs value")
    parser.add_argument("--mrmr-jobs", type=int, nargs="+", default=[1], help="mrmr n_jobs values to time")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"results file (default {DEFAULT_JSON})")
    args = parser.parse_args(argv)
    console = Console()

    X, y = make_windows(args.windows, args.features, args.classes, args.seed)
    with console.status("FCQSelector..."):
        ours_ranking, ours_times = time_ours(X, y, args.k, args.repeats)
    console.print(f"ours  FCQSelector: median {statistics.median(ours_times) * 1e3:.1f} ms over {args.repeats} fits")

    mrmr_runs = []
    with tempfile.TemporaryDirectory() as tmp:
        data_path = Path(tmp) / "windows.npz"
        np.savez(data_path, X=X, y=y)
        for n_jobs in args.mrmr_jobs:
            with console.status(f"mrmr_classif n_jobs={n_jobs}..."):
                mrmr = time_mrmr(data_path, args.k, n_jobs, args.mrmr_repeats)
            mrmr_runs.append((n_jobs, mrmr))
            console.print(f"mrmr  n_jobs={n_jobs}: median {statistics.median(mrmr['seconds']):.2f} s")
            # Ours again after each mrmr run, so both see the same (shared, varying) machine load.
            with console.status("FCQSelector..."):
                ours_times += time_ours(X, y, args.k, args.repeats)[1]
    ours_s = statistics.median(ours_times)
    console.print(f"ours  FCQSelector: median {ours_s * 1e3:.1f} ms over all {len(ours_times)} fits")

    runs = []
    mrmr_version = None
    for n_jobs, mrmr in mrmr_runs:
        mrmr_s, mrmr_version = statistics.median(mrmr["seconds"]), mrmr["version"]
        same = mrmr["ranking"] == ours_ranking
        runs.append(
            {
                "n_jobs": n_jobs,
                "blas_threads": 1 if n_jobs == 1 else "default",
                "seconds": mrmr["seconds"],
                "median_s": mrmr_s,
                "speedup": mrmr_s / ours_s,
                "ranking": mrmr["ranking"],
                "identical_ranking": same,
            }
        )
        console.print(
            f"mrmr n_jobs={n_jobs} / ours: {mrmr_s / ours_s:.0f}x  ranking {'identical' if same else 'DIFFERENT'}"
        )
        if not same:
            console.print(f"  ours {ours_ranking}\n  mrmr {mrmr['ranking']}")

    results = {
        "benchmark": "fcq",
        "data": {
            "windows": args.windows,
            "features": args.features,
            "classes": args.classes,
            "k": args.k,
            "seed": args.seed,
        },
        "ours": {"seconds": ours_times, "median_s": ours_s, "ranking": ours_ranking},
        "mrmr": runs,
        "mrmr_version": mrmr_version,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    write_json(results, args.json)
    console.print(f"wrote {args.json}")
    return 0 if all(run["identical_ranking"] for run in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
