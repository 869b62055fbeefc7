"""The speed → N table ``tune --by-speed`` learns: per band of measured body speed, the window N whose best
configuration classifies that band's validation windows best (the paper's suggestion: choose N by the speed).

A window's speed is the mean planar body speed (:data:`~proprioterrain.smoothing.SPEED_SIGNALS`, the odometry
twist) over its N samples; bands are ``[0, e1), [e1, e2), …, [ek, ∞)`` m/s for the given edges. The table is
data only (:meth:`SpeedTable.to_params`): the model file records it beside the fixed N it classifies with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.features import Windows
from proprioterrain.signals import Recording
from proprioterrain.smoothing import SPEED_SIGNALS

__all__ = ["SpeedTable", "parse_speed_edges", "speed_bands", "window_speeds"]


def parse_speed_edges(text: str) -> tuple[float, ...]:
    """``"0.4,0.8"`` → the band edges in m/s: positive, strictly increasing."""
    try:
        edges = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise InputError(f"--by-speed {text!r}: use increasing speeds in m/s, e.g. 0.4,0.8") from None
    if not edges or any(not math.isfinite(e) or e <= 0 for e in edges) or any(np.diff(edges) <= 0):
        raise InputError(f"--by-speed {text!r}: use increasing positive speeds in m/s, e.g. 0.4,0.8")
    return edges


def window_speeds(recordings: Sequence[Recording], windows: Windows, window: int) -> NDArray[np.float64]:
    """Mean planar body speed over each ``window``-sample window (ending at ``windows.end``); a recording without
    the odometry twist is refused (one line naming it)."""
    out = np.empty(len(windows))
    for g, rec in enumerate(recordings):
        missing = [s for s in SPEED_SIGNALS if s not in rec.names]
        if missing:
            raise InputError(f"{rec.meta.source or f'recording {g}'}: --by-speed needs {missing[0]}")
        rows = np.flatnonzero(windows.groups == g)
        vx, vy = (rec.values[:, i] for i in rec.index_of(SPEED_SIGNALS))
        cum = np.concatenate(([0.0], np.cumsum(np.hypot(vx, vy))))
        end = windows.end[rows] + 1
        out[rows] = (cum[end] - cum[end - window]) / window
    return out


def speed_bands(speeds: NDArray[np.float64], edges: Sequence[float]) -> NDArray[np.intp]:
    """Band index of each speed: 0 below ``edges[0]``, …, ``len(edges)`` at or above the last."""
    return np.searchsorted(np.asarray(edges, dtype=np.float64), speeds, side="right").astype(np.intp)


@dataclass(frozen=True)
class SpeedTable:
    """Per speed band: the best N (None when no validation window fell in the band) and its accuracy.

    ``accuracy[b, n]`` is band ``b``'s best validation accuracy over the grid at ``windows[n]`` (NaN: none of its
    validation windows at that N); ``n_val[b, n]`` how many there were.
    """

    edges: tuple[float, ...]
    windows: tuple[int, ...]
    accuracy: NDArray[np.float64]
    n_val: NDArray[np.intp]

    @property
    def best(self) -> list[int | None]:
        """The table: N per band; ties go to the shorter window (the grid's windows ascend)."""
        return [None if np.all(np.isnan(row)) else self.windows[int(np.nanargmax(row))] for row in self.accuracy]

    def bands(self) -> list[str]:
        """``"0–0.4"``, …, ``"0.8–"`` m/s: the bands' names in reports."""
        lo = [0.0, *self.edges]
        hi = [*(f"{e:g}" for e in self.edges), ""]
        return [f"{a:g}–{b}" for a, b in zip(lo, hi, strict=True)]

    def to_params(self) -> dict[str, Any]:
        """The data-only form the model file records (``params["speed_table"]``)."""
        return {"edges": list(self.edges), "windows": self.best}

    def report(self) -> list[dict[str, Any]]:
        """One row per band: its speeds, best N, accuracy there and validation windows (for ``--json``)."""
        rows = []
        for b, (name, n) in enumerate(zip(self.bands(), self.best, strict=True)):
            at = None if n is None else self.windows.index(n)
            rows.append(
                {
                    "band_m_s": name,
                    "window": n,
                    "accuracy": None if at is None else float(self.accuracy[b, at]),
                    "validation_windows": None if at is None else int(self.n_val[b, at]),
                    "accuracy_by_window": {
                        str(w): None if np.isnan(a) else float(a)
                        for w, a in zip(self.windows, self.accuracy[b], strict=True)
                    },
                }
            )
        return rows
