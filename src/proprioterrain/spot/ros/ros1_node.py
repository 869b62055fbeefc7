"""The ROS 1 terrain node (rospy) on the ``spot_ros`` driver's topics — the driver that publishes the terrain block.

Subscribes to ``/joint_states`` (``sensor_msgs/JointState``, at the root as ``spot_ros`` publishes it),
``<ns>/status/feet`` (``spot_msgs/FootStateArray``) and ``<ns>/odometry/twist``
(``geometry_msgs/TwistWithCovarianceStamped``), ``<ns>`` = ``/spot`` by default; publishes the same four topics
as the ROS 2 node (:mod:`proprioterrain.spot.ros.ros2_node`): ``<ns>/terrain/label``, ``<ns>/terrain/probabilities``,
``<ns>/terrain/cost``, ``<ns>/terrain/reason``. Topic names and the namespace are command-line options.
With ``--smoothing`` (or a filter the model file records) the smoothed label and probabilities go beside these
raw outputs on ``<ns>/terrain/filtered/label`` and ``<ns>/terrain/filtered/probabilities``, as in ROS 2.
The terrain map (:class:`~proprioterrain.spot.ros.common.NodeMap`, off with ``--no-map``) takes the pose from
``<ns>/odometry`` (``nav_msgs/Odometry``) and publishes ``<ns>/terrain/map/cost`` and ``<ns>/terrain/map/class``
(``nav_msgs/OccupancyGrid``, latched) at ``--map-rate`` Hz, as the ROS 2 node does.
The service ``~reload_model`` (``std_srvs/Trigger``) and SIGHUP load the model file again; a replaced file is
loaded by itself (:class:`~proprioterrain.spot.ros.common.NodeCore` decides, refuses a bad file and says so).

Mobility: on each decided terrain change (:class:`~proprioterrain.mobility.HintDecider`) the node publishes the
hint on ``<ns>/terrain/mobility_hint`` (``std_msgs/String``, JSON) and a ``nav2_msgs/SpeedLimit`` (m/s) on
``/speed_limit``, both latched; with ``--set-terrain-params`` it also calls the driver's ``<ns>/terrain_params``
(``spot_msgs/SetTerrainParams``) with the profile's ``ground_mu_hint`` and ``grated_surfaces_mode``, from a
worker thread so a slow driver never holds up the classification. The service and SpeedLimit classes are made
with ``genpy`` like the feet classes (:func:`terrain_params_service`, :func:`speed_limit_class`).

The ``spot_msgs`` classes are generated at run time with ``genpy`` from the project's definitions
(:mod:`proprioterrain.spot.msgs`), in both driver layouts: with the terrain block (since 2022) and without
("legacy"). The feet topic is subscribed untyped and each connection decoded by the MD5 sum its publisher
announces, so both driver versions work.

rospy is Debian's and imports only under Debian's Python: the ``ros1`` sub-command re-executes itself under the
project's ROS 1 venv (``.venv-ros1``, made by ``make ros1``) or ``$PROPRIOTERRAIN_ROS1_PYTHON`` when the
current interpreter has no rospy.
"""

from __future__ import annotations

import importlib.util
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from proprioterrain.errors import InputError
from proprioterrain.io import load_profiles
from proprioterrain.mobility import Decision
from proprioterrain.spot.ros.common import (
    BadMessageError,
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
)
from proprioterrain.spot.ros.interfaces import ros1_definition, ros1_mobility_definition, ros1_service_md5

__all__ = [
    "decode_feet",
    "feet_classes",
    "find_ros1_python",
    "main",
    "ros1_environment",
    "speed_limit_class",
    "terrain_params_service",
]

NODE_NAME = "proprioterrain_terrain"
FEET_TYPE = "spot_msgs/FootStateArray"
PYTHON_ENV = "PROPRIOTERRAIN_ROS1_PYTHON"
_REEXEC_GUARD = "_PROPRIOTERRAIN_ROS1_REEXEC"
_LAUNCH = "import sys; from proprioterrain.cli import main; sys.exit(main(sys.argv[1:]))"


# ---------------------------------------------------------------------------------------------------- where
def have_rospy() -> bool:
    return importlib.util.find_spec("rospy") is not None


