"""Shared by the ROS node tests: a terrain recording with every driver signal, a real model trained on it, a driver
bag with deliberate defects, and what the streaming classifier says about the same data.

The defects (by joint_states index ``k``; each sample is one driver burst: joint_states, feet, odometry, twist):

- every joint_states also carries an arm joint (to be ignored) and, for ROS 2, the ``spot/`` name prefix;
- ``missing_joint``: joint_states without one leg joint the model reads;
- ``nan``: a NaN in a joint value the model reads;
- ``three_feet``: a feet message with three feet (twice, so "logged once per kind" can be checked);
- ``no_feet``: the feet message is missing;
- ``no_twist``: the twist is missing (the node then uses the previous one);
- ``bad_lengths``: joint_states whose velocity array is one short (unusable: the node skips the burst).
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from proprioterrain.features import FeatureSpec
from proprioterrain.gait import GaitWindowing
from proprioterrain.io import save_model
from proprioterrain.model import train
from proprioterrain.schema import DOFS, DRIVER_JOINTS, LEGS, MSGTYPES
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.msgs import typestore_for
from proprioterrain.streaming import UNKNOWN, StreamingClassifier

Driver = Literal["ros1", "ros2"]

RATE = 16.7
STYLE = {"concrete": (0.2, 0.001, 0.9), "grass": (0.7, 0.02, 0.5)}  # noise scale, penetration, friction
ARM_JOINT = "arm_sh0"
DEFECTS = {
    "missing_joint": (14,),
    "nan": (30,),
    "three_feet": (50, 56),
    "no_feet": (64,),
    "no_twist": (76,),
    "bad_lengths": (92,),
}
#: model features: one or two signals of every kind the nodes convert (terrain block: ROS 1 only)
FEATURES = {
    "ros1": FeatureSpec(
        energy=(
            "joint.fl_kn.load",
            "joint.hr_hy.velocity",
            "joint.fr_hx.position",
            "foot.hl.slip_velocity.x",
            "foot.fr.contact_normal.z",
            "body.vel_odom.linear.z",
        ),
        mean=("foot.fl.penetration_mean", "foot.hr.ground_mu_est", "foot.fl.position_rt_body.z"),
    ),
    "ros2": FeatureSpec(
        energy=("joint.fl_kn.load", "joint.hr_hy.velocity", "joint.fr_hx.position", "body.vel_odom.linear.z"),
        mean=("foot.fl.position_rt_body.z", "foot.hr.contact"),
    ),
}
MISSING_JOINT = "front_left_knee"  # the model reads joint.fl_kn.load
NAN_JOINT = "rear_right_hip_y"  # the model reads joint.hr_hy.velocity


def _f32(x: np.ndarray) -> np.ndarray:
    """What survives a float32 message field."""
    return x.astype(np.float32).astype(np.float64)


def terrain_recording(terrains: tuple[str, ...], n_each: int, seed: int, *, terrain_block: bool = True) -> Recording:
    """Every signal the ROS 1 driver topics carry (ROS 2: without the terrain block), terrain-dependent."""
    rng = np.random.default_rng(seed)
    cols: dict[str, list[np.ndarray]] = {}
    labels: list[str] = []

    def add(name: str, values: np.ndarray) -> None:
        cols.setdefault(name, []).append(values)

    for terrain in terrains:
        scale, pen, mu = STYLE[terrain]
        phase = np.arange(n_each) * 2 * np.pi * 2.9 / RATE + rng.uniform(0, 2 * np.pi)
        for leg in LEGS:
            for dof in DOFS:
                j = f"joint.{leg}_{dof}"
                add(f"{j}.position", 0.5 + 0.1 * np.sin(phase) + rng.normal(0, 0.02 * scale, n_each))
                add(f"{j}.velocity", np.cos(phase) + rng.normal(0, scale, n_each))
                add(f"{j}.load", 20 + 5 * np.sin(phase) + rng.normal(0, 3 * scale, n_each))
            f = f"foot.{leg}"
            for axis, base in zip("xyz", (0.3, 0.2, -0.5), strict=True):
                add(f"{f}.position_rt_body.{axis}", base + rng.normal(0, 0.01 * scale, n_each))
            add(f"{f}.contact", np.where(rng.random(n_each) < 0.1 * scale, 2.0, 1.0))
            if terrain_block:
                add(f"{f}.ground_mu_est", _f32(mu + rng.normal(0, 0.02, n_each)))
                add(f"{f}.penetration_mean", _f32(pen + rng.normal(0, 0.002, n_each)))
                add(f"{f}.penetration_std", _f32(pen / 3 + rng.normal(0, 0.001, n_each)))
                for v in ("slip_distance", "slip_velocity"):
                    for axis in "xyz":
                        add(f"{f}.{v}.{axis}", rng.normal(0, 0.01 * scale, n_each))
                for axis, base in zip("xyz", (0.0, 0.0, 1.0), strict=True):
                    add(f"{f}.contact_normal.{axis}", base + rng.normal(0, 0.02 * scale, n_each))
        for kind in ("linear", "angular"):
            for axis in "xyz":
                base = 1.0 if (kind, axis) == ("linear", "x") else 0.0
                add(f"body.vel_odom.{kind}.{axis}", base + rng.normal(0, 0.05 * scale, n_each))
        labels += [terrain] * n_each
    n = n_each * len(terrains)
    time = 100.0 + np.arange(n) / RATE
    signals = {k: np.concatenate(v) for k, v in cols.items()}
    meta = RecordingMeta(source=f"ros-test-{seed}", rate_hz=RATE)
    return Recording.from_arrays(time, signals, labels=np.array(labels), meta=meta)


def trained_model(driver: Driver, path: Path) -> Path:
    """Train the paper's pipeline (window 5) on one recording per terrain and save it; return the file."""
    recs = [terrain_recording((t,), 200, seed=10 + i, terrain_block=driver == "ros1") for i, t in enumerate(STYLE)]
    spec = FEATURES[driver]
    model = train(recs, window=5, n_features=len(spec.names), spec=spec)
    return save_model(model, path)


