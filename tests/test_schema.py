"""The Spot signal scheme: the 144 signals of the interface notes, once, and what derives from it."""

from __future__ import annotations

from proprioterrain.schema import DRIVER_JOINTS, FOOT_FIELDS, JOINTS, MSGTYPES, SIGNAL_GROUPS, SIGNALS, group_signals
from proprioterrain.sim.sensors import SIGNAL_NAMES


def test_144_unique_signals_in_the_documented_groups() -> None:
    assert len(SIGNALS) == 144 and len(set(SIGNALS)) == 144
    sizes = {group: len(names) for group, names in SIGNAL_GROUPS.items()}
    assert sizes == {
        "joint.*.position": 12,
        "joint.*.velocity": 12,
        "joint.*.acceleration": 12,
        "joint.*.load": 12,
        "foot.*.position_rt_body": 12,
        "foot.*.contact": 4,
        "foot.*.terrain": 48,
        "body.odom": 7,
        "body.vision": 7,
        "body.vel_odom": 6,
        "body.vel_vision": 6,
        "body.vel_body": 6,
    }
    assert SIGNALS[:2] == ("joint.fl_hx.position", "joint.fl_hy.position")
    assert "foot.hr.penetration_std" in SIGNALS and "foot.fl.slip_velocity.z" in SIGNALS
    assert group_signals("body.odom")[-1] == "body.odom.orientation.w"


def test_driver_joint_names_map_to_ours_in_driver_order() -> None:
    assert list(DRIVER_JOINTS)[:4] == ["front_left_hip_x", "front_left_hip_y", "front_left_knee", "front_right_hip_x"]
    assert DRIVER_JOINTS["rear_right_knee"] == "hr_kn"
    assert tuple(DRIVER_JOINTS.values()) == JOINTS
    assert len(FOOT_FIELDS) == 16
    assert MSGTYPES["feet"] == "spot_msgs/msg/FootStateArray"


def test_the_simulated_columns_are_the_ros1_driver_signals() -> None:
    assert len(SIGNAL_NAMES) == 119 and set(SIGNAL_NAMES) <= set(SIGNALS)
    absent = set(SIGNALS) - set(SIGNAL_NAMES)
    assert absent == {
        *SIGNAL_GROUPS["joint.*.acceleration"],
        *SIGNAL_GROUPS["body.vision"],
        *SIGNAL_GROUPS["body.vel_vision"],
    }
