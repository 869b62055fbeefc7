"""Energy and moving mean (paper eq. 1 and 2), the rich families, presets, windows, gaps and labels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from scipy import stats

from proprioterrain.errors import InputError
from proprioterrain.features import (
    FEATURE_KINDS,
    GAIT_KINDS,
    RICH_KINDS,
    FeaturePlan,
    FeatureSpec,
    default_spec,
    energy_and_mean,
    families_spec,
    family_features,
    heading_dependent,
    heading_free_spec,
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


# ---------------------------------------------------------------------------------------------- rich families
BAND_EDGES = (0.0, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)


def _expected_rich(w: np.ndarray) -> dict[str, float]:
    """Every rich kind of one window, written out independently: scipy moments, loops, a two-sided FFT."""
    n = w.size
    mu = float(np.mean(w))
    out = {
        "std": float(np.std(w)),
        "rms": float(np.sqrt(np.mean(w**2))),
        "min": float(np.min(w)),
        "max": float(np.max(w)),
        "ptp": float(np.ptp(w)),
        "skew": float(stats.skew(w)),
        "kurtosis": float(stats.kurtosis(w)),
        "mcr": sum((w[k] > mu) != (w[k + 1] > mu) for k in range(n - 1)) / (n - 1),
        "denergy": sum((w[k + 1] - w[k]) ** 2 for k in range(n - 1)),
    }
    full = np.fft.fft(w - mu)  # two-sided: bin k and N-k are the same frequency
    power = np.abs(full) ** 2 / n
    freq = np.array([min(k, n - k) for k in range(n)]) / (n / 2)
    total = power[1:].sum()
    for i in range(6):
        lo, hi = BAND_EDGES[i], BAND_EDGES[i + 1]
        band = power[(freq > lo) & (freq <= hi)].sum()
        out[f"band{i}"] = band
        out[f"share{i}"] = band / total
    out["centroid"] = float((power[1:] * freq[1:]).sum() / total)
    one_sided = np.array([power[j] + (power[n - j] if n - j != j else 0.0) for j in range(1, n // 2 + 1)])
    p = one_sided / total
    p = p[p > 0]
    out["entropy"] = float(-(p * np.log(p)).sum() / np.log(n // 2))
    return out


def test_rich_kinds_match_an_independent_computation() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(96)
    x = np.column_stack(
        [rng.normal(size=96), np.sin(t / 3.0) + 0.1 * rng.normal(size=96), 5 + rng.exponential(size=96)]
    )
    window, stride = 32, 16
    got = family_features(x, window, stride, RICH_KINDS)
    assert set(got) == set(RICH_KINDS)
    for m in range(5):
        for j in range(3):
            want = _expected_rich(x[m * stride : m * stride + window, j])
            for kind in RICH_KINDS:
                assert got[kind][m, j] == pytest.approx(want[kind], rel=1e-9, abs=1e-12), (kind, m, j)
    # the six bands split the paper's energy (Parseval)
    energy, _ = energy_and_mean(x, window, stride)
    np.testing.assert_allclose(sum(got[f"band{i}"] for i in range(6)), energy, rtol=1e-12)


def test_rich_kinds_by_hand() -> None:
    # x = 0 1 0 1: mean 0.5, deviations ±0.5, all of it at the Nyquist frequency
    got = family_features(np.array([[0.0], [1.0], [0.0], [1.0]]), 4, 4, RICH_KINDS)
    one = {k: float(v[0, 0]) for k, v in got.items()}
    assert one["std"] == pytest.approx(0.5)
    assert one["rms"] == pytest.approx(np.sqrt(0.5))
    assert (one["min"], one["max"], one["ptp"]) == (0.0, 1.0, 1.0)
    assert one["skew"] == pytest.approx(0.0, abs=1e-12)
    assert one["kurtosis"] == pytest.approx(-2.0)  # (0.5⁴) / (0.25²) − 3
    assert one["mcr"] == 1.0  # 3 crossings over 3 pairs
    assert one["denergy"] == pytest.approx(3.0)
    assert one["band5"] == pytest.approx(1.0)  # the whole energy, 4 · 0.25
    assert [one[f"band{i}"] for i in range(5)] == pytest.approx([0.0] * 5, abs=1e-12)
    assert one["share5"] == pytest.approx(1.0)
    assert one["centroid"] == pytest.approx(1.0)
    assert one["entropy"] == pytest.approx(0.0, abs=1e-12)  # one occupied bin of two


def test_constant_and_two_sample_windows_give_the_documented_values() -> None:
    # a constant window, an all-zero one, and a constant far from zero
    x = np.column_stack([np.full(8, 3.0), np.zeros(8), np.full(8, 1e6 + 0.1)])
    got = family_features(x, 8, 8, RICH_KINDS)
    for kind in RICH_KINDS:
        assert np.isfinite(got[kind]).all(), kind
    zero_kinds = ["std", "ptp", "skew", "kurtosis", "mcr", "denergy", "centroid", "entropy"]
    zero_kinds += [f"band{i}" for i in range(6)] + [f"share{i}" for i in range(6)]
    for kind in zero_kinds:
        assert got[kind][0].tolist() == pytest.approx([0.0, 0.0, 0.0], abs=1e-9), kind
    assert got["rms"][0].tolist() == pytest.approx([3.0, 0.0, 1e6 + 0.1])
    assert got["min"][0].tolist() == got["max"][0].tolist() == [3.0, 0.0, 1e6 + 0.1]
    # N = 2, x = 0 2: deviations ±1; the only non-DC bin is the Nyquist one
    two = {k: float(v[0, 0]) for k, v in family_features(np.array([[0.0], [2.0]]), 2, 2, RICH_KINDS).items()}
    assert two["std"] == pytest.approx(1.0)
    assert two["skew"] == pytest.approx(0.0, abs=1e-12)
    assert two["kurtosis"] == pytest.approx(-2.0)
    assert two["mcr"] == 1.0
    assert two["denergy"] == pytest.approx(4.0)
    assert two["band5"] == pytest.approx(2.0)
    assert [two[f"band{i}"] for i in range(5)] == [0.0] * 5
    assert [two[f"share{i}"] for i in range(6)] == pytest.approx([0, 0, 0, 0, 0, 1.0])
    assert two["centroid"] == pytest.approx(1.0)
    assert two["entropy"] == 0.0  # a single bin


def _multi(n: int = 40, time: np.ndarray | None = None) -> Recording:
    rng = np.random.default_rng(5)
    t = np.arange(n) / 10.0 if time is None else time
    return Recording.from_arrays(
        t,
        {
            "joint.fl_kn.load": rng.normal(size=n),
            "joint.fl_kn.velocity": 100 + rng.normal(size=n).cumsum(),
            "foot.fl.penetration_mean": rng.normal(size=n) * 0.01,
            "cmd.linear.x": np.ones(n),
        },
        labels=np.array(["g"] * n),
        meta=RecordingMeta(rate_hz=10.0),
    )


def test_paper_preset_windows_equal_the_old_computation_exactly() -> None:
    rec = _multi()
    spec = families_spec(rec.names, "paper")
    assert spec == default_spec(rec.names)
    win = window_features(rec, spec, window=6, stride=1)
    e, _ = energy_and_mean(rec.values[:, rec.index_of(spec.energy)], 6, 1)
    _, mu = energy_and_mean(rec.values[:, rec.index_of(spec.mean)], 6, 1)
    assert np.array_equal(win.X, np.hstack([e, mu]))
    assert win.names == ("energy:joint.fl_kn.load", "energy:joint.fl_kn.velocity", "mean:foot.fl.penetration_mean")


def test_rich_preset_and_kind_lists() -> None:
    rec = _multi()
    rich = families_spec(rec.names, "rich")
    signals = ["joint.fl_kn.load", "joint.fl_kn.velocity", "foot.fl.penetration_mean"]  # never cmd.*
    assert rich.signals == signals
    assert len(rich.names) == (len(FEATURE_KINDS) - len(GAIT_KINDS)) * 3 == 75  # cadence: gait windows only
    assert rich.names[:3] == [f"energy:{s}" for s in signals]
    assert rich.names[-1] == "entropy:foot.fl.penetration_mean"
    picked = families_spec(rec.names, "skew, energy")
    assert picked.names == [f"energy:{s}" for s in signals] + [f"skew:{s}" for s in signals]
    assert families_spec(rec.names, "paper,std").names == [*default_spec(rec.names).names] + [
        f"std:{s}" for s in signals
    ]
    for bad in ("", "variance", "paper,fft", "cadence"):
        with pytest.raises(InputError, match="feature famil"):
            families_spec(rec.names, bad)


def test_any_feature_names_round_trip() -> None:
    rec = _multi()
    rich = families_spec(rec.names, "rich")
    assert FeatureSpec.from_names(rich.names) == rich
    for name in rich.names:
        kind, signal = parse_feature_name(name)
        assert f"{kind}:{signal}" == name
    mixed = FeatureSpec.from_names(["kurtosis:a", "energy:b", "band4:a", "mean:c"])
    assert mixed.names == ["energy:b", "mean:c", "kurtosis:a", "band4:a"]
    assert mixed.signals == ["b", "c", "a"]
    win = window_features(
        Recording.from_arrays(np.arange(12) / 10.0, {k: np.arange(12.0) ** 2 for k in "abc"}), mixed, window=4
    )
    assert win.names == tuple(mixed.names)
    # window 0, 1, 4, 9: energy (2.5² + 1.5² + 0.5² + 5.5²) = 49, mean 3.5
    assert win.X[0, :2].tolist() == pytest.approx([49.0, 3.5])
    blocks = np.arange(12.0).reshape(3, 4) ** 2
    np.testing.assert_allclose(win.X[:, 2], stats.kurtosis(blocks, axis=1))
    np.testing.assert_allclose(win.X[:, 3], [_expected_rich(b)["band4"] for b in blocks], atol=1e-12)


def test_rich_windows_never_cross_a_gap() -> None:
    t = np.concatenate([np.arange(10) / 10.0, 5.0 + np.arange(10) / 10.0])
    rec = _multi(20, time=t)
    spec = families_spec(rec.names, "rich")
    win = window_features(rec, spec, window=4, stride=1)
    assert win.end.tolist() == [*range(3, 10), *range(13, 20)]
    for half in (rec.slice(0, 10), rec.slice(10, 20)):
        part = window_features(half, spec, window=4, stride=1)
        np.testing.assert_array_equal(part.X, win.X[win.end >= 10] if half.time[0] > 1 else win.X[win.end < 10])


def test_rich_stride_one_equals_stride_n_at_aligned_ends() -> None:
    rec = _multi(50)
    spec = families_spec(rec.names, "rich")
    dense = window_features(rec, spec, window=8, stride=1)
    sparse = window_features(rec, spec, window=8, stride=8)
    aligned = np.isin(dense.end, sparse.end)
    assert sparse.end.tolist() == [7, 15, 23, 31, 39, 47]
    np.testing.assert_allclose(dense.X[aligned], sparse.X, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------- the plan
def _full_before_the_plan(values: np.ndarray, window: int, stride: int) -> dict[str, np.ndarray]:
    """Every kind on every signal as the package computed them before :class:`FeaturePlan` (a frozen copy of
    that code: ``energy_and_mean`` and ``_rich_block`` on the whole sliding view), windows × signals each."""
    view = sliding_window_view(values, window, axis=0)[::stride]
    n = window
    mu = view.mean(axis=-1)
    dev = view - mu[..., None]
    out = {"energy": np.einsum("msk,msk->ms", dev, dev), "mean": mu}
    dev2 = dev * dev
    var = dev2.mean(axis=-1)
    scale = np.abs(view).max(axis=-1)
    const = np.sqrt(var) <= 1e-12 * scale
    safe = np.where(const, 1.0, var)
    out["std"] = np.sqrt(var)
    out["rms"] = np.sqrt(np.einsum("msk,msk->ms", view, view) / n)
    out["min"], out["max"] = view.min(axis=-1), view.max(axis=-1)
    out["ptp"] = out["max"] - out["min"]
    out["skew"] = np.where(const, 0.0, (dev2 * dev).mean(axis=-1) / safe**1.5)
    out["kurtosis"] = np.where(const, 0.0, (dev2 * dev2).mean(axis=-1) / safe**2 - 3.0)
    above = dev > 0
    out["mcr"] = np.where(const, 0.0, np.count_nonzero(above[..., 1:] != above[..., :-1], axis=-1) / (n - 1))
    diff = np.diff(view, axis=-1)
    out["denergy"] = np.einsum("msk,msk->ms", diff, diff)
    spectrum = np.fft.rfft(dev, axis=-1)
    weight = np.full(spectrum.shape[-1], 2.0 / n)
    weight[0] = 0.0
    if n % 2 == 0:
        weight[-1] = 1.0 / n
    power = (spectrum.real**2 + spectrum.imag**2) * weight
    rel = np.arange(n // 2 + 1) / (n / 2.0)
    bounds = [int(np.searchsorted(rel, edge, side="right")) for edge in BAND_EDGES]
    total = power.sum(axis=-1)
    flat = const | (total <= 0)
    tsafe = np.where(flat, 1.0, total)
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        band = power[..., a:b].sum(axis=-1)
        out[f"band{i}"], out[f"share{i}"] = band, np.where(flat, 0.0, band / tsafe)
    share = power[..., 1:] / tsafe[..., None]
    out["centroid"] = np.where(flat, 0.0, share @ rel[1:])
    bins = share.shape[-1]
    plogp = np.where(share > 0, share * np.log(np.where(share > 0, share, 1.0)), 0.0)
    entropy = -plogp.sum(axis=-1) / np.log(bins) if bins > 1 else np.zeros_like(total)
    out["entropy"] = np.where(flat, 0.0, entropy)
    return out


def _plan_signals() -> tuple[list[str], np.ndarray]:
    """Six signals: noise, a sine, a drifting offset (odometry-like), a constant, a spiky one, an alternating one."""
    rng = np.random.default_rng(11)
    n = 160
    t = np.arange(n)
    columns = [
        rng.normal(size=n),
        np.sin(t / 2.5) + 0.05 * rng.normal(size=n),
        1e4 + 0.3 * t + rng.normal(0, 0.01, n),
        np.full(n, 7.5),
        rng.exponential(size=n) ** 3,
        (-1.0) ** t + 0.01 * rng.normal(size=n),
    ]
    return [f"s{j}" for j in range(len(columns))], np.column_stack(columns)


@pytest.mark.parametrize(("window", "stride"), [(2, 1), (9, 1), (9, 9), (28, 3), (33, 33), (50, 7)])
def test_plan_equals_the_full_computation_for_every_family(window: int, stride: int) -> None:
    """Each kind asked for on a random subset of the signals, in a shuffled order: the plan computes only those
    columns, and each equals the full computation's (every kind on every signal) to 1e-12."""
    signals, values = _plan_signals()
    kinds = [k for k in FEATURE_KINDS if k not in GAIT_KINDS]  # cadence: gait windows only
    rng = np.random.default_rng(window * 100 + stride)
    names = [f"{k}:{s}" for k in kinds for s in signals if rng.random() < 0.4]
    names += [f"{k}:s2" for k in kinds if f"{k}:s2" not in names]  # every kind at least once
    names = [names[i] for i in rng.permutation(len(names))]
    plan = FeaturePlan(names)
    assert set(plan.kinds) == set(kinds) and len(plan) == len(names)
    cols = [signals.index(s) for s in plan.signals]
    got = plan.compute(values[:, cols], window, stride)
    full = _full_before_the_plan(values, window, stride)
    assert got.shape == (full["energy"].shape[0], len(names))
    # the deviations about a window's mean are only known to rounding of max |x| (the full computation's own
    # mean already differs in its last bits with the number of signals in the array): on the drifting signal,
    # 1e4 ± 1, a dimensionless kind is defined to 1e-12 · max|x|/σ, an energy-like one to that times the energy
    magnitude = np.maximum(np.abs(full["min"]), np.abs(full["max"]))
    condition = magnitude / np.maximum(full["std"], 1e-300)
    condition[~np.isfinite(condition) | (full["std"] <= 1e-12 * magnitude)] = 1.0
    unit = {k: full["energy"] for k in ("energy", "denergy", *(f"band{i}" for i in range(6)))}
    unit |= {k: magnitude for k in ("mean", "std", "rms", "min", "max", "ptp")}
    for c, name in enumerate(names):
        kind, signal = parse_feature_name(name)
        j = signals.index(signal)
        atol = 1e-12 * condition[:, j] * (unit[kind][:, j] if kind in unit else 1.0)
        error = np.abs(got[:, c] - full[kind][:, j])
        assert np.all(error <= atol + 1e-12 * np.abs(full[kind][:, j])), (name, float(error.max()))
    # one window through :meth:`FeaturePlan.window` (the streaming path) is the same row
    last = values[(got.shape[0] - 1) * stride : (got.shape[0] - 1) * stride + window][:, cols]
    np.testing.assert_allclose(plan.window(last), got[-1], rtol=1e-12, atol=1e-12)


