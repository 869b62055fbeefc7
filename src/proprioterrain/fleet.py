"""The offline phase over a fleet's bags and recordings: one task per file, on an :class:`~.cluster.Executor`.

An adapter over the cluster, the feature store and the core. Tasks are module-level functions of small frozen
jobs, so a worker needs only this package installed; what travels back is small: a line about each ingested bag,
each recording's rate and signal names, per-partition statistics and the selected columns (``train``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from proprioterrain.cluster import Executor, Failure, Outcome
from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec, Windows, resolve_window, window_features
from proprioterrain.model import TerrainModel

__all__ = [
    "IngestJob",
    "Part",
    "RecordingInfo",
    "evaluate_windows",
    "ingest_fleet",
    "part_windows",
    "scan_recordings",
    "train_fleet",
]


# ---------------------------------------------------------------------------------------------------- ingest
@dataclass(frozen=True)
class IngestJob:
    """One bag or log → one labelled Parquet recording."""

    source: Path
    target: Path
    terrain: str | None = None
    speed: float | None = None
    topics: Mapping[str, str] | None = None
    joint_prefix: str | None = None
    strict: bool = False


def ingest_one(job: IngestJob) -> str:
    """Read, label and atomically write one input; a line describing it."""
    from proprioterrain.io import write_recording
    from proprioterrain.spot.ingest import describe, read_input

    rec = read_input(job.source, topics=job.topics, joint_prefix=job.joint_prefix, speed=job.speed, strict=job.strict)
    if job.terrain is not None:
        rec = rec.with_labels(np.full(len(rec), job.terrain.strip(), dtype=object))
    write_recording(rec, job.target)
    return describe(rec)


def ingest_fleet(
    paths: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    ex: Executor,
    *,
    terrain: str | None = None,
    speed: float | None = None,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    strict: bool = False,
    report: Callable[[Path, Path, str], None] | None = None,
    on_failure: Callable[[Failure], None] | None = None,
    progress: bool = True,
) -> Outcome[str]:
    """One task per input. A bad input is a failure and the others go on (unlike :func:`ingest`'s all or
    nothing); a worker killed mid-write has its task run again elsewhere, and its temporary file is removed."""
    from proprioterrain.io import remove_temporaries
    from proprioterrain.spot.ingest.batch import output_name, plan_ingest

    inputs = plan_ingest(paths, terrain=terrain, speed=speed)
    out = Path(out_dir)
    jobs = [IngestJob(p, out / output_name(p), terrain, speed, topics, joint_prefix, strict) for p in inputs]

    def done(i: int, line: str) -> None:
        if report is not None:
            report(jobs[i].source, jobs[i].target, line)

    try:
        return ex.run(
            ingest_one,
            jobs,
            names=[str(p) for p in inputs],
            description="ingesting",
            on_result=done,
            on_failure=on_failure,
            progress=progress,
        )
    finally:
        for job in jobs:
            remove_temporaries(job.target)


# ---------------------------------------------------------------------------------------------------- features
@dataclass(frozen=True)
class RecordingInfo:
    """What the client needs of a recording before features: its rate and signals (and whether it is labelled)."""

    path: str
    source: str
    rate_hz: float
    names: tuple[str, ...]
    labelled: bool


def scan_one(path: str) -> RecordingInfo:
    from proprioterrain.io import read_recording

    rec = read_recording(path)
    return RecordingInfo(path, rec.meta.source or path, rec.measured_rate, tuple(rec.names), rec.is_labelled)


def scan_recordings(paths: Sequence[str], ex: Executor, *, progress: bool = True) -> list[RecordingInfo]:
    """Every recording read once on the cluster; one :class:`InputError` naming every unreadable one."""
    from proprioterrain.io import expand_paths

    files = [str(f) for f in expand_paths(paths)]
    outcome = ex.run(scan_one, files, description="reading recordings", progress=progress and len(files) > 3)
    outcome.raise_failures("recordings")
    return outcome.done()


@dataclass(frozen=True)
class Part:
    """One recording's windows at a feature configuration, read from ``cache`` when given (and stored there)."""

    path: str
    spec: FeatureSpec
    window: int
    stride: int | None = None
    cache: str | None = None

    @property
    def step(self) -> int:
        """The stride in samples: the window itself when none is given (the paper's S = N for training)."""
        return self.window if self.stride is None else self.stride


def _computed(part: Part, spec: FeatureSpec) -> Windows:
    """The windows of the part's recording at the features of ``spec`` (the part's, or some of them)."""
    from proprioterrain.io import read_recording

    rec = read_recording(part.path)
    missing = [s for s in spec.signals if s not in rec.names]
    if missing:
        raise InputError(f"{part.path}: lacks the signals {', '.join(missing[:3])}")
    return window_features(rec, spec, part.window, part.stride)


