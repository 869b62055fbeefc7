"""The tuner: its shared-work scores equal refitting the classifier, honest splits, errors, and the CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial import cKDTree

from proprioterrain import tuning
from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.features import window_features
from proprioterrain.io import load_model, write_recording
from proprioterrain.model import TerrainClassifier, candidate_spec
from proprioterrain.signals import Recording
from proprioterrain.smoothing import SPEED_SIGNALS as SPEED
from proprioterrain.tuning import (
    FIT,
    VALIDATION,
    Grid,
    neighbours,
    parse_knob,
    prefix_neighbours,
    score_grid,
    time_blocks,
)

from conftest import TERRAIN_STYLE, synthetic_recording


def _windows_like(n: int, n_features: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Three classes; a few informative, partly correlated columns among noise of very different scales."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    latent = rng.normal(size=(n, 3)) + np.eye(3)[y] * 1.5
    mix = rng.normal(size=(3, n_features)) * (rng.random((3, n_features)) < 0.5)
    X = latent @ mix + rng.normal(size=(n, n_features)) * rng.uniform(0.2, 3, n_features)
    X *= rng.lognormal(0, 2, n_features)  # units differ wildly, as raw energies do
    return X, np.array(["asphalt", "grass", "snow"])[y]


@pytest.mark.parametrize("scale", [True, False])
def test_score_grid_cells_equal_refitting_the_classifier(scale: bool) -> None:
    X, y = _windows_like(700, 20, seed=3)
    Xa, ya, Xb, yb = X[:520], y[:520], X[520:], y[520:]
    features, variances, neighbors = list(range(1, 21)), [0.5, 0.65, 0.8, 0.9, 0.95, 0.99], [1, 3, 5, 9, 15]
    grid = score_grid(Xa, ya, Xb, yb, features=features, variances=variances, neighbors=neighbors, scale=scale)
    assert grid.accuracy.shape == (20, 6, 5)
    rng = np.random.default_rng(0)
    cells = [(19, 5, 4), (0, 0, 0)] + [tuple(int(rng.integers(s)) for s in grid.accuracy.shape) for _ in range(6)]
    for i, j, l_ in cells:
        est = TerrainClassifier(n_features=features[i], variance=variances[j], n_neighbors=neighbors[l_], scale=scale)
        est.fit(Xa, ya)
        assert grid.accuracy[i, j, l_] == np.mean(est.predict(Xb) == yb), (i, j, l_)
        assert grid.components[i, j] == est.n_components_
    if scale:  # cell (19, 5) reaches past the k-d tree's 8 dimensions: both neighbour searches are checked
        assert grid.components[19, 5] > 8


def test_prefix_neighbours_match_a_kd_tree_per_dimension(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    scale = np.geomspace(5, 0.05, 30)  # decaying like principal-component scores
    train, query = rng.normal(size=(600, 30)) * scale, rng.normal(size=(170, 30)) * scale
    query[:5] *= 6  # outliers far from everything: many candidates each
    dims = [1, 2, 5, 9, 10, 11, 14, 22, 23, 30]
    for chunk in (1 << 21, 4000):  # one chunk of queries, and many
        monkeypatch.setattr(neighbours, "_CHUNK_PAIRS", chunk)
        got = prefix_neighbours(train, query, dims, 7)
        for s, c in enumerate(dims):
            _, ref = cKDTree(train[:, :c]).query(query[:, :c], k=7)
            np.testing.assert_array_equal(got[s], ref)


def _recordings() -> list:
    return [synthetic_recording([t], seconds_each=30, seed=s) for s, t in enumerate(TERRAIN_STYLE)] + [
        synthetic_recording(list(TERRAIN_STYLE), seconds_each=12, seed=9)
    ]


def test_grouped_split_never_puts_one_block_on_both_sides() -> None:
    recs = _recordings()
    blocks = time_blocks(recs, 3.0, validation=0.3, seed=1)
    for t in TERRAIN_STYLE:  # stratified: every terrain on both sides
        assert set(blocks.validation[blocks.terrain == t].tolist()) == {False, True}
    spec = candidate_spec(recs)
    for N in (3, 7, 16):
        win = window_features(recs, spec, N).training()
        sides = blocks.sides(win, N)
        assert (sides == FIT).sum() > 0 and (sides == VALIDATION).sum() > 0
        seen: dict[int, set[int]] = {}
        for w in np.flatnonzero(sides >= 0):
            ids = blocks.block[int(win.groups[w])][win.end[w] - N + 1 : win.end[w] + 1]
            assert (ids >= 0).all()
            assert set(blocks.validation[ids].tolist()) == {bool(sides[w] == VALIDATION)}
            for b in ids.tolist():
                seen.setdefault(b, set()).add(int(sides[w]))
        assert all(len(s) == 1 for s in seen.values())
        # only windows straddling a fit/validation boundary are dropped
        for w in np.flatnonzero(sides < 0):
            ids = blocks.block[int(win.groups[w])][win.end[w] - N + 1 : win.end[w] + 1]
            assert len(set(blocks.validation[ids].tolist())) == 2


def test_knob_parsing_and_bad_ranges() -> None:
    assert parse_knob("3:30", "windows") == tuple(range(3, 31))
    assert parse_knob("0.2s:1.8s", "windows", rate_hz=16.7) == tuple(range(3, 31))
    assert parse_knob("1:all", "features", n_candidates=5) == (1, 2, 3, 4, 5)
    variances = parse_knob("0.50:0.99:0.01", "variances")
    assert len(variances) == 50 and variances[0] == 0.5 and variances[-1] == 0.99 and 0.65 in variances
    assert parse_knob("1:15:2", "neighbors") == (1, 3, 5, 7, 9, 11, 13, 15)
    for text, name, match in [
        ("30:3", "windows", "empty range"),
        ("1:5", "windows", "≥ 2"),
        ("1:200", "features", "exceeds the 9 candidate"),
        ("0.5:1.2:0.1", "variances", r"\(0, 1\]"),
        ("a:b", "neighbors", "expected a value"),
        ("3:9:0", "neighbors", "empty range"),
    ]:
        with pytest.raises(InputError, match=match):
            parse_knob(text, name, n_candidates=9)


def test_impossible_data_for_the_split_or_the_grid() -> None:
    short = [synthetic_recording([t], seconds_each=4, seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    grid = Grid((4,), (1, 2), (0.6,), (1, 3))
    with pytest.raises(InputError, match="at least 2 per terrain"):
        tuning.tune(short, grid, block_seconds=5.0, workers=1)
    with pytest.raises(InputError, match="shorter than the 100-sample window"):
        tuning.tune(_recordings(), Grid((100,), (1,), (0.6,), (1,)), block_seconds=2.0, workers=1)
    with pytest.raises(InputError, match=r"exceeds the \d+ training windows"):
        tuning.tune(short, Grid((4,), (1,), (0.6,), (999,)), split="random", workers=1)
    X, y = _windows_like(60, 4, seed=1)
    with pytest.raises(InputError, match="at least one value"):
        score_grid(X[:40], y[:40], X[40:], y[40:], features=[], variances=[0.5], neighbors=[1])


def test_tune_finds_the_best_cell_and_both_splits_agree_on_shapes() -> None:
    recs = _recordings()
    grid = Grid((4, 9), (1, 3, 6), (0.6, 0.9), (1, 5))
    grouped = tuning.tune(recs, grid, workers=2)
    random_ = tuning.tune(recs, grid, split="random", workers=1)
    for res in (grouped, random_):
        assert res.accuracy.shape == (2, 3, 2, 2)
        best = res.best()
        n, i, j, l_ = res.best_index()
        assert best["accuracy"] == res.accuracy.max() == res.accuracy[n, i, j, l_]
        assert (best["window"], best["features"]) == (grid.windows[n], grid.features[i])
    assert tuning.split_accuracy(recs, grouped.best(), split="grouped") == grouped.best()["accuracy"]
    # the processes' scores equal one window scored inline
    spec = candidate_spec(recs)
    blocks = time_blocks(recs, 5.0, validation=0.2, seed=0)
    win, sides = tuning.split_windows(recs, spec, 9, blocks=blocks)
    fit, val = sides == FIT, sides == VALIDATION
    alone = score_grid(
        win.X[fit],
        win.labels[fit],
        win.X[val],
        win.labels[val],
        features=grid.features,
        variances=grid.variances,
        neighbors=grid.neighbors,
    )
    np.testing.assert_array_equal(alone.accuracy, grouped.accuracy[1])


def test_cli_tune_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    for i, rec in enumerate(_recordings()):
        write_recording(rec, data / f"rec{i}.parquet")
    model, js, report = tmp_path / "best.npz", tmp_path / "tune.json", tmp_path / "report"
    argv = [
        "tune",
        str(data),
        "--model",
        str(model),
        "--json",
        str(js),
        "--report",
        str(report),
        "--windows",
        "4,0.5s",
        "--features",
        "1:6",
        "--variances",
        "0.6:0.9:0.1",
        "--neighbors",
        "1:5:2",
        "--workers",
        "2",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "random windows" in printed and "grouped time blocks" in printed
    result = json.loads(js.read_text())
    best = result["best"]
    assert set(best) >= {"window", "features", "variance", "neighbors", "accuracy"}
    assert result["configurations"] == 2 * 6 * 4 * 3 and result["seconds"] > 0
    assert set(result["accuracy_at_best"]) == {"grouped", "random"}
    assert result["accuracy_at_best"]["grouped"] == best["accuracy"]
    with (report / "configurations.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == result["configurations"]
    assert max(float(r["accuracy"]) for r in rows) == best["accuracy"]
    for name in (
        "accuracy_vs_window",
        "accuracy_vs_features",
        "accuracy_vs_variance",
        "accuracy_vs_neighbors",
        "heatmap_features_variance",
    ):
        assert (report / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = load_model(model)
    assert result["grid"]["windows"] == [4, 8]  # 0.5 s at 16.7 Hz is 8 samples
    assert loaded.window == best["window"]
    assert dict(loaded.params) == {
        "n_features": best["features"],
        "variance": best["variance"],
        "n_neighbors": best["neighbors"],
        "scale": True,
    }


def test_cli_tune_bad_range_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    for i, rec in enumerate(_recordings()[:3]):
        write_recording(rec, data / f"rec{i}.parquet")
    assert main(["tune", str(data), "--model", str(tmp_path / "m.npz"), "--windows", "12:4"]) == 2
    err = capsys.readouterr().err.strip()
    assert "empty range" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "m.npz").exists()


def test_benchmark_smoke(tmp_path: Path) -> None:
    """The GridSearchCV comparison of benchmarks/bench_tune.py on a tiny grid: every cell identical."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_tune.py"
    spec = importlib.util.spec_from_file_location("bench_tune", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "tune.json"
    argv = [
        "--seconds",
        "12",
        "--windows",
        "4,7",
        "--features",
        "1,3,12",
        "--variances",
        "0.6,0.95",
        "--neighbors",
        "1,3",
        "--jobs",
        "1",
        "--skip-full",
        "--json",
        str(out),
    ]
    assert bench.main(argv) == 0
    comparison = json.loads(out.read_text())["comparison"]
    assert comparison["cells_differing"] == 0 and comparison["best_identical"]
    assert comparison["configurations"] == 2 * 3 * 2 * 2


def test_cli_tune_searches_svm_and_gbt_heads(tmp_path: Path) -> None:
    data = tmp_path / "data"
    for i, rec in enumerate(_recordings()):
        write_recording(rec, data / f"rec{i}.parquet")
    model, js = tmp_path / "best.npz", tmp_path / "tune.json"
    argv = ["tune", str(data), "--model", str(model), "--json", str(js), "--windows", "4,8", "--classifier", "svm,gbt"]
    assert main(argv) == 0
    result = json.loads(js.read_text())
    rows = result["configurations"]
    # every K of the grid capped at the candidates; C × γ SVMs and leaves tree models per (window, K)
    assert {r["window"] for r in rows} == {4, 8}
    svm, gbt = tuning.DEFAULT_HEAD_GRID["svm"], tuning.DEFAULT_HEAD_GRID["gbt"]
    assert (len(svm["C"]) * len(svm["gamma"]), len(gbt["num_leaves"])) == (6, 2)  # C {1, 3} × γ {⅛, ¼, ½}/K; 5, 15
    cells = {(r["window"], r["n_features"]) for r in rows}
    for cell in cells:
        kinds = [r["classifier"] for r in rows if (r["window"], r["n_features"]) == cell]
        assert (kinds.count("svm"), kinds.count("gbt")) == (6, 2)
    best = result["best"]
    assert best["validation_accuracy"] == max(r["validation_accuracy"] for r in rows)
    loaded = load_model(model)
    assert loaded.classifier == best["classifier"] and loaded.window == best["window"]
    assert len(loaded.features) == best["n_features"]
    assert {n.partition(":")[0] for n in loaded.features} - {"energy", "mean"}  # rich candidates by default


def test_cli_tune_searches_presets_and_classifiers_together(tmp_path: Path) -> None:
    data = tmp_path / "data"
    for i, rec in enumerate(_recordings()):
        write_recording(rec, data / f"rec{i}.parquet")
    model, js = tmp_path / "best.npz", tmp_path / "tune.json"
    argv = ["tune", str(data), "--model", str(model), "--json", str(js), "--windows", "8"]
    assert main([*argv, "--classifier", "knn,svm,ens", "--presets", "paper,rich"]) == 0
    result = json.loads(js.read_text())
    rows = result["configurations"]
    # one KNN row (its best K, variance, k) per preset; SVMs and their ensembles with the trees
    assert sorted((r["preset"], r["classifier"]) for r in rows if r["classifier"] == "knn") == [
        ("paper", "knn"),
        ("rich", "knn"),
    ]
    assert {r["preset"] for r in rows if r["classifier"] == "ens"} == {"paper", "rich"}
    assert not any(r["classifier"] == "gbt" for r in rows)  # the trees serve the ensemble, not asked for alone
    best = result["best"]
    assert best["validation_accuracy"] == max(r["validation_accuracy"] for r in rows)
    loaded = load_model(model)
    assert loaded.classifier == best["classifier"] and len(loaded.features) == best["n_features"]
    kinds = {n.partition(":")[0] for n in loaded.features}
    assert kinds <= {"energy", "mean"} if best["preset"] == "paper" else bool(kinds - {"energy", "mean"})
    # a KNN winner keeps the search's variance and k (its model is the paper's kind)
    paper_knn = next(r for r in rows if r["classifier"] == "knn" and r["preset"] == "paper")
    assert 0.5 <= paper_knn["variance"] <= 0.99 and paper_knn["neighbors"] % 2 == 1


# ---------------------------------------------------------------------------------------------------- by speed
def _walking(rec: Recording, slow: float = 0.3, fast: float = 1.2) -> Recording:
    """``rec`` walking at ``slow`` m/s for its first half and ``fast`` for the second (odometry twist, 3-4-5
    split between x and y so both components count)."""
    n = len(rec)
    speed = np.where(np.arange(n) < n // 2, slow, fast)
    signals = {name: rec.values[:, j] for j, name in enumerate(rec.names)}
    signals |= {"body.vel_odom.linear.x": 0.6 * speed, "body.vel_odom.linear.y": -0.8 * speed}
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)


def test_window_speeds_are_the_mean_planar_speed_of_the_window() -> None:
    rec = _walking(synthetic_recording(["grass"], seconds_each=2, seed=1))  # 33 samples: 16 at 0.3, 17 at 1.2
    win = window_features(rec, candidate_spec([rec]), 4)
    speeds = tuning.window_speeds([rec], win, 4)
    ends = win.end
    fast = np.clip(ends - 15, 0, 4)  # samples of the window at or after sample 16
    np.testing.assert_allclose(speeds, (0.3 * (4 - fast) + 1.2 * fast) / 4, rtol=1e-12)
    assert tuning.speed_bands(np.array([0.1, 0.4, 0.5, 2.0]), (0.4, 1.0)).tolist() == [0, 1, 1, 2]
    bare = synthetic_recording(["grass"], seconds_each=2, seed=1)
    with pytest.raises(InputError, match=r"needs body\.vel_odom\.linear\.x"):
        tuning.window_speeds([bare], win, 4)
    for bad in ("0.8,0.4", "x", "-1", ""):
        with pytest.raises(InputError, match="--by-speed"):
            tuning.parse_speed_edges(bad)


def test_tune_by_speed_scores_each_bands_validation_windows_alone() -> None:
    """Each band's accuracy at each N is the grid's best on that band's validation windows against the same fit
    windows (computed here from the split and the speeds directly); the overall search is unchanged."""
    recs = [_walking(r) for r in _recordings()]
    grid = Grid((4, 9), (1, 3, 6), (0.6, 0.9), (1, 5))
    plain = tuning.tune(recs, grid, workers=1)
    by = tuning.tune(recs, grid, workers=2, speed_edges=(0.7,))
    assert plain.speed is None and by.speed is not None
    np.testing.assert_array_equal(by.accuracy, plain.accuracy)
    spec = candidate_spec(recs)
    blocks = time_blocks(recs, 5.0, validation=0.2, seed=0)
    for n, N in enumerate(grid.windows):
        win, sides = tuning.split_windows(recs, spec, N, blocks=blocks)
        fit, val = sides == FIT, sides == VALIDATION
        speed = np.array(
            [np.hypot(*recs[g].values[e - N + 1 : e + 1][:, recs[g].index_of(list(SPEED))].T).mean()
             for g, e in zip(win.groups, win.end, strict=True)]
        )  # fmt: skip
        for band, sel in enumerate((val & (speed < 0.7), val & (speed >= 0.7))):
            assert by.speed.n_val[band, n] == sel.sum() > 10
            alone = score_grid(
                win.X[fit], win.labels[fit], win.X[sel], win.labels[sel],
                features=grid.features, variances=grid.variances, neighbors=grid.neighbors,
            )  # fmt: skip
            assert by.speed.accuracy[band, n] == alone.accuracy.max()
    table = by.speed.to_params()
    assert table["edges"] == [0.7]
    assert table["windows"] == [grid.windows[int(np.argmax(row))] for row in by.speed.accuracy]
    assert [r["band_m_s"] for r in by.speed.report()] == ["0–0.7", "0.7–"]


def test_cli_tune_by_speed_reports_and_records_the_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    for i, rec in enumerate(_recordings()):
        write_recording(_walking(rec), data / f"rec{i}.parquet")
    model, js = tmp_path / "best.npz", tmp_path / "tune.json"
    argv = ["tune", str(data), "--model", str(model), "--json", str(js), "--windows", "4,8", "--features", "1:4",
            "--variances", "0.9", "--neighbors", "1,5", "--workers", "1"]  # fmt: skip
    assert main([*argv, "--by-speed", "0.7"]) == 0
    printed = capsys.readouterr().out
    assert "speed 0–0.7 m/s: N = " in printed and "speed 0.7– m/s: N = " in printed
    rows = json.loads(js.read_text())["by_speed"]
    assert [r["band_m_s"] for r in rows] == ["0–0.7", "0.7–"]
    for r in rows:
        assert r["accuracy"] == max(a for a in r["accuracy_by_window"].values() if a is not None)
    loaded = load_model(model)
    assert loaded.params["speed_table"] == {"edges": [0.7], "windows": [r["window"] for r in rows]}
    # bad edges, or recordings without the twist: one line, no model
    bad = tmp_path / "bad.npz"
    assert main([*argv[:3], str(bad), "--by-speed", "0.8,0.4"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--by-speed" in err and len(err.splitlines()) == 1 and not bad.exists()
    bare = tmp_path / "bare"
    for i, rec in enumerate(_recordings()[:3]):
        write_recording(rec, bare / f"rec{i}.parquet")
    assert main(["tune", str(bare), "--model", str(bad), "--windows", "4", "--by-speed", "0.7"]) == 2
    err = capsys.readouterr().err.strip()
    assert "needs body.vel_odom.linear.x" in err and len(err.splitlines()) == 1 and not bad.exists()


def test_recipes_are_ranked_by_accuracy_pooled_over_every_validation_split() -> None:
    X, y = _windows_like(900, 12, seed=5)
    names = [f"energy:s{i}" if i % 2 else f"mean:s{i}" for i in range(12)]
    splits = [(X[:600], y[:600], X[600:750], y[600:750]), (X[300:], y[300:], X[:200], y[:200])]
    grid = {"features": (4, 12), "svm": {"C": (1.0, 10.0), "gamma": (0.5,)},
            "gbt": {"learning_rate": (0.1,), "num_leaves": (7,), "n_rounds": (30,)}}  # fmt: skip
    presets = {"all": names}
    both = tuning.search_recipes(splits, names=names, presets=presets, classifiers=("knn", "svm", "gbt", "ens"),
                                 grid=grid, knn_features=(3, 6))  # fmt: skip
    alone = [tuning.search_recipes([s], names=names, presets=presets, classifiers=("svm", "gbt", "ens"), grid=grid)
             for s in splits]  # fmt: skip
    heads = [r for r in both.rows if r["classifier"] in ("svm", "gbt")]
    assert len(heads) == 6
    for r in heads:
        f0, f1 = r["validation_folds"]
        assert r["validation_accuracy"] == pytest.approx((150 * f0 + 200 * f1) / 350)
        if r["classifier"] == "gbt":
            continue  # scored at the other split's rounds (test_trees_are_scored_…), not at its own as alone
        single = [next(a for a in found.rows if a["classifier"] == r["classifier"] and a["n_features"] ==
                       r["n_features"] and a.get("C") == r.get("C")) for found in alone]  # fmt: skip
        assert r["validation_folds"] == [s["validation_accuracy"] for s in single]
    # KNN's cell is the best of the pooled grid, not of either split
    knn = next(r for r in both.rows if r["classifier"] == "knn")
    knobs = {"variances": parse_knob(tuning.DEFAULT_VARIANCES, "variances"),
             "neighbors": parse_knob(tuning.DEFAULT_NEIGHBORS, "neighbors")}  # fmt: skip
    grids = [score_grid(a, b, c, d, features=[3, 6, 12], **knobs) for a, b, c, d in splits]
    pooled = (150 * grids[0].accuracy + 200 * grids[1].accuracy) / 350
    assert knn["validation_accuracy"] == pytest.approx(pooled.max())
    assert both.best()["validation_accuracy"] == max(r["validation_accuracy"] for r in both.rows)


def test_ens_is_the_pooled_best_pair_of_an_svm_and_a_trees_model() -> None:
    """Per K, the ensemble row is the best of every SVM × trees pair, each pair scored as a grid of that pair
    alone would score it (the best SVM and the best trees on their own need not make the best pair)."""
    X, y = _windows_like(900, 12, seed=7)
    names = [f"energy:s{i}" if i % 2 else f"mean:s{i}" for i in range(12)]
    splits = [(X[:600], y[:600], X[600:], y[600:]), (X[300:], y[300:], X[:300], y[:300])]
    Cs, leaves = (0.1, 1.0, 10.0), (3, 7)

    def grid(C: tuple[float, ...], L: tuple[int, ...]) -> dict[str, Any]:
        return {"features": (6,), "svm": {"C": C, "gamma": (0.5,)},
                "gbt": {"learning_rate": (0.1,), "num_leaves": L, "n_rounds": (30,)}}  # fmt: skip

    def ens(found: tuning.HeadSearch) -> dict[str, Any]:
        (row,) = [r for r in found.rows if r["classifier"] == "ens"]
        return row

    full = ens(tuning.search_heads(splits, names=names, classifiers=("svm", "gbt", "ens"), grid=grid(Cs, leaves)))
    pairs = [ens(tuning.search_heads(splits, names=names, classifiers=("svm", "gbt", "ens"), grid=grid((C,), (L,))))
             for C in Cs for L in leaves]  # fmt: skip
    top = max(pairs, key=lambda r: r["validation_accuracy"])
    assert full["validation_accuracy"] == top["validation_accuracy"]
    assert full["validation_folds"] == top["validation_folds"]
    assert (full["C"], full["num_leaves"]) == (top["C"], top["num_leaves"])
    # here the best pair is not made of the best SVM and the best trees alone (what ens used to take)
    full_grid = tuning.search_heads(splits, names=names, classifiers=("svm", "gbt"), grid=grid(Cs, leaves))
    svm, gbt = (max((r for r in full_grid.rows if r["classifier"] == c), key=lambda r: r["validation_accuracy"])
                for c in ("svm", "gbt"))  # fmt: skip
    assert (full["C"], full["num_leaves"]) != (svm["C"], gbt["num_leaves"])


def test_trees_are_scored_on_each_split_at_the_rounds_the_other_splits_stopped_at(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Trees early-stopped on a validation side would be scored at their best round there (a leak into the
    choice); each side's trees are scored at the median rounds of the *other* sides instead."""
    from proprioterrain import classifiers
    from proprioterrain.tuning import heads

    X, y = _windows_like(900, 12, seed=11)
    names = [f"energy:s{i}" if i % 2 else f"mean:s{i}" for i in range(12)]
    splits = [(X[:600], y[:600], X[600:], y[600:]), (X[300:], y[300:], X[:300], y[:300]),
              (np.vstack([X[:300], X[600:]]), np.concatenate([y[:300], y[600:]]), X[300:600], y[300:600])]  # fmt: skip
    grid = {"features": (12,), "svm": {"C": (1.0,), "gamma": (0.5,)},
            "gbt": {"learning_rate": (0.3,), "num_leaves": (15,), "n_rounds": (400,)}}  # fmt: skip
    stopped: list[int] = []  # each split's early-stopped rounds, in split order
    asked: list[int | None] = []  # the rounds each split's validation side was scored at
    fit, score = heads.fit_gbt, classifiers.GBTHead.scores

    def spy_fit(*args: Any, **kwargs: Any) -> Any:
        head, used = fit(*args, **kwargs)
        stopped.append(used)
        return head, used

    def spy_scores(self: Any, Z: Any, rounds: int | None = None) -> Any:
        asked.append(rounds)
        return score(self, Z, rounds)

    monkeypatch.setattr(heads, "fit_gbt", spy_fit)
    monkeypatch.setattr(classifiers.GBTHead, "scores", spy_scores)
    found = tuning.search_heads(splits, names=names, classifiers=("gbt",), grid=grid)
    assert len(stopped) == 3 and len(set(stopped)) > 1  # the splits stopped at different rounds
    expected = [round(float(np.median([r for j, r in enumerate(stopped) if j != i]))) for i in range(3)]
    assert asked == expected
    assert found.rows[0]["rounds_used"] == int(np.median(stopped))
    # scoring at fewer rounds is the model cut there: the head keeps every round it trained
    Xf, yf, Xv, yv = splits[0]
    cls, fi = np.unique(yf, return_inverse=True)
    vi = np.searchsorted(cls, yv)
    head, used = fit(Xf, fi, n_classes=3, learning_rate=0.3, num_leaves=15, n_rounds=400, validation=(Xv, vi),
                     keep_all=True)  # fmt: skip
    cut, _ = fit(Xf, fi, n_classes=3, learning_rate=0.3, num_leaves=15, n_rounds=used)
    assert head.rounds > used
    np.testing.assert_allclose(head.scores(Xv, rounds=used), cut.scores(Xv), rtol=0, atol=1e-9)
