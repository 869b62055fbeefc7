"""Temporal smoothing of the per-window class probabilities: majority vote, EMA, and a Bayes filter per metre.

The paper labels every window on its own, so its output flickers on uniform terrain. Three optional remedies,
none replacing the raw output:

- :class:`MajoritySmoothing` — fractions of the last ``m`` raw labels;
- :class:`ExponentialSmoothing` — an exponential moving average of the probabilities;
- :class:`BayesFilter` / :func:`forward_filter` — the forward pass of a hidden Markov model whose state is the
  terrain underfoot and whose clock is the **distance walked**, not time. Over ``d`` metres the terrain changes
  with the continuous-time uniform-jump chain of rate ``λ`` per metre (``change_per_metre``)::

      A(d) = (1 − h) I + h S,   S = off-diagonal spread (1/(C − 1) off the diagonal, 0 on it),
      h(d) = (C − 1)/C · (1 − exp(−λ d C/(C − 1)))      (≈ λ d for small d; A(d₁) A(d₂) = A(d₁ + d₂))

  so the prior only moves when the robot walks, and ``d → ∞`` forgets it (A → uniform). Each window's
  emission is the classifier's probabilities floored at ``floor`` (one wrong, confident window cannot zero
  a class) and tempered by the distance it adds, ``e^w`` with ``w = min(1, d / evidence_metres)``:
  overlapping windows share most of their samples, so evidence is counted per metre walked rather than per
  window. Standing still (``d = 0``) therefore leaves the belief exactly unchanged, and the result does not
  depend on the sample rate or stride for a given walk.

``metres`` of ``inf`` restarts the filter (the first window, and the first after a gap): the belief becomes the
floored emission itself. ``unknown`` is not a state of the filter: novelty is judged per window on the raw
features (a novel window still updates the belief with the classifier's probabilities, and is reported
``unknown`` beside it); a sample that could not be classified at all (NaN, gap) does not update it.

Distances come from the recording's planar body speed (:data:`SPEED_SIGNALS`, the odometry twist every Spot
recording and the simulator carry) times the sample period; speeds under :data:`STILL_SPEED` count as 0 so
the odometry's noise does not walk a standing robot. No file or ROS access here.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.signals import Recording

__all__ = [
    "CHANGE_PER_METRE",
    "EVIDENCE_METRES",
    "FLOOR",
    "SPEED_SIGNALS",
    "STILL_SPEED",
    "BayesFilter",
    "ExponentialSmoothing",
    "MajoritySmoothing",
    "Smoothing",
    "forward_filter",
    "parse_smoothing",
    "sample_metres",
    "transition_matrix",
    "window_distances",
    "window_metres",
]

CHANGE_PER_METRE = 0.1
"""Default terrain-change rate λ per metre walked (chosen by validation on simulated runs, docs/smoothing.md)."""
EVIDENCE_METRES = 0.2
"""Default distance over which one window's probabilities count in full (chosen with λ)."""
FLOOR = 0.02
"""Default floor of the emission probabilities (chosen with λ)."""
SPEED_SIGNALS = ("body.vel_odom.linear.x", "body.vel_odom.linear.y")
"""The planar body velocity (odom frame) whose norm times the sample period is the distance walked."""
STILL_SPEED = 0.05
"""Planar speeds below this (m/s) count as standing still: odometry noise walks nowhere."""


# ---------------------------------------------------------------------------------------------------- protocol
class Smoothing(Protocol):
    """Turns the stream of per-sample probabilities into smoothed class scores (argmax = label).

    ``metres`` is the distance walked since the previous call (``inf`` after a reset); only filters with
    ``needs_distance`` read it, and a classifier feeding them must supply :data:`SPEED_SIGNALS`.
    """

    needs_distance: bool

    def __call__(self, proba: NDArray[np.float64], index: int, metres: float = math.inf) -> NDArray[np.float64]: ...
    def reset(self) -> None: ...


class MajoritySmoothing:
    """Fractions of the last ``m`` raw labels (ties → the class listed first)."""

    needs_distance = False

    def __init__(self, m: int) -> None:
        if m < 1:
            raise InputError(f"majority smoothing needs m ≥ 1, got {m}")
        self.m = m
        self._labels: deque[int] = deque(maxlen=m)

    def __call__(self, proba: NDArray[np.float64], index: int, metres: float = math.inf) -> NDArray[np.float64]:
        self._labels.append(index)
        counts = np.bincount(np.fromiter(self._labels, dtype=np.intp), minlength=proba.size)
        return np.asarray(counts / len(self._labels), dtype=np.float64)

    def reset(self) -> None:
        self._labels.clear()