def find_ros1_python() -> Path | None:
    """The interpreter to run the ROS 1 node with: ``$PROPRIOTERRAIN_ROS1_PYTHON``, else the repository's
    ``.venv-ros1`` (for a source checkout), else None."""
    explicit = os.environ.get(PYTHON_ENV)
    if explicit:
        return Path(explicit) if Path(explicit).exists() else None
    repo = Path(__file__).resolve().parents[4]  # src/proprioterrain/spot/ros/ros1_node.py
    candidate = repo / ".venv-ros1" / "bin" / "python"
    return candidate if (repo / "pyproject.toml").is_file() and candidate.exists() else None


def ros1_environment(env: Mapping[str, str] | None = None, prefix: str | None = None) -> dict[str, str]:
    """``env`` without what the ROS 2 wheels' bootstrapper added for this venv (``prefix``): its library folders
    on ``LD_LIBRARY_PATH`` and its guard variable, so Debian's ROS 1 loads Debian's libraries only."""
    env = dict(os.environ if env is None else env)
    root = os.path.realpath(sys.prefix if prefix is None else prefix)
    parts = [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    kept = [p for p in parts if not (os.path.realpath(p) + os.sep).startswith(root + os.sep)]
    if kept:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(kept)
    else:
        env.pop("LD_LIBRARY_PATH", None)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    return env


def main(config: NodeConfig, ros_args: Sequence[str] = (), *, map_config: MapConfig | None = None) -> int:
    """Run the node here if rospy imports, else re-execute the sub-command under the ROS 1 interpreter.

    ``ros_args`` are ROS 1 remapping arguments (``name:=value``), given to ``rospy.init_node``.
    """
    if have_rospy():
        return _run(config, ros_args, map_config)
    if ros_args:
        raise InputError("ROS 1 remapping arguments need Debian's rospy in this Python (run under .venv-ros1)")
    python = find_ros1_python()
    if python is None or os.environ.get(_REEXEC_GUARD):
        raise InputError(
            "ROS 1 (Debian's rospy) is not available to this Python: install it with "
            "`sudo tools/setup_ros1.sh system` and `make ros1`, or set PROPRIOTERRAIN_ROS1_PYTHON"
        )
    env = ros1_environment()
    env[_REEXEC_GUARD] = "1"
    argv = [str(python), "-c", _LAUNCH, "ros1", *config.to_argv(), *(map_config or MapConfig()).to_argv()]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(str(python), argv, env)
    return 1  # not reached


# ---------------------------------------------------------------------------------------------------- the node
def feet_classes() -> dict[str, Any]:
    """MD5 sum → genpy class of ``spot_msgs/FootStateArray``, for both ``spot_ros`` layouts."""
    from genpy.dynamic import generate_dynamic

    classes = {}
    for layout in ("terrain", "legacy"):
        text, md5 = ros1_definition(FEET_TYPE, layout)
        cls = generate_dynamic(FEET_TYPE, text)[FEET_TYPE]
        classes[md5] = cls
    return classes


def _genpy_class(typename: str) -> Any:
    from genpy.dynamic import generate_dynamic

    text, _ = ros1_mobility_definition(typename)
    return generate_dynamic(typename, text)[typename]


def terrain_params_service() -> Any:
    """The ``spot_msgs/SetTerrainParams`` service class (what catkin would generate), built with genpy: the
    request and response classes and the service's MD5 sum, equal to the driver's."""
    name = "spot_msgs/SetTerrainParams"
    return type(
        "SetTerrainParams",
        (),
        {
            "_type": name,
            "_md5sum": ros1_service_md5(name),
            "_request_class": _genpy_class(f"{name}Request"),
            "_response_class": _genpy_class(f"{name}Response"),
        },
    )


def speed_limit_class() -> Any:
    """``nav2_msgs/SpeedLimit`` for rospy, built with genpy from the project's definition."""
    return _genpy_class("nav2_msgs/SpeedLimit")


def decode_feet(raw: Any, classes: Mapping[str, Any]) -> Any:
    """Deserialize an untyped (``rospy.AnyMsg``) feet message with the class its publisher's MD5 sum names."""
    header = getattr(raw, "_connection_header", None) or {}
    md5 = header.get("md5sum", "")
    cls = classes.get(md5)
    if cls is None:
        kind = header.get("type", "?")
        raise BadMessageError("feet.type", f"feet topic carries {kind} (md5 {md5}), not a known {FEET_TYPE} layout")
    try:
        return cls().deserialize(raw._buff)
    except Exception as err:
        raise BadMessageError("feet.unreadable", f"undecodable feet message: {err}") from None


class _Node:
    """Wires rospy subscriptions and publishers to a :class:`NodeCore`."""

    def __init__(
        self, config: NodeConfig, classifier: Any, profiles: Any = None, map_config: MapConfig | None = None
    ) -> None:
        import rospy
        from geometry_msgs.msg import TwistWithCovarianceStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float32, Float32MultiArray, MultiArrayDimension, String
        from std_srvs.srv import Trigger, TriggerResponse

        self._rospy = rospy
        self._types = (Float32, Float32MultiArray, MultiArrayDimension, String)
        self.config = config
        self.topics = t = config.topics("ros1")
        map_config = map_config or MapConfig()
        self.map = NodeMap(map_config, rospy.logwarn) if map_config.enabled else None
        wrap = self.map.wrap if self.map is not None else (lambda c: c)
        decider = make_decider(config, classifier.classes, profiles)
        self.core = NodeCore(
            wrap(classifier),
            rospy.logwarn,
            config.burst_window,
            model=config.model,
            loader=lambda path: wrap(load_classifier(path, "ros1", profiles, config.smoothing)),
            decider=decider,
        )
        self._mobility(t)
        self._feet_classes = feet_classes()
        self._label = rospy.Publisher(t.label, String, queue_size=10)
        self._reason = rospy.Publisher(t.reason, String, queue_size=10)
        self._proba = rospy.Publisher(t.probabilities, Float32MultiArray, queue_size=10)
        self._cost = rospy.Publisher(t.cost, Float32, queue_size=10)
        self._filtered_label = rospy.Publisher(t.filtered_label, String, queue_size=10)
        self._filtered_proba = rospy.Publisher(t.filtered_probabilities, Float32MultiArray, queue_size=10)
        # tcp_nodelay: without it Nagle's algorithm can hold a burst's small messages past the burst window
        guard = self.core.guard
        self._subs = [
            rospy.Subscriber(topic, kind, guard(topic, callback), queue_size=20, tcp_nodelay=True)
            for topic, kind, callback in (
                (t.joint_states, JointState, self._on_joint_states),
                (t.feet, rospy.AnyMsg, self._on_feet),
                (t.twist, TwistWithCovarianceStamped, self._on_twist),
            )
        ]

        def reload(_request: Any) -> Any:
            return TriggerResponse(*self.core.reload("on request"))

        self._service = rospy.Service("~reload_model", Trigger, reload)
        if self.map is not None:
            self._start_map(map_config)
        signal.signal(signal.SIGHUP, lambda *_: self.core.request_reload())
        self._poller = threading.Thread(target=self._poll, name="burst-window", daemon=True)
        self._poller.start()
        rospy.loginfo(
            f"model {config.model} ({len(classifier.signals)} signals); "
            f"listening on {t.joint_states}, {t.feet}, {t.twist}; "
            f"publishing {t.label}, {t.probabilities}, {t.cost}, {t.reason}"
            + (
                f"; smoothed beside them on {t.filtered_label}, {t.filtered_probabilities}"
                if smoothed(classifier)
                else ""
            )
        )

    # ------------------------------------------------------------------ terrain map
    def _start_map(self, map_config: MapConfig) -> None:
        from nav_msgs.msg import OccupancyGrid, Odometry

        rospy, node_map = self._rospy, self.map
        assert node_map is not None
        odometry, cost, klass = map_config.topics("ros1", self.config.namespace)
        self._grid_type = OccupancyGrid
        self._map_cost = rospy.Publisher(cost, OccupancyGrid, queue_size=1, latch=True)
        self._map_class = rospy.Publisher(klass, OccupancyGrid, queue_size=1, latch=True)
        self._odometry = rospy.Subscriber(
            odometry, Odometry, self.core.guard(odometry, node_map.on_odometry), queue_size=20, tcp_nodelay=True
        )
        self._map_timer = rospy.Timer(
            rospy.Duration(1.0 / map_config.rate), self.core.guard("map", lambda _event: self._publish_map())
        )
        rospy.loginfo(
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

    # ------------------------------------------------------------------ mobility
    def _mobility(self, t: Any) -> None:
        """Publishers of the mobility hint and speed limit, and the terrain-parameters caller if asked for."""
        rospy = self._rospy
        from std_msgs.msg import String

        self._speed_limit_type = speed_limit_class()
        self._hint = rospy.Publisher(t.mobility_hint, String, queue_size=10, latch=True)
        self._speed_limit = rospy.Publisher(t.speed_limit, self._speed_limit_type, queue_size=10, latch=True)
        self._calls: queue.Queue[Decision] = queue.Queue()
        self._service_name = t.terrain_params if self.config.set_terrain_params else None
        if self._service_name is not None:
            self._service_type = terrain_params_service()
            threading.Thread(target=self._call_terrain_params, name="terrain-params", daemon=True).start()
        calls = f", calling {self._service_name}" if self._service_name else ""
        rospy.loginfo(f"mobility: publishing {t.mobility_hint}, {t.speed_limit}{calls}")

    def _publish_decision(self, decision: Decision) -> None:
        from std_msgs.msg import String

        self._speed_limit.publish(speed_limit_message(self._speed_limit_type(), decision))
        self._hint.publish(String(data=mobility_hint_json(decision, self._service_name)))
        if self._service_name is not None:
            self._calls.put(decision)

    def _call_terrain_params(self) -> None:
        """Call the driver's service once per decision, in order (a failure is counted and said once)."""
        proxy = self._rospy.ServiceProxy(self._service_name, self._service_type)
        while not self._rospy.is_shutdown():
            try:
                decision = self._calls.get(timeout=0.2)
            except queue.Empty:
                continue
            request = self._service_type._request_class()
            request.terrain_params.ground_mu_hint = decision.profile.ground_mu_hint
            request.terrain_params.grated_surfaces_mode = decision.profile.grated_surfaces_code
            try:
                response = proxy.call(request)
            except Exception as err:  # the driver down or refusing: keep classifying
                self.core.problem(Problem("terrain_params.call", f"{self._service_name} call failed: {err}"))
                continue
            if not response.success:
                detail = f"{self._service_name} refused the terrain parameters: {response.message}"
                self.core.problem(Problem("terrain_params.refused", detail))

    def _on_joint_states(self, msg: Any) -> None:
        self._publish(self.core.on_joint_states(msg, time.monotonic()))

    def _on_twist(self, msg: Any) -> None:
        self._publish(self.core.on_twist(msg, time.monotonic()))

    def _on_feet(self, raw: Any) -> None:
        now = time.monotonic()
        try:
            msg = decode_feet(raw, self._feet_classes)
        except BadMessageError as err:
            self._publish(self.core.on_bad_feet(err.problem, now))
            return
        self._publish(self.core.on_feet(msg, now))

    def _poll(self) -> None:
        period = max(self.config.burst_window / 2, 0.002)
        poll = self.core.guard("timer", lambda: self._publish(self.core.poll(time.monotonic())))
        count = self.core.guard("timer", self._count_publishers)
        next_count = 0.0
        while not self._rospy.is_shutdown():
            poll()
            if time.monotonic() >= next_count:
                count()
                next_count = time.monotonic() + 1.0
            time.sleep(period)

    def _count_publishers(self) -> None:
        for sub in self._subs:
            self.core.publishers(sub.resolved_name, sub.get_num_connections())

    def _publish(self, outputs: Sequence[Output]) -> None:
        Float32, Float32MultiArray, MultiArrayDimension, String = self._types

        def vector(probabilities: Any) -> Any:
            n = len(probabilities)
            msg = Float32MultiArray(data=[float(v) for v in probabilities.values()])
            msg.layout.dim = [MultiArrayDimension(label=probability_layout(probabilities), size=n, stride=n)]
            return msg

        for out in outputs:
            try:
                if out.probabilities is not None:
                    self._proba.publish(vector(out.probabilities))
                if out.cost is not None:
                    self._cost.publish(Float32(data=float(out.cost)))
                self._reason.publish(String(data=out.reason))
                self._label.publish(String(data=out.label))
                if out.filtered_probabilities is not None:
                    self._filtered_proba.publish(vector(out.filtered_probabilities))
                if out.filtered_label is not None:
                    self._filtered_label.publish(String(data=out.filtered_label))
                if out.decision is not None:
                    self._publish_decision(out.decision)
            except Exception as err:  # e.g. while shutting down: count it, keep going
                self.core.problem(Problem("publish", f"could not publish: {err!r}"))


def _run(config: NodeConfig, ros_args: Sequence[str], map_config: MapConfig | None = None) -> int:
    """Load the model (refusing a mismatching one before touching ROS), then run until shut down."""
    profiles = None if config.profiles is None else load_profiles(config.profiles)
    classifier = load_classifier(config.model, "ros1", profiles, config.smoothing)
    import rospy

    rospy.init_node(NODE_NAME, argv=[sys.argv[0], *ros_args])
    node = _Node(config, classifier, profiles, map_config)
    rospy.spin()
    print(f"[{NODE_NAME}] {node.core.summary()}", file=sys.stderr, flush=True)  # rosout is gone by now
    return 0
