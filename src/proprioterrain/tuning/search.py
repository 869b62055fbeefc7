"""The grid search over the paper's four knobs: one window's shared-work scores, the grid, and the search."""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.preprocessing import StandardScaler

from proprioterrain import _parallel, vote
from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec
from proprioterrain.model import Mapper, candidate_spec, common_rate, n_components_for
from proprioterrain.selection import fcq_ranking
from proprioterrain.signals import Recording
from proprioterrain.tuning.neighbours import prefix_neighbours
from proprioterrain.tuning.speed import SpeedTable, speed_bands, window_speeds
from proprioterrain.tuning.splits import FIT, SPLITS, VALIDATION, split_windows, time_blocks

__all__ = [
    "DEFAULT_FEATURES",
    "DEFAULT_NEIGHBORS",
    "DEFAULT_VARIANCES",
    "DEFAULT_WINDOWS",
    "Grid",
    "GridScores",
    "TuneResult",
    "parse_knob",
    "pool_grids",
    "score_grid",
    "split_accuracy",
    "tune",
]

DEFAULT_WINDOWS = "3:30"
DEFAULT_FEATURES = "1:all"
DEFAULT_VARIANCES = "0.50:0.99:0.01"
DEFAULT_NEIGHBORS = "1:15:2"


def _vote_accuracy(
    neigh_labels: NDArray[np.intp], y_val: NDArray[np.intp], ks: Sequence[int], n_classes: int
) -> NDArray[np.float64]:
    """Accuracy of the majority vote of the first k neighbours for each k: ``(..., len(ks))``.

    ``neigh_labels`` is ``(..., n_val, kmax)``, nearest first; the vote is :mod:`proprioterrain.vote`'s, as the
    model's.
    """
    pred = np.stack([vote.majority(vote.class_sums(neigh_labels[..., :k], n_classes)) for k in ks])
    correct = pred == y_val
    return np.asarray(np.moveaxis(correct.mean(axis=-1), 0, -1), dtype=np.float64)


# ---------------------------------------------------------------------------------------------------- one window
@dataclass(frozen=True)
class GridScores:
    """Validation accuracy for every (K, variance, k): ``accuracy[i, j, l]``; ``components[i, j]`` kept.

    ``usable`` is how many candidate features FCQ can rank (non-constant, no duplicate, F > 0); every K beyond
    it selects the same features.
    """

    features: tuple[int, ...]
    variances: tuple[float, ...]
    neighbors: tuple[int, ...]
    accuracy: NDArray[np.float64]
    components: NDArray[np.intp]
    usable: int = 0

    def best(self) -> tuple[int, float, int, float]:
        """(K, variance, k, accuracy) of the best cell; ties go to fewer features, lower variance, smaller k."""
        flat = int(np.argmax(self.accuracy))  # first maximum in C order = the tie rule above
        i, j, l_ = np.unravel_index(flat, self.accuracy.shape)
        return self.features[i], self.variances[j], self.neighbors[l_], float(self.accuracy[i, j, l_])


