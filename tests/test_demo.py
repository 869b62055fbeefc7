"""The paper's experiment plan end to end on a shortened simulator plan."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("mujoco", reason="the simulator needs the 'sim' extra (mujoco)")

from proprioterrain.demo import DemoPlan, run_demo


def test_short_demo_writes_every_figure_and_result(tmp_path: Path) -> None:
    plan = DemoPlan(
        train_seeds=(1, 2),
        train_seconds=6.0,
        test_seconds=6.0,
        test_speeds=(1.0, 0.5),
        mixed_seconds=15.0,
        operator_seconds=8.0,
        extra_train_speeds=(),
    )
    res = run_demo(tmp_path, plan=plan, log=lambda _: None)
    assert res["simulated"] is True and "SIMULATED" in res["note"]
    for key in ("validation_accuracy", "accuracy_1.0", "accuracy_0.5", "mixed_accuracy", "operator_accuracy"):
        assert 0.0 <= res[key] <= 1.0
    assert res["settings"]["window"] == 9 and res["settings"]["n_neighbors"] == 5
    assert {t["to"] for t in res["mixed_transitions"]} >= {"grass", "rocks"}
    for name in ("confusion_1.0ms.png", "confusion_0.5ms.png", "mixed_timeline.png", "pca_clusters.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "results.json").read_text())["mixed_accuracy"] == res["mixed_accuracy"]
    assert (tmp_path / "model.npz").is_file()
