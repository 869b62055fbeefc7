"""The paper's online phase: classify every new sample (S = 1) from the last N samples, in real time.

:class:`StreamingClassifier` keeps only the signals the model reads, in a :class:`Rolling` window of the last
``N`` samples whose per-signal mean and energy (eq. 1 and 2) come from running sums, recomputed exactly every
``recompute_every`` samples so rounding never accumulates. Each accepted sample, once the window is full, is
classified exactly as the offline pipeline classifies the same window (``model.windows(rec, stride=1)`` then
``model.predict_windows``): same features, same projection, same k-d tree, so the same labels. The model's other
columns are computed each sample on the buffered window (a view of the ring, no copy) by the offline code, a
:class:`~proprioterrain.features.FeaturePlan` of exactly those columns; the spectral ones by one rFFT of the window,
which at N = 9–50 costs 10–15 µs more than a sliding DFT would but stays equal to the offline values with no drift
(``benchmarks/bench_rich.py`` times both). An SVM or LightGBM model gives its calibrated probabilities, with novelty
still from the neighbour index.

A gait-window model (:mod:`proprioterrain.gait`) keeps a :class:`GaitBuffer` instead: it classifies at each
touchdown of the reference foot that completes a window, with the offline row code, and returns that prediction
again (time stamp updated, :attr:`StreamingClassifier.fresh` False) on the samples in between.

Bad input never raises. A sample with a NaN/inf or missing signal, an unreadable value or a stamp that is not
after the last accepted one is skipped; a stamp more than ``max_gap_periods`` model periods after the last one
resets the window (no window may span a gap, as offline). Either way :meth:`StreamingClassifier.update`
returns a :class:`Prediction` labelled ``"unknown"`` whose ``reason`` says why; while the window (re)fills it
returns None and :attr:`StreamingClassifier.status` says so.

Optional temporal smoothing (:mod:`proprioterrain.smoothing`: majority, EMA, or the Bayes filter per metre
walked, which also reads the planar body velocity :data:`~proprioterrain.smoothing.SPEED_SIGNALS`) trades lag
for stability; it is off by default, which keeps the outputs equal to the offline ones. When it is on, each
prediction also carries the raw (unsmoothed) label and probabilities, and the Bayes filter's output equals
:func:`~proprioterrain.smoothing.forward_filter` over the offline windows (:func:`offline_filtered`).
``unknown`` under the Bayes filter: a novel window (novelty above the threshold) is ``unknown`` on the raw
output and gives the filter no evidence (a flat emission; the prior still moves with the distance), so the
filtered label is always the belief's most likely known terrain.

No file or ROS access here: :meth:`StreamingClassifier.load` merely delegates to :func:`proprioterrain.io.load_model`.
"""

from __future__ import annotations

import math
import numbers
import os
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain import vote
from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import PAPER_KINDS, FeaturePlan, parse_feature_name
from proprioterrain.gait import GaitFeaturizer
from proprioterrain.mobility import UNKNOWN, default_profiles
from proprioterrain.model import TerrainModel, log_mask
from proprioterrain.schema import CONTACT_MADE
from proprioterrain.signals import Recording
from proprioterrain.smoothing import (
    SPEED_SIGNALS,
    STILL_SPEED,
    BayesFilter,
    ExponentialSmoothing,
    MajoritySmoothing,
    Smoothing,
    forward_filter,
    parse_smoothing,
    window_distances,
)

__all__ = [
    "FROM_MODEL",
    "RESET",
    "SKIPPED",
    "TAKEN",
    "UNKNOWN",
    "BayesFilter",
    "EnergyMean",
    "ExponentialSmoothing",
    "GaitBuffer",
    "MajoritySmoothing",
    "Prediction",
    "Rolling",
    "SampleFate",
    "Smoothing",
    "StreamingClassifier",
    "model_smoothing",
    "offline_filtered",
    "parse_smoothing",
]

FROM_MODEL = "model"
"""The ``smoothing`` value that takes the filter the model file records (``params["smoothing"]``; off if none)."""


def model_smoothing(model: TerrainModel) -> str | None:
    """The smoothing spec recorded in the model file (None: none recorded)."""
    spec = model.params.get("smoothing")
    return None if spec in (None, "", "none") else str(spec)


