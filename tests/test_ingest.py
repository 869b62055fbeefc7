"""Ingest: real bags (every format and layout) and .bddf logs written into tmp_path, read back column by column."""

from __future__ import annotations

import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from scipy.spatial.transform import Rotation

from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.io import read_recording
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.ingest import label_recordings, read_bag, read_bddf, read_labels, ros1_scan
from proprioterrain.spot.ingest.decode import LayoutError
from proprioterrain.spot.msgs import typestore_for
from test_bags import DRIVER_NAMES, OURS, RATE, T0, small_recording

LEGS = ("fl", "fr", "hl", "hr")
TERRAIN_COLS = {
    f"foot.{leg}.{v}"
    for leg in LEGS
    for v in [
        "ground_mu_est",
        "penetration_mean",
        "penetration_std",
        *[f"{w}.{a}" for w in ("slip_distance", "slip_velocity", "contact_normal") for a in "xyz"],
    ]
}
VEL_BODY = [f"body.vel_body.{k}.{a}" for k in ("linear", "angular") for a in "xyz"]


def expected_vel_body(rec: Recording) -> dict[str, np.ndarray]:
    """The odom-frame velocity rotated into the body frame, computed with scipy (not our code)."""
    quat = np.column_stack([rec.signal(f"body.odom.orientation.{a}") for a in "xyzw"])
    inv = Rotation.from_quat(quat).inv()
    out = {}
    for kind in ("linear", "angular"):
        v = np.column_stack([rec.signal(f"body.vel_odom.{kind}.{a}") for a in "xyz"])
        for a, col in zip("xyz", inv.apply(v).T, strict=True):
            out[f"body.vel_body.{kind}.{a}"] = col
    return out


# ------------------------------------------------------------------------------------------ definitions
def test_shipped_definitions_reproduce_the_driver_md5_sums() -> None:
    terrain, legacy = typestore_for("terrain"), typestore_for("legacy")
    assert terrain.generate_msgdef("spot_msgs/msg/FootStateArray")[1] == "8d803aa327217b778d3c15f2d99f2de9"
    assert terrain.generate_msgdef("spot_msgs/msg/FootState")[1] == "b315748465703ff0724bcad0b58e8e71"
    assert terrain.generate_msgdef("spot_msgs/msg/TerrainState")[1] == "8ace1ec594dcaee88134d9f49cb542d9"
    assert legacy.generate_msgdef("spot_msgs/msg/FootStateArray")[1] == "6bad9df4582060c21e7bde863865e1cb"
    ros2 = typestore_for("ros2").fielddefs["spot_msgs/msg/FootState"]
    assert [name for name, _ in ros2[1]] == ["foot_position_rt_body", "contact"]
    assert [c[0] for c in ros2[0]] == ["CONTACT_UNKNOWN", "CONTACT_MADE", "CONTACT_LOST"]


# ------------------------------------------------------------------------------------------ round trips
FORMATS = [
    ("run.bag", {}, True),
    ("run.bag", {"footstate_layout": "legacy"}, False),
    ("run.bag", {"compression": "bz2"}, True),
    ("run.bag", {"compression": "lz4"}, True),
    ("run.mcap", {}, False),
    ("run", {}, False),
    ("run", {"storage": "mcap", "namespace": "robot1"}, False),
    ("run.db3", {"namespace": "robot1", "joint_prefix": "robot1/"}, False),
    ("humble.db3", {"embed_definitions": False}, False),
    ("humble", {"embed_definitions": False, "joint_prefix": "spot/"}, False),
]


@pytest.mark.parametrize(("name", "kwargs", "terrain"), FORMATS)
def test_every_value_lands_in_its_column(tmp_path: Path, name: str, kwargs: dict[str, Any], terrain: bool) -> None:
    src = small_recording(30, with_terrain=terrain)
    rec = read_bag(write_spot_bag(src, tmp_path / name, **kwargs))
    written = set(src.names)
    assert set(rec.names) == written | set(VEL_BODY)
    assert (len(rec.names) == 119) if terrain else (len(rec.names) == 71)
    np.testing.assert_allclose(rec.time, src.time, rtol=0, atol=1e-6)
    for col in src.names:
        np.testing.assert_array_equal(rec.signal(col), src.signal(col), err_msg=col)
    for col, values in expected_vel_body(src).items():
        np.testing.assert_allclose(rec.signal(col), values, atol=1e-12, err_msg=col)
    extra = rec.meta.extra
    assert rec.meta.rate_hz == pytest.approx(RATE, rel=1e-6)
    assert extra["gaps"] == []
    assert "joint.*.acceleration" in extra["missing"] and "body.vision" in extra["missing"]
    assert ("foot.*.terrain" in extra["missing"]) is (not terrain)
    assert rec.labels is None and rec.meta.source == str(tmp_path / name)
    if kwargs.get("embed_definitions") is False:
        assert "shipped" in extra["definitions"]


