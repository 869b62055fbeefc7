"""The ROS 1 node with real middleware: Debian's ``roscore`` on a free port, ``proprioterrain ros1`` (which
re-executes itself under the ROS 1 venv, ``make ros1``), a listener, and Debian's ``rosbag play`` of a driver bag
written with ``rosbags`` (with defects). Skips locally when Debian's ROS 1 or the ROS 1 venv is missing; fails
instead in CI.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from proprioterrain.signals import Recording
from proprioterrain.spot.ros.ros1_node import find_ros1_python, ros1_environment
from ros_testing import (
    LOGGED_ONCE,
    defective_bag,
    expected_outputs,
    filtered_outputs,
    replay_recording,
    run_process,
    start_process,
    steady_speed,
    stop_process,
    terrain_recording,
    trained_model,
)

from conftest import IN_CI

pytestmark = pytest.mark.ros1

HERE = Path(__file__).resolve().parent
PROPRIOTERRAIN = Path(sys.executable).with_name("proprioterrain")
TOPICS = ("/joint_states", "/spot/status/feet", "/spot/odometry/twist")


def _ros1_python() -> Path:
    python = find_ros1_python()
    missing = [tool for tool in ("roscore", "rosbag") if shutil.which(tool) is None]
    if python is None or missing:
        what = f"Debian ROS 1 tools {missing}" if missing else "the ROS 1 venv .venv-ros1"
        how = "sudo tools/setup_ros1.sh system && make ros1"
        if IN_CI:
            pytest.fail(f"CI=true but {what} is missing ({how})")
        pytest.skip(f"{what} is missing ({how})")
    return python


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(done: Callable[[], bool], timeout: float, what: str, *procs: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        for proc in procs:
            if proc.poll() is not None:
                pytest.fail(f"{proc.args!r} exited (status {proc.returncode}) while waiting for {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


@pytest.fixture
def roscore(tmp_path: Path) -> Iterator[dict[str, str]]:
    """A real master on a free loopback port; yields the environment that points at it."""
    _ros1_python()
    port = _free_port()
    uri = f"http://127.0.0.1:{port}"
    env = ros1_environment(os.environ)
    env.update(ROS_MASTER_URI=uri, ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp_path / "ros"), PYTHONUNBUFFERED="1")
    with (tmp_path / "roscore.log").open("wb") as fh:
        core = start_process(["roscore", "-p", str(port)], env, stdout=fh, stderr=subprocess.STDOUT)

    def master_up() -> bool:
        try:
            xmlrpc.client.ServerProxy(uri).getSystemState("/test")
        except OSError:
            return False
        return True

    try:
        _wait(master_up, 20, "roscore", core)
        yield env
    finally:
        stop_process(core)


def _messages(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {
        "label": [], "reason": [], "cost": [], "probabilities": [], "filtered_label": [], "filtered_probabilities": [],
    }  # fmt: skip
    if path.exists():
        for line in path.read_text().splitlines():
            if line.endswith("}"):
                rec = json.loads(line)
                out[rec["topic"]].append(rec["value"])
    return out


def test_node_publishes_the_streaming_classifiers_labels(tmp_path: Path, roscore: dict[str, str]) -> None:
    python = _ros1_python()
    model = trained_model("ros1", tmp_path / "model.npz")
    rec = replay_recording("ros1")
    bag = defective_bag(rec, tmp_path / "spot.bag", "ros1")
    expected = expected_outputs(rec, model)
    assert {"concrete", "grass"} <= set(expected.labels)  # the check below is not trivially satisfied

    log, heard = tmp_path / "node.log", tmp_path / "heard.jsonl"
    argv = [str(PROPRIOTERRAIN), "ros1", "--model", str(model), "--burst-window", "0.03"]
    with log.open("wb") as fh:
        node = start_process(argv, roscore, stdout=fh, stderr=subprocess.STDOUT)
    listener = start_process(
        [str(python), str(HERE / "ros1_listener.py"), str(heard), "/spot"], roscore, stdout=subprocess.PIPE
    )
    try:
        assert listener.stdout is not None
        assert listener.stdout.readline().strip() == b"READY", "the listener never connected to the node"
        # --wait-for-subscribers: play starts once the node is connected to every played topic
        play = run_process(
            ["rosbag", "play", "-q", "--wait-for-subscribers", str(bag), "--topics", *TOPICS], roscore, timeout=40
        )
        assert play.returncode == 0, play.stderr.decode()
        n = len(expected.labels)

        def all_heard() -> bool:
            got = _messages(heard)
            return min(len(got["label"]), len(got["reason"])) >= n and len(got["cost"]) >= len(expected.costs)

        _wait(all_heard, 5, f"{n} labels", node, listener)
        assert node.poll() is None, "the node died"
    finally:
        stop_process(listener)
        status = stop_process(node)
    text = log.read_text()
    assert status == 0, text

    got = _messages(heard)
    assert got["label"] == expected.labels
    assert got["reason"] == expected.reasons
    assert got["cost"] == pytest.approx(expected.costs)
    assert len(got["probabilities"]) == len(expected.probabilities)
    for msg, want in zip(got["probabilities"], expected.probabilities, strict=True):
        assert msg["labels"] == [",".join(want)]
        assert msg["data"] == pytest.approx(list(want.values()), abs=1e-6)
    for needle in LOGGED_ONCE:
        assert text.count(needle) == 1, f"{needle!r} logged {text.count(needle)} times:\n{text}"


def test_mismatching_model_is_refused_at_start_up(tmp_path: Path) -> None:
    """A model reading joint accelerations (SDK only; no driver publishes them): one line, exit status 2.

    Refused before the node contacts a master (none runs here)."""
    _ros1_python()
    from proprioterrain.features import FeatureSpec
    from proprioterrain.io import save_model
    from proprioterrain.model import train
    from ros_testing import terrain_recording

    recs = [terrain_recording((t,), 120, seed=i) for i, t in enumerate(("concrete", "grass"))]
    sdk = [  # as if from the SDK: with joint accelerations (here the velocity's values, terrain-dependent too)
        type(r).from_arrays(
            r.time,
            {
                "joint.fl_kn.load": r.signal("joint.fl_kn.load"),
                "joint.fl_kn.acceleration": r.signal("joint.fl_kn.velocity"),
            },
            labels=r.labels,
            meta=r.meta,
        )
        for r in recs
    ]
    spec = FeatureSpec(energy=("joint.fl_kn.load", "joint.fl_kn.acceleration"))
    model = save_model(train(sdk, window=5, n_features=2, spec=spec), tmp_path / "sdk-model.npz")
    run = subprocess.run(
        [str(PROPRIOTERRAIN), "ros1", "--model", str(model)],
        env={**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{_free_port()}"},
        capture_output=True,
        timeout=60,
    )
    lines = run.stderr.decode().strip().splitlines()
    assert run.returncode == 2, run.stderr.decode()
    assert len(lines) == 1, lines
    assert "sdk-model.npz" in lines[0] and "joint.fl_kn.acceleration" in lines[0]


_DECODE = """
import json, sys
from types import SimpleNamespace
from proprioterrain.spot.ros.common import BadMessageError, foot_signals
from proprioterrain.spot.ros.ros1_node import decode_feet, feet_classes
classes = feet_classes()
for line in sys.stdin:
    md5, hexdata = line.split()
    header = {"md5sum": md5, "type": "spot_msgs/FootStateArray"}
    raw = SimpleNamespace(_buff=bytes.fromhex(hexdata), _connection_header=header)
    try:
        print(json.dumps(foot_signals(decode_feet(raw, classes))[0]))
    except BadMessageError as err:
        print(json.dumps(str(err)))