SampleFate = Literal["taken", "skipped", "reset"]
"""What became of the sample a :class:`Prediction` answers: taken into the window, skipped (bad value or stamp,
not buffered), or taken after a gap reset the window."""
TAKEN: SampleFate = "taken"
SKIPPED: SampleFate = "skipped"
RESET: SampleFate = "reset"


# ---------------------------------------------------------------------------------------------------- window
class EnergyMean:
    """Mean and energy Σ(x − x̄)² of a multiset of vectors under ``update``/``revert``, from running sums.

    The sums are Σ(x − c) and Σ(x − c)² about a shift ``c`` (the first vector, then the exact window mean at
    every :meth:`recompute`), so signals with a large offset or a drift (odometry positions) keep their
    precision; :meth:`recompute` replaces the running state by the exact two-pass values of the window.
    """

    def __init__(self, n_signals: int) -> None:
        self.n = 0
        self.shift = np.zeros(n_signals)
        self.s1 = np.zeros(n_signals)
        self.s2 = np.zeros(n_signals)

    def update(self, x: NDArray[np.float64]) -> None:
        if self.n == 0:
            self.shift = x.copy()
        self.n += 1
        d = x - self.shift
        self.s1 += d
        d *= d
        self.s2 += d

    def revert(self, x: NDArray[np.float64]) -> None:
        self.n -= 1
        if self.n == 0:
            self.reset()
            return
        d = x - self.shift
        self.s1 -= d
        d *= d
        self.s2 -= d

    def replace(self, old: NDArray[np.float64], x: NDArray[np.float64]) -> None:
        """``revert(old)`` then ``update(x)`` in fewer operations: (x−c)² − (old−c)² = (x − old)(x + old − 2c)."""
        d = x - old
        self.s1 += d
        t = x + old
        t -= self.shift
        t -= self.shift
        t *= d
        self.s2 += t

    def recompute(self, rows: NDArray[np.float64]) -> None:
        self.n = rows.shape[0]
        self.shift = rows.mean(axis=0)
        dev = rows - self.shift
        self.s1 = dev.sum(axis=0)
        self.s2 = np.einsum("ks,ks->s", dev, dev)

    def reset(self) -> None:
        self.n = 0
        self.s1.fill(0.0)
        self.s2.fill(0.0)

    @property
    def mean(self) -> NDArray[np.float64]:
        return np.asarray(self.shift + self.s1 / self.n)

    @property
    def energy(self) -> NDArray[np.float64]:
        """Σ(x − x̄)², clipped at 0 (the running sums may dip a rounding error below it)."""
        return np.maximum(self.s2 - self.s1 * (self.s1 / self.n), 0.0)

    def stacked(self) -> NDArray[np.float64]:
        """Energy of every signal followed by the mean of every signal, in one array (the hot path)."""
        m = self.s1 / self.n
        return np.concatenate((np.maximum(self.s2 - self.s1 * m, 0.0), self.shift + m))


class _Statistic(Protocol):
    def update(self, x: NDArray[np.float64]) -> None: ...
    def revert(self, x: NDArray[np.float64]) -> None: ...
    def replace(self, old: NDArray[np.float64], x: NDArray[np.float64]) -> None: ...
    def recompute(self, rows: NDArray[np.float64]) -> None: ...
    def reset(self) -> None: ...


