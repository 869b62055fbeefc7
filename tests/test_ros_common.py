"""The ROS nodes' shared logic without middleware: topics, message → sample conversion, burst pairing, problems.

Messages are ``rosbags`` message objects (the same attribute layout as rospy's and rclpy's); the last test
replays a real driver bag through :class:`NodeCore` and the real streaming classifier.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import pytest

from proprioterrain.cli import _ros_node_config, build_parser
from proprioterrain.errors import ModelError
from proprioterrain.spot.msgs import FOOT_STATE_ARRAY, FOOT_STATE_ROS2, typestore_for
from proprioterrain.spot.ros.common import (
    UNKNOWN,
    BadMessageError,
    NodeConfig,
    NodeCore,
    Problem,
    available_signals,
    check_model,
    foot_signals,
    joint_signals,
    twist_signals,
)
from proprioterrain.spot.ros.interfaces import ros1_definition, ros2_msg_files
from ros_testing import (
    DEFECTS,
    defective_bag,
    expected_outputs,
    expected_samples,
    replay_recording,
    start_process,
    stop_process,
    trained_gait_model,
    trained_model,
    trotting,
)

T = typestore_for("terrain").types
T2 = typestore_for("ros2").types
DRIVER_NAMES = [
    f"{side}_{part}"
    for side in ("front_left", "front_right", "rear_left", "rear_right")
    for part in ("hip_x", "hip_y", "knee")
]


def _header(t: float = 12.5, frame: str = "") -> Any:
    return T["std_msgs/msg/Header"](
        seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t % 1) * 1e9)), frame_id=frame
    )


def joints(t: float = 12.5, names: Sequence[str] = DRIVER_NAMES, *, n: int | None = None, effort: bool = True) -> Any:
    k = len(names) if n is None else n
    return T["sensor_msgs/msg/JointState"](
        header=_header(t),
        name=list(names),
        position=np.arange(k, dtype=np.float64),
        velocity=np.arange(k, dtype=np.float64) + 100,
        effort=np.arange(k, dtype=np.float64) + 200 if effort else np.zeros(0),
    )


def vec(x: float, y: float, z: float, kind: str = "Vector3") -> Any:
    return T[f"geometry_msgs/msg/{kind}"](x=x, y=y, z=z)


def feet(n: int = 4, *, terrain: bool = True) -> Any:
    states = []
    for i in range(n):
        fields: dict[str, Any] = {"foot_position_rt_body": vec(i, i + 0.5, -0.5, "Point"), "contact": 1 + i % 2}
        if terrain:
            fields["terrain"] = T["spot_msgs/msg/TerrainState"](
                ground_mu_est=0.5 + i,
                frame_name="odom",
                foot_slip_distance_rt_frame=vec(0.01 * i, 0, 0),
                foot_slip_velocity_rt_frame=vec(0, 0.02 * i, 0),
                ground_contact_normal_rt_frame=vec(0, 0, 1),
                visual_surface_ground_penetration_mean=0.25 * i,
                visual_surface_ground_penetration_std=0.125,
            )
            states.append(T["spot_msgs/msg/FootState"](**fields))
        else:
            states.append(T2["spot_msgs/msg/FootState"](**fields))
    return (T if terrain else T2)["spot_msgs/msg/FootStateArray"](states=states)


def twist(frame: str = "odom", vx: float = 1.0) -> Any:
    cov = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(vx, 0.1, 0.2), angular=vec(0.3, 0.4, 0.5)),
        covariance=np.zeros(36),
    )
    return T["geometry_msgs/msg/TwistWithCovarianceStamped"](header=_header(frame=frame), twist=cov)


# ---------------------------------------------------------------------------------------------------- topics
def test_topic_defaults_follow_the_drivers() -> None:
    ros1 = NodeConfig(Path("m.npz")).topics("ros1")
    assert (ros1.joint_states, ros1.feet, ros1.twist) == ("/joint_states", "/spot/status/feet", "/spot/odometry/twist")
    assert (ros1.label, ros1.probabilities, ros1.cost, ros1.reason) == (
        "/spot/terrain/label",
        "/spot/terrain/probabilities",
        "/spot/terrain/cost",
        "/spot/terrain/reason",
    )
    assert (ros1.filtered_label, ros1.filtered_probabilities) == (
        "/spot/terrain/filtered/label",
        "/spot/terrain/filtered/probabilities",
    )
    ros2 = NodeConfig(Path("m.npz")).topics("ros2")
    assert (ros2.joint_states, ros2.feet, ros2.label) == ("/joint_states", "/status/feet", "/terrain/label")
    named = NodeConfig(Path("m.npz"), namespace="robot1/", cost_topic="/planner/cost").topics("ros2")
    assert (named.joint_states, named.twist, named.cost) == (
        "/robot1/joint_states",
        "/robot1/odometry/twist",
        "/planner/cost",
    )
    # ROS 1 keeps joint_states at the root whatever the namespace, as spot_ros does
    assert NodeConfig(Path("m.npz"), namespace="/x").topics("ros1").joint_states == "/joint_states"


@pytest.mark.parametrize("command", ["ros1", "ros2"])
def test_node_options_round_trip_through_the_cli(command: str) -> None:
    config = NodeConfig(
        Path("/m/model.npz"), namespace="/spot", feet_topic="/f", reason_topic="/why", burst_window=0.02,
        smoothing="bayes:0.2",
    )  # fmt: skip
    assert config.to_argv()[-2:] == ["--smoothing", "bayes:0.2"]
    args = build_parser().parse_args([command, *config.to_argv()])
    assert _ros_node_config(args) == config
    plain = NodeConfig(Path("model.npz"))
    assert _ros_node_config(build_parser().parse_args([command, *plain.to_argv()])) == plain


# ---------------------------------------------------------------------------------------------------- messages
def test_joints_are_matched_by_name_with_or_without_prefix_and_the_arm_ignored() -> None:
    names = [f"spot/{n}" for n in DRIVER_NAMES] + ["spot/arm_sh0"]
    order = list(range(len(names)))
    random.Random(1).shuffle(order)
    msg = joints(3.25, [names[i] for i in order])
    t, values, problems = joint_signals(msg)
    assert t == pytest.approx(3.25)
    assert problems == []
    assert len(values) == 36
    # rear_right_knee was at index 11 before shuffling, so its values are those at its new position
    at = order.index(11)
    assert values["joint.hr_kn.position"] == at
    assert values["joint.hr_kn.velocity"] == at + 100
    assert values["joint.hr_kn.load"] == at + 200
    assert not any("arm" in k for k in values)


def test_joint_problems() -> None:
    _, values, problems = joint_signals(joints(names=DRIVER_NAMES[:-1]))
    assert [p.kind for p in problems] == ["joint_states.missing"]
    assert "rear_right_knee" in problems[0].detail and "joint.hr_kn.load" not in values
    _, values, problems = joint_signals(joints(effort=False))
    assert [p.kind for p in problems] == ["joint_states.empty"] and not any(k.endswith(".load") for k in values)
    msg = joints()
    msg.velocity[4] = math.nan
    _, values, problems = joint_signals(msg)
    assert [p.kind for p in problems] == ["joint_states.nan"] and "joint.fr_hy.velocity" in problems[0].detail
    msg = joints()
    msg.position = msg.position[:5]
    with pytest.raises(BadMessageError, match="12 names but 5 position values"):
        joint_signals(msg)


def test_feet_in_driver_order_with_and_without_the_terrain_block() -> None:
    values, problems = foot_signals(feet())
    assert problems == [] and len(values) == 64
    assert values["foot.hl.position_rt_body.x"] == 2.0  # third foot = rear left
    assert values["foot.fr.contact"] == 2.0
    assert values["foot.hr.ground_mu_est"] == 3.5
    assert values["foot.fr.slip_distance.x"] == pytest.approx(0.01)
    assert values["foot.hl.slip_velocity.y"] == pytest.approx(0.04)
    assert values["foot.fl.contact_normal.z"] == 1.0
    assert values["foot.hr.penetration_mean"] == 0.75
    assert values["foot.fl.penetration_std"] == 0.125
    plain, _ = foot_signals(feet(terrain=False))
    assert len(plain) == 16 and "foot.fl.ground_mu_est" not in plain
    with pytest.raises(BadMessageError, match="3 feet"):
        foot_signals(feet(3))


def test_twist_block_follows_the_frame() -> None:
    values, _ = twist_signals(twist("odom"))
    assert values == {
        "body.vel_odom.linear.x": 1.0,
        "body.vel_odom.linear.y": 0.1,
        "body.vel_odom.linear.z": 0.2,
        "body.vel_odom.angular.x": 0.3,
        "body.vel_odom.angular.y": 0.4,
        "body.vel_odom.angular.z": 0.5,
    }
    assert set(twist_signals(twist("spot/vision"))[0]) == {k.replace("odom", "vision") for k in values}
    assert set(twist_signals(twist(""))[0]) == set(values)
    with pytest.raises(BadMessageError, match="unknown frame"):
        twist_signals(twist("map"))


def test_available_signals_and_model_check() -> None:
    ros1, ros2 = available_signals("ros1"), available_signals("ros2")
    assert {"joint.fl_hx.load", "foot.hr.penetration_std", "foot.fl.slip_velocity.z", "body.vel_odom.angular.z"} <= ros1
    assert "foot.hr.penetration_std" not in ros2 and {"foot.hr.contact", "joint.hr_kn.velocity"} <= ros2
    for never in ("joint.fl_hx.acceleration", "body.odom.position.x", "body.vision.orientation.w"):
        assert never not in ros1 | ros2

    class Needs:
        signals = ("joint.fl_hx.load", "foot.fl.ground_mu_est")

        def require(self, available: Any, *, source: str = "") -> None:
            missing = [s for s in self.signals if s not in set(available)]
            if missing:
                raise ModelError(f"{source}: lacks {missing}")

    check_model(Needs(), "ros1", Path("m.npz"))  # type: ignore[arg-type]
    with pytest.raises(ModelError, match=r"m.npz on the ROS 2 spot_ros2 topics: lacks \['foot.fl.ground_mu_est'\]"):
        check_model(Needs(), "ros2", Path("m.npz"))  # type: ignore[arg-type]


def test_interface_files_come_from_the_shipped_definitions() -> None:
    assert ros2_msg_files() == {"FootState.msg": FOOT_STATE_ROS2, "FootStateArray.msg": FOOT_STATE_ARRAY}
    # the MD5 sums the spot_ros driver and genpy agree on (Spot interface notes)
    assert ros1_definition("spot_msgs/FootStateArray", "terrain")[1] == "8d803aa327217b778d3c15f2d99f2de9"
    assert ros1_definition("spot_msgs/FootStateArray", "legacy")[1] == "6bad9df4582060c21e7bde863865e1cb"
    assert ros1_definition("spot_msgs/FootState", "terrain")[1] == "b315748465703ff0724bcad0b58e8e71"


# ---------------------------------------------------------------------------------------------------- the core
@dataclass
class _Pred:
    time: float
    label: str
    probabilities: Mapping[str, float]
    cost: float
    reason: str = ""


class Recorder:
    """Stand-in classifier: remembers each sample; predicts "a" from the third sample on."""

    def __init__(self, signals: Sequence[str], fail_at: int | None = None) -> None:
        self.signals = tuple(signals)
        self.samples: list[tuple[float, dict[str, float]]] = []
        self.fail_at = fail_at

    @property
    def status(self) -> str:
        return f"buffer filling ({len(self.samples)}/3)"

    def update(self, t: float, sample: Mapping[str, float]) -> _Pred | None:
        self.samples.append((t, dict(sample)))
        if len(self.samples) == self.fail_at:
            raise RuntimeError("boom")
        return _Pred(t, "a", {"a": 0.8, "b": 0.2}, 0.3) if len(self.samples) >= 3 else None

    def require(self, available: Any, *, source: str = "") -> None:
        pass

    def reset(self) -> None:
        self.samples.clear()


NEEDS_ALL = ("joint.fl_hx.load", "foot.fl.contact", "body.vel_odom.linear.x")


def _core(signals: Sequence[str] = NEEDS_ALL, **kw: Any) -> tuple[NodeCore, Recorder, list[str]]:
    warnings: list[str] = []
    rec = Recorder(signals, **kw)
    return NodeCore(rec, warnings.append, burst_window=0.01), rec, warnings


def test_a_burst_is_one_sample_whatever_the_arrival_order() -> None:
    core, rec, warnings = _core()
    assert core.on_feet(feet(), 1.000) == []  # feet first
    assert core.on_twist(twist(vx=7.0), 1.001) == []
    (out,) = core.on_joint_states(joints(5.0), 1.002)  # complete: sent at once
    assert (out.time, out.label, out.reason, out.probabilities, out.cost) == (
        5.0,
        UNKNOWN,
        "buffer filling (1/3)",
        None,
        None,
    )
    t, sample = rec.samples[0]
    assert t == 5.0 and len(sample) == 36 + 64 + 6 and sample["body.vel_odom.linear.x"] == 7.0
    # the driver's order: joint_states, feet, twist
    assert core.on_joint_states(joints(5.06), 1.060) == []
    assert core.on_feet(feet(), 1.061) == []
    (out,) = core.on_twist(twist(vx=8.0), 1.062)
    assert rec.samples[1][1]["body.vel_odom.linear.x"] == 8.0
    assert warnings == []


def test_missing_messages_are_waited_for_one_window_then_sent_without() -> None:
    core, rec, warnings = _core()
    core.on_twist(twist(vx=1.0), 0.999)
    core.on_joint_states(joints(5.0), 1.000)
    core.on_feet(feet(), 1.001)  # complete (the twist came just before)
    assert core.on_joint_states(joints(5.06), 1.060) == []  # no feet, no twist this time
    assert core.poll(1.065) == []  # window still open
    assert core.poll(1.071) == []  # closed, but what arrived in time may not have been handled yet
    (out,) = core.poll(1.076)  # closed already at the previous poll
    t, sample = rec.samples[-1]
    assert t == pytest.approx(5.06) and not any(k.startswith("foot.") for k in sample)
    assert sample["body.vel_odom.linear.x"] == 1.0  # the latest twist
    assert [w.split(" (reported")[0] for w in warnings] == [
        "no feet message with the joint_states of t=5.060 s",
        "no odometry twist with the joint_states of t=5.060 s: using the previous one",
    ]
    # the next joint_states flushes a pending one at once; a late feet message is not attached to the wrong burst
    core.on_joint_states(joints(5.12), 1.120)
    (out,) = core.on_joint_states(joints(5.18), 1.180)
    assert out.time == pytest.approx(5.12) and core.on_feet(feet(), 1.300) == []
    assert len(warnings) == 2  # once per kind


def test_a_late_timer_does_not_split_a_burst_the_middleware_still_holds() -> None:
    """The arrival pattern of a node paused between two callbacks (tests/test_ros2.py under load): a burst
    arrived together, the node handled its joint_states, then, 40 ms later, rclpy ran the ready timer before the
    ready feet and twist subscriptions. The burst stays one sample, and the next burst takes its own feet and
    twist (not the ones of the burst before, which arrived within its window of the next joint_states)."""
    core, rec, warnings = _core()
    core.poll(0.995)
    core.on_joint_states(joints(5.0), 1.000)
    core.poll(1.005)
    assert core.poll(1.040) == []  # the late timer: the window closed meanwhile
    assert core.on_feet(feet(), 1.001) == []  # arrival times: handled late, arrived in time
    (out,) = core.on_twist(twist(vx=7.0), 1.002)
    assert out.time == 5.0 and rec.samples[0][1]["body.vel_odom.linear.x"] == 7.0
    assert any(k.startswith("foot.") for k in rec.samples[0][1])
    core.on_joint_states(joints(5.06), 1.060)
    core.on_feet(feet(), 1.061)
    (out,) = core.on_twist(twist(vx=8.0), 1.062)
    assert out.time == pytest.approx(5.06) and rec.samples[1][1]["body.vel_odom.linear.x"] == 8.0
    assert warnings == [] and len(rec.samples) == 2


def test_bursts_delivered_closer_than_the_window_keep_their_own_twist() -> None:
    """A driver (or the middleware) catching up delivers robot states 21 ms apart, closer than a 30 ms window: the
    twist that went with the burst before is not taken for an early twist of the next one (tests/test_ros2.py
    under load: a probability off, no problem said)."""
    warnings: list[str] = []
    rec = Recorder(NEEDS_ALL)
    core = NodeCore(rec, warnings.append, burst_window=0.03)
    for k, at in enumerate((1.000, 1.021, 1.042)):
        assert core.on_joint_states(joints(5.0 + 0.06 * k), at) == []
        assert core.on_feet(feet(), at + 0.001) == []
        (out,) = core.on_twist(twist(vx=k), at + 0.002)
        assert out.time == pytest.approx(5.0 + 0.06 * k)
    assert [s["body.vel_odom.linear.x"] for _, s in rec.samples] == [0.0, 1.0, 2.0]
    # an early twist (before its joint_states) is still taken, once
    core.on_twist(twist(vx=3.0), 1.100)
    core.on_feet(feet(), 1.101)
    (out,) = core.on_joint_states(joints(5.18), 1.102)
    assert rec.samples[-1][1]["body.vel_odom.linear.x"] == 3.0
    assert warnings == []


def test_message_time_is_when_the_driver_published_it() -> None:
    """ROS 2 passes when the driver published a message (``MessageInfo``, system ns) on the monotonic clock: a
    message published 0.1 ms before the middleware received it, 40 ms before its callback ran, was published
    40.1 ms ago; the way there is bounded (two computers' clocks), the call time stands in for missing times."""
    from proprioterrain.spot.ros.ros2_node import MAX_TRANSIT, message_time

    now_ns = 1_797_911_000_123_000_000
    received = now_ns - 40_000_000
    info = {"source_timestamp": received - 100_000, "received_timestamp": received}
    assert message_time(info, 500.0, now_ns) == pytest.approx(500.0 - 0.0401)
    assert message_time({"received_timestamp": received}, 500.0, now_ns) == pytest.approx(499.960)
    later_clock = {"source_timestamp": received + 2_000_000_000, "received_timestamp": received}
    assert message_time(later_clock, 500.0, now_ns) == pytest.approx(499.960)
    earlier_clock = {"source_timestamp": received - 60_000_000_000, "received_timestamp": received}
    assert message_time(earlier_clock, 500.0, now_ns) == pytest.approx(499.960 - MAX_TRANSIT)
    assert message_time({"source_timestamp": 0, "received_timestamp": 0}, 500.0, now_ns) == 500.0
    assert message_time(None, 500.0, now_ns) == 500.0
    assert message_time({"received_timestamp": now_ns + 5_000_000}, 500.0, now_ns) == 500.0  # clock stepped


def test_a_model_without_feet_or_twist_does_not_wait_for_them() -> None:
    core, _, warnings = _core(("joint.fl_hx.load",))
    (out,) = core.on_joint_states(joints(5.0), 1.0)
    assert out.time == 5.0 and warnings == []


def test_bad_messages_are_skipped_reported_once_and_the_node_keeps_going() -> None:
    core, rec, warnings = _core(fail_at=4)
    outputs = []
    for k in range(8):
        now = 1.0 + 0.06 * k
        outputs += core.on_twist(twist(), now)
        bad = joints(5.0 + 0.06 * k, n=11) if k in (1, 5) else joints(5.0 + 0.06 * k)
        outputs += core.on_joint_states(bad, now + 0.001)
        outputs += core.on_feet(feet(3) if k in (2, 6) else feet(), now + 0.002)
        outputs += core.on_feet(object(), now + 0.003)  # garbage on the topic
    outputs += core.poll(10.0)
    assert len(outputs) == 8  # one per joint_states
    assert [o.label for o in outputs] == [UNKNOWN, UNKNOWN, UNKNOWN, "a", UNKNOWN, UNKNOWN, "a", "a"]
    assert outputs[1].reason == "skipped: joint_states has 12 names but 11 position values"
    assert outputs[4].reason == "classifier error: boom"
    assert outputs[6].probabilities == {"a": 0.8, "b": 0.2} and outputs[6].cost == 0.3
    assert not any(k.startswith("foot.") for k in rec.samples[1][1])  # k = 2: the feet message had 3 feet
    kinds = sorted(core.counts)
    assert kinds == ["classifier.error", "feet.count", "feet.unreadable", "joint_states.lengths"]
    assert core.counts["feet.count"] == 2 and core.counts["joint_states.lengths"] == 2
    assert len(warnings) == 4  # once per kind


def test_a_driver_bag_through_the_core_gives_the_streaming_classifiers_outputs(tmp_path: Path) -> None:
    """The defective ROS 1 bag, deserialized by rosbags and fed in bag order at bag pace (no middleware)."""
    from rosbags.highlevel import AnyReader

    model = trained_model("ros1", tmp_path / "model.npz")
    rec = replay_recording("ros1")
    bag = defective_bag(rec, tmp_path / "spot.bag", "ros1")
    expected = expected_outputs(rec, model)
    from proprioterrain.streaming import StreamingClassifier

    core = NodeCore(StreamingClassifier.load(model), lambda _: None, burst_window=0.03)
    handler = {
        "/joint_states": core.on_joint_states,
        "/spot/status/feet": core.on_feet,
        "/spot/odometry/twist": core.on_twist,
    }
    outputs = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in handler]
        for conn, stamp, raw in reader.messages(connections=conns):
            now = stamp * 1e-9
            outputs += core.poll(now)
            outputs += handler[conn.topic](reader.deserialize(raw, conn.msgtype), now)
    outputs += core.poll(math.inf)
    assert [o.label for o in outputs] == expected.labels
    assert [o.reason for o in outputs] == expected.reasons
    assert [o.cost for o in outputs if o.cost is not None] == expected.costs
    assert sorted(core.counts) == [
        "feet.count",
        "feet.missing",
        "joint_states.lengths",
        "joint_states.missing",
        "joint_states.nan",
        "twist.late",
    ]
    assert core.counts["feet.count"] == len(DEFECTS["three_feet"])


