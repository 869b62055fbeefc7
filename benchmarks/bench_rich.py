"""Benchmark: latency of the rich pipelines (rich families → FCQ → standardise → RBF-SVM or LightGBM, calibrated),
one thread, each against the same fitted pipeline through scikit-learn's ``predict`` in the same run.

1. **per window** (BorealTC's shape: 10 signals, 1.7 s at 100 Hz = 170 samples), for the SVM and the LightGBM
   head: ours = the model's :class:`FeaturePlan` (only the selected columns) on the raw window plus
   :meth:`TerrainModel.predict_proba`; baseline = every candidate family on every signal the model reads (the
   full computation, then the selected columns) plus ``Pipeline([log, StandardScaler, SVC | LGBMClassifier])
   .predict``, the estimator refitted on the same rows (same support vectors, same trees; labels must agree);
   for the ``ens`` head (``--heads ens``) both, averaged at the model's temperatures (:class:`SoftVote`).
   Also timed: ours through :func:`window_features` (the offline path, with its recording bookkeeping).
   Goal: median ≤ 1 ms.
2. **streaming** on a 144-signal Spot-like model (N = 28, 1.7 s at 16.7 Hz), both heads: p99 of
   :meth:`StreamingClassifier.update_array` per sample, goal ≤ 1 ms; baseline: the window's full features plus
   the scikit-learn pipeline's ``predict`` (and ``predict`` alone).
3. **spectrum per sample**: the rFFT of the window (what the plan does) against a sliding DFT update, at N = 9,
   17, 28, 50 over 40 signals.

Every call is timed on both clocks, wall (``perf_counter_ns``) and CPU time of the thread (``thread_time_ns``):
the machine is shared, so under load the CPU figures are the ones that say what the code costs; the load average
is recorded. Exit status 1 when ours and the baseline disagree on a label.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/bench_rich.py [--heads svm,gbt,ens] [--features K]
    .venv/bin/python benchmarks/bench_rich.py --train-windows 300 --windows 50 --samples 200 \
        --sklearn-samples 50 --json /tmp/r.json  # smoke
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
from numpy.typing import NDArray
from rich.console import Console
from scipy.special import softmax
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer, StandardScaler
from sklearn.svm import SVC
from threadpoolctl import threadpool_limits

from proprioterrain.classifiers import SEED
from proprioterrain.features import FeaturePlan, FeatureSpec, families_spec, window_features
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


class SoftVote(ClassifierMixin, BaseEstimator):  # type: ignore[misc]
    """The ``ens`` head through scikit-learn: the ``SVC``'s one-vs-rest decision and the LightGBM classifier's raw
    margins, each through a softmax at the model's own temperature, averaged (labels only)."""

    def __init__(self, svc: Any, trees: Any, svm_temperature: float, gbt_temperature: float) -> None:
        self.svc, self.trees = svc, trees
        self.svm_temperature, self.gbt_temperature = svm_temperature, gbt_temperature

    def fit(self, X: Any, y: Any) -> SoftVote:
        self.svc.fit(X, y)
        self.trees.fit(X, y)
        self.classes_ = self.svc.classes_
        return self

    def predict(self, X: Any) -> NDArray[Any]:
        p = softmax(self.svc.decision_function(X) / self.svm_temperature, axis=1) + softmax(
            self.trees.predict(X, raw_score=True) / self.gbt_temperature, axis=1
        )
        return np.asarray(self.classes_[p.argmax(axis=1)])


def _sklearn_svc(model: TerrainModel) -> SVC:
    head: Any = model.head.svm if model.classifier == "ens" else model.head  # type: ignore[union-attr]
    return SVC(C=float(model.params["C"]), gamma=float(head.gamma), decision_function_shape="ovr", break_ties=True)


def _sklearn_trees(model: TerrainModel) -> Any:
    from lightgbm import LGBMClassifier

    p = model.params
    return LGBMClassifier(
        objective="multiclass", learning_rate=float(p["learning_rate"]), num_leaves=int(p["num_leaves"]),
        n_estimators=int(p["rounds_used"]), min_child_samples=20, colsample_bytree=0.8, subsample=0.8,
        subsample_freq=1, reg_lambda=1.0, n_jobs=1, random_state=SEED, deterministic=True, force_row_wise=True,
        verbose=-1,
    )  # fmt: skip


