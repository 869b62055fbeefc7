"""Benchmark: ``proprioterrain tune``'s search against scikit-learn ``GridSearchCV``, and the full default grid.

Data: synthetic Spot-like recordings made here (no download): the 144 signals of the Spot interface scheme at
16.7 Hz, five terrains × two recordings × 60 s = 10 minutes. Each signal mixes a trotting gait (terrain-dependent
frequency and amplitude), slow per-recording drift and noise whose level depends on the terrain, so terrains
overlap and adjacent windows are alike (the grouped split is harder than the random one).

1. Against GridSearchCV, in one run, on one grid for both (reduced so that GridSearchCV's time stays bounded; the
   grid is printed). For every window N the very fit/validation windows of ``tune``'s grouped split go to a
   ``PredefinedSplit``; the baseline is ``Pipeline(FCQSelector → StandardScaler → PCA(svd_solver="full") →
   KNeighborsClassifier)``, ``refit=False``, ``n_jobs=2`` (both cores, as ``tune``). Every cell's accuracy must be
   identical and the best configuration the same (ties: shorter window, fewer features, lower variance, smaller
   k, in both). GridSearchCV's time includes computing the windows; ``tune``'s time is the whole search.
2. The full default grid (N 3–30, every K up to 144, variance 0.50–0.99 by 0.01, k 1–15 odd) on the same data:
   ``tune``'s seconds on this machine (target ≤ 60 s on 2 cores).

    .venv/bin/python benchmarks/bench_tune.py                       # both parts (about 4 minutes)
    .venv/bin/python benchmarks/bench_tune.py --skip-full           # GridSearchCV comparison only
    .venv/bin/python benchmarks/bench_tune.py --seconds 20 --windows 4,8 --features 1,3 \\
        --variances 0.6,0.9 --neighbors 1,3 --skip-full --json /tmp/t.json                    # smoke

Exit status 0 when every cell and the best configuration agree (and the full grid met its target), else 1.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from proprioterrain.io import write_json
from proprioterrain.model import candidate_spec
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.tuning import VALIDATION, Grid, split_windows, time_blocks, tune

DEFAULT_JSON = Path(__file__).parent / "results" / "tune.json"
RATE = 16.7
TERRAINS = ("concrete", "grass", "gravel", "sand", "snow")
FULL_GRID_TARGET_S = 60.0

console = Console()


def spot_signal_names() -> list[str]:
    """The 144 signals of the Spot interface naming scheme (see shared notes), in a fixed order."""
    names: list[str] = []
    for leg in ("fl", "fr", "hl", "hr"):
        for dof in ("hx", "hy", "kn"):
            names += [f"joint.{leg}_{dof}.{q}" for q in ("position", "velocity", "acceleration", "load")]
    for leg in ("fl", "fr", "hl", "hr"):
        names += [f"foot.{leg}.position_rt_body.{a}" for a in "xyz"]
        names += [f"foot.{leg}.contact", f"foot.{leg}.ground_mu_est"]
        names += [f"foot.{leg}.slip_distance.{a}" for a in "xyz"] + [f"foot.{leg}.slip_velocity.{a}" for a in "xyz"]
        names += [f"foot.{leg}.contact_normal.{a}" for a in "xyz"]
        names += [f"foot.{leg}.penetration_mean", f"foot.{leg}.penetration_std"]
    for frame in ("odom", "vision"):
        names += [f"body.{frame}.position.{a}" for a in "xyz"] + [f"body.{frame}.orientation.{a}" for a in "xyzw"]
    for frame in ("vel_odom", "vel_vision", "vel_body"):
        names += [f"body.{frame}.{kind}.{a}" for kind in ("linear", "angular") for a in "xyz"]
    return names


def synthetic_spot(seconds_per_recording: float = 60.0, per_terrain: int = 2, seed: int = 0) -> list[Recording]:
    """Terrain-labelled 144-signal recordings (see the module docstring)."""
    rng = np.random.default_rng(seed)
    names = spot_signal_names()
    S = len(names)
    n = round(seconds_per_recording * RATE)
    offset, gain = rng.normal(0, 5, S), rng.lognormal(0, 1, S)
    mix = rng.normal(0, 1, (S, 5)) * (rng.random((S, 5)) < 0.5)
    noise_share = rng.uniform(0.3, 1.5, S)
    style = {
        t: (1.6 + 0.1 * i, 1 + 0.2 * rng.normal(), 1 + 0.3 * rng.normal(), rng.normal(0, 0.15, 5))
        for i, t in enumerate(TERRAINS)
    }
    recs = []
    for r in range(per_terrain):
        for t in TERRAINS:
            freq, amp, rough, lean = style[t]
            time_s = np.arange(n) / RATE
            phase = 2 * np.pi * freq * time_s + rng.uniform(0, 2 * np.pi)
            envelope = amp * (1 + 0.15 * np.cumsum(rng.normal(0, 0.02, n)))
            latent = np.column_stack(
                [
                    envelope * np.sin(phase),
                    envelope * np.cos(phase),
                    np.sin(2 * phase) * amp,
                    np.cumsum(rng.normal(0, 0.03, n)),
                    rng.normal(0, rough, n),
                ]
            )
            latent += lean + rng.normal(0, 0.05, 5)  # a terrain's posture, and this recording's own
            values = offset + gain * (latent @ mix.T + noise_share * rough * rng.normal(0, 1, (n, S)))
            meta = RecordingMeta(source=f"synthetic-{t}-{r}", rate_hz=RATE, speed=1.0)
            recs.append(
                Recording.from_arrays(
                    time_s + 1000.0 * len(recs), values=values, names=names, labels=np.full(n, t), meta=meta
                )
            )
    return recs


def grid_search_cv(recs: list[Recording], grid: Grid, jobs: int) -> tuple[np.ndarray, float, list[int]]:
    """scikit-learn's exhaustive search on tune's grouped split: accuracy (N, K, variance, k) and seconds."""
    from sklearn.decomposition import PCA
    from sklearn.model_selection import GridSearchCV, PredefinedSplit
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from proprioterrain.selection import FCQSelector

    # step names sort as a < c < d, so ParameterGrid runs K slowest and k fastest: the order of tune's arrays
    pipe = Pipeline(
        [
            ("a_fcq", FCQSelector()),
            ("b_scale", StandardScaler()),
            ("c_pca", PCA(svd_solver="full")),
            ("d_knn", KNeighborsClassifier()),
        ]
    )
    params = {
        "a_fcq__n_features": list(grid.features),
        "c_pca__n_components": list(grid.variances),
        "d_knn__n_neighbors": list(grid.neighbors),
    }
    started = time.perf_counter()
    spec = candidate_spec(recs)
    blocks = time_blocks(recs, 5.0, validation=0.2, seed=0)
    out = []
    for N in grid.windows:
        win, sides = split_windows(recs, spec, N, blocks=blocks)
        keep = sides >= 0
        fold = np.where(sides[keep] == VALIDATION, 0, -1)
        search = GridSearchCV(pipe, params, cv=PredefinedSplit(fold), refit=False, n_jobs=jobs, error_score="raise")
        search.fit(win.X[keep], win.labels[keep])
        out.append(
            np.asarray(search.cv_results_["mean_test_score"]).reshape(
                len(grid.features), len(grid.variances), len(grid.neighbors)
            )
        )
    seconds = time.perf_counter() - started
    first = int(np.argmax(np.stack(out)))
    return np.stack(out), seconds, [int(i) for i in np.unravel_index(first, (len(grid.windows), *out[0].shape))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="seconds per recording (10 recordings; 60 = 10 min)")
    ap.add_argument("--windows", default="3,9,27", help="comparison grid: windows (samples)")
    ap.add_argument("--features", default="1,8,22,64,144", help="comparison grid: feature counts")
    ap.add_argument("--variances", default="0.50:0.99:0.01", help="comparison grid: variance thresholds")
    ap.add_argument("--neighbors", default="1:15:2", help="comparison grid: k")
    ap.add_argument("--jobs", type=int, default=2, help="processes for both searches (2)")
    ap.add_argument("--skip-full", action="store_true", help="skip the full default grid")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = ap.parse_args(argv)

    recs = synthetic_spot(args.seconds)
    n_candidates = len(candidate_spec(recs).names)
    minutes = sum(r.duration + 1 / RATE for r in recs) / 60
    console.print(
        f"data: {len(recs)} synthetic recordings, {minutes:.1f} min at {RATE} Hz, "
        f"{recs[0].n_signals} signals → {n_candidates} candidate features",
        highlight=False,
    )
    small = Grid.parse(
        rate_hz=RATE,
        n_candidates=n_candidates,
        windows=args.windows,
        features=args.features,
        variances=args.variances,
        neighbors=args.neighbors,
    )
    console.print(
        f"comparison grid (reduced, the same for both): {small.describe()} = {small.size:,} configurations",
        highlight=False,
    )
    load_before = os.getloadavg()

    ours = tune(recs, small, workers=args.jobs)
    console.print(f"tune: {ours.seconds:.2f} s", highlight=False)
    theirs, sk_seconds, sk_best = grid_search_cv(recs, small, args.jobs)
    console.print(f"GridSearchCV: {sk_seconds:.2f} s", highlight=False)

    diff = np.abs(ours.accuracy - theirs)
    mismatches = int(np.count_nonzero(ours.accuracy != theirs))
    best_ours = list(ours.best_index())
    same_best = best_ours == sk_best
    ratio = sk_seconds / ours.seconds
    console.print(
        f"cells: {theirs.size:,}, differing: {mismatches} (max |diff| {diff.max():.3g}); best configuration "
        f"{'identical' if same_best else 'DIFFERENT'}: {ours.best()}",
        highlight=False,
    )
    console.print(f"[bold]tune is {ratio:.1f}× faster than GridSearchCV[/] on the same grid and split", highlight=False)

    result: dict[str, Any] = {
        "data": {
            "recordings": len(recs),
            "minutes": minutes,
            "rate_hz": RATE,
            "signals": recs[0].n_signals,
            "candidate_features": n_candidates,
            "synthetic": True,
        },
        "comparison": {
            "grid": {
                "windows": list(small.windows),
                "features": list(small.features),
                "variances": list(small.variances),
                "neighbors": list(small.neighbors),
            },
            "configurations": small.size,
            "jobs": args.jobs,
            "tune_seconds": ours.seconds,
            "gridsearchcv_seconds": sk_seconds,
            "ratio": ratio,
            "cells_differing": mismatches,
            "max_abs_difference": float(diff.max()),
            "best_identical": same_best,
            "best": ours.best(),
            "baseline": "GridSearchCV(Pipeline(FCQSelector, StandardScaler, PCA(svd_solver='full'), "
            "KNeighborsClassifier), PredefinedSplit (tune's grouped split), refit=False)",
        },
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
    }
    ok = mismatches == 0 and same_best
    if not args.skip_full:
        full = Grid.parse(rate_hz=RATE, n_candidates=n_candidates)
        console.print(f"full default grid: {full.describe()} = {full.size:,} configurations", highlight=False)
        cpu0 = time.process_time()
        children0 = os.times().children_user + os.times().children_system
        res = tune(recs, full, workers=args.jobs)
        cpu = time.process_time() - cpu0 + os.times().children_user + os.times().children_system - children0
        met = res.seconds <= FULL_GRID_TARGET_S
        console.print(
            f"[bold]full default grid: {res.seconds:.1f} s[/] with {res.workers} processes (CPU {cpu:.0f} s; "
            f"target ≤ {FULL_GRID_TARGET_S:.0f} s: {'met' if met else 'MISSED'}); best {res.best()}",
            highlight=False,
        )
        g_acc = res.best()["accuracy"]
        result["full_grid"] = {
            "configurations": full.size,
            "seconds": res.seconds,
            "cpu_seconds": cpu,
            "workers": res.workers,
            "target_seconds": FULL_GRID_TARGET_S,
            "met": met,
            "best": res.best(),
            "validation_accuracy": g_acc,
        }
        ok = ok and met
    result["machine"]["load_average_before"] = load_before
    result["machine"]["load_average_after"] = os.getloadavg()
    write_json(result, args.json)
    console.print(f"results written to {args.json}", highlight=False)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