def test_with_smoothing_the_raw_outputs_stay_and_the_filtered_ones_go_beside(tmp_path: Path) -> None:
    """The Bayes filter on the node (``--smoothing``): label/probabilities/cost as without it, the filtered
    label and probabilities those of a streaming classifier with the filter fed the same samples."""
    from rosbags.highlevel import AnyReader

    from proprioterrain.spot.ros.common import load_classifier, smoothed
    from proprioterrain.streaming import StreamingClassifier

    model = trained_model("ros1", tmp_path / "model.npz")
    rec = replay_recording("ros1")
    bag = defective_bag(rec, tmp_path / "spot.bag", "ros1")
    expected = expected_outputs(rec, model)
    clf = load_classifier(model, "ros1", smoothing="bayes:0.5:0.2")
    assert smoothed(clf) and not smoothed(load_classifier(model, "ros1"))
    twin = StreamingClassifier.load(model, smoothing="bayes:0.5:0.2")
    filtered = []
    for t, sample in expected_samples(rec):
        pred = None if sample is None else twin.update(t, sample)
        if pred is not None and pred.ok:
            filtered.append((pred.label, pred.probabilities))
    core = NodeCore(clf, lambda _: None, burst_window=0.03)
    handler = {"/joint_states": core.on_joint_states, "/spot/status/feet": core.on_feet}
    handler["/spot/odometry/twist"] = core.on_twist
    outputs = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in handler]
        for conn, stamp, raw in reader.messages(connections=conns):
            outputs += core.poll(stamp * 1e-9)
            outputs += handler[conn.topic](reader.deserialize(raw, conn.msgtype), stamp * 1e-9)
    outputs += core.poll(math.inf)
    assert [o.label for o in outputs] == expected.labels and [o.reason for o in outputs] == expected.reasons
    assert [o.cost for o in outputs if o.cost is not None] == expected.costs
    assert [dict(o.probabilities) for o in outputs if o.probabilities is not None] == expected.probabilities
    got = [(o.filtered_label, o.filtered_probabilities) for o in outputs if o.filtered_label and not o.reason]
    assert got == filtered and len(got) > 60
    # without a prediction there is nothing filtered to publish
    assert all(o.filtered_label is None for o in outputs if o.probabilities is None)


