"""Benchmark: latency of the rich pipeline (rich families → FCQ → standardise → RBF-SVM, calibrated), one thread.

Two measurements in one run, each against the same fitted pipeline through scikit-learn:

1. **per window** (BorealTC's shape: 10 signals, 1.7 s at 100 Hz = 170 samples): the window's features
   (:func:`window_features` of the model's spec) plus :meth:`TerrainModel.predict_proba` (NumPy one-vs-one RBF
   decision, temperature softmax) — median, goal ≤ 1 ms; beside it the same features plus
   ``Pipeline([StandardScaler, SVC]).predict`` holding the same support vectors;
2. **streaming** on a 144-signal Spot-like model (N = 28, 1.7 s at 16.7 Hz): p99 of
   :meth:`StreamingClassifier.update_array` per sample, goal ≤ 1 ms; and the ratio to scikit-learn's
   ``predict`` on one window's feature row.

Both sides must give the same labels (exit status 1 otherwise). The machine is shared: the load average is
recorded, and CPU time of the thread is reported beside wall time.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/bench_rich.py
    .venv/bin/python benchmarks/bench_rich.py --train-windows 300 --samples 200 --json /tmp/r.json  # smoke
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
import sklearn
from numpy.typing import NDArray
from rich.console import Console
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC
from threadpoolctl import threadpool_limits

from proprioterrain.features import window_features
from proprioterrain.io import write_json
from proprioterrain.model import TerrainModel, train
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.streaming import StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "rich.json"
TERRAINS = ("concrete", "grass", "rocks", "snow", "ice")
BOREAL = ["imu.wx", "imu.wy", "imu.wz", "imu.ax", "imu.ay", "imu.az", "pro.curL", "pro.curR", "pro.velL", "pro.velR"]
SPOT = [
    *[f"joint.{leg}_{dof}.{kind}" for leg in ("fl", "fr", "hl", "hr") for dof in ("hx", "hy", "kn")
      for kind in ("position", "velocity", "acceleration", "load")],
    *[f"foot.{leg}.{kind}" for leg in ("fl", "fr", "hl", "hr")
      for kind in ("penetration_mean", "penetration_std", "contact", "force_x", "force_y", "force_z")],
    *[f"body.{frame}.{part}.{axis}" for frame in ("vel_odom", "vel_vision", "acc_odom", "odom", "vision")
      for part in ("linear", "angular") for axis in ("x", "y", "z")],
    *[f"imu.{kind}.{axis}" for kind in ("gyro", "accel", "mag") for axis in ("x", "y", "z")],
    *[f"power.{kind}" for kind in ("current", "voltage", "battery")],
    *[f"arm.{i}" for i in range(30)],
]  # fmt: skip
GOAL_US = 1000.0


def make_recording(names: list[str], n: int, rate: float, seed: int) -> Recording:
    """Terrain segments; every signal mixes latent vibrations whose strength and spectrum depend on the terrain."""
    rng, style = np.random.default_rng(seed), np.random.default_rng(12345)
    s, k = len(names), len(TERRAINS)
    mixing = style.normal(0, 1, (4, s))
    level, freq = style.normal(0, 0.3, (k, s)), style.uniform(0.02, 0.4, k)
    terrain = np.repeat(rng.integers(k, size=n // 300 + 1), 300)[:n]
    t = np.arange(n) / rate
    latent = rng.normal(size=(n, 4)) * (0.5 + terrain[:, None] / k)
    latent[:, 0] += np.sin(2 * np.pi * freq[terrain] * rate * t)
    values = level[terrain] + latent @ mixing + 0.2 * rng.normal(size=(n, s))
    meta = RecordingMeta(source=f"bench-rich-{seed}", rate_hz=rate)
    return Recording.from_arrays(t, values=values, names=names, labels=np.asarray(TERRAINS)[terrain], meta=meta)


def sklearn_pipeline(model: TerrainModel) -> Pipeline:
    """StandardScaler → SVC holding the model's scaler and support vectors (log columns are given to it)."""
    assert model.head is not None and hasattr(model.head, "support_vectors")
    rows = model.standardise(model.train_features)
    svc = SVC(C=float(model.params["C"]), gamma=float(model.head.gamma), decision_function_shape="ovr", break_ties=True)
    svc.fit(rows, np.asarray(model.classes)[model.train_labels])  # same data, same libsvm: same support vectors
    scaler = StandardScaler()
    scaler.mean_, scaler.scale_, scaler.var_ = model.scale_mean, model.scale_std, model.scale_std**2
    scaler.n_features_in_, scaler.n_samples_seen_ = len(model.features), int(model.train_features.shape[0])
    return Pipeline([("scale", scaler), ("svm", svc)])


def summary(ns: NDArray[np.int64]) -> dict[str, float | int]:
    us = ns / 1000.0
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def fit(names: list[str], rate: float, window: int, train_windows: int, features: int, seed: int) -> TerrainModel:
    rec = make_recording(names, train_windows * window, rate, seed)
    return train(
        [rec],
        window=window,
        n_features=features,
        variance=0.99,
        families="rich",
        classifier="svm",
        classifier_params={"C": 10.0, "gamma": 0.25},
    )


