"""What the ROS 1 and ROS 2 terrain nodes share, with no ROS import: topics, message → sample, the node's logic.

Both drivers publish one burst of messages per robot state: ``joint_states`` (stamped with the acquisition
time), ``status/feet`` (no stamp) and ``odometry/twist``, in quick succession on separate topics, so their
arrival order is not guaranteed. :class:`NodeCore` pairs the feet message received within ``burst_window``
seconds of a ``joint_states`` with it, adds the latest twist, turns the lot into one sample (signal name →
value, the 144-signal naming) and feeds it to the streaming classifier; each feet message and each twist goes
with one ``joint_states`` only (robot states delivered closer together than the window, as by a driver catching
up, keep their own). A sample is complete as soon as the messages the model needs have arrived; otherwise it is
sent once the window has closed (:meth:`NodeCore.poll`) or the next ``joint_states`` arrives, without what is
missing. The ROS 2 node's receive times are when the driver published the message (the middleware's
``MessageInfo``), not when a callback ran: a node paused between two callbacks (scheduler, garbage collector, a
slow callback before) still pairs what was published together.

Messages are read by attribute, so the same code reads rospy (genpy), rclpy and ``rosbags`` message objects.
Problems (a missing joint, NaN, a feet message without four feet, ...) are reported once per kind through the
``warn`` callback and never raise: a message that cannot be used is skipped, and for every ``joint_states``
received the node publishes one output, ``"unknown"`` with the reason when there is no prediction.

Faults of the driver (issue 15) are recognised here too and said once per occurrence (:attr:`NodeCore.events`):
``joint_states`` silent for a while then back (driver restart: the stale twist is dropped), a stamp that jumps
back (bag played in a loop, a restarted ``use_sim_time`` clock: the window is reset, where the streaming
classifier alone would skip every sample until the old time is reached again),
repeated stamps or more than one publisher on a topic, a burst of queued messages delivered at once, and a
model file replaced on disk or a reload request (:meth:`NodeCore.reload`: the new model is loaded completely
before it replaces the old one, under the lock; a file that does not load is refused and the old model keeps
running).

Mobility (issue 13): every prediction is also fed to a :class:`~proprioterrain.mobility.HintDecider`; an
:class:`Output` carrying a ``decision`` is a terrain change to act on — the nodes publish it as the mobility hint
(:func:`mobility_hint_json`) and a ``nav2_msgs/SpeedLimit``, and the ROS 1 node may call the driver's
``/spot/terrain_params`` with it.
"""

from __future__ import annotations

import json
import math
import os
import threading
from array import array as int_array
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from proprioterrain.errors import InputError, first_line
from proprioterrain.mobility import (
    DEFAULT_MIN_DURATION,
    DEFAULT_MIN_INTERVAL,
    DEFAULT_MIN_PROBABILITY,
    Decision,
    HintDecider,
    Profiles,
    label_probability,
    model_profiles,
)
from proprioterrain.schema import (
    AXES,
    DRIVER_JOINTS,
    JOINT_STATE_FIELDS,
    LEGS,
    ROS1_TOPICS,
    ROS2_TOPICS,
    TERRAIN_FIELDS,
    TERRAIN_VECTORS,
    group_signals,
)
from proprioterrain.streaming import FROM_MODEL, RESET, SKIPPED, UNKNOWN, StreamingClassifier
from proprioterrain.terrain_map import (
    DEFAULT_EXTENT,
    DEFAULT_MIN_CONFIDENCE,
    DEFAULT_RESOLUTION,
    DEFAULT_SPATIAL,
    MapLayers,
    TerrainMap,
    footprint_signals,
    footprints,
)

__all__ = [
    "BURST_LENGTH",
    "DEFAULT_BURST_WINDOW",
    "DEFAULT_JUMP_BACK",
    "DEFAULT_MAP_RATE",
    "DEFAULT_NAMESPACE",
    "DEFAULT_SILENCE",
    "DEFAULT_SPEED_LIMIT_TOPIC",
    "MAP_TOPICS",
    "MOBILITY_TOPICS",
    "MODEL_CHECK_PERIOD",
    "OUTPUT_TOPICS",
    "UNKNOWN",
    "WARMING_UP",
    "BadMessageError",
    "ClassifierLike",
    "Grid",
    "MapConfig",
    "NodeConfig",
    "NodeCore",
    "NodeMap",
    "Output",
    "PredictionLike",
    "Problem",
    "Topics",
    "available_signals",
    "check_model",
    "foot_signals",
    "grid_message",
    "joint_signals",
    "load_classifier",
    "make_decider",
    "map_grids",
    "mobility_hint_json",
    "probability_layout",
    "smoothed",
    "speed_limit_message",
    "stamp_seconds",
    "twist_signals",
    "with_overrides",
]

Driver = Literal["ros1", "ros2"]

WARMING_UP = "buffer filling"
DEFAULT_BURST_WINDOW = 0.01
"""Seconds after a ``joint_states`` within which the feet and twist of the same driver callback arrive; at most
half the driver's period (60 ms for ``spot_ros``, 20 ms for ``spot_ros2`` at 50 Hz)."""

DEFAULT_SILENCE = 1.0
"""Seconds without ``joint_states`` after which the next one is taken as the driver coming back (restart)."""
DEFAULT_JUMP_BACK = 0.5
"""A ``joint_states`` stamp this many seconds or more before the last one is a clock that jumped back (bag loop,
restarted ``use_sim_time`` clock): the window is reset. A smaller step back or a repeated stamp is skipped as a
second publisher's message."""
BURST_LENGTH = 5
"""This many ``joint_states`` in a row arriving much faster than their stamps advance are a burst of queued
messages (the middleware keeps only a few of a large burst: ROS 2 sensor-data QoS keeps 5)."""
MODEL_CHECK_PERIOD = 1.0
"""Seconds between two looks at the model file for a replacement."""