def test_plan_computes_only_what_it_is_asked_for() -> None:
    """One kind on one signal: the kinds and signals it needs, nothing else; the paper's kinds stay bit for bit."""
    _, values = _plan_signals()
    plan = FeaturePlan(["band3:s1"])
    assert plan.kinds == ("band3",) and plan.signals == ("s1",)
    full = _full_before_the_plan(values, 16, 4)
    np.testing.assert_allclose(plan.compute(values[:, [1]], 16, 4)[:, 0], full["band3"][:, 1], rtol=1e-12)
    # the paper's kinds: bit for bit the code before the plan on the same columns (what the paper pipeline ran)
    paper = FeaturePlan(["energy:s2", "mean:s0", "energy:s0"])
    got = paper.compute(values[:, [2, 0]], 9, 1)
    full = _full_before_the_plan(values[:, [2, 0]], 9, 1)
    assert np.array_equal(got, np.column_stack([full["energy"][:, 0], full["mean"][:, 1], full["energy"][:, 1]]))
    assert FeaturePlan([]).compute(values[:, :0], 9, 1).shape == (len(values) - 8, 0)


def _turned(values: np.ndarray, names: list[str], yaw: np.ndarray) -> np.ndarray:
    """``values`` seen from an odometry frame rotated by ``yaw`` (per sample): every odom-frame x/y pair rotates,
    the quaternion's yaw turns; body-frame signals and vertical axes are untouched."""
    out = values.copy()
    c, s = np.cos(yaw), np.sin(yaw)
    col = {n: i for i, n in enumerate(names)}
    for n in names:
        if n.endswith(".x") and n[:-2] + ".y" in col and ("odom" in n or "slip" in n or "normal" in n):
            i, j = col[n], col[n[:-2] + ".y"]
            out[:, i] = c * values[:, i] - s * values[:, j]
            out[:, j] = s * values[:, i] + c * values[:, j]
    qz, qw = col["body.odom.orientation.z"], col["body.odom.orientation.w"]
    out[:, qz], out[:, qw] = np.sin(yaw / 2), np.cos(yaw / 2)
    return out


