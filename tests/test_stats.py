"""Mergeable window statistics: exact sums, in-memory FCQ/scaler/PCA from totals, train_partitioned, condensing."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from sklearn.decomposition import PCA
from sklearn.preprocessing import StandardScaler

from proprioterrain.cli import main
from proprioterrain.cluster import Executor
from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import FeatureSpec, Windows, families_spec, resolve_window, window_features
from proprioterrain.io import load_model, save_model, write_recording
from proprioterrain.model import (
    TerrainModel,
    candidate_spec,
    common_rate,
    extend,
    mapped_reducer,
    train,
    train_partitioned,
)
from proprioterrain.selection import fcq_ranking
from proprioterrain.signals import Recording
from proprioterrain.stats import WindowStats, fit_front, sum_stats, tree_reduce

from conftest import shared_data, synthetic_recording

CUTS = (0, 1, 2, 2, 40, 41, 300, 700)  # a one-row part, an empty one, uneven sizes


def _data(seed: int = 0, n: int = 700, p: int = 14) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Three classes; columns with large offsets and spreads, a constant, an exact duplicate, a near-copy."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    X = rng.normal(size=(n, p)) * rng.uniform(0.01, 100, p) + rng.uniform(-1e4, 1e4, p)
    X[:, :6] += y[:, None] * rng.uniform(0.3, 3.0, 6) * np.abs(X[:, :6]).mean(axis=0) * 1e-3
    X[:, 7] = X[:, 2]  # exact duplicate of an earlier column: never selected
    X[:, 9] = 5.0  # constant everywhere
    X[:, 11] = 2 * X[:, 3] + 1  # near-copy: |r| clipped to 1, not special-cased
    X[:40, 12] = 0.5  # constant in the first parts only, not overall
    X[:300, 13] = X[:300, 4]  # equal to column 4 in the first parts only
    return X, y


def _parts(X: NDArray[np.float64], y: NDArray[np.intp]) -> list[WindowStats]:
    return [WindowStats.from_windows(X[a:b], y[a:b], 3) for a, b in itertools.pairwise(CUTS)]


def test_sum_of_parts_equals_the_statistics_of_the_concatenated_windows() -> None:
    X, y = _data()
    total = sum_stats(_parts(X, y))
    assert total.counts.tolist() == np.bincount(y, minlength=3).tolist()
    for c in range(3):
        np.testing.assert_allclose(total.means[c], X[y == c].mean(axis=0), rtol=1e-13, atol=1e-12)
    within = sum((X[y == c] - X[y == c].mean(axis=0)).T @ (X[y == c] - X[y == c].mean(axis=0)) for c in range(3))
    np.testing.assert_allclose(total.scatter, within, rtol=1e-10, atol=1e-6)
    centred = X - X.mean(axis=0)
    np.testing.assert_allclose(total.total_scatter(), centred.T @ centred, rtol=1e-10, atol=1e-6)
    np.testing.assert_array_equal(total.minimum, X.min(axis=0))
    np.testing.assert_array_equal(total.maximum, X.max(axis=0))
    assert np.flatnonzero(total.constant()).tolist() == [9]
    assert np.flatnonzero(total.duplicate()).tolist() == [7]


def test_merge_is_associative_and_has_an_identity() -> None:
    X, y = _data(seed=1)
    a, b, c = (WindowStats.from_windows(X[s], y[s], 3) for s in (slice(0, 5), slice(5, 6), slice(6, 700)))
    left, right = (a + b) + c, a + (b + c)
    for name in ("counts", "means", "scatter", "minimum", "maximum", "twins"):
        np.testing.assert_allclose(getattr(left, name), getattr(right, name), rtol=1e-12, atol=1e-7)
    empty = WindowStats.empty(X.shape[1], 3)
    same = a + empty
    np.testing.assert_array_equal(same.means, a.means)
    np.testing.assert_array_equal(same.scatter, a.scatter)
    np.testing.assert_array_equal(same.twins, a.twins)


def test_adding_mismatched_statistics_is_refused() -> None:
    with pytest.raises(InputError, match="cannot add"):
        _ = WindowStats.empty(3, 2) + WindowStats.empty(4, 2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fcq_ranking_from_totals_equals_the_in_memory_ranking(seed: int) -> None:
    X, y = _data(seed)
    total = sum_stats(_parts(X, y))
    ranking, scores, relevance = fcq_ranking(X, y, 10)
    ranking_s, scores_s, relevance_s = total.fcq_ranking(10)
    assert ranking_s.tolist() == ranking.tolist()
    assert 7 not in ranking_s and 9 not in ranking_s
    np.testing.assert_allclose(scores_s, scores, rtol=1e-9)
    np.testing.assert_allclose(relevance_s, relevance, rtol=1e-9, atol=1e-12)


def test_scaler_and_pca_from_totals_match_scikit_learn_within_1e_9() -> None:
    X, y = _data(seed=3)
    sel = [0, 1, 2, 3, 4, 5, 12]
    stats = sum_stats(_parts(X, y)).select(sel)
    scaler = StandardScaler().fit(X[:, sel])
    front = fit_front(stats)
    np.testing.assert_allclose(front.scale_mean, scaler.mean_, rtol=1e-12)
    np.testing.assert_allclose(front.scale_std, scaler.scale_, rtol=1e-9)
    pca = PCA(svd_solver="full").fit((X[:, sel] - scaler.mean_) / scaler.scale_)
    assert np.abs(front.components - pca.components_).max() < 1e-9
    assert np.abs(front.explained_variance_ratio - pca.explained_variance_ratio_).max() < 1e-9
    assert np.abs(front.pca_mean - pca.mean_).max() < 1e-9


def _recordings() -> list[Recording]:
    runs = [("concrete", "rocks"), ("grass",), ("rocks", "grass"), ("concrete",), ("grass", "concrete")]
    return [synthetic_recording(t, seconds_each=12.0, seed=s) for s, t in enumerate(runs)]


def _loader(spec: FeatureSpec, window: int) -> Callable[[Recording], Windows]:
    def load(rec: Recording) -> Windows:
        return window_features([rec], spec, window).training()

    return load


def _columns_loader(window: int, asked: list[tuple[str, ...]]) -> Callable[[Recording, tuple[str, ...]], Windows]:
    """Pass 2's loader: only the asked-for columns computed (a spec of just those, in another order)."""

    def load(rec: Recording, features: tuple[str, ...]) -> Windows:
        asked.append(features)
        return window_features([rec], FeatureSpec.from_names(sorted(features)), window).training()

    return load


