"""Mergeable window statistics: the whole front of the model (FCQ, scaler, PCA) from sums over partitions.

FCQ's relevance (ANOVA F) and redundancy (Pearson r), standardisation and PCA need only per-class counts and
means and the pooled within-class co-moment (scatter) matrix of the candidate features. :class:`WindowStats`
holds those for any set of windows; two of them add up exactly (Chan et al.'s pairwise update, float64), so the
statistics of a fleet are the sum of those of its recordings and the memory of a fit no longer depends on the
number of windows. Two extra facts per column reproduce the in-memory FCQ's degenerate-data policies exactly:
its range (constant columns) and which earlier column it equals in every row (exact duplicates).

Equality with the in-memory fit holds up to float rounding: the same ranking wherever no two FCQ scores tie
within rounding, scaler and components within ~1e-12. Where the in-memory F of a column that is constant within
every class is noise of order 1e-16 (or negative), this path computes it exactly (infinite, or 0 when the
column is constant): rankings can then differ, by design, in favour of the exact value.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain.errors import InputError
from proprioterrain.selection import FCQResult, _check_k, rank_from_gram

__all__ = ["TREE_BLOCK", "Front", "WindowStats", "fit_front", "sum_stats", "tree_reduce", "tree_split"]

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True, eq=False)
class WindowStats:
    """Sufficient statistics of labelled feature windows (``p`` columns, ``c`` classes).

    ``counts[c]`` windows of class ``c`` with column means ``means[c]``; ``scatter`` is the pooled within-class
    co-moment ``sum_c sum_i (x_i - mean_c)(x_i - mean_c)^T``; ``minimum`` / ``maximum`` per column (±inf when
    empty); ``twins[j]`` is the first column equal to column ``j`` in every row (``j`` itself if none).
    """

    counts: NDArray[np.int64]
    means: NDArray[np.float64]
    scatter: NDArray[np.float64]
    minimum: NDArray[np.float64]
    maximum: NDArray[np.float64]
    twins: NDArray[np.intp]

    @classmethod
    def empty(cls, n_columns: int, n_classes: int) -> WindowStats:
        """The statistics of no windows: the identity of ``+``."""
        return cls(
            counts=np.zeros(n_classes, dtype=np.int64),
            means=np.zeros((n_classes, n_columns)),
            scatter=np.zeros((n_columns, n_columns)),
            minimum=np.full(n_columns, np.inf),
            maximum=np.full(n_columns, -np.inf),
            twins=np.zeros(n_columns, dtype=np.intp),  # no rows: every column equals the first
        )

    @classmethod
    def from_windows(cls, X: ArrayLike, y_idx: ArrayLike, n_classes: int) -> WindowStats:
        """Statistics of the rows of ``X`` (finite values) with class indices ``y_idx`` in ``[0, n_classes)``."""
        Xa = np.asarray(X, dtype=np.float64)
        y = np.asarray(y_idx, dtype=np.intp).ravel()
        if Xa.ndim != 2 or y.shape != (Xa.shape[0],):
            raise InputError(f"window statistics need X (n, p) and y (n,), got {Xa.shape} and {y.shape}")
        if y.size and (y.min() < 0 or y.max() >= n_classes):
            raise InputError(f"class indices must lie in [0, {n_classes}), got {y.min()}..{y.max()}")
        if not np.isfinite(Xa).all():
            raise InputError("window statistics need finite feature values")
        n, p = Xa.shape
        if n == 0:
            return cls.empty(p, n_classes)
        counts = np.bincount(y, minlength=n_classes).astype(np.int64)
        means = np.zeros((n_classes, p))
        scatter = np.zeros((p, p))
        for c in np.flatnonzero(counts).tolist():
            Xc = Xa if counts[c] == n else Xa[y == c]  # a part is often one terrain: no copy then
            mean = Xc.mean(axis=0)
            centred = Xc - mean
            residual = centred.mean(axis=0)  # one refinement step: the two-pass mean's residual
            centred -= residual
            means[c] = mean + residual
            scatter += centred.T @ centred
            del centred
        return cls(
            counts=counts,
            means=means,
            scatter=(scatter + scatter.T) / 2,
            minimum=Xa.min(axis=0),
            maximum=Xa.max(axis=0),
            twins=_twins(Xa),
        )

    @property
    def n_columns(self) -> int:
        return int(self.scatter.shape[0])

    @property
    def n_classes(self) -> int:
        return int(self.counts.size)

    @property
    def n(self) -> int:
        """Number of windows."""
        return int(self.counts.sum())

    def __add__(self, other: WindowStats) -> WindowStats:
        """The statistics of both sets of windows together (Chan's pairwise merge, per class)."""
        if not isinstance(other, WindowStats):
            return NotImplemented
        if other.scatter.shape != self.scatter.shape or other.counts.shape != self.counts.shape:
            raise InputError(
                f"cannot add window statistics of {self.n_columns} columns × {self.n_classes} classes and "
                f"{other.n_columns} × {other.n_classes}"
            )
        na, nb = self.counts.astype(np.float64), other.counts.astype(np.float64)
        n = na + nb
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(n > 0, nb / n, 0.0)
            weight = np.where(n > 0, na * nb / n, 0.0)
        delta = other.means - self.means
        means = self.means + delta * share[:, None]
        scaled = delta * np.sqrt(weight)[:, None]
        scatter = self.scatter + other.scatter + scaled.T @ scaled
        return WindowStats(
            counts=self.counts + other.counts,
            means=means,
            scatter=(scatter + scatter.T) / 2,
            minimum=np.minimum(self.minimum, other.minimum),
            maximum=np.maximum(self.maximum, other.maximum),
            twins=_merge_twins(self.twins, other.twins),
        )

    def with_classes(self, positions: Sequence[int], n_classes: int) -> WindowStats:
        """These statistics with class ``i`` moved to ``positions[i]`` of ``n_classes`` (absent classes empty):
        how partitions that saw different terrains are put on one class list before they are added."""
        pos = np.asarray(positions, dtype=np.intp)
        if pos.shape != (self.n_classes,) or len(set(pos.tolist())) != pos.size:
            raise InputError(f"need {self.n_classes} distinct class positions, got {list(positions)}")
        counts = np.zeros(n_classes, dtype=np.int64)
        means = np.zeros((n_classes, self.n_columns))
        counts[pos], means[pos] = self.counts, self.means
        return WindowStats(counts, means, self.scatter, self.minimum, self.maximum, self.twins)

    def select(self, columns: Sequence[int] | NDArray[np.intp]) -> WindowStats:
        """The statistics of a subset of the columns, in the given order."""
        cols = np.asarray(columns, dtype=np.intp)
        twins = self.twins[cols]
        first = {int(t): i for i, t in reversed(list(enumerate(twins.tolist())))}
        return WindowStats(
            counts=self.counts,
            means=self.means[:, cols],
            scatter=self.scatter[np.ix_(cols, cols)],
            minimum=self.minimum[cols],
            maximum=self.maximum[cols],
            twins=np.array([first[int(t)] for t in twins.tolist()], dtype=np.intp),
        )

    # ------------------------------------------------------------------ what follows from them
    @property
    def mean(self) -> NDArray[np.float64]:
        """Column means over every window."""
        n = self.n
        if n == 0:
            raise InputError("no windows")
        return np.asarray((self.counts.astype(np.float64) @ self.means) / n)

    def total_scatter(self) -> NDArray[np.float64]:
        """``sum_i (x_i - mean)(x_i - mean)^T`` over every window: within-class plus between-class scatter."""
        offsets = (self.means - self.mean) * np.sqrt(self.counts.astype(np.float64))[:, None]
        total = self.scatter + offsets.T @ offsets
        return np.asarray((total + total.T) / 2)

    def constant(self) -> NDArray[np.bool_]:
        """Columns holding one value in every window."""
        return np.asarray(self.minimum == self.maximum)

    def duplicate(self) -> NDArray[np.bool_]:
        """Non-constant columns equal in every window to an earlier column (FCQ never selects them)."""
        return np.asarray((self.twins != np.arange(self.n_columns)) & ~self.constant())

    def relevance(self) -> NDArray[np.float64]:
        """One-way ANOVA F of every column against the classes (0 where undefined), as FCQ reads it."""
        n, present = self.n, self.counts > 0
        k = int(present.sum())
        counts = self.counts[present].astype(np.float64)
        between = (counts[:, None] * (self.means[present] - self.mean) ** 2).sum(axis=0)
        within = np.diagonal(self.scatter).copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            f_values = (between / (k - 1)) / (within / (n - k))
        return np.asarray(np.where(np.isnan(f_values), 0.0, f_values))

    def fcq_ranking(self, k: int | None = None) -> FCQResult:
        """:func:`proprioterrain.selection.fcq_ranking` of the windows these statistics describe."""
        if k is not None:
            _check_k(k, "k")
        if int((self.counts > 0).sum()) < 2:
            raise InputError("FCQ selection needs at least two classes in y (ANOVA F is undefined for one class)")
        gram = self.total_scatter()
        norms = np.sqrt(np.diagonal(gram)).copy()
        norms[norms == 0] = 1.0
        constant = self.constant()
        norms[constant] = 1.0
        return rank_from_gram(gram, norms, self.relevance(), constant, self.duplicate(), k)

    def scaler(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``StandardScaler``'s ``mean_`` and ``scale_`` (population std; 1 for columns it deems constant)."""
        n, mean = self.n, self.mean
        var = np.diagonal(self.total_scatter()) / n
        eps = np.finfo(np.float64).eps
        near_constant = var <= n * eps * var + (n * mean * eps) ** 2  # scikit-learn's _is_constant_feature
        scale = np.sqrt(var)
        scale[near_constant] = 1.0
        return mean, scale

    def pca(
        self, shift: NDArray[np.float64], scale: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``PCA(svd_solver="full")`` of the columns as ``(x - shift) / scale``: mean, components, variance ratio.

        The eigenvectors of the covariance are the right singular vectors of the centred data; their signs
        follow scikit-learn's ``svd_flip(u_based_decision=False)`` (largest-magnitude entry of each positive).
        """
        n = self.n
        if n < 2:
            raise InputError("PCA needs at least two windows")
        mean = (self.mean - shift) / scale
        cov = self.total_scatter() / np.outer(scale, scale) / (n - 1)
        values, vectors = np.linalg.eigh(cov)
        order = np.argsort(values)[::-1]
        values = np.clip(values[order], 0.0, None)
        components = vectors[:, order].T
        n_keep = min(n, self.n_columns)
        values, components = values[:n_keep], components[:n_keep]
        biggest = np.argmax(np.abs(components), axis=1)
        signs = np.sign(components[np.arange(components.shape[0]), biggest])
        components = components * signs[:, None]
        total = values.sum()
        ratio = values / total if total > 0 else np.zeros_like(values)
        return np.asarray(mean), np.ascontiguousarray(components), np.asarray(ratio)


TREE_BLOCK = 8
"""Parts per block of the reduction tree: balanced within a block, the blocks' sums added in turn."""


def tree_split(lo: int, hi: int) -> int:
    """Where the reduction tree of items ``[lo, hi)`` (two or more) splits them: up to :data:`TREE_BLOCK` items,
    in halves (the left one no smaller); more, before the last block (blocks start at multiples of it).

    The one definition of the tree's shape, which depends only on the number of items: every
    :data:`~proprioterrain.model.Reducer` builds it, so a sum comes out bit-identical in process and on any
    number of workers. Balanced blocks, chained: a merge runs as soon as its inputs exist, while the partial
    sums waiting at once stay bounded by the block's depth (a balanced tree of ``P`` items keeps up to
    log2 ``P`` of them), so a worker's memory does not grow with the number of parts."""
    if hi - lo <= TREE_BLOCK:
        return (lo + hi + 1) // 2
    return lo + (hi - lo - 1) // TREE_BLOCK * TREE_BLOCK


def tree_reduce(f: Callable[[T], R], merge: Callable[[R, R], R], items: Sequence[T]) -> R:
    """The in-process :data:`~proprioterrain.model.Reducer`: ``merge(tree(left half), tree(right half))``, down
    to ``f(item)``, depth first, so at most about log2(len(items)) partial results are held at once."""
    if not items:
        raise InputError("nothing to reduce")

    def node(lo: int, hi: int) -> R:
        if hi - lo == 1:
            return f(items[lo])
        mid = tree_split(lo, hi)
        return merge(node(lo, mid), node(mid, hi))

    return node(0, len(items))


def sum_stats(stats: Iterable[WindowStats]) -> WindowStats:
    """The sum of many statistics, added in :func:`tree_reduce`'s tree."""
    items = list(stats)
    if not items:
        raise InputError("no window statistics to add")
    return tree_reduce(lambda s: s, operator.add, items)


@dataclass(frozen=True, eq=False)
class Front:
    """Standardisation and PCA of selected columns, as :class:`~proprioterrain.model.TerrainModel` holds them."""

    scale_mean: NDArray[np.float64]
    scale_std: NDArray[np.float64]
    pca_mean: NDArray[np.float64]
    components: NDArray[np.float64]
    explained_variance_ratio: NDArray[np.float64]


def fit_front(stats: WindowStats, *, scale: bool = True) -> Front:
    """Scaler (or none) and full PCA of the windows ``stats`` describe (every component; the caller cuts)."""
    if scale:
        mu, sd = stats.scaler()
    else:
        mu, sd = np.zeros(stats.n_columns), np.ones(stats.n_columns)
    pca_mean, components, ratio = stats.pca(mu, sd)
    return Front(mu, sd, pca_mean, components, ratio)


def _twins(X: NDArray[np.float64]) -> NDArray[np.intp]:
    """For each column of ``X``, the first column holding the same values in every row (``+ 0.0`` folds -0.0)."""
    first: dict[bytes, int] = {}
    cols = np.ascontiguousarray((X + 0.0).T)
    return np.array([first.setdefault(col.tobytes(), j) for j, col in enumerate(cols)], dtype=np.intp)


def _merge_twins(a: NDArray[np.intp], b: NDArray[np.intp]) -> NDArray[np.intp]:
    """Columns equal in both sets of rows: those twinned in both; each mapped to the first of its kind."""
    first: dict[tuple[int, int], int] = {}
    return np.array(
        [first.setdefault(key, j) for j, key in enumerate(zip(a.tolist(), b.tolist(), strict=True))], dtype=np.intp
    )
