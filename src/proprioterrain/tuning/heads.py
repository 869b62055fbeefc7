"""Choosing the preset, the classifier (KNN, SVM or LightGBM) and its main hyperparameters on validation splits.

One FCQ ranking at the largest K serves every K (its prefixes, as in :func:`~proprioterrain.tuning.score_grid`);
standardisation is fitted once per K; each configuration is one fit on the fit side and one prediction on the
validation side (the trees stop early on it). The winner is the best validation accuracy, ties to the first in
grid order (K ascending, SVM before trees). :func:`search_recipes` adds the presets and KNN: each preset's
columns of one candidate matrix, KNN scored by :func:`~proprioterrain.tuning.score_grid` (its K, variance and k
all at once, so KNN keeps the tune command's speed). Refit the winner on the whole training set with
:func:`estimator`. Given several validation splits (e.g. group folds of a training set), every candidate is scored
on each and ranked by its accuracy pooled over all their validation windows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.classifiers import GBTHead, fit_gbt, fit_svm, fit_temperature, softmax
from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec
from proprioterrain.model import TerrainClassifier, common_rate, log_columns, log_mask
from proprioterrain.selection import fcq_ranking
from proprioterrain.signals import Recording
from proprioterrain.tuning.search import DEFAULT_NEIGHBORS, DEFAULT_VARIANCES, parse_knob, pool_grids, score_grid
from proprioterrain.tuning.splits import FIT, VALIDATION, split_windows, time_blocks

__all__ = [
    "DEFAULT_HEAD_GRID",
    "DEFAULT_KNN_FEATURES",
    "HYPER_KEYS",
    "HeadSearch",
    "Split",
    "estimator",
    "search_heads",
    "search_recipes",
    "tune_heads",
]

DEFAULT_HEAD_GRID: dict[str, Any] = {
    "features": (60, 125, 250),
    "svm": {"C": (1.0, 3.0), "gamma": (0.125, 0.25, 0.5)},
    "gbt": {"learning_rate": (0.1,), "num_leaves": (5, 15), "n_rounds": (600,)},
}
"""The grid the rich pipeline searches (K doubling, each cell fitted on every inner fold). Evidence, all from
pooled inner validation of BorealTC's outer training folds (never their test folds): earlier nested studies found
C = 100, γ = 2/K never won, nor C = 10 and K = 30 in the ten outer folds of both protocols. With K ∈ {60, 90,
125}: the published protocol's winners were ens at K = 125 (3 folds) and 90 (2), all γ = 0.5; whole runs held out,
K = 60 (3 folds) and 125 (2), all γ = 0.25: K = 60 stays, and the grid now reaches K = 250 (all). On the 3
partition folds of the first published training fold, every SVM scored better at C = 3 than at C = 1 (pooled
0.9465 → 0.9472 at K = 125, γ = 0.5; 0.9421 → 0.9448 at K = 250), ens at K = 250 0.9541 and 175 0.9539 above
125's 0.9530, and LightGBM with 31 leaves below 15 at every K (0.9519 vs 0.9533 at K = 250), so 31 is not in.
With this grid the published protocol's searches picked K = 250 in all 5 outer folds (pooled 0.954, 0.941, 0.946,
0.944, 0.943, each above the previous grid's winner) and the runs protocol's K = 60 or 125, γ = 0.25 (4 of 5).
The winners sat on the grid's edges (γ = 0.25 under runs, the smallest; LightGBM's fewest leaves), so the grid
was widened there on the 3 inner folds of outer training folds 0-1 (published) and 0-2 (runs), test folds never
read (while the trees were still scored at their own early-stopping round): C = 0.3, γ = 0.125/K, K = 30 and 7
leaves too. 7 leaves beat 15 for the trees alone in all 5 folds, 5 leaves beat 3 and 7 where scored (published
fold 0: 0.9567 vs 0.9559 / 0.9557; runs fold 2: 0.8488 vs 0.8311 / 0.8425), γ = 0.125/K made the best SVM in every
runs fold; K = 30 never won and C = 0.3 once, by 0.001 (an ens pair): both stay out for their cost; 15 leaves
stays (it made the best ens pair in published fold 1). This grid against the previous one (γ ∈ {0.25, 0.5}/K,
15 leaves), trees scored at the other folds' rounds (``benchmarks/study_boreal_grid.py --grids previous,current``,
``results/borealtc-grid.json``): published 0.9543 → 0.9551, 0.9407 → 0.9408; runs 0.8380 → 0.8434, 0.8569 →
0.8640, 0.8350 → 0.8481. The outer test folds did not follow (README, BorealTC): gains this small are below what
3 inner folds can rank."""


@dataclass(frozen=True)
class HeadSearch:
    """Every configuration tried with its validation accuracy; :meth:`best` is the winner's keyword set."""

    rows: list[dict[str, Any]] = field(default_factory=list)

    def best(self) -> dict[str, Any]:
        if not self.rows:
            raise InputError("no head configuration was scored")
        return max(self.rows, key=lambda r: r["validation_accuracy"])