def part_windows(part: Part) -> tuple[Windows, str]:
    """The part's windows and where they came from (``"computed"``, or the feature store's status)."""
    if part.cache is None:
        return _computed(part, part.spec), "computed"
    from proprioterrain.feature_store import FeatureStore

    return FeatureStore(Path(part.cache)).windows(
        part.path, part.spec, part.window, part.step, lambda: _computed(part, part.spec)
    )


def part_columns(part: Part, features: Sequence[str]) -> Windows:
    """The part's windows at only ``features``: read from the feature store when it holds the part, else
    computed alone (a :class:`~proprioterrain.features.FeaturePlan` of them: the bits of the full computation)."""
    if part.cache is not None:
        from proprioterrain.feature_store import FeatureStore

        stored = FeatureStore(Path(part.cache)).columns(part.path, part.spec, part.window, part.step, features)
        if stored is not None:
            return stored
    return _computed(part, FeatureSpec.from_names(features))


def part_status(part: Part) -> str:
    """Fill the feature store for one part; only the status travels back."""
    return part_windows(part)[1]


def training_windows(part: Part) -> Windows:
    """The ``load`` of :func:`~proprioterrain.model.train_partitioned`: the part's labelled, pure windows."""
    return part_windows(part)[0].training()


def training_columns(part: Part, features: tuple[str, ...]) -> Windows:
    """The ``load_columns`` of :func:`~proprioterrain.model.train_partitioned` (pass 2): the part's labelled,
    pure windows at only the selected features."""
    return part_columns(part, features).training()


def fill_cache(parts: Sequence[Part], ex: Executor, *, progress: bool = True) -> dict[str, int]:
    """Every part's features in the store (computed only where missing or bad); counts of each status."""
    outcome = ex.run(part_status, parts, names=[p.path for p in parts], description="features", progress=progress)
    outcome.raise_failures("recordings")
    counts = {"hit": 0, "computed": 0, "recomputed": 0}
    for status in outcome.done():
        counts[status] += 1
    return counts


# ---------------------------------------------------------------------------------------------------- train
def train_fleet(
    paths: Sequence[str],
    ex: Executor,
    *,
    window: int | str,
    families: str | Sequence[str] = "paper",
    cache: str | os.PathLike[str] | None = None,
    progress: bool = True,
    on_cache: Callable[[dict[str, int]], None] | None = None,
    **fit: Any,
) -> TerrainModel:
    """``train`` over recordings on disk, one partition per recording: features are computed (or read from the
    feature store) on the workers, and only statistics and the selected columns come back.

    ``fit`` holds ``train_partitioned``'s options (n_features, variance, n_neighbors, scale, classifier, ...).
    """
    from proprioterrain.model import shared_rate, shared_spec, train_partitioned

    infos = scan_recordings(paths, ex, progress=progress)
    rate = shared_rate([i.rate_hz for i in infos], [i.source for i in infos])
    spec = shared_spec([i.names for i in infos], families)
    n = resolve_window(window, rate)
    store = None if cache is None else str(cache)
    parts = [Part(i.path, spec, n, None, store) for i in infos]
    if store is not None:
        counts = fill_cache(parts, ex, progress=progress)
        if on_cache is not None:
            on_cache(counts)
    mapper, reducer = (ex.map, ex.map_reduce) if ex.distributed else (None, None)
    return train_partitioned(parts, training_windows, load_columns=training_columns, mapper=mapper, reducer=reducer,
                             window=n, rate_hz=rate, spec=spec, **fit)  # fmt: skip


# ---------------------------------------------------------------------------------------------------- evaluate
def evaluate_windows(
    paths: Sequence[str],
    model: TerrainModel,
    ex: Executor,
    *,
    stride: int | None = None,
    cache: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> tuple[list[RecordingInfo], Windows]:
    """The labelled windows of every recording at the model's features, computed on the workers (or read from
    the feature store); only the model's columns come back."""
    infos = scan_recordings(paths, ex, progress=progress)
    for info in infos:
        model.check_rate(info.rate_hz, name=info.path)
    spec = model.spec
    store = None if cache is None else str(cache)
    parts = [Part(i.path, spec, model.window, stride, store) for i in infos]
    outcome = ex.run(_labelled_columns, parts, names=[p.path for p in parts], description="features", progress=progress)
    outcome.raise_failures("recordings")
    wins = [replace(w, groups=np.full(len(w), g, dtype=np.intp)) for g, w in enumerate(outcome.done())]
    return infos, Windows.concat(wins)


def _labelled_columns(part: Part) -> Windows:
    return part_windows(part)[0].labelled()
