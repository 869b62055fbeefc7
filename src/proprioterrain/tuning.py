"""Tuning the paper's four knobs (window N, features K, variance threshold, k) on a validation split, by reuse.

The search scores every configuration of a grid exactly as refitting
:class:`~proprioterrain.model.TerrainClassifier` there would, but shares the work between configurations:

* features are computed once per window N, and one FCQ ranking per N serves every K (its prefixes);
* standardisation is fitted once per N (it is per column) and PCA once per (N, K): the eigen-decomposition of the
  top-left K × K block of one covariance matrix; a variance threshold only chooses how many components to keep;
* neighbours are searched once per component count at the largest k, and the votes counted for every k; the
  searches for the successive component counts of one (N, K) share their work (:func:`prefix_neighbours`);
* the windows N are scored in parallel processes.

Validation splits that do not leak: adjacent windows of one recording are near-duplicates, so a random subset of
windows (the paper's validation set) inflates validation accuracy. The default split (:class:`TimeBlocks`) cuts
each recording into contiguous time blocks, puts whole blocks on one side (stratified by terrain) and drops the
windows that straddle a fit/validation boundary; ``split="random"`` is the paper's.
"""

from __future__ import annotations

import itertools
import math
import os
import queue as queue_mod
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.blas import dgemm
from scipy.spatial import cKDTree
from sklearn.preprocessing import StandardScaler

from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec, Windows, window_features
from proprioterrain.model import candidate_spec, common_rate, n_components_for
from proprioterrain.selection import fcq_ranking
from proprioterrain.signals import UNLABELLED, Recording

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DEFAULT_FEATURES",
    "DEFAULT_NEIGHBORS",
    "DEFAULT_VARIANCES",
    "DEFAULT_WINDOWS",
    "SPLITS",
    "Grid",
    "GridScores",
    "TimeBlocks",
    "TuneResult",
    "knob_figures",
    "parse_knob",
    "prefix_neighbours",
    "random_sides",
    "score_grid",
    "split_accuracy",
    "split_windows",
    "time_blocks",
    "tune",
]

DEFAULT_WINDOWS = "3:30"
DEFAULT_FEATURES = "1:all"
DEFAULT_VARIANCES = "0.50:0.99:0.01"
DEFAULT_NEIGHBORS = "1:15:2"
SPLITS = ("grouped", "random")

FIT, VALIDATION, DROPPED = 0, 1, -1

_TREE_DIMS = 8  # up to this many components a k-d tree beats the blocked brute-force search
_CHUNK_PAIRS = 1 << 21  # query × training distances held at once by the brute-force search (16 MB)
_SPARES = 2  # neighbours followed per query, as a multiple of k: the spares tighten the next block's bound
_FIRST_SPAN = 4  # components per block at first; the span doubles while the candidates per query average
_GROW_BELOW, _SHRINK_ABOVE = 1, 3  # fewer than 1·m and halves above 3·m (m = the neighbours followed)
_MIN_ROWS = 32  # a bucket of fewer queries is padded together with the next bucket
_SLACK = 1e-9  # relative margin on the pruning bounds: Gram-form distances carry ~1e-15 rounding