@pytest.mark.parametrize("smoothing", [None, "bayes:0.5:0.2"])
def test_a_gait_model_through_the_core_publishes_the_offline_windows(tmp_path: Path, smoothing: str | None) -> None:
    """A gait-window model (``train --gait 2``) on the node: a real driver bag through the core publishes, at each
    touchdown that completes a window, the offline windows' label and probabilities (within 1e-9; with
    ``--smoothing`` the filtered ones of :func:`offline_filtered` beside them), holds them until the next one, and
    publishes ``unknown`` with the reason until the first window completes."""
    from rosbags.highlevel import AnyReader

    from proprioterrain.io import load_model
    from proprioterrain.smoothing import BayesFilter, parse_smoothing
    from proprioterrain.spot.bags import write_spot_bag
    from proprioterrain.spot.ros.common import load_classifier
    from proprioterrain.streaming import offline_filtered

    path = trained_gait_model("ros1", tmp_path / "gait.npz")
    model = load_model(path)
    rec = trotting(replay_recording("ros1"))
    bag = write_spot_bag(rec, tmp_path / "spot.bag", driver="ros1", namespace="spot")
    core = NodeCore(load_classifier(path, "ros1", smoothing=smoothing), lambda _: None, burst_window=0.03)
    handler = {"/joint_states": core.on_joint_states, "/spot/status/feet": core.on_feet}
    handler["/spot/odometry/twist"] = core.on_twist
    outputs = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in handler]
        for conn, stamp, raw in reader.messages(connections=conns):
            outputs += core.poll(stamp * 1e-9)
            outputs += handler[conn.topic](reader.deserialize(raw, conn.msgtype), stamp * 1e-9)
    outputs += core.poll(math.inf)
    assert len(outputs) == len(rec) and not core.counts

    win = model.windows(rec)
    labels, proba = model.predict_windows(win)
    dist, _ = model.kneighbors(model.project(win.columns(model.features)))
    labels = np.where(model.novelty(dist) > 1.0, UNKNOWN, labels)
    at = win.end + 1  # a window is classified at the touchdown after its last sample
    assert len(win) > 10 and len(set(labels)) > 1
    assert [outputs[k].label for k in at] == labels.tolist()
    got = [[outputs[k].probabilities[c] for c in model.classes] for k in at]  # type: ignore[index]
    np.testing.assert_allclose(got, proba, rtol=0, atol=1e-9)
    if smoothing is not None:
        bayes = parse_smoothing(smoothing)
        assert isinstance(bayes, BayesFilter)
        _, filtered = offline_filtered(model, rec, bayes)
        kept = [[outputs[k].filtered_probabilities[c] for c in model.classes] for k in at]  # type: ignore[index]
        np.testing.assert_allclose(kept, filtered, rtol=0, atol=1e-9)
        assert [outputs[k].filtered_label for k in at] == np.asarray(model.classes)[filtered.argmax(axis=1)].tolist()
    # held between touchdowns; nothing to hold before the first window
    for a, b in itertools.pairwise(at):
        assert {outputs[k].label for k in range(a, b)} == {outputs[a].label}
    assert all(o.label == UNKNOWN and o.probabilities is None and o.reason for o in outputs[: at[0]])