Split = tuple[NDArray[np.float64], NDArray[Any], NDArray[np.float64], NDArray[Any]]
"""One validation split: ``(X_fit, y_fit, X_val, y_val)``."""


def _head_key(row: Mapping[str, Any]) -> tuple[Any, ...]:
    return (row["n_features"], row["classifier"], *(row.get(k) for k in HYPER_KEYS))


def search_heads(
    splits: Sequence[Split],
    *,
    names: Sequence[str],
    classifiers: Sequence[str] = ("svm", "gbt"),
    grid: dict[str, Any] | None = None,
) -> HeadSearch:
    """Score every (K, classifier, hyperparameters) of ``grid`` (default :data:`DEFAULT_HEAD_GRID`) on each
    validation split (FCQ, scaler and head fitted on its fit side); a row's ``validation_accuracy`` is pooled
    over every split's validation windows (``validation_folds``: each split's); trees stop early on each
    validation side but are scored there at the other sides' median rounds. ``ens`` is, per K, the SVM and
    trees pair whose averaged calibrated probabilities score best pooled (no further fit)."""
    grid = DEFAULT_HEAD_GRID if grid is None else grid
    if not splits:
        raise InputError("no validation split to score the heads on")
    features = sorted({min(int(k), splits[0][0].shape[1]) for k in grid["features"]})
    table: dict[tuple[Any, ...], dict[str, Any]] = {}  # key → row, in grid order
    correct: dict[tuple[Any, ...], list[int]] = {}
    rounds: dict[tuple[Any, ...], list[int]] = {}  # per head: each split's early-stopped rounds
    boosted: dict[tuple[int, tuple[Any, ...]], tuple[GBTHead, NDArray[np.float64]]] = {}  # (split, head) → trees
    scores: list[dict[tuple[Any, ...], NDArray[np.float64]]] = []  # per split: key → validation scores
    truth: list[tuple[NDArray[np.intp], NDArray[np.bool_]]] = []

    def scored(row: dict[str, Any], v: NDArray[np.float64], yv: NDArray[np.intp], kept: dict[Any, Any]) -> None:
        key = _head_key(row)
        table.setdefault(key, row)
        correct.setdefault(key, []).append(int(np.sum(v.argmax(axis=1) == yv)))
        kept[key] = v

    for X_fit, y_fit, X_val, y_val in splits:
        classes, yf = np.unique(y_fit, return_inverse=True)
        yv = np.searchsorted(classes, y_val)
        known = np.isin(y_val, classes)
        yv = np.where(known, yv, -1)
        truth.append((yv, known))
        kept: dict[tuple[Any, ...], NDArray[np.float64]] = {}
        ranking = np.asarray(fcq_ranking(X_fit, yf, max(features))[0], dtype=np.intp)
        for K in features:
            cols = ranking[:K]
            mask = log_mask([names[i] for i in cols])
            A, B = log_columns(X_fit[:, cols], mask), log_columns(X_val[:, cols], mask)
            mu, sd = A.mean(axis=0), A.std(axis=0)
            sd = np.where(sd > 0, sd, 1.0)
            Zf, Zv = (A - mu) / sd, (B - mu) / sd
            if "svm" in classifiers or "ens" in classifiers:
                for C in grid["svm"]["C"]:
                    for gamma in grid["svm"]["gamma"]:
                        sv = fit_svm(Zf, yf, C=float(C), gamma=float(gamma) / K).scores(Zv)
                        row = {"n_features": K, "classifier": "svm", "C": float(C), "gamma": float(gamma)}
                        scored(row, sv, yv, kept)
            if "gbt" in classifiers or "ens" in classifiers:
                g = grid["gbt"]
                for lr in g["learning_rate"]:
                    for leaves in g["num_leaves"]:
                        for n_rounds in g["n_rounds"]:
                            gbt, used = fit_gbt(
                                Zf, yf, n_classes=classes.size, learning_rate=float(lr), num_leaves=int(leaves),
                                n_rounds=int(n_rounds), validation=(Zv[known], yv[known]), keep_all=True,
                            )  # fmt: skip
                            row = {"n_features": K, "classifier": "gbt", "learning_rate": float(lr),
                                   "num_leaves": int(leaves), "n_rounds": int(n_rounds)}  # fmt: skip
                            table.setdefault(_head_key(row), row)
                            boosted[len(scores), _head_key(row)] = (gbt, Zv)
                            rounds.setdefault(_head_key(row), []).append(int(used))
        scores.append(kept)
    # Trees early-stopped on a validation side score best there by construction, so each side scores its trees
    # at the rounds the *other* sides stopped at (their median), as the refit takes its rounds from a split it is
    # not scored on. One split alone: its own rounds.
    for (i, key), (gbt, Zv) in boosted.items():
        others = [r for j, r in enumerate(rounds[key]) if j != i] or rounds[key]
        scored(table[key], gbt.scores(Zv, rounds=round(float(np.median(others)))), truth[i][0], scores[i])
    n_val = [y.size for _, _, _, y in splits]

    def pooled(key: tuple[Any, ...]) -> dict[str, Any]:
        hits = correct[key]
        out = {**table[key], "validation_accuracy": sum(hits) / sum(n_val),
               "validation_folds": [h / n for h, n in zip(hits, n_val, strict=True)]}  # fmt: skip
        if key in rounds:
            out["rounds_used"] = int(np.median(rounds[key]))
        return out

    proba: dict[tuple[tuple[Any, ...], int], NDArray[np.float64]] = {}

    def calibrated(key: tuple[Any, ...], i: int) -> NDArray[np.float64]:
        """Split ``i``'s validation probabilities of a head at the temperature that split gives it."""
        if (key, i) not in proba:
            yv, known = truth[i]
            v = scores[i][key][known]
            proba[key, i] = softmax(v, fit_temperature(v, yv[known])) if known.any() else v
        return proba[key, i]

    rows: list[dict[str, Any]] = []
    for K in features:
        found = [pooled(key) for key in table if key[0] == K]
        rows += [r for r in found if r["classifier"] in classifiers]
        if "ens" in classifiers:
            # every SVM × trees pair's probabilities averaged, each at the temperature each validation side gives
            # it (one number each: as the refit calibrates it on its inner split); the pooled best pair is kept
            # (the best SVM and the best trees alone need not make the best pair)
            svms, trees = ([r for r in found if r["classifier"] == c] for c in ("svm", "gbt"))
            best: dict[str, Any] | None = None
            for srow in svms:
                for grow in trees:
                    hits = [
                        int(np.sum(np.argmax(calibrated(_head_key(srow), i) + calibrated(_head_key(grow), i), axis=1)
                                   == yv[known]))
                        for i, (yv, known) in enumerate(truth)
                    ]  # fmt: skip
                    acc = sum(hits) / sum(n_val)
                    if best is None or acc > best["validation_accuracy"]:
                        best = {**grow, **srow, "classifier": "ens", "validation_accuracy": acc,
                                "validation_folds": [h / n for h, n in zip(hits, n_val, strict=True)]}  # fmt: skip
            if best is not None:
                rows.append(best)
    return HeadSearch(rows)