def score_grid(
    X_train: NDArray[np.float64],
    y_train: NDArray[np.str_] | NDArray[np.intp],
    X_val: NDArray[np.float64],
    y_val: NDArray[np.str_] | NDArray[np.intp],
    *,
    features: Sequence[int],
    variances: Sequence[float],
    neighbors: Sequence[int],
    scale: bool = True,
    progress: Callable[[], None] | None = None,
    workers: int = 1,
) -> GridScores:
    """Validation accuracy of the pipeline at every (K, variance, k) of the grid, fitted on the training side.

    Each cell equals fitting :class:`~proprioterrain.model.TerrainClassifier` with those settings on
    ``X_train`` and scoring it on ``X_val`` (up to exact distance ties). ``progress`` is called once per K;
    ``workers`` threads serve the low-dimensional neighbour searches.
    """
    if not len(features) or not len(variances) or not len(neighbors):
        raise InputError("every knob needs at least one value to try")
    Xa = np.asarray(X_train, dtype=np.float64)
    Xb = np.asarray(X_val, dtype=np.float64)
    if Xa.ndim != 2 or Xb.ndim != 2 or Xa.shape[1] != Xb.shape[1]:
        raise InputError(f"training and validation features differ in shape: {Xa.shape} vs {Xb.shape}")
    if min(features) < 1 or min(neighbors) < 1 or not all(0.0 < v <= 1.0 for v in variances):
        raise InputError("features and neighbours must be ≥ 1 and variances in (0, 1]")
    if Xb.shape[0] == 0:
        raise InputError("no validation windows to score on")
    classes, ytr = np.unique(np.asarray(y_train), return_inverse=True)
    lookup = {c: i for i, c in enumerate(classes.tolist())}
    yva = np.array([lookup.get(c, -1) for c in np.asarray(y_val).tolist()], dtype=np.intp)
    kmax = max(neighbors)
    if kmax > Xa.shape[0]:
        raise InputError(f"k = {kmax} exceeds the {Xa.shape[0]} training windows")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="asked for .* features", category=UserWarning)
        ranking, _, _ = fcq_ranking(Xa, ytr, max(features))
    if ranking.size == 0:
        raise InputError("no feature is relevant to the labels (all F statistics are zero)")
    Za, Zb = Xa[:, ranking], Xb[:, ranking]
    if scale:  # per column, so fitted once for every K (the very scaler TerrainClassifier fits)
        scaler = StandardScaler().fit(Za)
        Za, Zb = scaler.transform(Za), scaler.transform(Zb)
    mean = Za.mean(axis=0)  # PCA centres the (scaled) training windows
    Za, Zb = Za - mean, Zb - mean
    cov = Za.T @ Za / max(Za.shape[0] - 1, 1)
    acc = np.zeros((len(features), len(variances), len(neighbors)))
    comps = np.zeros((len(features), len(variances)), dtype=np.intp)
    done: dict[int, tuple[NDArray[np.float64], NDArray[np.intp]]] = {}
    for i, K in enumerate(features):
        eff = min(int(K), ranking.size)
        if eff not in done:
            done[eff] = _score_features(Za, Zb, cov, eff, ytr, yva, variances, neighbors, classes.size, workers)
        acc[i], comps[i] = done[eff]
        if progress is not None:
            progress()
    return GridScores(
        tuple(int(K) for K in features),
        tuple(float(v) for v in variances),
        tuple(int(k) for k in neighbors),
        acc,
        comps,
        int(ranking.size),
    )


def pool_grids(grids: Sequence[GridScores], n_val: Sequence[int]) -> GridScores:
    """The grids of several validation splits as one: each cell's accuracy pooled over every split's validation
    windows (``n_val`` of each), so the best cell is chosen on all of them rather than on one noisy split.

    The grids must share their knobs; ``components`` are the first split's, ``usable`` the fewest.
    """
    if not grids or len(grids) != len(n_val):
        raise ValueError("pool_grids needs one validation size per grid")
    first = grids[0]
    if any((g.features, g.variances, g.neighbors) != (first.features, first.variances, first.neighbors) for g in grids):
        raise ValueError("pooled grids must share their features, variances and neighbours")
    weights = np.asarray(n_val, dtype=np.float64)
    acc = np.tensordot(weights / weights.sum(), np.stack([g.accuracy for g in grids]), axes=1)
    return replace(first, accuracy=acc, usable=min(g.usable for g in grids))


