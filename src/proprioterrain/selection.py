"""FCQ mRMR feature selection: ANOVA-F relevance over mean absolute Pearson redundancy.

The paper selects its features with minimum-redundancy maximum-relevance in the FCQ form (F-statistic
relevance, Correlation redundancy, Quotient), as the ``mrmr_selection`` package (0.2.8, ``mrmr_classif``)
computes it. This module reproduces that ranking with NumPy instead of one pandas correlation per candidate
and step, as a scikit-learn selector (so it fits in a ``Pipeline``) that keeps the pick order and the score of
every pick.

The algorithm, for ``k`` features:

1. relevance ``F_j`` = one-way ANOVA F of column ``j`` against the classes (the formula of
   :func:`sklearn.feature_selection.f_classif`, evaluated on centred columns so that large offsets cost no
   digits), NaN counted as 0; columns with ``F <= 0`` are never selected;
2. the first pick is the column of largest ``F``;
3. each later step scores every remaining column ``F_j / mean_s max(|r(j, s)|, 0.001)`` over the selected
   columns ``s`` (``r`` = Pearson correlation) and picks the best; a mean of exactly 1.0 is infinite
   redundancy and scores 0. Ties go to the first column.

Policies where the data are degenerate (``mrmr_selection`` leaves these to float noise):

* constant columns have ``F = 0`` (``f_classif`` itself may return noise for them) and are never selected;
* an exact duplicate of an earlier column (same values in every row) is never selected: it has the same ``F``
  and the same correlations as its twin, so the twin (first column wins ties) is always picked first, after
  which the duplicate's redundancy with it is exactly 1, i.e. infinite: it carries nothing new. Near-copies
  (e.g. ``2 * x + 1``) are not special-cased; their ``|r|`` is clipped to 1;
* asking for more features than are usable (non-constant, not a duplicate, ``F > 0``) warns, like
  ``SelectKBest``, and keeps all usable ones: ``ranking_`` is then shorter than ``n_features``.
"""

from __future__ import annotations

import functools
import warnings
from numbers import Integral
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.base import BaseEstimator
from sklearn.feature_selection import SelectorMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, check_X_y, validate_data
from threadpoolctl import ThreadpoolController

from proprioterrain._parallel import available_cpus
from proprioterrain.errors import InputError

__all__ = ["REDUNDANCY_FLOOR", "FCQSelector", "fcq_ranking", "rank_from_gram"]

REDUNDANCY_FLOOR = 0.001
"""Smallest redundancy of a pair of columns (``mrmr_selection``'s ``FLOOR``): keeps the quotient finite."""

FCQResult = tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]


def fcq_ranking(X: ArrayLike, y: ArrayLike, k: int | None = None) -> FCQResult:
    """Rank the columns of ``X`` by FCQ mRMR for the class labels ``y``.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_columns)
        Candidate features; finite values.
    y : array-like of shape (n_samples,)
        Class labels (at least two classes).
    k : int or None
        How many features to rank; ``None`` ranks every usable one without a warning. Each prefix of the
        ranking is the FCQ selection of that size, so a tuner can fit once with the largest ``k`` and slice.

    Returns
    -------
    ranking : ndarray of int, shape (min(k, n_usable),)
        Column indices in pick order.
    scores : ndarray of float, same shape
        The FCQ score of each pick at its step (the first is its ``F``).
    relevance : ndarray of float, shape (n_columns,)
        ANOVA F of every column (0 for constant columns and where F is NaN).
    """
    X_arr, y_arr = check_X_y(X, y, dtype=np.float64)
    check_classification_targets(y_arr)
    if k is not None:
        _check_k(k, "k")
    return _fcq_ranking(X_arr, y_arr, k)