"""


def test_both_spot_ros_feet_layouts_decode_and_others_are_refused() -> None:
    """genpy classes built at run time from the shipped definitions decode what rosbags serializes, by MD5."""
    python = _ros1_python()
    from proprioterrain.spot.msgs import typestore_for
    from proprioterrain.spot.ros.interfaces import ros1_definition

    lines = []
    for layout in ("terrain", "legacy"):
        T = typestore_for(layout).types
        point = T["geometry_msgs/msg/Point"]
        states = []
        for i in range(4):
            fields: dict[str, Any] = {"foot_position_rt_body": point(x=float(i), y=0.5, z=-0.5), "contact": 1}
            if layout == "terrain":
                v = T["geometry_msgs/msg/Vector3"]
                fields["terrain"] = T["spot_msgs/msg/TerrainState"](
                    ground_mu_est=0.25 * i,
                    frame_name="odom",
                    foot_slip_distance_rt_frame=v(x=0.0, y=0.0, z=0.0),
                    foot_slip_velocity_rt_frame=v(x=0.0, y=0.0, z=0.0),
                    ground_contact_normal_rt_frame=v(x=0.0, y=0.0, z=1.0),
                    visual_surface_ground_penetration_mean=0.5,
                    visual_surface_ground_penetration_std=0.125,
                )
            states.append(T["spot_msgs/msg/FootState"](**fields))
        msg = T["spot_msgs/msg/FootStateArray"](states=states)
        data = bytes(typestore_for(layout).serialize_ros1(msg, "spot_msgs/msg/FootStateArray"))
        lines.append(f"{ros1_definition('spot_msgs/FootStateArray', layout)[1]} {data.hex()}")
    lines.append(f"{'0' * 32} {data.hex()}")
    run = subprocess.run(
        [str(python), "-c", _DECODE],
        input="\n".join(lines) + "\n",
        env=ros1_environment(os.environ),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr
    terrain, legacy, unknown = (json.loads(line) for line in run.stdout.splitlines())
    assert (
        len(terrain) == 64 and terrain["foot.hr.ground_mu_est"] == 0.75 and terrain["foot.hl.position_rt_body.x"] == 2.0
    )
    assert terrain["foot.fl.penetration_std"] == 0.125 and terrain["foot.fr.contact_normal.z"] == 1.0
    assert len(legacy) == 16 and legacy["foot.hr.position_rt_body.x"] == 3.0 and "foot.fl.ground_mu_est" not in legacy
    assert "not a known spot_msgs/FootStateArray layout" in unknown


# ---------------------------------------------------------------------------------------------------- driver faults
def _short_bag(tmp_path: Path, name: str = "short.bag", n_each: int = 20) -> tuple[Recording, Path]:
    """``2 n_each`` samples of driver data (concrete then grass, with the defects of ros_testing that fall in)."""
    rec = terrain_recording(("concrete", "grass"), n_each, seed=3 if n_each == 20 else 4)
    return rec, defective_bag(rec, tmp_path / name, "ros1")


class _Run:
    """The node and a listener on a running master; ``labels``/``reasons`` heard so far."""

    def __init__(self, tmp_path: Path, model: Path, env: dict[str, str], *options: str) -> None:
        self.python = _ros1_python()
        self.env = env
        self.log, self.heard = tmp_path / "node.log", tmp_path / "heard.jsonl"
        argv = [str(PROPRIOTERRAIN), "ros1", "--model", str(model), "--burst-window", "0.03", *options]
        with self.log.open("wb") as fh:
            self.node = start_process(argv, env, stdout=fh, stderr=subprocess.STDOUT)
        filtered = ["filtered"] if "--smoothing" in options else []
        try:
            self.listener = start_process(
                [str(self.python), str(HERE / "ros1_listener.py"), str(self.heard), "/spot", *filtered],
                env,
                stdout=subprocess.PIPE,
            )
            assert self.listener.stdout is not None
            ready = self.listener.stdout.readline().strip() == b"READY"
            assert ready, "the listener never connected to the node"
        except BaseException:  # the test never gets a _Run to stop: nothing may outlive it
            if hasattr(self, "listener"):
                stop_process(self.listener)
            stop_process(self.node)
            raise

    def heard_(self, key: str) -> list[Any]:
        return _messages(self.heard)[key]

    def play(self, bag: Path, *options: str, players: int = 1) -> None:
        argv = ["rosbag", "play", "-q", "--wait-for-subscribers", *options, str(bag), "--topics", *TOPICS]
        procs: list[subprocess.Popen[bytes]] = []
        try:
            procs += [start_process(argv, self.env, stderr=subprocess.PIPE) for _ in range(players)]
            for proc in procs:
                _, err = proc.communicate(timeout=60)
                assert proc.returncode == 0, err.decode()
        finally:
            for proc in procs:
                stop_process(proc)

    def wait_labels(self, n: int) -> None:
        _wait(lambda: min(len(self.heard_("label")), len(self.heard_("reason"))) >= n, 5, f"{n} labels", self.node)

    def reload(self) -> tuple[bool, str]:
        script = (
            "import json, rospy; from std_srvs.srv import Trigger; "
            "rospy.wait_for_service('/proprioterrain_terrain/reload_model', 20); "
            "r = rospy.ServiceProxy('/proprioterrain_terrain/reload_model', Trigger)(); "
            "print(json.dumps([r.success, r.message]))"
        )
        run = run_process([str(self.python), "-c", script], self.env, timeout=60)
        assert run.returncode == 0, run.stderr.decode()
        ok, message = json.loads(run.stdout)
        return bool(ok), str(message)

    def stop(self) -> str:
        stop_process(self.listener)
        status = stop_process(self.node)
        text = self.log.read_text()
        assert status == 0, text
        return text


def test_node_survives_a_driver_restart_and_a_bag_played_in_a_loop(tmp_path: Path, roscore: dict[str, str]) -> None:
    """The bag twice, the second play ~1.5 s after the first (the same stamps again: the clock jumps back). Each
    play's outputs are a fresh classifier's; each fault is said once."""
    model = trained_model("ros1", tmp_path / "model.npz")
    rec, bag = _short_bag(tmp_path)
    expected = expected_outputs(rec, model)
    assert {"concrete", "grass"} <= set(expected.labels)
    run = _Run(tmp_path, model, roscore)
    try:
        run.play(bag)
        time.sleep(1.5)  # the driver is down
        run.play(bag)
        run.wait_labels(2 * len(expected.labels))
        assert run.node.poll() is None, "the node died"
    finally:
        text = run.stop()
    assert run.heard_("label") == expected.labels * 2
    assert run.heard_("reason") == expected.reasons * 2
    assert text.count("clock jumped back") == 1, text
    assert text.count("of silence (driver restart?)") == 1, text


def test_node_publishes_the_filtered_output_beside_the_raw_one(tmp_path: Path, roscore: dict[str, str]) -> None:
    """--smoothing bayes: the four topics as without it; the filtered label/probabilities those of a streaming
    classifier with the same filter fed the same samples, one per sample classified."""
    model = trained_model("ros1", tmp_path / "model.npz")
    rec = steady_speed(_short_bag(tmp_path)[0])
    bag = defective_bag(rec, tmp_path / "steady.bag", "ros1")
    expected = expected_outputs(rec, model)
    classes, want = filtered_outputs(rec, model, "bayes:0.5:0.2")
    run = _Run(tmp_path, model, roscore, "--smoothing", "bayes:0.5:0.2")
    try:
        run.play(bag)
        run.wait_labels(len(expected.labels))
        _wait(lambda: len(run.heard_("filtered_probabilities")) >= len(want), 20, "filtered outputs", run.node)
    finally:
        text = run.stop()
    assert run.heard_("label") == expected.labels and run.heard_("cost") == pytest.approx(expected.costs)
    assert run.heard_("filtered_label") == [w[0] for w in want] and len(want) > 10
    for msg, (_, want_p) in zip(run.heard_("filtered_probabilities"), want, strict=True):
        assert msg["labels"] == [",".join(classes)]
        assert msg["data"] == pytest.approx(want_p, abs=1e-6)
    assert "smoothed beside them on /spot/terrain/filtered/label" in text


def test_node_after_a_burst_two_publishers_and_model_reloads(tmp_path: Path, roscore: dict[str, str]) -> None:
    """A thousand queued messages at once, two publishers on each topic, a bad model file refused by
    ``~reload_model`` while the old model keeps running, a good one loaded by the service and by SIGHUP: after
    each, one normal play of the bag gives a fresh classifier's outputs."""
    model = trained_model("ros1", tmp_path / "model.npz")
    live = tmp_path / "live.npz"
    shutil.copyfile(model, live)
    rec, bag = _short_bag(tmp_path)
    _, burst = _short_bag(tmp_path, "burst.bag", 125)  # 250 bursts, 1000 messages
    expected = expected_outputs(rec, model)
    n = len(expected.labels)
    run = _Run(tmp_path, live, roscore)
    try:
        run.play(burst, "--immediate")
        _wait(lambda: "burst of queued joint_states" in run.log.read_text(), 5, "the burst to be said", run.node)
        time.sleep(1.2)  # the queue's last messages are handled
        mark = len(run.heard_("label"))
        run.play(bag)
        run.wait_labels(mark + n)
        assert run.heard_("label")[mark:] == expected.labels
        run.play(bag, players=2)
        _wait(lambda: "/joint_states has 2 publishers" in run.log.read_text(), 5, "two publishers said", run.node)
        live.write_bytes(b"not a model")
        ok, message = run.reload()
        assert not ok and "refused the new model" in message and "the old model keeps running" in message
        time.sleep(1.2)
        mark = len(run.heard_("label"))
        run.play(bag)
        run.wait_labels(mark + n)
        assert run.heard_("label")[mark:] == expected.labels
        other = _window_7_model(tmp_path / "other.npz")
        tmp = live.with_name("live.new")
        shutil.copyfile(other, tmp)
        os.replace(tmp, live)
        ok, message = run.reload()
        assert ok and message.startswith(f"loaded the model {live}"), message
        run.node.send_signal(signal.SIGHUP)
        _wait(lambda: "(SIGHUP;" in run.log.read_text(), 10, "the SIGHUP reload", run.node)
        fresh = expected_outputs(rec, other)
        time.sleep(1.2)
        mark = len(run.heard_("label"))
        run.play(bag)
        run.wait_labels(mark + n)
        assert run.heard_("label")[mark:] == fresh.labels and run.heard_("reason")[mark:] == fresh.reasons
        assert run.node.poll() is None, "the node died"
    finally:
        text = run.stop()
    for topic in TOPICS:
        assert text.count(f"{topic} has 2 publishers") == 1, text
    assert text.count("burst of queued joint_states") == 1, text


