"""Choosing the SVM or LightGBM head and its main hyperparameters on a validation split.

One FCQ ranking at the largest K serves every K (its prefixes, as in :func:`~proprioterrain.tuning.score_grid`);
standardisation is fitted once per K; each configuration is one fit on the fit side and one prediction on the
validation side (the trees stop early on it). The winner is the best validation accuracy, ties to the first in
grid order (K ascending, SVM before trees). Refit the winner on the whole training set with
:class:`~proprioterrain.model.TerrainClassifier`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.classifiers import fit_gbt, fit_svm
from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec
from proprioterrain.model import common_rate, log_columns, log_mask
from proprioterrain.selection import fcq_ranking
from proprioterrain.signals import Recording
from proprioterrain.tuning.splits import FIT, VALIDATION, split_windows, time_blocks

__all__ = ["DEFAULT_HEAD_GRID", "HYPER_KEYS", "HeadSearch", "search_heads", "tune_heads"]

DEFAULT_HEAD_GRID: dict[str, Any] = {
    "features": (30, 60),
    "svm": {"C": (1.0, 10.0), "gamma": (0.25, 0.5)},
    "gbt": {"learning_rate": (0.1,), "num_leaves": (15,), "n_rounds": (600,)},
}
"""The grid the rich pipeline searches (an earlier nested study: C = 100, γ = 2/K, K = all never won)."""


@dataclass(frozen=True)
class HeadSearch:
    """Every configuration tried with its validation accuracy; :meth:`best` is the winner's keyword set."""

    rows: list[dict[str, Any]] = field(default_factory=list)

    def best(self) -> dict[str, Any]:
        if not self.rows:
            raise InputError("no head configuration was scored")
        return max(self.rows, key=lambda r: r["validation_accuracy"])


def search_heads(
    X_fit: NDArray[np.float64],
    y_fit: NDArray[Any],
    X_val: NDArray[np.float64],
    y_val: NDArray[Any],
    *,
    names: Sequence[str],
    classifiers: Sequence[str] = ("svm", "gbt"),
    grid: dict[str, Any] | None = None,
) -> HeadSearch:
    """Score every (K, classifier, hyperparameters) of ``grid`` (default :data:`DEFAULT_HEAD_GRID`)."""
    grid = DEFAULT_HEAD_GRID if grid is None else grid
    classes, yf = np.unique(y_fit, return_inverse=True)
    yv = np.searchsorted(classes, y_val)
    known = np.isin(y_val, classes)
    features = sorted({min(int(k), X_fit.shape[1]) for k in grid["features"]})
    ranking = np.asarray(fcq_ranking(X_fit, yf, max(features))[0], dtype=np.intp)
    rows: list[dict[str, Any]] = []
    for K in features:
        cols = ranking[:K]
        mask = log_mask([names[i] for i in cols])
        A, B = log_columns(X_fit[:, cols], mask), log_columns(X_val[:, cols], mask)
        mu, sd = A.mean(axis=0), A.std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        Zf, Zv = (A - mu) / sd, (B - mu) / sd
        if "svm" in classifiers:
            for C in grid["svm"]["C"]:
                for gamma in grid["svm"]["gamma"]:
                    head = fit_svm(Zf, yf, C=float(C), gamma=float(gamma) / K)
                    acc = float(np.mean((head.scores(Zv).argmax(axis=1) == yv) & known))
                    rows.append(
                        {"n_features": K, "classifier": "svm", "C": float(C), "gamma": float(gamma),
                         "validation_accuracy": acc}
                    )  # fmt: skip
        if "gbt" in classifiers:
            g = grid["gbt"]
            for lr in g["learning_rate"]:
                for leaves in g["num_leaves"]:
                    for rounds in g["n_rounds"]:
                        gbt, used = fit_gbt(
                            Zf, yf, n_classes=classes.size, learning_rate=float(lr), num_leaves=int(leaves),
                            n_rounds=int(rounds), validation=(Zv[known], yv[known]),
                        )  # fmt: skip
                        acc = float(np.mean((gbt.scores(Zv).argmax(axis=1) == yv) & known))
                        rows.append(
                            {"n_features": K, "classifier": "gbt", "learning_rate": float(lr),
                             "num_leaves": int(leaves), "n_rounds": int(rounds), "rounds_used": used,
                             "validation_accuracy": acc}
                        )  # fmt: skip
    return HeadSearch(rows)


HYPER_KEYS = ("C", "gamma", "learning_rate", "num_leaves", "n_rounds")


def tune_heads(
    recordings: Sequence[Recording],
    windows: Sequence[int],
    *,
    spec: FeatureSpec,
    classifiers: Sequence[str] = ("svm", "gbt"),
    split: str = "grouped",
    block_seconds: float = 5.0,
    validation: float = 0.2,
    seed: int = 0,
    grid: dict[str, Any] | None = None,
) -> HeadSearch:
    """:func:`search_heads` at every window N, on the tune command's validation split of the recordings.

    Each row also carries its ``window``; :meth:`HeadSearch.best` is the configuration to train.
    """
    rate = common_rate(recordings)
    blocks = None
    if split == "grouped":
        if round(block_seconds * rate) < max(windows):
            raise InputError(f"time blocks of {block_seconds:g} s are shorter than the {max(windows)}-sample window")
        blocks = time_blocks(recordings, block_seconds, validation=validation, seed=seed)
    rows: list[dict[str, Any]] = []
    for N in windows:
        win, sides = split_windows(recordings, spec, N, split=split, blocks=blocks, validation=validation, seed=seed)
        fit, val = sides == FIT, sides == VALIDATION
        found = search_heads(
            win.X[fit], win.labels[fit], win.X[val], win.labels[val], names=win.names, classifiers=classifiers,
            grid=grid,
        )  # fmt: skip
        rows += [{"window": int(N), **row} for row in found.rows]
    return HeadSearch(rows)