class ExponentialSmoothing:
    """Exponential moving average of the vote fractions: ``s ← α·p + (1 − α)·s``, starting at the first ``p``."""

    needs_distance = False

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise InputError(f"exponential smoothing needs 0 < alpha ≤ 1, got {alpha}")
        self.alpha = alpha
        self._state: NDArray[np.float64] | None = None

    def __call__(self, proba: NDArray[np.float64], index: int, metres: float = math.inf) -> NDArray[np.float64]:
        if self._state is None:
            self._state = proba.copy()
        else:
            self._state = self.alpha * proba + (1.0 - self.alpha) * self._state
        return self._state

    def reset(self) -> None:
        self._state = None


# ---------------------------------------------------------------------------------------------------- Bayes filter
def _check(change_per_metre: float, floor: float, evidence_metres: float) -> None:
    if not (math.isfinite(change_per_metre) and change_per_metre > 0):
        raise InputError(f"bayes filter needs a change rate per metre > 0, got {change_per_metre}")
    if not 0.0 < floor < 1.0:
        raise InputError(f"bayes filter needs 0 < floor < 1, got {floor}")
    if not (math.isfinite(evidence_metres) and evidence_metres > 0):
        raise InputError(f"bayes filter needs evidence metres > 0, got {evidence_metres}")


def _keep(metres: float, change_per_metre: float, n_classes: int) -> float:
    """``g = exp(−λ d C/(C−1))``: A(d) = g I + (1 − g) U with U the uniform matrix (the same A as the docstring's)."""
    if n_classes < 2:
        return 1.0
    return math.exp(-change_per_metre * metres * n_classes / (n_classes - 1))


def transition_matrix(metres: float, n_classes: int, change_per_metre: float = CHANGE_PER_METRE) -> NDArray[np.float64]:
    """A(d) of the module docstring as a (C, C) matrix (for inspection and tests; the filter never builds it)."""
    g = _keep(metres, change_per_metre, n_classes)
    return np.asarray(g * np.eye(n_classes) + (1.0 - g) / n_classes, dtype=np.float64)


class BayesFilter:
    """The online forward filter: one :meth:`__call__` per window, equal to :func:`forward_filter` step by step."""

    needs_distance = True

    def __init__(
        self,
        change_per_metre: float = CHANGE_PER_METRE,
        *,
        floor: float = FLOOR,
        evidence_metres: float = EVIDENCE_METRES,
    ) -> None:
        _check(change_per_metre, floor, evidence_metres)
        self.change_per_metre = float(change_per_metre)
        self.floor = float(floor)
        self.evidence_metres = float(evidence_metres)
        self._belief: NDArray[np.float64] | None = None

    @property
    def spec(self) -> str:
        """The ``--smoothing`` spelling that rebuilds this filter."""
        return f"bayes:{self.change_per_metre:g}:{self.evidence_metres:g}:{self.floor:g}"

    def __call__(self, proba: NDArray[np.float64], index: int = 0, metres: float = math.inf) -> NDArray[np.float64]:
        self._belief = _step(self._belief, proba, metres, self.change_per_metre, self.floor, self.evidence_metres)
        return self._belief

    def reset(self) -> None:
        self._belief = None


def _step(
    belief: NDArray[np.float64] | None,
    proba: NDArray[np.float64],
    metres: float,
    change_per_metre: float,
    floor: float,
    evidence_metres: float,
) -> NDArray[np.float64]:
    """One predict + update; ``belief`` None or ``metres`` inf restarts from the floored emission."""
    emission = np.maximum(np.asarray(proba, dtype=np.float64), floor)
    if belief is None or not metres < math.inf:
        return np.asarray(emission / emission.sum())
    if not metres > 0:  # standing still (or a NaN distance): no change, no evidence
        return belief
    g = _keep(metres, change_per_metre, emission.size)
    prior = g * belief + (1.0 - g) / emission.size
    w = min(1.0, metres / evidence_metres)
    post = prior * (emission if w == 1.0 else emission**w)
    return np.asarray(post / post.sum())


def forward_filter(
    proba: NDArray[np.float64],
    metres: NDArray[np.float64],
    *,
    change_per_metre: float = CHANGE_PER_METRE,
    floor: float = FLOOR,
    evidence_metres: float = EVIDENCE_METRES,
) -> NDArray[np.float64]:
    """Filtered class probabilities (T, C) of per-window probabilities ``proba`` (T, C).

    ``metres[t]`` (≥ 0) is the distance walked between windows ``t − 1`` and ``t``; ``inf`` restarts the filter
    (window 0 always restarts it). See the module docstring for the model.
    """
    _check(change_per_metre, floor, evidence_metres)
    p = np.asarray(proba, dtype=np.float64)
    d = np.asarray(metres, dtype=np.float64).reshape(-1)
    if p.ndim != 2 or d.shape[0] != p.shape[0]:
        raise InputError(f"forward_filter needs (T, C) probabilities and (T,) metres, got {p.shape} and {d.shape}")
    if np.any(d < 0):
        raise InputError("forward_filter: distances walked must be ≥ 0")
    out = np.empty_like(p)
    belief: NDArray[np.float64] | None = None
    for t in range(p.shape[0]):
        belief = _step(belief, p[t], float(d[t]), change_per_metre, floor, evidence_metres)
        out[t] = belief
    return out