def _score_features(
    Za: NDArray[np.float64],
    Zb: NDArray[np.float64],
    cov: NDArray[np.float64],
    K: int,
    ytr: NDArray[np.intp],
    yva: NDArray[np.intp],
    variances: Sequence[float],
    neighbors: Sequence[int],
    n_classes: int,
    workers: int,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Accuracy (variances × neighbours) and component counts at the first K ranked features."""
    eigval, eigvec = np.linalg.eigh(cov[:K, :K])
    eigval, eigvec = np.clip(eigval[::-1], 0.0, None), eigvec[:, ::-1]
    ratio = eigval / eigval.sum() if eigval.sum() > 0 else np.full(K, 1.0 / K)
    rank = min(K, Za.shape[0])  # PCA of n rows has at most n components
    comps = np.array([min(n_components_for(ratio, float(v)), rank) for v in variances], dtype=np.intp)
    dims = sorted(set(comps.tolist()))
    width = dims[-1]
    Pa = Za[:, :K] @ eigvec[:, :width]
    Pb = Zb[:, :K] @ eigvec[:, :width]
    neigh = prefix_neighbours(Pa, Pb, dims, max(neighbors), workers=workers)
    by_dim = _vote_accuracy(ytr[neigh], yva, neighbors, n_classes)  # (len(dims), len(neighbors))
    return by_dim[np.searchsorted(dims, comps)], comps


# ---------------------------------------------------------------------------------------------------- the grid
def _expand(text: str, name: str, convert: Callable[[str], float]) -> list[float]:
    values: list[float] = []
    for item in text.split(","):
        item = item.strip()
        parts = item.split(":")
        try:
            if len(parts) == 1:
                values.append(convert(parts[0]))
                continue
            if len(parts) not in (2, 3):
                raise ValueError
            start, stop = convert(parts[0]), convert(parts[1])
            step = convert(parts[2]) if len(parts) == 3 else None
        except ValueError:
            raise InputError(f"{name} {text!r}: expected a value, a list a,b,c or a range start:stop[:step]") from None
        if step is None:  # one sample, feature or neighbour; a hundredth of variance
            step = 0.01 if name == "variances" else 1.0
        if step <= 0 or stop < start:
            raise InputError(f"{name} {text!r}: empty range (need start ≤ stop and a positive step)")
        n = math.floor((stop - start) / step + 1e-9) + 1
        values += [round(start + i * step, 10) for i in range(n)]
    return values


def parse_knob(text: str, name: str, *, rate_hz: float = math.nan, n_candidates: int = 0) -> tuple[Any, ...]:
    """The values a grid option names, sorted and distinct.

    ``windows``: samples (``3:30``, ``9,15``) or seconds with ``s`` (``0.2s:1.8s``, step ``0.1s``) at ``rate_hz``;
    ``features``: counts, ``all`` = ``n_candidates`` (``1:all``); ``variances``: fractions (``0.50:0.99:0.01``);
    ``neighbors``: counts (``1:15:2``). Empty or impossible ranges raise a one-line :class:`InputError`.
    """

    def number(token: str) -> float:
        token = token.strip().lower()
        if name == "windows" and token.endswith("s"):
            if not rate_hz > 0:
                raise InputError(f"windows {text!r}: seconds need a known sampling rate")
            return float(round(float(token[:-1]) * rate_hz))  # whole samples, endpoints and step alike
        if name == "features" and token == "all":
            return float(n_candidates)
        return float(token)

    values = _expand(text, name, number)
    if name == "variances":
        out: tuple[Any, ...] = tuple(sorted({round(v, 6) for v in values}))
        if not out or out[0] <= 0.0 or out[-1] > 1.0:
            raise InputError(f"variances {text!r}: thresholds must lie in (0, 1]")
        return out
    ints = tuple(sorted({round(v) for v in values}))
    if not ints:
        raise InputError(f"{name} {text!r}: no values")
    low = {"windows": 2, "features": 1, "neighbors": 1}[name]
    if ints[0] < low:
        raise InputError(f"{name} {text!r}: values must be ≥ {low}, got {ints[0]}")
    if name == "features" and ints[-1] > n_candidates:
        raise InputError(f"features {text!r}: {ints[-1]} exceeds the {n_candidates} candidate features")
    return ints


@dataclass(frozen=True)
class Grid:
    """The values tried for each knob: windows in samples, feature counts, variance thresholds, neighbours."""

    windows: tuple[int, ...]
    features: tuple[int, ...]
    variances: tuple[float, ...]
    neighbors: tuple[int, ...]

    @property
    def size(self) -> int:
        return len(self.windows) * len(self.features) * len(self.variances) * len(self.neighbors)

    @classmethod
    def parse(
        cls,
        *,
        rate_hz: float,
        n_candidates: int,
        windows: str | None = None,
        features: str | None = None,
        variances: str | None = None,
        neighbors: str | None = None,
    ) -> Grid:
        """The grid the option texts name (``None`` = the default: N 3–30, every K, 0.50–0.99, k 1–15 odd)."""
        return cls(
            parse_knob(windows or DEFAULT_WINDOWS, "windows", rate_hz=rate_hz),
            parse_knob(features or DEFAULT_FEATURES, "features", n_candidates=n_candidates),
            parse_knob(variances or DEFAULT_VARIANCES, "variances"),
            parse_knob(neighbors or DEFAULT_NEIGHBORS, "neighbors"),
        )

    def describe(self) -> str:
        def span(values: Sequence[Any]) -> str:
            return f"{values[0]}" if len(values) == 1 else f"{values[0]}–{values[-1]} ({len(values)})"

        return (
            f"windows {span(self.windows)}, features {span(self.features)}, variances {span(self.variances)}, "
            f"k {span(self.neighbors)}"
        )


# ---------------------------------------------------------------------------------------------------- search
@dataclass(frozen=True)
class TuneResult:
    """Validation accuracy of every configuration: ``accuracy[n, i, j, l]`` over (window, K, variance, k)."""

    grid: Grid
    rate_hz: float
    accuracy: NDArray[np.float64]
    components: NDArray[np.intp]
    n_fit: tuple[int, ...]
    n_val: tuple[int, ...]
    split: str
    seconds: float
    candidates: tuple[str, ...]
    usable: tuple[int, ...] = ()
    workers: int = 1
    info: dict[str, Any] = field(default_factory=dict)
    speed: SpeedTable | None = None

    def best_index(self) -> tuple[int, int, int, int]:
        """Index of the best cell; ties go to the shorter window, fewer features, lower variance, smaller k."""
        n, i, j, l_ = np.unravel_index(int(np.argmax(self.accuracy)), self.accuracy.shape)
        return int(n), int(i), int(j), int(l_)

    def best(self) -> dict[str, Any]:
        n, i, j, l_ = self.best_index()
        g = self.grid
        return {
            "window": g.windows[n],
            "window_seconds": g.windows[n] / self.rate_hz,
            "features": g.features[i],
            "variance": g.variances[j],
            "neighbors": g.neighbors[l_],
            "components": int(self.components[n, i, j]),
            "accuracy": float(self.accuracy[n, i, j, l_]),
        }

    def table(self) -> dict[str, NDArray[Any]]:
        """Every configuration as columns (window, window_s, features, variance, neighbors, components, accuracy)."""
        g = self.grid
        shape = self.accuracy.shape
        n, i, j, l_ = (a.ravel() for a in np.indices(shape))
        win = np.asarray(g.windows)[n]
        return {
            "window": win,
            "window_s": np.round(win / self.rate_hz, 4),
            "features": np.asarray(g.features)[i],
            "variance": np.asarray(g.variances)[j],
            "neighbors": np.asarray(g.neighbors)[l_],
            "components": self.components[n, i, j],
            "accuracy": self.accuracy.ravel(),
        }


Task = tuple[int, NDArray[np.float64], NDArray[np.str_], NDArray[np.float64], NDArray[np.str_]]


def _score_job(task: Task, subset: Sequence[int], grid: Grid, scale: bool) -> tuple[int, tuple[int, ...], GridScores]:
    """One window's grid over some of the feature counts (worker side; reports one tick per K)."""
    n, Xa, ya, Xb, yb = task
    features = [grid.features[i] for i in subset]
    scores = score_grid(
        Xa,
        ya,
        Xb,
        yb,
        features=features,
        variances=grid.variances,
        neighbors=grid.neighbors,
        scale=scale,
        progress=lambda: _parallel.report(1),
    )
    return n, tuple(subset), scores


def _score_packed(job: tuple[Task, Sequence[int], Grid, bool]) -> tuple[int, tuple[int, ...], GridScores]:
    """:func:`_score_job` of one packed job (what a mapper's tasks receive)."""
    return _score_job(*job)


def _jobs(tasks: Sequence[Task], n_features: int, workers: int) -> list[tuple[int, list[int]]]:
    """(task, feature-count indices) jobs, heaviest first; big windows are split over K so the cores stay busy."""
    cost = [t[1].shape[0] * t[3].shape[0] for t in tasks]
    target = sum(cost) / (4 * workers)
    jobs: list[tuple[float, int, list[int]]] = []
    for i, c in enumerate(cost):
        parts = max(1, min(n_features, math.ceil(c / target)))
        jobs += [(c / parts, i, list(range(p, n_features, parts))) for p in range(parts)]
    return [(i, subset) for _, i, subset in sorted(jobs, key=lambda j: -j[0])]


def _run_tasks(
    tasks: list[Task],
    grid: Grid,
    scale: bool,
    workers: int,
    progress: Callable[[int], None] | None,
    mapper: Mapper | None = None,
) -> dict[int, GridScores]:
    """Score every window's grid, in ``workers`` processes or inline when 1, or as tasks of ``mapper`` (split as
    for ``workers``); keyed by window index."""
    if mapper is None and (workers <= 1 or len(tasks) * len(grid.features) <= 1):  # inline; threads serve k-d
        tick = (lambda: progress(1)) if progress else None
        out: dict[int, GridScores] = {}
        for n, Xa, ya, Xb, yb in tasks:
            out[n] = score_grid(
                Xa,
                ya,
                Xb,
                yb,
                features=grid.features,
                variances=grid.variances,
                neighbors=grid.neighbors,
                scale=scale,
                progress=tick,
                workers=workers,
            )
        return out
    shape = (len(grid.features), len(grid.variances), len(grid.neighbors))
    acc = {t[0]: np.zeros(shape) for t in tasks}
    comps = {t[0]: np.zeros(shape[:2], dtype=np.intp) for t in tasks}
    usable = dict.fromkeys(acc, 0)

    def take(_: int, result: tuple[int, tuple[int, ...], GridScores]) -> None:
        n, subset, scores = result
        acc[n][list(subset)] = scores.accuracy
        comps[n][list(subset)] = scores.components
        usable[n] = max(usable[n], scores.usable)

    jobs = [(tasks[i], subset, grid, scale) for i, subset in _jobs(tasks, shape[0], workers)]
    if mapper is not None:
        for result in mapper(_score_packed, jobs):
            take(0, result)
            if progress:
                progress(len(result[1]))
        return {n: GridScores(grid.features, grid.variances, grid.neighbors, acc[n], comps[n], usable[n]) for n in acc}
    _parallel.run_processes(
        _score_job,
        jobs,
        workers=workers,
        on_result=take,
        on_message=(lambda ticks: progress(len(ticks))) if progress else None,
        start_method="fork" if sys.platform.startswith("linux") else None,
        blas_threads=1,  # one BLAS thread per process: the processes already fill the cores
    )
    return {n: GridScores(grid.features, grid.variances, grid.neighbors, acc[n], comps[n], usable[n]) for n in acc}


def tune(
    recordings: Sequence[Recording],
    grid: Grid,
    *,
    spec: FeatureSpec | None = None,
    split: str = "grouped",
    block_seconds: float = 5.0,
    validation: float = 0.2,
    seed: int = 0,
    scale: bool = True,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    mapper: Mapper | None = None,
    speed_edges: Sequence[float] | None = None,
) -> TuneResult:
    """Score every configuration of ``grid`` on a validation split of the labelled recordings.

    ``speed_edges`` (m/s) also scores the grid on each speed band's validation windows alone and learns the
    speed → N table (:class:`~proprioterrain.tuning.speed.SpeedTable`, in :attr:`TuneResult.speed`).
    ``progress(done, total)`` counts (window, K) pairs. ``workers`` processes (default: one per core) share the
    windows, the costliest split over K; each cell equals refitting the classifier there (:func:`score_grid`).
    ``mapper`` (e.g. a Dask cluster's) runs those jobs instead, split for ``workers`` of its workers.
    """
    spec = spec or candidate_spec(recordings)
    rate = common_rate(recordings)
    started = time.perf_counter()
    blocks = None
    if split == "grouped":
        longest = max(grid.windows)
        if round(block_seconds * rate) < longest:
            raise InputError(f"time blocks of {block_seconds:g} s are shorter than the {longest}-sample window")
        blocks = time_blocks(recordings, block_seconds, validation=validation, seed=seed)
    elif split != "random":
        raise InputError(f"unknown split {split!r} (choose {' or '.join(SPLITS)})")
    if max(grid.features) > len(spec.names):
        raise InputError(f"features: {max(grid.features)} exceeds the {len(spec.names)} candidate features")
    tasks: list[Task] = []
    band_tasks: list[Task] = []  # keyed len(windows)·(1 + band) + window
    band_val = np.zeros((0 if speed_edges is None else len(speed_edges) + 1, len(grid.windows)), dtype=np.intp)
    n_fit: list[int] = []
    n_val: list[int] = []
    for n, N in enumerate(grid.windows):
        win, sides = split_windows(recordings, spec, N, split=split, blocks=blocks, validation=validation, seed=seed)
        fit, val = sides == FIT, sides == VALIDATION
        if max(grid.neighbors) > int(fit.sum()):
            raise InputError(
                f"neighbors: k = {max(grid.neighbors)} exceeds the {int(fit.sum())} training windows at N = {N}"
            )
        tasks.append((n, win.X[fit], win.labels[fit], win.X[val], win.labels[val]))
        n_fit.append(int(fit.sum()))
        n_val.append(int(val.sum()))
        if speed_edges is not None:  # the band's validation windows against the same fitted windows
            band = speed_bands(window_speeds(recordings, win, N)[val], speed_edges)
            X_val, y_val = win.X[val], win.labels[val]
            for b in range(len(speed_edges) + 1):
                band_val[b, n] = int((band == b).sum())
                if band_val[b, n]:
                    key = len(grid.windows) * (1 + b) + n
                    band_tasks.append((key, win.X[fit], win.labels[fit], X_val[band == b], y_val[band == b]))
    tasks += band_tasks
    total = len(tasks) * len(grid.features)
    count = [0]

    def advance(k: int) -> None:
        count[0] += k
        if progress:
            progress(count[0], total)

    n_workers = min(workers or os.cpu_count() or 1, len(tasks) * len(grid.features))
    scores = _run_tasks(tasks, grid, scale, n_workers, advance, mapper)
    n_windows = len(grid.windows)
    acc = np.stack([scores[n].accuracy for n in range(n_windows)])
    comps = np.stack([scores[n].components for n in range(n_windows)])
    speed = None
    if speed_edges is not None:
        band_acc = np.full(band_val.shape, np.nan)
        for b, n in zip(*np.nonzero(band_val), strict=True):
            band_acc[b, n] = float(scores[n_windows * (1 + int(b)) + int(n)].accuracy.max())
        speed = SpeedTable(tuple(float(e) for e in speed_edges), tuple(grid.windows), band_acc, band_val)
    return TuneResult(
        grid=grid,
        rate_hz=rate,
        accuracy=acc,
        components=comps,
        n_fit=tuple(n_fit),
        n_val=tuple(n_val),
        split=split,
        seconds=time.perf_counter() - started,
        candidates=tuple(spec.names),
        usable=tuple(scores[n].usable for n in range(n_windows)),
        workers=n_workers,
        info={
            "block_seconds": block_seconds if split == "grouped" else None,
            "validation": validation,
            "seed": seed,
            "scale": scale,
        },
        speed=speed,
    )


def split_accuracy(
    recordings: Sequence[Recording],
    config: dict[str, Any],
    *,
    split: str,
    spec: FeatureSpec | None = None,
    block_seconds: float = 5.0,
    validation: float = 0.2,
    seed: int = 0,
    scale: bool = True,
) -> float:
    """Validation accuracy of one configuration (``window``, ``features``, ``variance``, ``neighbors``)."""
    spec = spec or candidate_spec(recordings)
    N = int(config["window"])
    blocks = time_blocks(recordings, block_seconds, validation=validation, seed=seed) if split == "grouped" else None
    win, sides = split_windows(recordings, spec, N, split=split, blocks=blocks, validation=validation, seed=seed)
    fit, val = sides == FIT, sides == VALIDATION
    scores = score_grid(
        win.X[fit],
        win.labels[fit],
        win.X[val],
        win.labels[val],
        features=[int(config["features"])],
        variances=[float(config["variance"])],
        neighbors=[int(config["neighbors"])],
        scale=scale,
    )
    return float(scores.accuracy[0, 0, 0])