def test_heading_free_features_do_not_change_with_the_heading() -> None:
    names = [
        "joint.fl_hx.load", "body.odom.position.x", "body.odom.position.y", "body.odom.position.z",
        "body.odom.orientation.x", "body.odom.orientation.y", "body.odom.orientation.z", "body.odom.orientation.w",
        "body.vel_odom.linear.x", "body.vel_odom.linear.y", "body.vel_body.linear.x", "body.vel_body.angular.z",
        "foot.fl.contact_normal.x", "foot.fl.contact_normal.y", "foot.fl.contact_normal.z",
        "foot.fl.slip_velocity.x", "foot.fl.slip_velocity.y", "foot.fl.penetration_mean",
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    n = 60
    values = rng.normal(size=(n, len(names)))
    values[:, names.index("body.odom.orientation.z")] = 0.0
    values[:, names.index("body.odom.orientation.w")] = 1.0
    straight = Recording.from_arrays(np.arange(n) * 0.06, values=values, names=names)
    turning = Recording.from_arrays(np.arange(n) * 0.06, values=_turned(values, names, 0.5 * np.arange(n) * 0.06),
                                    names=names)  # fmt: skip
    spec = default_spec(names)
    free = heading_free_spec(spec)
    assert [heading_dependent(s) for s in names] == [
        False, True, True, True, True, True, True, True, True, True, False, False, True, True, False, True, True, False
    ]  # fmt: skip
    assert free.energy == tuple(s for s in spec.energy if not heading_dependent(s)) and free.mean == spec.mean
    a, b = window_features(straight, free, 9), window_features(turning, free, 9)
    np.testing.assert_array_equal(a.X, b.X)
    full_a, full_b = window_features(straight, spec, 9), window_features(turning, spec, 9)
    assert not np.allclose(full_a.X, full_b.X)  # the paper's candidates see the turn


@pytest.mark.parametrize("window", [2, 9, 16, 33])
def test_a_plan_of_some_columns_has_the_bits_of_the_full_computation(window: int) -> None:
    """What pass 2 of ``train_partitioned`` and a model's plan compute: any subset of the candidates, down to one
    kind of one signal (a group of one signal is summed in another order by numpy unless computed twice)."""
    rng = np.random.default_rng(window)
    n = 600
    signals = {f"s{j}": rng.normal(size=n) * 10 ** rng.uniform(-2, 3) + rng.uniform(-1e3, 1e3) for j in range(7)}
    signals["slow"] = np.sin(np.arange(n) / 40.0)
    rec = Recording.from_arrays(np.arange(n) / 50.0, signals, labels=np.array(["g"] * n), meta=RecordingMeta(50.0))
    spec = families_spec(rec.names, "rich")
    full = window_features(rec, spec, window)
    subsets = [[name] for name in spec.names[:: max(1, len(spec.names) // 40)]]
    subsets += [[f"{k}:slow" for k in FEATURE_KINDS if k not in GAIT_KINDS]]  # every kind of one signal
    subsets += [list(rng.choice(spec.names, size, replace=False)) for size in (2, 5, 22, 60)]
    for names in subsets:
        got = window_features(rec, FeatureSpec.from_names(names), window)
        assert got.columns(names).tobytes() == full.columns(names).tobytes(), names