def test_a_failing_callback_is_swallowed_and_reported_once() -> None:
    core, _, warnings = _core()
    calls: list[int] = []

    def bad(x: int) -> None:
        calls.append(x)
        raise ValueError("nope")

    guarded = core.guard("/spot/status/feet", bad)
    guarded(1)
    guarded(2)
    assert calls == [1, 2]
    assert core.counts["/spot/status/feet.error"] == 2
    assert len(warnings) == 1 and "ValueError('nope')" in warnings[0]


def test_the_exit_summary_counts_each_kind_of_problem() -> None:
    core, _, _ = _core()
    assert core.summary() == "no problems seen"
    core.problem(Problem("twist.frame", "x"))
    core.problem(Problem("feet.count", "y"))
    core.problem(Problem("feet.count", "z"))
    assert core.summary() == "problems seen: feet.count ×2, twist.frame ×1"


# ---------------------------------------------------------------------------------------------------- terrain map
def _feed_bag(core: NodeCore, node_map: Any, bag: Path) -> list[Any]:
    """Every message of ``bag`` into ``core`` (and the odometry into ``node_map``) in bag order at bag pace."""
    from rosbags.highlevel import AnyReader

    handler = {
        "/joint_states": core.on_joint_states,
        "/spot/status/feet": core.on_feet,
        "/spot/odometry/twist": core.on_twist,
        "/spot/odometry": lambda msg, _now: node_map.on_odometry(msg) or [],
    }
    outputs: list[Any] = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in handler]
        for conn, stamp, raw in reader.messages(connections=conns):
            now = stamp * 1e-9
            outputs += core.poll(now)
            outputs += handler[conn.topic](reader.deserialize(raw, conn.msgtype), now)
    return outputs + core.poll(math.inf)