class FCQSelector(SelectorMixin, BaseEstimator):
    """Select ``n_features`` columns by FCQ mRMR (see the module docstring for the exact rule and policies).

    Parameters
    ----------
    n_features : int, default 22
        How many features to keep (the paper's tuned value is 22).

    Attributes
    ----------
    ranking_ : ndarray of int
        Selected column indices in pick order (may be shorter than ``n_features``).
    scores_ : ndarray of float
        FCQ score of each pick at its step.
    relevance_ : ndarray of float, shape (n_features_in_,)
        ANOVA F of every column (0 for constant columns).
    n_features_in_ : int
        Number of columns seen in ``fit``.
    feature_names_in_ : ndarray of str
        Column names, when ``fit`` was given a DataFrame with string column names.

    ``transform`` returns the selected columns in their original order (as every scikit-learn selector);
    use ``ranking_`` for the pick order.
    """

    def __init__(self, *, n_features: int = 22) -> None:
        self.n_features = n_features

    def fit(self, X: ArrayLike, y: ArrayLike) -> FCQSelector:
        """Rank the columns of ``X`` for the class labels ``y`` and keep the first ``n_features``."""
        _check_k(self.n_features, "n_features")
        X_arr, y_arr = validate_data(self, X, y, dtype=np.float64)
        check_classification_targets(y_arr)
        self.ranking_, self.scores_, self.relevance_ = _fcq_ranking(X_arr, y_arr, int(self.n_features))
        return self

    def _get_support_mask(self) -> NDArray[np.bool_]:
        check_is_fitted(self)
        mask = np.zeros(self.n_features_in_, dtype=bool)
        mask[self.ranking_] = True
        return mask

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.required = True
        return tags


def _check_k(k: object, name: str) -> None:
    if isinstance(k, bool) or not isinstance(k, Integral) or k < 1:
        raise InputError(f"{name} must be a positive integer, got {k!r}")


def _fcq_ranking(X: NDArray[np.float64], y: NDArray[Any], k: int | None) -> FCQResult:
    """FCQ on validated arrays, with BLAS on every core the process may use.

    The Gram matrix of the centred columns is one compute-bound matrix product, which all the cores share.
    """
    with _threadpools().limit(limits=available_cpus(), user_api="blas"):
        return _fcq_steps(X, y, k)


@functools.cache
def _threadpools() -> ThreadpoolController:
    """The process's thread pools, inspected once (that takes ~1 ms; limiting them then takes ~50 µs)."""
    return ThreadpoolController()


def _fcq_steps(X: NDArray[np.float64], y: NDArray[Any], k: int | None) -> FCQResult:
    """The FCQ loop: incremental correlations of the last pick with every column, running redundancy sums."""
    classes, y_codes = np.unique(y, return_inverse=True)
    if classes.size < 2:
        raise InputError("FCQ selection needs at least two classes in y (ANOVA F is undefined for one class)")
    gram, norms, relevance, mean = _gram_and_relevance(X, y_codes.ravel(), classes.size)
    constant = _constant_columns(X, mean)
    duplicate = _exact_duplicates(X, constant)
    return rank_from_gram(gram, norms, relevance, constant, duplicate, k)


def rank_from_gram(
    gram: NDArray[np.float64],
    norms: NDArray[np.float64],
    relevance: NDArray[np.float64],
    constant: NDArray[np.bool_],
    duplicate: NDArray[np.bool_],
    k: int | None,
) -> FCQResult:
    """The FCQ steps from the centred Gram matrix, column norms (1 for constant columns), ANOVA F and the masks
    of constant and exact-duplicate columns: what both the in-memory path and :mod:`proprioterrain.stats` feed.
    ``relevance`` is modified in place (constant columns set to 0)."""
    relevance[constant] = 0.0
    unusable = constant | duplicate
    usable = (relevance > 0) & ~unusable
    n_usable = int(usable.sum())
    if k is None:
        k = n_usable
    elif k > n_usable:
        warnings.warn(
            f"asked for {k} features but only {n_usable} are usable (non-constant, not an exact duplicate, "
            f"F > 0); all {n_usable} are kept",
            UserWarning,
            stacklevel=5,
        )
        k = n_usable
    ranking = np.empty(k, dtype=np.intp)
    scores = np.empty(k, dtype=np.float64)
    if k == 0:
        return ranking, scores, relevance

    # Unusable columns stay in the Gram matrix (dropping them would copy it) but can never be picked.
    available = usable
    redundancy_sum = np.zeros(gram.shape[0])
    step_scores = np.where(available, relevance, -1.0)
    for step in range(k):
        if step > 0:
            last = ranking[step - 1]
            r = np.abs(gram[last]) / (norms * norms[last])
            np.clip(r, REDUNDANCY_FLOOR, 1.0, out=r)
            redundancy_sum += r
            mean_redundancy = redundancy_sum / step
            step_scores = relevance / mean_redundancy
            step_scores[mean_redundancy == 1.0] = 0.0
            step_scores[~available] = -1.0  # below every real score (those are >= 0)
        pick = int(np.argmax(step_scores))  # first maximum: ties go to the first column
        available[pick] = False
        ranking[step], scores[step] = pick, step_scores[pick]
    return ranking, scores, relevance


