"""Windowed signal energy and moving mean: the paper's features (eq. 1 and 2).

For window ``m`` of ``N`` samples starting at ``(m-1)·S``::

    x̄_m = 1/N · Σ_k x_{(m-1)S+k}          (moving mean)
    E_m = Σ_k (x_{(m-1)S+k} − x̄_m)²       (energy)

Training uses ``S = N`` (non-overlapping windows); the online classifier uses ``S = 1``. Windows never span a gap
in the recording (see :meth:`Recording.segments`). As in the paper, every signal contributes its energy and the
ground-penetration mean/std signals contribute their moving mean; any signal may be given either kind.

Feature names are ``energy:<signal>`` and ``mean:<signal>``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.signals import UNLABELLED, Recording, feature_signals

__all__ = [
    "FEATURE_KINDS",
    "FeatureSpec",
    "Windows",
    "default_spec",
    "energy_and_mean",
    "parse_feature_name",
    "resolve_window",
    "window_features",
]

FEATURE_KINDS = ("energy", "mean")
_CHUNK_VALUES = 4_000_000  # window×signal×N values materialised at once


def parse_feature_name(name: str) -> tuple[str, str]:
    """``"energy:joint.fl_hx.load"`` → ``("energy", "joint.fl_hx.load")``."""
    kind, sep, signal = name.partition(":")
    if not sep or kind not in FEATURE_KINDS or not signal:
        raise InputError(f"bad feature name {name!r} (expected energy:<signal> or mean:<signal>)")
    return kind, signal


@dataclass(frozen=True)
class FeatureSpec:
    """Which signals contribute which feature kind; the order here is the feature-column order."""

    energy: tuple[str, ...]
    mean: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        return [f"energy:{s}" for s in self.energy] + [f"mean:{s}" for s in self.mean]

    @property
    def signals(self) -> list[str]:
        """The distinct signals needed, in first-use order."""
        return list(dict.fromkeys([*self.energy, *self.mean]))

    @classmethod
    def from_names(cls, names: Iterable[str]) -> FeatureSpec:
        energy: list[str] = []
        mean: list[str] = []
        for name in names:
            kind, signal = parse_feature_name(name)
            (energy if kind == "energy" else mean).append(signal)
        return cls(tuple(energy), tuple(mean))


def default_spec(
    signals: Iterable[str], *, mean_for: Sequence[str] = ("penetration_mean", "penetration_std")
) -> FeatureSpec:
    """The paper's choice: energy of every feature signal, moving mean of the ground-penetration signals.

    Signals whose name ends with one of ``mean_for`` get the moving mean *instead of* the energy (the paper
    found the mean, not the energy, indicative for them). ``cmd.*`` columns are never features.
    """
    usable = feature_signals(signals)
    mean = tuple(s for s in usable if s.endswith(tuple(mean_for)))
    energy = tuple(s for s in usable if s not in mean)
    return FeatureSpec(energy=energy, mean=mean)


def resolve_window(window: int | float | str, rate_hz: float) -> int:
    """Window length in samples from ``9`` (samples) or ``"0.5s"`` / ``0.5`` seconds given as str with ``s``."""
    if isinstance(window, str):
        text = window.strip().lower()
        if text.endswith("s"):
            try:
                seconds = float(text[:-1])
            except ValueError:
                raise InputError(f"bad window {window!r} (use samples, e.g. 9, or seconds, e.g. 0.5s)") from None
            if not np.isfinite(rate_hz) or rate_hz <= 0:
                raise InputError("a window in seconds needs a known sampling rate")
            n = round(seconds * rate_hz)
        else:
            try:
                n = int(text)
            except ValueError:
                raise InputError(f"bad window {window!r} (use samples, e.g. 9, or seconds, e.g. 0.5s)") from None
    elif isinstance(window, float):
        n = round(window * rate_hz)
    else:
        n = int(window)
    if n < 2:
        raise InputError(f"window {window!r} is {n} sample(s) at {rate_hz:.3g} Hz; need at least 2")
    return n


def energy_and_mean(
    values: NDArray[np.float64], window: int, stride: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Energy and mean of every window of ``values`` (samples × signals); shape (windows × signals) each.

    Vectorised over windows and signals; computed from deviations about each window's own mean (two-pass), so
    large offsets such as odometry positions lose no precision. Chunked to bound memory for ``stride = 1``.
    """
    n, s = values.shape
    if n < window:
        empty = np.empty((0, s))
        return empty, empty.copy()
    view = sliding_window_view(values, window, axis=0)[::stride]  # (m, s, N)
    m = view.shape[0]
    energy = np.empty((m, s))
    mean = np.empty((m, s))
    step = max(1, _CHUNK_VALUES // max(1, s * window))
    for a in range(0, m, step):
        block = view[a : a + step]
        mu = block.mean(axis=-1)
        dev = block - mu[..., None]
        energy[a : a + step] = np.einsum("msk,msk->ms", dev, dev)
        mean[a : a + step] = mu
    return energy, mean


@dataclass(frozen=True)
class Windows:
    """Feature rows of many windows, with what each window is and where it came from.

    ``labels`` is the label of each window's last sample (what an online classifier is judged against);
    ``pure`` says every sample in the window carries that same, non-empty label (only those train).
    ``groups`` indexes the recording each window came from; ``end`` is the last sample's index in it.
    """

    X: NDArray[np.float64]
    names: tuple[str, ...]
    time: NDArray[np.float64]
    labels: NDArray[np.str_]
    pure: NDArray[np.bool_]
    groups: NDArray[np.intp]
    end: NDArray[np.intp]

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def training(self) -> Windows:
        """Only the windows fit to train on: labelled and not straddling a terrain change."""
        return self.subset(self.pure)

    def labelled(self) -> Windows:
        return self.subset(self.labels != UNLABELLED)

    def subset(self, mask: NDArray[np.bool_] | NDArray[np.intp]) -> Windows:
        return Windows(
            self.X[mask],
            self.names,
            self.time[mask],
            self.labels[mask],
            self.pure[mask],
            self.groups[mask],
            self.end[mask],
        )

    def columns(self, names: Sequence[str]) -> NDArray[np.float64]:
        lookup = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise InputError(f"windows lack features {', '.join(missing[:3])}")
        return self.X[:, [lookup[n] for n in names]]

    @classmethod
    def concat(cls, parts: Sequence[Windows]) -> Windows:
        if not parts:
            raise InputError("no windows to concatenate")
        names = parts[0].names
        if any(p.names != names for p in parts):
            raise InputError("windows have different feature columns")
        return cls(
            np.concatenate([p.X for p in parts]),
            names,
            np.concatenate([p.time for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate([p.pure for p in parts]),
            np.concatenate([p.groups for p in parts]),
            np.concatenate([p.end for p in parts]),
        )


def _label_runs(labels: NDArray[np.str_]) -> NDArray[np.intp]:
    """Index of the start of the constant-label run each sample belongs to."""
    change = np.ones(labels.size, dtype=bool)
    change[1:] = labels[1:] != labels[:-1]
    starts = np.flatnonzero(change)
    return starts[np.cumsum(change) - 1]


def window_features(
    recordings: Recording | Sequence[Recording],
    spec: FeatureSpec,
    window: int,
    stride: int | None = None,
    *,
    max_gap_periods: float = 2.0,
) -> Windows:
    """Feature rows for every window of every recording (``stride`` defaults to ``window``, as in training).

    Each recording must have every signal in ``spec``; windows are cut per gap-free segment.
    """
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
    stride = window if stride is None else stride
    if window < 2 or stride < 1:
        raise InputError(f"window must be ≥ 2 and stride ≥ 1 (got {window}, {stride})")
    # both statistics come out of one pass over the signals either feature kind needs
    signals = list(dict.fromkeys([*spec.energy, *spec.mean]))
    pos = {name: i for i, name in enumerate(signals)}
    take_e, take_m = [pos[x] for x in spec.energy], [pos[x] for x in spec.mean]
    parts: list[Windows] = []
    names = tuple(spec.names)
    for g, rec in enumerate(recs):
        idx = rec.index_of(signals)
        labels = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
        runs = _label_runs(labels)
        for a, b in rec.segments(max_gap_periods):
            if b - a < window:
                continue
            seg = rec.values[a:b]
            energy, mean = energy_and_mean(seg[:, idx], window, stride)
            e, mu = energy[:, take_e], mean[:, take_m]
            starts = a + np.arange(e.shape[0]) * stride
            ends = starts + window - 1
            lab = labels[ends]
            pure = (runs[ends] <= starts) & (lab != UNLABELLED)
            parts.append(
                Windows(
                    np.hstack([e, mu]),
                    names,
                    rec.time[ends],
                    lab,
                    pure,
                    np.full(ends.size, g, dtype=np.intp),
                    ends.astype(np.intp),
                )
            )
    if not parts:
        return Windows(
            np.empty((0, len(names))),
            names,
            np.empty(0),
            np.empty(0, dtype="<U1"),
            np.empty(0, dtype=bool),
            np.empty(0, dtype=np.intp),
            np.empty(0, dtype=np.intp),
        )
    return Windows.concat(parts)
