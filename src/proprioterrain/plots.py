"""Every figure of the package, as object-oriented matplotlib ``Figure``s (no pyplot state, no backend switch).

The builders return a ``Figure``; :func:`save_figure` writes one as a PNG atomically. The layouts follow the
paper's: row-normalised confusion matrices (true terrain on rows, predicted on columns, percentages in the
cells) and a timeline of predicted against true terrain along a mixed course.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from proprioterrain.io import atomic_path
from proprioterrain.signals import UNLABELLED

if TYPE_CHECKING:
    from proprioterrain.model import TerrainModel
    from proprioterrain.signals import Recording
    from proprioterrain.terrain_map import MapLayers
    from proprioterrain.tuning import TuneResult

__all__ = [
    "cluster_figure",
    "confusion_figure",
    "knob_figures",
    "map_figure",
    "plot_confusion",
    "plot_map",
    "plot_reliability",
    "plot_timeline",
    "reliability_figure",
    "save_figure",
    "timeline_figure",
]


def save_figure(fig: Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as a PNG at ``path`` (atomically: nothing half-written on failure)."""
    out = Path(path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    return out


def confusion_figure(metrics: Mapping[str, Any], *, title: str = "") -> Figure:
    """A row-normalised confusion matrix in the paper's layout (percent per true terrain)."""
    labels = metrics["labels"]
    norm = np.asarray(metrics["confusion_matrix_normalized"], dtype=float)
    fig = Figure(figsize=(1.2 * len(labels) + 2.2, 1.1 * len(labels) + 1.6), dpi=120)
    ax = fig.subplots()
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
    return fig


def plot_confusion(metrics: Mapping[str, Any], path: str | os.PathLike[str], *, title: str = "") -> Path:
    """:func:`confusion_figure` written as a PNG at ``path``."""
    return save_figure(confusion_figure(metrics, title=title), path)


def reliability_figure(proba: ArrayLike, y_idx: ArrayLike, *, title: str = "") -> Figure:
    """Reliability diagram: accuracy against mean confidence per bin (top label, 15 bins), with the ECE."""
    from proprioterrain.evaluation import ECE_BINS, calibration_curve, expected_calibration_error

    conf, acc, count = calibration_curve(proba, y_idx)
    ece = expected_calibration_error(proba, y_idx)
    edges = np.linspace(0.0, 1.0, ECE_BINS + 1)
    fig = Figure(figsize=(4.8, 4.6), dpi=120)
    ax = fig.subplots()
    full = count > 0
    ax.bar(edges[:-1][full], acc[full], width=1.0 / ECE_BINS, align="edge", color="#4c78a8", edgecolor="white",
           label="accuracy")  # fmt: skip
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
    ax.plot(conf[full], acc[full], "o", color="#f58518", ms=4, label="mean confidence")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("confidence (highest probability)")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{title}\nECE {ece:.3f} ({ECE_BINS} bins)" if title else f"ECE {ece:.3f} ({ECE_BINS} bins)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def plot_reliability(proba: ArrayLike, y_idx: ArrayLike, path: str | os.PathLike[str], *, title: str = "") -> Path:
    """:func:`reliability_figure` written as a PNG at ``path``."""
    return save_figure(reliability_figure(proba, y_idx, title=title), path)


def timeline_figure(
    time: ArrayLike,
    y_true: ArrayLike,
    y_pred: ArrayLike,
    *,
    labels: Sequence[str] | None = None,
    title: str = "",
) -> Figure:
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
    fig = Figure(figsize=(9, 3.2), dpi=120)
    ax = fig.subplots()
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
    return fig


def plot_timeline(
    time: ArrayLike,
    y_true: ArrayLike,
    y_pred: ArrayLike,
    path: str | os.PathLike[str],
    *,
    labels: Sequence[str] | None = None,
    title: str = "",
) -> Path:
    """:func:`timeline_figure` written as a PNG at ``path``."""
    return save_figure(timeline_figure(time, y_true, y_pred, labels=labels, title=title), path)


def cluster_figure(model: TerrainModel, recordings: Sequence[Recording], *, note: str = "") -> Figure:
    """The training windows in the first two principal components, one colour per terrain."""
    win = model.windows(recordings).training()
    Z = model.project(win.columns(model.features))
    fig = Figure(figsize=(5.5, 4.5), dpi=120)
    ax = fig.subplots()
    for lab in model.classes:
        m = win.labels == lab
        ax.scatter(Z[m, 0], Z[m, 1] if Z.shape[1] > 1 else np.zeros(m.sum()), s=10, alpha=0.7, label=lab)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2" if Z.shape[1] > 1 else "(one component kept)")
    head = f"training windows in PCA space ({note})" if note else "training windows in PCA space"
    ax.set_title(f"{head}\n{model.n_components} components kept")
    ax.legend()
    fig.tight_layout()
    return fig


def knob_figures(result: TuneResult) -> dict[str, Figure]:
    """PNG-ready figures: accuracy against each knob, and a K × variance heat map at the best window and k.

    Each knob plot shows the best accuracy over all other knobs and the accuracy with the others at their best.
    """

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


def map_figure(layers: MapLayers, path_xy: ArrayLike | None = None, *, title: str = "") -> Figure:
    """The terrain map's class layer (one colour per terrain, unvisited cells white) with the robot's path.

    Cropped to the visited cells plus a margin so a person sees the course, not an empty grid; axes in metres of
    the map's frame.
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    colours = [f"C{k % 10}" for k in range(len(layers.classes))]
    klass = np.ma.masked_less(layers.class_layer.astype(float), 0)
    rows, cols = layers.shape
    res, (x0, y0) = layers.resolution, layers.origin
    seen_r, seen_c = np.nonzero(layers.visited)
    margin = 4
    if seen_r.size:
        c_lo, c_hi = seen_c.min() - margin, seen_c.max() + 1 + margin
        r_lo, r_hi = seen_r.min() - margin, seen_r.max() + 1 + margin
    else:
        c_lo, c_hi, r_lo, r_hi = 0, cols, 0, rows
    aspect = (r_hi - r_lo) / max(c_hi - c_lo, 1)  # the figure follows the course's shape (axes stay equal)
    fig = Figure(figsize=(9.0, float(np.clip(9.0 * aspect + 2.0, 3.5, 10.0))), dpi=120)
    ax = fig.subplots()
    ax.imshow(
        klass, origin="lower", cmap=ListedColormap(colours), vmin=-0.5, vmax=len(colours) - 0.5,
        extent=(x0, x0 + cols * res, y0, y0 + rows * res), interpolation="nearest",
    )  # fmt: skip
    handles: list[Any] = [Patch(color=c, label=name) for c, name in zip(colours, layers.classes, strict=True)]
    if path_xy is not None:
        xy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
        (line,) = ax.plot(xy[:, 0], xy[:, 1], "-", color="black", lw=1.0, label="path")
        ax.plot(xy[:1, 0], xy[:1, 1], "o", color="black", ms=5)
        handles.append(line)
    ax.set_xlim(x0 + c_lo * res, x0 + c_hi * res)
    ax.set_ylim(y0 + r_lo * res, y0 + r_hi * res)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x in {layers.frame} (m)")
    ax.set_ylabel(f"y in {layers.frame} (m)")
    head = f"terrain map, {int(layers.visited.sum())} cells of {res:g} m visited"
    ax.set_title(f"{title}\n{head}" if title else head)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    return fig


def plot_map(
    layers: MapLayers, path: str | os.PathLike[str], path_xy: ArrayLike | None = None, *, title: str = ""
) -> Path:
    """:func:`map_figure` written as a PNG at ``path``."""
    return save_figure(map_figure(layers, path_xy, title=title), path)