def _gram_and_relevance(
    X: NDArray[np.float64], y_codes: NDArray[np.intp], n_classes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The Gram matrix of the centred columns, their norms, ANOVA F and the column means, in one pass over ``X``.

    ``gram[a, b] / (norm_a * norm_b)`` is Pearson's r, so every step of the selection reads one row of a
    (columns × columns) matrix instead of the whole data; one matrix product builds it. F is ``f_classif``'s
    one-way ANOVA formula evaluated on the centred columns, which avoids the cancellation ``f_classif`` suffers
    on columns with a large offset.
    """
    n_samples = X.shape[0]
    mean = (np.ones(n_samples) @ X) / n_samples  # BLAS: ~3x faster than X.mean(axis=0)
    one_hot = np.zeros((n_samples, n_classes))
    one_hot[np.arange(n_samples), y_codes] = 1.0
    centred = X - mean
    class_sums = one_hot.T @ centred
    gram = centred.T @ centred
    del centred
    ss_total = np.diagonal(gram).copy()
    class_counts = np.bincount(y_codes, minlength=n_classes).astype(np.float64)
    square_of_sum = class_sums.sum(axis=0) ** 2 / n_samples  # ~0 after centring; kept for the exact formula
    ss_between = (class_sums**2 / class_counts[:, None]).sum(axis=0) - square_of_sum
    ss_within = ss_total - square_of_sum - ss_between
    with np.errstate(divide="ignore", invalid="ignore"):  # one class per sample, or within-class constant
        f_values = (ss_between / (n_classes - 1)) / (ss_within / (n_samples - n_classes))
    relevance = np.where(np.isnan(f_values), 0.0, f_values)
    norms = np.sqrt(ss_total)
    norms[norms == 0] = 1.0  # constant columns (never picked)
    return gram, norms, relevance, mean


def _sample_rows(n_rows: int) -> NDArray[np.intp]:
    """A fixed spread of up to 16 row indices, for cheap exact pre-tests on columns."""
    return np.unique(np.linspace(0, n_rows - 1, 16).astype(np.intp))


def _constant_columns(X: NDArray[np.float64], mean: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Mask of the columns holding one value in every row.

    A constant column is constant after centring too, so only columns whose centred values agree on a few
    sample rows are checked in full, on the original values.
    """
    rows = _sample_rows(X.shape[0])
    centred = X[rows] - mean
    maybe = np.flatnonzero((centred == centred[0]).all(axis=0))
    constant = np.zeros(X.shape[1], dtype=bool)
    constant[maybe] = [bool((X[:, j] == X[0, j]).all()) for j in maybe.tolist()]
    return constant


def _exact_duplicates(X: NDArray[np.float64], skip: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Mask of the columns equal in every row to an earlier column (columns in ``skip`` are ignored).

    Columns are bucketed by their exact values on a few sample rows (``+ 0.0`` folds -0.0 into 0.0) and
    compared in full only within a bucket.
    """
    keys = X[_sample_rows(X.shape[0])].T + 0.0
    duplicate = np.zeros(X.shape[1], dtype=bool)
    buckets: dict[bytes, list[int]] = {}
    for j in np.flatnonzero(~skip).tolist():
        twins = buckets.setdefault(keys[j].tobytes(), [])
        if any(np.array_equal(X[:, t], X[:, j]) for t in twins):
            duplicate[j] = True
        else:
            twins.append(j)
    return duplicate
