"""Terrain profiles and the decision, with hysteresis, of when to act on a terrain change.

A :class:`TerrainProfile` says what a terrain means for the robot: its traversability ``cost`` (0-1), the
friction hint ``ground_mu_hint`` for Spot's gait (0.2-0.8, the SDK's range), the ``grated_surfaces_mode``
(off/on/auto, ``spot_msgs/TerrainParams``) and a ``speed_limit`` (m/s). :class:`Profiles` is the validated set,
built from a plain mapping (:meth:`Profiles.from_mapping`) or YAML text (:func:`parse_profiles`); the shipped
default (package data ``profiles.yaml``) is :func:`default_profiles`, the one source of the default costs. Reading
a user's file is the adapters' job (:func:`proprioterrain.io.load_profiles`).

:class:`HintDecider` turns the per-sample labels into few, stable decisions: a new terrain is acted on only once
it has been the label with probability ≥ ``min_probability`` for ≥ ``min_duration`` s, and at most once per
``min_interval`` s. A switch to ``unknown`` uses :attr:`Profiles.cautious`. No ROS, no files: the nodes and
``replay`` only carry the decisions out.
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any, Literal

import yaml

from proprioterrain.errors import InputError, first_line

__all__ = [
    "DEFAULT_MIN_DURATION",
    "DEFAULT_MIN_INTERVAL",
    "DEFAULT_MIN_PROBABILITY",
    "GRATED_SURFACES_CODES",
    "MAX_SPEED",
    "MU_RANGE",
    "UNKNOWN",
    "Decision",
    "GratedSurfacesMode",
    "HintDecider",
    "Profiles",
    "TerrainProfile",
    "decide",
    "default_profiles",
    "label_probability",
    "model_profiles",
    "parse_profiles",
]

UNKNOWN = "unknown"
MU_RANGE = (0.2, 0.8)
"""The range of ``ground_mu_hint`` the Spot SDK documents."""
MAX_SPEED = 1.6
"""Spot's top walking speed, m/s: the largest ``speed_limit`` a profile may give."""

GratedSurfacesMode = Literal["off", "on", "auto"]
GRATED_SURFACES_CODES: Mapping[str, int] = {"off": 1, "on": 2, "auto": 3}
"""``spot_msgs/TerrainParams`` constants: GRATED_SURFACES_MODE_OFF=1, _ON=2, _AUTO=3 (0 is UNKNOWN, never sent)."""

DEFAULT_MIN_PROBABILITY = 0.7
DEFAULT_MIN_DURATION = 1.0
DEFAULT_MIN_INTERVAL = 5.0

_FIELDS = ("cost", "ground_mu_hint", "grated_surfaces_mode", "speed_limit")
_TOP_KEYS = ("terrains",)
SHIPPED = "profiles.yaml"


@dataclass(frozen=True)
class TerrainProfile:
    """What one terrain means for the robot (see the module doc for the units and ranges)."""

    terrain: str
    cost: float
    ground_mu_hint: float
    grated_surfaces_mode: GratedSurfacesMode
    speed_limit: float

    @property
    def grated_surfaces_code(self) -> int:
        """The ``spot_msgs/TerrainParams`` constant of :attr:`grated_surfaces_mode`."""
        return GRATED_SURFACES_CODES[self.grated_surfaces_mode]


def _number(value: Any, where: str, low: float, high: float, *, open_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{where} must be a number, got {value!r}")
    x = float(value)
    below = x <= low if open_low else x < low
    if not math.isfinite(x) or below or x > high:
        bracket = "(" if open_low else "["
        raise InputError(f"{where} must be in {bracket}{low:g}, {high:g}], got {value!r}")
    return x


def _mode(value: Any, where: str) -> GratedSurfacesMode:
    if isinstance(value, bool):  # YAML 1.1 reads unquoted on/off as booleans
        return "on" if value else "off"
    if value == "off" or value == "on" or value == "auto":
        return value
    raise InputError(f"{where} must be one of off, on, auto, got {value!r}")


def _profile(terrain: str, entry: Any, where: str) -> TerrainProfile:
    if not isinstance(entry, Mapping):
        raise InputError(f"{where}: expected a mapping of {', '.join(_FIELDS)}, got {entry!r}")
    unknown = [str(k) for k in entry if k not in _FIELDS]
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r} (expected {', '.join(_FIELDS)})")
    missing = [k for k in _FIELDS if k not in entry]
    if missing:
        raise InputError(f"{where}: missing {', '.join(missing)}")
    return TerrainProfile(
        terrain,
        cost=_number(entry["cost"], f"{where}: cost", 0.0, 1.0),
        ground_mu_hint=_number(entry["ground_mu_hint"], f"{where}: ground_mu_hint", *MU_RANGE),
        grated_surfaces_mode=_mode(entry["grated_surfaces_mode"], f"{where}: grated_surfaces_mode"),
        speed_limit=_number(entry["speed_limit"], f"{where}: speed_limit", 0.0, MAX_SPEED, open_low=True),
    )