DEFAULT_NAMESPACE: dict[Driver, str] = {"ros1": "/spot", "ros2": ""}
"""``spot_ros`` publishes under ``/spot`` (``joint_states`` at the root); ``spot_ros2`` under ``/<spot_name>``,
the root when no name is set."""

OUTPUT_TOPICS = {
    "label": "terrain/label",
    "probabilities": "terrain/probabilities",
    "cost": "terrain/cost",
    "reason": "terrain/reason",
    "filtered_label": "terrain/filtered/label",
    "filtered_probabilities": "terrain/filtered/probabilities",
}
"""What the node publishes, relative to its namespace: the terrain label (``std_msgs/String``), the class
probabilities (``std_msgs/Float32MultiArray``, see :func:`probability_layout`), the traversability cost
(``std_msgs/Float32``) and why there is no confident label (``std_msgs/String``, empty when fine). With
temporal smoothing on (``--smoothing``, or the filter the model file records) these stay the raw per-window
outputs, and the smoothed label and probabilities go beside them on ``terrain/filtered/*``."""

MOBILITY_TOPICS = {"mobility_hint": "terrain/mobility_hint", "terrain_params": "terrain_params"}
"""The mobility hint (``std_msgs/String``, JSON: :func:`mobility_hint_json`) and the ROS 1 driver's terrain
parameters service (``spot_msgs/SetTerrainParams``), relative to the namespace."""
DEFAULT_SPEED_LIMIT_TOPIC = "/speed_limit"
"""Where Nav2's controller server (in the root namespace) listens for ``nav2_msgs/SpeedLimit``."""

_TWIST_FRAMES = {"": "vel_odom", "odom": "vel_odom", "vision": "vel_vision", "body": "vel_body"}


# ---------------------------------------------------------------------------------------------------- interface
class PredictionLike(Protocol):
    """What :meth:`ClassifierLike.update` returns (``proprioterrain.streaming.Prediction``)."""

    @property
    def label(self) -> str: ...
    @property
    def probabilities(self) -> Mapping[str, float]: ...
    @property
    def cost(self) -> float: ...
    @property
    def reason(self) -> str: ...
    @property
    def time(self) -> float: ...
    @property
    def sample(self) -> str: ...


class ClassifierLike(Protocol):
    """The streaming classifier as the nodes use it (``proprioterrain.streaming.StreamingClassifier``)."""

    @property
    def signals(self) -> Sequence[str]: ...
    @property
    def classes(self) -> Sequence[str]: ...
    @property
    def status(self) -> str: ...
    def update(self, t: float, sample: Mapping[str, float]) -> PredictionLike | None: ...
    def require(self, available: Iterable[str], *, source: str = ...) -> None: ...
    def reset(self) -> None: ...


# ---------------------------------------------------------------------------------------------------- topics
@dataclass(frozen=True)
class Topics:
    """Resolved topic names of a node: three driver inputs, four outputs."""

    joint_states: str
    feet: str
    twist: str
    label: str
    probabilities: str
    cost: str
    reason: str
    mobility_hint: str = ""
    speed_limit: str = ""
    terrain_params: str = ""
    filtered_label: str = ""
    filtered_probabilities: str = ""


def _join(namespace: str, name: str) -> str:
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"


@dataclass(frozen=True)
class NodeConfig:
    """Everything a node is started with; every topic defaults to the driver's name under ``namespace``.

    ``namespace`` ``None`` means the driver's default (:data:`DEFAULT_NAMESPACE`). ROS 1 keeps ``joint_states``
    at the root as ``spot_ros`` does.
    """

    model: Path
    namespace: str | None = None
    joint_states_topic: str | None = None
    feet_topic: str | None = None
    twist_topic: str | None = None
    label_topic: str | None = None
    probabilities_topic: str | None = None
    cost_topic: str | None = None
    reason_topic: str | None = None
    burst_window: float = DEFAULT_BURST_WINDOW
    profiles: Path | None = None
    set_terrain_params: bool = False
    mobility_hint_topic: str | None = None
    speed_limit_topic: str | None = None
    terrain_params_service: str | None = None
    min_probability: float = DEFAULT_MIN_PROBABILITY
    min_duration: float = DEFAULT_MIN_DURATION
    min_interval: float = DEFAULT_MIN_INTERVAL
    smoothing: str | None = None

    def topics(self, driver: Driver) -> Topics:
        ns = DEFAULT_NAMESPACE[driver] if self.namespace is None else self.namespace
        joints = ROS1_TOPICS["joints"] if driver == "ros1" else _join(ns, ROS2_TOPICS["joints"])
        return Topics(
            joint_states=self.joint_states_topic or joints,
            feet=self.feet_topic or _join(ns, ROS2_TOPICS["feet"]),
            twist=self.twist_topic or _join(ns, ROS2_TOPICS["twist"]),
            label=self.label_topic or _join(ns, OUTPUT_TOPICS["label"]),
            probabilities=self.probabilities_topic or _join(ns, OUTPUT_TOPICS["probabilities"]),
            cost=self.cost_topic or _join(ns, OUTPUT_TOPICS["cost"]),
            reason=self.reason_topic or _join(ns, OUTPUT_TOPICS["reason"]),
            mobility_hint=self.mobility_hint_topic or _join(ns, MOBILITY_TOPICS["mobility_hint"]),
            speed_limit=self.speed_limit_topic or DEFAULT_SPEED_LIMIT_TOPIC,
            terrain_params=self.terrain_params_service or _join(ns, MOBILITY_TOPICS["terrain_params"]),
            filtered_label=_join(ns, OUTPUT_TOPICS["filtered_label"]),
            filtered_probabilities=_join(ns, OUTPUT_TOPICS["filtered_probabilities"]),
        )

    def to_argv(self) -> list[str]:
        """The ``ros1``/``ros2`` sub-command options that rebuild this configuration."""
        argv = ["--model", str(self.model)]
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "model" or value is None or (f.name == "burst_window" and value == DEFAULT_BURST_WINDOW):
                continue
            if isinstance(value, bool):  # a flag
                argv += [f"--{f.name.replace('_', '-')}"] if value else []
                continue
            argv += [f"--{f.name.replace('_', '-')}", str(value)]
        return argv


