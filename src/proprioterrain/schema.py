"""The Spot signal scheme, declared once: legs, joints, the 144 signals, and the driver streams that carry them.

Everything that names a signal or a driver field (ingest, bag writing, the ROS nodes, the simulator) reads it
from here, so renaming a signal is one edit. Core level: no ROS, rosbags or file access.

Signal names follow the Spot interface notes: ``joint.<leg>_<dof>.<quantity>``, ``foot.<leg>.<field>``,
``body.<frame>.{position,orientation}.*`` and ``body.vel_<frame>.{linear,angular}.*``.
"""

from __future__ import annotations

__all__ = [
    "AXES",
    "CONTACT_MADE",
    "DOFS",
    "DRIVER_JOINTS",
    "FOOT_FIELDS",
    "JOINTS",
    "JOINT_QUANTITIES",
    "JOINT_STATE_FIELDS",
    "LEGS",
    "MSGTYPES",
    "POSE_FRAMES",
    "ROS1_TOPICS",
    "ROS2_TOPICS",
    "SIGNALS",
    "SIGNAL_GROUPS",
    "STREAMS",
    "TERRAIN_FIELDS",
    "TERRAIN_SIGNALS",
    "TERRAIN_VECTORS",
    "group_signals",
]

AXES = ("x", "y", "z")

# ---------------------------------------------------------------- legs and joints
LEGS = ("fl", "fr", "hl", "hr")
"""Our leg names, in the drivers' foot order (FootStateArray.states[i] is LEGS[i])."""
DOFS = ("hx", "hy", "kn")
JOINTS = tuple(f"{leg}_{dof}" for leg in LEGS for dof in DOFS)
"""Our 12 joint names (``fl_hx`` ...), in driver order."""
_DRIVER_LEG = {"fl": "front_left", "fr": "front_right", "hl": "rear_left", "hr": "rear_right"}
_DRIVER_DOF = {"hx": "hip_x", "hy": "hip_y", "kn": "knee"}
DRIVER_JOINTS: dict[str, str] = {
    f"{_DRIVER_LEG[leg]}_{_DRIVER_DOF[dof]}": f"{leg}_{dof}" for leg in LEGS for dof in DOFS
}
"""Driver joint name (``front_left_hip_x`` ...) → our joint name (``fl_hx`` ...), in driver order."""

JOINT_QUANTITIES = ("position", "velocity", "acceleration", "load")
"""Per-joint quantities of the SDK's ``JointState`` (``load`` is the motor torque)."""
JOINT_STATE_FIELDS = {"position": "position", "velocity": "velocity", "load": "effort"}
"""Our quantity → ``sensor_msgs/JointState`` field, for the quantities the ROS drivers publish (no acceleration)."""

# ---------------------------------------------------------------- feet
CONTACT_MADE = 1.0
"""``foot.<leg>.contact`` of a foot in contact (the SDK's ``CONTACT_MADE``; 2 is lost, 0 unknown)."""
TERRAIN_FIELDS = {
    "ground_mu_est": "ground_mu_est",
    "slip_distance": "foot_slip_distance_rt_frame",
    "slip_velocity": "foot_slip_velocity_rt_frame",
    "contact_normal": "ground_contact_normal_rt_frame",
    "penetration_mean": "visual_surface_ground_penetration_mean",
    "penetration_std": "visual_surface_ground_penetration_std",
}
"""Our terrain-block field → the ``TerrainState`` (ROS) / ``FootState.TerrainState`` (SDK) field, in order."""
TERRAIN_VECTORS = ("slip_distance", "slip_velocity", "contact_normal")
"""The terrain fields that are 3-vectors (one signal per axis); the others are scalars."""
TERRAIN_SIGNALS = tuple(
    name for ours in TERRAIN_FIELDS for name in ([f"{ours}.{a}" for a in AXES] if ours in TERRAIN_VECTORS else [ours])
)
"""Per-foot terrain-block signal suffixes (``ground_mu_est``, ``slip_distance.x`` ...), in order."""
FOOT_FIELDS = (*(f"position_rt_body.{a}" for a in AXES), "contact", *TERRAIN_SIGNALS)
"""All 16 per-foot signal suffixes, in order."""

# ---------------------------------------------------------------- body
POSE_FRAMES = ("odom", "vision")
"""Frames the body pose is given in; velocities also come in ``body`` (rotated into the trunk frame)."""


# ---------------------------------------------------------------- the 144 signals
def _signal_groups() -> dict[str, tuple[str, ...]]:
    groups: dict[str, tuple[str, ...]] = {}
    for q in JOINT_QUANTITIES:
        groups[f"joint.*.{q}"] = tuple(f"joint.{j}.{q}" for j in JOINTS)
    groups["foot.*.position_rt_body"] = tuple(f"foot.{leg}.position_rt_body.{a}" for leg in LEGS for a in AXES)
    groups["foot.*.contact"] = tuple(f"foot.{leg}.contact" for leg in LEGS)
    groups["foot.*.terrain"] = tuple(f"foot.{leg}.{s}" for leg in LEGS for s in TERRAIN_SIGNALS)
    for frame in POSE_FRAMES:
        groups[f"body.{frame}"] = (
            *(f"body.{frame}.position.{a}" for a in AXES),
            *(f"body.{frame}.orientation.{a}" for a in (*AXES, "w")),
        )
    for frame in (*POSE_FRAMES, "body"):
        groups[f"body.vel_{frame}"] = tuple(f"body.vel_{frame}.{k}.{a}" for k in ("linear", "angular") for a in AXES)
    return groups


SIGNAL_GROUPS = _signal_groups()
"""The signal names by group (``joint.*.load``, ``foot.*.terrain``, ``body.vel_odom`` ...), in canonical order."""
SIGNALS = tuple(name for names in SIGNAL_GROUPS.values() for name in names)
"""The 144 signal names, in the canonical order ingested recordings use."""


def group_signals(*groups: str) -> tuple[str, ...]:
    """The signals of ``groups`` (keys of :data:`SIGNAL_GROUPS`), group after group."""
    return tuple(name for group in groups for name in SIGNAL_GROUPS[group])


# ---------------------------------------------------------------- driver streams (spot-interface notes)
STREAMS = ("joints", "feet", "odometry", "twist")
"""The four driver streams, in the order a driver callback publishes them."""
MSGTYPES = {
    "joints": "sensor_msgs/msg/JointState",
    "feet": "spot_msgs/msg/FootStateArray",
    "odometry": "nav_msgs/msg/Odometry",
    "twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
}
"""Message type of each driver stream (rosbags' ROS 2 style names; ROS 1 drops the ``/msg``)."""
ROS1_TOPICS = {
    "joints": "/joint_states",
    "feet": "/spot/status/feet",
    "odometry": "/spot/odometry",
    "twist": "/spot/odometry/twist",
}
"""Topic names of ROS 1 ``spot_ros``."""
ROS2_TOPICS = {
    "joints": "joint_states",
    "feet": "status/feet",
    "odometry": "odometry",
    "twist": "odometry/twist",
}
"""Topic names of ROS 2 ``spot_ros2``, relative to the robot's namespace (``/<ns>/joint_states``)."""