@dataclass(frozen=True)
class Profiles:
    """A validated set of terrain profiles, always with ``unknown``; ``source`` names where it came from."""

    terrains: Mapping[str, TerrainProfile]
    source: str = "profiles"

    @classmethod
    def from_mapping(cls, data: Any, source: str = "profiles") -> Profiles:
        """Validate ``{"terrains": {name: {cost, ground_mu_hint, grated_surfaces_mode, speed_limit}}}``.

        Unknown keys, missing keys, wrong types, out-of-range values and a set without ``unknown`` raise
        :class:`~proprioterrain.errors.InputError` with one line starting with ``source``.
        """
        if not isinstance(data, Mapping):
            raise InputError(f"{source}: expected a mapping with key 'terrains', got {type(data).__name__}")
        extra = [str(k) for k in data if k not in _TOP_KEYS]
        if extra:
            raise InputError(f"{source}: unknown key {extra[0]!r} (expected {', '.join(_TOP_KEYS)})")
        terrains = data.get("terrains")
        if not isinstance(terrains, Mapping) or not terrains:
            raise InputError(f"{source}: 'terrains' must be a non-empty mapping of terrain name → profile")
        profiles: dict[str, TerrainProfile] = {}
        for name, entry in terrains.items():
            if not isinstance(name, str) or not name:
                raise InputError(f"{source}: terrain names must be non-empty strings, got {name!r}")
            profiles[name] = _profile(name, entry, f"{source}: terrain {name!r}")
        if UNKNOWN not in profiles:
            raise InputError(f"{source}: no profile for {UNKNOWN!r} (required: it is used when no terrain is known)")
        return cls(profiles, source)

    def costs(self) -> dict[str, float]:
        """Terrain → traversability cost (the streaming classifier's ``cost_map``)."""
        return {name: p.cost for name, p in self.terrains.items()}

    def require(self, classes: Iterable[str]) -> None:
        """Refuse, with one line, a profile set lacking one of the model's terrains."""
        missing = [c for c in classes if c not in self.terrains]
        if missing:
            names = ", ".join(repr(c) for c in missing)
            raise InputError(f"{self.source}: no profile for the model's terrain(s) {names}")

    def select(self, classes: Iterable[str]) -> Profiles:
        """The profiles of ``classes`` (the model's terrains) and ``unknown``; refuses a missing one."""
        wanted = list(classes)
        self.require(wanted)
        return Profiles({c: self.terrains[c] for c in [*wanted, UNKNOWN]}, self.source)

    @property
    def cautious(self) -> TerrainProfile:
        """What a switch to ``unknown`` uses: ``unknown``'s cost and grated mode with the lowest speed limit and
        the lowest friction hint of the set (a low hint makes the gait careful; too high a hint makes it slip)."""
        unknown = self.terrains[UNKNOWN]
        return TerrainProfile(
            UNKNOWN,
            cost=unknown.cost,
            ground_mu_hint=min(p.ground_mu_hint for p in self.terrains.values()),
            grated_surfaces_mode=unknown.grated_surfaces_mode,
            speed_limit=min(p.speed_limit for p in self.terrains.values()),
        )

    def profile(self, terrain: str) -> TerrainProfile:
        """The profile acted on for ``terrain``: its own, :attr:`cautious` for ``unknown`` or an unlisted one."""
        if terrain == UNKNOWN or terrain not in self.terrains:
            return self.cautious
        return self.terrains[terrain]


