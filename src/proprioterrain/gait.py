"""Gait-aware windows: a window spans whole gait cycles of a reference foot, so it holds the same part of the gait
at any walking speed (the paper's fixed N holds more or fewer steps as the cadence changes).

A touchdown of a foot is a sample whose ``foot.<leg>.contact`` is made (:data:`~proprioterrain.schema.CONTACT_MADE`)
while the previous sample of the same gap-free segment was not. Window ``j`` holds the samples from touchdown
``j − k`` up to the sample before touchdown ``j`` (``k`` = :attr:`GaitWindowing.cycles`): it is complete, and
classified, when touchdown ``j`` arrives. Windows longer than :attr:`GaitWindowing.max_samples` (standing, a
missed touchdown) are not formed, offline or online.

Features are the kinds of :mod:`proprioterrain.features` computed over the window's samples, with the energy-like
kinds (``energy``, ``denergy``, ``band*``, sums over the window) divided by the window's size in the unit
:attr:`GaitWindowing.energy_per` names: ``cycle`` (k), ``sample`` (its length) or ``metre`` (the distance walked,
from the body velocity: a speed-normalised energy). Beside them, ``cadence:foot.<leg>.contact`` is the gait
frequency in touchdowns per sample (k over the window's length; × rate = Hz). The paper's fixed-N path does not
pass through here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.features import FeaturePlan, FeatureSpec, Windows, _label_runs
from proprioterrain.schema import CONTACT_MADE, LEGS
from proprioterrain.signals import UNLABELLED, Recording

__all__ = [
    "ENERGY_LIKE",
    "ENERGY_PER",
    "GaitFeaturizer",
    "GaitWindowing",
    "gait_window_features",
    "speed_spec",
    "touchdowns",
]

ENERGY_PER = ("cycle", "sample", "metre")
ENERGY_LIKE = frozenset({"energy", "denergy", *(f"band{i}" for i in range(6))})
"""Kinds that are sums over the window's samples (grow with its length): the ones :attr:`energy_per` divides."""
VELOCITY = ("body.vel_body.linear.x", "body.vel_body.linear.y")
MIN_METRES = 0.01  # distance floor of a ``metre`` window (stepping on the spot)


@dataclass(frozen=True)
class GaitWindowing:
    """Windows of ``cycles`` gait cycles of ``foot``; energy-like kinds per ``energy_per``; at most ``max_samples``."""

    foot: str = "fl"
    cycles: int = 1
    energy_per: str = "cycle"
    max_samples: int = 40

    def __post_init__(self) -> None:
        if self.foot not in LEGS:
            raise InputError(f"gait windows: foot {self.foot!r} is not one of {', '.join(LEGS)}")
        if self.cycles < 1 or self.max_samples < 2:
            raise InputError(
                f"gait windows need cycles ≥ 1 and max_samples ≥ 2 (got {self.cycles}, {self.max_samples})"
            )
        if self.energy_per not in ENERGY_PER:
            raise InputError(f"gait windows: energy_per {self.energy_per!r} is not one of {', '.join(ENERGY_PER)}")

    @property
    def contact(self) -> str:
        """The reference foot's contact signal."""
        return f"foot.{self.foot}.contact"

    def to_params(self) -> dict[str, Any]:
        """The data-only form model files record (``params["gait"]``)."""
        return {
            "foot": self.foot,
            "cycles": self.cycles,
            "energy_per": self.energy_per,
            "max_samples": self.max_samples,
        }

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> GaitWindowing:
        try:
            return cls(
                str(params["foot"]), int(params["cycles"]), str(params["energy_per"]), int(params["max_samples"])
            )
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"bad gait window parameters {dict(params)!r}") from err


def touchdowns(contact: NDArray[np.float64]) -> NDArray[np.intp]:
    """Indices where the contact becomes made (the first sample cannot be one: its predecessor is unknown)."""
    made = np.round(np.asarray(contact, dtype=np.float64)) == CONTACT_MADE
    return np.flatnonzero(made[1:] & ~made[:-1]).astype(np.intp) + 1