def test_ros1_fast_reader_matches_rosbags_reader(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_spot_bag(small_recording(40), tmp_path / "run.bag", compression="bz2")
    fast = read_bag(path)

    def refuse(*_: Any) -> Any:
        raise LayoutError("forced")

    monkeypatch.setattr(ros1_scan, "scan", refuse)
    slow = read_bag(path)
    assert fast.names == slow.names
    np.testing.assert_array_equal(fast.values, slow.values)
    np.testing.assert_array_equal(fast.time, slow.time)


def test_irregular_messages_are_grouped_by_layout(tmp_path: Path) -> None:
    """Messages of equal length whose joint order differs, and frame ids of varying length (a layout each, past
    the number of layouts scanned for): every value must still land in its column."""
    store = typestore_for("terrain")
    swapped = [*DRIVER_NAMES[3:6], *DRIVER_NAMES[:3], *DRIVER_NAMES[6:]]  # same bytes length, other order
    items, rx = [], []
    n = 40
    for i in range(n):
        ns = 10**18 + i * 60_000_000
        names = swapped if i % 2 else DRIVER_NAMES
        values = np.array([100.0 * DRIVER_NAMES.index(nm) + i for nm in names])
        frame = "f" * (i - 19) if i >= 20 else ""
        items.append(("/joint_states", joint_msg(store, ns, names, values, frame=frame)))
        rx.append(ns)
    rec = read_bag(write_messages(tmp_path / "odd.bag", items, rx))
    for k, ours in enumerate(OURS):
        np.testing.assert_array_equal(rec.signal(f"joint.{ours}.position"), 100.0 * k + np.arange(n), err_msg=ours)


# ------------------------------------------------------------------------------------------ hand-made bags
def stamp(store: Any, ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(store: Any, ns: int, frame: str = "") -> Any:
    return store.types["std_msgs/msg/Header"](seq=0, stamp=stamp(store, ns), frame_id=frame)


def joint_msg(store: Any, ns: int, names: list[str], pos: np.ndarray, frame: str = "") -> Any:
    n = len(names)
    return store.types["sensor_msgs/msg/JointState"](
        header=header(store, ns, frame),
        name=names,
        position=np.asarray(pos, dtype=float),
        velocity=np.asarray(pos, dtype=float) + 0.5,
        effort=np.asarray(pos, dtype=float) * 2 if n else np.zeros(0),
    )


def feet_msg(store: Any, xs: list[float]) -> Any:
    T = store.types
    states = [
        T["spot_msgs/msg/FootState"](
            foot_position_rt_body=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
            contact=1,
            terrain=T["spot_msgs/msg/TerrainState"](
                ground_mu_est=0.5,
                frame_name="odom",
                foot_slip_distance_rt_frame=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                foot_slip_velocity_rt_frame=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                ground_contact_normal_rt_frame=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=1.0),
                visual_surface_ground_penetration_mean=0.0,
                visual_surface_ground_penetration_std=0.0,
            ),
        )
        for x in xs
    ]
    return T["spot_msgs/msg/FootStateArray"](states=states)


def odom_msg(store: Any, ns: int, x: float, frame: str = "odom", yaw: float = 0.0) -> Any:
    T = store.types
    V = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)),
    )
    twist = T["geometry_msgs/msg/Twist"](linear=V(x=1.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.25))
    return T["nav_msgs/msg/Odometry"](
        header=header(store, ns, frame),
        child_frame_id="body",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )


def write_messages(path: Path, items: list[tuple[str, Any]], receive_ns: list[int]) -> Path:
    """A ROS 1 bag of ``(topic, message)`` items received at ``receive_ns`` (types from the messages)."""
    store = typestore_for("terrain")
    with Writer1(path) as writer:
        conns: dict[str, Any] = {}
        for (topic, msg), ts in sorted(zip(items, receive_ns, strict=True), key=lambda x: x[1]):
            typ = msg.__msgtype__
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
            writer.write(conns[topic], ts, store.serialize_ros1(msg, typ))
    return path