def trotting(rec: Recording, period: int = 8) -> Recording:
    """``rec`` with a trot's foot contacts (1 made, 2 lost; a cycle of ``period`` samples, the front left foot and
    the hind right down for its first half, the other pair for the second): the touchdowns gait windows need."""
    made = (np.arange(len(rec)) % period) < period // 2
    signals = {n: rec.values[:, i] for i, n in enumerate(rec.names)}
    for leg, pair in (("fl", made), ("hr", made), ("fr", ~made), ("hl", ~made)):
        signals[f"foot.{leg}.contact"] = np.where(pair, 1.0, 2.0)
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)


def trained_gait_model(driver: Driver, path: Path) -> Path:
    """:func:`trained_model` with gait windows (``train --gait 2``: two cycles of the front left foot)."""
    recs = [
        trotting(terrain_recording((t,), 200, seed=10 + i, terrain_block=driver == "ros1")) for i, t in enumerate(STYLE)
    ]
    # the mean contact over whole cycles is the same in every window: not a feature here
    full = FEATURES[driver]
    spec = FeatureSpec(full.energy, tuple(s for s in full.mean if not s.endswith(".contact")), full.other)
    model = train(recs, n_features=len(spec.names), spec=spec, gait=GaitWindowing(cycles=2, max_samples=20))
    return save_model(model, path)


# ---------------------------------------------------------------------------------------------------- bags
def _rewrite(msg: Any, key: str, k: int, prefix: str) -> Any | None:
    """The defective version of message ``key`` of burst ``k`` (None = drop it)."""
    if key == "joints":
        names = [*msg.name, prefix + ARM_JOINT]
        pos, vel, eff = (
            np.append(np.asarray(a, dtype=np.float64), 0.25) for a in (msg.position, msg.velocity, msg.effort)
        )
        if k in DEFECTS["missing_joint"]:
            keep = [i for i, n in enumerate(names) if n != prefix + MISSING_JOINT]
            names, pos, vel, eff = [names[i] for i in keep], pos[keep], vel[keep], eff[keep]
        if k in DEFECTS["nan"]:
            vel[names.index(prefix + NAN_JOINT)] = math.nan
        if k in DEFECTS["bad_lengths"]:
            vel = vel[:-1]
        msg.name, msg.position, msg.velocity, msg.effort = names, pos, vel, eff
        return msg
    if key == "feet":
        if k in DEFECTS["no_feet"]:
            return None
        if k in DEFECTS["three_feet"]:
            msg.states = msg.states[:3]
        return msg
    if key == "twist" and k in DEFECTS["no_twist"]:
        return None
    return msg