class Rolling:
    """The last ``size`` inputs of ``obj`` (river's ``utils.Rolling`` shape): the oldest is reverted as a new one
    arrives (``obj.replace(old, new)``, a fused ``revert`` + ``update``). Every ``recompute_every`` updates on a
    full window, ``obj`` is rebuilt exactly from the window.

    The window is a ring of ``2 · size`` rows in which every input is written twice, ``size`` rows apart, so the
    last ``size`` inputs are always one contiguous block (:attr:`window`, a view, oldest first): the other
    statistics of the window read it without a copy. Memory: ``2 · size`` rows of the tracked signals.
    """

    def __init__(self, obj: _Statistic, size: int, *, recompute_every: int = 256) -> None:
        if size < 1 or recompute_every < 1:
            raise InputError(f"window size and recompute period must be positive (got {size}, {recompute_every})")
        self.obj = obj
        self.size = size
        self.recompute_every = recompute_every
        self._ring = np.empty((2 * size, 0))
        self._start = 0  # ring row of the oldest input
        self._len = 0
        self._since_exact = 0

    def __len__(self) -> int:
        return self._len

    @property
    def full(self) -> bool:
        return self._len == self.size

    @property
    def window(self) -> NDArray[np.float64]:
        """The inputs in the window, oldest first (len × signals; a read-only view, valid until the next update)."""
        view = self._ring[self._start : self._start + self._len]
        view.flags.writeable = False
        return view

    def update(self, x: NDArray[np.float64]) -> None:
        size = self.size
        if self._len == size:
            ring = self._ring
            slot = self._start
            self.obj.replace(ring[slot], x)
            self._start = slot + 1 if slot + 1 < size else 0
        else:
            if self._len == 0 and self._ring.shape[1] != x.shape[0]:
                self._ring = np.empty((2 * size, x.shape[0]))
            ring = self._ring
            slot = self._len
            self.obj.update(x)
            self._len += 1
        ring[slot] = x
        ring[slot + size] = x
        self._since_exact += 1
        if self._since_exact >= self.recompute_every and self._len == size:
            self.obj.recompute(ring[self._start : self._start + size])
            self._since_exact = 0

    def reset(self) -> None:
        self._start = self._len = 0
        self.obj.reset()
        self._since_exact = 0


class GaitBuffer:
    """The samples of the current gait window and the touchdowns of the reference foot, for gait-window models.

    Holds at most ``max_samples + 1`` rows (the longest window plus the sample that completes it). After
    :meth:`update`, :attr:`ready` is the feature row of the window the sample completed (a touchdown ``cycles``
    after an earlier one, at most ``max_samples`` apart), else None: the same windows and the same row code
    (:class:`~proprioterrain.gait.GaitFeaturizer`) as offline.
    """

    def __init__(self, featurizer: GaitFeaturizer) -> None:
        self.featurizer = featurizer
        self.size = featurizer.windowing.max_samples
        self.window: deque[NDArray[np.float64]] = deque(maxlen=self.size + 1)
        self._touchdowns: deque[int] = deque(maxlen=featurizer.windowing.cycles + 1)
        self._count = 0
        self._was_made = False
        self.ready: NDArray[np.float64] | None = None
        self.completed = 0  # windows completed since the last reset

    def __len__(self) -> int:
        return len(self.window)

    @property
    def full(self) -> bool:
        """A window has been classified since the last reset (so there is a label to hold)."""
        return self.completed > 0

    def update(self, x: NDArray[np.float64]) -> None:
        made = round(float(x[self.featurizer.contact_index])) == CONTACT_MADE
        if self._count > 0 and made and not self._was_made:
            self._touchdowns.append(self._count)
        self._was_made = made
        self.window.append(x)
        self._count += 1
        self.ready = None
        tds = self._touchdowns
        if len(tds) == tds.maxlen and tds[-1] == self._count - 1:
            start, stop = tds[0], tds[-1]
            if 2 <= stop - start <= self.size:
                first = self._count - len(self.window)  # sample index of window[0]
                rows = np.array(self.window)[start - first : stop - first]
                self.ready = self.featurizer.row(rows)
                self.completed += 1

    def reset(self) -> None:
        self.window.clear()
        self._touchdowns.clear()
        self._count = 0
        self._was_made = False
        self.ready = None
        self.completed = 0


