"""The ``spot_msgs`` message definitions the Spot drivers publish, shipped as text.

Bags embed their own definitions, and a reader should use those; these texts exist for the cases where a bag
embeds none (Humble-era ROS 2 ``.db3`` files) and for writing driver-identical bags. Field order is the wire
format, so the texts follow the drivers field for field:

- ROS 1 ``spot_ros`` since 2022-02-24: ``FootState`` carries a ``TerrainState terrain`` block;
- ROS 1 ``spot_ros`` before that ("legacy"): ``FootState`` is position + contact only;
- ROS 2 ``spot_ros2``: ``FootState`` is position + contact only.

A typestore holds one definition per type name, so each layout is registered into its own store
(:func:`typestore_for`).

The mobility outputs (issue 13) need three more types, kept here as the one copy of their text too: the ROS 1
driver's ``spot_msgs/TerrainParams`` and the request and response of its ``spot_msgs/SetTerrainParams`` service
(``/spot/terrain_params``), and Nav2's ``nav2_msgs/SpeedLimit``, which no wheel provides (:func:`mobility_typestore`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

__all__ = [
    "FOOT_STATE",
    "FOOT_STATE_ARRAY",
    "FOOT_STATE_LEGACY",
    "FOOT_STATE_ROS2",
    "MOBILITY_DEFINITIONS",
    "NAV2_DEFINITIONS",
    "SPEED_LIMIT",
    "TERRAIN_PARAMS",
    "TERRAIN_STATE",
    "FootStateLayout",
    "blank_message",
    "definitions",
    "mobility_typestore",
    "register_spot_msgs",
    "typestore_for",
]

FootStateLayout = Literal["terrain", "legacy", "ros2"]
"""Which ``FootState`` definition: ROS 1 with the terrain block, ROS 1 before it (legacy), or ROS 2."""

_CONTACT_CONSTANTS = """\
uint8 CONTACT_UNKNOWN=0
uint8 CONTACT_MADE=1
uint8 CONTACT_LOST=2
"""

FOOT_STATE = (
    _CONTACT_CONSTANTS
    + """
geometry_msgs/Point foot_position_rt_body
uint8 contact
spot_msgs/TerrainState terrain
"""
)

FOOT_STATE_LEGACY = (
    _CONTACT_CONSTANTS
    + """
geometry_msgs/Point foot_position_rt_body
uint8 contact
"""
)

FOOT_STATE_ROS2 = FOOT_STATE_LEGACY

TERRAIN_STATE = """\
float32 ground_mu_est
string frame_name
geometry_msgs/Vector3 foot_slip_distance_rt_frame
geometry_msgs/Vector3 foot_slip_velocity_rt_frame
geometry_msgs/Vector3 ground_contact_normal_rt_frame
float32 visual_surface_ground_penetration_mean
float32 visual_surface_ground_penetration_std
"""

FOOT_STATE_ARRAY = """\
spot_msgs/FootState[] states
"""


TERRAIN_PARAMS = """\
uint8 GRATED_SURFACES_MODE_UNKNOWN=0
uint8 GRATED_SURFACES_MODE_OFF=1
uint8 GRATED_SURFACES_MODE_ON=2
uint8 GRATED_SURFACES_MODE_AUTO=3
float32 ground_mu_hint
uint8 grated_surfaces_mode
"""
"""``spot_msgs/TerrainParams`` of ``spot_ros`` (ROS 1), the request of ``spot_msgs/SetTerrainParams``."""

SET_TERRAIN_PARAMS_REQUEST = """\
spot_msgs/TerrainParams terrain_params
"""

SET_TERRAIN_PARAMS_RESPONSE = """\
bool success
string message
"""

SPEED_LIMIT = """\
std_msgs/Header header
bool percentage
float64 speed_limit
"""
"""Nav2's ``nav2_msgs/msg/SpeedLimit``: ``speed_limit`` in percent of the maximum if ``percentage``, else m/s;
0 means no limit."""

NAV2_DEFINITIONS = {"nav2_msgs/msg/SpeedLimit": SPEED_LIMIT}
"""The ``nav2_msgs`` interface package the project builds for ROS 2: SpeedLimit only."""

MOBILITY_DEFINITIONS = {
    "spot_msgs/msg/TerrainParams": TERRAIN_PARAMS,
    "spot_msgs/msg/SetTerrainParamsRequest": SET_TERRAIN_PARAMS_REQUEST,
    "spot_msgs/msg/SetTerrainParamsResponse": SET_TERRAIN_PARAMS_RESPONSE,
    **NAV2_DEFINITIONS,
}
"""Every type of the mobility outputs, by ROS 2 style name (the service's halves as messages)."""


def definitions(layout: FootStateLayout) -> dict[str, str]:
    """Message type name (ROS 2 style, ``spot_msgs/msg/X``) → definition text for ``layout``."""
    defs = {"spot_msgs/msg/FootStateArray": FOOT_STATE_ARRAY}
    if layout == "terrain":
        defs["spot_msgs/msg/FootState"] = FOOT_STATE
        defs["spot_msgs/msg/TerrainState"] = TERRAIN_STATE
    elif layout in ("legacy", "ros2"):
        defs["spot_msgs/msg/FootState"] = FOOT_STATE_LEGACY
    else:
        raise ValueError(f"unknown spot_msgs layout {layout!r} (use terrain, legacy or ros2)")
    return defs


def register_spot_msgs(typestore: Typestore, layout: FootStateLayout = "terrain") -> Typestore:
    """Register the ``spot_msgs`` types of ``layout`` in ``typestore`` (in place) and return it."""
    types = {}
    for name, text in definitions(layout).items():
        types.update(get_types_from_msg(text, name))
    typestore.register(types)
    return typestore


def typestore_for(layout: FootStateLayout) -> Typestore:
    """A fresh typestore with the standard messages of the driver's ROS, the ``spot_msgs`` of ``layout`` and
    Nav2's ``SpeedLimit`` (:data:`NAV2_DEFINITIONS`, a terrain output).

    ROS 1 layouts (``terrain``, ``legacy``) use the Noetic store, ``ros2`` the Humble store (spot_ros2's
    documented distro).
    """
    store = register_spot_msgs(get_typestore(Stores.ROS2_HUMBLE if layout == "ros2" else Stores.ROS1_NOETIC), layout)
    types = {}
    for name, text in NAV2_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


_NUMPY_TYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
    "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}  # fmt: skip


def _blank_field(store: Typestore, node: tuple[Any, Any]) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        name = detail[0]
        if name == "string":
            return ""
        return False if name == "bool" else 0.0 if name.startswith("float") else 0
    if kind == Nodetype.NAME:
        return blank_message(store, detail)
    sub, length = detail
    count = length if kind == Nodetype.ARRAY else 0
    if sub[0] == Nodetype.BASE and sub[1][0] in _NUMPY_TYPES:
        return np.zeros(count, dtype=_NUMPY_TYPES[sub[1][0]])
    return [_blank_field(store, sub) for _ in range(count)]


def blank_message(store: Typestore, msgtype: str) -> Any:
    """A ``msgtype`` message of ``store`` with every field zero, empty or blank, to fill attribute by attribute as
    a rospy or rclpy message is (one builder for the nodes' messages and the recorded ones)."""
    _, fields = store.fielddefs[msgtype]
    return store.types[msgtype](**{name: _blank_field(store, node) for name, node in fields})


def mobility_typestore() -> Typestore:
    """The ROS 1 (Noetic) store with :data:`MOBILITY_DEFINITIONS` registered."""
    store = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    for name, text in MOBILITY_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
