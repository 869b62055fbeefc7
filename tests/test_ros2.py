"""The ROS 2 node with real middleware (rclpy + Fast DDS from the pinned wheels, ``make ros2``).

The node runs as ``proprioterrain ros2`` in its own process, a second process plays a driver bag (written with
``rosbags``, with defects) into the driver's topics with the driver's message types, and this process listens
to what the node publishes. Discovery is awaited (matched subscription/publisher counts), never slept for.
Skips locally when the ROS 2 wheels are not installed; fails instead in CI.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from proprioterrain.signals import Recording
from ros_testing import (
    LOGGED_ONCE,
    Ros2Listener,
    defective_bag,
    expected_outputs,
    filtered_outputs,
    replay_recording,
    start_process,
    start_ros2_player,
    steady_speed,
    stop_process,
    terrain_recording,
    trained_gait_model,
    trained_model,
    trotting,
)

from conftest import IN_CI

pytestmark = [
    pytest.mark.ros2,
    # lark-parser 0.12 (pulled in by the rosidl message modules) imports sre_parse
    pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning"),
]

PROPRIOTERRAIN = Path(sys.executable).with_name("proprioterrain")


def _require_ros2() -> None:
    try:
        import rclpy  # noqa: F401
        import spot_msgs.msg  # noqa: F401
    except ImportError as err:
        if IN_CI:
            pytest.fail(f"CI=true but ROS 2 is not installed in this venv ({err}); `make ros2` installs it")
        pytest.skip(f"ROS 2 wheels not installed in this venv ({err}); `make ros2` installs them")


@pytest.fixture
def ros_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """A DDS domain of this test run's own, on loopback only, for this process and its children."""
    _require_ros2()
    values = {
        "ROS_DOMAIN_ID": str(20 + os.getpid() % 80),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": str(tmp_path / "ros-log"),
    }
    for key, value in values.items():
        monkeypatch.setenv(key, value)
    return {**os.environ, **values}


class Listener(Ros2Listener):
    """Subscribes (reliably) to the node's four output topics in this process."""

    def __init__(self, namespace: str, *, filtered: bool = False) -> None:
        from rclpy.qos import QoSProfile
        from std_msgs.msg import Float32, Float32MultiArray, String

        super().__init__("test_listener")
        self.labels: list[str] = []
        self.reasons: list[str] = []
        self.probabilities: list[Any] = []
        self.costs: list[float] = []
        qos = QoSProfile(depth=200)
        ns = namespace.rstrip("/")
        self.subs = [
            self.node.create_subscription(String, f"{ns}/terrain/label", lambda m: self.labels.append(m.data), qos),
            self.node.create_subscription(String, f"{ns}/terrain/reason", lambda m: self.reasons.append(m.data), qos),
            self.node.create_subscription(
                Float32MultiArray, f"{ns}/terrain/probabilities", self.probabilities.append, qos
            ),
            self.node.create_subscription(Float32, f"{ns}/terrain/cost", lambda m: self.costs.append(m.data), qos),
        ]
        self.filtered_labels: list[str] = []
        self.filtered_probabilities: list[Any] = []
        if filtered:  # the smoothed outputs beside the raw ones
            self.subs += [
                self.node.create_subscription(
                    String, f"{ns}/terrain/filtered/label", lambda m: self.filtered_labels.append(m.data), qos
                ),
                self.node.create_subscription(
                    Float32MultiArray, f"{ns}/terrain/filtered/probabilities", self.filtered_probabilities.append, qos
                ),
            ]


@pytest.fixture
def listener(ros_env: dict[str, str]) -> Iterator[Listener]:
    lis = Listener("/spot")
    yield lis
    lis.close()


def _logged(log: Path, needles: list[str]) -> bool:
    text = log.read_text()
    return all(n in text for n in needles)


