"""The mobility outputs with real middleware, on the simulator's mixed course and an operator run.

The ROS 1 node runs against a real ``roscore`` and a real rospy service server standing in for the spot_ros
driver's ``/spot/terrain_params`` (tests/ros1_mobility_driver.py); the ROS 2 node (real rclpy / Fast DDS) is
listened to in this process. Both are fed a driver bag of a simulated run (rosbag play / tests/ros2_player.py).

The expected decisions are derived here from the pure core: a fresh streaming classifier fed the bag's samples
(stamps as the node reads them back), its predictions fed to a :class:`~proprioterrain.mobility.HintDecider`
with the node's settings — the decider itself is proven on hand-reasoned sequences in tests/test_mobility.py.
These tests prove the nodes carry the core's decisions out exactly: one service call per decision with the
profile's values, one hint and one ``nav2_msgs/SpeedLimit`` per decision, never closer than the interval.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import test_ros1
import test_ros2
from proprioterrain.io import load_profiles, save_model
from proprioterrain.mobility import Decision, HintDecider, decide
from proprioterrain.model import train
from proprioterrain.signals import Recording
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.streaming import StreamingClassifier
from ros_testing import Ros2Listener, _stamp, run_process, start_process, start_ros2_player, stop_process

pytestmark = [
    pytest.mark.sim,
    # lark-parser 0.12 (pulled in by the rosidl message modules) imports sre_parse
    pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning"),
]

HERE = Path(__file__).resolve().parent
PROPRIOTERRAIN = Path(sys.executable).with_name("proprioterrain")
OFFSET = 1000.0  # s added to the simulated times in the bags (a bag's time cannot start at 0)
SETTINGS = {"min_probability": 0.6, "min_duration": 1.0, "min_interval": 3.0}
# played at a quarter of the driver's pace, with a burst window to match: on a heavily loaded machine a burst's
# messages can arrive tens of ms apart, and a sample paired without its feet would differ from the offline one
RATE, BURST_WINDOW = 0.25, "0.1"
COURSES = ("mixed", "operator")

# distinct values per terrain, so each call and speed limit says which profile it came from
PROFILES = """\
terrains:
  concrete: {cost: 0.1, ground_mu_hint: 0.8, grated_surfaces_mode: "off", speed_limit: 1.5}
  grass: {cost: 0.4, ground_mu_hint: 0.5, grated_surfaces_mode: auto, speed_limit: 1.0}
  rocks: {cost: 0.8, ground_mu_hint: 0.35, grated_surfaces_mode: "on", speed_limit: 0.45}
  unknown: {cost: 1.0, ground_mu_hint: 0.6, grated_surfaces_mode: auto, speed_limit: 0.7}
"""

TOPICS1 = test_ros1.TOPICS
roscore = test_ros1.roscore  # the fixtures of the ROS tests: a real master, a DDS domain of this run's own
ros_env = test_ros2.ros_env


def _node_signals(rec: Recording) -> list[str]:
    """Signals both drivers' topics carry as the node reads them (no terrain block: ROS 2 lacks it)."""
    return [
        n
        for n in rec.names
        if n.startswith(("joint.", "body.vel_odom.")) or ".position_rt_body." in n or n.endswith(".contact")
    ]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A model trained on one simulated mixed course, a second mixed course and an operator run (short runs)."""
    from proprioterrain.sim.run import SimOptions, simulate

    root = tmp_path_factory.mktemp("mobility")
    narrow = SimOptions(variety="narrow")
    training = simulate("mixed", 1.0, 24.0, seed=11, options=narrow)
    signals = _node_signals(training)
    model = save_model(train([training.select(signals)], window=9, n_features=10), root / "model.npz")
    runs = {
        "mixed": simulate("mixed", 1.0, 15.0, seed=12, options=narrow),
        "operator": simulate("operator", 1.0, 15.0, seed=13, options=narrow),
    }
    profiles = root / "profiles.yaml"
    profiles.write_text(PROFILES)
    return {"model": model, "profiles": profiles, **runs}


def expected_decisions(rec: Recording, model: Path, profiles: Path) -> list[Decision]:
    """The core's decisions on what the node gets from the bag: every sample, stamped as the node reads it."""
    prof = load_profiles(profiles)
    clf = StreamingClassifier.load(model, cost_map=prof.costs())
    decider = HintDecider(prof.select(clf.classes), **SETTINGS)
    samples = []
    names = list(rec.names)
    for k in range(len(rec)):
        t = _stamp(float(rec.time[k]) + OFFSET)
        pred = clf.update(t, dict(zip(names, rec.values[k].tolist(), strict=True)))
        if pred is not None:
            samples.append((t, pred.label, pred.probabilities))
    return decide(decider, samples)


