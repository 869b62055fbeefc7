"""The neighbour vote, in one place: the batch model, the streaming classifier and the tuning search count it here.

Neighbour class labels arrive as ``(..., k)`` arrays, nearest first. The rules are scikit-learn's
``KNeighborsClassifier``: plain vote fractions, inverse-distance weights as ``weights="distance"`` (a query on a
training point gives the exact matches all the weight) and ties going to the class listed first; novelty is the
mean neighbour distance over a threshold. :func:`vote_one` applies the same rules to a single query in plain
Python, for the streaming hot path (numpy's per-call overhead costs more than the arithmetic for k ≈ 5); the tests
hold it equal to the array functions.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "class_sums",
    "distance_fractions",
    "distance_weights",
    "majority",
    "novelty",
    "vote_fractions",
    "vote_one",
]


def class_sums(neigh_labels: ArrayLike, n_classes: int, weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """Per-class sum of ``weights`` (1 per neighbour when None) over the last axis: ``(..., n_classes)``."""
    lab = np.asarray(neigh_labels, dtype=np.intp)
    *lead, k = lab.shape
    rows = math.prod(lead)
    # one bincount for every row at once: row r's classes are shifted into bins r·n_classes … r·n_classes + n − 1
    flat = (lab.reshape(rows, k) + (np.arange(rows, dtype=np.intp) * n_classes)[:, None]).ravel()
    w = None if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    sums = np.bincount(flat, weights=w, minlength=rows * n_classes)
    return np.asarray(sums, dtype=np.float64).reshape(*lead, n_classes)


def vote_fractions(neigh_labels: ArrayLike, n_classes: int) -> NDArray[np.float64]:
    """Share of the neighbours voting for each class (rows sum to 1)."""
    lab = np.asarray(neigh_labels, dtype=np.intp)
    return class_sums(lab, n_classes) / lab.shape[-1]


def distance_weights(dist: ArrayLike) -> NDArray[np.float64]:
    """``1/d`` per neighbour; a row with an exact match (d = 0) weighs its exact matches 1 and the rest 0."""
    d = np.asarray(dist, dtype=np.float64)
    exact = d == 0.0
    inverse = 1.0 / np.where(exact, 1.0, d)
    return np.where(exact.any(axis=-1, keepdims=True), exact.astype(np.float64), inverse)


def distance_fractions(neigh_labels: ArrayLike, dist: ArrayLike, n_classes: int) -> NDArray[np.float64]:
    """Inverse-distance-weighted vote fractions (rows sum to 1), as scikit-learn's ``weights="distance"``."""
    w = distance_weights(dist)
    sums = class_sums(neigh_labels, n_classes, w)
    return sums / w.sum(axis=-1, keepdims=True)


def majority(scores: ArrayLike) -> NDArray[np.intp]:
    """The winning class index of each row of vote scores (ties → the class listed first)."""
    return np.asarray(np.argmax(scores, axis=-1), dtype=np.intp)


def novelty(dist: ArrayLike, threshold: float) -> NDArray[np.float64]:
    """Mean neighbour distance relative to the training set's ``threshold``: above 1 is unusual."""
    return np.asarray(np.asarray(dist, dtype=np.float64).mean(axis=-1) / threshold)


def vote_one(
    neigh_labels: list[int], dist: list[float], n_classes: int, threshold: float
) -> tuple[list[float], list[float], int, float]:
    """One query's vote fractions, distance-weighted fractions, winning class and novelty (nearest first)."""
    k = len(neigh_labels)
    counts = [0] * n_classes
    for v in neigh_labels:
        counts[v] += 1
    weights = [1.0 if d == 0.0 else 0.0 for d in dist] if dist[0] == 0.0 else [1.0 / d for d in dist]
    weighted = [0.0] * n_classes
    for v, w in zip(neigh_labels, weights, strict=True):
        weighted[v] += w
    total = sum(weights)
    best = counts.index(max(counts))  # ties → the class listed first, as argmax
    return [c / k for c in counts], [w / total for w in weighted], best, sum(dist) / k / threshold