# ---------------------------------------------------------------------------------------------------- neighbours
def prefix_neighbours(
    train: NDArray[np.float64], query: NDArray[np.float64], dims: Sequence[int], k: int, *, workers: int = 1
) -> NDArray[np.intp]:
    """Indices of the ``k`` nearest training rows of every query row, nearest first, in each prefix space.

    ``dims`` are ascending component counts ``c``; distances in space ``c`` use the first ``c`` columns
    (Euclidean). Returns shape ``(len(dims), n_query, k)``. Exact, and much cheaper than one search per ``c``:
    distances only grow with ``c``, so the distances at one ``c`` bound those at the next and only the few
    training rows that can still be among the nearest are re-examined (see :func:`_brute_prefix`).
    """
    A = np.ascontiguousarray(train, dtype=np.float64)
    B = np.ascontiguousarray(query, dtype=np.float64)
    cs = [int(c) for c in dims]
    nt, nq = A.shape[0], B.shape[0]
    if k < 1 or k > nt:
        raise InputError(f"k = {k} needs between 1 and the {nt} training windows")
    if any(b <= a for a, b in itertools.pairwise(cs)) or (cs and not 1 <= cs[0] <= cs[-1] <= A.shape[1]):
        raise ValueError(f"dims must ascend within 1..{A.shape[1]}, got {cs}")
    out = np.empty((len(cs), nq, k), dtype=np.intp)
    m = min(nt, _SPARES * k)
    top: NDArray[np.intp] | None = None
    j = 0
    while j < len(cs) and cs[j] <= _TREE_DIMS and nq:
        c = cs[j]
        _, idx = cKDTree(A[:, :c]).query(B[:, :c], k=m, workers=workers)
        top = np.asarray(idx, dtype=np.intp).reshape(nq, m)
        out[j] = top[:, :k]
        j += 1
    if j < len(cs) and nq:
        rows = max(1, _CHUNK_PAIRS // nt)
        for a in range(0, nq, rows):
            b = min(nq, a + rows)
            out[j:, a:b] = _brute_prefix(A, B[a:b], cs[j:], k, m, None if top is None else top[a:b])
    return out


def _augmented(X: NDArray[np.float64], a: int, b: int, *, query: bool) -> NDArray[np.float64]:
    """Columns ``a:b`` of ``X`` extended so that ``train_aug @ query_aug.T`` is the squared distance there."""
    block = X[:, a:b]
    out = np.empty((X.shape[0], b - a + 2), order="F")
    sq = np.einsum("ij,ij->i", block, block)
    if query:
        out[:, : b - a] = -2.0 * block
        out[:, -2] = 1.0
        out[:, -1] = sq
    else:
        out[:, : b - a] = block
        out[:, -2] = sq
        out[:, -1] = 1.0
    return out


def _accumulate(
    D: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64], a: int, b: int, beta: float
) -> None:
    """``D = beta·D + squared distances between query rows B and training rows A over columns a:b``, in place."""
    # D is C-ordered (query × train), so D.T is the Fortran-ordered (train × query) array BLAS updates in place
    dgemm(
        1.0,
        _augmented(A, a, b, query=False),
        _augmented(B, a, b, query=True),
        beta=beta,
        c=D.T,
        trans_b=True,
        overwrite_c=True,
    )


def _sq_gap(
    B: NDArray[np.float64], A: NDArray[np.float64], idx: NDArray[np.intp], a: int, b: int
) -> NDArray[np.float64]:
    """Squared distance over columns ``a:b`` between each query row and its training rows ``idx`` (nq × w)."""
    if b <= a:
        return np.zeros(idx.shape)
    diff = A[idx, a:b] - B[:, None, a:b]
    return np.einsum("qwc,qwc->qw", diff, diff)