def test_joints_by_name_feet_by_receive_time_odometry_by_stamp(tmp_path: Path) -> None:
    store = typestore_for("terrain")
    rng = np.random.default_rng(3)
    names = [*DRIVER_NAMES, "arm_joint1", "arm_gripper"]
    perm = rng.permutation(len(names))
    items: list[tuple[str, Any]] = []
    rx: list[int] = []
    n = 20
    period = int(1e9 / RATE)
    for i in range(n):
        ns = 1_700_000_000_000_000_000 + i * period
        pos = np.array([100.0 * k + i for k in range(len(names))])  # arm joints 1200+, 1300+
        items.append(("/joint_states", joint_msg(store, ns, [names[p] for p in perm], pos[perm])))
        rx.append(ns + 5_000_000)
        if i != 5:  # one feet message lost
            items.append(("/spot/status/feet", feet_msg(store, [i + k / 10 for k in range(4)])))
            rx.append(ns + 5_000_000 + int((-20 + 45 * (i % 2)) * 1e6 / 2))  # ±10..12 ms around the joints
        if i != 8:  # one odometry lost; odometry received *before* the joint states
            items.append(("/spot/odometry", odom_msg(store, ns, x=float(i), yaw=0.1 * i)))
            rx.append(ns + 1_000_000)
    rec = read_bag(write_messages(tmp_path / "hand.bag", items, rx))
    kept = np.array([i for i in range(n) if i not in (5, 8)])
    assert rec.meta.extra["dropped_unmatched"] == {"feet": 1, "odometry": 1}
    np.testing.assert_allclose(rec.time, 1.7e9 + kept * period / 1e9, rtol=0, atol=1e-6)
    for k, ours in enumerate(OURS):  # driver order: fl hx hy kn, fr ..., positions 100 k + i
        np.testing.assert_array_equal(rec.signal(f"joint.{ours}.position"), 100.0 * k + kept)
        np.testing.assert_array_equal(rec.signal(f"joint.{ours}.velocity"), 100.0 * k + kept + 0.5)
        np.testing.assert_array_equal(rec.signal(f"joint.{ours}.load"), 2 * (100.0 * k + kept))
    assert not any(name.startswith("joint.arm") for name in rec.names)
    for k, leg in enumerate(LEGS):
        np.testing.assert_allclose(rec.signal(f"foot.{leg}.position_rt_body.x"), kept + k / 10)
    np.testing.assert_array_equal(rec.signal("body.odom.position.x"), kept.astype(float))
    assert rec.meta.extra["velocity_from"] == "/spot/odometry"
    # vel_body: odom velocity (1, 0, 0) seen from a body yawed by 0.1 i
    np.testing.assert_allclose(rec.signal("body.vel_body.linear.x"), np.cos(0.1 * kept), atol=1e-12)
    np.testing.assert_allclose(rec.signal("body.vel_body.linear.y"), -np.sin(0.1 * kept), atol=1e-12)
    np.testing.assert_allclose(rec.signal("body.vel_body.angular.z"), 0.25, atol=1e-12)
    assert "body.vel_odom.linear.x" in rec.names and "foot.fl.ground_mu_est" in rec.names


def test_vision_frame_odometry_becomes_body_vision(tmp_path: Path) -> None:
    store = typestore_for("terrain")
    items, rx = [], []
    for i in range(5):
        ns = 10**18 + i * 60_000_000
        items += [
            ("/joint_states", joint_msg(store, ns, DRIVER_NAMES, np.zeros(12))),
            ("/spot/odometry", odom_msg(store, ns, 1.0 + i, "vision")),
        ]
        rx += [ns, ns + 1]
    rec = read_bag(write_messages(tmp_path / "vision.bag", items, rx))
    np.testing.assert_array_equal(rec.signal("body.vision.position.x"), 1.0 + np.arange(5))
    assert "body.odom.position.x" not in rec.names and "body.odom" in rec.meta.extra["missing"]
    assert "body.vel_vision.linear.x" in rec.names and "body.vel_body.linear.x" in rec.names


