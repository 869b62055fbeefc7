"""The ROS 2 terrain node (rclpy, Fast DDS) on the ``spot_ros2`` driver's topics.

Subscribes with sensor-data QoS (best effort) to ``<ns>/joint_states`` (``sensor_msgs/JointState``),
``<ns>/status/feet`` (``spot_msgs/FootStateArray``) and ``<ns>/odometry/twist``
(``geometry_msgs/TwistWithCovarianceStamped``); publishes, reliably, ``<ns>/terrain/label`` (``std_msgs/String``),
``<ns>/terrain/probabilities`` (``std_msgs/Float32MultiArray``; one dimension whose label is the comma-separated
class names), ``<ns>/terrain/cost`` (``std_msgs/Float32``) and ``<ns>/terrain/reason`` (``std_msgs/String``,
empty when the label is trustworthy). ``<ns>`` is the root by default (``spot_ros2`` without a ``spot_name``).

ROS parameters (initialised from the command line, overridable with ``--ros-args -p name:=value``): ``model``,
``namespace``, ``joint_states_topic``, ``feet_topic``, ``twist_topic``, ``label_topic``, ``probabilities_topic``,
``cost_topic``, ``reason_topic`` (empty = the default under the namespace), ``burst_window`` (s) and ``smoothing``
(empty = the filter the model file records, if any; ``none`` = off). With smoothing on, the topics above stay
the raw per-window outputs and ``<ns>/terrain/filtered/label`` and ``<ns>/terrain/filtered/probabilities``
carry the smoothed ones (the Bayes filter walks its distance from the odometry twist).

The terrain map (:class:`~proprioterrain.spot.ros.common.NodeMap`, off with ``--no-map``): the pose comes from
``<ns>/odometry`` (``nav_msgs/Odometry``); ``<ns>/terrain/map/cost`` (traversability 0–100, −1 unknown) and
``<ns>/terrain/map/class`` (index of the terrain in the model's classes, −1 unvisited) are published as
``nav_msgs/OccupancyGrid`` (reliable, transient local: a late subscriber gets the last grid) at ``--map-rate`` Hz.

The service ``~/reload_model`` (``std_srvs/srv/Trigger``) and SIGHUP load the model file again; a replaced file
is loaded by itself (:class:`~proprioterrain.spot.ros.common.NodeCore` decides, refuses a bad file and says so).

Mobility: on each decided terrain change (:class:`~proprioterrain.mobility.HintDecider`) the node publishes
the hint on ``<ns>/terrain/mobility_hint`` (``std_msgs/String``, JSON; spot_ros2 has no terrain-parameters
service, so a user forwards it into a ``robot_command`` goal's mobility params, see ``docs/mobility.md``) and a
``nav2_msgs/SpeedLimit`` (m/s) on ``/speed_limit`` for Nav2's controller server, both reliable and transient-local
(a late subscriber gets the last decisions). Parameters ``profiles``, ``mobility_hint_topic``,
``speed_limit_topic``, ``min_probability``, ``min_duration``, ``min_interval``.

Needs the ROS 2 wheels and the ``spot_msgs`` and ``nav2_msgs`` interface packages in the interpreter's
environment (``make ros2``).
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

from proprioterrain.errors import InputError
from proprioterrain.io import load_profiles
from proprioterrain.mobility import Decision
from proprioterrain.spot.ros.common import (
    MapConfig,
    NodeConfig,
    NodeCore,
    NodeMap,
    Output,
    Problem,
    grid_message,
    load_classifier,
    make_decider,
    mobility_hint_json,
    probability_layout,
    smoothed,
    speed_limit_message,
    with_overrides,
)

__all__ = ["MAX_TRANSIT", "main", "message_time"]

NODE_NAME = "proprioterrain_terrain"


MAX_TRANSIT = 1.0
"""Seconds of a message's way to this node's middleware counted at most: two computers' clocks may differ."""


def message_time(info: Any, monotonic: float, wall_ns: int) -> float:
    """When the driver published a message, on :class:`NodeCore`'s monotonic clock: now (``monotonic``) less the
    message's age by the middleware's ``MessageInfo`` (system time, ns): how long it waited since received
    (``received_timestamp``), plus its way there since published (``source_timestamp``, bounded to
    [0, :data:`MAX_TRANSIT`] s); ``monotonic`` when the middleware gives no times.

    A callback runs late by whatever ran before it (other callbacks, a GC pause) and the middleware receives
    late while the node is descheduled: either would split a burst the driver published together."""
    times = info if isinstance(info, dict) else {}
    received, source = int(times.get("received_timestamp") or 0), int(times.get("source_timestamp") or 0)
    if received <= 0:
        return monotonic
    waited = max((wall_ns - received) * 1e-9, 0.0)
    transit = min(max((received - source) * 1e-9, 0.0), MAX_TRANSIT) if source > 0 else 0.0
    return monotonic - waited - transit


