"""Study, on inner validation only: do richer spectral families help the rich heads on BorealTC?

Outer fold 0 of the published protocol (stratified 5-fold over 5 s partitions, seed 21): its training side only,
split into the benchmark's 3 stratified group folds by partitions (the nested search's own folds). The test fold is
never read. Each variant adds prototype columns to the 250 rich candidates and is scored by
:func:`proprioterrain.tuning.search_heads` (K, SVM, LightGBM), accuracy pooled over the 3 validation folds:

- ``hband``: energies of the 6 octave bands after a Hann taper (the published CNN's spectrograms used a Hamming
  window; the rich ``band`` kinds use none);
- ``fine``: 16 equal-width bands of the untapered spectrum; ``hfine``: the same after a Hann taper;
- ``corr``: the correlation of every pair of the 10 channels over the window.

The prototypes are plain NumPy here (not a feature family): a variant would become one only if it helped.
Energy-like prototype columns are named ``energy:…`` so the heads take their log10 as for the rich energies.

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/study_boreal_families.py \
        --json benchmarks/results/borealtc-families.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from proprioterrain.borealtc import (
    BenchmarkPlan,
    _balanced_strides,
    _group_folds,
    _setup,
    _take,
    _windowed,
    load_borealtc,
)
from proprioterrain.tuning import search_heads

VARIANTS = ("hband", "fine", "hfine", "corr")
GRID = {"features": (60, 90, 125), "svm": {"C": (1.0,), "gamma": (0.5,)},
        "gbt": {"learning_rate": (0.1,), "num_leaves": (15,), "n_rounds": (600,)}}  # fmt: skip


def band_energies(dev: np.ndarray, edges: np.ndarray, taper: bool) -> list[np.ndarray]:
    """One-sided power of ``dev`` (windows × signals × N) summed over each band (lo, hi] of relative frequency."""
    n = dev.shape[-1]
    if taper:
        w = np.hanning(n)
        dev = dev * (w / np.sqrt(np.mean(w**2)))  # power-preserving taper
    spec = np.fft.rfft(dev, axis=-1)
    power = (spec.real**2 + spec.imag**2)[..., 1:] * 2.0 / n
    rel = np.arange(1, n // 2 + 1) / (n / 2.0)
    return [power[..., (rel > lo) & (rel <= hi)].sum(axis=-1) for lo, hi in itertools.pairwise(edges)]


def prototype(values: np.ndarray, window: int, kind: str, signals: list[str]) -> tuple[np.ndarray, list[str]]:
    """Every stride-1 window's prototype columns of one partition (samples × signals)."""
    view = sliding_window_view(values, window, axis=0)  # (m, s, N)
    dev = view - view.mean(axis=-1, keepdims=True)
    if kind == "corr":
        z = dev / (np.sqrt((dev**2).sum(-1)) + 1e-12)[..., None]
        pairs = [(i, j) for i in range(len(signals)) for j in range(i + 1, len(signals))]
        return np.stack([(z[:, i] * z[:, j]).sum(-1) for i, j in pairs], axis=1), [
            f"mean:corr{i}_{j}" for i, j in pairs
        ]
    octave = np.array([0, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0])
    edges = octave if kind == "hband" else np.linspace(0, 1, 17)
    bands = band_energies(dev, edges, taper=kind != "fine")
    names = [f"energy:{kind}{b}:{s}" for b in range(len(bands)) for s in signals]
    return np.concatenate(bands, axis=1), names


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/borealtc")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    data = load_borealtc(args.data)
    setup = _setup(data, BenchmarkPlan(pipelines=("rich",)))
    parts = _windowed(setup, "published")
    tr, _ = setup.outer[0]  # the training side only; the test side is never used
    strides = _balanced_strides(parts, tr, setup.stride)
    train = _take(parts, tr, strides)
    masks = _group_folds(train, 21)
    signals = list(data.runs[0].recording.names)
    variants: dict[str, tuple[np.ndarray, list[str]]] = {"rich": (train.X, list(train.names))}
    for kind in VARIANTS:
        cols: list[np.ndarray] = []
        names: list[str] = []
        for i in tr:
            piece = setup.pieces[i][2]
            values = piece.values[:, [list(piece.names).index(s) for s in signals]]
            X, names = prototype(values, setup.window, kind, signals)
            cols.append(X[np.arange(0, len(parts[i].windows), strides[parts[i].terrain])])
        variants[f"rich+{kind}"] = (np.hstack([train.X, np.concatenate(cols)]), list(train.names) + names)
    out: dict[str, Any] = {"load_average": os.getloadavg(), "grid": GRID, "inner_folds": len(masks), "variants": {}}
    for name, (X, names) in variants.items():
        t0 = time.process_time()
        splits = [(X[m], train.labels[m], X[~m], train.labels[~m]) for m in masks]
        found = search_heads(splits, names=names, classifiers=("svm", "gbt"), grid=GRID)
        for r in found.rows:
            print(name, r["n_features"], r["classifier"], f"{r['validation_accuracy']:.4f}", r["validation_folds"])
        best = found.best()
        out["variants"][name] = {"columns": len(names), "best": best, "rows": found.rows,
                                 "cpu_s": time.process_time() - t0}  # fmt: skip
        print(
            f"== {name}: pooled best {best['validation_accuracy']:.4f} ({best['classifier']}, K {best['n_features']})"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