def test_duplicate_stamps_and_odometry_on_another_clock(tmp_path: Path) -> None:
    store = typestore_for("terrain")
    items, rx = [], []
    for i in range(10):
        ns = 10**18 + i * 60_000_000
        items.append(("/joint_states", joint_msg(store, ns, DRIVER_NAMES, np.full(12, float(i)))))
        rx.append(ns + 2_000_000)
        if i == 4:  # the driver republished a state
            items.append(("/joint_states", joint_msg(store, ns, DRIVER_NAMES, np.full(12, 99.0))))
            rx.append(ns + 3_000_000)
        # odometry stamped by a clock 1000 s off: only receive times can pair it
        items.append(("/spot/odometry", odom_msg(store, ns - 1000 * 10**9, x=float(i))))
        rx.append(ns + 4_000_000)
    rec = read_bag(write_messages(tmp_path / "clock.bag", items, rx))
    assert rec.meta.extra["duplicate_stamps_dropped"] == 1
    np.testing.assert_array_equal(rec.signal("joint.fl_hx.position"), np.arange(10.0))
    assert rec.meta.extra["matched_by_receive_time"] == ["odometry"]
    np.testing.assert_array_equal(rec.signal("body.odom.position.x"), np.arange(10.0))


def test_gaps_are_reported_and_split_segments(tmp_path: Path) -> None:
    src = small_recording(30)
    t = src.time.copy()
    t[15:] += 1.0  # the driver stalled for a second
    gapped = Recording.from_arrays(t, values=src.values, names=src.names, meta=src.meta)
    rec = read_bag(write_spot_bag(gapped, tmp_path / "gap.bag"))
    gaps = rec.meta.extra["gaps"]
    assert len(gaps) == 1
    assert gaps[0]["seconds"] == pytest.approx(1.0 + 1 / RATE, abs=1e-6)
    assert gaps[0]["after"] == pytest.approx(14 / RATE, abs=1e-6)
    assert rec.meta.rate_hz == pytest.approx(RATE, rel=1e-6)
    assert list(rec.segments()) == [(0, 15), (15, 30)]


def test_topic_search_prefers_the_driver_topic_and_can_be_overridden(tmp_path: Path) -> None:
    store = typestore_for("terrain")
    items, rx = [], []
    for i in range(4):
        ns = 10**18 + i * 60_000_000
        items += [
            ("/joint_states", joint_msg(store, ns, DRIVER_NAMES, np.full(12, 1.0))),
            ("/other/joint_states", joint_msg(store, ns, DRIVER_NAMES, np.full(12, 2.0))),
            ("/spot/odometry", odom_msg(store, ns, 0.0)),
        ]
        rx += [ns, ns + 1, ns + 2]
    path = write_messages(tmp_path / "two.bag", items, rx)
    assert read_bag(path).signal("joint.fl_hx.position")[0] == 1.0
    assert read_bag(path, topics={"joints": "/other/joint_states"}).signal("joint.fl_hx.position")[0] == 2.0
    with pytest.raises(InputError, match=r"/spot/odometry has message type nav_msgs/msg/Odometry"):
        read_bag(path, topics={"joints": "/spot/odometry"})
    with pytest.raises(InputError, match="no topic /nope"):
        read_bag(path, topics={"feet": "/nope"})


def test_foreign_definition_of_a_driver_type_is_a_one_line_error(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("int32[] foo\n", "spot_msgs/msg/FootStateArray"))
    path = tmp_path / "foreign.bag"
    with Writer1(path) as writer:
        js = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        feet = writer.add_connection("/spot/status/feet", "spot_msgs/msg/FootStateArray", typestore=store)
        for i in range(3):
            ns = 10**18 + i * 60_000_000
            writer.write(js, ns, store.serialize_ros1(joint_msg(store, ns, DRIVER_NAMES, np.zeros(12)), js.msgtype))
            msg = store.types["spot_msgs/msg/FootStateArray"](foo=np.arange(3, dtype=np.int32))
            writer.write(feet, ns + 1, store.serialize_ros1(msg, feet.msgtype))
    with pytest.raises(InputError, match=r"foreign\.bag: .*lacks the field") as err:
        read_bag(path)
    assert "\n" not in str(err.value)


def test_driver_restart_two_connections_on_one_topic(tmp_path: Path) -> None:
    store = typestore_for("terrain")
    path = tmp_path / "restart.bag"
    with Writer1(path) as writer:
        conns = {
            (topic, caller): writer.add_connection(topic, typ, typestore=store, callerid=caller)
            for topic, typ in (
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/spot/status/feet", "spot_msgs/msg/FootStateArray"),
            )
            for caller in ("/spot/spot_ros", "/spot/spot_ros_restarted")
        }
        for i in range(10):
            ns = 10**18 + i * 60_000_000 + (2 * 10**9 if i >= 5 else 0)
            caller = "/spot/spot_ros" if i < 5 else "/spot/spot_ros_restarted"
            js = joint_msg(store, ns, DRIVER_NAMES, np.full(12, float(i)))
            writer.write(conns["/joint_states", caller], ns, store.serialize_ros1(js, js.__msgtype__))
            feet = feet_msg(store, [float(i)] * 4)
            writer.write(conns["/spot/status/feet", caller], ns + 1000, store.serialize_ros1(feet, feet.__msgtype__))
    rec = read_bag(path)
    np.testing.assert_array_equal(rec.signal("joint.hl_hy.position"), np.arange(10.0))
    np.testing.assert_array_equal(rec.signal("foot.hr.position_rt_body.x"), np.arange(10.0))
    assert len(rec.meta.extra["gaps"]) == 1 and list(rec.segments()) == [(0, 5), (5, 10)]