def _window_7_model(path: Path) -> Path:
    from proprioterrain.io import save_model
    from proprioterrain.model import train
    from ros_testing import FEATURES, STYLE

    recs = [terrain_recording((t,), 200, seed=10 + i) for i, t in enumerate(STYLE)]
    spec = FEATURES["ros1"]
    return save_model(train(recs, window=7, n_features=len(spec.names), spec=spec), path)


# ---------------------------------------------------------------------------------------------------- terrain map
def test_node_publishes_the_terrain_map_as_cost_and_class_occupancy_grids(
    tmp_path: Path, roscore: dict[str, str]
) -> None:
    """A walk (odometry pose along a 30° heading) played by Debian's rosbag with the odometry: both latched
    nav_msgs/OccupancyGrid topics carry the configured grid, the odometry frame and the offline map's cells."""
    import numpy as np

    from proprioterrain.replay import map_timeline, replay
    from proprioterrain.spot.bags import write_spot_bag
    from proprioterrain.streaming import StreamingClassifier
    from ros_testing import walking_recording

    python = _ros1_python()
    model = trained_model("ros1", tmp_path / "model.npz")
    rec = walking_recording("ros1")
    bag = write_spot_bag(rec, tmp_path / "walk.bag", driver="ros1")
    log, heard = tmp_path / "node.log", tmp_path / "grids.jsonl"
    argv = [str(PROPRIOTERRAIN), "ros1", "--model", str(model), "--burst-window", "0.03",
            "--map-resolution", "0.5", "--map-extent", "20", "--map-rate", "5"]  # fmt: skip
    with log.open("wb") as fh:
        node = start_process(argv, roscore, stdout=fh, stderr=subprocess.STDOUT)
    listener = start_process(
        [str(python), str(HERE / "ros1_map_listener.py"), str(heard), "/spot"], roscore, stdout=subprocess.PIPE
    )
    last = float(rec.time[-1])

    def grids() -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {"cost": [], "class": []}
        if heard.exists():
            for line in heard.read_text().splitlines():
                if line.endswith("}"):
                    msg = json.loads(line)
                    out[msg["topic"]].append(msg["value"])
        return out

    try:
        assert listener.stdout is not None
        assert listener.stdout.readline().strip() == b"READY", "the map listener never connected to the node"
        play = run_process(
            ["rosbag", "play", "-q", "--wait-for-subscribers", str(bag), "--topics", *TOPICS, "/spot/odometry"],
            roscore,
            timeout=60,
        )
        assert play.returncode == 0, play.stderr.decode()
        _wait(lambda: all(g and g[-1]["stamp"] >= last - 1e-3 for g in grids().values()), 20, "the final grids",
              node, listener)  # fmt: skip
    finally:
        stop_process(listener)
        status = stop_process(node, timeout=30.0)  # a loaded machine shuts down slowly
    text = log.read_text()
    assert status == 0, text
    assert "terrain map: 0.5 m cells, 20 m; pose from /spot/odometry" in text

    clf = StreamingClassifier.load(model)
    offline = map_timeline(replay(clf, rec), rec, clf, resolution=0.5, width=20.0, height=20.0)[0].layers()
    got = grids()
    cost, klass = got["cost"][-1], got["class"][-1]
    for msg in (cost, klass):
        assert msg["frame"] == "odom" and msg["resolution"] == pytest.approx(0.5)
        assert (msg["width"], msg["height"]) == (40, 40)
        assert msg["origin"] == pytest.approx([*offline.origin, 1.0], abs=0.1)  # the start, give or take a sample
    class_cells = np.array(klass["data"]).reshape(40, 40)
    cost_cells = np.array(cost["data"]).reshape(40, 40)
    visited = cost_cells >= 0
    assert np.array_equal(visited, class_cells >= 0) and offline.visited.sum() >= 10
    # the offline map of the same samples; the odometry travels on its own connection, so a sample may take the
    # previous pose (6 cm back) and move feet across cell borders: a few of the ~25 cells may differ
    assert np.mean(class_cells[offline.visited] == offline.class_layer[offline.visited]) >= 0.8
    assert abs(int(visited.sum()) - int(offline.visited.sum())) <= 3
    assert cost_cells[visited].min() >= 20 and cost_cells[visited].max() <= 40  # concrete 0.2 … grass 0.4
    assert {"concrete", "grass"} <= {offline.classes[k] for k in offline.class_layer[offline.visited]}
