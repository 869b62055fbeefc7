"""A small smoke of ``benchmarks/soak.py`` (the soak itself is a benchmark, not a CI test): a few thousand samples
with gaps and bad messages through the streaming classifier, and a few hundred through the ROS 2 node when the
ROS 2 wheels are installed, and through the ROS 1 node when Debian ROS 1 is. Checks what does not depend on the
machine's load: labels equal to the offline pipeline's, bad messages answered ``unknown``, nothing escaped, and for
the nodes that several messages were in flight and the node's CPU time was taken for every ``joint_states``
callback. Memory and latency drift need the long run.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import IN_CI

SOAK = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
SMALL = ["--train-windows", "600", "--gap-every", "700", "--jump-every", "1100", "--bad-every", "97"]


def _soak(tmp_path: Path, *args: str) -> list[dict[str, object]]:
    out = tmp_path / "soak.json"
    # a run of another invocation: --keep keeps it beside the new ones
    out.write_text(json.dumps({"runs": [{"name": "earlier_run", "samples": 7}]}))
    run = subprocess.run(
        [sys.executable, str(SOAK), *SMALL, *args, "--keep", "--json", str(out), "--tmp", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode in (0, 1), run.stderr  # 1: a load-dependent goal missed on a busy machine
    runs: list[dict[str, object]] = json.loads(out.read_text())["runs"]
    assert runs[-1] == {"name": "earlier_run", "samples": 7}
    return runs[:-1]


def _check(run: dict[str, object]) -> None:
    assert int(str(run["labels_checked"])) > 1000
    assert run["label_mismatches"] == 0
    assert run["bad_not_unknown"] == 0
    assert run["exceptions_escaped"] == 0
    assert int(str(run["bad_messages"])) > 0


def _check_node(run: dict[str, object], in_flight: int) -> None:
    _check(run)
    assert run["in_flight"] == in_flight and run["outputs_lost"] == 0
    assert run["latency_judged_on"] == "node callback CPU time"
    # one CPU time per joint_states the node got: every good sample and every bad message
    assert run["node_callback_messages"] == int(str(run["samples"])) + int(str(run["bad_messages"]))


def test_soak_smoke_through_the_classifier(tmp_path: Path) -> None:
    (run,) = _soak(tmp_path, "--samples", "5000", "--node-samples", "0")
    assert run["name"] == "streaming" and run["gaps"] == 7
    _check(run)


@pytest.mark.ros2
@pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")
def test_soak_smoke_through_the_ros2_node(tmp_path: Path) -> None:
    try:
        import rclpy  # noqa: F401
    except ImportError as err:
        if IN_CI:
            pytest.fail(f"CI=true but ROS 2 is not installed in this venv ({err})")
        pytest.skip(f"ROS 2 wheels not installed in this venv ({err}); `make ros2` installs them")
    (run,) = _soak(tmp_path, "--samples", "0", "--node-samples", "1200", "--nodes", "ros2", "--in-flight", "8")
    assert run["name"] == "ros2_node" and int(str(run["labels_checked"])) > 1000
    _check_node(run, 5)  # the node keeps the last 5 joint_states (best effort): the soak never has more in flight


@pytest.mark.ros1
def test_soak_smoke_through_the_ros1_node(tmp_path: Path) -> None:
    from proprioterrain.spot.ros.ros1_node import find_ros1_python

    if find_ros1_python() is None or shutil.which("roscore") is None:
        if IN_CI:
            pytest.fail("CI=true but Debian ROS 1 or .venv-ros1 is missing")
        pytest.skip("Debian ROS 1 or the ROS 1 venv is missing (sudo tools/setup_ros1.sh system && make ros1)")
    (run,) = _soak(tmp_path, "--samples", "0", "--node-samples", "1200", "--nodes", "ros1", "--in-flight", "8")
    assert run["name"] == "ros1_node" and int(str(run["labels_checked"])) > 1000
    _check_node(run, 8)