@pytest.mark.parametrize(
    ("families", "classifier", "columns"),
    [("paper", "knn", False), ("rich", "knn", False), ("rich", "knn", True), ("rich", "svm", True)],
)
def test_train_partitioned_gives_the_model_train_gives(families: str, classifier: str, columns: bool) -> None:
    """Bit for bit where the model holds rows (the selected columns, also when pass 2 computes only those)."""
    recs = _recordings()
    held_out = synthetic_recording(["rocks", "concrete", "grass"], seconds_each=10.0, seed=50)
    in_memory = train(recs, families=families, classifier=classifier)
    spec, rate = candidate_spec(recs, families), common_rate(recs)
    n = resolve_window(9, rate)
    calls: list[int] = []
    asked: list[tuple[str, ...]] = []

    def mapper(f: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        calls.append(len(items))
        return list(map(f, items))

    parted = train_partitioned(
        recs,
        _loader(spec, n),
        load_columns=_columns_loader(n, asked) if columns else None,
        mapper=mapper,
        window=n,
        rate_hz=rate,
        spec=spec,
        classifier=classifier,
    )
    assert calls == [len(recs), len(recs)]  # the two passes, one task per recording
    assert asked == ([tuple(in_memory.features)] * len(recs) if columns else [])
    assert parted.features == in_memory.features
    assert parted.classes == in_memory.classes
    assert parted.n_components == in_memory.n_components
    for name in ("scale_mean", "scale_std", "components", "explained_variance_ratio", "pca_mean"):
        assert np.abs(getattr(parted, name) - getattr(in_memory, name)).max() < 1e-9, name
    np.testing.assert_array_equal(parted.train_features, in_memory.train_features)
    assert dict(parted.params) == dict(in_memory.params)
    assert parted.info.keys() == in_memory.info.keys()
    assert parted.info["terrains"] == in_memory.info["terrains"]
    win = in_memory.windows([held_out])
    np.testing.assert_array_equal(parted.predict_windows(win)[0], in_memory.predict_windows(win)[0])


def test_the_reduction_tree_depends_only_on_the_number_of_items() -> None:
    def show(n: int) -> str:
        return tree_reduce(str, lambda a, b: f"({a}{b})", list(range(n)))

    assert [show(n) for n in (1, 2, 3, 5)] == ["0", "(01)", "((01)2)", "(((01)2)(34))"]
    assert show(8) == "(((01)(23))((45)(67)))"  # up to TREE_BLOCK parts: balanced
    assert show(10) == "((((01)(23))((45)(67)))(89))"  # more: balanced blocks of 8, added in turn
    # an executor in process runs the same tree, and records each task of it (once: records() clears them)
    ex = Executor(record=True)
    assert ex.map_reduce(str, lambda a, b: f"({a}{b})", list(range(5))) == show(5)
    spans = [(r["kind"], r["lo"], r["hi"]) for r in ex.records()]
    assert sorted(spans) == sorted([*(("leaf", i, i + 1) for i in range(5)), ("merge", 0, 2), ("merge", 0, 3),
                                    ("merge", 3, 5), ("merge", 0, 5)])  # fmt: skip
    assert ex.records() == []
    with pytest.raises(InputError, match="nothing to reduce"):
        tree_reduce(str, lambda a, b: a + b, [])


def test_many_small_parts_one_task_each_and_the_same_bits_wherever_the_tree_runs() -> None:
    """40 parts (some of one terrain): pass 1 is 40 tasks; the model's bits are the same whether the tree of
    merges runs in process, after a mapper, or through an executor's map_reduce."""
    recs = _recordings()
    in_memory = train(recs)
    spec, rate = candidate_spec(recs, "paper"), common_rate(recs)
    windows = window_features(recs, spec, 9).training()
    bounds = np.linspace(0, len(windows), 41).astype(int)
    calls: list[int] = []

    def mapper(f: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        calls.append(len(items))
        return [f(item) for item in items]

    def load(i: int) -> Windows:
        return windows.subset(np.arange(bounds[i], bounds[i + 1]))

    def fit(**where: Any) -> TerrainModel:
        return train_partitioned(list(range(40)), load, window=9, rate_hz=rate, spec=spec, **where)

    parted = fit(mapper=mapper)
    assert calls == [40, 40]
    assert parted.features == in_memory.features
    assert np.abs(parted.components - in_memory.components).max() < 1e-9
    assert np.abs(parted.scale_std - in_memory.scale_std).max() < 1e-9
    np.testing.assert_array_equal(parted.train_labels, in_memory.train_labels)
    for other in (fit(), fit(reducer=Executor().map_reduce), fit(reducer=mapped_reducer(mapper))):
        for name in ("scale_mean", "scale_std", "pca_mean", "components", "train_points"):
            assert getattr(other, name).tobytes() == getattr(parted, name).tobytes(), name


def test_train_partitioned_refuses_one_terrain_and_foreign_windows() -> None:
    recs = [synthetic_recording(["grass"], seed=s) for s in range(2)]
    spec, rate = candidate_spec(recs, "paper"), common_rate(recs)
    with pytest.raises(InputError, match="at least two terrains"):
        train_partitioned(recs, _loader(spec, 9), window=9, rate_hz=rate, spec=spec)
    other = candidate_spec(recs, "rich")
    with pytest.raises(InputError, match="candidate features"):
        train_partitioned(recs, _loader(other, 9), window=9, rate_hz=rate, spec=spec)


def _accuracy(model: TerrainModel, win: Windows) -> float:
    labels, _ = model.predict_windows(win)
    return float(np.mean(labels == win.labels))


def test_condensation_caps_the_index_keeps_accuracy_and_round_trips(tmp_path: Path) -> None:
    recs = [synthetic_recording([t], seconds_each=60.0, seed=s) for s, t in enumerate(["concrete", "grass", "rocks"])]
    full = train(recs)
    condensed = train(recs, condense=30, seed=4)
    assert full.train_points.shape[0] > 300
    assert condensed.train_points.shape[0] <= 30
    assert condensed.train_features.shape == (condensed.train_points.shape[0], len(condensed.features))
    assert sorted(set(condensed.train_labels.tolist())) == [0, 1, 2]
    assert condensed.params["condense"] == 30 and condensed.info["n_prototypes"] == condensed.train_points.shape[0]
    assert condensed.features == full.features  # the front is untouched
    np.testing.assert_array_equal(condensed.components, full.components)
    assert np.isfinite(condensed.novelty_threshold) and condensed.novelty_threshold > 0
    test = full.windows([synthetic_recording(["grass", "rocks", "concrete"], seconds_each=30.0, seed=77)])
    # separable toy terrains: the stated cost of condensing to 30 prototypes is at most 3 points
    assert _accuracy(full, test) > 0.9
    assert _accuracy(condensed, test) >= _accuracy(full, test) - 0.03
    path = save_model(condensed, tmp_path / "condensed.npz")
    loaded = load_model(path)
    assert loaded.params["condense"] == 30
    np.testing.assert_array_equal(loaded.predict_proba(test.columns(loaded.features)), condensed.predict_proba(
        test.columns(condensed.features)
    ))  # fmt: skip
    with pytest.raises(ModelError, match="condensed"):
        extend(loaded, recs[:1])
    assert train(recs, condense=30, seed=4).train_points.tolist() == condensed.train_points.tolist()  # seeded


def test_cli_train_condense_and_extend_refusal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = []
    for s, t in enumerate(["concrete", "grass", "rocks"]):
        path = tmp_path / f"{t}.parquet"
        write_recording(synthetic_recording([t], seed=s), path)
        files.append(str(path))
    model_path = tmp_path / "m.npz"
    assert main(["train", *files, "--model", str(model_path), "--condense", "12"]) == 0
    assert "prototypes" in capsys.readouterr().out
    assert load_model(model_path).train_points.shape[0] <= 12
    assert main(["extend", files[0], "--model", str(model_path), "--out", str(tmp_path / "x.npz")]) != 0
    err = capsys.readouterr().err
    assert "condensed" in err and str(model_path) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()


def test_real_borealtc_fcq_scaler_and_pca_from_per_run_statistics() -> None:
    """Real data: one part per BorealTC run (S = N windows of its 250 rich candidates) gives the in-memory fit."""
    from proprioterrain.borealtc import load_borealtc

    data = load_borealtc(shared_data("borealtc"))
    rate = float(np.median([r.recording.rate for r in data.runs]))
    spec, window, terrains = families_spec(list(data.runs[0].recording.names), "rich"), round(1.7 * rate), data.terrains
    wins = [
        window_features([r.recording.with_labels(np.full(len(r.recording), r.terrain))], spec, window).training()
        for r in data.runs
    ]
    X = np.concatenate([w.X for w in wins])
    y = np.searchsorted(terrains, np.concatenate([w.labels for w in wins]))
    total = sum_stats(WindowStats.from_windows(w.X, np.searchsorted(terrains, w.labels), len(terrains)) for w in wins)
    ranking, _, _ = fcq_ranking(X, y)
    assert ranking.size > 200
    assert total.fcq_ranking()[0].tolist() == ranking.tolist()
    sel = ranking[:22]
    scaler = StandardScaler().fit(X[:, sel])
    pca = PCA(svd_solver="full").fit((X[:, sel] - scaler.mean_) / scaler.scale_)
    front = fit_front(total.select(sel))
    assert np.abs(front.scale_std - scaler.scale_).max() <= 1e-9 * np.abs(scaler.scale_).max()
    assert np.abs(front.components - pca.components_).max() < 1e-9