def parse_profiles(text: str, source: str = "profiles") -> Profiles:
    """:class:`Profiles` from YAML text; malformed YAML is one line naming ``source``."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise InputError(f"{source}: malformed YAML: {first_line(err)}") from None
    return Profiles.from_mapping(data, source)


@functools.cache
def default_profiles() -> Profiles:
    """The shipped profiles (package data ``proprioterrain/profiles.yaml``), parsed once."""
    text = resources.files("proprioterrain").joinpath(SHIPPED).read_text(encoding="utf-8")
    return parse_profiles(text, f"shipped {SHIPPED}")


def model_profiles(classes: Iterable[str], profiles: Profiles | None = None) -> Profiles:
    """The profiles acted on for a model's terrains ``classes``: ``profiles`` (a user's, which must cover every
    one) or the shipped ones (terrains they lack act as ``unknown``)."""
    wanted = list(classes)
    if profiles is not None:
        return profiles.select(wanted)
    shipped = default_profiles()
    return shipped.select([c for c in wanted if c in shipped.terrains])


# ---------------------------------------------------------------------------------------------------- decisions
@dataclass(frozen=True)
class Decision:
    """A terrain change acted on at ``time`` (s): ``terrain`` (the label, maybe ``unknown``) and the profile
    whose values are sent (for ``unknown``: :attr:`Profiles.cautious`)."""

    time: float
    terrain: str
    profile: TerrainProfile

    def as_dict(self) -> dict[str, Any]:
        """The mobility hint's fields: what was (or would have been) sent to the robot."""
        p = self.profile
        return {
            "time": self.time,
            "terrain": self.terrain,
            "cost": p.cost,
            "ground_mu_hint": p.ground_mu_hint,
            "grated_surfaces_mode": p.grated_surfaces_mode,
            "speed_limit": p.speed_limit,
        }


def label_probability(label: str, probabilities: Mapping[str, float]) -> float:
    """The belief in ``label`` fed to :class:`HintDecider`: its vote share; ``unknown`` (set by the novelty test,
    not by the vote) counts as certain."""
    if label == UNKNOWN:
        return 1.0
    return float(probabilities.get(label, 0.0))


class HintDecider:
    """Acts on a terrain change only once the belief is stable, and not too often.

    Fed one (time, label, probability) per classified sample (:meth:`update`). A *run* is a stretch of samples
    with the same label, each with probability ≥ ``min_probability``; a sample below it or of another label ends
    the run. When a run's label differs from the terrain last acted on, has lasted ≥ ``min_duration`` s
    (time of the current sample − time of the run's first) and ≥ ``min_interval`` s have passed since the last
    decision, it is decided: :meth:`update` returns the :class:`Decision`, else None. A change that is stable
    but comes too soon is decided as soon as the interval is over, if the run still holds. The first decision
    needs no interval. Times must increase (the nodes' and replay's stamps do).
    """

    def __init__(
        self,
        profiles: Profiles,
        *,
        min_probability: float = DEFAULT_MIN_PROBABILITY,
        min_duration: float = DEFAULT_MIN_DURATION,
        min_interval: float = DEFAULT_MIN_INTERVAL,
    ) -> None:
        for name, value in (
            ("min_probability", min_probability),
            ("min_duration", min_duration),
            ("min_interval", min_interval),
        ):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a finite number ≥ 0, got {value!r}")
        if min_probability > 1:
            raise InputError(f"min_probability must be at most 1, got {min_probability!r}")
        self.profiles = profiles
        self.min_probability = float(min_probability)
        self.min_duration = float(min_duration)
        self.min_interval = float(min_interval)
        self.reset()

    def reset(self) -> None:
        """Forget the run and the last decision (e.g. after a model reload)."""
        self.current: str | None = None
        self._last_decision = -math.inf
        self._run: str | None = None
        self._run_start = math.nan

    def update(self, t: float, label: str, probability: float) -> Decision | None:
        """Feed one classified sample; the decision it triggers, or None."""
        if not math.isfinite(t):
            return None
        if probability >= self.min_probability:
            if label != self._run:
                self._run, self._run_start = label, t
        else:
            self._run = None
        run = self._run
        if (
            run is None
            or run == self.current
            or t - self._run_start < self.min_duration
            or t - self._last_decision < self.min_interval
        ):
            return None
        self.current, self._last_decision = run, t
        return Decision(t, run, self.profiles.profile(run))


def decide(decider: HintDecider, samples: Iterable[tuple[float, str, Mapping[str, float]]]) -> list[Decision]:
    """Every decision of ``decider`` over (time, label, probabilities) samples, in order (offline use)."""
    out = []
    for t, label, probabilities in samples:
        d = decider.update(t, label, label_probability(label, probabilities))
        if d is not None:
            out.append(d)
    return out
