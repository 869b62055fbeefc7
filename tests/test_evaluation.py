"""Metrics, figures and the transition lag of mixed-terrain runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proprioterrain.evaluation import (
    classification_metrics,
    mean_lag,
    transition_lags,
)
from proprioterrain.plots import plot_confusion, plot_timeline


def test_metrics_by_hand() -> None:
    y = ["a", "a", "a", "b", "b", ""]
    p = ["a", "a", "b", "b", "b", "a"]
    m = classification_metrics(y, p)
    assert m["n"] == 5  # the unlabelled sample is ignored
    assert m["accuracy"] == pytest.approx(4 / 5)
    assert m["confusion_matrix"] == [[2, 1], [0, 2]]
    assert m["per_class"]["a"]["recall"] == pytest.approx(2 / 3)
    assert m["per_class"]["b"]["precision"] == pytest.approx(2 / 3)
    assert m["confusion_matrix_normalized"][0] == pytest.approx([2 / 3, 1 / 3])


def test_unknown_predictions_get_a_column() -> None:
    m = classification_metrics(["a", "b"], ["a", "unknown"], labels=["a", "b"])
    assert m["labels"] == ["a", "b", "unknown"]


def test_transition_lag_by_hand() -> None:
    t = np.arange(12) * 0.5
    y = ["c"] * 4 + ["g"] * 8
    # the change is at t = 2.0; predictions flicker to g at 2.5, then stay g from 3.5 on
    p = ["c"] * 4 + ["c", "g", "c", "g", "g", "g", "g", "g"]
    lags = transition_lags(t, y, p, stable=3)
    assert lags == [{"time": 2.0, "from": "c", "to": "g", "lag_s": 1.5}]
    assert mean_lag(lags) == 1.5
    assert transition_lags(t, y, ["c"] * 12)[0]["lag_s"] is None
    assert mean_lag(transition_lags(t, y, ["c"] * 12)) is None


def test_figures_are_pngs(tmp_path: Path) -> None:
    m = classification_metrics(["a", "b", "c"], ["a", "b", "b"])
    png = plot_confusion(m, tmp_path / "cm.png", title="test")
    line = plot_timeline(np.arange(6), list("aabbcc"), list("aabbbc"), tmp_path / "t.png")
    for f in (png, line):
        assert f.read_bytes()[:4] == b"\x89PNG" and f.stat().st_size > 5000