def _settings_argv(sim: dict[str, Any]) -> list[str]:
    argv = ["--model", str(sim["model"]), "--profiles", str(sim["profiles"]), "--burst-window", BURST_WINDOW]
    for name, value in SETTINGS.items():
        argv += [f"--{name.replace('_', '-')}", str(value)]
    return argv


def _check_spacing(decisions: list[Decision]) -> None:
    gaps = np.diff([d.time for d in decisions])
    assert (gaps >= SETTINGS["min_interval"]).all(), gaps


def _course_decisions(sim: dict[str, Any], course: str) -> list[Decision]:
    expected = expected_decisions(sim[course], sim["model"], sim["profiles"])
    # not trivially satisfied: at least one terrain change acted on after the first decision
    assert len(expected) >= 2, [(d.time, d.terrain) for d in expected]
    _check_spacing(expected)
    return expected


# ---------------------------------------------------------------------------------------------------- ROS 1
def _lines(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


def _heard(path: Path, kind: str) -> list[Any]:
    return [x["value"] for x in _lines(path) if x["kind"] == kind]


@pytest.mark.ros1
def test_terrain_params_service_class_has_the_drivers_md5() -> None:
    """The genpy-built service and request classes carry the MD5 sums of spot_ros's generated spot_msgs (as in the
    driver's generated code: service 7ab3f769…, request 4536ebed…), so rospy connects to the real driver."""
    python = test_ros1._ros1_python()
    code = (
        "from proprioterrain.spot.ros.ros1_node import terrain_params_service as s; c = s(); "
        "print(c._type, c._md5sum, c._request_class._md5sum, c._response_class._type)"
    )
    run = subprocess.run([str(python), "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == [
        "spot_msgs/SetTerrainParams",
        "7ab3f769faaa7a5562cf1f71a78cd453",
        "4536ebedae12528eeea4125da8612197",
        "spot_msgs/SetTerrainParamsResponse",
    ]


@pytest.mark.ros1
@pytest.mark.parametrize("course", COURSES)
def test_ros1_terrain_params_called_once_per_decision_with_mobility_hint_and_speed_limit(
    course: str, sim: dict[str, Any], tmp_path: Path, roscore: dict[str, str]
) -> None:
    python = test_ros1._ros1_python()
    expected = _course_decisions(sim, course)
    bag = write_spot_bag(sim[course], tmp_path / "spot.bag", driver="ros1", time_offset=OFFSET)
    heard, log = tmp_path / "driver.jsonl", tmp_path / "node.log"
    driver = start_process(
        [str(python), str(HERE / "ros1_mobility_driver.py"), str(heard)], roscore, stdout=subprocess.PIPE
    )
    node = None
    try:
        assert driver.stdout is not None
        assert driver.stdout.readline().strip() == b"READY", "the stand-in driver never registered its service"
        with log.open("wb") as fh:
            argv = [str(PROPRIOTERRAIN), "ros1", *_settings_argv(sim), "--set-terrain-params"]
            node = start_process(argv, roscore, stdout=fh, stderr=subprocess.STDOUT)
        assert driver.stdout.readline().strip() == b"CONNECTED", "the node's mobility topics never connected"
        play = run_process(
            ["rosbag", "play", "-q", "-r", str(RATE), "--wait-for-subscribers", str(bag), "--topics", *TOPICS1],
            roscore,
            timeout=180,
        )
        assert play.returncode == 0, play.stderr.decode()
        n = len(expected)

        def all_heard() -> bool:
            return all(len(_heard(heard, kind)) >= n for kind in ("call", "hint", "speed_limit"))

        test_ros1._wait(all_heard, 30, f"{n} calls, hints and speed limits", node, driver)
        time.sleep(1.0)  # anything more would arrive now
        assert node.poll() is None, "the node died"
    finally:
        stop_process(driver)
        status = None if node is None else stop_process(node)
    text = log.read_text()
    assert status == 0, text

    calls, hints, limits = (_heard(heard, kind) for kind in ("call", "hint", "speed_limit"))
    assert calls == [
        {"ground_mu_hint": pytest.approx(d.profile.ground_mu_hint, abs=1e-6), "grated_surfaces_mode": code}
        for d, code in zip(expected, [d.profile.grated_surfaces_code for d in expected], strict=True)
    ]
    assert [h["terrain"] for h in hints] == [d.terrain for d in expected]
    assert [h["time"] for h in hints] == pytest.approx([d.time for d in expected], abs=1e-6)
    for h, d in zip(hints, expected, strict=True):
        assert {k: v for k, v in h.items() if k != "time"} == {
            **{k: v for k, v in d.as_dict().items() if k != "time"},
            "grated_surfaces_code": d.profile.grated_surfaces_code,
            "terrain_params_service": "/spot/terrain_params",
        }
    assert [x["speed_limit"] for x in limits] == [d.profile.speed_limit for d in expected]
    assert [x["stamp"] for x in limits] == pytest.approx([d.time for d in expected], abs=1e-6)
    assert not any(x["percentage"] for x in limits)
    assert "terrain_params call failed" not in text and "refused the terrain parameters" not in text


# ---------------------------------------------------------------------------------------------------- ROS 2
class MobilityListener(Ros2Listener):
    """Subscribes to the ROS 2 node's mobility hint and Nav2 speed limit (reliable, transient-local)."""

    def __init__(self) -> None:
        from nav2_msgs.msg import SpeedLimit
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        super().__init__("test_mobility_listener")
        self.hints: list[dict[str, Any]] = []
        self.limits: list[Any] = []
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.subs = [
            self.node.create_subscription(
                String, "/spot/terrain/mobility_hint", lambda m: self.hints.append(json.loads(m.data)), qos
            ),
            self.node.create_subscription(SpeedLimit, "/speed_limit", self.limits.append, qos),
        ]


@pytest.fixture
def mobility_listener(ros_env: dict[str, str]) -> Iterator[MobilityListener]:
    try:
        import nav2_msgs.msg  # noqa: F401
    except ImportError as err:
        pytest.fail(f"nav2_msgs (SpeedLimit) is not built in this venv ({err}); `make ros2` builds it")
    lis = MobilityListener()
    yield lis
    lis.close()


@pytest.mark.ros2
@pytest.mark.parametrize("course", COURSES)
def test_ros2_mobility_hint_and_speed_limit_follow_the_decisions(
    course: str, sim: dict[str, Any], tmp_path: Path, ros_env: dict[str, str], mobility_listener: MobilityListener
) -> None:
    expected = _course_decisions(sim, course)
    bag = write_spot_bag(sim[course], tmp_path / "bag", driver="ros2", namespace="spot", time_offset=OFFSET)
    log = tmp_path / "node.log"
    argv = [str(PROPRIOTERRAIN), "ros2", *_settings_argv(sim), "--namespace", "/spot"]
    with log.open("wb") as fh:
        node = start_process(argv, ros_env, stdout=fh, stderr=subprocess.STDOUT)
    player = None
    lis = mobility_listener
    try:
        lis.spin_until(
            lambda: all(s.get_publisher_count() > 0 for s in lis.subs), 180, "the node's mobility publishers", node
        )
        player = start_ros2_player(bag, ros_env, "--wait", "120", "--rate", str(RATE))
        assert player.stdin is not None
        inputs = [f"/spot/{t}: 1 publisher(s) matched" for t in ("joint_states", "status/feet", "odometry/twist")]
        lis.spin_until(lambda: all(x in log.read_text() for x in inputs), 90, "the node to match the player", node)
        player.stdin.write(b"go\n")
        player.stdin.flush()
        lis.spin_until(lambda: player.poll() is not None, 180, "the bag to play", node)
        assert player.returncode == 0, player.communicate()[0].decode()
        n = len(expected)
        lis.spin_until(lambda: min(len(lis.hints), len(lis.limits)) >= n, 30, f"{n} hints and speed limits", node)
        deadline = time.monotonic() + 1.0
        lis.spin_until(lambda: time.monotonic() > deadline, 5, "anything more", node)
        assert node.poll() is None, "the node died"
    finally:
        if player is not None:
            stop_process(player)
        status = stop_process(node)
    text = log.read_text()
    assert status == 0, text

    assert [h["terrain"] for h in lis.hints] == [d.terrain for d in expected]
    assert [h["time"] for h in lis.hints] == pytest.approx([d.time for d in expected], abs=1e-6)
    for h, d in zip(lis.hints, expected, strict=True):
        assert {k: v for k, v in h.items() if k != "time"} == {
            **{k: v for k, v in d.as_dict().items() if k != "time"},
            "grated_surfaces_code": d.profile.grated_surfaces_code,
            "terrain_params_service": None,
        }
    assert [m.speed_limit for m in lis.limits] == [d.profile.speed_limit for d in expected]
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in lis.limits]
    assert stamps == pytest.approx([d.time for d in expected], abs=1e-6)
    assert not any(m.percentage for m in lis.limits)
