"""How well a classifier did: metrics, confusion matrices and the transition lag of mixed-terrain runs.

The figures of these numbers are drawn by :mod:`proprioterrain.plots`.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

from proprioterrain.signals import UNLABELLED

__all__ = [
    "ECE_BINS",
    "SETTLE_S",
    "calibration_curve",
    "classification_metrics",
    "expected_calibration_error",
    "flips_per_minute",
    "mean_lag",
    "median_lag",
    "stability_metrics",
    "transition_lags",
]


def classification_metrics(y_true: ArrayLike, y_pred: ArrayLike, labels: Sequence[str] | None = None) -> dict[str, Any]:
    """Accuracy, per-class precision/recall/F1/support and the confusion matrix (counts and row-normalised).

    Unlabelled samples (``""``) are left out. ``labels`` fixes the class order (default: sorted union).
    """
    t = np.asarray(y_true).astype(str)
    p = np.asarray(y_pred).astype(str)
    keep = t != UNLABELLED
    t, p = t[keep], p[keep]
    order = list(labels) if labels is not None else sorted(set(t.tolist()) | set(p.tolist()) - {UNLABELLED})
    extra = sorted(set(p.tolist()) - set(order))
    order = order + extra  # e.g. "unknown" predictions
    cm = confusion_matrix(t, p, labels=order) if t.size else np.zeros((len(order), len(order)), dtype=int)
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.where(cm.sum(1, keepdims=True) > 0, cm / cm.sum(1, keepdims=True), 0.0)
    prec, rec, f1, sup = precision_recall_fscore_support(t, p, labels=order, zero_division=0)
    return {
        "accuracy": float(np.mean(t == p)) if t.size else float("nan"),
        "n": int(t.size),
        "labels": order,
        "confusion_matrix": cm.tolist(),
        "confusion_matrix_normalized": np.round(norm, 6).tolist(),
        "per_class": {
            lab: {
                "precision": float(prec[i]),
                "recall": float(rec[i]),
                "f1": float(f1[i]),
                "support": int(sup[i]),
            }
            for i, lab in enumerate(order)
        },
    }


ECE_BINS = 15
SETTLE_S = 1.0
"""A true terrain change counts in :func:`transition_lags` once the new terrain holds this long (s): at 1 m/s a
shorter stretch is under a metre, less than Spot's body length, the label's flicker at a ragged border."""


def calibration_curve(
    proba: ArrayLike, y_idx: ArrayLike, bins: int = ECE_BINS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Top-label reliability: per equal-width confidence bin over (0, 1], the mean confidence, the accuracy and
    the count of the rows whose highest probability falls in it (empty bins: NaN, NaN, 0)."""
    p = np.atleast_2d(np.asarray(proba, dtype=np.float64))
    y = np.asarray(y_idx, dtype=np.intp)
    conf = p.max(axis=1)
    hit = (p.argmax(axis=1) == y).astype(np.float64)
    which = np.clip(np.ceil(conf * bins).astype(np.intp) - 1, 0, bins - 1)
    count = np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.bincount(which, weights=conf, minlength=bins) / count
        accuracy = np.bincount(which, weights=hit, minlength=bins) / count
    return mean_conf, accuracy, count.astype(np.intp)


def expected_calibration_error(proba: ArrayLike, y_idx: ArrayLike, bins: int = ECE_BINS) -> float:
    """ECE: the count-weighted mean |accuracy − confidence| over :func:`calibration_curve`'s bins (15 by default)."""
    mean_conf, accuracy, count = calibration_curve(proba, y_idx, bins)
    total = int(count.sum())
    if total == 0:
        return float("nan")
    full = count > 0
    return float(np.sum(count[full] * np.abs(accuracy[full] - mean_conf[full])) / total)