def _block_nearest(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    qi: NDArray[np.intp],
    xi: NDArray[np.intp],
    base: NDArray[np.float64],
    rows: NDArray[np.intp],
    level: int,
    steps: Sequence[int],
    m: int,
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The ``m`` nearest of each query's candidates at each component count of a block, nearest first.

    ``qi``/``xi``/``base`` list the candidate pairs (query-major) and their squared distances at ``level``;
    ``rows`` are the queries to serve. Candidates are padded to one width (pads are +inf); the distances at
    every step of the block come from one cumulative sum over the block's components.
    Returns arrays of shape ``(len(steps), len(rows), m)``.
    """
    counts = np.bincount(qi, minlength=B.shape[0])[rows]
    width = max(m, int(counts.max()))
    starts = np.cumsum(counts) - counts
    local = np.full(B.shape[0], -1, dtype=np.intp)
    local[rows] = np.arange(rows.size)
    r = local[qi]
    pos = np.arange(qi.size) - starts[r]
    index = np.zeros((rows.size, width), dtype=np.intp)
    values = np.full((rows.size, width), np.inf)
    index[r, pos] = xi
    values[r, pos] = base
    S = len(steps)
    all_values = np.empty((S, rows.size, width))
    span = steps[-1] - level
    if span:
        # (component, query, candidate) layout: every gather and the running sum run over contiguous memory
        gap = np.ascontiguousarray(A[:, level : steps[-1]].T)[:, index]
        gap -= np.ascontiguousarray(B[rows, level : steps[-1]].T)[:, :, None]
        gap *= gap
        for t in range(1, span):
            gap[t] += gap[t - 1]
    for s_, c in enumerate(steps):
        if c == level:
            all_values[s_] = values
        else:
            np.add(values, gap[c - level - 1], out=all_values[s_])
    flat_values = all_values.reshape(S * rows.size, width)
    lane = np.arange(S * rows.size)[:, None]
    if width > m:
        part = np.argpartition(flat_values, m - 1, axis=1)[:, :m]
        flat_index = index.ravel()[part + (lane % rows.size) * width]
        flat_values = flat_values.ravel()[part + lane * width]
    else:
        flat_index = np.broadcast_to(index, (S, rows.size, width)).reshape(S * rows.size, width)
    order = np.argsort(flat_values, axis=1) + lane * m
    shape = (S, rows.size, m)
    return flat_index.ravel()[order].reshape(shape), flat_values.ravel()[order].reshape(shape)


def _brute_prefix(
    A: NDArray[np.float64], B: NDArray[np.float64], cs: Sequence[int], k: int, m: int, top: NDArray[np.intp] | None
) -> NDArray[np.intp]:
    """:func:`prefix_neighbours` by blocked brute force for one chunk of queries (all of ``cs`` > tree dims).

    ``D`` holds squared distances of every (query, training) pair at a level ``L``. For a block of the next
    component counts up to ``ce``, the ``m`` current best of each query, measured at ``ce``, bound its k-th
    neighbour distance at every ``c <= ce`` from above (distances grow with ``c``); a training row whose
    distance at ``L`` already exceeds that bound can be none of the ``k`` nearest anywhere in the block. The
    few remaining candidates are followed through the block (:func:`_block_nearest`); ``D`` then moves to
    ``ce`` by one BLAS call. Queries with many candidates (outliers, far from everything) are padded apart.
    """
    nq, nt = B.shape[0], A.shape[0]
    out = np.empty((len(cs), nq, k), dtype=np.intp)
    level = cs[0]
    D = np.empty((nq, nt))
    _accumulate(D, A, B, 0, level, 0.0)
    if top is None:
        top = np.argpartition(D, m - 1, axis=1)[:, :m] if m < nt else np.tile(np.arange(nt), (nq, 1))
    top = np.array(top, dtype=np.intp)
    top_values = np.take_along_axis(D, top, 1)
    top_level = level
    span = _FIRST_SPAN
    i = 0
    while i < len(cs):
        e = i
        while e + 1 < len(cs) and cs[e + 1] - level <= span:
            e += 1
        steps = cs[i : e + 1]
        ce = steps[-1]
        at_end = top_values + _sq_gap(B, A, top, top_level, ce)
        bound = np.partition(at_end, k - 1, axis=1)[:, k - 1]
        bound += _SLACK * np.abs(bound) + 1e-300
        flat = np.flatnonzero(bound[:, None] >= D)  # query-major order
        qi, xi = np.divmod(flat, nt)
        base = D.ravel()[flat]
        counts = np.bincount(qi, minlength=nq)
        # queries padded together when their candidate counts are within a factor of two (outliers have many)
        bucket = np.ceil(np.log2(np.maximum(counts, m) / m)).astype(np.intp)
        ids, sizes = np.unique(bucket, return_counts=True)
        for b_, next_b, size in zip(ids[:-1].tolist(), ids[1:].tolist(), sizes[:-1].tolist(), strict=True):
            if size < _MIN_ROWS:  # too few queries to be worth a pass of their own: pad them with the next
                bucket[bucket == b_] = next_b
        for b_ in np.unique(bucket).tolist():
            rows = np.flatnonzero(bucket == b_)
            per_chunk = max(1, _CHUNK_PAIRS // (m * 2**b_ * max(1, ce - level)))
            in_bucket = bucket[qi] == b_
            for a in range(0, rows.size, per_chunk):
                part = rows[a : a + per_chunk]
                sel = in_bucket if part.size == rows.size else in_bucket & np.isin(qi, part)
                idx, vals = _block_nearest(A, B, qi[sel], xi[sel], base[sel], part, level, steps, m)
                out[i : e + 1, part] = idx[:, :, :k]
                top[part], top_values[part] = idx[-1], vals[-1]
        top_level = ce
        if e + 1 < len(cs):
            _accumulate(D, A, B, level, ce, 1.0)
            level = ce
        mean = flat.size / max(nq, 1)
        span = min(64, span * 2) if mean < _GROW_BELOW * m else max(1, span // 2) if mean > _SHRINK_ABOVE * m else span
        i = e + 1
    return out


def _vote_accuracy(
    neigh_labels: NDArray[np.intp], y_val: NDArray[np.intp], ks: Sequence[int], n_classes: int
) -> NDArray[np.float64]:
    """Accuracy of the majority vote of the first k neighbours for each k: ``(..., len(ks))``.

    ``neigh_labels`` is ``(..., n_val, kmax)``, nearest first; a tie goes to the lowest class index (as the
    argmax of :meth:`TerrainModel.vote_fractions` and scikit-learn's KNN).
    """
    *lead, nq, kmax = neigh_labels.shape
    lab = np.moveaxis(neigh_labels, -1, 0).reshape(kmax, -1)  # (kmax, everything else): votes run down axis 0
    rows = [k - 1 for k in ks]
    best = np.zeros((len(ks), lab.shape[1]), dtype=np.int16)
    pred = np.zeros(best.shape, dtype=np.intp)
    for c in range(n_classes):
        count = np.cumsum(lab == c, axis=0, dtype=np.int16)[rows]
        better = count > best  # strictly: on a tie the lower class keeps the vote
        pred[better] = c
        np.maximum(best, count, out=best)
    correct = pred.reshape(len(ks), *lead, nq) == y_val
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


# ---------------------------------------------------------------------------------------------------- splits
@dataclass(frozen=True)
class TimeBlocks:
    """A grouped validation split: contiguous time blocks of each recording, whole blocks on one side.

    ``block[r][i]`` is the block of sample ``i`` of recording ``r`` (-1 where unlabelled); blocks never span a
    terrain change; ``validation[b]`` says block ``b`` is validation, ``terrain[b]`` its label.
    """

    block: tuple[NDArray[np.intp], ...]
    terrain: NDArray[np.str_]
    validation: NDArray[np.bool_]
    seconds: float

    def sample_sides(self, recording: int) -> NDArray[np.int8]:
        b = self.block[recording]
        side = np.full(b.size, DROPPED, dtype=np.int8)
        side[b >= 0] = self.validation[b[b >= 0]].astype(np.int8)
        return side

    def sides(self, windows: Windows, window: int) -> NDArray[np.int8]:
        """Per window: FIT or VALIDATION when all its samples are on that side, else DROPPED."""
        out = np.full(len(windows), DROPPED, dtype=np.int8)
        for r in np.unique(windows.groups).tolist():
            rows = np.flatnonzero(windows.groups == r)
            side = self.sample_sides(int(r))
            cum_val = np.concatenate(([0], np.cumsum(side == VALIDATION)))
            cum_fit = np.concatenate(([0], np.cumsum(side == FIT)))
            end = windows.end[rows] + 1
            start = end - window
            n_val = cum_val[end] - cum_val[start]
            n_fit = cum_fit[end] - cum_fit[start]
            out[rows[n_val == window]] = VALIDATION
            out[rows[n_fit == window]] = FIT
        return out


def time_blocks(
    recordings: Sequence[Recording], seconds: float, *, validation: float = 0.2, seed: int = 0
) -> TimeBlocks:
    """Cut every labelled stretch into blocks of ``seconds`` and draw whole blocks for validation.

    Stratified by terrain: each terrain's blocks are shuffled and drawn until about ``validation`` of its samples
    are validation, at least one block on each side (so every terrain needs two blocks or more).
    """
    if not seconds > 0:
        raise InputError(f"block length must be positive, got {seconds} s")
    if not 0.0 < validation < 1.0:
        raise InputError(f"validation fraction must be in (0, 1), got {validation}")
    blocks: list[NDArray[np.intp]] = []
    terrain: list[str] = []
    sizes: list[int] = []
    for rec in recordings:
        labels = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
        size = max(1, round(seconds * rec.rate))
        ids = np.full(len(rec), -1, dtype=np.intp)
        change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        for a, b in zip([0, *change.tolist()], [*change.tolist(), len(rec)], strict=True):
            if labels[a] == UNLABELLED:
                continue
            n_blocks = max(1, (b - a) // size)  # a short tail joins the last block
            first = len(terrain)
            ids[a:b] = first + np.minimum(np.arange(b - a) // size, n_blocks - 1)
            terrain += [str(labels[a])] * n_blocks
            sizes += np.bincount(ids[a:b] - first, minlength=n_blocks).tolist()
        blocks.append(ids)
    terr = np.array(terrain, dtype=np.str_)
    size_arr = np.array(sizes, dtype=np.int64)
    val = np.zeros(terr.size, dtype=bool)
    rng = np.random.default_rng(seed)
    for t in sorted(set(terrain)):
        idx = np.flatnonzero(terr == t)
        if idx.size < 2:
            raise InputError(
                f"terrain {t!r} fills {idx.size} time block of {seconds:g} s; a grouped validation split needs "
                "at least 2 per terrain (record longer, use a shorter block, or --split random)"
            )
        idx = rng.permutation(idx)
        target = validation * size_arr[idx].sum()
        taken = np.searchsorted(np.cumsum(size_arr[idx]), target) + 1
        val[idx[: min(max(1, int(taken)), idx.size - 1)]] = True
    return TimeBlocks(tuple(blocks), terr, val, float(seconds))


def random_sides(labels: NDArray[np.str_], validation: float, seed: int) -> NDArray[np.int8]:
    """The paper's split: a random, per-terrain stratified subset of the windows is validation (leaky)."""
    if not 0.0 < validation < 1.0:
        raise InputError(f"validation fraction must be in (0, 1), got {validation}")
    rng = np.random.default_rng(seed)
    out = np.full(labels.size, FIT, dtype=np.int8)
    for t in np.unique(labels).tolist():
        idx = rng.permutation(np.flatnonzero(labels == t))
        n = min(max(1, round(validation * idx.size)), idx.size - 1)
        out[idx[:n]] = VALIDATION
    return out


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


def split_windows(
    recordings: Sequence[Recording],
    spec: FeatureSpec,
    window: int,
    *,
    split: str = "grouped",
    blocks: TimeBlocks | None = None,
    validation: float = 0.2,
    seed: int = 0,
) -> tuple[Windows, NDArray[np.int8]]:
    """The training windows of N samples and each one's side (FIT, VALIDATION or DROPPED) under ``split``.

    Raises a one-line :class:`InputError` when either side lacks a terrain the other has.
    """
    win = window_features(recordings, spec, window).training()
    if split == "grouped":
        if blocks is None:
            raise ValueError("a grouped split needs its TimeBlocks")
        sides = blocks.sides(win, window)
    elif split == "random":
        sides = random_sides(win.labels, validation, seed)
    else:
        raise InputError(f"unknown split {split!r} (choose {' or '.join(SPLITS)})")
    terrains = np.unique(win.labels)
    if terrains.size < 2:
        raise InputError(f"window {window}: need training windows of at least two terrains, found {terrains.tolist()}")
    for side, name in ((FIT, "training"), (VALIDATION, "validation")):
        present = set(np.unique(win.labels[sides == side]).tolist())
        missing = [t for t in terrains.tolist() if t not in present]
        if missing:
            why = "its blocks are shorter than the window; use longer blocks" if split == "grouped" else "too few"
            raise InputError(f"window {window} samples: no {name} windows of terrain {missing[0]!r} ({why})")
    return win, sides


_QUEUE: Any = None


def _init_worker(progress_queue: Any) -> None:
    global _QUEUE
    _QUEUE = progress_queue
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # one BLAS thread per process: the processes already fill the cores


def _score_job(task: Task, subset: Sequence[int], grid: Grid, scale: bool) -> tuple[int, tuple[int, ...], GridScores]:
    """One window's grid over some of the feature counts (worker side; ticks the progress queue per K)."""
    n, Xa, ya, Xb, yb = task
    tick = (lambda: _QUEUE.put(1)) if _QUEUE is not None else None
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
        progress=tick,
    )
    return n, tuple(subset), scores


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
) -> dict[int, GridScores]:
    """Score every window's grid, in ``workers`` processes or inline when 1; keyed by window index."""
    if workers <= 1 or len(tasks) * len(grid.features) <= 1:  # inline; threads serve the k-d tree queries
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
    import multiprocessing as mp

    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else None)
    ticks = ctx.Queue()
    shape = (len(grid.features), len(grid.variances), len(grid.neighbors))
    acc = {t[0]: np.zeros(shape) for t in tasks}
    comps = {t[0]: np.zeros(shape[:2], dtype=np.intp) for t in tasks}
    usable = dict.fromkeys(acc, 0)
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(ticks,)) as pool:
        pending: set[Future[tuple[int, tuple[int, ...], GridScores]]] = {
            pool.submit(_score_job, tasks[i], subset, grid, scale) for i, subset in _jobs(tasks, shape[0], workers)
        }
        try:
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(ticks, progress)
                for fut in done:
                    n, subset, scores = fut.result()
                    acc[n][list(subset)] = scores.accuracy
                    comps[n][list(subset)] = scores.components
                    usable[n] = max(usable[n], scores.usable)
            _drain(ticks, progress)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
    return {n: GridScores(grid.features, grid.variances, grid.neighbors, acc[n], comps[n], usable[n]) for n in acc}


