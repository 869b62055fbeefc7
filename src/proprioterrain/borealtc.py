"""BorealTC (LaRocque et al., IROS 2024): a real, public proprioceptive terrain data set, and its benchmark.

A Husky A200 wheeled robot, not a legged one: it tests the robot-agnostic part of the pipeline (windows →
features → FCQ → PCA → KNN) on data nobody on this project wrote, under the authors' published protocol:

1. each run is cut into 5 s partitions on the fastest sensor's clock (complete partitions only);
2. partitions are split by a stratified, shuffled 5-fold split (seed 21);
   ``protocol="runs"`` instead keeps every run's partitions on one side (stratified group 5-fold over runs,
   seed 21): neighbouring partitions of one run are no longer on both sides, so it measures a run not seen;
3. 1.7 s windows with a 0.1 s stride are cut inside partitions; the training side gives each class its own
   stride so every class yields about the same number of windows;
4. the reported figure is accuracy on the test windows, averaged over the folds (macro-F1 and per-class F1
   are reported beside it).

Layout: ``<CLASS>/imu_XX.csv`` (time, wx, wy, wz, ax, ay, az) and ``<CLASS>/pro_XX.csv`` (time, curL, curR,
velL, velR), one pair per run; columns are selected by name, streams merged onto the fastest clock by holding
the last value of the slower one; a run whose pair is incomplete is skipped and reported.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
from numpy.typing import NDArray
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

from proprioterrain._parallel import available_cpus
from proprioterrain.classifiers import CLASSIFIERS
from proprioterrain.errors import InputError, first_line
from proprioterrain.evaluation import classification_metrics, expected_calibration_error
from proprioterrain.features import FeatureSpec, Windows, families_spec, window_features
from proprioterrain.model import PAPER, TerrainClassifier
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.tuning import (
    DEFAULT_NEIGHBORS,
    DEFAULT_VARIANCES,
    estimator,
    parse_knob,
    pool_grids,
    score_grid,
    search_recipes,
)
from proprioterrain.tuning.heads import Split

if TYPE_CHECKING:
    from proprioterrain.cluster import Executor, Failure

__all__ = [
    "BenchmarkPlan",
    "BorealRun",
    "BorealTC",
    "FoldJob",
    "Method",
    "benchmark_fold",
    "load_borealtc",
    "per_metre",
    "run_benchmark",
    "run_speed",
    "run_speed_protocol",
    "speed_terciles",
]

STREAMS: dict[str, tuple[str, ...]] = {
    "imu": ("wx", "wy", "wz", "ax", "ay", "az"),
    "pro": ("curL", "curR", "velL", "velR"),
}
PUBLISHED = {"CNN": 0.9396, "Mamba": 0.9368, "SVM": 0.7804}
PROTOCOLS = ("published", "runs")
RICH_FEATURES = (10, 20, 30, 45, 60, 90, 125, 175, 250)  # K tried by rich-knn (capped at the candidates)
_FILE = re.compile(r"^(imu|pro)_(\d+)\.csv$")


@dataclass(frozen=True)
class BorealRun:
    """One run: a merged recording and the terrain (class folder) it was driven on."""

    terrain: str
    run: str
    recording: Recording


@dataclass(frozen=True)
class BorealTC:
    runs: list[BorealRun]
    skipped: list[str]

    @property
    def terrains(self) -> list[str]:
        return sorted({r.terrain for r in self.runs})


def _read_stream(path: Path, columns: Sequence[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    try:
        table = pacsv.read_csv(path)
    except (pa.ArrowException, OSError) as err:
        raise InputError(f"{path}: unreadable CSV ({first_line(err)})") from err
    missing = [c for c in ("time", *columns) if c not in table.column_names]
    if missing:
        raise InputError(f"{path}: missing columns {', '.join(missing)}")
    try:
        t = table.column("time").to_numpy(zero_copy_only=False).astype(np.float64)
        v = np.column_stack([table.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for c in columns])
    except (pa.ArrowException, ValueError, TypeError) as err:
        raise InputError(f"{path}: non-numeric values ({err})") from None
    if t.size < 2:
        raise InputError(f"{path}: fewer than two samples")
    return t, v


def _merge(streams: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]], source: str) -> Recording:
    """Put every stream on the fastest one's clock, holding each slower stream's last value."""
    rates = {k: 1.0 / float(np.median(np.diff(t))) for k, (t, _) in streams.items()}
    base = max(rates, key=lambda k: rates[k])
    t0 = max(t[0] for t, _ in streams.values())
    time = streams[base][0]
    time = time[time >= t0]
    signals: dict[str, NDArray[np.float64]] = {}
    for name, (t, v) in streams.items():
        idx = np.searchsorted(t, time, side="right") - 1
        for j, col in enumerate(STREAMS[name]):
            signals[f"{name}.{col}"] = v[idx, j]
    meta = RecordingMeta(robot="husky", source=source, rate_hz=rates[base])
    return Recording.from_arrays(time, signals, meta=meta)


def load_borealtc(root: str | os.PathLike[str]) -> BorealTC:
    """Every complete run of a BorealTC-layout folder (any class names, rates or column order)."""
    top = Path(root)
    if not top.is_dir():
        raise InputError(f"{top}: no such folder")
    runs: list[BorealRun] = []
    skipped: list[str] = []
    for folder in sorted(p for p in top.iterdir() if p.is_dir()):
        files: dict[str, dict[str, Path]] = {}
        for f in folder.iterdir():
            m = _FILE.match(f.name)
            if m:
                files.setdefault(m.group(2), {})[m.group(1)] = f
        for run_id in sorted(files):
            pair = files[run_id]
            absent = [k for k in STREAMS if k not in pair]
            if absent:
                skipped.append(f"{folder.name}/{run_id}: no {' or '.join(a + '_' + run_id + '.csv' for a in absent)}")
                continue
            streams = {k: _read_stream(pair[k], cols) for k, cols in STREAMS.items()}
            try:
                rec = _merge(streams, str(folder / f"run_{run_id}"))
            except InputError as err:
                skipped.append(f"{folder.name}/{run_id}: {err}")
                continue
            runs.append(BorealRun(folder.name, run_id, rec.with_labels(np.full(len(rec), folder.name))))
    if not runs:
        raise InputError(f"{top}: no complete imu_XX.csv/pro_XX.csv pairs in any class folder")
    return BorealTC(runs, skipped)


# ---------------------------------------------------------------------------------------------------- protocol
@dataclass(frozen=True)
class Partition:
    terrain: str
    run: int
    windows: Windows  # every stride-1 window of the partition


def _pieces(data: BorealTC, seconds: float) -> list[tuple[str, int, Recording]]:
    """Terrain, run index and samples of every complete, gap-free partition (cheap: no features yet)."""
    out: list[tuple[str, int, Recording]] = []
    for r, run in enumerate(data.runs):
        rec = run.recording
        size = round(seconds * rec.rate)
        for a in range(0, len(rec) - size + 1, size):
            piece = rec.slice(a, a + size)
            if not piece.gaps().size:
                out.append((run.terrain, r, piece))
    return out


def _partitions(data: BorealTC, spec: FeatureSpec, seconds: float, window: int) -> list[Partition]:
    return _window_pieces(_pieces(data, seconds), spec, window)


def _window_pieces(pieces: Sequence[tuple[str, int, Recording]], spec: FeatureSpec, window: int) -> list[Partition]:
    return [Partition(t, r, window_features(piece, spec, window, 1)) for t, r, piece in pieces]


def _take(parts: Sequence[Partition], idx: NDArray[np.intp], strides: dict[str, int]) -> Windows:
    return Windows.concat(
        [parts[i].windows.subset(np.arange(0, len(parts[i].windows), strides[parts[i].terrain])) for i in idx]
    )


def _balanced_strides(parts: Sequence[Partition], idx: NDArray[np.intp], base: int) -> dict[str, int]:
    """Per-class strides so each class yields about as many training windows as the smallest one."""
    total: dict[str, int] = {}
    for i in idx:
        total[parts[i].terrain] = total.get(parts[i].terrain, 0) + len(parts[i].windows)
    low = min(total.values())
    return {t: max(base, round(base * n / low)) for t, n in total.items()}


@dataclass(frozen=True)
class Method:
    """A named way of fitting on one training fold and predicting the test windows (not a scikit-learn Pipeline)."""

    name: str
    fit_predict: Callable[[Windows, Windows], tuple[NDArray[np.str_], dict[str, Any]]]
    families: str = "paper"  # which candidate features it sees: "paper" (energy + mean) or "rich"


def _fixed(n_features: int, variance: float, k: int, scale: bool) -> Callable[..., Any]:
    def run(train: Windows, test: Windows) -> tuple[NDArray[np.str_], dict[str, Any]]:
        est = TerrainClassifier(n_features=n_features, variance=variance, n_neighbors=k, scale=scale)
        est.fit(train.X, train.labels)
        return est.predict(test.X), {"n_components": est.n_components_, ESTIMATOR: est}

    return run


def _validation_groups(parts: Sequence[Partition], protocol: str) -> list[Partition]:
    """Number the windows' groups so the inner validation splits mirror the outer one: whole partitions
    (published), whole runs (``runs``: a validation run is never seen in fitting, as a test run is not)."""
    return [
        Partition(p.terrain, p.run, _regroup(p.windows, p.run if protocol == "runs" else i))
        for i, p in enumerate(parts)
    ]


INNER_FOLDS = 3  # validation folds of a training fold that every nested search pools its scores over


def _group_folds(train: Windows, seed: int, n_folds: int = INNER_FOLDS) -> list[NDArray[np.bool_]]:
    """Fit-side masks of ``n_folds`` stratified group folds of the training fold (whole groups: partitions, or
    runs under ``protocol="runs"``); every group is validation in exactly one fold and never on both sides.

    Fewer folds when a terrain has fewer groups (at least 2)."""
    groups = np.unique(train.groups)
    labels = np.array([train.labels[train.groups == g][0] for g in groups])
    fewest = int(min(np.unique(labels, return_counts=True)[1]))
    if fewest < 2:
        raise InputError("a nested search needs at least two groups (partitions or runs) of each terrain")
    split = StratifiedGroupKFold(n_splits=min(n_folds, fewest), shuffle=True, random_state=seed)
    return [np.isin(np.arange(len(train)), fit) for fit, _ in split.split(train.X[:, :1], train.labels, train.groups)]


def _splits(train: Windows, seed: int) -> list[Split]:
    return [(train.X[m], train.labels[m], train.X[~m], train.labels[~m]) for m in _group_folds(train, seed)]


def _searched(features: Sequence[int], seed: int) -> Callable[..., Any]:
    """K (among ``features``), variance and k chosen by their accuracy pooled over the group folds of the training
    fold (whole partitions, or runs under ``protocol="runs"``: :func:`_group_folds`), then refitted on the whole
    training fold; the test fold is never seen. The window is fixed by the protocol."""

    def run(train: Windows, test: Windows) -> tuple[NDArray[np.str_], dict[str, Any]]:
        splits = _splits(train, seed)
        grids = [
            score_grid(
                X_fit,
                y_fit,
                X_val,
                y_val,
                features=list(features),
                variances=parse_knob(DEFAULT_VARIANCES, "variances"),
                neighbors=parse_knob(DEFAULT_NEIGHBORS, "neighbors"),
                workers=available_cpus(),
            )
            for X_fit, y_fit, X_val, y_val in splits
        ]
        grid = pool_grids(grids, [y.size for *_, y in splits])
        K, variance, k, val_acc = grid.best()
        cell = np.unravel_index(int(np.argmax(grid.accuracy)), grid.accuracy.shape)
        est = TerrainClassifier(n_features=K, variance=variance, n_neighbors=k).fit(train.X, train.labels)
        return est.predict(test.X), {
            "features": K,
            "variance": variance,
            "neighbors": k,
            "validation_accuracy": val_acc,
            "validation_folds": [float(g.accuracy[cell]) for g in grids],
            "n_components": est.n_components_,
            "configurations": int(grid.accuracy.size),
            ESTIMATOR: est,
        }

    return run


def _searched_recipes(presets: dict[str, Sequence[str]], classifiers: Sequence[str], seed: int) -> Callable[..., Any]:
    """Preset (its columns of the candidates), classifier and its hyperparameters (:func:`search_recipes`: KNN's
    K, variance and k; the heads' K, C, γ, learning rate, leaves, rounds; their ensemble) chosen by their accuracy
    pooled over the same group folds of the training fold, then refitted on the whole training fold (a head's
    temperature and rounds from an inner split of that fold, by the same groups); the test fold is never seen."""

    def run(train: Windows, test: Windows) -> tuple[NDArray[np.str_], dict[str, Any]]:
        search = search_recipes(
            _splits(train, seed),
            names=train.names,
            presets=presets,
            classifiers=classifiers,
            workers=available_cpus(),
        )
        best = search.best()
        names = list(presets[best["preset"]])
        fit, held = _columns(train, names), _columns(test, names)
        est = estimator(best)
        if best["classifier"] == "knn":
            est.fit(fit.X, fit.labels)
        else:
            est.fit(fit.X, fit.labels, groups=fit.groups, feature_names=fit.names)
        return est.predict(held.X), {
            **best,
            "temperature": est.model_.temperature,
            "configurations": len(search.rows),
            ESTIMATOR: est,
            COLUMNS: names,
        }

    return run


def default_methods(
    n_candidates: int,
    seed: int = 21,
    n_rich: int | None = None,
    classifiers: Sequence[str] = CLASSIFIERS,
    presets: dict[str, Sequence[str]] | None = None,
) -> list[Method]:
    """The paper's methods on ``n_candidates`` energy + mean features; given ``n_rich``, ``rich-knn`` and, given
    the ``presets``' columns of the rich candidates, ``rich``: the nested search of preset × ``classifiers``."""
    K = min(int(PAPER["n_features"]), n_candidates)
    rich = [] if n_rich is None else [n for n in RICH_FEATURES if n < n_rich] + [n_rich]
    return [
        Method("paper", _fixed(K, PAPER["variance"], PAPER["n_neighbors"], True)),
        Method("paper-unscaled", _fixed(K, PAPER["variance"], PAPER["n_neighbors"], False)),
        # variance and k chosen on the pooled inner group folds, K fixed at the paper's
        Method("validated", _searched([K], seed)),
        # nested tuning of K, variance and k (the tune command's search)
        Method("tuned", _searched(range(1, n_candidates + 1), seed)),
        # the same nested search of K, variance and k over the rich families
        *([Method("rich-knn", _searched(rich, seed), "rich")] if rich else []),
        # preset, classifier and its hyperparameters searched together
        *(
            [Method("rich", _searched_recipes(presets, classifiers, seed), "rich")]
            if rich and presets and classifiers
            else []
        ),
    ]


@dataclass(frozen=True)
class BenchmarkPlan:
    """The protocol's numbers and which pipelines to run: all a fold needs besides the data set's folder."""

    folds: int = 5
    seed: int = 21
    partition_s: float = 5.0
    window_s: float = 1.7
    stride_s: float = 0.1
    protocol: str = "published"
    classifiers: tuple[str, ...] = tuple(CLASSIFIERS)
    pipelines: tuple[str, ...] | None = None


@dataclass(frozen=True)
class FoldJob:
    """One outer fold as a cluster task: the folder (which the worker must see), the plan and the fold number;
    the worker loads and windows the data itself, so only these and the fold's metrics travel."""

    root: str
    fold: int
    plan: BenchmarkPlan


@dataclass(frozen=True)
class _Setup:
    """What every fold shares, computed the same way in process and on each worker."""

    rate: float
    window: int
    stride: int
    specs: dict[str, FeatureSpec]
    chosen: list[Method]
    pieces: list[tuple[str, int, Recording]]
    outer: list[tuple[NDArray[np.intp], NDArray[np.intp]]]


def _setup(data: BorealTC, plan: BenchmarkPlan, methods: Sequence[Method] | None = None) -> _Setup:
    if plan.protocol not in PROTOCOLS:
        raise InputError(f"unknown protocol {plan.protocol!r} (use {' or '.join(PROTOCOLS)})")
    rate = float(np.median([r.recording.rate for r in data.runs]))
    window, stride = round(plan.window_s * rate), max(1, round(plan.stride_s * rate))
    signals = list(data.runs[0].recording.names)
    specs = {"paper": FeatureSpec(energy=tuple(signals), mean=tuple(signals)), "rich": families_spec(signals, "rich")}
    chosen = (
        list(methods)
        if methods is not None
        else default_methods(
            len(specs["paper"].names),
            plan.seed,
            len(specs["rich"].names),
            plan.classifiers,
            {name: spec.names for name, spec in specs.items()},
        )
    )
    if plan.pipelines is not None:
        names = [m.name for m in chosen]
        bad = [p for p in plan.pipelines if p not in names]
        if bad:
            raise InputError(f"unknown pipeline {bad[0]!r} (use {', '.join(names)})")
        chosen = [m for m in chosen if m.name in plan.pipelines]
    unknown = sorted({p.families for p in chosen} - set(specs))
    if unknown:
        raise InputError(f"unknown method families {unknown[0]!r} (use paper or rich)")
    pieces = _pieces(data, plan.partition_s)
    terrain = np.array([t for t, _, _ in pieces])
    run = np.array([r for _, r, _ in pieces])
    outer = _outer_folds(terrain, run, plan.protocol, plan.folds, plan.seed)
    return _Setup(rate, window, stride, specs, chosen, pieces, outer)


def _windowed(setup: _Setup, protocol: str) -> list[Partition]:
    # the rich candidates hold the paper's energy + mean columns, computed the same way
    spec = setup.specs["rich"] if any(p.families == "rich" for p in setup.chosen) else setup.specs["paper"]
    return _validation_groups(_window_pieces(setup.pieces, spec, setup.window), protocol)


def _run_fold(data: BorealTC, setup: _Setup, parts: Sequence[Partition], f: int) -> dict[str, dict[str, Any]]:
    """Each chosen pipeline's figures on outer fold ``f``, by pipeline name."""
    tr, te = setup.outer[f]
    strides = _balanced_strides(parts, tr, setup.stride)
    train_all = _take(parts, tr, strides)
    test_all = _take(parts, te, dict.fromkeys(data.terrains, setup.stride))
    out: dict[str, dict[str, Any]] = {}
    for method in setup.chosen:
        names = setup.specs[method.families].names
        train, test = _columns(train_all, names), _columns(test_all, names)
        pred, extra = method.fit_predict(train, test)
        scores = _scores(test.labels, pred, data.terrains)
        est = extra.pop(ESTIMATOR, None)
        fitted = extra.pop(COLUMNS, names)  # the columns the estimator was fitted on
        if isinstance(est, TerrainClassifier):
            scores["ece"] = _ece(est, _columns(test, fitted))
            scores["us_per_window"] = _us_per_window(est, fitted, data.runs[0].recording, setup.window)
        out[method.name] = {"fold": f, **scores, "test_windows": len(test), **extra}
    return out


def benchmark_fold(job: FoldJob) -> dict[str, dict[str, Any]]:
    """A cluster task: load the folder, window it and run one outer fold (:func:`run_benchmark`'s figures)."""
    data = load_borealtc(job.root)
    setup = _setup(data, job.plan)
    return _run_fold(data, setup, _windowed(setup, job.plan.protocol), job.fold)


def run_benchmark(
    data: BorealTC,
    *,
    methods: Sequence[Method] | None = None,
    folds: int = 5,
    seed: int = 21,
    partition_s: float = 5.0,
    window_s: float = 1.7,
    stride_s: float = 0.1,
    progress: Callable[[str], None] | None = None,
    protocol: str = "published",
    classifiers: Sequence[str] = CLASSIFIERS,
    pipelines: Sequence[str] | None = None,
    executor: Executor | None = None,
    root: str | os.PathLike[str] | None = None,
    on_failure: Callable[[Failure], None] | None = None,
) -> dict[str, Any]:
    """The published (or ``"runs"``) protocol; per-pipeline per-fold and mean test accuracy, macro-F1, F1, ECE
    and µs per window (features of one raw window + classification, one thread).

    Given an ``executor`` (and ``root``, the folder ``data`` was loaded from, as its workers see it), each outer
    fold is one task (:func:`benchmark_fold`) that loads and windows the data on its worker; a failed fold is
    reported (``on_failure``) and the others go on, then every failure is raised. The figures are the same.
    """
    plan = BenchmarkPlan(
        folds, seed, partition_s, window_s, stride_s, protocol, tuple(classifiers),
        None if pipelines is None else tuple(pipelines),
    )  # fmt: skip
    setup = _setup(data, plan, methods)
    per_fold: list[dict[str, dict[str, Any]]] = []

    def heard(f: int, res: dict[str, dict[str, Any]]) -> None:
        if progress:
            for name, scores in res.items():
                progress(f"fold {f + 1}/{folds} {name}: {scores['accuracy']:.4f}")

    if executor is None or not executor.distributed:
        parts = _windowed(setup, protocol)
        for f in range(len(setup.outer)):
            per_fold.append(_run_fold(data, setup, parts, f))
            heard(f, per_fold[-1])
    else:
        if root is None or methods is not None:
            raise InputError("a benchmark on a cluster needs the data set's folder and the named pipelines")
        jobs = [FoldJob(str(root), f, plan) for f in range(len(setup.outer))]
        outcome = executor.run(
            benchmark_fold,
            jobs,
            names=[f"fold {f + 1}" for f in range(len(jobs))],
            description="folds",
            on_result=heard,
            on_failure=on_failure,
        )
        outcome.raise_failures("folds")
        per_fold = outcome.done()
    return _summary(data, plan, setup, per_fold)


def _summary(
    data: BorealTC, plan: BenchmarkPlan, setup: _Setup, per_fold: Sequence[dict[str, dict[str, Any]]]
) -> dict[str, Any]:
    results: dict[str, dict[str, Any]] = {
        p.name: {"name": p.name, "folds": [fold[p.name] for fold in per_fold]} for p in setup.chosen
    }
    for res in results.values():
        res["accuracy"] = float(np.mean([x["accuracy"] for x in res["folds"]]))
        res["macro_f1"] = float(np.mean([x["macro_f1"] for x in res["folds"]]))
        res["f1"] = {t: float(np.mean([x["f1"][t] for x in res["folds"]])) for t in data.terrains}
        if all("ece" in x for x in res["folds"]):
            res["ece"] = float(np.mean([x["ece"] for x in res["folds"]]))
            res["us_per_window"] = float(np.median([x["us_per_window"] for x in res["folds"]]))
    best = max(results.values(), key=lambda r: r["accuracy"])
    return {
        "dataset": "BorealTC",
        "protocol": {
            "name": plan.protocol,
            "partition_s": plan.partition_s,
            "folds": plan.folds,
            "seed": plan.seed,
            "window_s": plan.window_s,
            "stride_s": plan.stride_s,
            "window_samples": setup.window,
            "stride_samples": setup.stride,
            "rate_hz": setup.rate,
        },
        "runs": len(data.runs),
        "partitions": len(setup.pieces),
        "skipped": data.skipped,
        "candidate_features": len(setup.specs["paper"].names),
        "candidate_features_rich": len(setup.specs["rich"].names),
        "accuracy": best["accuracy"],
        "best": {
            "pipeline": best["name"],
            "accuracy": best["accuracy"],
            "f1": best["macro_f1"],
            "ece": best.get("ece"),
            "us_per_window": best.get("us_per_window"),
        },
        "pipelines": list(results.values()),
        "published": PUBLISHED,
    }


def _outer_folds(
    terrain: NDArray[np.str_], run: NDArray[np.intp], protocol: str, folds: int, seed: int
) -> list[tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Train/test partition indices of each outer fold: by partitions (published) or by whole runs."""
    if protocol == "runs":
        groups = StratifiedGroupKFold(n_splits=folds, shuffle=True, random_state=seed)
        return list(groups.split(np.zeros(len(terrain)), terrain, run))
    kfold = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    return list(kfold.split(np.zeros(len(terrain)), terrain))


def _columns(win: Windows, names: Sequence[str]) -> Windows:
    return win if tuple(names) == win.names else replace(win, X=win.columns(names), names=tuple(names))


def _scores(truth: NDArray[np.str_], pred: NDArray[np.str_], terrains: Sequence[str]) -> dict[str, Any]:
    """Accuracy, macro-F1 over the terrains and each terrain's F1."""
    m = classification_metrics(truth, pred, labels=terrains)
    f1 = {t: float(m["per_class"][t]["f1"]) for t in terrains}
    return {"accuracy": float(m["accuracy"]), "macro_f1": float(np.mean(list(f1.values()))), "f1": f1}


ESTIMATOR = "_estimator"  # key of the fitted estimator a method hands back (for ECE and timing; not reported)
COLUMNS = "_columns"  # key of the candidate columns it was fitted on, when a subset of the method's (not reported)
TIMING_REPEATS = 200


def _ece(est: TerrainClassifier, test: Windows) -> float:
    proba = est.predict_proba(test.X)
    return expected_calibration_error(proba, np.searchsorted(est.classes_, test.labels))


def _us_per_window(est: TerrainClassifier, names: Sequence[str], rec: Recording, window: int) -> float:
    """Median µs of the model's features (``names`` are the fit's columns) of one raw window plus its
    classification, one thread."""
    import time

    from threadpoolctl import threadpool_limits

    model = est.model_
    features = [names[i] for i in est.selected_]
    spec = FeatureSpec.from_names(features)
    piece = Recording.from_arrays(rec.time[:window], values=rec.values[:window], names=list(rec.names))
    times = []
    with threadpool_limits(limits=1):
        for _ in range(TIMING_REPEATS):
            t0 = time.perf_counter()
            win = window_features(piece, spec, window)
            model.predict_proba(win.columns(features))
            times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def _regroup(win: Windows, group: int) -> Windows:
    return Windows(win.X, win.names, win.time, win.labels, win.pure, np.full(len(win), group, dtype=np.intp), win.end)


# ---------------------------------------------------------------------------------------------------- speed terciles
WHEEL_SPEED = ("pro.velL", "pro.velR")
MIN_METRES = 0.01  # distance floor of a window's per-metre energy (the robot standing)
SPEED_VARIANTS = ("paper", "per-metre added", "per-metre instead", "rich svm", "rich ens")
"""The robust pipeline's candidates: the paper's KNN on the paper's features, with per-metre energies added or
instead; or a head on every rich family (:data:`SPEED_HEAD`)."""
SPEED_HEAD: dict[str, Any] = {"n_features": 125, "C": 1.0, "gamma": 0.5, "learning_rate": 0.1, "num_leaves": 15,
                              "n_rounds": 600}  # fmt: skip
"""The rich candidates' fixed recipe (not searched: each candidate is fitted three times per held-out tercile):
K = 125 of the 250 rich candidates, SVM C = 1, γ = 0.5/K, LightGBM lr 0.1, 15 leaves, ≤ 600 rounds early-stopped;
``ens`` averages both heads' calibrated probabilities. K and γ are the most frequent winners of the published
protocol's nested searches (K = 125 in 3 of 5 outer folds, γ = 0.5/K in all 5)."""


def run_speed(run: BorealRun) -> float:
    """A run's measured speed: mean |(velL + velR)/2| over its samples (m/s)."""
    rec = run.recording
    vel = rec.values[:, rec.index_of(WHEEL_SPEED)]
    return float(np.mean(np.abs(vel.mean(axis=1))))


def speed_terciles(data: BorealTC) -> NDArray[np.intp]:
    """Tercile (0 slow, 1, 2 fast) of each run by measured wheel speed, within its terrain (so every held-out
    tercile holds every terrain, and training always sees each terrain)."""
    out = np.zeros(len(data.runs), dtype=np.intp)
    for terrain in data.terrains:
        idx = np.array([i for i, r in enumerate(data.runs) if r.terrain == terrain])
        ranked = idx[np.argsort([run_speed(data.runs[i]) for i in idx], kind="stable")]
        for t, part in enumerate(np.array_split(ranked, 3)):
            out[part] = t
    return out


def per_metre(win: Windows, window_s: float, variant: str) -> Windows:
    """The speed-normalised energy variant of paper-feature windows: each ``energy:`` column divided by the
    metres driven in the window (|mean wheel speed| × its length), added beside the energies or instead."""
    if variant == "paper":
        return win
    speed = np.abs(win.columns([f"mean:{s}" for s in WHEEL_SPEED]).mean(axis=1))
    metres = np.maximum(speed * window_s, MIN_METRES)
    energy = [n for n in win.names if n.startswith("energy:")]
    scaled = win.columns(energy) / metres[:, None]
    names = [f"{n}/m" for n in energy]
    if variant == "per-metre instead":
        rest = [n for n in win.names if not n.startswith("energy:")]
        return replace(win, X=np.hstack([scaled, win.columns(rest)]), names=tuple(names + rest))
    return replace(win, X=np.hstack([win.X, scaled]), names=(*win.names, *names))


def run_speed_protocol(
    data: BorealTC,
    *,
    partition_s: float = 5.0,
    window_s: float = 1.7,
    stride_s: float = 0.1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Leave one speed tercile out: train on the runs of two terciles, test on the third, each in turn.

    ``paper`` is the paper's pipeline (energy + mean, FCQ 22, 65 % PCA, 5-NN, scaled); ``robust`` the
    candidate of :data:`SPEED_VARIANTS` that wins a validation inside the training terciles (train on one, score
    on the other, both ways; mean accuracy): the paper's estimator on the paper's features, per-metre energies
    added or instead, or an SVM or ``ens`` head on every rich family (:data:`SPEED_HEAD`).
    """
    rate = float(np.median([r.recording.rate for r in data.runs]))
    window, stride = round(window_s * rate), max(1, round(stride_s * rate))
    signals = list(data.runs[0].recording.names)
    paper_names = FeatureSpec(energy=tuple(signals), mean=tuple(signals)).names
    rich = families_spec(signals, "rich")  # holds the paper's energy + mean columns, computed the same way
    parts = _partitions(data, rich, partition_s, window)
    parts = [Partition(p.terrain, p.run, _regroup(p.windows, i)) for i, p in enumerate(parts)]
    tercile = speed_terciles(data)
    part_tercile = np.array([tercile[p.run] for p in parts])
    K = min(int(PAPER["n_features"]), len(paper_names))
    knn = _fixed(K, PAPER["variance"], PAPER["n_neighbors"], True)

    def fit(variant: str, train: Windows, test: Windows) -> NDArray[np.str_]:
        if not variant.startswith("rich "):
            a, b = (per_metre(_columns(w, paper_names), window_s, variant) for w in (train, test))
            return knn(a, b)[0]
        head = {**SPEED_HEAD, "n_features": min(int(SPEED_HEAD["n_features"]), len(rich.names))}
        est = estimator({**head, "classifier": variant.removeprefix("rich ")})
        a, b = _columns(train, rich.names), _columns(test, rich.names)
        est.fit(a.X, a.labels, groups=a.groups, feature_names=a.names)
        return np.asarray(est.predict(b.X))

    def windows(idx: NDArray[np.intp], balanced: bool) -> Windows:
        strides = _balanced_strides(parts, idx, stride) if balanced else dict.fromkeys(data.terrains, stride)
        return _take(parts, idx, strides)

    folds: list[dict[str, Any]] = []
    for held in range(3):
        train_t = [t for t in range(3) if t != held]
        tr, te = np.flatnonzero(part_tercile != held), np.flatnonzero(part_tercile == held)
        train, test = windows(tr, True), windows(te, False)
        # validation inside the training terciles only: each trains on one and is scored on the other
        sides = [
            (windows(np.flatnonzero(part_tercile == a), True), windows(np.flatnonzero(part_tercile == b), False))
            for a, b in (train_t, train_t[::-1])
        ]
        val = {v: float(np.mean([np.mean(fit(v, a, b) == b.labels) for a, b in sides])) for v in SPEED_VARIANTS}
        chosen = max(SPEED_VARIANTS, key=lambda v: val[v])  # ties: the earlier (the paper's) variant
        paper_pred = fit("paper", train, test)
        robust_pred = paper_pred if chosen == "paper" else fit(chosen, train, test)
        speeds = [run_speed(data.runs[i]) for i in np.flatnonzero(tercile == held)]
        fold: dict[str, Any] = {
            "held_out_tercile": held,
            "speed_range_m_s": [float(min(speeds)), float(max(speeds))],
            "test_windows": len(test),
            "paper": _scores(test.labels, paper_pred, data.terrains),
            "robust": _scores(test.labels, robust_pred, data.terrains),
            "robust_variant": chosen,
            "validation": val,
        }
        folds.append(fold)
        if progress:
            progress(
                f"tercile {held} held out: paper {fold['paper']['accuracy']:.4f}, robust "
                f"{fold['robust']['accuracy']:.4f} ({chosen})"
            )
    return {
        "dataset": "BorealTC",
        "protocol": {
            "name": "speed",
            "partition_s": partition_s,
            "window_s": window_s,
            "stride_s": stride_s,
            "terciles": "by mean |wheel speed| of each run, within its terrain",
        },
        "runs": len(data.runs),
        "partitions": len(parts),
        "folds": folds,
        "paper": float(np.mean([f["paper"]["accuracy"] for f in folds])),
        "robust": float(np.mean([f["robust"]["accuracy"] for f in folds])),
    }