def test_the_node_map_is_the_offline_map_of_the_same_bag(tmp_path: Path) -> None:
    """A driver bag of a walk through the node's core with the map on, against ``replay``'s map of the recording."""
    from proprioterrain.replay import map_timeline, replay
    from proprioterrain.spot.bags import write_spot_bag
    from proprioterrain.spot.ros.common import MapConfig, NodeMap
    from proprioterrain.streaming import StreamingClassifier
    from ros_testing import walking_recording

    model = trained_model("ros1", tmp_path / "model.npz")
    rec = walking_recording("ros1")
    bag = write_spot_bag(rec, tmp_path / "walk.bag", driver="ros1")
    node_map = NodeMap(MapConfig(resolution=0.5, extent=20.0, frame="odom"))
    core = NodeCore(node_map.wrap(StreamingClassifier.load(model)), lambda _: None, burst_window=0.03)
    outputs = _feed_bag(core, node_map, bag)
    assert len(outputs) == len(rec)
    got = node_map.layers()
    assert got is not None

    clf = StreamingClassifier.load(model)
    offline, _ = map_timeline(replay(clf, rec), rec, clf, resolution=0.5, width=20.0, height=20.0)
    want = offline.layers()
    assert got.origin == pytest.approx(want.origin)
    assert got.visited.sum() >= 10  # 7 s at 1 m/s on 0.5 m cells
    assert np.array_equal(got.visited, want.visited)
    assert np.array_equal(got.class_layer, want.class_layer)
    assert np.array_equal(got.cost_layer, want.cost_layer)
    assert {"concrete", "grass"} <= {got.classes[k] for k in got.class_layer[got.visited]}

    grids = node_map.grids()
    assert grids is not None
    cost, klass = grids
    assert (cost.width, cost.height, cost.resolution, cost.frame) == (40, 40, 0.5, "odom")
    assert cost.origin == got.origin and klass.origin == got.origin
    assert cost.data == got.cost_layer.reshape(-1).tolist() and klass.data == got.class_layer.reshape(-1).tolist()
    assert cost.stamp == pytest.approx(float(rec.time[-1]), abs=1e-6)