def _drain(ticks: Any, progress: Callable[[int], None] | None) -> None:
    count = 0
    while True:
        try:
            ticks.get_nowait()
        except queue_mod.Empty:
            break
        count += 1
    if count and progress:
        progress(count)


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
) -> TuneResult:
    """Score every configuration of ``grid`` on a validation split of the labelled recordings.

    ``progress(done, total)`` counts (window, K) pairs. ``workers`` processes (default: one per core) share the
    windows, the costliest split over K; each cell equals refitting the classifier there (:func:`score_grid`).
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
    total = len(grid.windows) * len(grid.features)
    count = [0]

    def advance(k: int) -> None:
        count[0] += k
        if progress:
            progress(count[0], total)

    n_workers = min(workers or os.cpu_count() or 1, len(tasks) * len(grid.features))
    scores = _run_tasks(tasks, grid, scale, n_workers, advance)
    acc = np.stack([scores[n].accuracy for n in range(len(tasks))])
    comps = np.stack([scores[n].components for n in range(len(tasks))])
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
        usable=tuple(scores[n].usable for n in range(len(tasks))),
        workers=n_workers,
        info={
            "block_seconds": block_seconds if split == "grouped" else None,
            "validation": validation,
            "seed": seed,
            "scale": scale,
        },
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


# ---------------------------------------------------------------------------------------------------- figures
def knob_figures(result: TuneResult) -> dict[str, Figure]:
    """PNG-ready figures: accuracy against each knob, and a K × variance heat map at the best window and k.

    Each knob plot shows the best accuracy over all other knobs and the accuracy with the others at their best.
    """
    from matplotlib.figure import Figure

    g = result.grid
    acc = result.accuracy
    n, i, j, l_ = result.best_index()
    knobs = [
        ("window", "window N (samples)", g.windows, 0, acc[:, i, j, l_]),
        ("features", "features K (FCQ mRMR)", g.features, 1, acc[n, :, j, l_]),
        ("variance", "explained-variance threshold", g.variances, 2, acc[n, i, :, l_]),
        ("neighbors", "neighbours k", g.neighbors, 3, acc[n, i, j, :]),
    ]
    figures: dict[str, Figure] = {}
    rate = result.rate_hz

    def to_seconds(x: Any) -> Any:
        return np.asarray(x) / rate

    def to_samples(x: Any) -> Any:
        return np.asarray(x) * rate

    for name, label, values, axis, through_best in knobs:
        fig = Figure(figsize=(6.4, 4.0), dpi=110)
        ax = fig.subplots()
        others = tuple(a for a in range(4) if a != axis)
        ax.plot(values, acc.max(axis=others), "o-", ms=3, label="best over the other knobs")
        ax.plot(values, through_best, "s--", ms=3, label="other knobs at the best configuration")
        ax.set_xlabel(label)
        ax.set_ylabel(f"validation accuracy ({result.split} split)")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        if name == "window":
            sec = ax.secondary_xaxis("top", functions=(to_seconds, to_samples))
            sec.set_xlabel("window (s)")
        fig.tight_layout()
        figures[f"accuracy_vs_{name}.png"] = fig
    fig = Figure(figsize=(7.5, 5.0), dpi=110)
    ax = fig.subplots()
    heat = acc[n, :, :, l_]
    im = ax.imshow(heat, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest")
    xt = np.unique(np.linspace(0, len(g.variances) - 1, min(10, len(g.variances))).round().astype(int))
    yt = np.unique(np.linspace(0, len(g.features) - 1, min(10, len(g.features))).round().astype(int))
    ax.set_xticks(xt, [f"{g.variances[t]:.2f}" for t in xt])
    ax.set_yticks(yt, [str(g.features[t]) for t in yt])
    ax.plot([j], [i], "r*", ms=12, label="best")
    ax.set_xlabel("explained-variance threshold")
    ax.set_ylabel("features K")
    ax.set_title(
        f"validation accuracy at N = {g.windows[n]} ({g.windows[n] / result.rate_hz:.2f} s), k = {g.neighbors[l_]}"
    )
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(im, ax=ax, label="validation accuracy")
    fig.tight_layout()
    figures["heatmap_features_variance.png"] = fig
    return figures