def test_joint_prefix_option(tmp_path: Path) -> None:
    path = write_spot_bag(small_recording(), tmp_path / "p.mcap", joint_prefix="spot/")
    assert read_bag(path, joint_prefix="spot/").n_signals == 71
    with pytest.raises(InputError, match="lack leg joints with prefix 'robot1/'"):
        read_bag(path, joint_prefix="robot1/")


# ------------------------------------------------------------------------------------------ labels
def labelled_pair(tmp_path: Path) -> Recording:
    return read_bag(write_spot_bag(small_recording(60), tmp_path / "l.bag"))  # 60 samples, 3.54 s


def test_labels_csv_relative_and_unlabelled_spans(tmp_path: Path) -> None:
    rec = labelled_pair(tmp_path)
    f = tmp_path / "l.csv"
    f.write_text("# comment\nstart,end,terrain\n0,1.2,grass\n2.4,3.0,gravel\n")
    (out,) = label_recordings([rec], read_labels(f))
    rel = rec.time - rec.time[0]
    expected = np.where(rel < 1.2, "grass", np.where((rel >= 2.4) & (rel < 3.0), "gravel", ""))
    assert out.labels is not None and list(out.labels) == list(expected)
    assert out.meta.extra["clock"] == "relative"


def test_labels_yaml_absolute_with_clock_key(tmp_path: Path) -> None:
    rec = labelled_pair(tmp_path)
    f = tmp_path / "l.yaml"
    t0 = float(rec.time[0])
    f.write_text(f"clock: absolute\nintervals:\n  - {{start: {t0 + 1.0!r}, end: {t0 + 2.0!r}, terrain: sand}}\n")
    (out,) = label_recordings([rec], read_labels(f))
    rel = rec.time - t0
    assert out.labels is not None
    assert list(out.labels) == ["sand" if 1.0 <= r < 2.0 else "" for r in rel]
    f.write_text(f"- {{start: {t0 + 1.0!r}, end: {t0 + 2.0!r}, terrain: sand}}\n")  # detected: absolute
    (again,) = label_recordings([rec], read_labels(f))
    assert again.meta.extra["clock"] == "absolute" and list(again.labels) == list(out.labels)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "text", "problem"),
    [
        ("o.csv", "start,end,terrain\n0,2,grass\n1.5,3,sand\n", "overlap"),
        ("r.csv", "start,end,terrain\n0,20,grass\n", "out of range"),
        ("r.yaml", "clock: relative\nintervals: [{start: -1, end: 1, terrain: grass}]\n", "out of range"),
        ("c.csv", "begin,end,terrain\n0,2,grass\n", "needs columns"),
        ("u.json", '[{"start": 0, "end": 1, "terrain": "grass"}]', "unknown labels format"),
        ("b.yaml", "start: 0\n", "must be a list"),
        ("e.csv", "start,end,terrain\n2,1,grass\n", "start < end"),
    ],
)
def test_bad_labels_are_one_line_errors(tmp_path: Path, name: str, text: str, problem: str) -> None:
    rec = labelled_pair(tmp_path)
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(InputError, match=problem) as err:
        label_recordings([rec], read_labels(f))
    assert str(f) in str(err.value) and "\n" not in str(err.value)


def test_ambiguous_clock_must_be_stated(tmp_path: Path) -> None:
    src = small_recording(60)
    shifted = Recording.from_arrays(src.time - T0 + 1.0, values=src.values, names=src.names, meta=src.meta)
    rec = read_bag(write_spot_bag(shifted, tmp_path / "early.bag"))  # starts at 1 s: both clocks plausible
    f = tmp_path / "a.csv"
    f.write_text("start,end,terrain\n1.5,2.0,grass\n")
    with pytest.raises(InputError, match="clock"):
        label_recordings([rec], read_labels(f))
    f.write_text("start,end,terrain,clock\n1.5,2.0,grass,absolute\n")
    (out,) = label_recordings([rec], read_labels(f))
    assert out.labels is not None and int((out.labels == "grass").sum()) == round(0.5 * RATE)