# ---------------------------------------------------------------------------------------------------- output
@dataclass(frozen=True, slots=True)
class Prediction:
    """What the classifier says about the window ending at ``time``.

    ``label`` is the terrain, or ``"unknown"`` when the window is unlike the training set (``novelty`` above the
    threshold) or when this sample could not be classified (then ``reason`` says why). ``probabilities`` are
    the neighbours' vote fractions (smoothed when smoothing is on), ``weighted_probabilities`` the
    inverse-distance-weighted votes (for an SVM/GBT model both are its calibrated probabilities); ``novelty``
    is the mean neighbour distance over its training-set 99th percentile (> 1 = unusual, NaN when nothing was
    classified); ``cost`` the traversability cost of ``label``.
    ``knn_label`` is the classifier's label before the unknown rule ("" when nothing was classified).
    With smoothing on, ``raw_label`` and ``raw_probabilities`` are the unsmoothed label (unknown rule applied)
    and probabilities of the same window ("" and None when smoothing is off).
    ``sample`` says what became of the sample (:data:`SampleFate`): a consumer that follows the window (the
    terrain map) reads it there, not from the ``reason`` text.
    """

    time: float
    label: str
    probabilities: dict[str, float]
    weighted_probabilities: dict[str, float]
    novelty: float
    cost: float
    reason: str = ""
    knn_label: str = ""
    raw_label: str = ""
    raw_probabilities: dict[str, float] | None = None
    sample: SampleFate = TAKEN

    @property
    def ok(self) -> bool:
        """True when the sample was classified (which may still say "unknown" for a novel window)."""
        return not self.reason

    def to_dict(self) -> dict[str, Any]:
        return {
            "time": self.time,
            "label": self.label,
            "probabilities": dict(self.probabilities),
            "weighted_probabilities": dict(self.weighted_probabilities),
            "novelty": self.novelty,
            "cost": self.cost,
            "reason": self.reason,
            "knn_label": self.knn_label,
            "raw_label": self.raw_label,
            "raw_probabilities": None if self.raw_probabilities is None else dict(self.raw_probabilities),
            "sample": self.sample,
        }