def test_node_publishes_the_streaming_classifiers_labels(
    tmp_path: Path, ros_env: dict[str, str], listener: Listener
) -> None:
    model = trained_model("ros2", tmp_path / "model.npz")
    rec = replay_recording("ros2")
    bag = defective_bag(rec, tmp_path / "bag", "ros2")
    expected = expected_outputs(rec, model)
    assert {"concrete", "grass"} <= set(expected.labels)  # the check below is not trivially satisfied

    log = tmp_path / "node.log"
    argv = [str(PROPRIOTERRAIN), "ros2", "--model", str(model), "--namespace", "/spot", "--burst-window", "0.03"]
    with log.open("wb") as fh:
        node = start_process(argv, ros_env, stdout=fh, stderr=subprocess.STDOUT)
    player = None
    try:
        # discovery, awaited from both sides of every topic: node → listener, then player → node
        outputs = [f"/spot/terrain/{x}: 1 subscriber(s) matched" for x in ("label", "reason", "probabilities", "cost")]
        listener.spin_until(
            lambda: all(s.get_publisher_count() > 0 for s in listener.subs) and _logged(log, outputs),
            30,
            "the node and the listener to match",
            node,
        )
        player = start_ros2_player(bag, ros_env)
        assert player.stdin is not None
        inputs = [f"/spot/{t}: 1 publisher(s) matched" for t in ("joint_states", "status/feet", "odometry/twist")]
        listener.spin_until(lambda: _logged(log, inputs), 30, "the node to match the player", node)
        player.stdin.write(b"go\n")
        player.stdin.flush()
        listener.spin_until(lambda: player.poll() is not None, 40, "the bag to play", node)
        assert player.returncode == 0, player.communicate()[0].decode()
        n = len(expected.labels)
        listener.spin_until(lambda: min(len(listener.labels), len(listener.reasons)) >= n, 5, f"{n} labels", node)
        listener.spin_until(lambda: len(listener.costs) >= len(expected.costs), 2, "the costs", node)
        assert node.poll() is None, "the node died"
    finally:
        if player is not None:
            stop_process(player)
        status = stop_process(node)
    text = log.read_text()
    print(text)
    assert status == 0, text

    assert listener.labels == expected.labels
    assert listener.reasons == expected.reasons
    assert listener.costs == pytest.approx(expected.costs)
    assert len(listener.probabilities) == len(expected.probabilities)
    for msg, want in zip(listener.probabilities, expected.probabilities, strict=True):
        (dim,) = msg.layout.dim
        assert dim.label.split(",") == list(want)
        assert dim.size == len(want)
        assert list(msg.data) == pytest.approx(list(want.values()), abs=1e-6)
    for needle in LOGGED_ONCE:
        assert text.count(needle) == 1, f"{needle!r} logged {text.count(needle)} times:\n{text}"