def sklearn_pipeline(model: TerrainModel) -> Pipeline:
    """log10 of the energy-like columns → StandardScaler → ``SVC`` or ``LGBMClassifier``, the estimator refitted on
    the model's own standardised training rows (same data, same library: same support vectors, same trees)."""
    rows = model.standardise(model.train_features)
    y = np.asarray(model.classes)[model.train_labels]
    estimator: Any
    if model.classifier == "ens":
        head: Any = model.head
        estimator = SoftVote(_sklearn_svc(model), _sklearn_trees(model), head.svm_temperature, head.gbt_temperature)
        estimator.fit(rows, y)
    else:
        estimator = (_sklearn_svc(model) if model.classifier == "svm" else _sklearn_trees(model)).fit(rows, y)
    scaler = StandardScaler()
    scaler.mean_, scaler.scale_, scaler.var_ = model.scale_mean, model.scale_std, model.scale_std**2
    scaler.n_features_in_, scaler.n_samples_seen_ = len(model.features), int(model.train_features.shape[0])
    return Pipeline([("log", FunctionTransformer(model.prepare)), ("scale", scaler), ("head", estimator)])


def summary(ns: NDArray[np.int64]) -> dict[str, float | int]:
    us = ns / 1000.0
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


PASSES = 3


class Timer:
    """Wall and thread-CPU nanoseconds of each timed call, over :data:`PASSES` identical passes.

    ``wall``/``cpu`` are the first pass, as measured; ``cpu_best`` is each call's least CPU time over the passes
    (``timeit``'s rule): on a shared machine a call the scheduler preempted resumes with cold caches and costs
    several times more CPU, so the best of three is what the code costs, call by call (the slow calls of the
    code itself, such as the periodic exact recomputation, are slow in every pass and stay in it).
    """

    def __init__(self, n: int) -> None:
        self.wall = np.zeros(n, dtype=np.int64)
        self.cpu = np.zeros(n, dtype=np.int64)
        self.cpu_best = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
        self.first = True

    def time(self, i: int, call: Callable[..., Any], *args: Any) -> Any:
        w, c = time.perf_counter_ns(), time.thread_time_ns()
        out = call(*args)
        cpu, wall = time.thread_time_ns() - c, time.perf_counter_ns() - w
        if self.first:
            self.cpu[i], self.wall[i] = cpu, wall
        self.cpu_best[i] = min(self.cpu_best[i], cpu)
        return out

    def report(self, skip: int = 0) -> dict[str, Any]:
        return {
            "wall": summary(self.wall[skip:]),
            "cpu": summary(self.cpu[skip:]),
            f"cpu_best_of_{PASSES}": summary(self.cpu_best[skip:]),
        }


def fit(
    names: list[str],
    rate: float,
    window: int,
    train_windows: int,
    features: int,
    seed: int,
    classifier: str,
    leaves: int = 15,
) -> TerrainModel:
    rec = make_recording(names, train_windows * window, rate, seed)
    trees = {"n_rounds": 600, "num_leaves": leaves}
    params = (
        {"svm": {"C": 10.0, "gamma": 0.25}, "gbt": trees}[classifier]
        if classifier != "ens"
        else {"C": 10.0, "gamma": 0.25, **trees}
    )
    return train(
        [rec],
        window=window,
        n_features=features,
        variance=0.99,
        families="rich",
        classifier=classifier,
        classifier_params=params,
    )


def plan_then_head(model: TerrainModel, plan: FeaturePlan, raw: NDArray[np.float64]) -> NDArray[np.float64]:
    return model.predict_proba(plan.window(raw)[None])


def offline_then_head(model: TerrainModel, piece: Recording) -> NDArray[np.float64]:
    return model.predict_proba(window_features(piece, model.spec, model.window).columns(model.features))


def full_then_sklearn(pipe: Pipeline, model: TerrainModel, full: FeatureSpec, piece: Recording) -> Any:
    """The baseline: every candidate family on every signal, the model's columns, the scikit-learn pipeline."""
    return pipe.predict(window_features(piece, full, model.window).columns(model.features))[0]


def per_window(model: TerrainModel, rec: Recording, n: int) -> dict[str, Any]:
    """Features + classification of one window: ours (the plan) against the full features + sklearn ``predict``."""
    pipe = sklearn_pipeline(model)
    N = model.window
    plan = FeaturePlan.of(model.features)
    cols = rec.index_of(plan.signals)
    full = families_spec(model.signals, "rich")  # every candidate family on the signals the model reads
    timers = ours, offline, theirs = Timer(n), Timer(n), Timer(n)
    same = 0
    for step in range(PASSES):
        for i in range(n):
            a = i * 7
            raw = rec.values[a : a + N]
            proba = ours.time(i, plan_then_head, model, plan, raw[:, cols])
            piece = rec.slice(a, a + N)
            offline.time(i, offline_then_head, model, piece)
            label = theirs.time(i, full_then_sklearn, pipe, model, full, piece)
            same += int(model.classes[int(proba.argmax())] == label) if step == 0 else 0
        for timer in timers:
            timer.first = False
    out: dict[str, Any] = {"ours": ours.report(), "ours_window_features": offline.report(), "sklearn": theirs.report()}
    out["ratio_p50_cpu"] = out["sklearn"]["cpu"]["p50_us"] / out["ours"]["cpu"]["p50_us"]
    best = f"cpu_best_of_{PASSES}"
    out["ratio_p50_cpu_best"] = out["sklearn"][best]["p50_us"] / out["ours"][best]["p50_us"]
    out["ratio_p50_wall"] = out["sklearn"]["wall"]["p50_us"] / out["ours"]["wall"]["p50_us"]
    out["agreement"] = same / n
    out["features_selected"], out["features_full"] = len(model.features), len(full.names)
    return out