# ------------------------------------------------------------------------------------------ simulator
@pytest.mark.sim
@pytest.mark.parametrize("name", ["sim.bag", "sim.mcap"])
def test_simulator_bag_ingests_to_the_simulators_recording(tmp_path: Path, name: str) -> None:
    pytest.importorskip("mujoco")
    from proprioterrain.sim.run import SimOptions, simulate

    sim = simulate("concrete", 1.0, 4.0, seed=1, options=SimOptions(jitter=0.004, drop=0.1))
    rec = read_bag(write_spot_bag(sim, tmp_path / name, time_offset=1000.0))
    np.testing.assert_allclose(rec.time - 1000.0, sim.time, rtol=0, atol=1e-9)
    shared = [n for n in rec.names if n in sim.names]
    assert len(shared) == rec.n_signals  # every ingested column is one the simulator made
    for col in shared:
        expected = sim.signal(col)
        if col in TERRAIN_COLS and col.split(".")[2] in ("ground_mu_est", "penetration_mean", "penetration_std"):
            expected = expected.astype(np.float32).astype(np.float64)  # float32 fields of TerrainState
        elif col.endswith(".contact"):
            expected = np.rint(expected)
        np.testing.assert_allclose(rec.signal(col), expected, rtol=1e-9, atol=1e-9, err_msg=col)


# ------------------------------------------------------------------------------------------ SDK .bddf
def write_bddf(path: Path, n: int) -> dict[str, np.ndarray]:
    """RobotStates with known values; returns the expected columns (poses computed with scipy)."""
    from bosdyn.api import geometry_pb2, robot_state_pb2
    from bosdyn.bddf import DataWriter, ProtobufSeriesWriter

    exp: dict[str, list[float]] = {}

    def put(name: str, v: float) -> None:
        exp.setdefault(name, []).append(v)

    sdk = [f"{leg}.{dof}" for leg in LEGS for dof in ("hx", "hy", "kn")]
    with path.open("wb") as fh, DataWriter(fh) as writer:
        series = ProtobufSeriesWriter(writer, robot_state_pb2.RobotState)
        for i in range(n):
            t = 1_700_000_000 + i * 0.06
            st = robot_state_pb2.RobotState()
            ks = st.kinematic_state
            ks.acquisition_timestamp.seconds = int(t)
            ks.acquisition_timestamp.nanos = round((t - int(t)) * 1e9)
            put("time", ks.acquisition_timestamp.seconds + ks.acquisition_timestamp.nanos * 1e-9)
            for k, name in enumerate([*reversed(sdk), "arm0.sh0"]):
                js = ks.joint_states.add(name=name)
                for q, qv in enumerate(("position", "velocity", "acceleration", "load")):
                    getattr(js, qv).value = 1000 * q + 10 * k + i
                    if name != "arm0.sh0":
                        put(f"joint.{name.replace('.', '_')}.{qv}", 1000 * q + 10 * k + i)
            for k, leg in enumerate(LEGS):
                fs = st.foot_state.add(contact=1 + (i + k) % 2)
                fs.foot_position_rt_body.x, fs.foot_position_rt_body.y, fs.foot_position_rt_body.z = k, i, -0.5
                ter = fs.terrain
                ter.ground_mu_est = 0.25 * k
                ter.frame_name = "odom"
                ter.foot_slip_distance_rt_frame.x = i / 64
                ter.foot_slip_velocity_rt_frame.y = k / 64
                ter.ground_contact_normal_rt_frame.z = 1.0
                ter.visual_surface_ground_penetration_mean = i / 128
                ter.visual_surface_ground_penetration_std = k / 128
                for a, v in zip("xyz", (k, i, -0.5), strict=True):
                    put(f"foot.{leg}.position_rt_body.{a}", v)
                put(f"foot.{leg}.contact", 1 + (i + k) % 2)
                put(f"foot.{leg}.ground_mu_est", 0.25 * k)
                for v3, vals in (
                    ("slip_distance", (i / 64, 0, 0)),
                    ("slip_velocity", (0, k / 64, 0)),
                    ("contact_normal", (0, 0, 1)),
                ):
                    for a, v in zip("xyz", vals, strict=True):
                        put(f"foot.{leg}.{v3}.{a}", v)
                put(f"foot.{leg}.penetration_mean", i / 128)
                put(f"foot.{leg}.penetration_std", k / 128)
            # frame tree rooted at body, as the robot sends it: body → odom, body → vision
            snap = ks.transforms_snapshot
            snap.child_to_parent_edge_map["body"].parent_frame_name = ""
            for frame, yaw, pos in (("odom", 0.1 * i, (i, 2.0, 0.5)), ("vision", -0.2 * i, (3.0, -i, 0.4))):
                rot = Rotation.from_euler("zyx", [yaw, 0.05, 0.02])
                inv = rot.inv()
                inv_pos = -inv.apply(pos)
                q = inv.as_quat()
                edge = snap.child_to_parent_edge_map[frame]
                edge.parent_frame_name = "body"
                edge.parent_tform_child.CopyFrom(
                    geometry_pb2.SE3Pose(
                        position=geometry_pb2.Vec3(x=inv_pos[0], y=inv_pos[1], z=inv_pos[2]),
                        rotation=geometry_pb2.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
                    )
                )
                for a, v in zip("xyz", pos, strict=True):
                    put(f"body.{frame}.position.{a}", v)
                qq = rot.as_quat()
                if qq[3] < 0:
                    qq = -qq
                for a, v in zip("xyzw", qq, strict=True):
                    put(f"body.{frame}.orientation.{a}", v)
                vel = getattr(ks, f"velocity_of_body_in_{frame}")
                vel.linear.x, vel.linear.y, vel.angular.z = 1.0 + i, 0.5, 0.1
                for kind, vals in (("linear", (1.0 + i, 0.5, 0.0)), ("angular", (0.0, 0.0, 0.1))):
                    for a, v in zip("xyz", vals, strict=True):
                        put(f"body.vel_{frame}.{kind}.{a}", v)
                if frame == "odom":
                    for kind, vals in (("linear", (1.0 + i, 0.5, 0.0)), ("angular", (0.0, 0.0, 0.1))):
                        for a, v in zip("xyz", rot.inv().apply(vals), strict=True):
                            put(f"body.vel_body.{kind}.{a}", v)
            series.write(int(t * 1e9), st)
    return {k: np.asarray(v) for k, v in exp.items()}


