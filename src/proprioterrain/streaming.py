"""The paper's online phase: classify every new sample (S = 1) from the last N samples, in real time.

:class:`StreamingClassifier` keeps only the signals the model reads, in a :class:`Rolling` window of the last
``N`` samples whose per-signal mean and energy (eq. 1 and 2) come from running sums, recomputed exactly every
``recompute_every`` samples so rounding never accumulates. Each accepted sample, once the window is full, is
classified exactly as the offline pipeline classifies the same window (``model.windows(rec, stride=1)`` then
``model.predict_windows``): same features, same projection, same k-d tree, so the same labels. Kinds other than
energy and mean are recomputed on the buffered window each sample by the offline code (vectorised over the
signals); an SVM or LightGBM model gives its calibrated probabilities, with novelty still from the neighbour index.

Bad input never raises. A sample with a NaN/inf or missing signal, an unreadable value or a stamp that is not
after the last accepted one is skipped; a stamp more than ``max_gap_periods`` model periods after the last one
resets the window (no window may span a gap, as offline). Either way :meth:`StreamingClassifier.update`
returns a :class:`Prediction` labelled ``"unknown"`` whose ``reason`` says why; while the window (re)fills it
returns None and :attr:`StreamingClassifier.status` says so.

Optional temporal smoothing (:class:`MajoritySmoothing`, :class:`ExponentialSmoothing`) trades lag for
stability; it is off by default, which keeps the outputs equal to the offline ones.

No file or ROS access here: :meth:`StreamingClassifier.load` merely delegates to :func:`proprioterrain.io.load_model`.
"""

from __future__ import annotations

import math
import numbers
import os
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain import vote
from proprioterrain.errors import InputError, ModelError
from proprioterrain.features import RICH_KINDS, family_features, parse_feature_name
from proprioterrain.mobility import UNKNOWN, default_profiles
from proprioterrain.model import TerrainModel, log_mask