# ---------------------------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Problem:
    """Something wrong with a message: ``kind`` groups problems for logging once, ``detail`` is one line."""

    kind: str
    detail: str


class BadMessageError(ValueError):
    """A message that cannot be used at all."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.problem = Problem(kind, detail)


def stamp_seconds(stamp: Any) -> float:
    """A ROS time (``secs``/``nsecs`` in ROS 1, ``sec``/``nanosec`` in ROS 2) in seconds."""
    if hasattr(stamp, "nanosec"):
        return float(stamp.sec) + float(stamp.nanosec) * 1e-9
    return float(stamp.secs) + float(stamp.nsecs) * 1e-9


def _nan_problem(topic: str, values: Mapping[str, float]) -> list[Problem]:
    bad = [name for name, value in values.items() if not math.isfinite(value)]
    if not bad:
        return []
    more = f" (+{len(bad) - 3} more)" if len(bad) > 3 else ""
    return [Problem(f"{topic}.nan", f"{topic} carries NaN or infinite values: {', '.join(bad[:3])}{more}")]


def joint_signals(msg: Any) -> tuple[float, dict[str, float], list[Problem]]:
    """A ``sensor_msgs/JointState`` → (stamp s, ``joint.<leg>_<dof>.{position,velocity,load}``, problems).

    Joints are matched by name, with or without a ``<spot_name>/`` prefix; other joints (the arm) are ignored.
    An empty position/velocity/effort array means the driver did not fill that quantity (allowed by the message
    definition); an array of another length than ``name`` makes the message unusable (:class:`BadMessageError`).
    """
    names = [str(n) for n in msg.name]
    arrays = {quantity: getattr(msg, field) for quantity, field in JOINT_STATE_FIELDS.items()}
    problems: list[Problem] = []
    for quantity, array in arrays.items():
        if len(array) not in (0, len(names)):
            field_name = JOINT_STATE_FIELDS[quantity]
            raise BadMessageError(
                "joint_states.lengths",
                f"joint_states has {len(names)} names but {len(array)} {field_name} values",
            )
    filled = {q: a for q, a in arrays.items() if len(a)}
    for quantity in arrays.keys() - filled.keys():
        field_name = JOINT_STATE_FIELDS[quantity]
        problems.append(Problem("joint_states.empty", f"joint_states has no {field_name} values"))
    values: dict[str, float] = {}
    seen: set[str] = set()
    for i, name in enumerate(names):
        joint = DRIVER_JOINTS.get(name.rsplit("/", 1)[-1])
        if joint is None or joint in seen:
            continue
        seen.add(joint)
        for quantity, array in filled.items():
            values[f"joint.{joint}.{quantity}"] = float(array[i])
    missing = [driver for driver, ours in DRIVER_JOINTS.items() if ours not in seen]
    if missing:
        problems.append(Problem("joint_states.missing", f"joint_states lacks joints {', '.join(missing)}"))
    problems += _nan_problem("joint_states", values)
    return stamp_seconds(msg.header.stamp), values, problems


def _xyz(values: dict[str, float], prefix: str, vec: Any) -> None:
    for axis in AXES:
        values[f"{prefix}.{axis}"] = float(getattr(vec, axis))


def foot_signals(msg: Any) -> tuple[dict[str, float], list[Problem]]:
    """A ``spot_msgs/FootStateArray`` (feet FL FR HL HR) → ``foot.<leg>.*`` signals and problems.

    The terrain block (friction, slip, contact normal, penetration) is read when the message has it (ROS 1
    ``spot_ros`` since 2022); otherwise only position and contact. Not exactly four feet: :class:`BadMessageError`.
    """
    states = list(msg.states)
    if len(states) != len(LEGS):
        raise BadMessageError("feet.count", f"feet message with {len(states)} feet (expected {len(LEGS)}: FL FR HL HR)")
    values: dict[str, float] = {}
    for leg, state in zip(LEGS, states, strict=True):
        _xyz(values, f"foot.{leg}.position_rt_body", state.foot_position_rt_body)
        values[f"foot.{leg}.contact"] = float(state.contact)
        terrain = getattr(state, "terrain", None)
        if terrain is None:
            continue
        for ours, theirs in TERRAIN_FIELDS.items():
            if ours in TERRAIN_VECTORS:
                _xyz(values, f"foot.{leg}.{ours}", getattr(terrain, theirs))
            else:
                values[f"foot.{leg}.{ours}"] = float(getattr(terrain, theirs))
    return values, _nan_problem("feet", values)


def twist_signals(msg: Any) -> tuple[dict[str, float], list[Problem]]:
    """A ``geometry_msgs/TwistWithCovarianceStamped`` → ``body.vel_<frame>.{linear,angular}.*`` and problems.

    The frame comes from ``header.frame_id`` (``odom`` — the drivers' default —, ``vision`` or ``body``, with or
    without a ``<spot_name>/`` prefix; empty means ``odom``); another frame: :class:`BadMessageError`.
    """
    frame = str(msg.header.frame_id).rsplit("/", 1)[-1]
    block = _TWIST_FRAMES.get(frame)
    if block is None:
        raise BadMessageError("twist.frame", f"odometry twist in unknown frame {msg.header.frame_id!r}")
    twist = msg.twist.twist
    values: dict[str, float] = {}
    _xyz(values, f"body.{block}.linear", twist.linear)
    _xyz(values, f"body.{block}.angular", twist.angular)
    return values, _nan_problem("twist", values)


def available_signals(driver: Driver) -> set[str]:
    """Every signal the node can get from the driver's three topics (ROS 2 ``spot_ros2`` has no terrain block)."""
    groups = [f"joint.*.{q}" for q in JOINT_STATE_FIELDS]
    groups += ["foot.*.position_rt_body", "foot.*.contact", "body.vel_odom", "body.vel_vision"]
    if driver == "ros1":
        groups.append("foot.*.terrain")
    return set(group_signals(*groups))


