"""``proprioterrain benchmark speeds`` on a tiny simulated configuration: the JSON has the issue's shape."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from proprioterrain.cli import main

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
    assert res["lag_s"] is None or res["lag_s"] >= 0.0
    assert res["flips_per_min"] >= 0.0
    assert res["simulated"] is True and set(res["seeds"]) == {"900"}
    assert res["seeds"]["900"]["chosen"] in res["seeds"]["900"]["validation"]
    assert sum(res["paper"].values()) > 6 * 0.4  # chance is 1/3


def test_benchmark_speeds_refuses_tiny_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["benchmark", "speeds", "--test-seconds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "at least 5 s" in err and len(err.splitlines()) == 1
