"""Replay a recording or a bag through the streaming classifier, as fast as possible or at the recorded rate.

The adapter between files and :mod:`proprioterrain.streaming`: it reads the source (a ``.parquet``/``.csv``
recording via :func:`proprioterrain.io.read_recording`, anything else as a bag or SDK log via
:func:`proprioterrain.spot.ingest.read_input`), feeds every sample to a
:class:`~proprioterrain.streaming.StreamingClassifier` exactly as a live node would, and keeps the per-sample
:class:`Timeline`. :func:`summarize` scores it against the recording's labels with
:mod:`proprioterrain.evaluation` (accuracy over the samples that got a prediction, "unknown" counting as wrong;
transition lags, flips per minute); with smoothing on, the raw (unsmoothed) labels are kept and scored beside
the smoothed ones.
"""

from __future__ import annotations

import csv
import math
import os
import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.evaluation import (
    classification_metrics,
    flips_per_minute,
    mean_lag,
    median_lag,
    stability_metrics,
    transition_lags,
)
from proprioterrain.io import RECORDING_SUFFIXES, atomic_path, read_recording
from proprioterrain.mobility import Decision, HintDecider, decide
from proprioterrain.plots import plot_timeline
from proprioterrain.progress import progress_bar
from proprioterrain.signals import UNLABELLED, Recording
from proprioterrain.streaming import RESET, SKIPPED, TAKEN, UNKNOWN, StreamingClassifier
from proprioterrain.terrain_map import (
    DEFAULT_EXTENT,
    DEFAULT_FLOOR,
    DEFAULT_MIN_CONFIDENCE,
    DEFAULT_RESOLUTION,
    DEFAULT_SPATIAL,
    Footprints,
    MapLayers,
    TerrainMap,
    footprints,
    fuse_series,
    map_cell_accuracy,
)

__all__ = [
    "MapSnapshots",
    "Timeline",
    "decisions",
    "map_accuracy",
    "map_timeline",
    "read_map_npz",
    "read_source",
    "replay",
    "summarize",
    "write_map_npz",
    "write_map_png",
    "write_outputs",
    "write_timeline_csv",
]

NO_PREDICTION = ""
_PROGRESS_STEP = 1000


@dataclass(frozen=True)
class Timeline:
    """One row per replayed sample. ``label`` is ``""`` where the classifier gave no prediction (buffer
    filling); ``reason`` says why a sample could not be classified; ``truth`` is ``""`` where unlabelled.
    ``raw_label`` is the unsmoothed label (None when smoothing was off: then it is ``label``); ``sample`` what
    became of the sample (``Prediction.sample``: taken, skipped, reset)."""

    time: NDArray[np.float64]
    truth: NDArray[np.str_]
    label: NDArray[np.str_]
    knn_label: NDArray[np.str_]
    reason: NDArray[np.str_]
    novelty: NDArray[np.float64]
    cost: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    weighted_probabilities: NDArray[np.float64]
    classes: tuple[str, ...]
    elapsed_s: float
    sample: NDArray[np.str_]
    raw_label: NDArray[np.str_] | None = None

    def __len__(self) -> int:
        return int(self.time.size)

    @property
    def predicted(self) -> NDArray[np.bool_]:
        """Samples that received a prediction."""
        return np.asarray(self.label != NO_PREDICTION)


def read_source(path: str | os.PathLike[str], *, labels: str | os.PathLike[str] | None = None) -> Recording:
    """A recording file (``.parquet``/``.csv``), or a bag / SDK log read by
    :func:`proprioterrain.spot.ingest.read_input` (ROS 1 ``.bag``, ROS 2 folder, ``.mcap``, ``.db3``, ``.bddf``).
    ``labels`` (an intervals file, see
    :func:`proprioterrain.spot.ingest.read_labels`) labels the samples, replacing any labels the source has."""
    src = Path(path)
    if src.suffix in RECORDING_SUFFIXES:
        rec = read_recording(src)
    else:
        from proprioterrain.spot.ingest import read_input

        rec = read_input(src)
    if labels is None:
        return rec
    from proprioterrain.spot.ingest import label_recordings, read_labels

    return label_recordings([rec.with_labels(None)], read_labels(labels))[0]


