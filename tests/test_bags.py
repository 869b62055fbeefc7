"""``write_spot_bag``: real bags in every format, read back with rosbags' own reader (not with our ingest)."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from proprioterrain.errors import InputError
from proprioterrain.signals import Recording, RecordingMeta
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.msgs import typestore_for

DRIVER_NAMES = [
    f"{leg}_{dof}"
    for leg in ("front_left", "front_right", "rear_left", "rear_right")
    for dof in ("hip_x", "hip_y", "knee")
]
OURS = [f"{leg}_{dof}" for leg in ("fl", "fr", "hl", "hr") for dof in ("hx", "hy", "kn")]
T0 = 1_700_000_000.25
RATE = 50.0 / 3.0


def small_recording(n: int = 12, *, with_terrain: bool = True) -> Recording:
    """Every column a distinct, float32-exact value (column number + sample/64)."""
    cols: dict[str, Any] = {}
    names = [f"joint.{j}.{q}" for j in OURS for q in ("position", "velocity", "load")]
    for leg in ("fl", "fr", "hl", "hr"):
        names += [f"foot.{leg}.position_rt_body.{a}" for a in "xyz"]
        if with_terrain:
            names += [f"foot.{leg}.ground_mu_est", f"foot.{leg}.penetration_mean", f"foot.{leg}.penetration_std"]
            names += [
                f"foot.{leg}.{v}.{a}" for v in ("slip_distance", "slip_velocity", "contact_normal") for a in "xyz"
            ]
    names += [f"body.odom.position.{a}" for a in "xyz"]
    names += [f"body.vel_odom.{k}.{a}" for k in ("linear", "angular") for a in "xyz"]
    i = np.arange(n)
    for j, name in enumerate(names):
        cols[name] = (j + 1) + i / 64
    for k, leg in enumerate(("fl", "fr", "hl", "hr")):
        cols[f"foot.{leg}.contact"] = ((i + k) % 3).astype(float)
    yaw = 0.1 * i
    for a, v in zip("xyzw", (0 * yaw, 0 * yaw, np.sin(yaw / 2), np.cos(yaw / 2)), strict=True):
        cols[f"body.odom.orientation.{a}"] = v
    return Recording.from_arrays(T0 + i / RATE, cols, meta=RecordingMeta(rate_hz=RATE))


def read_all(path: Path, default: bool = False) -> dict[str, list[tuple[int, Any]]]:
    store = typestore_for("ros2") if default else None
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path], default_typestore=store) as reader:
        for conn, ts, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ts, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@pytest.mark.parametrize(
    ("name", "kwargs", "prefix"),
    [
        ("run.bag", {}, ""),
        ("run.bag", {"compression": "lz4"}, ""),
        ("run.mcap", {"namespace": "spot"}, "/spot"),
        ("run.db3", {"namespace": "robot1", "joint_prefix": "robot1/"}, "/robot1"),
        ("run", {"namespace": ""}, ""),
        ("run", {"storage": "mcap", "namespace": "spot"}, "/spot"),
    ],
)
def test_topics_types_and_values(tmp_path: Path, name: str, kwargs: dict[str, Any], prefix: str) -> None:
    rec = small_recording()
    path = write_spot_bag(rec, tmp_path / name, **kwargs)
    assert path == tmp_path / name and path.exists()
    ros1 = name.endswith(".bag")
    topics = (
        {
            "joints": "/joint_states",
            "feet": "/spot/status/feet",
            "odom": "/spot/odometry",
            "twist": "/spot/odometry/twist",
        }
        if ros1
        else {
            "joints": f"{prefix}/joint_states",
            "feet": f"{prefix}/status/feet",
            "odom": f"{prefix}/odometry",
            "twist": f"{prefix}/odometry/twist",
        }
    )
    msgs = read_all(path)
    assert set(msgs) == set(topics.values())
    stamps = np.rint(rec.time * 1e9).astype(np.int64)
    for key, topic in topics.items():
        assert len(msgs[topic]) == len(rec), key
    for i in (0, 7, len(rec) - 1):
        ts, js = msgs[topics["joints"]][i]
        assert ts == stamps[i] and stamp_ns(js) == stamps[i]
        assert list(js.name) == [kwargs.get("joint_prefix", "") + n for n in DRIVER_NAMES]
        for k, ours in enumerate(OURS):
            assert js.position[k] == rec.signal(f"joint.{ours}.position")[i]
            assert js.velocity[k] == rec.signal(f"joint.{ours}.velocity")[i]
            assert js.effort[k] == rec.signal(f"joint.{ours}.load")[i]
        ts_feet, feet = msgs[topics["feet"]][i]
        assert ts < ts_feet < stamps[i] + 1_000_000  # received right after the joint states
        assert len(feet.states) == 4
        for k, leg in enumerate(("fl", "fr", "hl", "hr")):
            st = feet.states[k]
            assert st.foot_position_rt_body.y == rec.signal(f"foot.{leg}.position_rt_body.y")[i]
            assert st.contact == rec.signal(f"foot.{leg}.contact")[i]
            if ros1:
                assert st.terrain.ground_mu_est == rec.signal(f"foot.{leg}.ground_mu_est")[i]
                assert st.terrain.foot_slip_velocity_rt_frame.z == rec.signal(f"foot.{leg}.slip_velocity.z")[i]
                assert st.terrain.ground_contact_normal_rt_frame.x == rec.signal(f"foot.{leg}.contact_normal.x")[i]
                assert st.terrain.visual_surface_ground_penetration_std == rec.signal(f"foot.{leg}.penetration_std")[i]
            else:
                assert not hasattr(st, "terrain")
        _, odom = msgs[topics["odom"]][i]
        assert stamp_ns(odom) == stamps[i]
        assert odom.pose.pose.position.z == rec.signal("body.odom.position.z")[i]
        assert odom.pose.pose.orientation.w == rec.signal("body.odom.orientation.w")[i]
        assert odom.twist.twist.angular.y == rec.signal("body.vel_odom.angular.y")[i]
        _, tw = msgs[topics["twist"]][i]
        assert stamp_ns(tw) == stamps[i]
        assert tw.twist.twist.linear.x == rec.signal("body.vel_odom.linear.x")[i]


def test_ros1_md5_sums_are_the_drivers(tmp_path: Path) -> None:
    new = write_spot_bag(small_recording(), tmp_path / "new.bag")
    old = write_spot_bag(small_recording(with_terrain=False), tmp_path / "old.bag", footstate_layout="legacy")
    with AnyReader([new]) as reader:
        md5 = {c.topic: c.digest for c in reader.connections}
    assert md5["/spot/status/feet"] == "8d803aa327217b778d3c15f2d99f2de9"
    with AnyReader([old]) as reader:
        md5 = {c.topic: c.digest for c in reader.connections}
        feet = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic.endswith("feet")]
    assert md5["/spot/status/feet"] == "6bad9df4582060c21e7bde863865e1cb"
    assert not hasattr(feet[0].states[0], "terrain")


def test_missing_signals_are_written_as_zeros(tmp_path: Path) -> None:
    rec = Recording.from_arrays(T0 + np.arange(5) / RATE, {"joint.fl_kn.position": np.arange(5) + 1.0})
    msgs = read_all(write_spot_bag(rec, tmp_path / "sparse.bag"))
    js = msgs["/joint_states"][3][1]
    assert js.position[2] == 4.0 and js.position[0] == 0.0 and not np.any(js.velocity)
    assert msgs["/spot/status/feet"][3][1].states[1].terrain.ground_mu_est == 0.0
    assert msgs["/spot/odometry"][3][1].pose.pose.orientation.w == 0.0


@pytest.mark.parametrize("name", ["humble.db3", "humble"])
def test_humble_sqlite_embeds_no_definitions(tmp_path: Path, name: str) -> None:
    path = write_spot_bag(small_recording(), tmp_path / name, embed_definitions=False)
    db = path if path.is_file() else path / f"{name}.db3"
    con = sqlite3.connect(db)
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    schema = con.execute("SELECT schema_version, ros_distro FROM schema").fetchone()
    con.close()
    assert "message_definitions" not in tables and schema == (3, "humble")
    with pytest.raises(Exception, match="no type definitions"):
        read_all(path)
    msgs = read_all(path, default=True)  # readable with the shipped definitions
    assert len(msgs["/spot/status/feet"]) == 12


def test_bad_requests_leave_nothing(tmp_path: Path) -> None:
    rec = small_recording()
    with pytest.raises(InputError, match="ros1"):
        write_spot_bag(rec, tmp_path / "x.bag", driver="ros2")
    with pytest.raises(InputError, match="ROS 1 bags only"):
        write_spot_bag(rec, tmp_path / "x.mcap", compression="bz2")
    with pytest.raises(InputError, match="sqlite3"):
        write_spot_bag(rec, tmp_path / "x.mcap", embed_definitions=False)
    (tmp_path / "taken").mkdir()
    with pytest.raises(InputError, match="exists"):
        write_spot_bag(rec, tmp_path / "taken")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
    assert not any((tmp_path / "taken").iterdir())


def test_existing_file_is_replaced_atomically(tmp_path: Path) -> None:
    target = tmp_path / "run.mcap"
    target.write_bytes(b"old")
    write_spot_bag(small_recording(), target)
    assert len(read_all(target)["/spot/joint_states"]) == 12
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]