# ---------------------------------------------------------------------------------------------------- distance
def sample_metres(
    time: NDArray[np.float64], vx: NDArray[np.float64], vy: NDArray[np.float64], *, still: float = STILL_SPEED
) -> NDArray[np.float64]:
    """Distance walked into each sample: planar speed (0 under ``still`` m/s) × the period since the one before.

    The first sample gets 0. Non-finite speeds count as standing still.
    """
    speed = np.hypot(np.asarray(vx, dtype=np.float64), np.asarray(vy, dtype=np.float64))
    speed = np.where(np.isfinite(speed) & (speed >= still), speed, 0.0)
    dt = np.diff(np.asarray(time, dtype=np.float64), prepend=time[0] if len(time) else 0.0)
    return np.asarray(speed * np.maximum(dt, 0.0), dtype=np.float64)


def window_metres(
    per_sample: NDArray[np.float64], ends: NDArray[np.intp], starts: NDArray[np.intp]
) -> NDArray[np.float64]:
    """Distance walked between consecutive windows ending at sample indices ``ends``.

    Window ``k`` gets the distance of the samples ``ends[k−1]+1 … ends[k]``; ``inf`` (a restart) when it is the
    first window or does not directly follow the previous one's segment (``starts[k]`` is its segment's first
    window's start: a new segment starts a new filter, as the streaming classifier resets at a gap).
    """
    ends = np.asarray(ends, dtype=np.intp)
    starts = np.asarray(starts, dtype=np.intp)
    out = np.full(ends.shape[0], math.inf)
    if ends.size > 1:
        # sums of per_sample[ends[k-1]+1 : ends[k]+1], added in order as the streaming classifier adds them
        walked = np.add.reduceat(np.asarray(per_sample, dtype=np.float64)[: ends[-1] + 1], ends[:-1] + 1)
        out[1:] = np.where(starts[1:] == starts[:-1], walked, math.inf)
    return out


def window_distances(
    recordings: Sequence[Recording],
    groups: NDArray[np.intp],
    ends: NDArray[np.intp],
    *,
    max_gap_periods: float = 2.0,
) -> NDArray[np.float64]:
    """The ``metres`` of :func:`forward_filter` for windows ending at sample ``ends`` of ``recordings[groups]``
    (in order within each recording): distance walked since the previous window, ``inf`` at each recording's
    first window and after a gap (as the streaming classifier resets). A recording without
    :data:`SPEED_SIGNALS` is refused (one line naming it)."""
    groups = np.asarray(groups, dtype=np.intp)
    ends = np.asarray(ends, dtype=np.intp)
    metres = np.empty(ends.shape[0])
    for g, rec in enumerate(recordings):
        missing = [s for s in SPEED_SIGNALS if s not in rec.names]
        if missing:
            name = rec.meta.source or f"recording {g}"
            raise InputError(f"{name}: the bayes filter needs the body velocity for the distance: lacks {missing[0]}")
        rows = np.flatnonzero(groups == g)
        vx, vy = (rec.values[:, i] for i in rec.index_of(SPEED_SIGNALS))
        per = sample_metres(rec.time, vx, vy)
        bounds = np.array([a for a, _ in rec.segments(max_gap_periods)])
        starts = bounds[np.searchsorted(bounds, ends[rows], side="right") - 1]
        metres[rows] = window_metres(per, ends[rows], starts)
    return metres


# ---------------------------------------------------------------------------------------------------- spelling
def parse_smoothing(spec: str | Smoothing | None) -> Smoothing | None:
    """``None``/``""``/``"none"`` → off; ``"majority:5"``; ``"ema:0.3"`` (α);
    ``"bayes"`` or ``"bayes:λ[:EVIDENCE_M[:FLOOR]]"`` (change per metre, metres per full window, emission floor);
    or a ready object."""
    if spec is None or not isinstance(spec, str):
        return spec
    text = spec.strip().lower()
    if text in ("", "none", "off"):
        return None
    kind, _, arg = text.partition(":")
    try:
        if kind == "majority":
            return MajoritySmoothing(int(arg))
        if kind in ("ema", "exponential"):
            return ExponentialSmoothing(float(arg))
        if kind == "bayes":
            parts = [float(a) for a in arg.split(":")] if arg else []
            if len(parts) <= 3:
                defaults = [CHANGE_PER_METRE, EVIDENCE_METRES, FLOOR]
                lam, evidence, floor = [*parts, *defaults[len(parts) :]]
                return BayesFilter(lam, evidence_metres=evidence, floor=floor)
    except ValueError:
        pass
    raise InputError(f"bad smoothing {spec!r} (use none, majority:M, ema:ALPHA or bayes[:PER_METRE[:METRES[:FLOOR]]])")