def defective_bag(rec: Recording, path: Path, driver: Driver) -> Path:
    """``rec`` as the driver's bag (:func:`write_spot_bag`), then rewritten with :data:`DEFECTS`."""
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Reader as Reader2
    from rosbags.rosbag2 import Writer as Writer2

    ros1 = driver == "ros1"
    clean = path.with_name(path.name + ".clean" + (".bag" if ros1 else ""))
    prefix = "" if ros1 else "spot/"
    write_spot_bag(rec, clean, driver=driver, namespace="spot", joint_prefix=prefix)
    store = typestore_for("terrain" if ros1 else "ros2")
    kinds = {v: k for k, v in MSGTYPES.items()}
    decode = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    encode = store.serialize_ros1 if ros1 else store.serialize_cdr
    reader = Reader1(clean) if ros1 else Reader2(clean)
    writer = Writer1(path) if ros1 else Writer2(path, version=9)
    index = dict.fromkeys(MSGTYPES, -1)
    with reader, writer:
        out = {}
        for conn in reader.connections:
            typename = conn.msgtype if "/msg/" in conn.msgtype else conn.msgtype.replace("/", "/msg/")
            out[conn.id] = (writer.add_connection(conn.topic, typename, typestore=store), typename)
        for conn, stamp, raw in reader.messages():
            wconn, typename = out[conn.id]
            key = kinds[typename]
            index[key] += 1
            msg = _rewrite(decode(raw, typename), key, index[key], prefix)
            if msg is not None:
                writer.write(wconn, stamp, encode(msg, typename))
    return path