__all__ = [
    "RESET",
    "SKIPPED",
    "TAKEN",
    "UNKNOWN",
    "EnergyMean",
    "ExponentialSmoothing",
    "MajoritySmoothing",
    "Prediction",
    "Rolling",
    "SampleFate",
    "Smoothing",
    "StreamingClassifier",
    "parse_smoothing",
]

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

    Memory is the ``deque`` of ``size`` rows of the tracked signals.
    """

    def __init__(self, obj: _Statistic, size: int, *, recompute_every: int = 256) -> None:
        if size < 1 or recompute_every < 1:
            raise InputError(f"window size and recompute period must be positive (got {size}, {recompute_every})")
        self.obj = obj
        self.size = size
        self.recompute_every = recompute_every
        self.window: deque[NDArray[np.float64]] = deque(maxlen=size)
        self._since_exact = 0

    def __len__(self) -> int:
        return len(self.window)

    @property
    def full(self) -> bool:
        return len(self.window) == self.size

    def update(self, x: NDArray[np.float64]) -> None:
        if len(self.window) == self.size:
            self.obj.replace(self.window[0], x)
        else:
            self.obj.update(x)
        self.window.append(x)
        self._since_exact += 1
        if self._since_exact >= self.recompute_every and len(self.window) == self.size:
            self.obj.recompute(np.array(self.window))
            self._since_exact = 0

    def reset(self) -> None:
        self.window.clear()
        self.obj.reset()
        self._since_exact = 0


# ---------------------------------------------------------------------------------------------------- smoothing
class Smoothing(Protocol):
    """Turns the stream of per-sample vote fractions into smoothed class scores (argmax = label)."""

    def __call__(self, proba: NDArray[np.float64], index: int) -> NDArray[np.float64]: ...
    def reset(self) -> None: ...


class MajoritySmoothing:
    """Fractions of the last ``m`` raw labels (ties → the class listed first)."""

    def __init__(self, m: int) -> None:
        if m < 1:
            raise InputError(f"majority smoothing needs m ≥ 1, got {m}")
        self.m = m
        self._labels: deque[int] = deque(maxlen=m)

    def __call__(self, proba: NDArray[np.float64], index: int) -> NDArray[np.float64]:
        self._labels.append(index)
        counts = np.bincount(np.fromiter(self._labels, dtype=np.intp), minlength=proba.size)
        return np.asarray(counts / len(self._labels), dtype=np.float64)

    def reset(self) -> None:
        self._labels.clear()


class ExponentialSmoothing:
    """Exponential moving average of the vote fractions: ``s ← α·p + (1 − α)·s``, starting at the first ``p``."""

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise InputError(f"exponential smoothing needs 0 < alpha ≤ 1, got {alpha}")
        self.alpha = alpha
        self._state: NDArray[np.float64] | None = None

    def __call__(self, proba: NDArray[np.float64], index: int) -> NDArray[np.float64]:
        if self._state is None:
            self._state = proba.copy()
        else:
            self._state = self.alpha * proba + (1.0 - self.alpha) * self._state
        return self._state

    def reset(self) -> None:
        self._state = None


def parse_smoothing(spec: str | Smoothing | None) -> Smoothing | None:
    """``None``/``""``/``"none"`` → off; ``"majority:5"``; ``"ema:0.3"`` (α); or a ready object."""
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
    except ValueError:
        pass
    raise InputError(f"bad smoothing {spec!r} (use none, majority:M or ema:ALPHA)")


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
        Temporal smoothing of the labels (``"majority:M"``, ``"ema:ALPHA"``); off by default, which keeps the
        outputs equal to the offline pipeline's.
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
        self.smoothing = parse_smoothing(smoothing)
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

        # feature j = [energy of every signal, mean of every signal, rich kinds of the rich signals][take[j]]
        n = len(self.signals)
        pos = {s: i for i, s in enumerate(self.signals)}
        parsed = [parse_feature_name(name) for name in model.features]
        self._rich_kinds = [k for k in RICH_KINDS if any(kind == k for kind, _ in parsed)]
        rich_signals = list(dict.fromkeys(sig for kind, sig in parsed if kind in RICH_KINDS))
        self._rich_idx = np.asarray([pos[sig] for sig in rich_signals], dtype=np.intp)
        rich_pos = {sig: i for i, sig in enumerate(rich_signals)}
        kind_pos = {k: i for i, k in enumerate(self._rich_kinds)}
        take = []
        for kind, signal in parsed:
            if kind == "energy":
                take.append(pos[signal])
            elif kind == "mean":
                take.append(n + pos[signal])
            else:
                take.append(2 * n + kind_pos[kind] * len(rich_signals) + rich_pos[signal])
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

        self._stats = EnergyMean(n)
        self._rolling = Rolling(self._stats, self.window, recompute_every=recompute_every)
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
        self._last_t = None
        self._reason = ""
        if self.smoothing is not None:
            self.smoothing.reset()

    def features(self) -> NDArray[np.float64] | None:
        """The current window's feature row in the model's feature order (None until the buffer is full)."""
        if not self._rolling.full:
            return None
        return self._row()

    def _row(self) -> NDArray[np.float64]:
        """Energy and mean from the running sums; the other kinds recomputed on the buffered window, vectorised
        over its signals with the offline code (:func:`family_features` of one window)."""
        base = self._stats.stacked()
        if not self._rich_kinds:
            return np.asarray(base[self._take])
        window = np.array(self._rolling.window)[:, self._rich_idx]
        rich = family_features(window, self.window, 1, self._rich_kinds)
        return np.asarray(np.concatenate([base, *(rich[k][0] for k in self._rich_kinds)])[self._take])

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
            if self.smoothing is not None:
                self.smoothing.reset()
            self._reason = (
                f"gap of {t - last:.3f} s (> {self.max_gap_periods:g} periods = {self.max_gap:.3f} s): buffer reset"
            )
            fate = RESET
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
        return Prediction(t, UNKNOWN, zeros.copy(), zeros.copy(), novelty, self._unknown_cost, self._reason, "", fate)

    def _classify(self, t: float) -> Prediction:
        if self._head:
            return self._classify_head(t)
        row = self._row() if self._rich_kinds else self._stats.stacked()[self._take]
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
        if self.smoothing is not None:
            smoothed = self.smoothing(np.array(proba), best)
            proba, best = smoothed.tolist(), int(smoothed.argmax())
        knn_label = self.classes[best]
        if novelty > self.unknown_threshold:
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
        )

    def _classify_head(self, t: float) -> Prediction:
        """SVM/GBT: the head's calibrated probabilities; novelty from the neighbour index, as for KNN."""
        row = self._row()
        if self._log is not None:
            row[self._log] = np.log10(np.maximum(row[self._log], 0.0) + 1e-12)
        z = (row - self.model.scale_mean) / self._scale_std
        if not np.all(np.isfinite(z)):
            return self._out_of_range(t)
        proba = self.model.proba_from_standardised(z[None, :])[0]
        point = (z - self.model.pca_mean) @ self._components_t
        found_dist, _ = self._tree.query(point, k=self._k)
        dist = np.atleast_1d(np.asarray(found_dist, dtype=np.float64))
        if not np.all(np.isfinite(dist)):
            return self._out_of_range(t)
        novelty = float(vote.novelty(dist[None, :], self._novelty_threshold)[0])
        best = int(proba.argmax())
        values = proba.tolist()
        if self.smoothing is not None:
            smoothed = self.smoothing(proba, best)
            values, best = smoothed.tolist(), int(smoothed.argmax())
        head_label = self.classes[best]
        if novelty > self.unknown_threshold:
            label, cost = UNKNOWN, self._unknown_cost
        else:
            label, cost = head_label, self._class_cost[best]
        probabilities = dict(zip(self.classes, values, strict=True))
        return Prediction(t, label, probabilities, dict(probabilities), novelty, cost, "", head_label)

    def _out_of_range(self, t: float) -> Prediction:
        self._reason = "window features out of range (distance to the training set overflows): not classified"
        return self._problem(t, TAKEN, math.inf)