def streaming(model: TerrainModel, rec: Recording, n_sklearn: int) -> dict[str, Any]:
    """p99 per sample of the streaming classifier; sklearn: the window's full features + ``predict``."""
    clf = StreamingClassifier(model, unknown_threshold=None)
    values = np.ascontiguousarray(rec.values[:, rec.index_of(clf.signals)])
    stamps = rec.time.tolist()
    ours = Timer(len(values))
    labels: list[str] = []
    for _ in range(PASSES):  # reset: every pass sees the same stream from an empty buffer
        clf.reset()
        for i in range(len(values)):
            pred = ours.time(i, clf.update_array, stamps[i], values[i])
            if pred is not None and ours.first:
                labels.append(pred.knn_label)
        ours.first = False
    pipe = sklearn_pipeline(model)
    full = families_spec(model.signals, "rich")
    N = model.window
    theirs, predict_only = Timer(n_sklearn), Timer(n_sklearn)
    agree = 0
    for _ in range(PASSES):
        for i in range(n_sklearn):
            piece = rec.slice(i, i + N)
            label = theirs.time(i, full_then_sklearn, pipe, model, full, piece)
            predict_only.time(i, pipe.predict, window_features(piece, model.spec, N).columns(model.features))
            agree += int(labels[i] == label) if theirs.first else 0
        theirs.first = predict_only.first = False
    out: dict[str, Any] = {
        "ours": ours.report(skip=N - 1),
        "sklearn_features_predict": theirs.report(),
        "sklearn_predict_only": predict_only.report(),
    }
    for clock in ("wall", "cpu", f"cpu_best_of_{PASSES}"):
        out[f"ratio_p99_{clock}"] = out["sklearn_features_predict"][clock]["p99_us"] / out["ours"][clock]["p99_us"]
    out["agreement"] = agree / n_sklearn
    out["signals_read"], out["features_selected"] = len(model.signals), len(model.features)
    out["kinds_selected"] = len({f.partition(":")[0] for f in model.features})
    return out


def size(model: TerrainModel) -> dict[str, Any]:
    """What the head holds: support vectors, or the trees' rounds (early-stopped on an inner split; one recording
    of near-duplicate windows rarely stops early, so these trees are many more than on real data)."""
    if model.classifier == "svm":
        return {"support_vectors": int(model.head.support_vectors.shape[0])}  # type: ignore[union-attr]
    return {
        "rounds_used": int(model.params["rounds_used"]),
        "trees": int(model.params["rounds_used"]) * len(model.classes),
    }


