"""Benchmark: per-sample latency of the online classifier against scikit-learn ``Pipeline.predict``.

One fitted model (trained here on synthetic Spot-like recordings: 36 joint signals + 4 penetration means, 3
terrains, default 20,000 training windows, the paper's N = 9, 22 features, 65 % variance, k = 5) is used both
ways in this one run:

- ours: :meth:`StreamingClassifier.update_array` per sample (ring-buffer update of energy and mean, projection,
  k-d tree query, vote fractions, distance-weighted votes, novelty, cost), timed over ``--samples`` samples
  (default 100,000) of a mixed-terrain recording; also :meth:`StreamingClassifier.update` with a name → value
  mapping, the path the ROS nodes use;
- scikit-learn: ``Pipeline([StandardScaler, PCA, KNeighborsClassifier])`` built from the same fitted arrays
  (scaler and PCA attributes set, the KNN fit on the stored projected training windows), ``predict`` on one
  window's feature row per sample, timed over ``--sklearn-samples`` samples (default 2,000; it is far slower).
  Its time excludes computing the window's features, so the ratio is conservative; the time of the offline
  ``energy_and_mean`` on that one window, and the sum of both, are reported beside it.

- the Bayes filter per metre walked (``smoothing="bayes"``, the default setting) on the same samples with a
  planar body velocity added, against the same classifier without it, in CPU time of the thread, one run: the
  per-sample cost of the filter (goal: filtered p99 ≤ 1 ms, the rich-accuracy issue's budget).

Both must give the same labels on the timed windows (exit status 1 otherwise). The goals (p99 ≥ 20× faster,
p99 ≤ 100 µs, wall clock) are printed as met or not. The machine is shared, so the load average is recorded,
and both sides are timed a second time in CPU time of the thread (``time.thread_time_ns``), which leaves out
the time other processes hold the core.

    .venv/bin/python benchmarks/bench_streaming.py
    .venv/bin/python benchmarks/bench_streaming.py --samples 300 --sklearn-samples 50 --train-windows 300  # smoke
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import sklearn
from numpy.typing import NDArray
from rich.console import Console
from sklearn.decomposition import PCA
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from proprioterrain.features import energy_and_mean
from proprioterrain.io import write_json
from proprioterrain.model import TerrainModel, train
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.smoothing import SPEED_SIGNALS
from proprioterrain.streaming import StreamingClassifier

DEFAULT_JSON = Path(__file__).parent / "results" / "streaming.json"
RATE = 16.7
TERRAINS = ("concrete", "grass", "rocks")
SIGNALS = [
    *[f"joint.{leg}_{dof}.{kind}" for leg in ("fl", "fr", "hl", "hr") for dof in ("hx", "hy", "kn")
      for kind in ("position", "velocity", "load")],
    *[f"foot.{leg}.penetration_mean" for leg in ("fl", "fr", "hl", "hr")],
]  # fmt: skip
GOAL_RATIO, GOAL_P99_US = 20.0, 100.0
GOAL_FILTERED_P99_US = 1000.0


def make_recording(n: int, seed: int, *, segment: tuple[int, int] = (200, 800)) -> Recording:
    """Terrain segments of random length. Every signal mixes four latent vibration factors whose strength
    depends on the terrain, plus its own noise, level, offset and unit: correlated like a robot's joints, so
    PCA at 65 % keeps ~3 components, as in the paper."""
    rng = np.random.default_rng(seed)
    style = np.random.default_rng(12345)  # the terrains' signatures are the same in every recording
    s, n_terrains, n_latent = len(SIGNALS), len(TERRAINS), 4
    latent_scale = style.uniform(0.3, 1.5, (n_terrains, n_latent))
    mixing = style.normal(0, 1, (n_latent, s))
    own = style.uniform(0.05, 0.3, s)
    level = style.normal(0, 0.3, (n_terrains, s))
    offset, unit = style.normal(0, 20, s), style.uniform(0.1, 10.0, s)
    terrain = np.empty(n, dtype=np.intp)
    i = 0
    while i < n:
        length = int(rng.integers(*segment))
        terrain[i : i + length] = rng.integers(n_terrains)
        i += length
    t = 50.0 + np.arange(n) / RATE
    latent = rng.normal(size=(n, n_latent)) * latent_scale[terrain]
    values = offset + unit * (level[terrain] + latent @ mixing + own * rng.normal(size=(n, s)))
    labels = np.asarray(TERRAINS)[terrain]
    return Recording.from_arrays(
        t, values=values, names=SIGNALS, labels=labels, meta=RecordingMeta(source=f"bench-{seed}", rate_hz=RATE)
    )


def with_speed(rec: Recording, seed: int) -> Recording:
    """``rec`` with a planar body velocity (~1 m/s forward, noisy), for the Bayes filter's distance."""
    rng = np.random.default_rng(seed)
    speed = np.column_stack([1.0 + rng.normal(0, 0.05, len(rec)), rng.normal(0, 0.05, len(rec))])
    names = [*rec.names, *SPEED_SIGNALS]
    return Recording.from_arrays(rec.time, values=np.column_stack([rec.values, speed]), names=names, meta=rec.meta)


