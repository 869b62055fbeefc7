"""The BorealTC loader on a folder of its layout, and the published protocol on the real data set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from proprioterrain.borealtc import (
    SPEED_VARIANTS,
    Partition,
    _group_folds,
    _outer_folds,
    _take,
    _validation_groups,
    load_borealtc,
    per_metre,
    run_benchmark,
    run_speed_protocol,
    speed_terciles,
)
from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.features import FeatureSpec, Windows, window_features

from conftest import shared_data


def _write_run(folder: Path, run: str, level: float, seconds: float = 12.0, *, shuffle_columns: bool = False) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(int(level * 100) + int(run))
    t = np.arange(0, seconds, 0.01)
    cols = ["wx", "wy", "wz", "ax", "ay", "az"]
    if shuffle_columns:
        cols = cols[::-1]
    imu = np.column_stack([t, *[rng.normal(0, level, t.size) for _ in cols]])
    np.savetxt(folder / f"imu_{run}.csv", imu, delimiter=",", header="time," + ",".join(cols), comments="")
    tp = np.arange(0.02, seconds, 1 / 6.5)
    pro = np.column_stack([tp, np.full(tp.size, level), tp * 0 + 2, tp, tp * 3])
    np.savetxt(folder / f"pro_{run}.csv", pro, delimiter=",", header="time,curL,curR,velL,velR", comments="")


def test_loader_merges_streams_and_reports_incomplete_runs(tmp_path: Path) -> None:
    _write_run(tmp_path / "A", "00", 0.1)
    _write_run(tmp_path / "B", "00", 1.0, shuffle_columns=True)
    (tmp_path / "B" / "pro_01.csv").write_text("time,curL,curR,velL,velR\n0,1,1,1,1\n")
    data = load_borealtc(tmp_path)
    assert data.terrains == ["A", "B"]
    assert data.skipped == ["B/01: no imu_01.csv"]
    rec = data.runs[0].recording
    assert rec.time[0] == pytest.approx(0.02)  # starts once both streams have started
    assert rec.measured_rate == pytest.approx(100.0)
    # held last value: at imu time 0.5 the latest wheel sample is the one at 0.02 + 3/6.5
    i = int(np.argmin(np.abs(rec.time - 0.5)))
    assert rec.signal("pro.velL")[i] == pytest.approx(0.02 + 3 / 6.5)
    assert set(rec.labels.tolist()) == {"A"}


def test_loader_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no complete"):
        load_borealtc(tmp_path)
    (tmp_path / "A").mkdir()
    (tmp_path / "A" / "imu_00.csv").write_text("time,wx\n0,1\n0.01,2\n")
    (tmp_path / "A" / "pro_00.csv").write_text("time,curL,curR,velL,velR\n0,1,1,1,1\n0.1,1,1,1,1\n")
    with pytest.raises(InputError, match="missing columns wy"):
        load_borealtc(tmp_path)


def test_protocol_on_a_small_synthetic_set(tmp_path: Path) -> None:
    for c, level in (("A", 0.1), ("B", 1.0), ("C", 3.0)):
        for r in range(3):
            _write_run(tmp_path / c, f"0{r}", level, seconds=26)
    result = run_benchmark(load_borealtc(tmp_path), folds=3)
    assert result["partitions"] == 9 * 5
    names = [p["name"] for p in result["pipelines"]]
    assert names[:3] == ["paper", "paper-unscaled", "validated"]
    for p in result["pipelines"]:
        assert len(p["folds"]) == 3
        assert p["accuracy"] == pytest.approx(np.mean([f["accuracy"] for f in p["folds"]]))
    assert result["accuracy"] == max(p["accuracy"] for p in result["pipelines"])
    assert result["accuracy"] > 0.9


def test_runs_protocol_never_puts_one_run_on_both_sides() -> None:
    run = np.repeat(np.arange(15), 4)  # 15 runs of 4 partitions, 5 runs per terrain
    terrain = np.repeat(np.array(["A", "B", "C"]), 20)
    tested = np.zeros(run.size, dtype=int)
    for tr, te in _outer_folds(terrain, run, "runs", 5, 21):
        assert not set(run[tr]) & set(run[te])
        assert set(terrain[te]) == {"A", "B", "C"}  # stratified: every terrain in every test fold
        tested[te] += 1
    assert tested.tolist() == [1] * run.size
    # the published protocol splits partitions, so some run is cut across a fold
    assert any(set(run[tr]) & set(run[te]) for tr, te in _outer_folds(terrain, run, "published", 5, 21))


def _toy_partitions(n_runs: int = 15, per_run: int = 4) -> list[Partition]:
    """``n_runs`` runs of ``per_run`` partitions of 3 windows, terrains A, B, C in turn."""
    parts = []
    for r in range(n_runs):
        t = "ABC"[r % 3]
        win = Windows(np.zeros((3, 1)), ("energy:x",), np.arange(3.0), np.full(3, t), np.ones(3, bool),
                      np.zeros(3, np.intp), np.arange(3))  # fmt: skip
        parts += [Partition(t, r, win)] * per_run
    return parts


def test_inner_validation_holds_out_whole_runs_under_the_runs_protocol() -> None:
    parts = _toy_partitions()
    for protocol in ("runs", "published"):
        grouped = _validation_groups(parts, protocol)
        train = _take(grouped, np.arange(len(grouped)), dict.fromkeys("ABC", 1))
        run = np.repeat([p.run for p in grouped], 3)
        for fit in _group_folds(train, 21):
            assert set(train.labels[fit]) == set(train.labels[~fit]) == {"A", "B", "C"}
            shared = set(run[fit]) & set(run[~fit])
            if protocol == "runs":
                assert not shared  # a validation run is never seen in fitting, as a test run is not
            else:
                assert shared  # whole partitions only: neighbouring partitions of a run on both sides


def test_inner_selection_pools_several_group_folds_with_no_group_on_both_sides() -> None:
    grouped = _validation_groups(_toy_partitions(), "runs")
    train = _take(grouped, np.arange(len(grouped)), dict.fromkeys("ABC", 1))
    folds = _group_folds(train, 21)
    assert len(folds) == 3
    held = np.zeros(len(train), dtype=int)
    for fit in folds:
        assert not set(train.groups[fit]) & set(train.groups[~fit])
        held += ~fit
    assert np.all(held == 1)  # every window (so every group) is validation in exactly one fold
    # a terrain with only two groups gets two folds; with one, the nested search refuses in one line
    two = _take(grouped, np.flatnonzero([p.run in (0, 1, 2, 3, 4, 5) for p in grouped]), dict.fromkeys("ABC", 1))
    assert len(_group_folds(two, 21)) == 2
    one = _take(grouped, np.flatnonzero([p.run < 3 for p in grouped]), dict.fromkeys("ABC", 1))
    with pytest.raises(InputError, match="at least two groups"):
        _group_folds(one, 21)


def test_runs_protocol_reports_f1_and_rich_knn(tmp_path: Path) -> None:
    for c, level in (("A", 0.1), ("B", 1.0), ("C", 3.0)):
        for r in range(3):
            _write_run(tmp_path / c, f"0{r}", level, seconds=11)
    result = run_benchmark(load_borealtc(tmp_path), folds=3, protocol="runs")
    assert result["protocol"]["name"] == "runs"
    assert result["candidate_features"] == 20 and result["candidate_features_rich"] == 250
    names = [p["name"] for p in result["pipelines"]]
    assert names == ["paper", "paper-unscaled", "validated", "tuned", "rich-knn", "rich"]
    for p in result["pipelines"]:
        for fold in p["folds"]:
            assert set(fold["f1"]) == {"A", "B", "C"}
            assert fold["macro_f1"] == pytest.approx(np.mean(list(fold["f1"].values())))
            assert 0.0 <= fold["macro_f1"] <= 1.0
        assert p["macro_f1"] == pytest.approx(np.mean([f["macro_f1"] for f in p["folds"]]))
    rich = next(p for p in result["pipelines"] if p["name"] == "rich-knn")
    assert all(f["features"] in (10, 20, 30, 45, 60, 90, 125, 175, 250) for f in rich["folds"])
    searched = result["pipelines"][-1]
    for f in searched["folds"]:
        assert f["preset"] in ("paper", "rich") and f["classifier"] in ("knn", "svm", "gbt", "ens")
        assert f["configurations"] > 10  # presets × classifiers, not one head's grid
    for p in result["pipelines"]:
        assert 0.0 <= p["ece"] <= 1.0 and p["us_per_window"] > 0
    best = max(result["pipelines"], key=lambda p: p["accuracy"])
    assert result["best"] == {
        "pipeline": best["name"],
        "accuracy": result["accuracy"],
        "f1": best["macro_f1"],
        "ece": best["ece"],
        "us_per_window": best["us_per_window"],
    }
    with pytest.raises(InputError, match="unknown protocol"):
        run_benchmark(load_borealtc(tmp_path), protocol="days")


def test_real_borealtc_reaches_the_paper_pipeline_target(tmp_path: Path) -> None:
    root = shared_data("borealtc")
    out = tmp_path / "boreal.json"
    # the paper pipeline alone: the rich SVM search would add ~20 min of CI for a figure this test does not check
    assert main(["benchmark", "borealtc", "--data", str(root), "--json", str(out), "--pipelines", "paper"]) == 0
    import json

    result = json.loads(out.read_text())
    paper = next(p for p in result["pipelines"] if p["name"] == "paper")
    assert result["runs"] == 68
    assert paper["accuracy"] >= 0.85
    assert len(paper["folds"]) == 5


def _write_speed_run(folder: Path, run: str, level: float, speed: float, seconds: float = 16.0) -> None:
    """A run driven at ``speed`` m/s (both wheels), IMU noise growing with the speed."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(int(level * 100) + int(run))
    t = np.arange(0, seconds, 0.01)
    imu = np.column_stack([t, *[rng.normal(0, level * speed, t.size) for _ in range(6)]])
    np.savetxt(folder / f"imu_{run}.csv", imu, delimiter=",", header="time,wx,wy,wz,ax,ay,az", comments="")
    tp = np.arange(0.02, seconds, 1 / 6.5)
    pro = np.column_stack([tp, np.full(tp.size, level), np.full(tp.size, level), np.full((2, tp.size), speed).T])
    np.savetxt(folder / f"pro_{run}.csv", pro, delimiter=",", header="time,curL,curR,velL,velR", comments="")