def check_model(classifier: ClassifierLike, driver: Driver, model: Path) -> None:
    """Refuse, with one line, a model that needs signals the driver's topics never carry."""
    source = "ROS 1 spot_ros" if driver == "ros1" else "ROS 2 spot_ros2"
    classifier.require(available_signals(driver), source=f"{model} on the {source} topics")


def load_classifier(
    model: Path, driver: Driver, profiles: Profiles | None = None, smoothing: str | None = None
) -> ClassifierLike:
    """Load the streaming classifier from ``model`` once, at start-up, and refuse a model the driver can't feed.

    ``profiles`` (a user's file) give the costs and must cover every terrain of the model; without, the shipped
    profiles' costs apply (terrains they lack cost as ``unknown``). ``smoothing`` as the streaming classifier's
    (None: the one the model file records, if any; the Bayes filter reads the odometry twist).
    """
    cost_map = None if profiles is None else profiles.costs()
    classifier = StreamingClassifier.load(model, cost_map=cost_map, smoothing=smoothing or FROM_MODEL)
    if profiles is not None:
        profiles.require(classifier.classes)
    check_model(classifier, driver, model)
    return classifier


def smoothed(classifier: ClassifierLike) -> bool:
    """Whether ``classifier`` smooths its output (then the nodes publish the smoothed output beside the raw one)."""
    return getattr(classifier, "smoothing", None) is not None


def make_decider(config: NodeConfig, classes: Iterable[str], profiles: Profiles | None = None) -> HintDecider:
    """The node's decider with ``config``'s hysteresis: over ``profiles`` (a user's file, covering every terrain
    of the model), else the shipped profiles (terrains they lack use the cautious profile)."""
    return HintDecider(
        model_profiles(classes, profiles),
        min_probability=config.min_probability,
        min_duration=config.min_duration,
        min_interval=config.min_interval,
    )


def mobility_hint_json(decision: Decision, terrain_params: str | None = None) -> str:
    """The mobility hint's text: the decision's fields (:meth:`~proprioterrain.mobility.Decision.as_dict`), the
    ``spot_msgs/TerrainParams`` code of the grated-surfaces mode, and the service called with it (null: none,
    the values are what would have been sent)."""
    data = {
        **decision.as_dict(),
        "grated_surfaces_code": decision.profile.grated_surfaces_code,
        "terrain_params_service": terrain_params,
    }
    return json.dumps(data)


def probability_layout(classes: Iterable[str]) -> str:
    """The label of the one dimension of the probabilities message: the class names, comma-separated."""
    return ",".join(classes)


# ---------------------------------------------------------------------------------------------------- the node
@dataclass(frozen=True)
class Output:
    """One published result: label and reason always; probabilities and cost when there is a prediction; the
    smoothed label and probabilities beside them when smoothing is on (``filtered_*``, else None)."""

    time: float
    label: str
    reason: str
    probabilities: Mapping[str, float] | None = None
    cost: float | None = None
    decision: Decision | None = None
    filtered_label: str | None = None
    filtered_probabilities: Mapping[str, float] | None = None


@dataclass
class _Pending:
    stamp: float
    received: float
    joints: dict[str, float]
    feet: dict[str, float] | None = None
    feet_done: bool = False
    twist_done: bool = False