def transition_lags(
    time: ArrayLike, y_true: ArrayLike, y_pred: ArrayLike, *, stable: int = 3, settle_s: float = SETTLE_S
) -> list[dict[str, Any]]:
    """Seconds from each true terrain change to the first *stable* correct prediction.

    A prediction is stable once ``stable`` consecutive predictions name the new terrain; the lag is measured to
    the first of them. A change never recognised before the next one has ``lag_s`` = None.
    Unlabelled samples neither start nor end a transition. A true change counts once the new terrain holds for
    ``settle_s``, and starts there: shorter stretches of the true label before it are its flicker in a ragged
    border zone (the stance feet straddle two terrains, cell by cell), part of neither terrain; flicker that
    returns to the old terrain is no change. With sharp borders every change settles and nothing is folded.
    """
    t = np.asarray(time, dtype=float)
    yt = np.asarray(y_true).astype(str)
    yp = np.asarray(y_pred).astype(str)
    lab_idx = np.flatnonzero(yt != UNLABELLED)
    out: list[dict[str, Any]] = []
    if lab_idx.size < 2:
        return out
    seq = yt[lab_idx]
    starts = np.concatenate([[0], np.flatnonzero(seq[1:] != seq[:-1]) + 1])
    until = np.append(t[lab_idx[starts[1:]]], np.inf)  # the last stretch holds to the end
    held = until - t[lab_idx[starts]]
    changes: list[tuple[int, str]] = []  # (sample where the change starts, the terrain left)
    current = str(seq[0])
    for j in range(1, starts.size):
        terrain = str(seq[starts[j]])
        if held[j] >= settle_s and terrain != current:
            changes.append((int(lab_idx[starts[j]]), current))
            current = terrain
    bounds = [c for c, _ in changes] + [t.size]
    for (c, left), nxt in zip(changes, bounds[1:], strict=True):
        target = yt[c]
        hit = (yp[c:nxt] == target).astype(int)
        lag: float | None = None
        if hit.size >= stable:
            run = np.convolve(hit, np.ones(stable, dtype=int), mode="valid")
            first_hit = np.flatnonzero(run == stable)
            if first_hit.size:
                lag = float(t[c + first_hit[0]] - t[c])
        out.append({"time": float(t[c]), "from": left, "to": str(target), "lag_s": lag})
    return out


def mean_lag(lags: Sequence[dict[str, Any]]) -> float | None:
    """Mean of the recognised transitions' lags (None when there were none)."""
    values = [x["lag_s"] for x in lags if x["lag_s"] is not None]
    return float(np.mean(values)) if values else None


def median_lag(lags: Sequence[dict[str, Any]]) -> float | None:
    """Median of the recognised transitions' lags (None when there were none)."""
    values = [x["lag_s"] for x in lags if x["lag_s"] is not None]
    return float(np.median(values)) if values else None


def flips_per_minute(time: ArrayLike, y_true: ArrayLike, y_pred: ArrayLike) -> float | None:
    """Changes of the predicted label per minute while the true terrain stays the same.

    Within each stretch of one true terrain, every change between consecutive predictions counts, except the
    first change *to* that terrain (recognising a transition is not a flip). Samples without a prediction
    (``y_pred`` ``""``) and unlabelled ones are left out; minutes are those of the stretches' predicted
    samples. None when there is less than one such sample pair.
    """
    t = np.asarray(time, dtype=float)
    yt = np.asarray(y_true).astype(str)
    yp = np.asarray(y_pred).astype(str)
    keep = (yt != UNLABELLED) & (yp != "")
    t, yt, yp = t[keep], yt[keep], yp[keep]
    if t.size < 2:
        return None
    flips, seconds = 0, 0.0
    bounds = [0, *(np.flatnonzero(yt[1:] != yt[:-1]) + 1).tolist(), t.size]
    for a, b in itertools.pairwise(bounds):
        if b - a < 2:
            continue
        seconds += float(t[b - 1] - t[a])
        changed = np.flatnonzero(yp[a + 1 : b] != yp[a : b - 1]) + a + 1
        pending = a > 0 and yp[a] != yt[a]  # after a transition, the first change to the new terrain is due
        for i in changed.tolist():
            if pending and yp[i] == yt[a]:
                pending = False
                continue
            flips += 1
    return 60.0 * flips / seconds if seconds > 0 else None


def stability_metrics(time: ArrayLike, y_true: ArrayLike, y_pred: ArrayLike) -> dict[str, Any]:
    """Accuracy over the predicted (``y_pred`` not ``""``) labelled samples, mean and median transition lag
    (:func:`transition_lags`), flips per minute (:func:`flips_per_minute`): the ``--json`` keys of replay."""
    yt = np.asarray(y_true).astype(str)
    yp = np.asarray(y_pred).astype(str)
    scored = (yt != UNLABELLED) & (yp != "")
    lags = transition_lags(time, yt, yp)
    return {
        "accuracy": float(np.mean(yt[scored] == yp[scored])) if scored.any() else None,
        "lag_s": mean_lag(lags),
        "median_lag_s": median_lag(lags),
        "flips_per_min": flips_per_minute(time, yt, yp),
    }
