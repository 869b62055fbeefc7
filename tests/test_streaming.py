"""The streaming classifier: equal to the offline pipeline on every window, robust to bad input, O(N) memory."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import FeatureSpec, energy_and_mean
from proprioterrain.gait import GaitWindowing
from proprioterrain.io import save_model
from proprioterrain.mobility import default_profiles
from proprioterrain.model import TerrainClassifier, TerrainModel, train
from proprioterrain.signals import Recording
from proprioterrain.smoothing import SPEED_SIGNALS, BayesFilter
from proprioterrain.streaming import (
    UNKNOWN,
    EnergyMean,
    ExponentialSmoothing,
    MajoritySmoothing,
    Prediction,
    Rolling,
    StreamingClassifier,
    offline_filtered,
    parse_smoothing,
)

from conftest import TERRAIN_STYLE, synthetic_recording, with_gait

DEFAULT_COSTS = default_profiles().costs()  # the streaming classifier's default: the shipped profiles' costs

ROOT = Path(__file__).resolve().parents[1]
ODOM = "body.odom.position.x"
MIXED = ["concrete", "grass", "rocks", "grass", "concrete", "rocks", "concrete", "rocks", "grass", "concrete"]


def with_odometry(rec: Recording, seed: int, *, jitter: float = 0.05, gaps: tuple[int, ...] = ()) -> Recording:
    """``rec`` with jittered stamps, optional gaps (6 periods) and a drifting odometry position at x ≈ 1000 m."""
    rng = np.random.default_rng(seed)
    period = 1.0 / rec.rate
    steps = period * (1.0 + rng.uniform(-jitter, jitter, len(rec)))
    steps[0] = 0.0
    steps[list(gaps)] = 6.0 * period
    time = rec.time[0] + np.cumsum(steps)
    odom = 1000.0 + 1.0 * (time - time[0]) + rng.normal(0, 0.002, len(rec))
    values = np.column_stack([rec.values, odom])
    return Recording.from_arrays(time, values=values, names=[*rec.names, ODOM], labels=rec.labels, meta=rec.meta)


@pytest.fixture(scope="module")
def model() -> TerrainModel:
    """Every candidate feature kept (energy of each signal incl. the drifting odometry, mean of penetration)."""
    recs = [with_odometry(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    names = [n for n in recs[0].names if not n.startswith("cmd.")]
    spec = FeatureSpec(
        energy=tuple(n for n in names if "penetration" not in n), mean=tuple(n for n in names if "penetration" in n)
    )
    return train(recs, window=9, n_features=len(spec.names), variance=0.9, spec=spec)


@pytest.fixture(scope="module")
def mixed() -> Recording:
    """A long mixed-terrain run (5,000 samples) with two gaps."""
    return with_odometry(synthetic_recording(MIXED, seconds_each=30.0, seed=7), seed=7, gaps=(1700, 3300))


def stream(clf: StreamingClassifier, rec: Recording) -> list[Prediction | None]:
    values = rec.values[:, rec.index_of(clf.signals)]
    return [clf.update_array(t, v) for t, v in zip(rec.time.tolist(), values, strict=True)]


def regular(n: int = 60, seed: int = 3) -> Recording:
    """A short gap-free run with exactly regular stamps."""
    return with_odometry(synthetic_recording(["grass"], seconds_each=n / 16.7, seed=seed), seed=seed, jitter=0.0)


# ---------------------------------------------------------------------------------------------------- equality
def test_matches_offline_pipeline_on_every_window(model: TerrainModel, mixed: Recording) -> None:
    assert len(mixed) >= 5000 and len(model.features) == 10 and ODOM in model.signals
    win = model.windows(mixed, stride=1)
    offline_labels, offline_proba = model.predict_windows(win)
    X = win.columns(model.features)
    dist, idx = model.kneighbors(model.project(X))
    novelty = model.novelty(dist)

    clf = StreamingClassifier(model)
    preds: list[Prediction] = []
    features: list[NDArray[np.float64]] = []
    values = mixed.values[:, mixed.index_of(clf.signals)]
    resets = []
    for i, (t, v) in enumerate(zip(mixed.time.tolist(), values, strict=True)):
        p = clf.update_array(t, v)
        if p is not None and p.ok:
            preds.append(p)
            row = clf.features()
            assert row is not None
            features.append(row)
        elif p is not None:
            resets.append((i, p))
    assert [i for i, _ in resets] == mixed.gaps().tolist() == [1700, 3300]
    assert all("gap" in p.reason and p.label == UNKNOWN and p.sample == "reset" for _, p in resets)
    assert {p.sample for p in preds} == {"taken"}

    assert len(preds) == len(win) > 4900
    np.testing.assert_array_equal([p.time for p in preds], win.time)
    scale = np.abs(X).max(axis=0)
    np.testing.assert_allclose(np.array(features) / scale, X / scale, rtol=1e-9, atol=1e-12)
    knn = np.array([p.knn_label for p in preds])
    np.testing.assert_array_equal(knn, offline_labels)
    np.testing.assert_allclose([[p.probabilities[c] for c in model.classes] for p in preds], offline_proba, atol=1e-12)
    np.testing.assert_allclose([p.novelty for p in preds], novelty, rtol=1e-9)
    np.testing.assert_array_equal([p.label for p in preds], np.where(novelty > 1.0, UNKNOWN, offline_labels))
    # distance-weighted votes, computed here from the offline neighbours
    w = 1.0 / dist
    votes = model.train_labels[idx]
    expected = np.stack([(w * (votes == c)).sum(axis=1) for c in range(len(model.classes))], axis=1) / w.sum(1)[:, None]
    np.testing.assert_allclose([[p.weighted_probabilities[c] for c in model.classes] for p in preds], expected)
    assert np.mean(knn == win.labels) > 0.8  # the synthetic terrains are separable


def test_single_neighbour_model_matches_offline(mixed: Recording) -> None:
    recs = [with_odometry(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    one = train(recs, window=9, n_features=5, variance=0.9, n_neighbors=1)
    part = mixed.slice(0, 1500)
    win = one.windows(part, stride=1)
    labels, _ = one.predict_windows(win)
    preds = [p for p in stream(StreamingClassifier(one), part) if p is not None]
    np.testing.assert_array_equal([p.knn_label for p in preds], labels)
    assert all(p.weighted_probabilities[p.knn_label] == 1.0 for p in preds)


def test_hand_made_model_ties_and_weights() -> None:
    """Four neighbours, two per class: the tie goes to the class listed first, as offline; weights are 1/d."""
    points = np.array([[0.0, 1.1], [0.0, 0.9], [0.2, 1.0], [-0.2, 1.0], [5.0, 5.0]])
    hand = TerrainModel(
        features=("energy:x", "mean:y"), classes=("a", "b", "c"), scale_mean=np.zeros(2), scale_std=np.ones(2),
        pca_mean=np.zeros(2), components=np.eye(2), explained_variance_ratio=np.array([0.5, 0.5]),
        train_features=points, train_points=points, train_labels=np.array([1, 1, 0, 0, 2]), n_neighbors=4,
        novelty_threshold=0.5,
        params={}, window=3, rate_hz=10.0,
    )  # fmt: skip
    clf = StreamingClassifier(hand)
    out = [clf.update(0.1 * i, {"x": 7.0, "y": 1.0}) for i in range(3)]  # energy 0, mean 1 → z = (0, 1)
    p = out[-1]
    assert out[:2] == [None, None] and p is not None
    assert p.label == p.knn_label == "a" == hand.predict([[0.0, 1.0]])[0]
    assert p.probabilities == {"a": 0.5, "b": 0.5, "c": 0.0}
    assert p.weighted_probabilities == pytest.approx({"a": 1 / 3, "b": 2 / 3, "c": 0.0})
    assert p.novelty == pytest.approx(0.15 / 0.5) and p.cost == DEFAULT_COSTS[UNKNOWN]  # "a" is not in the map
    exact = [clf.update(0.1 * i, {"x": 7.0, "y": 0.9}) for i in range(3, 6)][-1]  # on a training point
    assert exact is not None and exact.weighted_probabilities == {"a": 0.0, "b": 1.0, "c": 0.0}


def test_mapping_path_equals_array_path(model: TerrainModel) -> None:
    rec = regular(40)
    a, b = StreamingClassifier(model), StreamingClassifier(model)
    for i, t in enumerate(rec.time.tolist()):
        sample = {name: float(rec.values[i, j]) for j, name in enumerate(rec.names)}  # extra signals ignored
        pa, pb = a.update(t, sample), b.update_array(t, rec.values[i, rec.index_of(b.signals)])
        assert pa == pb


def test_push_then_classify_equals_update(model: TerrainModel) -> None:
    rec = regular(30)
    a, b = StreamingClassifier(model), StreamingClassifier(model)
    for i, t in enumerate(rec.time.tolist()):
        sample = dict(zip(rec.names, rec.values[i].tolist(), strict=True))
        assert a.push(t, sample) == ""
        assert a.classify() == b.update(t, sample)


# ---------------------------------------------------------------------------------------------------- window
def test_rolling_energy_mean_by_hand() -> None:
    stat = EnergyMean(2)
    roll = Rolling(stat, 3)
    for x in ([1.0, 10.0], [2.0, 10.0], [3.0, 10.0], [5.0, 10.0]):
        roll.update(np.array(x))
    assert roll.full and len(roll) == 3
    np.testing.assert_allclose(stat.mean, [10.0 / 3.0, 10.0])  # window {2, 3, 5}
    np.testing.assert_allclose(stat.energy, [(2 - 10 / 3) ** 2 + (3 - 10 / 3) ** 2 + (5 - 10 / 3) ** 2, 0.0])
    roll.reset()
    assert len(roll) == 0 and stat.n == 0


def _running(x: NDArray[np.float64], window: int, recompute_every: int) -> tuple[NDArray[np.float64], ...]:
    stat = EnergyMean(x.shape[1])
    roll = Rolling(stat, window, recompute_every=recompute_every)
    energy, mean = [], []
    for row in x:
        roll.update(row.copy())
        if roll.full:
            energy.append(stat.energy)
            mean.append(stat.mean)
    return np.array(energy), np.array(mean)


def test_running_sums_stay_exact_over_a_long_drifting_stream() -> None:
    rng = np.random.default_rng(0)
    n, window = 30_000, 9
    t = np.arange(n) * 0.06
    x = np.column_stack([1e4 + 3.0 * t + rng.normal(0, 0.01, n), rng.normal(0, 1, n), np.full(n, 7.0)])
    exact_e, exact_m = energy_and_mean(x, window, 1)
    scale = np.abs(x).max(axis=0)
    errors = {}
    for every in (1, 64, 10**9):
        energy, mean = _running(x, window, every)
        np.testing.assert_allclose(mean / scale, exact_m / scale, rtol=1e-12, atol=1e-13)
        errors[every] = float(np.max(np.abs(energy - exact_e) / np.maximum(exact_e, 1e-300)))
        assert np.all(energy[:, 2] == 0.0)  # a constant signal has exactly no energy
    # the drifting column is the hard one (window energy ~1e-9 of its squared magnitude): exact recomputation
    # is what keeps it right; without it the rounding of 30,000 updates shows
    assert errors[1] < 1e-12 and errors[64] < 1e-9 < errors[10**9]


def test_memory_is_window_times_used_signals(model: TerrainModel, mixed: Recording) -> None:
    clf = StreamingClassifier(model)
    stream(clf, mixed.slice(0, 500))
    assert clf.buffer.shape == (model.window, len(model.signals))
    assert len(clf.signals) < mixed.n_signals  # cmd.* and unused signals are not kept
    np.testing.assert_array_equal(clf.buffer, mixed.values[491:500][:, mixed.index_of(clf.signals)])


# ---------------------------------------------------------------------------------------------------- problems
def test_none_while_the_buffer_fills(model: TerrainModel) -> None:
    clf = StreamingClassifier(model)
    rec = regular(20)
    out = stream(clf, rec.slice(0, model.window - 1))
    assert out == [None] * (model.window - 1)
    assert clf.status == f"buffer filling ({model.window - 1}/{model.window})"
    assert clf.classify() is None and clf.features() is None


def test_gap_resets_the_buffer(model: TerrainModel) -> None:
    rec = regular(60)
    t = rec.time.copy()
    t[30:] += 0.5  # > 2 periods
    gapped = Recording.from_arrays(t, values=rec.values, names=rec.names, labels=rec.labels, meta=rec.meta)
    out = stream(StreamingClassifier(model), gapped)
    assert out[30] is not None and out[30].label == UNKNOWN and "gap" in out[30].reason
    assert math.isnan(out[30].novelty) and out[30].cost == DEFAULT_COSTS[UNKNOWN]
    assert out[31 : 30 + model.window - 1] == [None] * (model.window - 2)
    fresh = stream(StreamingClassifier(model), gapped.slice(30, 60))
    assert out[30 + model.window - 1 :] == fresh[model.window - 1 :]
    assert all(p is not None and p.ok for p in fresh[model.window - 1 :])


def _bad_samples(clf: StreamingClassifier, t: float, good: dict[str, float]) -> list[tuple[object, object, str]]:
    """(stamp, sample, expected words in the reason) for samples the classifier must skip."""
    first = clf.signals[0]
    return [
        (t, {**good, first: math.nan}, f"signal {first}"),
        (t, {**good, first: math.inf}, "nan/inf"),
        (t, {k: v for k, v in good.items() if k != first}, f"missing signal {first}"),
        (t, {**good, first: None}, "None counts as nan"),
        (t, {**good, first: "x"}, "unusable value 'x'"),
        (t, [1.0, 2.0], "not a mapping"),
        (math.nan, good, "not finite"),
        ("later", good, "not finite"),
        (None, good, "not finite"),
    ]


def test_bad_samples_are_skipped_and_never_raise(model: TerrainModel) -> None:
    rec = regular(40)
    period = 1.0 / rec.rate
    clean = stream(StreamingClassifier(model), rec)
    clf = StreamingClassifier(model)
    seen: list[Prediction | None] = []
    for i, t in enumerate(rec.time.tolist()):
        good = dict(zip(rec.names, rec.values[i].tolist(), strict=True))
        seen.append(clf.update(t, good))
        if i in (3, 20):  # between two good samples: the buffer must not notice
            for stamp, sample, words in _bad_samples(clf, t + period / 2, good):
                p = clf.update(stamp, sample)  # type: ignore[arg-type]
                assert p is not None and p.label == UNKNOWN and words in p.reason and "skipped" in p.reason
                assert p.sample == "skipped"  # said by a field, not only by the text
                assert p.probabilities == dict.fromkeys(model.classes, 0.0) and p.cost == DEFAULT_COSTS[UNKNOWN]
            # the same through the array path
            x = rec.values[i, rec.index_of(clf.signals)]
            for stamp, values, words in [
                (t + period / 2, x[:-1], f"has {x.size - 1} values"),
                (t + period / 2, np.where(np.arange(x.size) == 1, np.nan, x), f"signal {clf.signals[1]}"),
                (t + period / 2, "abc", "not numbers"),
                (t, x, "duplicate stamp"),
                (t - period, x, "out-of-order stamp"),
            ]:
                p = clf.update_array(stamp, values)
                assert p is not None and p.label == UNKNOWN and words in p.reason and p.sample == "skipped"
    assert seen == clean


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
def test_values_too_large_to_classify_never_raise(model: TerrainModel) -> None:
    clf = StreamingClassifier(model, unknown_threshold=None)
    x = np.full(len(clf.signals), 1e160)  # finite, but the distance to any training window overflows
    out = [clf.update_array(i * 0.06, x) for i in range(model.window)]
    assert out[-1] is not None and out[-1].label == UNKNOWN and "out of range" in out[-1].reason
    assert out[-1].novelty == math.inf and out[-1].sample == "taken"  # buffered, only not classifiable
    nxt = clf.update_array(model.window * 0.06, x / 1e156)  # the stream goes on
    assert nxt is not None and "out of range" in nxt.reason


def test_novel_windows_are_unknown(model: TerrainModel) -> None:
    rec = regular(30)
    scale = np.ones(rec.n_signals)
    scale[rec.names.index("joint.fl_kn.velocity")] = 50.0  # wildly more vibration than any terrain
    odd = Recording.from_arrays(rec.time, values=rec.values * scale, names=rec.names, meta=rec.meta)
    last = stream(StreamingClassifier(model), odd)[-1]
    assert last is not None and last.ok
    assert last.label == UNKNOWN and last.novelty > 1.0 and last.cost == DEFAULT_COSTS[UNKNOWN]
    assert last.knn_label in model.classes and sum(last.probabilities.values()) == pytest.approx(1.0)
    never = stream(StreamingClassifier(model, unknown_threshold=None), odd)[-1]
    assert never is not None and never.label == last.knn_label and never.novelty == last.novelty


def test_cost_map(model: TerrainModel, mixed: Recording) -> None:
    preds = [p for p in stream(StreamingClassifier(model), mixed.slice(0, 1600)) if p is not None]
    by_label = {p.label: p.cost for p in preds}
    assert {"concrete", "grass", "rocks"} <= set(by_label)
    assert by_label == {k: DEFAULT_COSTS[k] for k in by_label}
    custom = StreamingClassifier(model, cost_map={"grass": 0.9, "concrete": 0.0, UNKNOWN: 2.0})
    costs = {p.label: p.cost for p in stream(custom, mixed.slice(0, 1600)) if p is not None}
    assert costs["grass"] == 0.9 and costs["concrete"] == 0.0 and costs["rocks"] == DEFAULT_COSTS["rocks"]
    assert StreamingClassifier(model, cost_map={"rocks": 0.5}).costs == {**DEFAULT_COSTS, "rocks": 0.5}
    # a terrain the map does not list costs as much as unknown
    sand = synthetic_recording(["rocks"], seed=1)
    sand = sand.with_labels(np.full(len(sand), "sand"))
    two = train([synthetic_recording(["concrete"], seed=0), sand], window=9, n_features=4, variance=0.9)
    for cost_map, expected in ((None, DEFAULT_COSTS[UNKNOWN]), ({UNKNOWN: 3.0}, 3.0)):
        out = stream(StreamingClassifier(two, cost_map=cost_map, unknown_threshold=None), sand.slice(0, 40))
        assert {p.cost for p in out if p is not None and p.label == "sand"} == {expected}
    for bad in ({"grass": -1.0}, {"grass": math.nan}, {"grass": "high"}):
        with pytest.raises(InputError, match="grass"):
            StreamingClassifier(model, cost_map=bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------- smoothing
def test_majority_smoothing(model: TerrainModel, mixed: Recording) -> None:
    part = mixed.slice(0, 1500)
    raw = [p for p in stream(StreamingClassifier(model, unknown_threshold=None), part) if p is not None]
    smoothed = StreamingClassifier(model, smoothing="majority:7", unknown_threshold=None)
    smooth_ok = [p for p in stream(smoothed, part) if p is not None]
    assert len(raw) == len(smooth_ok)
    order = {c: i for i, c in enumerate(model.classes)}
    for i, p in enumerate(smooth_ok):
        last = [q.knn_label for q in raw[max(0, i - 6) : i + 1]]
        counts = Counter(last)
        top = max(counts.values())
        assert p.label == min((c for c in counts if counts[c] == top), key=order.__getitem__)
        assert p.probabilities[p.label] == pytest.approx(top / len(last))
    changes = sum(a.label != b.label for a, b in itertools.pairwise(smooth_ok))
    raw_changes = sum(a.label != b.label for a, b in itertools.pairwise(raw))
    assert changes <= raw_changes


def test_exponential_smoothing(model: TerrainModel, mixed: Recording) -> None:
    part = mixed.slice(0, 800)
    raw = [p for p in stream(StreamingClassifier(model, unknown_threshold=None), part) if p is not None]
    ema = [p for p in stream(StreamingClassifier(model, smoothing="ema:0.25"), part) if p is not None]
    state = np.array([raw[0].probabilities[c] for c in model.classes])
    for r, e in zip(raw, ema, strict=True):
        p = np.array([r.probabilities[c] for c in model.classes])
        state = p if r is raw[0] else 0.25 * p + 0.75 * state
        np.testing.assert_allclose([e.probabilities[c] for c in model.classes], state)
        assert e.knn_label == model.classes[int(np.argmax(state))]
        assert e.weighted_probabilities == r.weighted_probabilities  # smoothing leaves the weighted votes


def walking(rec: Recording, seed: int) -> Recording:
    """``rec`` with a planar body velocity: ~0.8 m/s with noise, standing still (noise only) for 2 s in 10."""
    rng = np.random.default_rng(seed)
    moving = ((rec.time - rec.time[0]) % 10.0) < 8.0
    vx = np.where(moving, 0.8, 0.0) + rng.normal(0, 0.01, len(rec))
    vy = np.where(moving, 0.2, 0.0) + rng.normal(0, 0.01, len(rec))
    values = np.column_stack([rec.values, vx, vy])
    return Recording.from_arrays(rec.time, values=values, names=[*rec.names, *SPEED_SIGNALS], labels=rec.labels)


@pytest.mark.parametrize("classifier", ["knn", "svm"])
def test_bayes_filter_matches_forward_filter_offline(model: TerrainModel, mixed: Recording, classifier: str) -> None:
    """Streaming with the Bayes filter = forward_filter over the offline windows (gaps restart it)."""
    fitted = model
    if classifier != "knn":
        recs = [with_odometry(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
        fitted = train(recs, window=9, n_features=10, variance=0.9, classifier=classifier)
    run = walking(mixed.slice(0, 3000), seed=4)
    spec = "bayes:0.3:0.2:0.02"
    clf = StreamingClassifier(fitted, smoothing=spec, unknown_threshold=0.8)
    assert clf.signals[-2:] == SPEED_SIGNALS
    preds = [p for p in stream(clf, run) if p is not None and p.ok]
    bayes = BayesFilter(0.3, evidence_metres=0.2, floor=0.02)
    raw, filtered = offline_filtered(fitted, run, bayes, unknown_threshold=0.8)
    novel = np.array([p.novelty > 0.8 for p in preds])
    assert 0 < novel.sum() < 0.2 * novel.size  # some windows give no evidence (they are unknown on the raw output)
    assert len(preds) == filtered.shape[0] > 2900
    classes = fitted.classes
    np.testing.assert_allclose([[p.probabilities[c] for c in classes] for p in preds], filtered, rtol=0, atol=1e-9)
    np.testing.assert_array_equal([p.knn_label for p in preds], np.asarray(classes)[filtered.argmax(axis=1)])
    got_raw = [[(p.raw_probabilities or {})[c] for c in classes] for p in preds]
    np.testing.assert_allclose(got_raw, raw, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(
        [p.raw_label for p in preds], np.where(novel, UNKNOWN, np.asarray(classes)[raw.argmax(axis=1)])
    )
    assert UNKNOWN not in {p.label for p in preds}
    # the filter flips no more than the raw labels, and holds still while the robot stands
    flips = np.count_nonzero(filtered.argmax(1)[1:] != filtered.argmax(1)[:-1])
    assert flips <= np.count_nonzero(raw.argmax(1)[1:] != raw.argmax(1)[:-1])
    t = np.array([p.time for p in preds])
    still = ((t - run.time[0]) % 10.0 > 8.1) & ((t - run.time[0]) % 10.0 < 9.9)
    same = np.all(filtered[1:] == filtered[:-1], axis=1)
    assert still.sum() > 100 and np.all(same[still[1:] & still[:-1]])


def test_bayes_filter_needs_the_body_velocity(model: TerrainModel, mixed: Recording) -> None:
    clf = StreamingClassifier(model, smoothing="bayes")
    with pytest.raises(ModelError, match=r"lacks signals the model uses: body\.vel_odom\.linear\.x"):
        clf.require(mixed.names, source="run")
    with pytest.raises(InputError, match=r"^run: the bayes filter needs the body velocity"):
        offline_filtered(model, mixed.slice(0, 100).with_meta(source="run"), BayesFilter())


def test_parse_smoothing() -> None:
    assert parse_smoothing(None) is None and parse_smoothing("none") is None and parse_smoothing("") is None
    assert isinstance(parse_smoothing("majority:5"), MajoritySmoothing)
    assert isinstance(parse_smoothing("EMA:0.5"), ExponentialSmoothing)
    for bad in ("majority", "majority:0", "ema:0", "ema:1.5", "median:3", "ema:x"):
        with pytest.raises(InputError):
            parse_smoothing(bad)


# ---------------------------------------------------------------------------------------------------- set-up
def test_load_from_a_model_file(model: TerrainModel, tmp_path: Path) -> None:
    path = save_model(model, tmp_path / "m.npz")
    rec = regular(30)
    assert stream(StreamingClassifier.load(path, smoothing="majority:3"), rec) == stream(
        StreamingClassifier(model, smoothing="majority:3"), rec
    )
    with pytest.raises(ModelError, match="no such model file"):
        StreamingClassifier.load(tmp_path / "absent.npz")


def test_refuses_a_model_or_source_it_cannot_stream(model: TerrainModel) -> None:
    X = np.random.default_rng(0).normal(size=(40, 3))
    bare = TerrainClassifier(n_features=2).fit(X, np.repeat(["a", "b"], 20)).model_
    with pytest.raises(ModelError, match="no window"):
        StreamingClassifier(bare)
    clf = StreamingClassifier(model)
    with pytest.raises(ModelError, match=rf"^ros: lacks signals the model uses: {ODOM}$"):
        clf.require([s for s in clf.signals if s != ODOM], source="ros")
    clf.require([*clf.signals, "extra"])
    with pytest.raises(ModelError, match="resample or retrain"):
        clf.check_rate(50.0)
    with pytest.raises(InputError):
        StreamingClassifier(model, unknown_threshold=math.nan)


def test_prediction_to_dict_is_json(model: TerrainModel) -> None:
    last = stream(StreamingClassifier(model), regular(20))[-1]
    assert last is not None
    data = json.loads(json.dumps(last.to_dict()))
    assert data["label"] == last.label and data["probabilities"] == last.probabilities and data["reason"] == ""


# ---------------------------------------------------------------------------------------------------- benchmark
def test_benchmark_smoke(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_streaming.py"), "--samples", "300"]
    cmd += ["--sklearn-samples", "50", "--train-windows", "300", "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["streaming"]["n"] == 300 and result["sklearn_predict"]["n"] == 50
    assert result["agreement"] == 1.0
    assert {"p50_us", "p99_us", "max_us"} <= set(result["streaming"])
    assert result["bayes_filter"]["cpu_filtered"]["n"] == result["bayes_filter"]["cpu_unfiltered"]["n"] == 300


def test_rich_benchmark_smoke(tmp_path: Path) -> None:
    """bench_rich.py runs end to end: the LightGBM head against the same trees through scikit-learn's API."""
    out = tmp_path / "rich.json"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_rich.py"), "--heads", "gbt", "--train-windows", "150"]
    cmd += ["--windows", "5", "--samples", "40", "--sklearn-samples", "5", "--features", "20", "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    gbt = result["gbt"]
    assert gbt["per_window"]["agreement"] == 1.0 and gbt["streaming"]["agreement"] == 1.0
    assert gbt["streaming"]["ours"]["cpu_best_of_3"]["n"] == 40 - 27  # every classified sample of the stream
    assert set(result["spectrum_per_sample_40_signals"]) == {"9", "17", "28", "50"}


@pytest.mark.parametrize(
    ("families", "classifier"),
    [
        ("rich", "knn"),
        ("rich", "svm"),
        ("rich", "gbt"),
        ("rich", "ens"),
        ("paper", "svm"),
        ("paper", "gbt"),
        ("energy,skew", "knn"),
    ],
)
def test_every_family_and_classifier_matches_offline(families: str, classifier: str) -> None:
    """Every rich kind (and the paper's) under every head: labels identical, probabilities within 1e-9."""
    recs = [with_odometry(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    recs += [with_odometry(synthetic_recording([t], seed=10 + s), seed=10 + s) for s, t in enumerate(TERRAIN_STYLE)]
    fitted = train(
        recs, window=9, n_features=40, variance=0.9, families=families, classifier=classifier,
        classifier_params={"n_rounds": 40} if classifier in ("gbt", "ens") else None,
    )  # fmt: skip
    kinds = {n.partition(":")[0] for n in fitted.features}
    if families == "rich":
        assert len(kinds) > 8  # many families reach the stream, not just energy and mean
    run = with_odometry(synthetic_recording(MIXED[:4], seconds_each=6.0, seed=7), seed=7, gaps=(150,))
    win = fitted.windows(run, stride=1)
    offline_labels, offline_proba = fitted.predict_windows(win)
    preds = [p for p in stream(StreamingClassifier(fitted, unknown_threshold=None), run) if p is not None and p.ok]
    assert len(preds) == len(win) > 300
    np.testing.assert_array_equal([p.knn_label for p in preds], offline_labels)
    np.testing.assert_allclose(
        [[p.probabilities[c] for c in fitted.classes] for p in preds], offline_proba, rtol=0, atol=1e-9
    )
    assert np.mean(offline_labels == win.labels) > 0.5  # chance is 1/3


def test_head_model_still_says_unknown_for_novel_windows() -> None:
    recs = [synthetic_recording([t], seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    fitted = train(recs, window=9, n_features=20, variance=0.9, families="rich", classifier="svm")
    clf = StreamingClassifier(fitted)
    pred = None
    for i in range(20):
        pred = clf.update(100.0 + i / 16.7, dict.fromkeys(fitted.signals, 1e3 * (i % 2)))
    assert pred is not None and pred.ok and pred.label == UNKNOWN and pred.novelty > 1.0
    assert pred.knn_label in fitted.classes and sum(pred.probabilities.values()) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("cycles", "per", "families", "classifier", "smoothing"),
    [(1, "cycle", "paper", "knn", None), (2, "metre", "paper", "knn", "bayes:0.3:0.2:0.02"),
     (2, "sample", "rich", "svm", None), (1, "sample", "energy,skew", "knn", "bayes")],
)  # fmt: skip
def test_gait_windows_match_offline(
    cycles: int, per: str, families: str, classifier: str, smoothing: str | None
) -> None:
    """A gait-window model streamed: one fresh prediction per window the offline pipeline makes (labels identical,
    probabilities within 1e-9, with and without the Bayes filter), the label held between touchdowns, gaps reset."""
    recs = [with_gait(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    gait = GaitWindowing(cycles=cycles, energy_per=per, max_samples=16)
    fitted = train(recs, n_features=12, variance=0.9, families=families, classifier=classifier, gait=gait,
                   speed_features=True)  # fmt: skip
    run = with_gait(
        with_odometry(synthetic_recording(MIXED[:4], seconds_each=8.0, seed=7), seed=7, gaps=(150,)), seed=7
    )
    clf = StreamingClassifier(fitted, unknown_threshold=None, smoothing=smoothing)
    values = run.values[:, run.index_of(clf.signals)]
    preds, fresh = [], []
    for t, v in zip(run.time.tolist(), values, strict=True):
        preds.append(clf.update_array(t, v))
        fresh.append(clf.fresh)
    new = [p for p, f in zip(preds, fresh, strict=True) if f and p is not None and p.ok]
    win = fitted.windows(run)
    if smoothing is None:
        labels, proba = fitted.predict_windows(win)
    else:
        _, proba = offline_filtered(fitted, run, parse_smoothing(smoothing), unknown_threshold=None)  # type: ignore[arg-type]
        labels = np.asarray(fitted.classes)[proba.argmax(axis=1)]
    assert len(new) == len(win) > 40
    np.testing.assert_array_equal([p.knn_label for p in new], labels)
    np.testing.assert_allclose([[p.probabilities[c] for c in fitted.classes] for p in new], proba, rtol=0, atol=1e-9)
    # each fresh prediction comes at the touchdown after its window's last sample, and is held until the next one
    t_new = np.array([p.time for p in new])
    np.testing.assert_array_equal(t_new, run.time[win.end + 1])
    held = [p for p, f in zip(preds, fresh, strict=True) if not f and p is not None and p.ok]
    assert len(held) > len(new)
    assert np.mean(np.asarray(labels) == win.labels) > 0.5  # chance is 1/3
    # the gap (sample 150) resets: nothing to hold until a new window completes
    gap = int(np.flatnonzero(np.diff(run.time) > 3 / run.rate)[0]) + 1
    assert preds[gap] is not None and not preds[gap].ok and preds[gap + 1] is None