def test_a_node_map_with_no_odometry_maps_nothing_and_a_reset_forgets_the_window() -> None:
    from proprioterrain.spot.ros.common import MapConfig, NodeMap

    class Fixed:
        """A two-class classifier that is always sure of "a" (window 1)."""

        signals = ("foot.fl.contact",)
        classes = ("a", "b")
        costs: ClassVar[dict[str, float]] = {"a": 0.3, "b": 0.9, "unknown": 1.0}
        window = 1
        status = ""

        def update(self, t: float, sample: Mapping[str, float]) -> Any:
            return SimpleNamespace(
                label="a", reason="", probabilities={"a": 1.0, "b": 0.0}, cost=0.3, time=t, sample="taken"
            )

        def require(self, available: Any, *, source: str = "") -> None:
            pass

        def reset(self) -> None:
            pass

    node_map = NodeMap(MapConfig(resolution=1.0, extent=4.0))
    clf = node_map.wrap(Fixed())  # type: ignore[arg-type]
    clf.update(1.0, {"foot.fl.contact": 1.0})
    assert node_map.grids() is None  # no pose yet
    odom = SimpleNamespace(
        header=SimpleNamespace(frame_id="vision"),
        pose=SimpleNamespace(pose=SimpleNamespace(position=vec(5.0, 5.0, 0.5, "Point"),
                                                  orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0))),
    )  # fmt: skip
    node_map.on_odometry(odom)
    clf.update(2.0, {"foot.fl.contact": 1.0})
    grids = node_map.grids()
    assert grids is not None
    cost, klass = grids
    # the body stands in for the feet (no foot positions): the centre cell (2, 2) of a map centred on (5, 5)
    assert cost.frame == "vision" and cost.origin == (3.0, 3.0)
    assert klass.data[2 * 4 + 2] == 0 and cost.data[2 * 4 + 2] == round(100 * (0.95 * 0.3 + 0.05 * 0.9))
    assert sum(v >= 0 for v in cost.data) == 1


