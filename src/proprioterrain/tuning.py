"""Tuning the paper's knobs on a validation split, by reuse rather than refitting.

For one feature matrix (one window N): a single FCQ ranking serves every K (its prefixes); scaling and PCA
are fitted once per K, and a variance threshold only chooses how many components to keep; neighbours are
searched once at the largest k and the votes counted for every smaller k. The scores equal those of refitting
:class:`~proprioterrain.model.TerrainClassifier` at each configuration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from sklearn.decomposition import PCA
from sklearn.preprocessing import StandardScaler

from proprioterrain.errors import InputError
from proprioterrain.model import n_components_for
from proprioterrain.selection import fcq_ranking

__all__ = ["GridScores", "score_grid"]


@dataclass(frozen=True)
class GridScores:
    """Validation accuracy for every (K, variance, k): ``accuracy[i, j, l]``."""

    features: tuple[int, ...]
    variances: tuple[float, ...]
    neighbors: tuple[int, ...]
    accuracy: NDArray[np.float64]
    components: NDArray[np.intp]

    def best(self) -> tuple[int, float, int, float]:
        """(K, variance, k, accuracy) of the best cell; ties go to fewer features, lower variance, smaller k."""
        flat = int(np.argmax(self.accuracy))  # first maximum in C order = the tie rule above
        i, j, l_ = np.unravel_index(flat, self.accuracy.shape)
        return self.features[i], self.variances[j], self.neighbors[l_], float(self.accuracy[i, j, l_])


def _vote_accuracy(
    neigh_labels: NDArray[np.intp], y_val: NDArray[np.intp], ks: Sequence[int], n_classes: int
) -> NDArray[np.float64]:
    """Accuracy of the majority vote among the first k neighbours, for each k (ties → lowest class index)."""
    n = neigh_labels.shape[0]
    counts = np.zeros((n, n_classes))
    out = np.empty(len(ks))
    done = 0
    rows = np.arange(n)
    for pos, k in sorted(enumerate(ks), key=lambda x: x[1]):
        for col in range(done, k):
            np.add.at(counts, (rows, neigh_labels[:, col]), 1.0)
        done = k
        out[pos] = np.mean(np.argmax(counts, axis=1) == y_val)
    return out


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
) -> GridScores:
    """Validation accuracy of the pipeline at every (K, variance, k) of the grid, fitted on the training side."""
    if not len(features) or not len(variances) or not len(neighbors):
        raise InputError("every knob needs at least one value to try")
    classes, ytr = np.unique(np.asarray(y_train), return_inverse=True)
    lookup = {c: i for i, c in enumerate(classes.tolist())}
    yva = np.array([lookup.get(c, -1) for c in np.asarray(y_val).tolist()], dtype=np.intp)
    kmax = max(neighbors)
    if kmax > X_train.shape[0]:
        raise InputError(f"k = {kmax} exceeds the {X_train.shape[0]} training windows")
    ranking, _, _ = fcq_ranking(X_train, ytr, max(features))
    if ranking.size == 0:
        raise InputError("no feature is relevant to the labels (all F statistics are zero)")
    acc = np.zeros((len(features), len(variances), len(neighbors)))
    comps = np.zeros((len(features), len(variances)), dtype=np.intp)
    for i, K in enumerate(features):
        sel = ranking[: min(K, ranking.size)]
        A, B = X_train[:, sel], X_val[:, sel]
        if scale:
            scaler = StandardScaler().fit(A)
            A, B = scaler.transform(A), scaler.transform(B)
        pca = PCA(svd_solver="full").fit(A)
        Pa, Pb = pca.transform(A), pca.transform(B)
        seen: dict[int, NDArray[np.float64]] = {}
        for j, v in enumerate(variances):
            c = n_components_for(pca.explained_variance_ratio_, v)
            comps[i, j] = c
            if c not in seen:
                _, idx = cKDTree(Pa[:, :c]).query(Pb[:, :c], k=kmax)
                idx = np.asarray(idx).reshape(Pb.shape[0], kmax)
                seen[c] = _vote_accuracy(ytr[idx], yva, neighbors, classes.size)
            acc[i, j] = seen[c]
    return GridScores(tuple(features), tuple(float(v) for v in variances), tuple(neighbors), acc, comps)