HYPER_KEYS = ("C", "gamma", "learning_rate", "num_leaves", "n_rounds")
DEFAULT_KNN_FEATURES = (10, 20, 30, 45, 60, 90, 125, 175, 250)
"""K tried by KNN in :func:`search_recipes` (capped at a preset's candidates, which are always tried)."""


def search_recipes(
    splits: Sequence[Split],
    *,
    names: Sequence[str],
    presets: Mapping[str, Sequence[str]],
    classifiers: Sequence[str] = ("knn", "svm", "gbt"),
    grid: dict[str, Any] | None = None,
    knn_features: Sequence[int] = DEFAULT_KNN_FEATURES,
    workers: int = 1,
) -> HeadSearch:
    """Every preset × classifier on the validation ``splits``; ``presets`` maps a name to its columns of ``names``.

    Every candidate is scored on each split and ranked by its accuracy pooled over all their validation windows
    (a single split's winner is the luckiest of many candidates; several splits damp that). KNN contributes its
    best (K, variance, k) of the pooled grid per preset (one :func:`score_grid` per split), the heads every
    configuration of ``grid``; each row carries its ``preset``. :meth:`HeadSearch.best` is the winner (ties to the
    first: presets in the given order, KNN first).
    """
    col = {n: i for i, n in enumerate(names)}
    rows: list[dict[str, Any]] = []
    heads = [c for c in classifiers if c != "knn"]
    n_val = [y.size for _, _, _, y in splits]
    for preset, columns in presets.items():
        idx = np.array([col[n] for n in columns], dtype=np.intp)
        sub = [(Xa[:, idx], ya, Xb[:, idx], yb) for Xa, ya, Xb, yb in splits]
        if "knn" in classifiers:
            features = sorted({min(int(k), idx.size) for k in knn_features} | {idx.size})
            variances = parse_knob(DEFAULT_VARIANCES, "variances")
            neighbors = parse_knob(DEFAULT_NEIGHBORS, "neighbors")
            grids = [
                score_grid(A, ya, B, yb, features=features, variances=variances, neighbors=neighbors, workers=workers)
                for A, ya, B, yb in sub
            ]
            pooled = pool_grids(grids, n_val)
            K, variance, k, acc = pooled.best()
            cell = np.unravel_index(int(np.argmax(pooled.accuracy)), pooled.accuracy.shape)
            rows.append(
                {"preset": preset, "n_features": int(K), "classifier": "knn", "variance": float(variance),
                 "neighbors": int(k), "validation_accuracy": acc,
                 "validation_folds": [float(g.accuracy[cell]) for g in grids]}
            )  # fmt: skip
        if heads:
            found = search_heads(sub, names=list(columns), classifiers=heads, grid=grid)
            rows += [{"preset": preset, **r} for r in found.rows]
    return HeadSearch(rows)


def estimator(row: Mapping[str, Any]) -> TerrainClassifier:
    """The unfitted classifier of a search row (KNN with its variance and k; a head with its hyperparameters)."""
    if row["classifier"] == "knn":
        return TerrainClassifier(n_features=row["n_features"], variance=row["variance"], n_neighbors=row["neighbors"])
    hyper = {k: v for k, v in row.items() if k in HYPER_KEYS}
    return TerrainClassifier(n_features=row["n_features"], variance=0.99, classifier=row["classifier"], **hyper)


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
    presets: Mapping[str, FeatureSpec] | None = None,
) -> HeadSearch:
    """:func:`search_heads` (or, given ``presets``, :func:`search_recipes` over them, ``spec`` holding every
    preset's columns) at every window N, on the tune command's validation split of the recordings.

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
        one = [(win.X[fit], win.labels[fit], win.X[val], win.labels[val])]
        if presets is None:
            found = search_heads(one, names=win.names, classifiers=classifiers, grid=grid)
        else:
            found = search_recipes(
                one, names=win.names, presets={p: s.names for p, s in presets.items()}, classifiers=classifiers,
                grid=grid,
            )  # fmt: skip
        rows += [{"window": int(N), **row} for row in found.rows]
    return HeadSearch(rows)
