"""``proprioterrain benchmark speeds`` on a tiny simulated configuration: the JSON has the issue's shape."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from proprioterrain.cli import main
from proprioterrain.demo import TERRAINS, _sim_job
from proprioterrain.errors import InputError
from proprioterrain.gait import GaitWindowing
from proprioterrain.model import train
from proprioterrain.smoothing import BayesFilter
from proprioterrain.speed_benchmark import SpeedPlan, _filtered, operator_jobs
from proprioterrain.streaming import StreamingClassifier

from conftest import TERRAIN_STYLE, synthetic_recording, with_gait

KEYS = {"0.3", "0.5", "1.0", "1.5", "mixed", "operator"}


def test_benchmark_speeds_writes_the_issue_shape(tmp_path: Path) -> None:
    out = tmp_path / "speeds.json"
    args = ["benchmark", "speeds", "--seeds", "900", "--train-seconds", "5", "--test-seconds", "5",
            "--course-seconds", "10", "--json", str(out)]  # fmt: skip
    assert main(args) == 0
    res = json.loads(out.read_text())
    for name in ("paper", "robust", "robust_filtered"):
        assert set(res[name]) == KEYS
        assert all(0.0 <= v <= 1.0 for v in res[name].values())
    assert set(res["operator_patchwork"]) == {"paper", "robust", "robust_filtered", "multispeed"}
    assert res["lag_s"] is None or res["lag_s"] >= 0.0
    assert res["flips_per_min"] >= 0.0
    assert res["simulated"] is True and set(res["seeds"]) == {"900"}
    assert res["seeds"]["900"]["chosen"] in res["seeds"]["900"]["validation"]
    assert sum(res["paper"].values()) > 6 * 0.4  # chance is 1/3


def test_operator_runs_are_the_papers_online_test_one_terrain_each() -> None:
    """The ``operator`` figure is the paper's online test: an operator run (speed changes, turns) per terrain."""
    jobs = operator_jobs(SpeedPlan(test_seconds=20.0), seed=7)
    assert [j["terrain"] for j in jobs] == list(TERRAINS)
    assert {j["role"] for j in jobs} == {"operator-terrain"} and all(j["duration"] == 20.0 for j in jobs)
    assert [j["seed"] for j in jobs] == [7311, 7312, 7313]
    sim = _sim_job(jobs[1])
    assert (sim.what, sim.options.terrain, sim.seed) == ("operator", "grass", 7312)
    assert _sim_job({"terrain": "mixed", "speed": 1.0, "duration": 5.0, "seed": 1}).options.terrain is None


def test_benchmark_speeds_refuses_tiny_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["benchmark", "speeds", "--test-seconds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "at least 5 s" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("gait", [None, GaitWindowing(cycles=2)])
def test_filtered_labels_line_up_with_the_streamed_windows(gait: GaitWindowing | None) -> None:
    """The filtered robust labels are one per window the streaming classifier classifies, at its sample."""
    recs = [with_gait(synthetic_recording([t], seed=s), seed=s) for s, t in enumerate(TERRAIN_STYLE)]
    model = train(recs, n_features=8, variance=0.9, gait=gait)
    run = with_gait(synthetic_recording(["grass", "rocks"], seconds_each=6.0, seed=5), seed=5)
    labels, win, at = _filtered(model, run, BayesFilter(0.2, evidence_metres=0.4, floor=0.002))
    clf = StreamingClassifier(model, unknown_threshold=None, smoothing="bayes:0.2:0.4:0.002")
    values = run.values[:, run.index_of(clf.signals)]
    fresh = []
    for i, (t, v) in enumerate(zip(run.time.tolist(), values, strict=True)):
        pred = clf.update_array(t, v)
        if pred is not None and pred.ok and (gait is None or clf.fresh):
            fresh.append((i, pred.label))
    assert len(labels) == len(win) == len(at) == len(fresh) > 10
    assert [i for i, _ in fresh] == at.tolist()
    assert [lab for _, lab in fresh] == labels.tolist()


def test_the_plan_filters_with_its_bayes_spelling_and_refuses_other_smoothing() -> None:
    bayes = SpeedPlan(smoothing="bayes:0.3:0.5:0.01").bayes()
    assert (bayes.change_per_metre, bayes.evidence_metres, bayes.floor) == (0.3, 0.5, 0.01)
    assert SpeedPlan().bayes().spec == "bayes:0.2:0.2:0.1"  # the knobs validation chose (ROBUST_FILTER)
    with pytest.raises(InputError, match="must be a bayes filter"):
        SpeedPlan(smoothing="majority:5").bayes()