def sklearn_pipeline(model: TerrainModel) -> Pipeline:
    """StandardScaler → PCA → KNN holding exactly the fitted model's arrays."""
    f = len(model.features)
    scaler = StandardScaler()
    scaler.mean_, scaler.scale_, scaler.var_ = model.scale_mean, model.scale_std, model.scale_std**2
    scaler.n_features_in_, scaler.n_samples_seen_ = f, int(model.train_points.shape[0])
    pca = PCA(n_components=model.n_components)
    pca.components_, pca.mean_, pca.n_components_ = model.components, model.pca_mean, model.n_components
    pca.n_features_in_ = f
    pca.explained_variance_ratio_ = model.explained_variance_ratio[: model.n_components]
    knn = KNeighborsClassifier(n_neighbors=model.n_neighbors)
    knn.fit(model.train_points, np.asarray(model.classes)[model.train_labels])
    return Pipeline([("scale", scaler), ("pca", pca), ("knn", knn)])


def summary(ns: NDArray[np.int64]) -> dict[str, float | int]:
    us = ns / 1000.0
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


Clock = Callable[[], int]


def time_streaming(
    clf: StreamingClassifier, rec: Recording, *, mapping: bool, clock: Clock = time.perf_counter_ns
) -> tuple[NDArray[np.int64], list[str]]:
    """Latency of every call that classified (the first N − 1 only fill the buffer) and the labels.

    The mapping path gets a fresh ``dict`` per sample, built before the clock starts (as a node builds it from
    its messages); holding 100,000 of them alive would only time the garbage collector.
    """
    clf.reset()
    values = np.ascontiguousarray(rec.values[:, rec.index_of(clf.signals)])
    stamps = rec.time.tolist()
    names = clf.signals
    times = np.empty(len(values), dtype=np.int64)
    labels: list[str] = []
    for i in range(len(values)):
        row: Any = dict(zip(names, values[i].tolist(), strict=True)) if mapping else values[i]
        start = clock()
        pred = clf.update(stamps[i], row) if mapping else clf.update_array(stamps[i], row)
        times[i] = clock() - start
        if pred is not None:
            labels.append(pred.knn_label)
    return times[clf.window - 1 :], labels


