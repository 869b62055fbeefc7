"""Energy and moving mean (paper eq. 1 and 2), windows, gaps and labels."""

from __future__ import annotations

import numpy as np
import pytest

from proprioterrain.errors import InputError
from proprioterrain.features import (
    FeatureSpec,
    default_spec,
    energy_and_mean,
    parse_feature_name,
    resolve_window,
    window_features,
)
from proprioterrain.signals import Recording, RecordingMeta


def test_energy_and_mean_by_hand() -> None:
    # x = 1 2 3 4 6 8, N = 3, S = 3: windows (1,2,3) and (4,6,8)
    # means 2 and 6; energies (1+0+1) = 2 and (4+0+4) = 8
    x = np.array([[1.0], [2.0], [3.0], [4.0], [6.0], [8.0]])
    e, m = energy_and_mean(x, 3, 3)
    np.testing.assert_allclose(m[:, 0], [2.0, 6.0])
    np.testing.assert_allclose(e[:, 0], [2.0, 8.0])


def test_stride_one_and_two_signals_by_hand() -> None:
    # N = 2, S = 1 on x = 0 2 2 5 and y = 1 1 1 1: means 1, 2, 3.5; energies 2, 0, 4.5; y energy 0, mean 1
    x = np.array([[0.0, 1.0], [2.0, 1.0], [2.0, 1.0], [5.0, 1.0]])
    e, m = energy_and_mean(x, 2, 1)
    np.testing.assert_allclose(m[:, 0], [1.0, 2.0, 3.5])
    np.testing.assert_allclose(e[:, 0], [2.0, 0.0, 4.5])
    np.testing.assert_allclose(e[:, 1], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(m[:, 1], [1.0, 1.0, 1.0])


def test_energy_keeps_precision_with_large_offsets() -> None:
    # an odometry-like signal far from zero: deviations of ±1e-3 around 1e6
    x = 1e6 + np.array([[-1e-3], [0.0], [1e-3]])
    e, _ = energy_and_mean(x, 3, 3)
    assert e[0, 0] == pytest.approx(2e-6, rel=1e-6)


def test_incomplete_trailing_window_is_dropped() -> None:
    e, m = energy_and_mean(np.arange(7.0)[:, None], 3, 3)
    assert e.shape == (2, 1) and m.shape == (2, 1)


def _rec(labels: list[str], time: np.ndarray | None = None) -> Recording:
    n = len(labels)
    t = np.arange(n) / 10.0 if time is None else time
    return Recording.from_arrays(
        t,
        {"a": np.arange(n, dtype=float), "foot.fl.penetration_mean": np.arange(n, dtype=float) * 2},
        labels=np.array(labels),
        meta=RecordingMeta(rate_hz=10.0),
    )


def test_window_labels_and_purity() -> None:
    rec = _rec(["g"] * 4 + ["r"] * 4 + [""] * 2 + ["r"] * 2)
    win = window_features(rec, default_spec(rec.names), window=2, stride=2)
    assert win.names == ("energy:a", "mean:foot.fl.penetration_mean")
    # windows: (g g) (g g) (r r) (r r) ("" "") (r r)
    assert win.labels.tolist() == ["g", "g", "r", "r", "", "r"]
    assert win.pure.tolist() == [True, True, True, True, False, True]
    straddle = window_features(rec, default_spec(rec.names), window=3, stride=3)
    # (g g g) (g r r) (r r "") (" " r r)→ labels of the last samples
    assert straddle.labels.tolist() == ["g", "r", "", "r"]
    assert straddle.pure.tolist() == [True, False, False, False]
    # means of the penetration signal: 2·(0+1)/2 = 1 for the first window
    assert win.X[0, 1] == pytest.approx(1.0)
    assert win.X[0, 0] == pytest.approx(0.5)  # (0-0.5)² + (1-0.5)²


def test_no_window_across_a_gap() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 1.0, 1.1, 1.2, 1.3])  # 0.7 s gap at a 10 Hz rate
    rec = _rec(["g"] * 8, time=t)
    win = window_features(rec, FeatureSpec(energy=("a",)), window=3, stride=1)
    # two windows per 4-sample segment, none spanning the gap
    assert win.end.tolist() == [2, 3, 6, 7]


def test_default_spec_follows_the_paper() -> None:
    names = ["joint.fl_hx.load", "foot.hl.penetration_mean", "foot.hl.penetration_std", "cmd.linear.x"]
    spec = default_spec(names)
    assert spec.energy == ("joint.fl_hx.load",)
    assert spec.mean == ("foot.hl.penetration_mean", "foot.hl.penetration_std")
    assert FeatureSpec.from_names(spec.names) == spec


def test_window_in_seconds_or_samples() -> None:
    assert resolve_window("9", 16.7) == 9
    assert resolve_window("0.5s", 16.7) == 8
    assert resolve_window(12, 16.7) == 12
    for bad in ("1", "x", "0.01s"):
        with pytest.raises(InputError):
            resolve_window(bad, 16.7)


def test_bad_feature_name() -> None:
    with pytest.raises(InputError, match="bad feature name"):
        parse_feature_name("variance:a")


def test_missing_signal_is_reported() -> None:
    rec = _rec(["g"] * 4)
    with pytest.raises(InputError, match="lacks signals b"):
        window_features(rec, FeatureSpec(energy=("b",)), window=2)