class GaitFeaturizer:
    """The feature row of one gait window, the same code offline and online.

    ``signals`` are the raw columns a window's rows must hold, in order: the spec's signals, then the reference
    contact and (``metre``) the body velocity when the spec does not already read them.
    """

    def __init__(self, spec: FeatureSpec, windowing: GaitWindowing, rate_hz: float) -> None:
        self.spec = spec
        self.windowing = windowing
        self.rate_hz = float(rate_hz)
        extra = [windowing.contact, *(VELOCITY if windowing.energy_per == "metre" else ())]
        self.signals: tuple[str, ...] = tuple(dict.fromkeys([*spec.signals, *extra]))
        pos = {s: i for i, s in enumerate(self.signals)}
        self.contact_index = pos[windowing.contact]
        self._velocity = [pos[s] for s in VELOCITY] if windowing.energy_per == "metre" else []
        pairs = spec.pairs
        self._energy = np.asarray([pos[s] for k, s in pairs if k == "energy"], dtype=np.intp)
        self._mean = np.asarray([pos[s] for k, s in pairs if k == "mean"], dtype=np.intp)
        # column order of the row as built: energies, means, then each (kind, signal) of spec.other: the cadence,
        # or the j-th column of a plan of the other kinds
        planned = [f"{k}:{s}" for k, s in spec.other if k != "cadence"]
        self._plan = FeaturePlan.of(tuple(planned)) if planned else None
        self._plan_idx = np.asarray([pos[s] for s in (self._plan.signals if self._plan else ())], dtype=np.intp)
        column = {name: j for j, name in enumerate(planned)}
        self._other = [(k, column.get(f"{k}:{s}", -1)) for k, s in spec.other]
        self._divide = np.asarray([k in ENERGY_LIKE for k, _ in pairs], dtype=bool)  # which columns energy_per divides

    def row(self, rows: NDArray[np.float64]) -> NDArray[np.float64]:
        """Features of one window whose samples are ``rows`` (length × :attr:`signals`), in the spec's order."""
        n = rows.shape[0]
        e = rows[:, self._energy]
        dev = e - e.mean(axis=0)
        parts = [np.einsum("ks,ks->s", dev, dev), rows[:, self._mean].mean(axis=0)]
        if self._other:
            rich = self._plan.window(rows[:, self._plan_idx]) if self._plan is not None else np.empty(0)
            cadence = self.windowing.cycles / n
            parts.append(np.array([cadence if k == "cadence" else rich[j] for k, j in self._other]))
        out = np.concatenate(parts)
        out[self._divide] /= self._size(rows)
        return out

    def _size(self, rows: NDArray[np.float64]) -> float:
        per = self.windowing.energy_per
        if per == "cycle":
            return float(self.windowing.cycles)
        if per == "sample":
            return float(rows.shape[0])
        speed = np.hypot(rows[:, self._velocity[0]], rows[:, self._velocity[1]])
        return max(float(speed.sum()) / self.rate_hz, MIN_METRES)

    def window_bounds(self, contact: NDArray[np.float64]) -> list[tuple[int, int]]:
        """``(start, stop)`` sample ranges of the windows of one gap-free segment's contact column."""
        td = touchdowns(contact)
        k, most = self.windowing.cycles, self.windowing.max_samples
        return [(int(a), int(b)) for a, b in zip(td[:-k], td[k:], strict=True) if 2 <= b - a <= most]


def gait_window_features(
    recordings: Recording | Sequence[Recording],
    spec: FeatureSpec,
    windowing: GaitWindowing,
    rate_hz: float,
    *,
    max_gap_periods: float = 2.0,
) -> Windows:
    """Feature rows of every gait window of every recording (see the module docstring), as :class:`Windows`."""
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
    feat = GaitFeaturizer(spec, windowing, rate_hz)
    names = tuple(spec.names)
    rows: list[NDArray[np.float64]] = []
    time: list[float] = []
    labels_out: list[str] = []
    pure: list[bool] = []
    groups: list[int] = []
    ends: list[int] = []
    for g, rec in enumerate(recs):
        values = rec.values[:, rec.index_of(feat.signals)]
        labels = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
        runs = _label_runs(labels)
        for a, b in rec.segments(max_gap_periods):
            seg = values[a:b]
            for s, e in feat.window_bounds(seg[:, feat.contact_index]):
                rows.append(feat.row(seg[s:e]))
                last = a + e - 1
                time.append(float(rec.time[last]))
                labels_out.append(str(labels[last]))
                pure.append(bool(runs[last] <= a + s and labels[last] != UNLABELLED))
                groups.append(g)
                ends.append(last)
    return Windows(
        np.array(rows).reshape(len(rows), len(names)),
        names,
        np.array(time, dtype=np.float64),
        np.array(labels_out, dtype=str) if labels_out else np.empty(0, dtype="<U1"),
        np.array(pure, dtype=bool),
        np.array(groups, dtype=np.intp),
        np.array(ends, dtype=np.intp),
    )


def speed_spec(spec: FeatureSpec, windowing: GaitWindowing | None) -> FeatureSpec:
    """``spec`` plus the speed-aware candidates: the measured body speed (moving mean of the trunk-frame
    velocity) and, for gait windows, the cadence of the reference foot."""
    mean = tuple(dict.fromkeys([*spec.mean, *VELOCITY]))
    other = spec.other
    if windowing is not None and ("cadence", windowing.contact) not in other:
        other = (*other, ("cadence", windowing.contact))
    return FeatureSpec(spec.energy, mean, other)
