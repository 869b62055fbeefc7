"""``proprioterrain replay``: a recording or a real bag streamed through the online classifier, end to end."""

from __future__ import annotations

import csv
import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from proprioterrain.cli import main
from proprioterrain.errors import ModelError
from proprioterrain.io import load_model, save_model, write_recording
from proprioterrain.model import train
from proprioterrain.replay import read_source, replay, summarize
from proprioterrain.signals import Recording
from proprioterrain.smoothing import SPEED_SIGNALS
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.streaming import StreamingClassifier

from conftest import TERRAIN_STYLE, synthetic_recording

MIXED = ["rocks", "concrete", "grass", "rocks", "grass"]
BAG_SIGNALS = ("joint.fl_kn.load", "joint.fl_kn.velocity", "foot.fl.penetration_mean", "foot.fl.penetration_std")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A model trained on one run per terrain (only signals a driver bag carries), and a mixed run on disk."""
    root = tmp_path_factory.mktemp("replay")
    recs = [synthetic_recording([t], seed=s).select(BAG_SIGNALS) for s, t in enumerate(TERRAIN_STYLE)]
    model = save_model(train(recs, window=9, n_features=4, variance=0.9), root / "model.npz")
    mixed = synthetic_recording(MIXED, seconds_each=15.0, seed=40)
    return {
        "model": model,
        "parquet": write_recording(mixed, root / "mixed.parquet"),
        "csv": write_recording(mixed, root / "mixed.csv"),
    }


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_replay_writes_timeline_png_and_scores(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, js = tmp_path / "out", tmp_path / "replay.json"
    args = ["replay", "--model", str(files["model"]), str(files["parquet"]), "--out", str(out), "--json", str(js)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    result = json.loads(js.read_text())
    assert f"accuracy {result['accuracy']:.3f}" in printed and "transition lag" in printed

    rec = read_source(files["parquet"])
    rows = read_csv(out / "timeline.csv")
    assert len(rows) == len(rec) == result["n_samples"]
    assert [r["true"] for r in rows] == rec.labels.tolist()  # type: ignore[union-attr]
    predicted = [r for r in rows if r["label"]]
    assert len(predicted) == len(rec) - 8 == result["n_predictions"]  # all but the first N - 1 = 8
    assert all(r["reason"].startswith("buffer filling") for r in rows[:8])
    # the accuracy, recomputed from the timeline
    assert result["accuracy"] == pytest.approx(np.mean([r["label"] == r["true"] for r in predicted]))
    assert result["accuracy"] > 0.8
    # the streamed labels are the classifier's, fed directly
    clf = StreamingClassifier.load(files["model"])
    direct = [
        clf.update(t, dict(zip(rec.names, v.tolist(), strict=True))) for t, v in zip(rec.time, rec.values, strict=True)
    ]
    assert [r["label"] for r in rows] == [("" if p is None else p.label) for p in direct]
    # one transition per terrain change, each recognised, lag = their mean
    assert [(x["from"], x["to"]) for x in result["transitions"]] == list(itertools.pairwise(MIXED))
    lags = [x["lag_s"] for x in result["transitions"]]
    assert all(lag is not None and 0 <= lag < 3.0 for lag in lags)
    assert result["lag_s"] == pytest.approx(np.mean(lags))
    png = (out / "timeline.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_csv_recording_replays_like_parquet(files: dict[str, Path], tmp_path: Path) -> None:
    results = []
    for kind in ("parquet", "csv"):
        js = tmp_path / f"{kind}.json"
        assert main(["replay", "--model", str(files["model"]), str(files[kind]), "--json", str(js)]) == 0
        results.append(json.loads(js.read_text()))
    assert results[0]["accuracy"] == results[1]["accuracy"] and results[0]["transitions"] == results[1]["transitions"]


def test_bag_with_labels_file(files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = read_source(files["parquet"])
    bag = write_spot_bag(rec, tmp_path / "mixed.bag")
    n_each = len(rec) // len(MIXED)
    start = rec.time[0]
    with (tmp_path / "labels.csv").open("w") as fh:
        fh.write("start,end,terrain\n")
        for i, terrain in enumerate(MIXED):
            a, b = rec.time[i * n_each] - start, rec.time[(i + 1) * n_each - 1] - start + 0.03
            fh.write(f"{a:.6f},{b:.6f},{terrain}\n")
    out_bag, out_rec = tmp_path / "bag.json", tmp_path / "rec.json"
    model = str(files["model"])
    labels = str(tmp_path / "labels.csv")
    assert main(["replay", "--model", model, str(bag), "--labels", labels, "--json", str(out_bag)]) == 0
    assert main(["replay", "--model", model, str(files["parquet"]), "--json", str(out_rec)]) == 0
    from_bag, from_rec = json.loads(out_bag.read_text()), json.loads(out_rec.read_text())
    assert from_bag["n_samples"] == from_rec["n_samples"]
    # the bag rounds the penetration fields to float32: nearly every label must survive that
    assert from_bag["accuracy"] == pytest.approx(from_rec["accuracy"], abs=0.01)
    assert [x["to"] for x in from_bag["transitions"]] == MIXED[1:]

    capsys.readouterr()
    assert main(["replay", "--model", model, str(bag)]) == 0  # no labels: no score, still a replay
    assert "no labelled predictions" in capsys.readouterr().out


def test_realtime_paces_samples_at_their_stamps(files: dict[str, Path]) -> None:
    rec = read_source(files["parquet"]).slice(0, 50)
    now = [0.0]
    sleeps: list[float] = []
    seen: list[float] = []

    def sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt

    clf = StreamingClassifier.load(files["model"])
    original = clf.update_array

    def spy(t: float, values: np.ndarray) -> object:
        seen.append(now[0])
        return original(t, values)

    clf.update_array = spy  # type: ignore[method-assign,assignment]
    tl = replay(clf, rec, realtime=True, clock=lambda: now[0], sleep=sleep)
    np.testing.assert_allclose(seen, rec.time - rec.time[0])
    assert sum(sleeps) == pytest.approx(rec.duration) and tl.elapsed_s == pytest.approx(rec.duration)
    fast = replay(StreamingClassifier.load(files["model"]), rec, clock=lambda: now[0], sleep=sleep)
    assert len(sleeps) == 49 and fast.label.tolist() == tl.label.tolist()


def test_realtime_cli(files: dict[str, Path], tmp_path: Path) -> None:
    rec = read_source(files["parquet"]).slice(0, 12)
    short = write_recording(rec, tmp_path / "short.parquet")
    js = tmp_path / "rt.json"
    assert main(["replay", "--model", str(files["model"]), str(short), "--realtime", "--json", str(js)]) == 0
    result = json.loads(js.read_text())
    assert result["realtime"] is True and result["elapsed_s"] >= rec.duration * 0.95


def test_unknown_and_smoothing_options(files: dict[str, Path], tmp_path: Path) -> None:
    odd = read_source(files["parquet"]).slice(0, 60)
    odd = Recording.from_arrays(odd.time, values=odd.values * 40.0, names=odd.names, labels=odd.labels, meta=odd.meta)
    path = write_recording(odd, tmp_path / "odd.parquet")
    js = tmp_path / "odd.json"
    assert main(["replay", "--model", str(files["model"]), str(path), "--json", str(js)]) == 0
    assert json.loads(js.read_text())["n_unknown"] == 60 - 8
    args = ["replay", "--model", str(files["model"]), str(path), "--unknown-threshold", "inf", "--json", str(js)]
    assert main([*args, "--smoothing", "majority:5"]) == 0
    result = json.loads(js.read_text())
    assert result["n_unknown"] == 0 and result["unknown_threshold"] is None and result["smoothing"] == "majority:5"


@pytest.mark.parametrize(
    ("make_args", "message"),
    [
        (lambda f, d: [str(f["parquet"]), "--model", str(d / "absent.npz")], "no such model file"),
        (lambda f, d: [str(d / "absent.parquet"), "--model", str(f["model"])], "no such file"),
        (lambda f, d: [str(d / "absent.bag"), "--model", str(f["model"])], "no such file"),
        (lambda f, d: [str(f["parquet"]), "--model", str(f["model"]), "--smoothing", "median"], "bad smoothing"),
        (lambda f, d: [str(d / "few.parquet"), "--model", str(f["model"])], "lacks signals the model uses"),
    ],
)
def test_errors_are_one_line(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], make_args: object, message: str
) -> None:
    write_recording(synthetic_recording(["grass"]).select(["joint.fl_kn.load"]), tmp_path / "few.parquet")
    assert main(["replay", *make_args(files, tmp_path)]) == 2  # type: ignore[operator]
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_summary_of_an_unlabelled_replay(files: dict[str, Path]) -> None:
    rec = read_source(files["parquet"]).slice(0, 40)
    tl = replay(StreamingClassifier.load(files["model"]), rec.with_labels(None))
    s = summarize(tl)
    assert s["accuracy"] is None and s["lag_s"] is None and s["transitions"] == [] and s["n_predictions"] == 32


# ---------------------------------------------------------------------------------------------------- terrain map
def _walked(rec: Recording) -> Recording:
    """``rec`` walked along x at 1 m/s from x = 5 m (body position only: the map falls back to it)."""
    x = 5.0 + (rec.time - rec.time[0])
    signals = {n: rec.values[:, i] for i, n in enumerate(rec.names)}
    signals |= {"body.odom.position.x": x, "body.odom.position.y": np.full(len(rec), -3.0)}
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)


def test_replay_map_png_npz_and_cell_accuracy(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from matplotlib.image import imread

    from proprioterrain.replay import read_map_npz

    rec = _walked(read_source(files["parquet"]))
    src = write_recording(rec, tmp_path / "walk.parquet")
    png, npz, js = tmp_path / "map.png", tmp_path / "map.npz", tmp_path / "walk.json"
    args = ["replay", "--model", str(files["model"]), str(src), "--json", str(js), "--map", str(png)]
    args += ["--map-out", str(npz), "--map-resolution", "1", "--map-extent", "200"]
    assert main(args) == 0
    result = json.loads(js.read_text())
    assert "cell accuracy" in capsys.readouterr().out

    image = imread(png)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
    layers = read_map_npz(npz)
    assert layers.resolution == 1.0 and layers.frame == "odom" and layers.shape == (200, 200)
    assert layers.origin == (5.0 - 100.0, -3.0 - 100.0)  # centred on the start
    # a 75 s walk at 1 m/s along y = -3: cells 100 … 174 of row 100, nothing else
    row, cols = 100, np.flatnonzero(layers.visited[100])
    assert layers.visited.sum() == layers.visited[row].sum() and cols[0] == 100 and cols[-1] in (174, 175)
    # the true terrain of a column is that of the 15 s (15 m) segment its x falls in (boundary cells: either)
    n_each = len(rec) // len(MIXED)
    segment_of = np.clip(((rec.time - rec.time[0]) // (n_each / rec.rate)).astype(int), 0, len(MIXED) - 1)
    hits, total = 0, 0
    for c in cols:
        here = (c - 100 <= rec.time - rec.time[0]) & (rec.time - rec.time[0] < c - 99)
        truth = {MIXED[k] for k in np.unique(segment_of[here])}
        total += 1
        hits += layers.classes[layers.class_layer[row, c]] in truth
    assert result["map_cells_visited"] == total
    assert hits / total >= result["map_cell_accuracy"] > 0.85  # the majority rule is stricter at a boundary cell
    assert result["map_cell_accuracy"] >= hits / total - 4 / total  # at most the 4 boundary cells differ
    # costs: the expected cost of DEFAULT_COSTS' terrains (0.2, 0.4, 0.7) on visited cells, -1 elsewhere
    assert layers.cost_layer[row, cols].min() >= 20 and layers.cost_layer[row, cols].max() <= 70
    assert (layers.cost_layer[~layers.visited] == -1).all() and (layers.class_layer[~layers.visited] == -1).all()


def test_replay_map_needs_a_body_position(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    js = tmp_path / "r.json"
    assert main(["replay", "--model", str(files["model"]), str(files["parquet"]), "--json", str(js)]) == 0
    assert json.loads(js.read_text())["map_cell_accuracy"] is None  # labelled, but nowhere to put the map
    capsys.readouterr()
    args = ["replay", "--model", str(files["model"]), str(files["parquet"]), "--map", str(tmp_path / "m.png")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "needs the body position" in err and len(err.splitlines()) == 1 and not (tmp_path / "m.png").exists()


def test_bayes_filter_recorded_in_the_model_file(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """train --smoothing records the filter; replay uses it by default, scores raw and filtered; none turns it off."""
    signals = (*BAG_SIGNALS, *SPEED_SIGNALS)

    def walked(rec: Recording, seed: int) -> Recording:
        rng = np.random.default_rng(seed)
        speed = np.column_stack([1.0 + rng.normal(0, 0.02, len(rec)), rng.normal(0, 0.02, len(rec))])
        names = [*rec.names, *SPEED_SIGNALS]
        return Recording.from_arrays(rec.time, values=np.column_stack([rec.values, speed]), names=names,
                                     labels=rec.labels, meta=rec.meta)  # fmt: skip

    runs = [walked(synthetic_recording([t], seed=s), s).select(signals) for s, t in enumerate(TERRAIN_STYLE)]
    paths = [str(write_recording(r, tmp_path / f"{i}.parquet")) for i, r in enumerate(runs)]
    model = tmp_path / "m.npz"
    assert main(["train", *paths, "--model", str(model), "--window", "9", "--features", "4"]) == 0
    assert main(["train", *paths, "--model", str(model), "--window", "9", "--smoothing", "bayes:0.3:0.2"]) == 0
    assert load_model(model).params["smoothing"] == "bayes:0.3:0.2:0.02"
    mixed = write_recording(walked(synthetic_recording(MIXED, seconds_each=15.0, seed=41), 41), tmp_path / "x.parquet")
    js = tmp_path / "r.json"
    assert main(["replay", "--model", str(model), str(mixed), "--json", str(js)]) == 0
    assert "raw (unsmoothed): accuracy" in capsys.readouterr().out
    result = json.loads(js.read_text())
    assert result["smoothing"] == "bayes:0.3:0.2:0.02" and set(result["raw"]) == {
        "accuracy", "lag_s", "median_lag_s", "flips_per_min",
    }  # fmt: skip
    assert result["flips_per_min"] <= result["raw"]["flips_per_min"] and result["accuracy"] > 0.8
    assert main(["replay", "--model", str(model), str(mixed), "--smoothing", "none", "--json", str(js)]) == 0
    off = json.loads(js.read_text())
    assert off["smoothing"] == "none" and off["raw"] is None
    assert off["flips_per_min"] == result["raw"]["flips_per_min"] and off["accuracy"] == result["raw"]["accuracy"]
    # a recording without the body velocity: one line
    capsys.readouterr()
    assert main(["replay", "--model", str(model), str(files["parquet"])]) == 2
    err = capsys.readouterr().err.strip()
    assert "lacks signals the model uses: body.vel_odom.linear.x" in err and len(err.splitlines()) == 1


def test_a_model_file_with_a_bad_recorded_filter_is_refused(files: dict[str, Path], tmp_path: Path) -> None:
    model = load_model(files["model"])
    path = save_model(replace(model, params={**model.params, "smoothing": "bayes:-1"}), tmp_path / "bad.npz")
    with pytest.raises(ModelError, match=r"bad\.npz: the recorded smoothing is not usable"):
        load_model(path)


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--map-min-confidence", "2", "must be in [0, 1]"),
        ("--map-resolution", "-0.5", "must be a positive number"),
        ("--map-extent", "nan", "must be a positive number"),
        ("--map-spatial", "-1", "must be a number >= 0"),
    ],
)
def test_bad_map_options_are_refused_before_replaying(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, value: str, message: str
) -> None:
    js = tmp_path / "r.json"
    args = ["replay", "--model", str(files["model"]), str(files["parquet"]), "--json", str(js), option, value]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}: {message}" in err and "Traceback" not in err
    assert not js.exists()