class NodeCore:
    """The node without ROS: fed messages with their receive time (s, monotonic), returns what to publish.

    Thread-safe (rospy calls each subscription's callback from its own thread). ``counts`` counts the problems
    seen, by kind; ``events`` the driver faults and model reloads, by kind.

    ``model`` and ``loader`` (path → classifier, refusing with an exception) enable :meth:`reload` and the
    watch of ``model`` for a replacement (from :meth:`poll`).
    """

    def __init__(
        self,
        classifier: ClassifierLike,
        warn: Callable[[str], object],
        burst_window: float = DEFAULT_BURST_WINDOW,
        *,
        model: Path | None = None,
        loader: Callable[[Path], ClassifierLike] | None = None,
        silence: float = DEFAULT_SILENCE,
        jump_back: float = DEFAULT_JUMP_BACK,
        decider: HintDecider | None = None,
    ) -> None:
        self.warn = warn
        self.decider = decider
        self.burst_window = burst_window
        self.silence = silence
        self.jump_back = jump_back
        self.model = model
        self.loader = loader
        self.counts: Counter[str] = Counter()
        self.events: Counter[str] = Counter()
        self._use(classifier)
        self._pending: _Pending | None = None
        self._early_feet: tuple[float, dict[str, float]] | None = None
        self._twist: dict[str, float] | None = None
        self._twist_received = -math.inf
        self._twist_taken = False  # the latest twist went with a joint_states: not an early one of the next
        self._last_stamp: float | None = None
        self._last_received: float | None = None
        self._last_poll = -math.inf
        self._fast = self._slow = 0
        self._in_burst = False
        self._publishers: dict[str, int] = {}
        self._model_signature = _signature(model)
        self._next_model_check = -math.inf
        self._reload_requested = threading.Event()
        self._lock = threading.Lock()
        self._reload_lock = threading.Lock()

    def _use(self, classifier: ClassifierLike) -> None:
        self.classifier = classifier
        needed = list(classifier.signals)
        self._needs_feet = any(s.startswith("foot.") for s in needed)
        self._needs_twist = any(s.startswith("body.vel_") for s in needed)

    # ------------------------------------------------------------------ problems
    def problem(self, problem: Problem) -> None:
        """Count ``problem`` and report it the first time its kind occurs."""
        self.counts[problem.kind] += 1
        if self.counts[problem.kind] == 1:
            self.warn(f"{problem.detail} (reported once; further '{problem.kind}' problems are counted)")

    def summary(self) -> str:
        """One line on the problems seen, for the node's exit."""
        counts = ", ".join(f"{k} ×{v}" for k, v in sorted(self.counts.items()))
        return f"problems seen: {counts}" if counts else "no problems seen"

    def guard(self, kind: str, callback: Callable[..., None]) -> Callable[..., None]:
        """``callback`` made unable to raise: a ROS callback that raises would stop the node (ROS 2) or print a
        traceback per message (ROS 1); this counts and reports it once instead."""

        def guarded(*args: Any) -> None:
            try:
                callback(*args)
            except Exception as err:
                self.problem(Problem(f"{kind}.error", f"{kind} callback failed: {err!r}"))

        return guarded

    def _problems(self, problems: Iterable[Problem]) -> None:
        for p in problems:
            self.problem(p)

    def event(self, kind: str, detail: str) -> None:
        """Count a driver fault or model change and say it (one line per occurrence, not per message)."""
        self.events[kind] += 1
        self.warn(detail)

    # ------------------------------------------------------------------ driver faults
    def publishers(self, topic: str, count: int) -> None:
        """The middleware's count of publishers on ``topic`` changed: more than one is said (once per rise)."""
        with self._lock:
            before = self._publishers.get(topic, 0)
            self._publishers[topic] = count
            if count > 1 and before <= 1:
                self.event(
                    "publishers",
                    f"{topic} has {count} publishers: messages with a repeated or earlier stamp will be skipped",
                )

    def _driver_faults(self, stamp: float, received: float) -> None:
        """Recognise a restart after silence, a clock jumping back and a burst, from one ``joint_states``."""
        last_stamp, last_received = self._last_stamp, self._last_received
        self._last_received = received
        if last_received is not None and received - last_received > self.silence:
            self.event(
                "restart",
                f"joint_states back after {received - last_received:.1f} s of silence (driver restart?): "
                "the odometry twist from before is dropped",
            )
            # a twist of this very burst may have arrived just before it (topics are not ordered)
            if received - self._twist_received > self.burst_window:
                self._twist, self._twist_received = None, -math.inf
        if last_stamp is None or not math.isfinite(stamp):
            self._last_stamp = stamp if math.isfinite(stamp) else last_stamp
            return
        if stamp <= last_stamp - self.jump_back:
            self.event(
                "clock_jump",
                f"joint_states clock jumped back from t={last_stamp:.3f} s to t={stamp:.3f} s "
                "(bag played in a loop or clock restarted): buffer reset",
            )
            self.classifier.reset()
            self._last_stamp, self._fast, self._in_burst = stamp, 0, False
            return
        if stamp <= last_stamp:
            self.problem(
                Problem(
                    "joint_states.repeated",
                    f"joint_states stamp t={stamp:.3f} s repeats or precedes the last one (t={last_stamp:.3f} s): "
                    "two publishers on one topic? Such messages are skipped",
                )
            )
            return
        # a burst: stamps advance at the driver's pace but the messages arrive (almost) at once
        fast = last_received is not None and received - last_received < 0.1 * (stamp - last_stamp)
        self._fast = self._fast + 1 if fast else 0
        self._slow = 0 if fast else self._slow + 1
        if self._fast >= BURST_LENGTH and not self._in_burst:
            self._in_burst = True
            self.event(
                "burst",
                f"burst of queued joint_states (≥ {BURST_LENGTH} arrived at once, from t={stamp:.3f} s): "
                "messages the middleware dropped reset the window; normal pace restores the pairing",
            )
        elif self._slow >= BURST_LENGTH:  # back at the driver's pace for a while: a next burst is said again
            self._in_burst = False
        self._last_stamp = stamp

    # ------------------------------------------------------------------ model
    def request_reload(self) -> None:
        """Ask for a reload at the next :meth:`poll` (safe from a signal handler: only sets a flag)."""
        self._reload_requested.set()

    def reload(self, why: str = "on request") -> tuple[bool, str]:
        """Load ``model`` again and swap it in atomically; a file that fails to load is refused (the old model
        keeps running). Returns (success, the one line said)."""
        if self.model is None or self.loader is None:
            return False, "this node cannot reload its model (no model path)"
        with self._reload_lock:
            signature = _signature(self.model)
            try:
                classifier = self.loader(self.model)
            except Exception as err:
                self._model_signature = signature  # do not retry the same bad file every check
                message = f"refused the new model {self.model} ({why}): {first_line(err)}; the old model keeps running"
                self.event("reload_refused", message)
                return False, message
            with self._lock:
                self._pending = None
                self._use(classifier)
                self._model_signature = signature
                self._last_stamp = None
            message = f"loaded the model {self.model} ({why}; {len(classifier.signals)} signals): buffer refilling"
            self.event("reload", message)
            return True, message

    def _maintain(self, now: float) -> None:
        if self._reload_requested.is_set():
            self._reload_requested.clear()
            self.reload("SIGHUP")
        if self.model is None or now < self._next_model_check:
            return
        self._next_model_check = now + MODEL_CHECK_PERIOD
        signature = _signature(self.model)
        if signature != self._model_signature and signature is not None:
            self.reload("model file replaced on disk")

    # ------------------------------------------------------------------ messages in
    def on_joint_states(self, msg: Any, received: float) -> list[Output]:
        with self._lock:
            out = self._flush()
            try:
                stamp, joints, problems = joint_signals(msg)
            except BadMessageError as err:
                self.problem(err.problem)
                return [*out, Output(math.nan, UNKNOWN, f"skipped: {err}")]
            except Exception as err:  # a message object of the wrong shape: never let it kill the node
                self.problem(Problem("joint_states.unreadable", f"unreadable joint_states: {err!r}"))
                return [*out, Output(math.nan, UNKNOWN, f"skipped: unreadable joint_states ({err})")]
            self._problems(problems)
            self._driver_faults(stamp, received)
            pending = _Pending(stamp, received, joints)
            if self._early_feet is not None and received - self._early_feet[0] <= self.burst_window:
                pending.feet, pending.feet_done = self._early_feet[1], True
            self._early_feet = None
            pending.twist_done = not self._twist_taken and received - self._twist_received <= self.burst_window
            self._twist_taken = self._twist_taken or pending.twist_done
            self._pending = pending
            return out + self._emit_if_complete()

    def on_feet(self, msg: Any, received: float) -> list[Output]:
        with self._lock:
            values: dict[str, float] | None
            try:
                values, problems = foot_signals(msg)
                self._problems(problems)
            except BadMessageError as err:
                self.problem(err.problem)
                values = None
            except Exception as err:
                self.problem(Problem("feet.unreadable", f"unreadable feet message: {err!r}"))
                values = None
            return self._feet(values, received)

    def on_bad_feet(self, problem: Problem, received: float) -> list[Output]:
        """A feet message arrived but could not even be decoded (ROS 1: an unknown FootStateArray layout)."""
        with self._lock:
            self.problem(problem)
            return self._feet(None, received)

    def _feet(self, values: dict[str, float] | None, received: float) -> list[Output]:
        pending = self._pending
        if pending is not None and not pending.feet_done and received - pending.received <= self.burst_window:
            pending.feet, pending.feet_done = values, True
            return self._emit_if_complete()
        self._early_feet = None if values is None else (received, values)
        return []

    def on_twist(self, msg: Any, received: float) -> list[Output]:
        with self._lock:
            try:
                values, problems = twist_signals(msg)
                self._problems(problems)
                self._twist, self._twist_received, self._twist_taken = values, received, False
            except BadMessageError as err:
                self.problem(err.problem)
            except Exception as err:
                self.problem(Problem("twist.unreadable", f"unreadable odometry twist: {err!r}"))
            pending = self._pending
            if pending is not None and received - pending.received <= self.burst_window:
                pending.twist_done = self._twist_taken = True
                return self._emit_if_complete()
            return []

    def poll(self, now: float) -> list[Output]:
        """Send the pending sample once its burst window has closed (call this from a timer); also carry out a
        requested reload and look at the model file for a replacement.

        The window must already have been closed at the previous poll: messages that arrived in time may still
        wait in the middleware when a late timer fires (rclpy runs ready timers before ready subscriptions), and
        they are handled before the next poll."""
        self._maintain(now)
        with self._lock:
            closed_by, self._last_poll = self._last_poll, now
            if self._pending is not None and closed_by - self._pending.received > self.burst_window:
                return self._flush()
            return []

    # ------------------------------------------------------------------ samples out
    def _emit_if_complete(self) -> list[Output]:
        p = self._pending
        if p is None:
            return []
        if (p.feet_done or not self._needs_feet) and (p.twist_done or not self._needs_twist):
            return self._flush()
        return []

    def _flush(self) -> list[Output]:
        p, self._pending = self._pending, None
        if p is None:
            return []
        sample = dict(p.joints)
        if p.feet is not None:
            sample.update(p.feet)
        elif not p.feet_done and self._needs_feet:
            self.problem(Problem("feet.missing", f"no feet message with the joint_states of t={p.stamp:.3f} s"))
        if self._twist is None:
            if self._needs_twist:
                self.problem(Problem("twist.missing", "no odometry twist received yet"))
        else:
            sample.update(self._twist)
            if not p.twist_done and self._needs_twist:
                self.problem(
                    Problem(
                        "twist.late",
                        f"no odometry twist with the joint_states of t={p.stamp:.3f} s: using the previous one",
                    )
                )
        return [self._classify(p.stamp, sample)]

    def _classify(self, t: float, sample: Mapping[str, float]) -> Output:
        try:
            prediction = self.classifier.update(t, sample)
        except Exception as err:  # the classifier promises not to raise; the node must not die if it does
            self.problem(Problem("classifier.error", f"classifier failed at t={t:.3f} s: {err!r}"))
            return Output(t, UNKNOWN, f"classifier error: {err}")
        if prediction is None:
            return Output(t, UNKNOWN, str(self.classifier.status) or WARMING_UP)
        label, probabilities, cost = str(prediction.label), dict(prediction.probabilities), float(prediction.cost)
        filtered_label, filtered = None, None
        raw = getattr(prediction, "raw_probabilities", None)
        if raw is not None:  # smoothing on: the usual topics stay raw, the smoothed output goes beside them
            filtered_label, filtered = label, probabilities
            label, probabilities = str(getattr(prediction, "raw_label", label)), dict(raw)
            costs = getattr(self.classifier, "costs", {})
            cost = float(costs.get(label, costs.get(UNKNOWN, cost)))
        decision = None
        if self.decider is not None:
            decision = self.decider.update(t, label, label_probability(label, probabilities))
        return Output(t, label, str(prediction.reason), probabilities, cost, decision, filtered_label, filtered)