def time_sklearn(
    pipe: Pipeline, model: TerrainModel, rec: Recording, n: int, *, clock: Clock = time.perf_counter_ns
) -> tuple[NDArray[np.int64], NDArray[np.int64], list[str]]:
    """``predict`` on each of the first ``n`` windows' feature rows; the offline feature time per window too."""
    win = model.windows(rec.slice(0, n + model.window - 1), stride=1)
    X = win.columns(model.features)
    spec = model.spec
    idx_e, idx_m = rec.index_of(spec.energy), rec.index_of(spec.mean)
    predict_ns = np.empty(n, dtype=np.int64)
    feature_ns = np.empty(n, dtype=np.int64)
    labels: list[str] = []
    for i in range(n):
        block = rec.values[i : i + model.window]
        start = clock()
        energy_and_mean(block[:, idx_e], model.window, 1)
        energy_and_mean(block[:, idx_m], model.window, 1)
        feature_ns[i] = clock() - start
        row = X[i : i + 1]
        start = clock()
        out = pipe.predict(row)
        predict_ns[i] = clock() - start
        labels.append(str(out[0]))
    return predict_ns, feature_ns, labels


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=100_000, help="streamed samples timed (100,000)")
    parser.add_argument("--sklearn-samples", type=int, default=2_000, help="scikit-learn predictions timed (2,000)")
    parser.add_argument("--train-windows", type=int, default=20_000, help="training windows (20,000)")
    parser.add_argument("--features", type=int, default=22)
    parser.add_argument("--variance", type=float, default=0.65)
    parser.add_argument("--neighbors", type=int, default=5)
    parser.add_argument("--window", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    console = Console(soft_wrap=True)
    if args.sklearn_samples > args.samples:
        parser.error("--sklearn-samples must not exceed --samples")

    load_before = os.getloadavg()
    start = time.perf_counter()
    model = train(
        [make_recording(args.train_windows * args.window, args.seed)],
        window=args.window,
        n_features=args.features,
        variance=args.variance,
        n_neighbors=args.neighbors,
    )
    train_s = time.perf_counter() - start
    rec = make_recording(args.samples + args.window - 1, args.seed + 1)
    clf = StreamingClassifier(model)
    pipe = sklearn_pipeline(model)
    console.print(
        f"model: {model.info['n_train_windows']} training windows, {len(model.features)} features from "
        f"{len(model.signals)} signals → {model.n_components} components, k = {model.n_neighbors}, "
        f"N = {model.window} (trained in {train_s:.1f} s); sklearn KNN algorithm: {pipe['knn']._fit_method}",
        highlight=False,
    )

    time_streaming(StreamingClassifier(model), rec.slice(0, min(len(rec), 2000)), mapping=False)  # warm-up
    gc.collect()
    array_ns, ours = time_streaming(clf, rec, mapping=False)
    mapping_ns, ours_mapping = time_streaming(clf, rec, mapping=True)
    predict_ns, feature_ns, theirs = time_sklearn(pipe, model, rec, args.sklearn_samples)
    # the same again in CPU time of this thread: what the code costs, without the other processes' preemptions
    cpu_ns, _ = time_streaming(clf, rec, mapping=False, clock=time.thread_time_ns)
    cpu_predict_ns, _, _ = time_sklearn(pipe, model, rec, args.sklearn_samples, clock=time.thread_time_ns)
    # the Bayes filter: the same samples with a body velocity, unfiltered then filtered, in this one run
    walk = with_speed(rec, args.seed + 2)
    bayes = StreamingClassifier(model, smoothing="bayes")
    plain_ns, _ = time_streaming(clf, walk, mapping=False, clock=time.thread_time_ns)
    bayes_ns, _ = time_streaming(bayes, walk, mapping=False, clock=time.thread_time_ns)
    plain_s, bayes_s = summary(plain_ns), summary(bayes_ns)
    bayes_ratio = bayes_s["p99_us"] / plain_s["p99_us"]
    agreement = float(np.mean(np.asarray(ours[: len(theirs)]) == np.asarray(theirs)))
    mapping_same = ours_mapping == ours
    load_after = os.getloadavg()

    stream_s, mapping_s = summary(array_ns), summary(mapping_ns)
    predict_s, feature_s, both_s = summary(predict_ns), summary(feature_ns), summary(predict_ns + feature_ns)
    cpu_s, cpu_predict_s = summary(cpu_ns), summary(cpu_predict_ns)
    ratio_p99 = predict_s["p99_us"] / stream_s["p99_us"]
    ratio_p50 = predict_s["p50_us"] / stream_s["p50_us"]
    ratio_both_p99 = both_s["p99_us"] / stream_s["p99_us"]
    goals = {
        f"p99 ≥ {GOAL_RATIO:g}× faster than sklearn predict": ratio_p99 >= GOAL_RATIO,
        f"p99 ≤ {GOAL_P99_US:g} µs": stream_s["p99_us"] <= GOAL_P99_US,
        f"with the Bayes filter p99 ≤ {GOAL_FILTERED_P99_US:g} µs (CPU)": bayes_s["p99_us"] <= GOAL_FILTERED_P99_US,
    }

    def line(name: str, s: dict[str, float | int]) -> None:
        console.print(
            f"{name:<44} n={s['n']:>7}  p50 {s['p50_us']:8.1f} µs  p99 {s['p99_us']:8.1f} µs  "
            f"max {s['max_us']:9.1f} µs",
            highlight=False,
        )

    line("streaming update_array + classify", stream_s)
    line("streaming update(mapping) + classify", mapping_s)
    line("sklearn Pipeline.predict (one window)", predict_s)
    line("offline energy_and_mean (one window)", feature_s)
    line("offline energy_and_mean + sklearn predict", both_s)
    line("CPU time: streaming update_array + classify", cpu_s)
    line("CPU time: sklearn Pipeline.predict", cpu_predict_s)
    line("CPU time: unfiltered (with body velocity)", plain_s)
    line(f"CPU time: Bayes filter {bayes.smoothing.spec}", bayes_s)  # type: ignore[union-attr]
    console.print(f"Bayes filter / unfiltered p99 (CPU): {bayes_ratio:.2f}×", highlight=False)
    console.print(
        f"ratio sklearn predict / streaming (wall): p50 {ratio_p50:.1f}×, p99 {ratio_p99:.1f}×; (CPU) p99 "
        f"{cpu_predict_s['p99_us'] / cpu_s['p99_us']:.1f}×; with the window's features: p99 {ratio_both_p99:.1f}×; "
        f"labels agree on "
        f"{agreement:.1%} of {len(theirs)} windows; load average {load_before[0]:.2f} → {load_after[0]:.2f}",
        highlight=False,
    )
    for goal, met in goals.items():
        console.print(f"goal {goal}: {'[green]met[/]' if met else '[red]not met[/]'}")

    result = {
        "benchmark": "streaming",
        "config": vars(args) | {"json": str(args.json)},
        "model": {
            "n_train_windows": model.info["n_train_windows"],
            "n_features": len(model.features),
            "n_signals": len(model.signals),
            "n_components": model.n_components,
            "n_neighbors": model.n_neighbors,
            "window": model.window,
            "sklearn_knn_algorithm": pipe["knn"]._fit_method,
        },
        "streaming": stream_s,
        "streaming_mapping": mapping_s,
        "sklearn_predict": predict_s,
        "offline_features_one_window": feature_s,
        "offline_features_plus_sklearn_predict": both_s,
        "ratio_features_plus_predict_p99": ratio_both_p99,
        "cpu_time": {"streaming": cpu_s, "sklearn_predict": cpu_predict_s},
        "bayes_filter": {
            "spec": bayes.smoothing.spec,  # type: ignore[union-attr]
            "cpu_unfiltered": plain_s,
            "cpu_filtered": bayes_s,
            "ratio_p99": bayes_ratio,
        },
        "ratio_p50": ratio_p50,
        "ratio_p99": ratio_p99,
        "agreement": agreement,
        "mapping_equals_array": mapping_same,
        "goals": goals,
        "load_average": {"before": load_before[0], "after": load_after[0]},
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "sklearn": sklearn.__version__,
        },
    }
    write_json(result, args.json)
    console.print(f"results written to {args.json}", highlight=False)
    return 0 if agreement == 1.0 and mapping_same else 1


if __name__ == "__main__":
    sys.exit(main())
