"""Metrics, figures and the transition lag of mixed-terrain runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proprioterrain.evaluation import (
    classification_metrics,
    flips_per_minute,
    mean_lag,
    median_lag,
    stability_metrics,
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


def test_a_flickering_true_label_counts_as_one_change_where_it_settles() -> None:
    """At a ragged border the true label flickers; the change counts once, from where the new terrain holds."""
    t = np.arange(40) * 0.1
    # c until 1.0 s; flicker g (0.2 s), c (0.2 s), g from 1.4 s on; a c blip at 3.0 s that returns to g
    y = ["c"] * 10 + ["g"] * 2 + ["c"] * 2 + ["g"] * 16 + ["c"] * 3 + ["g"] * 7
    p = ["c"] * 15 + ["g"] * 25  # g from 1.5 s on
    assert transition_lags(t, y, p) == [
        {"time": pytest.approx(1.4), "from": "c", "to": "g", "lag_s": pytest.approx(0.1)}
    ]
    # without settling every flicker is a change: the first is never recognised, the third has 0.1 s
    raw = transition_lags(t, y, p, settle_s=0.0)
    assert [x["lag_s"] for x in raw[:3]] == [None, None, pytest.approx(0.1)] and len(raw) == 5
    # a change to a third terrain through flicker of a second
    y3 = ["c"] * 10 + ["g"] * 3 + ["r"] * 27
    lags = transition_lags(t, y3, ["c"] * 15 + ["r"] * 25)
    assert lags == [{"time": pytest.approx(1.3), "from": "c", "to": "r", "lag_s": pytest.approx(0.2)}]


def test_figures_are_pngs(tmp_path: Path) -> None:
    m = classification_metrics(["a", "b", "c"], ["a", "b", "b"])
    png = plot_confusion(m, tmp_path / "cm.png", title="test")
    line = plot_timeline(np.arange(6), list("aabbcc"), list("aabbbc"), tmp_path / "t.png")
    for f in (png, line):
        assert f.read_bytes()[:4] == b"\x89PNG" and f.stat().st_size > 5000


def test_flips_per_minute_by_hand() -> None:
    # 1 Hz; a: 0-59 s, b: 60-119 s. On a, one glitch to c and back (2 flips); on b, the prediction reaches b
    # via c (1 flip: a→c; c→b is the recognition, not a flip), then one glitch back to a (2 flips)
    t = np.arange(120.0)
    truth = np.array(["a"] * 60 + ["b"] * 60)
    pred = truth.copy()
    pred[10] = "c"
    pred[60:62] = "a"
    pred[62:64] = "c"
    pred[90] = "a"
    # minutes: 59 s + 59 s of stretches
    assert flips_per_minute(t, truth, pred) == pytest.approx(60.0 * 5 / 118.0)
    assert flips_per_minute(t, truth, truth) == 0.0
    # samples without a prediction are left out; one sample is not enough
    assert flips_per_minute(t[:1], truth[:1], pred[:1]) is None
    gaps = pred.astype(object)
    gaps[10] = ""
    assert flips_per_minute(t, truth, gaps.astype(str)) == pytest.approx(60.0 * 3 / 118.0)


def test_stability_metrics_keys() -> None:
    t = np.arange(20.0)
    truth = np.array(["a"] * 10 + ["b"] * 10)
    pred = np.array([""] * 2 + ["a"] * 9 + ["b"] * 9)
    got = stability_metrics(t, truth, pred)
    assert got["accuracy"] == pytest.approx(17 / 18)
    assert got["lag_s"] == got["median_lag_s"] == 1.0 and got["flips_per_min"] == 0.0
    assert median_lag([{"lag_s": 1.0}, {"lag_s": None}, {"lag_s": 3.0}, {"lag_s": 0.5}]) == 1.0