def _message_time(info: Any) -> float:
    return message_time(info, time.monotonic(), time.time_ns())


def _import_ros() -> Any:
    try:
        import nav2_msgs.msg  # noqa: F401  (SpeedLimit only, built by make ros2)
        import rclpy
        import spot_msgs.msg  # noqa: F401  (the interface package built by make ros2)
    except ImportError as err:
        raise InputError(
            f"ROS 2 is not installed in this Python environment ({err}); install it with `make ros2`"
        ) from err
    return rclpy


def _make_node(rclpy: Any, config: NodeConfig, map_config: MapConfig | None = None) -> Any:
    """Create the node (a subclass of rclpy's ``Node``, defined here so the module imports without ROS)."""
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from spot_msgs.msg import FootStateArray
    from std_msgs.msg import Float32, Float32MultiArray, MultiArrayDimension, String
    from std_srvs.srv import Trigger

    class TerrainNode(Node):
        """Streams the driver's messages through the classifier and publishes label, probabilities, cost."""

        def __init__(self, config: NodeConfig, map_config: MapConfig) -> None:
            super().__init__(NODE_NAME)
            params: dict[str, Any] = {}
            for f in fields(config):
                value = getattr(config, f.name)
                if isinstance(value, bool | float):
                    default: Any = value
                else:
                    default = "" if value is None else str(value)
                params[f.name] = self.declare_parameter(f.name, default).value
            self.config = with_overrides(config, params)
            self.topics = self.config.topics("ros2")
            profiles = None if self.config.profiles is None else load_profiles(self.config.profiles)
            self.classifier = load_classifier(self.config.model, "ros2", profiles, self.config.smoothing)
            log = self.get_logger()
            self.map = NodeMap(map_config, log.warning) if map_config.enabled else None
            wrap = self.map.wrap if self.map is not None else (lambda c: c)
            self.core = NodeCore(
                wrap(self.classifier),
                log.warning,
                self.config.burst_window,
                model=self.config.model,
                loader=lambda path: wrap(load_classifier(path, "ros2", profiles, self.config.smoothing)),
                decider=make_decider(self.config, self.classifier.classes, profiles),
            )
            t = self.topics

            def publisher(kind: Any, topic: str) -> Any:
                events = PublisherEventCallbacks(matched=self._matched(topic, "subscriber"))
                return self.create_publisher(kind, topic, 10, event_callbacks=events)

            def subscribe(kind: Any, topic: str, callback: Any, *, with_info: bool = False) -> None:
                """``with_info``: ``callback(msg, info)`` gets the ``MessageInfo`` (rclpy passes it to a callback
                of two parameters)."""
                events = SubscriptionEventCallbacks(matched=self._matched(topic, "publisher", self.core.publishers))
                guarded = self.core.guard(topic, callback)
                handler = (lambda msg, info: guarded(msg, info)) if with_info else guarded
                self.create_subscription(kind, topic, handler, qos_profile_sensor_data, event_callbacks=events)

            self._label = publisher(String, t.label)
            self._reason = publisher(String, t.reason)
            self._proba = publisher(Float32MultiArray, t.probabilities)
            self._cost = publisher(Float32, t.cost)
            self._filtered_label = publisher(String, t.filtered_label)
            self._filtered_proba = publisher(Float32MultiArray, t.filtered_probabilities)
            subscribe(JointState, t.joint_states, self._on_joint_states, with_info=True)
            subscribe(FootStateArray, t.feet, self._on_feet, with_info=True)
            subscribe(TwistWithCovarianceStamped, t.twist, self._on_twist, with_info=True)
            self.create_timer(max(self.config.burst_window / 2, 0.002), self.core.guard("timer", self._on_timer))
            self.create_service(Trigger, "~/reload_model", self._on_reload)
            self._mobility(t)
            if self.map is not None:
                self._start_map(map_config, subscribe)
            log.info(
                f"model {self.config.model} ({len(self.classifier.signals)} signals); "
                f"listening on {t.joint_states}, {t.feet}, {t.twist}; "
                f"publishing {t.label}, {t.probabilities}, {t.cost}, {t.reason}"
                + (
                    f"; smoothed beside them on {t.filtered_label}, {t.filtered_probabilities}"
                    if smoothed(self.classifier)
                    else ""
                )
            )

        # -------------------------------------------------------------- mobility
        def _mobility(self, t: Any) -> None:
            """Reliable, transient-local publishers of the mobility hint and Nav2's speed limit."""
            from nav2_msgs.msg import SpeedLimit
            from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

            qos = QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            )
            self._speed_limit_type = SpeedLimit
            self._hint = self.create_publisher(String, t.mobility_hint, qos)
            self._speed_limit = self.create_publisher(SpeedLimit, t.speed_limit, qos)
            self.get_logger().info(f"mobility: publishing {t.mobility_hint}, {t.speed_limit}")

        def _publish_decision(self, decision: Decision) -> None:
            self._speed_limit.publish(speed_limit_message(self._speed_limit_type(), decision))
            self._hint.publish(String(data=mobility_hint_json(decision)))

        def _matched(self, topic: str, peer: str, count: Any = None) -> Any:
            """A matched-event callback logging how many peers ``topic`` has: is the driver (or a user) there?"""

            def callback(info: Any) -> None:
                if info.current_count_change:
                    self.get_logger().info(f"{topic}: {info.current_count} {peer}(s) matched")
                    if count is not None:
                        count(topic, info.current_count)

            return callback

        def _on_joint_states(self, msg: Any, info: Any) -> None:
            self._publish(self.core.on_joint_states(msg, _message_time(info)))

        def _on_feet(self, msg: Any, info: Any) -> None:
            self._publish(self.core.on_feet(msg, _message_time(info)))

        def _on_twist(self, msg: Any, info: Any) -> None:
            self._publish(self.core.on_twist(msg, _message_time(info)))

        def _on_timer(self) -> None:
            self._publish(self.core.poll(time.monotonic()))

        # -------------------------------------------------------------- terrain map
        def _start_map(self, map_config: MapConfig, subscribe: Any) -> None:
            from nav_msgs.msg import OccupancyGrid, Odometry
            from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

            odometry, cost, klass = map_config.topics("ros2", self.config.namespace)
            node_map = self.map
            assert node_map is not None
            subscribe(Odometry, odometry, node_map.on_odometry)
            latched = QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
            )
            self._grid_type = OccupancyGrid
            self._map_cost = self.create_publisher(OccupancyGrid, cost, latched)
            self._map_class = self.create_publisher(OccupancyGrid, klass, latched)
            self.create_timer(1.0 / map_config.rate, self.core.guard("map", self._publish_map))
            self.get_logger().info(
                f"terrain map: {map_config.resolution:g} m cells, {map_config.extent:g} m; pose from {odometry}; "
                f"publishing {cost}, {klass} at {map_config.rate:g} Hz"
            )

        def _publish_map(self) -> None:
            assert self.map is not None
            grids = self.map.grids()
            if grids is None:
                return
            now = time.time()
            self._map_cost.publish(grid_message(self._grid_type(), grids[0], now))
            self._map_class.publish(grid_message(self._grid_type(), grids[1], now))

        def _on_reload(self, _request: Any, response: Any) -> Any:
            response.success, response.message = self.core.reload("on request")
            return response

        @staticmethod
        def _vector(probabilities: Any) -> Any:
            msg = Float32MultiArray()
            n = len(probabilities)
            msg.layout.dim = [MultiArrayDimension(label=probability_layout(probabilities), size=n, stride=n)]
            msg.data = [float(v) for v in probabilities.values()]
            return msg

        def _publish(self, outputs: Sequence[Output]) -> None:
            for out in outputs:
                try:
                    if out.probabilities is not None:
                        self._proba.publish(self._vector(out.probabilities))
                    if out.cost is not None:
                        self._cost.publish(Float32(data=float(out.cost)))
                    self._reason.publish(String(data=out.reason))
                    self._label.publish(String(data=out.label))
                    if out.filtered_probabilities is not None:
                        self._filtered_proba.publish(self._vector(out.filtered_probabilities))
                    if out.filtered_label is not None:
                        self._filtered_label.publish(String(data=out.filtered_label))
                    if out.decision is not None:
                        self._publish_decision(out.decision)
                except Exception as err:  # e.g. during shutdown: log, keep going
                    self.core.problem(Problem("publish", f"could not publish: {err!r}"))

    return TerrainNode(config, map_config or MapConfig())


def main(config: NodeConfig, ros_args: Sequence[str] = (), *, map_config: MapConfig | None = None) -> int:
    """Run the node until interrupted (Ctrl-C or SIGTERM); the model is loaded once, before spinning."""
    rclpy = _import_ros()
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["proprioterrain", "--ros-args", *ros_args] if ros_args else None)
    node = None
    try:
        node = _make_node(rclpy, config, map_config)
        signal.signal(signal.SIGHUP, lambda *_: node.core.request_reload())
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # rclpy's Ctrl-C handler shuts the context down in between spin's check of it and the next wait set
        # ("failed to initialize wait set: the given context is not valid"): an interrupt, not a failure
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            # the context is already shut down after Ctrl-C/SIGTERM, so not through the ROS logger
            print(f"[{NODE_NAME}] {node.core.summary()}", file=sys.stderr, flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