def test_mismatching_model_is_refused_at_start_up(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """A model reading the terrain block, which spot_ros2 does not publish: one line, exit status 2."""
    model = trained_model("ros1", tmp_path / "ros1-model.npz")
    run = subprocess.run(
        [str(PROPRIOTERRAIN), "ros2", "--model", str(model)], env=ros_env, capture_output=True, timeout=60
    )
    lines = run.stderr.decode().strip().splitlines()
    assert run.returncode == 2
    assert len(lines) == 1, lines
    assert "ros1-model.npz" in lines[0] and "lacks signals the model uses" in lines[0]
    assert "foot." in lines[0]
    # the model path is a ROS parameter too: --ros-args overrides the command line's
    run = subprocess.run(
        [str(PROPRIOTERRAIN), "ros2", "--model", str(tmp_path / "absent.npz"), "--ros-args", "-p", f"model:={model}"],
        env=ros_env,
        capture_output=True,
        timeout=60,
    )
    assert run.returncode == 2
    assert "ros1-model.npz" in run.stderr.decode() and "absent" not in run.stderr.decode()


# ---------------------------------------------------------------------------------------------------- driver faults
def _short_bag(tmp_path: Path) -> tuple[Recording, Path]:
    """2.4 s of driver data (concrete then grass, with the defects of ros_testing up to sample 39)."""
    rec = terrain_recording(("concrete", "grass"), 20, seed=3, terrain_block=False)
    return rec, defective_bag(rec, tmp_path / "short-bag", "ros2")


def _start_node(
    tmp_path: Path, model: Path, env: dict[str, str], listener: Listener, *options: str
) -> tuple[Any, Path]:
    log = tmp_path / "node.log"
    argv = [str(PROPRIOTERRAIN), "ros2", "--model", str(model), "--namespace", "/spot", "--burst-window", "0.03"]
    with log.open("wb") as fh:
        node = start_process([*argv, *options], env, stdout=fh, stderr=subprocess.STDOUT)
    topics = ["label", "reason", "probabilities", "cost"]
    topics += ["filtered/label", "filtered/probabilities"] if "--smoothing" in options else []
    outputs = [f"/spot/terrain/{x}: 1 subscriber(s) matched" for x in topics]
    listener.spin_until(
        lambda: all(s.get_publisher_count() > 0 for s in listener.subs) and _logged(log, outputs),
        60,  # a loaded machine: the node starts slowly
        "the node and the listener to match",
        node,
    )
    return node, log


def _play(
    bag: Path, env: dict[str, str], log: Path, listener: Listener, node: Any, *args: str, players: int = 1
) -> None:
    """Play ``bag`` with ``players`` concurrent players (``args``: ros2_player.py options) to the end, once every
    player and the node have matched each other."""
    inputs = [f"/spot/{t}: {players} publisher(s) matched" for t in ("joint_states", "status/feet", "odometry/twist")]
    before = [log.read_text().count(n) for n in inputs]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs += [start_ros2_player(bag, env, *args) for _ in range(players)]

        def matched() -> bool:
            text = log.read_text()
            return all(text.count(n) > b for n, b in zip(inputs, before, strict=True))

        listener.spin_until(matched, 30, "the node to match the players", node)
        for proc in procs:
            assert proc.stdin is not None
            proc.stdin.write(b"go\n")
            proc.stdin.flush()
        listener.spin_until(lambda: all(p.poll() is not None for p in procs), 40, "the bag to play", node)
        for proc in procs:
            assert proc.returncode == 0, proc.communicate()[0].decode()
    finally:
        for proc in procs:
            stop_process(proc)


def _settle(listener: Listener, node: Any, quiet: float = 1.0) -> None:
    """Spin until no label has arrived for ``quiet`` s (the node has handled what was queued)."""
    seen, since = len(listener.labels), time.monotonic()

    def quiet_enough() -> bool:
        nonlocal seen, since
        if len(listener.labels) != seen:
            seen, since = len(listener.labels), time.monotonic()
        return time.monotonic() - since >= quiet

    listener.spin_until(quiet_enough, 20, "the node to go quiet", node)


def _wait_labels(listener: Listener, n: int, node: Any) -> None:
    listener.spin_until(lambda: min(len(listener.labels), len(listener.reasons)) >= n, 5, f"{n} labels", node)


def test_node_publishes_the_filtered_output_beside_the_raw_one(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """--smoothing bayes: the four topics as without it, the filtered label/probabilities those of a streaming
    classifier with the same filter fed the same samples."""
    model = trained_model("ros2", tmp_path / "model.npz")
    rec = steady_speed(_short_bag(tmp_path)[0])
    bag = defective_bag(rec, tmp_path / "steady-bag", "ros2")
    expected = expected_outputs(rec, model)
    classes, want = filtered_outputs(rec, model, "bayes:0.5:0.2")
    listener = Listener("/spot", filtered=True)
    try:
        node, log = _start_node(tmp_path, model, ros_env, listener, "--smoothing", "bayes:0.5:0.2")
        try:
            _play(bag, ros_env, log, listener, node)
            _wait_labels(listener, len(expected.labels), node)
            listener.spin_until(lambda: len(listener.filtered_labels) >= len(want), 5, "filtered labels", node)
        finally:
            status = stop_process(node)
        assert status == 0, log.read_text()
        assert listener.labels == expected.labels and listener.costs == pytest.approx(expected.costs)
        # one filtered output per sample classified (none while the window fills or for a skipped sample)
        assert len(listener.filtered_labels) == len(listener.filtered_probabilities) == len(want) > 10
        assert listener.filtered_labels == [w[0] for w in want]
        for msg, (_, want_p) in zip(listener.filtered_probabilities, want, strict=True):
            assert msg.layout.dim[0].label.split(",") == classes
            assert list(msg.data) == pytest.approx(want_p, abs=1e-6)
        assert "smoothed beside them on /spot/terrain/filtered/label" in log.read_text()
    finally:
        listener.close()


def test_node_with_a_gait_model_publishes_the_streaming_classifiers_labels(
    tmp_path: Path, ros_env: dict[str, str], listener: Listener
) -> None:
    """A gait-window model (``train --gait 2``) on the real middleware: the labels, reasons, costs and
    probabilities of the streaming classifier fed the same (defective) bag, held between touchdowns."""
    model = trained_gait_model("ros2", tmp_path / "gait.npz")
    rec = trotting(replay_recording("ros2"))
    bag = defective_bag(rec, tmp_path / "gait-bag", "ros2")
    expected = expected_outputs(rec, model)
    assert {"concrete", "grass"} <= set(expected.labels)
    node, log = _start_node(tmp_path, model, ros_env, listener)
    try:
        _play(bag, ros_env, log, listener, node)
        _wait_labels(listener, len(expected.labels), node)
        listener.spin_until(lambda: len(listener.costs) >= len(expected.costs), 2, "the costs", node)
    finally:
        status = stop_process(node)
    assert status == 0, log.read_text()
    assert listener.labels == expected.labels and listener.reasons == expected.reasons
    assert listener.costs == pytest.approx(expected.costs)
    assert [list(m.data) for m in listener.probabilities] == [
        pytest.approx(list(p.values()), abs=1e-6) for p in expected.probabilities
    ]


def test_node_survives_a_driver_restart_and_a_bag_played_in_a_loop(
    tmp_path: Path, ros_env: dict[str, str], listener: Listener
) -> None:
    """The bag twice with 1.5 s of silence between: the same stamps again (the clock jumps back). Each play's
    outputs are a fresh classifier's; each fault is said once."""
    model = trained_model("ros2", tmp_path / "model.npz")
    rec, bag = _short_bag(tmp_path)
    expected = expected_outputs(rec, model)
    assert {"concrete", "grass"} <= set(expected.labels)
    node, log = _start_node(tmp_path, model, ros_env, listener)
    try:
        _play(bag, ros_env, log, listener, node, "--repeat", "2", "--pause", "1.5")
        _wait_labels(listener, 2 * len(expected.labels), node)
        assert node.poll() is None, "the node died"
    finally:
        status = stop_process(node)
    text = log.read_text()
    assert status == 0, text
    assert listener.labels == expected.labels * 2
    assert listener.reasons == expected.reasons * 2
    assert text.count("clock jumped back") == 1, text
    assert text.count("of silence (driver restart?)") == 1, text


def _reload(listener: Listener, node: Any) -> tuple[bool, str]:
    from std_srvs.srv import Trigger

    client = listener.node.create_client(Trigger, "/proprioterrain_terrain/reload_model")
    listener.spin_until(client.service_is_ready, 20, "the reload service", node)
    future = client.call_async(Trigger.Request())
    listener.spin_until(future.done, 20, "the reload answer", node)
    response = future.result()
    listener.node.destroy_client(client)
    return bool(response.success), str(response.message)


def test_node_after_a_burst_two_publishers_and_model_reloads(
    tmp_path: Path, ros_env: dict[str, str], listener: Listener
) -> None:
    """A burst (the whole bag at once), two publishers on each topic, a bad model file refused by
    ``~/reload_model`` while the old model keeps running, a good one loaded by the service and by SIGHUP: after
    each, one normal play of the bag gives a fresh classifier's outputs."""
    model = trained_model("ros2", tmp_path / "model.npz")
    live = tmp_path / "live.npz"
    shutil.copyfile(model, live)
    rec, bag = _short_bag(tmp_path)
    expected = expected_outputs(rec, model)
    n = len(expected.labels)
    node, log = _start_node(tmp_path, live, ros_env, listener)
    try:
        # a thousand queued messages at once (250 bursts), then (after the silence of starting a player) the
        # short bag at its pace: the clock jumps back
        burst = terrain_recording(("concrete", "grass"), 125, seed=4, terrain_block=False)
        _play(defective_bag(burst, tmp_path / "burst-bag", "ros2"), ros_env, log, listener, node, "--burst")
        listener.spin_until(lambda: "burst of queued joint_states" in log.read_text(), 5, "the burst to be said", node)
        _settle(listener, node)
        mark = len(listener.labels)
        _play(bag, ros_env, log, listener, node)
        _wait_labels(listener, mark + n, node)
        assert listener.labels[mark:] == expected.labels
        # two drivers publish the same bursts
        _play(bag, ros_env, log, listener, node, players=2)
        assert "/spot/joint_states has 2 publishers" in log.read_text()
        _settle(listener, node)
        # a bad file is refused and the old model keeps running
        live.write_bytes(b"not a model")
        ok, message = _reload(listener, node)
        assert not ok and "refused the new model" in message and "the old model keeps running" in message
        mark = len(listener.labels)
        _play(bag, ros_env, log, listener, node)
        _wait_labels(listener, mark + n, node)
        assert listener.labels[mark:] == expected.labels
        # another model (window 7): loaded by the service, then by SIGHUP
        other = _window_7_model(tmp_path / "other.npz")
        tmp = live.with_name("live.new")
        shutil.copyfile(other, tmp)
        os.replace(tmp, live)
        ok, message = _reload(listener, node)
        assert ok and message.startswith(f"loaded the model {live}"), message
        node.send_signal(signal.SIGHUP)
        listener.spin_until(lambda: "(SIGHUP;" in log.read_text(), 10, "the SIGHUP reload", node)
        fresh = expected_outputs(rec, other)
        mark = len(listener.labels)
        _play(bag, ros_env, log, listener, node)
        _wait_labels(listener, mark + n, node)
        assert listener.labels[mark:] == fresh.labels and listener.reasons[mark:] == fresh.reasons
        assert node.poll() is None, "the node died"
    finally:
        status = stop_process(node)
    text = log.read_text()
    assert status == 0, text
    for topic in ("joint_states", "status/feet", "odometry/twist"):
        assert text.count(f"/spot/{topic} has 2 publishers") == 1, text
    assert text.count("burst of queued joint_states") == 1, text
    assert text.count("refused the new model") >= 1  # by the service, and maybe first by the file watch


def _window_7_model(path: Path) -> Path:
    from proprioterrain.io import save_model
    from proprioterrain.model import train
    from ros_testing import FEATURES, STYLE

    recs = [terrain_recording((t,), 200, seed=10 + i, terrain_block=False) for i, t in enumerate(STYLE)]
    spec = FEATURES["ros2"]
    return save_model(train(recs, window=7, n_features=len(spec.names), spec=spec), path)


# ---------------------------------------------------------------------------------------------------- terrain map
def test_node_publishes_the_terrain_map_as_cost_and_class_occupancy_grids(
    tmp_path: Path, ros_env: dict[str, str], listener: Listener
) -> None:
    """A walk (odometry pose along a 30° heading) through the node: both nav_msgs/OccupancyGrid topics arrive with
    the configured grid, the odometry frame, and the cells of the offline map of the same recording."""
    import numpy as np
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from proprioterrain.replay import map_timeline, replay
    from proprioterrain.spot.bags import write_spot_bag
    from proprioterrain.streaming import StreamingClassifier
    from ros_testing import walking_recording

    model = trained_model("ros2", tmp_path / "model.npz")
    rec = walking_recording("ros2")
    bag = write_spot_bag(rec, tmp_path / "walk", driver="ros2", namespace="spot")
    grids: dict[str, list[Any]] = {"cost": [], "class": []}
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    map_subs = [
        listener.node.create_subscription(OccupancyGrid, f"/spot/terrain/map/{k}", grids[k].append, qos) for k in grids
    ]
    log = tmp_path / "node.log"
    argv = [str(PROPRIOTERRAIN), "ros2", "--model", str(model), "--namespace", "/spot", "--burst-window", "0.03",
            "--map-resolution", "0.5", "--map-extent", "20", "--map-rate", "5"]  # fmt: skip
    with log.open("wb") as fh:
        node = start_process(argv, ros_env, stdout=fh, stderr=subprocess.STDOUT)
    last = float(rec.time[-1])

    def stamp(msg: Any) -> float:
        return float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9

    try:
        outputs = [f"/spot/terrain/{x}: 1 subscriber(s) matched" for x in ("label", "reason", "probabilities", "cost")]
        listener.spin_until(
            lambda: all(s.get_publisher_count() > 0 for s in [*listener.subs, *map_subs]) and _logged(log, outputs),
            120,  # a loaded machine: the node starts slowly
            "the node and the listener to match",
            node,
        )
        _play(bag, ros_env, log, listener, node, "--odometry")
        # the last window fused is stamped with the last sample; allow a few lost best-effort samples at the end
        listener.spin_until(
            lambda: all(g and stamp(g[-1]) >= last - 0.5 for g in grids.values()), 20, "the final grids", node
        )
    finally:
        status = stop_process(node, timeout=30.0)  # a loaded machine shuts down slowly
    assert status == 0, log.read_text()
    assert "terrain map: 0.5 m cells, 20 m; pose from /spot/odometry" in log.read_text()

    cost, klass = grids["cost"][-1], grids["class"][-1]
    clf = StreamingClassifier.load(model)
    offline = map_timeline(replay(clf, rec), rec, clf, resolution=0.5, width=20.0, height=20.0)[0].layers()
    for msg in (cost, klass):
        assert msg.header.frame_id == "odom"
        assert msg.info.resolution == pytest.approx(0.5)
        assert (msg.info.width, msg.info.height) == (40, 40)
        # centred on the start: the first mapped sample (its odometry may come a sample late over DDS)
        assert (msg.info.origin.position.x, msg.info.origin.position.y) == pytest.approx(offline.origin, abs=0.1)
        assert msg.info.origin.orientation.w == 1.0
    cost_cells = np.array(cost.data, dtype=np.int16).reshape(40, 40)
    class_cells = np.array(klass.data, dtype=np.int16).reshape(40, 40)
    visited = cost_cells >= 0
    assert np.array_equal(visited, class_cells >= 0)
    assert visited.sum() >= 10  # ~7 s at 1 m/s on 0.5 m cells
    # the node's map is the offline map of the same samples (a lost best-effort sample may change a cell or two)
    same = np.mean(class_cells[offline.visited] == offline.class_layer[offline.visited])
    assert same >= 0.9 and abs(int(visited.sum()) - int(offline.visited.sum())) <= 2
    assert set(np.unique(class_cells[visited]).tolist()) == {0, 1}  # concrete and grass both mapped
    # the cost is the expected cost of the classes (concrete 0.2, grass 0.4 by default), 0-100
    assert cost_cells[visited].min() >= 20 and cost_cells[visited].max() <= 40