def test_bddf_every_value_lands_in_its_column(tmp_path: Path) -> None:
    pytest.importorskip("bosdyn.bddf")
    exp = write_bddf(tmp_path / "state.bddf", 8)
    rec = read_bddf(tmp_path / "state.bddf")
    np.testing.assert_allclose(rec.time, exp.pop("time"), rtol=0, atol=1e-6)
    assert set(rec.names) == set(exp) and rec.n_signals == 144
    for name, values in exp.items():
        got = rec.signal(name)
        if name.endswith(tuple(f"orientation.{a}" for a in "xyzw")):  # q and -q are the same rotation
            got = got * np.sign(rec.signal(name.rsplit(".", 1)[0] + ".w"))
        np.testing.assert_allclose(got, values, atol=1e-6, err_msg=name)
    assert rec.meta.extra["missing"] == [] and rec.meta.extra["format"] == "bosdyn bddf"


def test_bddf_without_bosdyn_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("bosdyn.bddf")
    write_bddf(tmp_path / "s.bddf", 2)
    monkeypatch.setitem(sys.modules, "bosdyn.bddf", None)
    with pytest.raises(InputError, match=r"s\.bddf: reading \.bddf logs needs bosdyn-core"):
        read_bddf(tmp_path / "s.bddf")


# ------------------------------------------------------------------------------------------ CLI
def test_cli_ingest_writes_one_parquet_per_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = small_recording(60)
    t = src.time.copy()
    t[30:] += 0.5
    gapped = Recording.from_arrays(t, values=src.values, names=src.names, meta=RecordingMeta(rate_hz=RATE))
    inputs = tmp_path / "in"
    inputs.mkdir()
    write_spot_bag(gapped, inputs / "a.bag")
    write_spot_bag(src, inputs / "b")  # ROS 2 bag folder
    labels = tmp_path / "l.csv"
    labels.write_text("start,end,terrain\n0,1,grass\n")
    code = main(["ingest", str(inputs), "--labels", str(labels), "--speed", "0.8", "--out", str(tmp_path / "out")])
    assert code == 0
    printed = capsys.readouterr().out
    assert "1 gap(s)" in printed and "absent: joint.*.acceleration" in printed
    a, b = read_recording(tmp_path / "out" / "a.parquet"), read_recording(tmp_path / "out" / "b.parquet")
    assert a.meta.speed == 0.8 and a.n_signals == 119 and b.n_signals == 71
    assert a.meta.rate_hz == pytest.approx(RATE) and len(list(a.segments())) == 2
    assert a.labels is not None and set(a.labels) == {"grass", ""}
    np.testing.assert_array_equal(b.signal("joint.fr_kn.load"), src.signal("joint.fr_kn.load"))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.parquet", "b.parquet"]