def spectrum(n_signals: int, repeats: int) -> dict[str, Any]:
    """CPU µs per sample: rFFT of the window's deviations against a sliding DFT update ``(X + new − old)·w``."""
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    for n in (9, 17, 28, 50):
        x = rng.normal(size=(1, n_signals, n))
        new, old = rng.normal(size=n_signals), rng.normal(size=n_signals)
        spec = np.fft.rfft(x[0], axis=-1)
        twiddle = np.exp(2j * np.pi * np.arange(n // 2 + 1) / n)

        row = {}
        start = time.thread_time_ns()
        for _ in range(repeats):
            dev = x - x.mean(axis=-1)[..., None]
            s = np.fft.rfft(dev, axis=-1)
            _ = s.real**2 + s.imag**2
        row["rfft_us"] = (time.thread_time_ns() - start) / repeats / 1000.0
        start = time.thread_time_ns()
        for _ in range(repeats):
            spec += (new - old)[:, None]
            spec *= twiddle
            _ = spec.real**2 + spec.imag**2
        row["sliding_dft_us"] = (time.thread_time_ns() - start) / repeats / 1000.0
        out[str(n)] = row
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train-windows", type=int, default=3000, help="training windows per model (3,000)")
    parser.add_argument("--features", type=int, default=60, help="FCQ K (60)")
    parser.add_argument("--windows", type=int, default=500, help="single windows timed (500)")
    parser.add_argument("--samples", type=int, default=5000, help="streamed samples timed (5,000)")
    parser.add_argument("--sklearn-samples", type=int, default=500, help="sklearn predictions timed (500)")
    parser.add_argument("--heads", default="svm,gbt", help="heads timed (svm,gbt; also ens)")
    parser.add_argument("--leaves", type=int, default=15, help="LightGBM leaves per tree (15)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    console = Console(soft_wrap=True)
    load_before = os.getloadavg()
    heads = [h.strip() for h in args.heads.split(",") if h.strip()]
    results: dict[str, Any] = {}
    goals: dict[str, bool] = {}
    ok = True
    with threadpool_limits(limits=1):
        boreal_rec = make_recording(BOREAL, args.windows * 7 + 170, 100.0, args.seed + 1)
        spot_rec = make_recording(SPOT, max(args.samples, args.sklearn_samples + 28), 16.7, args.seed + 1)
        for head in heads:
            boreal = fit(BOREAL, 100.0, 170, args.train_windows, args.features, args.seed, head, args.leaves)
            window = per_window(boreal, boreal_rec, args.windows)
            spot = fit(SPOT, 16.7, 28, args.train_windows, args.features, args.seed, head, args.leaves)
            stream = streaming(spot, spot_rec, args.sklearn_samples)
            results[head] = {
                "per_window": window,
                "streaming": stream,
                "models": {"boreal": size(boreal), "spot": size(spot)},
            }
            ok &= window["agreement"] == 1.0 and stream["agreement"] == 1.0
            w, s = window["ours"], stream["ours"]
            console.print(f"{head}: BorealTC-shaped {size(boreal)}, Spot-shaped {size(spot)}", highlight=False)
            best = f"cpu_best_of_{PASSES}"
            console.print(
                f"{head} per window (10 signals, N 170, {window['features_selected']} of {window['features_full']} "
                f"columns), median µs: ours CPU {w['cpu']['p50_us']:.0f} (best of {PASSES} "
                f"{w[best]['p50_us']:.0f}, wall {w['wall']['p50_us']:.0f}; via window_features CPU "
                f"{window['ours_window_features']['cpu']['p50_us']:.0f}); full features + sklearn CPU "
                f"{window['sklearn']['cpu']['p50_us']:.0f} (best {window['sklearn'][best]['p50_us']:.0f}); ratio "
                f"{window['ratio_p50_cpu']:.1f}× CPU, {window['ratio_p50_cpu_best']:.1f}× best, "
                f"{window['ratio_p50_wall']:.1f}× wall; agree {window['agreement']:.1%}",
                highlight=False,
            )
            console.print(
                f"{head} streaming ({len(SPOT)}-signal model, {stream['signals_read']} read, "
                f"{stream['kinds_selected']} kinds, N 28), per sample µs: CPU p50 {s['cpu']['p50_us']:.0f} p90 "
                f"{s['cpu']['p90_us']:.0f} p99 {s['cpu']['p99_us']:.0f}; best of {PASSES} p50 {s[best]['p50_us']:.0f} "
                f"p99 {s[best]['p99_us']:.0f}; wall p99 {s['wall']['p99_us']:.0f}; full features + sklearn predict "
                f"CPU p99 {stream['sklearn_features_predict']['cpu']['p99_us']:.0f} (best "
                f"{stream['sklearn_features_predict'][best]['p99_us']:.0f}), ratio {stream['ratio_p99_cpu']:.1f}× "
                f"CPU, {stream[f'ratio_p99_{best}']:.1f}× best, {stream['ratio_p99_wall']:.1f}× wall; predict alone "
                f"CPU p99 {stream['sklearn_predict_only']['cpu']['p99_us']:.0f}; agree {stream['agreement']:.1%}",
                highlight=False,
            )
            for clock in ("cpu", best, "wall"):
                goals[f"{head} per window median ≤ 1 ms ({clock})"] = w[clock]["p50_us"] <= GOAL_US
                goals[f"{head} streaming p99 ≤ 1 ms, 144 signals ({clock})"] = s[clock]["p99_us"] <= GOAL_US
        results["spectrum_per_sample_40_signals"] = spectrum(40, 2000)
    load_after = os.getloadavg()
    for n, row in results["spectrum_per_sample_40_signals"].items():
        console.print(
            f"spectrum N {n}: rFFT of the window {row['rfft_us']:.1f} µs, sliding DFT {row['sliding_dft_us']:.1f} µs",
            highlight=False,
        )
    console.print(f"load average {load_before[0]:.1f} → {load_after[0]:.1f}", highlight=False)
    for goal, met in goals.items():
        console.print(f"goal {goal}: {'[green]met[/]' if met else '[red]not met[/]'}")
    result = {
        "benchmark": "rich",
        "config": vars(args) | {"json": str(args.json)},
        **results,
        "spot_signals": len(SPOT),
        "goals": goals,
        "load_average": {"before": load_before, "after": load_after},
        "platform": {"python": sys.version.split()[0], "machine": platform.machine(), "sklearn": sklearn.__version__},
    }
    write_json(result, args.json)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
