"""What the ROS 1 and ROS 2 terrain nodes share, with no ROS import: topics, message → sample, the node's logic.

Both drivers publish one burst of messages per robot state: ``joint_states`` (stamped with the acquisition
time), ``status/feet`` (no stamp) and ``odometry/twist``, in quick succession on separate topics, so their
arrival order is not guaranteed. :class:`NodeCore` pairs the feet message received within ``burst_window``
seconds of a ``joint_states`` with it, adds the latest twist, turns the lot into one sample (signal name →
value, the 144-signal naming) and feeds it to the streaming classifier. A sample is complete as soon as the
messages the model needs have arrived; otherwise it is sent when the window closes (:meth:`NodeCore.poll`) or the
next ``joint_states`` arrives, without what is missing.

Messages are read by attribute, so the same code reads rospy (genpy), rclpy and ``rosbags`` message objects.
Problems (a missing joint, NaN, a feet message without four feet, ...) are reported once per kind through the
``warn`` callback and never raise: a message that cannot be used is skipped, and for every ``joint_states``
received the node publishes one output, ``"unknown"`` with the reason when there is no prediction.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal, Protocol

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
from proprioterrain.streaming import UNKNOWN, StreamingClassifier

__all__ = [
    "DEFAULT_BURST_WINDOW",
    "DEFAULT_NAMESPACE",
    "OUTPUT_TOPICS",
    "UNKNOWN",
    "WARMING_UP",
    "BadMessageError",
    "ClassifierLike",
    "NodeConfig",
    "NodeCore",
    "Output",
    "PredictionLike",
    "Problem",
    "Topics",
    "available_signals",
    "check_model",
    "foot_signals",
    "joint_signals",
    "load_classifier",
    "probability_layout",
    "stamp_seconds",
    "twist_signals",
    "with_overrides",
]

Driver = Literal["ros1", "ros2"]

WARMING_UP = "buffer filling"
DEFAULT_BURST_WINDOW = 0.01
"""Seconds after a ``joint_states`` within which the feet and twist of the same driver callback arrive; at most
half the driver's period (60 ms for ``spot_ros``, 20 ms for ``spot_ros2`` at 50 Hz)."""

DEFAULT_NAMESPACE: dict[Driver, str] = {"ros1": "/spot", "ros2": ""}
"""``spot_ros`` publishes under ``/spot`` (``joint_states`` at the root); ``spot_ros2`` under ``/<spot_name>``,
the root when no name is set."""

OUTPUT_TOPICS = {
    "label": "terrain/label",
    "probabilities": "terrain/probabilities",
    "cost": "terrain/cost",
    "reason": "terrain/reason",
}
"""What the node publishes, relative to its namespace: the terrain label (``std_msgs/String``), the class
probabilities (``std_msgs/Float32MultiArray``, see :func:`probability_layout`), the traversability cost
(``std_msgs/Float32``) and why there is no confident label (``std_msgs/String``, empty when fine)."""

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


class ClassifierLike(Protocol):
    """The streaming classifier as the nodes use it (``proprioterrain.streaming.StreamingClassifier``)."""

    @property
    def signals(self) -> Sequence[str]: ...
    @property
    def status(self) -> str: ...
    def update(self, t: float, sample: Mapping[str, float]) -> PredictionLike | None: ...
    def require(self, available: Iterable[str], *, source: str = ...) -> None: ...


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
        )

    def to_argv(self) -> list[str]:
        """The ``ros1``/``ros2`` sub-command options that rebuild this configuration."""
        argv = ["--model", str(self.model)]
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "model" or value is None or (f.name == "burst_window" and value == DEFAULT_BURST_WINDOW):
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


def load_classifier(model: Path, driver: Driver) -> ClassifierLike:
    """Load the streaming classifier from ``model`` once, at start-up, and refuse a model the driver can't feed."""
    classifier: ClassifierLike = StreamingClassifier.load(model)
    check_model(classifier, driver, model)
    return classifier


def probability_layout(classes: Iterable[str]) -> str:
    """The label of the one dimension of the probabilities message: the class names, comma-separated."""
    return ",".join(classes)


# ---------------------------------------------------------------------------------------------------- the node
@dataclass(frozen=True)
class Output:
    """One published result: label and reason always; probabilities and cost when there is a prediction."""

    time: float
    label: str
    reason: str
    probabilities: Mapping[str, float] | None = None
    cost: float | None = None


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
    seen, by kind.
    """

    def __init__(
        self, classifier: ClassifierLike, warn: Callable[[str], object], burst_window: float = DEFAULT_BURST_WINDOW
    ) -> None:
        self.classifier = classifier
        self.warn = warn
        self.burst_window = burst_window
        self.counts: Counter[str] = Counter()
        needed = list(classifier.signals)
        self._needs_feet = any(s.startswith("foot.") for s in needed)
        self._needs_twist = any(s.startswith("body.vel_") for s in needed)
        self._pending: _Pending | None = None
        self._early_feet: tuple[float, dict[str, float]] | None = None
        self._twist: dict[str, float] | None = None
        self._twist_received = -math.inf
        self._lock = threading.Lock()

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
            pending = _Pending(stamp, received, joints)
            if self._early_feet is not None and received - self._early_feet[0] <= self.burst_window:
                pending.feet, pending.feet_done = self._early_feet[1], True
            self._early_feet = None
            pending.twist_done = received - self._twist_received <= self.burst_window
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
                self._twist, self._twist_received = values, received
            except BadMessageError as err:
                self.problem(err.problem)
            except Exception as err:
                self.problem(Problem("twist.unreadable", f"unreadable odometry twist: {err!r}"))
            pending = self._pending
            if pending is not None and received - pending.received <= self.burst_window:
                pending.twist_done = True
                return self._emit_if_complete()
            return []

    def poll(self, now: float) -> list[Output]:
        """Send the pending sample once its burst window has closed (call this from a timer)."""
        with self._lock:
            if self._pending is not None and now - self._pending.received > self.burst_window:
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
        return Output(
            t,
            str(prediction.label),
            str(prediction.reason),
            dict(prediction.probabilities),
            float(prediction.cost),
        )


def with_overrides(config: NodeConfig, overrides: Mapping[str, Any]) -> NodeConfig:
    """``config`` with the non-empty values of ``overrides`` (ROS parameters named like the fields)."""
    known = {f.name for f in fields(config)}
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known or value in (None, ""):
            continue
        if name == "model":
            value = Path(value)
        elif name == "burst_window":
            value = float(value)
        changes[name] = value
    return replace(config, **changes)