def _truncated(tmp_path: Path, name: str) -> Path:
    good = write_spot_bag(small_recording(200), tmp_path / ("full" + Path(name).suffix))
    data = good.read_bytes()
    good.unlink()
    bad = tmp_path / name
    bad.write_bytes(data[: len(data) // 2])
    return bad


def _empty_bag(tmp_path: Path) -> Path:
    path = tmp_path / "empty.bag"
    with Writer1(path) as writer:
        writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=typestore_for("terrain"))
    return path


def _no_joints(tmp_path: Path) -> Path:
    store = typestore_for("terrain")
    return write_messages(tmp_path / "nojoints.bag", [("/spot/odometry", odom_msg(store, 10**18, 0.0))], [10**18])


def _text(name: str) -> Callable[[Path], Path]:
    def make(tmp_path: Path) -> Path:
        path = tmp_path / name
        path.write_text("this is not a bag\n" * 50)
        return path

    return make


def _zero(tmp_path: Path) -> Path:
    path = tmp_path / "zero.bag"
    path.touch()
    return path


def _labels(text: str, name: str = "l.csv") -> Callable[[Path], tuple[Path, list[str]]]:
    def make(tmp_path: Path) -> tuple[Path, list[str]]:
        bag = write_spot_bag(small_recording(60), tmp_path / "ok.bag")
        labels = tmp_path / name
        labels.write_text(text)
        return labels, [str(bag), "--labels", str(labels)]

    return make


def _plain(
    make: Callable[[Path], Path], *extra: str, alongside: bool = True
) -> Callable[[Path], tuple[Path, list[str]]]:
    def wrap(tmp_path: Path) -> tuple[Path, list[str]]:
        path = make(tmp_path)
        if not alongside:
            return path, [str(path), *extra]
        good = write_spot_bag(small_recording(), tmp_path / "good.bag")  # a good input alongside: not written
        return path, [str(good), str(path), *extra]

    return wrap


BAD_INPUTS = {
    "truncated ros1 bag": (_plain(lambda p: _truncated(p, "trunc.bag")), "trunc.bag"),
    "truncated mcap": (_plain(lambda p: _truncated(p, "trunc.mcap")), "trunc.mcap"),
    "truncated db3": (_plain(lambda p: _truncated(p, "trunc.db3")), "trunc.db3"),
    "empty bag": (_plain(_empty_bag), "no messages"),
    "zero-byte file": (_plain(_zero), "file is empty"),
    "text named .bag": (_plain(_text("fake.bag")), "not a readable bag"),
    "text file": (_plain(_text("notes.txt")), "not a bag"),
    "no joint states": (_plain(_no_joints), "no sensor_msgs/msg/JointState"),
    "wrong type on chosen topic": (
        _plain(
            lambda p: write_spot_bag(small_recording(), p / "wrong.bag"),
            "--topic-joints",
            "/spot/odometry",
            alongside=False,
        ),
        "has message type nav_msgs/msg/Odometry",
    ),
    "overlapping labels": (_labels("start,end,terrain\n0,2,a\n1,3,b\n"), "overlap"),
    "out-of-range labels": (_labels("start,end,terrain\n0,99,a\n"), "out of range"),
    "unknown labels format": (_labels("start end terrain\n", "l.txt"), "unknown labels format"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_exits_non_zero_with_one_line_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    make, problem = BAD_INPUTS[case]
    named, args = make(tmp_path)
    out = tmp_path / "out"
    code = main(["ingest", *args, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "\n" not in err and str(named) in err and problem in err, err
    assert not out.exists() or not any(out.iterdir())


# ------------------------------------------------------------------------------------------ benchmark
def test_benchmark_smoke(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location(
        "bench_ingest", Path(__file__).parents[1] / "benchmarks" / "bench_ingest.py"
    )
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--minutes", "0.05", "--repeats", "1", "--json", str(tmp_path / "b.json")]) == 0
    result = json.loads((tmp_path / "b.json").read_text())
    assert result["messages"] == 4 * result["samples"] and result["mismatched_signals"] == []
    assert result["ours_msgs_per_s"] > 0 and result["speedup"] > 0