def replay(
    clf: StreamingClassifier,
    rec: Recording,
    *,
    realtime: bool = False,
    progress: bool = False,
    clock: Callable[[], float] = _time.monotonic,
    sleep: Callable[[float], None] = _time.sleep,
) -> Timeline:
    """Feed every sample of ``rec`` to ``clf`` (reset first) and collect what it says about each.

    ``realtime`` paces the samples at their recorded time stamps on ``clock``. A recording lacking the
    model's signals or sampled at another rate is refused (:class:`~proprioterrain.errors.ModelError`).
    """
    name = rec.meta.source or "recording"
    clf.require(rec.names, source=name)
    clf.check_rate(rec.measured_rate, source=name)
    clf.reset()
    n, c = len(rec), len(clf.classes)
    values = np.ascontiguousarray(rec.values[:, rec.index_of(clf.signals)])
    stamps = rec.time.tolist()
    label = np.full(n, NO_PREDICTION, dtype=object)
    raw_label = np.full(n, NO_PREDICTION, dtype=object)
    knn = np.full(n, NO_PREDICTION, dtype=object)
    reason = np.full(n, "", dtype=object)
    fate = np.full(n, TAKEN, dtype=object)
    novelty = np.full(n, math.nan)
    cost = np.full(n, math.nan)
    proba = np.zeros((n, c))
    weighted = np.zeros((n, c))
    start = clock()
    with progress_bar(enabled=progress, transient=True) as bar:
        task = bar.add_task(f"replaying {Path(name).name}", total=n)
        for i in range(n):
            if realtime:
                wait = start + (stamps[i] - stamps[0]) - clock()
                if wait > 0:
                    sleep(wait)
            pred = clf.update_array(stamps[i], values[i])
            if pred is None:
                reason[i] = clf.status
            else:
                label[i], knn[i], reason[i], fate[i] = pred.label, pred.knn_label, pred.reason, pred.sample
                raw_label[i] = pred.raw_label or pred.label
                novelty[i], cost[i] = pred.novelty, pred.cost
                proba[i] = [pred.probabilities[k] for k in clf.classes]
                weighted[i] = [pred.weighted_probabilities[k] for k in clf.classes]
            if i % _PROGRESS_STEP == _PROGRESS_STEP - 1:
                bar.advance(task, _PROGRESS_STEP)
    elapsed = clock() - start
    truth = rec.labels if rec.labels is not None else np.full(n, UNLABELLED)
    return Timeline(
        rec.time, np.asarray(truth, dtype=np.str_), label.astype(np.str_), knn.astype(np.str_),
        reason.astype(np.str_), novelty, cost, proba, weighted, clf.classes, elapsed, fate.astype(np.str_),
        None if clf.smoothing is None else raw_label.astype(np.str_),
    )  # fmt: skip


def decisions(tl: Timeline, decider: HintDecider) -> list[Decision]:
    """The mobility decisions ``decider`` takes over the samples of ``tl`` that got a prediction, as a node would
    (:func:`proprioterrain.mobility.decide`)."""
    rows = np.flatnonzero(tl.predicted)
    samples = (
        (float(tl.time[i]), str(tl.label[i]), dict(zip(tl.classes, tl.probabilities[i].tolist(), strict=True)))
        for i in rows
    )
    return decide(decider, samples)


def summarize(tl: Timeline) -> dict[str, Any]:
    """Accuracy over the labelled samples that got a prediction, transition lags, flips per minute, and counts.

    ``accuracy``/``lag_s``/``metrics`` are None when nothing labelled was predicted (e.g. a bag without labels).
    ``raw`` scores the unsmoothed labels the same way (:func:`~proprioterrain.evaluation.stability_metrics`;
    None when smoothing was off).
    """
    scored = tl.predicted & (tl.truth != UNLABELLED)
    lags = transition_lags(tl.time, tl.truth, tl.label)
    metrics = classification_metrics(tl.truth[scored], tl.label[scored], labels=tl.classes) if scored.any() else None
    return {
        "accuracy": None if metrics is None else metrics["accuracy"],
        "lag_s": mean_lag(lags),
        "median_lag_s": median_lag(lags),
        "flips_per_min": flips_per_minute(tl.time, tl.truth, tl.label),
        "raw": None if tl.raw_label is None else stability_metrics(tl.time, tl.truth, tl.raw_label),
        "transitions": lags,
        "n_samples": len(tl),
        "n_predictions": int(tl.predicted.sum()),
        "n_scored": int(scored.sum()),
        "n_unknown": int(np.sum(tl.label == UNKNOWN)),
        "n_problems": int(np.sum(tl.predicted & (tl.reason != ""))),
        "elapsed_s": tl.elapsed_s,
        "samples_per_s": len(tl) / tl.elapsed_s if tl.elapsed_s > 0 else None,
        "metrics": metrics,
    }


def write_timeline_csv(tl: Timeline, path: str | os.PathLike[str]) -> Path:
    """One CSV row per sample: time, true and predicted terrain, novelty, cost, reason, vote fractions."""
    target = Path(path)
    header = [
        "time", "true", "label", "knn_label", "novelty", "cost", "reason",
        *[f"p_{c}" for c in tl.classes], *[f"w_{c}" for c in tl.classes],
    ]  # fmt: skip
    with atomic_path(target) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for i in range(len(tl)):
            got = bool(tl.predicted[i])
            writer.writerow(
                [
                    f"{tl.time[i]:.6f}",
                    tl.truth[i],
                    tl.label[i],
                    tl.knn_label[i],
                    f"{tl.novelty[i]:.6g}" if got else "",
                    f"{tl.cost[i]:.6g}" if got else "",
                    tl.reason[i],
                    *[f"{v:.6g}" if got else "" for v in tl.probabilities[i]],
                    *[f"{v:.6g}" if got else "" for v in tl.weighted_probabilities[i]],
                ]
            )
    return target