@pytest.mark.parametrize("command", ["ros1", "ros2"])
def test_map_options_round_trip_through_the_cli_and_bad_ones_are_refused(command: str) -> None:
    from proprioterrain.cli import _ros_map_config
    from proprioterrain.errors import InputError
    from proprioterrain.spot.ros.common import MapConfig

    config = MapConfig(
        resolution=0.25, extent=30.0, frame="map", origin=(-1.5, 2.0), rate=2.0, min_confidence=0.7, spatial=0.5,
        cost_topic="/c",
    )  # fmt: skip
    base = NodeConfig(Path("m.npz")).to_argv()
    assert _ros_map_config(build_parser().parse_args([command, *base, *config.to_argv()])) == config
    assert _ros_map_config(build_parser().parse_args([command, *base])) == MapConfig()
    assert not _ros_map_config(build_parser().parse_args([command, *base, "--no-map"])).enabled
    assert MapConfig().topics("ros1", None) == ("/spot/odometry", "/spot/terrain/map/cost", "/spot/terrain/map/class")
    assert MapConfig(odometry_topic="/o").topics("ros2", "/r1") == (
        "/o",
        "/r1/terrain/map/cost",
        "/r1/terrain/map/class",
    )
    for bad, needle in (
        ({"rate": 0.0}, "rate"),
        ({"resolution": -1.0}, "resolution"),
        ({"extent": 0.1}, "extent"),
        ({"min_confidence": 1.5}, "min confidence"),
        ({"spatial": -1.0}, "spatial"),
    ):
        with pytest.raises(InputError, match=needle):
            MapConfig(**bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------- test helpers
def test_stop_process_stops_what_the_process_started() -> None:
    """As ``rosbag play`` (Python) runs the C++ player: a child that Ctrl-C to its parent alone leaves running (a
    shell's background job ignores SIGINT) goes with its parent, and does not outlive the test."""
    import os
    import subprocess
    import time

    proc = start_process(["sh", "-c", "sleep 300 & echo $!; wait"], os.environ, stdout=subprocess.PIPE)
    assert proc.stdout is not None
    child = int(proc.stdout.readline())
    assert stop_process(proc, timeout=5.0) != 0

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                return fh.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie waits for PID 1 to reap it
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 5.0
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child), f"the child {child} outlived its stopped parent"
