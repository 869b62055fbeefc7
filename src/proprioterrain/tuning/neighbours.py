"""Nearest neighbours in every prefix space of one projection: the searches of a PCA sweep sharing their work."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.blas import dgemm
from scipy.spatial import cKDTree

from proprioterrain.errors import InputError

__all__ = ["prefix_neighbours"]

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