def write_outputs(tl: Timeline, out: str | os.PathLike[str], *, title: str = "") -> dict[str, str]:
    """``timeline.csv`` (every sample) and ``timeline.png`` (predicted against true terrain, over the samples that
    got a prediction) in the folder ``out``."""
    folder = Path(out)
    csv_path = write_timeline_csv(tl, folder / "timeline.csv")
    png = folder / "timeline.png"
    got = tl.predicted  # as the printed accuracy: over the samples that got a prediction
    plot_timeline(tl.time[got], tl.truth[got], tl.label[got], png, labels=tl.classes, title=title)
    return {"timeline_csv": str(csv_path), "timeline_png": str(png)}


# ---------------------------------------------------------------------------------------------------- terrain map
def map_timeline(
    tl: Timeline,
    rec: Recording,
    clf: StreamingClassifier,
    *,
    resolution: float = DEFAULT_RESOLUTION,
    width: float = DEFAULT_EXTENT,
    height: float = DEFAULT_EXTENT,
    origin: tuple[float, float] | None = None,
    frame: str = "odom",
    floor: float = DEFAULT_FLOOR,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    spatial: float = DEFAULT_SPATIAL,
    snapshots: MapSnapshots | None = None,
) -> tuple[TerrainMap, Footprints]:
    """The terrain map of a replay: each window ``clf`` classified (not "unknown", no problem) fused into the
    cells under its stance feet (:mod:`proprioterrain.terrain_map`), with ``clf``'s cost map. Also returns the
    footprints, for :func:`~proprioterrain.terrain_map.map_cell_accuracy` and the figure's path. ``spatial`` is
    the coupling of the spatial prior between neighbouring cells (:class:`~proprioterrain.terrain_map.TerrainMap`);
    ``snapshots`` collects the map at its rate while it is built."""
    feet = footprints(rec.names, rec.values, frame=frame)
    tmap = TerrainMap(
        clf.classes, clf.costs, window=clf.window, resolution=resolution, width=width, height=height,
        origin=origin, floor=floor, frame=frame, min_confidence=min_confidence, spatial=spatial,
    )  # fmt: skip
    use = tl.predicted & (tl.reason == "") & (tl.label != UNKNOWN)
    fused = fuse_series(
        tmap, feet, tl.probabilities, use, resets=tl.sample == RESET, skipped=tl.sample == SKIPPED, after=snapshots
    )
    return fused, feet


class MapSnapshots:
    """The map as a node's map timer sees it: a snapshot every ``1/rate`` s of recording time (at the first
    sample at or after each tick) once something is mapped, with the time of the last window fused (NaN: none).

    Pass it to :func:`map_timeline`; ``taken`` holds (sample index, layers, last fused time)."""

    def __init__(self, times: NDArray[np.float64], rate: float) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"map rate must be a positive number of Hz, got {rate}")
        self.times = times
        self.period = 1.0 / rate
        self.taken: list[tuple[int, MapLayers, float]] = []
        self._next = float(times[0]) + self.period if len(times) else math.inf
        self._fused = 0
        self._last_fused = math.nan

    def __call__(self, i: int, tmap: TerrainMap) -> None:
        t = float(self.times[i])
        if tmap.n_fused != self._fused:
            self._fused, self._last_fused = tmap.n_fused, t
        if t < self._next:
            return
        while self._next <= t:
            self._next += self.period
        if tmap.origin is not None:
            self.taken.append((i, tmap.layers(), self._last_fused))


def map_accuracy(layers: MapLayers, feet: Footprints, tl: Timeline) -> float | None:
    """:func:`~proprioterrain.terrain_map.map_cell_accuracy` against the replay's true labels (None unlabelled)."""
    return map_cell_accuracy(layers, feet, tl.truth)


def write_map_npz(layers: MapLayers, path: str | os.PathLike[str]) -> Path:
    """The map's layers and grid metadata (:meth:`MapLayers.to_arrays`) as an ``.npz``, atomically."""
    target = Path(path)
    with atomic_path(target) as tmp, tmp.open("wb") as fh:
        arrays: dict[str, Any] = layers.to_arrays()
        np.savez_compressed(fh, **arrays)
    return target


def read_map_npz(path: str | os.PathLike[str]) -> MapLayers:
    """A map written by :func:`write_map_npz`."""
    with np.load(Path(path), allow_pickle=False) as data:
        return MapLayers.from_arrays({k: data[k] for k in data.files})


def write_map_png(layers: MapLayers, feet: Footprints, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """The class layer with the path walked (the mean stance-foot position of each sample) as a PNG."""
    from proprioterrain.plots import plot_map

    has = feet.stance.any(axis=1)
    centre = np.where(feet.stance[..., None], feet.points, 0.0).sum(axis=1)
    path_xy = centre[has] / feet.stance[has].sum(axis=1, keepdims=True)
    return plot_map(layers, path, path_xy, title=title)