def _signature(path: Path | None) -> tuple[int, int, int] | None:
    """What changes when a file is replaced or rewritten: inode, size, modification time (None: unreadable)."""
    if path is None:
        return None
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def with_overrides(config: NodeConfig, overrides: Mapping[str, Any]) -> NodeConfig:
    """``config`` with the non-empty values of ``overrides`` (ROS parameters named like the fields)."""
    known = {f.name for f in fields(config)}
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known or value in (None, ""):
            continue
        if name in ("model", "profiles"):
            value = Path(value)
        elif isinstance(getattr(config, name), bool):
            value = value if isinstance(value, bool) else str(value).lower() in ("1", "true", "yes")
        elif name == "burst_window" or isinstance(getattr(config, name), float):
            value = float(value)
        changes[name] = value
    return replace(config, **changes)


# ---------------------------------------------------------------------------------------------------- terrain map
MAP_TOPICS = {"odometry": "odometry", "cost": "terrain/map/cost", "class": "terrain/map/class"}
"""The map's topics relative to the namespace: the driver's odometry in (``nav_msgs/Odometry``, for the pose), the
traversability cost grid and the class grid out (``nav_msgs/OccupancyGrid``)."""
DEFAULT_MAP_RATE = 1.0
"""Hz at which the node publishes the two grids."""


