"""How well a classifier did: metrics, confusion matrices, mixed-terrain timelines and transition lag.

The figures follow the paper's: row-normalised confusion matrices (true terrain on rows, predicted on columns,
percentages in the cells), and a timeline of predicted against true terrain along a mixed course.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

from proprioterrain.signals import UNLABELLED

__all__ = [
    "classification_metrics",
    "mean_lag",
    "plot_confusion",
    "plot_timeline",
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


def plot_confusion(metrics: dict[str, Any], path: str | os.PathLike[str], *, title: str = "") -> Path:
    """A row-normalised confusion matrix PNG in the paper's layout (percent per true terrain)."""
    labels = metrics["labels"]
    norm = np.asarray(metrics["confusion_matrix_normalized"], dtype=float)
    fig, ax = plt.subplots(figsize=(1.2 * len(labels) + 2.2, 1.1 * len(labels) + 1.6), dpi=120)
    im = ax.imshow(norm * 100, cmap="Blues", vmin=0, vmax=100)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("Predicted terrain")
    ax.set_ylabel("True terrain")
    for i in range(len(labels)):
        for j in range(len(labels)):
            v = norm[i, j] * 100
            ax.text(j, i, f"{v:.0f}%", ha="center", va="center", color="white" if v > 55 else "black")
    acc = metrics.get("accuracy", float("nan"))
    ax.set_title(f"{title}\naccuracy {acc:.1%}" if title else f"accuracy {acc:.1%}")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="% of true terrain")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_timeline(
    time: ArrayLike,
    y_true: ArrayLike,
    y_pred: ArrayLike,
    path: str | os.PathLike[str],
    *,
    labels: Sequence[str] | None = None,
    title: str = "",
) -> Path:
    """Predicted against true terrain over time, as the paper's mixed-terrain figure (steps on a class axis)."""
    t = np.asarray(time, dtype=float)
    yt = np.asarray(y_true).astype(str)
    yp = np.asarray(y_pred).astype(str)
    order = list(labels) if labels else sorted((set(yt.tolist()) | set(yp.tolist())) - {UNLABELLED})
    order += sorted((set(yp.tolist()) - set(order)) - {UNLABELLED})
    pos = {lab: i for i, lab in enumerate(order)}
    t0 = t[0] if t.size else 0.0
    true_y = np.array([pos.get(v, np.nan) for v in yt], dtype=float)
    pred_y = np.array([pos.get(v, np.nan) for v in yp], dtype=float)
    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=120)
    ax.step(t - t0, true_y, where="post", color="black", lw=2.5, label="true terrain")
    ax.plot(t - t0, pred_y, ".", color="tab:orange", ms=4, label="predicted")
    ax.set_yticks(range(len(order)), order)
    ax.set_ylim(-0.5, len(order) - 0.5)
    ax.set_xlabel("time (s)")
    keep = yt != UNLABELLED
    acc = float(np.mean(yt[keep] == yp[keep])) if keep.any() else float("nan")
    ax.set_title(f"{title} — accuracy {acc:.1%}" if title else f"accuracy {acc:.1%}")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def transition_lags(time: ArrayLike, y_true: ArrayLike, y_pred: ArrayLike, *, stable: int = 3) -> list[dict[str, Any]]:
    """Seconds from each true terrain change to the first *stable* correct prediction.

    A prediction is stable once ``stable`` consecutive predictions name the new terrain; the lag is measured to
    the first of them. A change never recognised before the next one has ``lag_s`` = None.
    Unlabelled samples neither start nor end a transition.
    """
    t = np.asarray(time, dtype=float)
    yt = np.asarray(y_true).astype(str)
    yp = np.asarray(y_pred).astype(str)
    lab_idx = np.flatnonzero(yt != UNLABELLED)
    out: list[dict[str, Any]] = []
    if lab_idx.size < 2:
        return out
    seq = yt[lab_idx]
    changes = lab_idx[1:][seq[1:] != seq[:-1]]
    bounds = [*changes.tolist(), t.size]
    prev = {int(c): str(yt[lab_idx[np.searchsorted(lab_idx, c) - 1]]) for c in changes}
    for c, nxt in itertools.pairwise(bounds):
        target = yt[c]
        hit = (yp[c:nxt] == target).astype(int)
        lag: float | None = None
        if hit.size >= stable:
            run = np.convolve(hit, np.ones(stable, dtype=int), mode="valid")
            first = np.flatnonzero(run == stable)
            if first.size:
                lag = float(t[c + first[0]] - t[c])
        out.append({"time": float(t[c]), "from": prev[c], "to": str(target), "lag_s": lag})
    return out


def mean_lag(lags: Sequence[dict[str, Any]]) -> float | None:
    """Mean of the recognised transitions' lags (None when there were none)."""
    values = [x["lag_s"] for x in lags if x["lag_s"] is not None]
    return float(np.mean(values)) if values else None
