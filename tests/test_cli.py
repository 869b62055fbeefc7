"""The offline CLI end to end: train → evaluate → predict on recordings written to disk."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from proprioterrain.cli import main
from proprioterrain.io import write_recording

from conftest import synthetic_recording


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    for s, t in enumerate(["concrete", "grass", "rocks"]):
        write_recording(synthetic_recording([t], seed=s), tmp_path / "train" / f"{t}.parquet")
    write_recording(synthetic_recording(["rocks", "concrete", "grass"], seed=50), tmp_path / "test" / "mixed.csv")
    return tmp_path


def test_train_evaluate_predict(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = data_dir / "model.npz"
    assert main(["train", str(data_dir / "train"), "--model", str(model), "--features", "6", "--variance", "0.9"]) == 0
    assert model.is_file()
    report, metrics = data_dir / "report", data_dir / "metrics.json"
    code = main(
        [
            "evaluate",
            "--model",
            str(model),
            str(data_dir / "test"),
            "--report",
            str(report),
            "--json",
            str(metrics),
        ]
    )
    assert code == 0
    result = json.loads(metrics.read_text())
    assert result["labels"] == ["concrete", "grass", "rocks"]
    cm = np.array(result["confusion_matrix"])
    assert cm.shape == (3, 3) and cm.sum() == result["n"]
    assert result["accuracy"] == pytest.approx(np.trace(cm) / cm.sum())
    assert result["accuracy"] > 0.85
    assert (report / "confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (report / "reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert 0.0 <= result["ece"] <= 1.0 and result["classifier"] == "knn"
    pred = data_dir / "pred.csv"
    assert main(["predict", "--model", str(model), str(data_dir / "test" / "mixed.csv"), "--out", str(pred)]) == 0
    lines = pred.read_text().splitlines()
    assert lines[0] == "time,label,p_concrete,p_grass,p_rocks"
    first = lines[1].split(",")
    assert first[1] in {"concrete", "grass", "rocks"}
    assert sum(float(v) for v in first[2:]) == pytest.approx(1.0)


@pytest.mark.parametrize("classifier", ["svm", "gbt", "ens"])
def test_train_head_and_evaluate_reports_calibration(data_dir: Path, classifier: str) -> None:
    from proprioterrain.evaluation import expected_calibration_error
    from proprioterrain.io import load_model, read_recordings

    model = data_dir / f"{classifier}.npz"
    args = ["train", str(data_dir / "train"), "--model", str(model), "--families", "rich", "--features", "20"]
    assert main([*args, "--classifier", classifier, "--rounds", "40", "--C", "3"]) == 0
    loaded = load_model(model)
    assert loaded.classifier == classifier
    assert loaded.params.get("C", 3.0) == 3.0 and loaded.params.get("n_rounds", 40) == 40
    report = data_dir / f"report-{classifier}"
    assert main(["evaluate", "--model", str(model), str(data_dir / "test"), "--report", str(report)]) == 0
    result = json.loads((report / "metrics.json").read_text())
    assert result["classifier"] == classifier and result["accuracy"] > 0.85
    # the ECE the report states is the one of the model's probabilities on those windows
    win = loaded.windows(read_recordings([data_dir / "test"])).labelled()
    _, proba = loaded.predict_windows(win)
    y = np.searchsorted(np.asarray(loaded.classes), win.labels)
    assert result["ece"] == pytest.approx(expected_calibration_error(proba, y))
    assert (report / "reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_scale_option_changes_the_model(data_dir: Path) -> None:
    from proprioterrain.io import load_model

    a, b = data_dir / "a.npz", data_dir / "b.npz"
    assert main(["train", str(data_dir / "train"), "--model", str(a)]) == 0
    assert main(["train", str(data_dir / "train"), "--model", str(b), "--no-scale"]) == 0
    ma, mb = load_model(a), load_model(b)
    assert ma.params["scale"] is True and mb.params["scale"] is False
    assert np.all(mb.scale_std == 1.0) and not np.all(ma.scale_std == 1.0)


def test_single_terrain_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_recording(synthetic_recording(["grass"]), tmp_path / "g.parquet")
    assert main(["train", str(tmp_path / "g.parquet"), "--model", str(tmp_path / "m.npz")]) == 2
    assert "at least two terrains" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_console_script_reports_one_line_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\x00" * 10)
    rec = write_recording(synthetic_recording(["grass"]), tmp_path / "g.parquet")
    proc = subprocess.run(
        [sys.executable, "-m", "proprioterrain.cli", "evaluate", "--model", str(bad), str(rec)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and str(bad) in proc.stderr


def test_extend_adds_a_terrain_without_reselecting(tmp_path: Path) -> None:
    from proprioterrain.io import load_model, read_recording

    for s, t in enumerate(["concrete", "grass", "rocks"]):
        write_recording(synthetic_recording([t], seed=s), tmp_path / f"{t}.parquet")
    old, new = tmp_path / "old.npz", tmp_path / "new.npz"
    files = [str(tmp_path / f"{t}.parquet") for t in ("concrete", "grass")]
    smooth = ["--smoothing", "ema:0.5"]
    assert main(["train", *files, "--model", str(old), "--features", "6", "--variance", "0.9", *smooth]) == 0
    assert main(["extend", "--model", str(old), str(tmp_path / "rocks.parquet"), "--out", str(new)]) == 0
    before, after = load_model(old), load_model(new)
    assert before.params["smoothing"] == after.params["smoothing"] == "ema:0.5"  # the recorded filter stays
    assert before.classes == ("concrete", "grass")
    assert after.classes == ("concrete", "grass", "rocks")
    assert after.features == before.features
    assert after.train_points.shape[0] > before.train_points.shape[0]
    rocks = read_recording(write_recording(synthetic_recording(["rocks"], seed=77), tmp_path / "r2.parquet"))
    pred, _ = after.predict_windows(after.windows(rocks))
    assert np.mean(pred == "rocks") > 0.8


def test_train_families_option(data_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from proprioterrain.io import load_model

    model = data_dir / "rich.npz"
    assert main(["train", str(data_dir / "train"), "--model", str(model), "--families", "rich"]) == 0
    kinds = {n.partition(":")[0] for n in load_model(model).features}
    assert kinds - {"energy", "mean"}
    listed = data_dir / "listed.npz"
    assert main(["train", str(data_dir / "train"), "--model", str(listed), "--families", "std,ptp"]) == 0
    assert {n.partition(":")[0] for n in load_model(listed).features} <= {"std", "ptp"}
    capsys.readouterr()
    assert main(["train", str(data_dir / "train"), "--model", str(data_dir / "x.npz"), "--families", "fft"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown feature family 'fft'" in err and "\n" not in err
    assert not (data_dir / "x.npz").exists()