@dataclass(frozen=True)
class MapConfig:
    """The node's terrain map (:mod:`proprioterrain.terrain_map`): grid, frame, publishing rate and topics.

    ``frame`` is the grids' ``header.frame_id`` (None = the odometry's own frame, ``odom`` until one arrived);
    ``origin`` the frame position of the map's centre (None = where the robot starts); topics default to
    :data:`MAP_TOPICS` under the namespace.
    """

    enabled: bool = True
    resolution: float = DEFAULT_RESOLUTION
    extent: float = DEFAULT_EXTENT
    frame: str | None = None
    origin: tuple[float, float] | None = None
    rate: float = DEFAULT_MAP_RATE
    min_confidence: float = DEFAULT_MIN_CONFIDENCE
    spatial: float = DEFAULT_SPATIAL
    odometry_topic: str | None = None
    cost_topic: str | None = None
    class_topic: str | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise InputError(f"map rate must be a positive number of Hz, got {self.rate}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise InputError(f"map resolution must be a positive number of metres, got {self.resolution}")
        if not (math.isfinite(self.extent) and self.extent >= self.resolution):
            raise InputError(f"map extent must be at least one cell ({self.resolution} m), got {self.extent}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise InputError(f"map min confidence must be in [0, 1], got {self.min_confidence}")
        if not (math.isfinite(self.spatial) and self.spatial >= 0.0):
            raise InputError(f"map spatial coupling must be a number ≥ 0, got {self.spatial}")

    def topics(self, driver: Driver, namespace: str | None) -> tuple[str, str, str]:
        """(odometry in, cost grid out, class grid out), resolved under ``namespace`` (None: the driver's)."""
        ns = DEFAULT_NAMESPACE[driver] if namespace is None else namespace
        return (
            self.odometry_topic or _join(ns, MAP_TOPICS["odometry"]),
            self.cost_topic or _join(ns, MAP_TOPICS["cost"]),
            self.class_topic or _join(ns, MAP_TOPICS["class"]),
        )

    def to_argv(self) -> list[str]:
        """The ``ros1``/``ros2`` sub-command options that rebuild this configuration."""
        if not self.enabled:
            return ["--no-map"]
        argv = ["--map-resolution", repr(self.resolution), "--map-extent", repr(self.extent)]
        argv += ["--map-rate", repr(self.rate), "--map-min-confidence", repr(self.min_confidence)]
        argv += ["--map-spatial", repr(self.spatial)]
        if self.frame:
            argv += ["--map-frame", self.frame]
        if self.origin is not None:
            argv.append(f"--map-origin={self.origin[0]!r},{self.origin[1]!r}")  # "=": X may be negative
        for name in ("odometry_topic", "cost_topic", "class_topic"):
            value = getattr(self, name)
            if value:
                argv += [f"--map-{name.replace('_', '-')}" if name != "odometry_topic" else "--odometry-topic", value]
        return argv


@dataclass(frozen=True)
class Grid:
    """What a ``nav_msgs/OccupancyGrid`` carries: ``data`` row-major from the cell at ``origin`` (its lower-left
    corner in ``frame``), ``stamp`` the time (s) of the last window fused."""

    frame: str
    stamp: float
    resolution: float
    width: int
    height: int
    origin: tuple[float, float]
    data: list[int]


def map_grids(layers: MapLayers, stamp: float) -> tuple[Grid, Grid]:
    """The (traversability cost, class) grids of ``layers`` stamped ``stamp`` (s, the last window fused): what the
    nodes publish and ``replay --mcap`` records. The class grid's cells hold the index of the terrain in the
    model's classes (−1 unvisited)."""
    rows, cols = layers.shape

    def grid(data: Any) -> Grid:
        return Grid(layers.frame, stamp, layers.resolution, cols, rows, layers.origin, data.reshape(-1).tolist())

    return grid(layers.cost_layer), grid(layers.class_layer)


def _set_stamp(stamp: Any, t: float) -> None:
    """Set a ROS time object to ``t`` s: ``secs``/``nsecs`` (ROS 1 genpy) or ``sec``/``nanosec`` (ROS 2)."""
    ns = round(t * 1e9)
    sec, nsec = ns // 1_000_000_000, ns % 1_000_000_000
    if hasattr(stamp, "nanosec"):
        stamp.sec, stamp.nanosec = sec, nsec
    else:
        stamp.secs, stamp.nsecs = sec, nsec


def _int8_like(blank: Any, values: Sequence[int]) -> Any:
    """``values`` in the container type a default message has for an ``int8[]`` (rclpy: ``array('b')``; rosbags:
    a numpy array; genpy: a list)."""
    if isinstance(blank, int_array):
        return int_array("b", values)
    if isinstance(blank, np.ndarray):
        return np.asarray(values, dtype=np.int8)
    return list(values)


def grid_message(msg: Any, grid: Grid, now: float) -> Any:
    """Fill ``msg``, a default-constructed ``nav_msgs/OccupancyGrid`` (rospy, rclpy or rosbags), with ``grid``;
    stamped with the grid's time, or ``now`` when nothing was fused yet. Returns ``msg``."""
    _set_stamp(msg.header.stamp, grid.stamp if math.isfinite(grid.stamp) else now)
    msg.header.frame_id = grid.frame
    _set_stamp(msg.info.map_load_time, grid.stamp if math.isfinite(grid.stamp) else now)
    msg.info.resolution = float(grid.resolution)
    msg.info.width, msg.info.height = grid.width, grid.height
    msg.info.origin.position.x, msg.info.origin.position.y = grid.origin
    msg.info.origin.orientation.w = 1.0
    msg.data = _int8_like(msg.data, grid.data)
    return msg


def speed_limit_message(msg: Any, decision: Decision) -> Any:
    """Fill ``msg``, a default-constructed ``nav2_msgs/SpeedLimit`` (rospy, rclpy or rosbags), with the speed
    limit of ``decision`` in m/s, stamped with the decision's time. Returns ``msg``."""
    _set_stamp(msg.header.stamp, decision.time)
    msg.percentage = False
    msg.speed_limit = float(decision.profile.speed_limit)
    return msg


_POSE_NAMES = tuple(footprint_signals("odom")[:7])


class NodeMap:
    """The node's terrain map: the latest odometry pose, the stance feet of each sample the classifier took, each
    classified window fused; the grids on request (:meth:`grids`). Thread-safe.

    :meth:`wrap` puts it between :class:`NodeCore` and the classifier, so the node's logic stays as it is: every
    sample and its prediction pass through. A sample the classifier skipped (``Prediction.sample``) is not
    pushed; a buffer reset also resets the map's window. Samples before the first odometry message are not mapped.
    """

    def __init__(self, config: MapConfig, warn: Callable[[str], object] | None = None) -> None:
        self.config = config
        self.warn = warn
        self.failures = 0
        self._lock = threading.Lock()
        self._pose: list[float] | None = None
        self._odom_frame = "odom"
        self._map: TerrainMap | None = None
        self._stamp = math.nan

    def on_odometry(self, msg: Any) -> None:
        """A ``nav_msgs/Odometry``: keep its pose (and frame) for the next samples."""
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        pose = [float(p.x), float(p.y), float(p.z), float(q.x), float(q.y), float(q.z), float(q.w)]
        if not all(math.isfinite(v) for v in pose):
            return
        with self._lock:
            self._pose = pose
            self._odom_frame = str(msg.header.frame_id) or self._odom_frame

    def wrap(self, classifier: ClassifierLike) -> ClassifierLike:
        """``classifier`` with every sample and prediction also going into this map."""
        return _MappingClassifier(classifier, self)

    def _bind(self, classifier: ClassifierLike) -> None:
        """Use the classes, costs and window of ``classifier`` (a new, empty map when they change)."""
        classes = tuple(getattr(classifier, "classes", ()))
        costs = dict(getattr(classifier, "costs", {}) or {})
        window = int(getattr(classifier, "window", 1))
        with self._lock:
            old = self._map
            if old is not None and old.classes == classes and old.window == window:
                return
            c = self.config
            self._map = TerrainMap(
                classes, costs, window=window, resolution=c.resolution, width=c.extent, height=c.extent,
                origin=c.origin, frame=c.frame or self._odom_frame, min_confidence=c.min_confidence,
                spatial=c.spatial,
            )  # fmt: skip

    def _observe(self, t: float, sample: Mapping[str, float], prediction: PredictionLike | None) -> None:
        with self._lock:
            tmap, pose = self._map, self._pose
            if tmap is None or pose is None:
                return
            fate = None if prediction is None else prediction.sample
            if fate == SKIPPED:
                return
            if fate == RESET:
                tmap.reset_window()
            names = [*_POSE_NAMES, *sample]
            feet = footprints(names, [[*pose, *(float(v) for v in sample.values())]])
            tmap.push(feet.at(0))
            raw = None if prediction is None else getattr(prediction, "raw_probabilities", None)
            label = "" if prediction is None else str(getattr(prediction, "raw_label", "") or prediction.label)
            if prediction is not None and not prediction.reason and label != UNKNOWN:
                probabilities = raw if raw is not None else prediction.probabilities
                if tmap.fuse([float(probabilities.get(c, 0.0)) for c in tmap.classes]):
                    self._stamp = t

    def failed(self, err: BaseException) -> None:
        """A sample that could not be mapped: counted, reported through ``warn`` the first time."""
        self.failures += 1
        if self.failures == 1 and self.warn is not None:
            self.warn(f"terrain map: a sample could not be mapped ({first_line(err)}); further failures are counted")

    def reset_window(self) -> None:
        with self._lock:
            if self._map is not None:
                self._map.reset_window()

    def layers(self) -> MapLayers | None:
        """A snapshot of the map (None before the first sample was mapped)."""
        with self._lock:
            if self._map is None or self._map.origin is None:
                return None
            return replace(self._map.layers(), frame=self.config.frame or self._odom_frame)

    def grids(self) -> tuple[Grid, Grid] | None:
        """(traversability cost, class) grids of the current map (:func:`map_grids`), None while nothing was
        mapped."""
        layers = self.layers()
        return None if layers is None else map_grids(layers, self._stamp)


class _MappingClassifier:
    """A classifier whose samples and predictions also feed a :class:`NodeMap` (see :meth:`NodeMap.wrap`)."""

    def __init__(self, inner: ClassifierLike, node_map: NodeMap) -> None:
        self.inner = inner
        self.node_map = node_map
        node_map._bind(inner)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def signals(self) -> Sequence[str]:
        return self.inner.signals

    @property
    def status(self) -> str:
        return self.inner.status

    def update(self, t: float, sample: Mapping[str, float]) -> PredictionLike | None:
        prediction = self.inner.update(t, sample)
        try:
            self.node_map._observe(t, sample, prediction)
        except Exception as err:  # the map must never stop the classification: the sample is not mapped
            self.node_map.failed(err)
        return prediction

    def require(self, available: Iterable[str], *, source: str = "input") -> None:
        self.inner.require(available, source=source)

    def reset(self) -> None:
        self.inner.reset()
        self.node_map.reset_window()