# ---------------------------------------------------------------------------------------------------- classifier
class StreamingClassifier:
    """Classify a stream of samples with a trained :class:`TerrainModel`, one window per new sample.

    Parameters
    ----------
    model : TerrainModel
        A trained model (window and rate known).
    cost_map : mapping, optional
        Terrain → traversability cost (0 = easiest, 1 = avoid), merged over the shipped profiles' costs
        (:func:`proprioterrain.mobility.default_profiles`); key ``"unknown"`` sets the cost of unknown and
        unlisted terrains.
    unknown_threshold : float
        Novelty above which the label is ``"unknown"`` (1.0 = the training set's 99th percentile; ``inf`` or
        None = never).
    smoothing : str or Smoothing, optional
        Temporal smoothing of the labels (``"majority:M"``, ``"ema:ALPHA"``, ``"bayes[:λ[:M[:FLOOR]]]"``, or
        ``"model"``: the one the model file records); off by default, which keeps the outputs equal to the
        offline pipeline's. The Bayes filter adds :data:`~proprioterrain.smoothing.SPEED_SIGNALS` to
        :attr:`signals`.
    max_gap_periods : float
        A stamp more than this many model periods after the last accepted one resets the window.
    recompute_every : int
        Exact recomputation period of the running sums, in samples.
    """

    def __init__(
        self,
        model: TerrainModel,
        *,
        cost_map: Mapping[str, float] | None = None,
        unknown_threshold: float | None = 1.0,
        smoothing: str | Smoothing | None = None,
        max_gap_periods: float = 2.0,
        recompute_every: int = 256,
    ) -> None:
        if model.window < 2 or not math.isfinite(model.rate_hz) or model.rate_hz <= 0:
            raise ModelError("model has no window/sampling rate (fit by train() on recordings to stream it)")
        self.model = model
        self.signals: tuple[str, ...] = tuple(model.signals)
        self.classes: tuple[str, ...] = tuple(model.classes)
        self.window = int(model.window)
        self.rate_hz = float(model.rate_hz)
        self.unknown_threshold = math.inf if unknown_threshold is None else float(unknown_threshold)
        if math.isnan(self.unknown_threshold):
            raise InputError("unknown_threshold must be a number")
        self.smoothing = parse_smoothing(model_smoothing(model) if smoothing == FROM_MODEL else smoothing)
        self._distance = self.smoothing is not None and self.smoothing.needs_distance
        if self._distance:
            self.signals = tuple(dict.fromkeys([*self.signals, *SPEED_SIGNALS]))
        self._speed_idx = [self.signals.index(s) for s in SPEED_SIGNALS] if self._distance else []
        self._walked = math.inf  # metres since the last smoothed window; inf = the filter restarts
        self.max_gap_periods = float(max_gap_periods)
        if not self.max_gap_periods > 0:
            raise InputError(f"max_gap_periods must be positive, got {max_gap_periods}")
        self.max_gap = self.max_gap_periods / self.rate_hz
        costs = {**default_profiles().costs(), **(cost_map or {})}
        for name, value in costs.items():
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value >= 0):
                raise InputError(f"cost of {name!r} must be a finite number ≥ 0, got {value!r}")
        self.costs: dict[str, float] = {k: float(v) for k, v in costs.items()}
        self._unknown_cost = self.costs[UNKNOWN]
        self._class_cost = [self.costs.get(c, self._unknown_cost) for c in self.classes]

        gait = model.gait
        self._gait = None if gait is None else GaitFeaturizer(model.spec, gait, self.rate_hz)
        self._held: Prediction | None = None
        self._last_gait_row: NDArray[np.float64] = np.empty(0)
        self.fresh = False
        """Whether the last prediction classified a new window (gait models hold it between touchdowns)."""
        # feature j = [energy of every signal, mean of every signal, the plan's columns][take[j]]: energy and mean
        # from the running sums, every other kind by a plan of just the model's other columns on the window
        n = len(self.signals)
        pos = {s: i for i, s in enumerate(self.signals)}
        parsed = [parse_feature_name(name) for name in model.features]
        others = [name for name, (kind, _) in zip(model.features, parsed, strict=True) if kind not in PAPER_KINDS]
        self._plan = FeaturePlan(others) if others else None
        self._plan_idx = np.asarray([pos[s] for s in (self._plan.signals if self._plan else ())], dtype=np.intp)
        self._plan_all = self._plan_idx.tolist() == list(range(n))
        column = {name: 2 * n + j for j, name in enumerate(others)}
        take = []
        for name, (kind, signal) in [] if self._gait is not None else zip(model.features, parsed, strict=True):
            if kind == "energy":
                take.append(pos[signal])
            elif kind == "mean":
                take.append(n + pos[signal])
            else:
                take.append(column[name])
        if self._gait is not None:  # the featurizer's row is in the spec's order, the model's in mRMR order
            spec_pos = {name: i for i, name in enumerate(model.spec.names)}
            take = [spec_pos[name] for name in model.features]
        self._take = np.asarray(take, dtype=np.intp)
        self._head = model.head is not None
        self._log = log_mask(model.features) if model.params.get("log_energy") else None
        # (x − μ)/σ − m = (x − (μ + m·σ))/σ: one operation less per sample (m, the PCA mean, is ~0 anyway)
        self._centre = model.scale_mean + model.pca_mean * model.scale_std
        self._scale_std = model.scale_std
        self._components_t = np.ascontiguousarray(model.components.T)
        self._tree = model.tree  # the model's own neighbour index, queried with one point
        self._k = int(model.n_neighbors)
        self._train_labels = model.train_labels
        self._novelty_threshold = float(model.novelty_threshold)
        self._n_classes = len(self.classes)
        self._zeros = dict.fromkeys(self.classes, 0.0)
        self._flat = np.full(self._n_classes, 1.0 / self._n_classes)  # a novel window's emission: no evidence

        self._stats = EnergyMean(n)
        self._rolling: Rolling | GaitBuffer = (
            Rolling(self._stats, self.window, recompute_every=recompute_every)
            if self._gait is None
            else GaitBuffer(self._gait)
        )
        self._last_t: float | None = None
        self._reason = ""

    # ------------------------------------------------------------------ construction and checks
    @classmethod
    def load(cls, path: str | os.PathLike[str], **options: Any) -> StreamingClassifier:
        """Build from a model file (see :func:`proprioterrain.io.load_model`); ``options`` as the constructor."""
        from proprioterrain.io import load_model

        return cls(load_model(path), **options)

    def require(self, available: Iterable[str], *, source: str = "input") -> None:
        """Refuse (one-line :class:`ModelError`) a source that cannot provide every signal the model reads."""
        have = set(available)
        missing = [s for s in self.signals if s not in have]
        if missing:
            more = f" (+{len(missing) - 3} more)" if len(missing) > 3 else ""
            raise ModelError(f"{source}: lacks signals the model uses: {', '.join(missing[:3])}{more}")

    def check_rate(self, rate_hz: float, *, source: str = "input") -> None:
        """Refuse a stream sampled at another rate than the model's (5 % tolerance)."""
        self.model.check_rate(rate_hz, name=source)

    # ------------------------------------------------------------------ state
    @property
    def status(self) -> str:
        """Why the last sample gave no classification ("" when it did)."""
        if self._reason:
            return self._reason
        if not self._rolling.full:
            if self._gait is not None:
                return f"waiting for {self._gait.windowing.cycles + 1} touchdowns of {self._gait.windowing.contact}"
            return f"buffer filling ({len(self._rolling)}/{self.window})"
        return ""

    @property
    def buffer(self) -> NDArray[np.float64]:
        """The window's samples (oldest first), one column per :attr:`signals` entry (a copy)."""
        if not len(self._rolling):
            return np.empty((0, len(self.signals)))
        return np.array(self._rolling.window)

    def reset(self) -> None:
        """Forget every sample (the next ``window`` accepted samples refill the buffer)."""
        self._rolling.reset()
        self._held = None
        self._last_t = None
        self._reason = ""
        self._walked = math.inf
        if self.smoothing is not None:
            self.smoothing.reset()

    def features(self) -> NDArray[np.float64] | None:
        """The current window's feature row in the model's feature order (None until the buffer is full)."""
        if not self._rolling.full:
            return None
        return self._row()

    def _row(self) -> NDArray[np.float64]:
        """Energy and mean from the running sums; the model's other columns by its plan on the buffered window
        (the offline code, :class:`FeaturePlan`, on a view of the ring). Gait models: the row of the last completed
        gait window."""
        if isinstance(self._rolling, GaitBuffer):
            return np.asarray(self._last_gait_row[self._take])
        base = self._stats.stacked()
        if self._plan is None:
            return np.asarray(base[self._take])
        window = self._rolling.window
        rich = self._plan.window(window if self._plan_all else window[:, self._plan_idx])
        return np.asarray(np.concatenate((base, rich))[self._take])

    # ------------------------------------------------------------------ input
    def _push(self, t: float, x: NDArray[np.float64]) -> SampleFate:
        """Validate and take one sample; sets ``_reason`` for a skipped sample or a reset."""
        last = self._last_t
        if not math.isfinite(t):
            self._reason = f"time stamp {t} is not finite: sample skipped"
            return SKIPPED
        if last is not None and t <= last:
            kind = "duplicate" if t == last else "out-of-order"
            self._reason = f"{kind} stamp {t:.6f} s (last {last:.6f} s): sample skipped"
            return SKIPPED
        if x.shape != (len(self.signals),):
            self._reason = f"sample has {x.size} values, the model reads {len(self.signals)}: sample skipped"
            return SKIPPED
        if np.count_nonzero(np.isfinite(x)) != x.size:
            i = int(np.flatnonzero(~np.isfinite(x))[0])
            self._reason = f"signal {self.signals[i]} is {x[i]} (nan/inf; None counts as nan): sample skipped"
            return SKIPPED
        fate = TAKEN
        self._reason = ""
        if last is not None and t - last > self.max_gap:
            self._rolling.reset()
            self._held = None
            self._walked = math.inf
            if self.smoothing is not None:
                self.smoothing.reset()
            self._reason = (
                f"gap of {t - last:.3f} s (> {self.max_gap_periods:g} periods = {self.max_gap:.3f} s): buffer reset"
            )
            fate = RESET
        elif self._distance and last is not None:
            speed = float(np.hypot(x[self._speed_idx[0]], x[self._speed_idx[1]]))
            if speed >= STILL_SPEED:
                self._walked += speed * (t - last)
        self._rolling.update(x)
        self._last_t = t
        return fate

    def _from_mapping(self, sample: Mapping[str, float]) -> NDArray[np.float64] | str:
        try:
            return np.fromiter((sample[s] for s in self.signals), dtype=np.float64, count=len(self.signals))
        except KeyError:
            missing = [s for s in self.signals if s not in sample]
            return f"missing signal {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}: sample skipped"
        except (TypeError, ValueError, AttributeError):
            if not isinstance(sample, Mapping):
                return f"sample is a {type(sample).__name__}, not a mapping of signal values: sample skipped"
            for s in self.signals:
                try:
                    float(sample[s])
                except (TypeError, ValueError, AttributeError):
                    return f"signal {s} has unusable value {sample[s]!r}: sample skipped"
            return "unusable sample: sample skipped"

    @staticmethod
    def _stamp(t: Any) -> float:
        try:
            return float(t)
        except (TypeError, ValueError):
            return math.nan

    def push(self, t: float, sample: Mapping[str, float]) -> str:
        """Buffer one sample without classifying; returns "" when it was taken cleanly, else why not (or why the
        buffer was reset). Pair with :meth:`classify` to classify at a lower rate than samples arrive."""
        x = self._from_mapping(sample)
        if isinstance(x, str):
            self._reason = x
            return x
        self._push(self._stamp(t), x)
        return self._reason

    def classify(self) -> Prediction | None:
        """Classify the current window (None until the buffer is full)."""
        if not self._rolling.full or self._last_t is None:
            return None
        return self._classify(self._last_t)

    def update(self, t: float, sample: Mapping[str, float]) -> Prediction | None:
        """Take one sample (``signal name → value``; extra names are ignored) and classify the window it ends.

        None while the buffer fills; a ``"unknown"`` prediction with a ``reason`` for a skipped sample or a reset.
        """
        x = self._from_mapping(sample)
        stamp = self._stamp(t)
        if isinstance(x, str):
            self._reason = x
            return self._problem(stamp, SKIPPED)
        return self._after_push(stamp, self._push(stamp, x))

    def update_array(self, t: float, values: ArrayLike) -> Prediction | None:
        """:meth:`update` for values already in :attr:`signals` order (the fast path)."""
        try:
            stamp = float(t)
        except (TypeError, ValueError):
            stamp = math.nan
        try:
            x = np.array(values, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            self._reason = "sample values are not numbers: sample skipped"
            return self._problem(stamp, SKIPPED)
        return self._after_push(stamp, self._push(stamp, x))

    def _after_push(self, t: float, fate: SampleFate) -> Prediction | None:
        if fate != TAKEN:
            return self._problem(t, fate)
        return self._classify(t) if self._rolling.full else None

    # ------------------------------------------------------------------ output
    def _problem(self, t: float, fate: SampleFate, novelty: float = math.nan) -> Prediction:
        zeros = self._zeros
        return Prediction(
            t, UNKNOWN, zeros.copy(), zeros.copy(), novelty, self._unknown_cost, self._reason, "", sample=fate
        )

    def _classify(self, t: float) -> Prediction | None:
        if isinstance(self._rolling, GaitBuffer):
            ready = self._rolling.ready
            self.fresh = ready is not None
            if ready is None:
                held = self._held
                return None if held is None else replace(held, time=t)
            self._last_gait_row = ready
        if self._head:
            return self._hold(self._classify_head(t))
        return self._hold(self._classify_knn(t))

    def _hold(self, pred: Prediction) -> Prediction:
        if self._gait is not None:
            self._held = pred if pred.ok else None
        return pred

    def _classify_knn(self, t: float) -> Prediction:
        row = self._row() if self._plan is not None or self._gait is not None else self._stats.stacked()[self._take]
        z = ((row - self._centre) / self._scale_std) @ self._components_t
        try:
            found_dist, found_idx = self._tree.query(z, k=self._k)
        except ValueError:  # z overflowed to inf/nan
            return self._out_of_range(t)
        # k is small: plain Python over the k neighbours costs less than numpy's per-call overhead
        dist = [float(found_dist)] if self._k == 1 else found_dist.tolist()
        if dist[-1] == math.inf:  # the distances overflowed: the tree reports no neighbour
            return self._out_of_range(t)
        votes = [int(self._train_labels[found_idx])] if self._k == 1 else self._train_labels[found_idx].tolist()
        proba, weighted, best, novelty = vote.vote_one(votes, dist, self._n_classes, self._novelty_threshold)
        raw_label, raw_proba = "", None
        novel = novelty > self.unknown_threshold
        if self.smoothing is not None:
            raw_label = UNKNOWN if novel else self.classes[best]
            raw_proba = dict(zip(self.classes, proba, strict=True))
            smoothed = self.smoothing(self._flat if novel and self._distance else np.array(proba), best, self._walked)
            self._walked = 0.0
            proba, best = smoothed.tolist(), int(smoothed.argmax())
        knn_label = self.classes[best]
        if novel and not self._distance:
            label, cost = UNKNOWN, self._unknown_cost
        else:
            label, cost = knn_label, self._class_cost[best]
        return Prediction(
            t,
            label,
            dict(zip(self.classes, proba, strict=True)),
            dict(zip(self.classes, weighted, strict=True)),
            novelty,
            cost,
            "",
            knn_label,
            raw_label,
            raw_proba,
        )

    def _classify_head(self, t: float) -> Prediction:
        """SVM/GBT: the head's calibrated probabilities; novelty from the neighbour index, as for KNN."""
        row = self._row()
        if self._log is not None:
            row[self._log] = np.log10(np.maximum(row[self._log], 0.0) + 1e-12)
        z = (row - self.model.scale_mean) / self._scale_std
        if not np.isfinite(z).all():
            return self._out_of_range(t)
        proba = self.model.proba_from_standardised(z[None, :])[0]
        point = (z - self.model.pca_mean) @ self._components_t
        found_dist, _ = self._tree.query(point, k=self._k)
        dist = np.atleast_1d(np.asarray(found_dist, dtype=np.float64))
        if not np.isfinite(dist).all():
            return self._out_of_range(t)
        novelty = float(dist.mean() / self._novelty_threshold)  # vote.novelty of one row, without its overhead
        best = int(proba.argmax())
        values = proba.tolist()
        raw_label, raw_proba = "", None
        novel = novelty > self.unknown_threshold
        if self.smoothing is not None:
            raw_label = UNKNOWN if novel else self.classes[best]
            raw_proba = dict(zip(self.classes, values, strict=True))
            smoothed = self.smoothing(self._flat if novel and self._distance else proba, best, self._walked)
            self._walked = 0.0
            values, best = smoothed.tolist(), int(smoothed.argmax())
        head_label = self.classes[best]
        if novel and not self._distance:
            label, cost = UNKNOWN, self._unknown_cost
        else:
            label, cost = head_label, self._class_cost[best]
        probabilities = dict(zip(self.classes, values, strict=True))
        return Prediction(
            t, label, probabilities, dict(probabilities), novelty, cost, "", head_label, raw_label, raw_proba
        )

    def _out_of_range(self, t: float) -> Prediction:
        self._reason = "window features out of range (distance to the training set overflows): not classified"
        return self._problem(t, TAKEN, math.inf)


# ---------------------------------------------------------------------------------------------------- offline twin
def offline_filtered(
    model: TerrainModel,
    recordings: Recording | list[Recording],
    smoothing: BayesFilter,
    *,
    unknown_threshold: float | None = 1.0,
    stride: int = 1,
    max_gap_periods: float = 2.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The offline windows' raw probabilities and their :func:`forward_filter` output, as (raw, filtered).

    What a :class:`StreamingClassifier` with ``smoothing`` gives at stride 1 (a gait model: at every touchdown that
    completes a window): the filter restarts at every recording and gap, walks the distance of the samples between
    the samples where windows are classified, and takes no evidence from the windows whose novelty exceeds
    ``unknown_threshold`` (None: never). A recording without
    :data:`~proprioterrain.smoothing.SPEED_SIGNALS` is refused (one line).
    """
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
    gait = model.gait is not None  # a gait window is classified at the touchdown after its last sample
    win = model.windows(recs, stride=None if gait else stride)
    _, proba = model.predict_windows(win)
    emission = proba
    if unknown_threshold is not None:
        dist, _ = model.kneighbors(model.project(win.columns(model.features)))
        novel = model.novelty(dist) > unknown_threshold
        emission = np.where(novel[:, None], 1.0 / proba.shape[1], proba)
    metres = window_distances(recs, win.groups, win.end + int(gait), max_gap_periods=max_gap_periods)
    filtered = forward_filter(
        emission,
        metres,
        change_per_metre=smoothing.change_per_metre,
        floor=smoothing.floor,
        evidence_metres=smoothing.evidence_metres,
    )
    return proba, filtered