def test_speed_terciles_hold_each_terrain_out_at_each_speed(tmp_path: Path) -> None:
    """Runs at 0.2/0.5/0.9 m/s (written out of order) fall in terciles 0/1/2 within each terrain; each held-out
    tercile is tested on every terrain; the robust pipeline is the candidate (paper KNN variants, rich SVM/ens)
    that wins the validation between the training terciles; per-metre energies are the energies over
    |speed| × 1.7 s."""
    speeds = {"00": 0.9, "01": 0.2, "02": 0.5}
    for c, level in (("A", 0.1), ("B", 1.0)):
        for r, v in speeds.items():
            _write_speed_run(tmp_path / c, r, level, v)
    data = load_borealtc(tmp_path)
    terciles = speed_terciles(data)
    assert {(run.terrain, run.run): int(t) for run, t in zip(data.runs, terciles, strict=True)} == {
        (c, r): {0.2: 0, 0.5: 1, 0.9: 2}[v] for c in "AB" for r, v in speeds.items()
    }
    result = run_speed_protocol(data)
    assert [f["held_out_tercile"] for f in result["folds"]] == [0, 1, 2]
    for fold in result["folds"]:
        assert set(fold["paper"]["f1"]) == {"A", "B"} and set(fold["validation"]) == set(SPEED_VARIANTS)
        # the rich heads are candidates beside the paper's KNN; the robust pipeline is the validation's winner
        assert {"rich svm", "rich ens"} <= set(SPEED_VARIANTS)
        assert fold["robust_variant"] == max(SPEED_VARIANTS, key=lambda v: fold["validation"][v])
        assert 0.0 <= fold["paper"]["accuracy"] <= 1.0 and 0.0 <= fold["robust"]["accuracy"] <= 1.0
    rec = data.runs[0].recording
    win = window_features(rec, FeatureSpec(energy=tuple(rec.names), mean=tuple(rec.names)), 170, 170)
    scaled = per_metre(win, 1.7, "per-metre instead")
    e = win.columns(["energy:imu.ax"])[:, 0]
    speed = win.columns(["mean:pro.velL"])[:, 0]
    np.testing.assert_allclose(scaled.columns(["energy:imu.ax/m"])[:, 0], e / (speed * 1.7), rtol=1e-12)
    assert not any(n.startswith("energy:") and not n.endswith("/m") for n in scaled.names)