# ---------------------------------------------------------------------------------------------------- expected
def _stamp(t: float) -> float:
    """The header stamp the node reads back: ns-rounded, then ``sec + nanosec·1e-9`` as the node computes it."""
    ns = round(t * 1e9)
    return float(ns // 1_000_000_000) + float(ns % 1_000_000_000) * 1e-9


@dataclass(frozen=True)
class Expected:
    """Per joint_states: label and reason; per prediction (not while the window fills): probabilities, cost."""

    labels: list[str]
    reasons: list[str]
    probabilities: list[dict[str, float]]
    costs: list[float]


def expected_samples(rec: Recording) -> Iterator[tuple[float, dict[str, float] | None]]:
    """What the node should hand the classifier per burst (None: the burst is unusable), built from ``rec``."""
    names = list(rec.names)
    twist = [n for n in names if n.startswith("body.")]
    joint_of = {ours: driver for driver, ours in DRIVER_JOINTS.items()}
    for k in range(len(rec.time)):
        if k in DEFECTS["bad_lengths"]:
            yield _stamp(float(rec.time[k])), None
            continue
        row = dict(zip(names, rec.values[k].tolist(), strict=True))
        sample = {n: v for n, v in row.items() if not n.startswith("body.")}
        if k in DEFECTS["no_twist"]:
            prev = dict(zip(names, rec.values[k - 1].tolist(), strict=True))
            sample.update({n: prev[n] for n in twist})
        else:
            sample.update({n: row[n] for n in twist})
        if k in DEFECTS["missing_joint"]:
            sample = {
                n: v
                for n, v in sample.items()
                if not (n.startswith("joint.") and joint_of[n.split(".")[1]] == MISSING_JOINT)
            }
        if k in DEFECTS["nan"]:
            ours = DRIVER_JOINTS[NAN_JOINT]
            sample[f"joint.{ours}.velocity"] = math.nan
        if k in DEFECTS["three_feet"] or k in DEFECTS["no_feet"]:
            sample = {n: v for n, v in sample.items() if not n.startswith("foot.")}
        yield _stamp(float(rec.time[k])), sample


def expected_outputs(rec: Recording, model: Path) -> Expected:
    """Labels and reasons of a fresh streaming classifier fed :func:`expected_samples` (the node's contract:
    one output per joint_states; ``unknown`` with the classifier's status while the window fills)."""
    clf = StreamingClassifier.load(model)
    out = Expected([], [], [], [])
    for t, sample in expected_samples(rec):
        if sample is None:
            out.labels.append(UNKNOWN)
            out.reasons.append("skipped: joint_states has 13 names but 12 velocity values")
            continue
        pred = clf.update(t, sample)
        out.labels.append(UNKNOWN if pred is None else pred.label)
        out.reasons.append(clf.status if pred is None else pred.reason)
        if pred is not None:
            out.probabilities.append(dict(pred.probabilities))
            out.costs.append(pred.cost)
    return out


def filtered_outputs(rec: Recording, model: Path, smoothing: str) -> tuple[list[str], list[tuple[str, list[float]]]]:
    """The classes and the smoothed (label, probabilities in class order) of a streaming classifier with
    ``smoothing`` fed :func:`expected_samples`: what the node publishes on ``terrain/filtered/*``, one per sample
    classified (none while the window fills or for a skipped sample)."""
    twin = StreamingClassifier.load(model, smoothing=smoothing)
    want = []
    for t, sample in expected_samples(rec):
        pred = None if sample is None else twin.update(t, sample)
        if pred is not None and pred.ok:
            want.append((pred.label, [pred.probabilities[c] for c in twin.classes]))
    return list(twin.classes), want


def replay_recording(driver: Driver) -> Recording:
    """The replayed data: concrete → grass → concrete, 40 samples each (7.2 s at the driver's 16.7 Hz)."""
    return terrain_recording(("concrete", "grass", "concrete"), 40, seed=3, terrain_block=driver == "ros1")


#: what the node must have logged once each (substrings of its warnings)
LOGGED_ONCE = (
    "joint_states lacks joints front_left_knee",
    "joint_states carries NaN",
    "feet message with 3 feet",
    "no feet message with the joint_states",
    "no odometry twist with the joint_states",
    "joint_states has 13 names but 12 velocity values",
)


def wait_for(
    done: Callable[[], bool],
    timeout: float,
    *,
    step: Callable[[], object] = lambda: time.sleep(0.02),
    broken: Callable[[], str | None] = lambda: None,
) -> str | None:
    """Run ``step`` until ``done()``: None when it is, else why it stopped waiting (``timeout`` s passed, or what
    ``broken()`` said first: the node exited, ROS shut down). The one wait loop of the ROS tests and their ROS 1
    helper scripts (a listener spinning an executor, a script waiting for its subscriptions to connect)."""
    deadline = time.monotonic() + timeout
    while not done():
        why = broken()
        if why is not None:
            return why
        if time.monotonic() > deadline:
            return f"timed out after {timeout:g} s"
        step()
    return None


def start_ros2_player(bag: Path, env: dict[str, str], *args: str) -> subprocess.Popen[bytes]:
    """``tests/ros2_player.py BAG ARGS`` started and READY (its publishers made; it plays on "go" on stdin)."""
    player = start_process(
        [sys.executable, str(Path(__file__).resolve().parent / "ros2_player.py"), str(bag), *args],
        env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    assert player.stdin is not None and player.stdout is not None
    assert player.stdout.readline().strip() == b"READY", player.communicate()[0].decode()
    return player


def ros1_listen(rospy: Any, subs: Sequence[Any], timeout: float, *, say: str = "READY") -> int:
    """The end of a ROS 1 helper script: wait (``timeout`` s) for every subscription in ``subs`` to connect, say
    ``say`` on stdout, spin until shut down; the script's exit status (3: never connected)."""
    failed = wait_for(
        lambda: all(s.get_num_connections() > 0 for s in subs),
        timeout,
        broken=lambda: "ROS shut down" if rospy.is_shutdown() else None,
    )
    if failed is not None:
        return 3
    print(say, flush=True)
    rospy.spin()
    return 0


class Ros2Listener:
    """A ROS 2 node of its own context in the test process, spun by :meth:`spin_until`; subclasses subscribe."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, done: Any, timeout: float, what: str, node: subprocess.Popen[bytes] | None = None) -> None:
        """Spin until ``done()``; fail the test when ``node`` (the node under test) exits first or on timeout."""

        def exited() -> str | None:
            if node is None or node.poll() is None:
                return None
            return f"the node exited (status {node.returncode})"

        why = wait_for(done, timeout, step=lambda: self.executor.spin_once(timeout_sec=0.02), broken=exited)
        if why is not None:
            import pytest

            pytest.fail(f"{why} while waiting for {what}")

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


_GROUPS: set[int] = set()
"""Process ids of the processes :func:`start_process` started that lead a process group of their own."""


@atexit.register
def _kill_groups() -> None:
    """At the test run's exit, what a test did not stop (out of a session of its own, a Ctrl-C at the terminal or
    a kill of the run's process group no longer reaches it)."""
    for pid in list(_GROUPS):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)


def start_process(argv: Sequence[str], env: Mapping[str, str], **options: Any) -> subprocess.Popen[bytes]:
    """``argv`` started in a session (process group) of its own, for :func:`stop_process` to stop what it started
    too: ``rosbag play`` and ``roscore`` run children (the C++ player; rosmaster and rosout) that a signal to
    the leader alone leaves running, reparented to PID 1, past the test."""
    proc: subprocess.Popen[bytes] = subprocess.Popen(list(argv), env=dict(env), start_new_session=True, **options)
    _GROUPS.add(proc.pid)
    return proc


def run_process(argv: Sequence[str], env: Mapping[str, str], timeout: float) -> subprocess.CompletedProcess[bytes]:
    """``subprocess.run(argv, capture_output=True, timeout=timeout)`` in a group of its own: on a timeout (which
    raises ``TimeoutExpired`` as ``run`` does) the whole group is stopped, not only the leader."""
    proc = start_process(argv, env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        stop_process(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> int:
    """Stop a node, player or master as Ctrl-C would (SIGINT), killing it if it does not exit in ``timeout`` s;
    for one :func:`start_process` started, its whole process group, and what outlived the leader is killed."""
    group = proc.pid in _GROUPS

    def send(sig: signal.Signals) -> None:
        with contextlib.suppress(ProcessLookupError):  # already gone
            if group:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)

    if proc.poll() is None:
        send(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            send(signal.SIGKILL)
            proc.wait()
    if group:
        send(signal.SIGKILL)  # children that outlived their leader
        _GROUPS.discard(proc.pid)
    return proc.returncode


# ---------------------------------------------------------------------------------------------------- terrain map
def steady_speed(rec: Recording) -> Recording:
    """``rec`` walking at exactly 1 m/s: the Bayes filter's distance then does not depend on which twist a
    sample is paired with (a late twist, under load, is replaced by the previous one)."""
    signals = {n: rec.values[:, i] for i, n in enumerate(rec.names)}
    signals |= {"body.vel_odom.linear.x": np.ones(len(rec)), "body.vel_odom.linear.y": np.zeros(len(rec))}
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)


def walking_recording(driver: Driver, speed: float = 1.0) -> Recording:
    """:func:`replay_recording` with an odometry pose: walking along x at ``speed`` from (2, -1), yawed 30°, so
    the map's origin, rotation and cells are all exercised."""
    rec = replay_recording(driver)
    yaw = math.radians(30.0)
    dist = speed * (rec.time - rec.time[0])
    pose = {
        "body.odom.position.x": 2.0 + dist * math.cos(yaw),
        "body.odom.position.y": -1.0 + dist * math.sin(yaw),
        "body.odom.position.z": np.full(len(rec), 0.5),
        "body.odom.orientation.x": np.zeros(len(rec)),
        "body.odom.orientation.y": np.zeros(len(rec)),
        "body.odom.orientation.z": np.full(len(rec), math.sin(yaw / 2)),
        "body.odom.orientation.w": np.full(len(rec), math.cos(yaw / 2)),
    }
    signals = {n: rec.values[:, i] for i, n in enumerate(rec.names)} | pose
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)