def per_window(model: TerrainModel, rec: Recording, n: int) -> dict[str, Any]:
    """Features + classification of one window, ours against the sklearn pipeline's ``predict``."""
    pipe = sklearn_pipeline(model)
    spec, N = model.spec, model.window
    ours_ns, theirs_ns, cpu_ns = (np.empty(n, dtype=np.int64) for _ in range(3))
    same = 0
    for i in range(n):
        piece = rec.slice(i * 7, i * 7 + N)
        start, cpu = time.perf_counter_ns(), time.thread_time_ns()
        X = window_features(piece, spec, N).columns(model.features)
        proba = model.predict_proba(X)
        ours_ns[i], cpu_ns[i] = time.perf_counter_ns() - start, time.thread_time_ns() - cpu
        start = time.perf_counter_ns()
        Xs = window_features(piece, spec, N).columns(model.features)
        label = pipe.predict(model.prepare(Xs))[0]
        theirs_ns[i] = time.perf_counter_ns() - start
        same += int(model.classes[int(proba.argmax())] == label)
    ours, theirs = summary(ours_ns), summary(theirs_ns)
    return {
        "ours": ours,
        "ours_cpu": summary(cpu_ns),
        "sklearn": theirs,
        "ratio_p50": theirs["p50_us"] / ours["p50_us"],
        "agreement": same / n,
    }


def streaming(model: TerrainModel, rec: Recording, n_sklearn: int) -> dict[str, Any]:
    clf = StreamingClassifier(model, unknown_threshold=None)
    values = np.ascontiguousarray(rec.values[:, rec.index_of(clf.signals)])
    stamps = rec.time.tolist()
    times = np.empty(len(values), dtype=np.int64)
    labels: list[str] = []
    for i in range(len(values)):
        start = time.perf_counter_ns()
        pred = clf.update_array(stamps[i], values[i])
        times[i] = time.perf_counter_ns() - start
        if pred is not None:
            labels.append(pred.knn_label)
    ours = summary(times[model.window - 1 :])
    pipe = sklearn_pipeline(model)
    win = model.windows(rec.slice(0, n_sklearn + model.window - 1), stride=1)
    X = model.prepare(win.columns(model.features))
    sk_ns = np.empty(len(X), dtype=np.int64)
    theirs: list[str] = []
    for i in range(len(X)):
        start = time.perf_counter_ns()
        theirs.append(str(pipe.predict(X[i : i + 1])[0]))
        sk_ns[i] = time.perf_counter_ns() - start
    sk = summary(sk_ns)
    agree = float(np.mean(np.asarray(labels[: len(theirs)]) == np.asarray(theirs)))
    return {"ours": ours, "sklearn_predict": sk, "ratio_p99": sk["p99_us"] / ours["p99_us"], "agreement": agree}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train-windows", type=int, default=3000, help="training windows per model (3,000)")
    parser.add_argument("--features", type=int, default=60, help="FCQ K (60)")
    parser.add_argument("--windows", type=int, default=500, help="single windows timed (500)")
    parser.add_argument("--samples", type=int, default=5000, help="streamed samples timed (5,000)")
    parser.add_argument("--sklearn-samples", type=int, default=500, help="sklearn predictions timed (500)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    console = Console(soft_wrap=True)
    load_before = os.getloadavg()
    with threadpool_limits(limits=1):
        boreal = fit(BOREAL, 100.0, 170, args.train_windows, args.features, args.seed)
        window = per_window(boreal, make_recording(BOREAL, args.windows * 7 + 170, 100.0, args.seed + 1), args.windows)
        spot = fit(SPOT, 16.7, 28, args.train_windows, args.features, args.seed)
        stream = streaming(spot, make_recording(SPOT, args.samples, 16.7, args.seed + 1), args.sklearn_samples)
    load_after = os.getloadavg()
    goals = {
        "per window median ≤ 1 ms": window["ours"]["p50_us"] <= GOAL_US,
        "streaming p99 ≤ 1 ms (144 signals)": stream["ours"]["p99_us"] <= GOAL_US,
    }
    console.print(
        f"per window (10 signals, N 170, K {len(boreal.features)}, {boreal.head.support_vectors.shape[0]} SVs): "  # type: ignore[union-attr]
        f"ours p50 {window['ours']['p50_us']:.0f} µs (CPU {window['ours_cpu']['p50_us']:.0f}), sklearn "
        f"{window['sklearn']['p50_us']:.0f} µs, ratio {window['ratio_p50']:.1f}×, agree {window['agreement']:.1%}",
        highlight=False,
    )
    console.print(
        f"streaming ({len(SPOT)}-signal model, {len(spot.signals)} read, N 28): p50 {stream['ours']['p50_us']:.0f} µs, "
        f"p99 {stream['ours']['p99_us']:.0f} µs; sklearn predict p99 {stream['sklearn_predict']['p99_us']:.0f} µs, "
        f"ratio {stream['ratio_p99']:.1f}×, agree {stream['agreement']:.1%}; load {load_before[0]:.1f} → "
        f"{load_after[0]:.1f}",
        highlight=False,
    )
    for goal, met in goals.items():
        console.print(f"goal {goal}: {'[green]met[/]' if met else '[red]not met[/]'}")
    result = {
        "benchmark": "rich",
        "config": vars(args) | {"json": str(args.json)},
        "per_window": window,
        "streaming": stream,
        "spot_signals": len(SPOT),
        "goals": goals,
        "load_average": {"before": load_before, "after": load_after},
        "platform": {"python": sys.version.split()[0], "machine": platform.machine(), "sklearn": sklearn.__version__},
    }
    write_json(result, args.json)
    ok = window["agreement"] == 1.0 and stream["agreement"] == 1.0
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
