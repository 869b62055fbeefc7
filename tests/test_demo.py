"""The paper's experiment plan end to end on a shortened simulator plan."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("mujoco", reason="the simulator needs the 'sim' extra (mujoco)")

from typing import Any

import numpy as np

from proprioterrain.demo import DemoPlan, plan_jobs, run_demo, simulate_with_mujoco
from proprioterrain.evaluation import SETTLE_S
from proprioterrain.io import load_model
from proprioterrain.signals import Recording
from proprioterrain.streaming import StreamingClassifier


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
    seen: dict[str, list[Recording]] = {}

    def simulate(jobs: Any, workers: int) -> list[Recording]:
        recs = simulate_with_mujoco(jobs, workers)
        for job, rec in zip(jobs, recs, strict=True):
            seen.setdefault(job["role"], []).append(rec)
        return recs

    res = run_demo(tmp_path, simulate=simulate, plan=plan, log=lambda _: None)
    assert res["simulated"] is True and "SIMULATED" in res["note"]
    for key in ("validation_accuracy", "accuracy_1.0", "accuracy_0.5", "mixed_accuracy", "operator_accuracy"):
        assert 0.0 <= res[key] <= 1.0
    assert res["settings"]["window"] == 9 and res["settings"]["n_neighbors"] == 5
    assert {t["to"] for t in res["mixed_transitions"]} >= {"grass", "rocks"}
    for name in ("confusion_1.0ms.png", "confusion_0.5ms.png", "mixed_timeline.png", "pca_clusters.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "results.json").read_text())["mixed_accuracy"] == res["mixed_accuracy"]
    assert (tmp_path / "model.npz").is_file()

    # the reported numbers, recomputed here from the written model and the simulated recordings
    model = load_model(tmp_path / "model.npz")
    for speed in plan.test_speeds:
        win = model.windows(seen[f"test-{speed}"]).labelled()
        pred, _ = model.predict_windows(win)
        assert res[f"accuracy_{speed}"] == float(np.mean(pred == win.labels))
        cm = np.array(res[f"metrics_{speed}"]["confusion_matrix"])
        assert cm.sum() == len(win) and np.trace(cm) == int(np.sum(pred == win.labels))
    mixed = seen["mixed"][0]
    clf = StreamingClassifier(model, unknown_threshold=None)
    got = [(t, p.label) for t, v in zip(mixed.time.tolist(), mixed.values[:, mixed.index_of(clf.signals)], strict=True)
           if (p := clf.update_array(t, v)) is not None and p.ok]  # fmt: skip
    truth = dict(zip(mixed.time.tolist(), mixed.labels.tolist(), strict=True))
    scored = [(truth[t], label) for t, label in got if truth[t]]
    assert res["mixed_accuracy"] == pytest.approx(np.mean([a == b for a, b in scored]), abs=1e-12)
    # true changes that settle (the new terrain holds SETTLE_S): the ragged borders' flicker is folded
    starts = [0, *(i for i in range(1, len(mixed)) if mixed.labels[i] != mixed.labels[i - 1])]
    ends = [*(float(mixed.time[i]) for i in starts[1:]), np.inf]
    changes, current = [], mixed.labels[0]
    for i, end in zip(starts[1:], ends[1:], strict=True):
        if end - float(mixed.time[i]) >= SETTLE_S and mixed.labels[i] != current:
            changes.append(float(mixed.time[i]))
            current = mixed.labels[i]
    assert [t["time"] for t in res["mixed_transitions"]] == changes
    lags = [t["lag_s"] for t in res["mixed_transitions"] if t["lag_s"] is not None]
    assert res["mixed_lag_s"] == (pytest.approx(np.mean(lags)) if lags else None)
    assert all(0.0 <= lag <= plan.mixed_seconds for lag in lags)

    # the rich pipeline, side by side on the same runs: its own key, its numbers recomputed from its model file
    rich = res["rich"]
    rich_model = load_model(tmp_path / "model_rich.npz")
    assert rich_model.classifier == rich["settings"]["classifier"] and rich_model.window == 9
    assert any(not n.startswith(("energy:", "mean:")) for n in rich_model.features)  # rich kinds, not the paper's
    assert 0.0 <= rich["validation_accuracy"] <= 1.0
    for speed in plan.test_speeds:
        win = rich_model.windows(seen[f"test-{speed}"]).labelled()
        pred, _ = rich_model.predict_windows(win)
        assert rich[f"accuracy_{speed}"] == float(np.mean(pred == win.labels))
    clf = StreamingClassifier(rich_model, unknown_threshold=None)
    got = [(t, p.label) for t, v in zip(mixed.time.tolist(), mixed.values[:, mixed.index_of(clf.signals)], strict=True)
           if (p := clf.update_array(t, v)) is not None and p.ok]  # fmt: skip
    scored = [(truth[t], label) for t, label in got if truth[t]]
    assert rich["mixed_accuracy"] == pytest.approx(np.mean([a == b for a, b in scored]), abs=1e-12)
    assert 0.0 <= rich["operator_accuracy"] <= 1.0 and 0.0 <= rich["operator_unknown_fraction"] <= 1.0
    assert json.loads((tmp_path / "results.json").read_text())["rich"]["mixed_accuracy"] == rich["mixed_accuracy"]


def test_default_plan_tests_each_terrain_and_speed_on_four_seeds_of_60_s_in_all() -> None:
    jobs = plan_jobs(DemoPlan())
    for terrain in ("concrete", "grass", "rocks"):
        seeds_seen: list[int] = []
        for speed in (1.0, 0.5, 1.5):
            runs = [j for j in jobs if j["role"] == f"test-{speed}" and j["terrain"] == terrain]
            assert len(runs) == 4 and sum(j["duration"] for j in runs) == 60.0  # the simulated time of one 60 s run
            assert all(j["speed"] == speed for j in runs)
            seeds_seen += [j["seed"] for j in runs]
        assert len(set(seeds_seen)) == 12  # every test run of a terrain is its own draw
        train = {j["seed"] for j in jobs if j["terrain"] == terrain and j["role"].startswith("train")}
        assert not train & set(seeds_seen)  # never a training run's seed
