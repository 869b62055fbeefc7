"""Windowed features: the paper's energy and moving mean (eq. 1 and 2) and richer per-signal families.

For window ``m`` of ``N`` samples starting at ``(m-1)·S``::

    x̄_m = 1/N · Σ_k x_{(m-1)S+k}          (moving mean)
    E_m = Σ_k (x_{(m-1)S+k} − x̄_m)²       (energy)

Training uses ``S = N`` (non-overlapping windows); the online classifier uses ``S = 1``. Windows never span a gap
in the recording (see :meth:`Recording.segments`). As in the paper, every signal contributes its energy and the
ground-penetration mean/std signals contribute their moving mean; any signal may be given any kind.

Feature names are ``<kind>:<signal>``. Beside ``energy`` and ``mean`` (:data:`PAPER_KINDS`, computed exactly as
before), the rich kinds (:data:`RICH_KINDS`) of a window ``x`` with deviations ``d = x − x̄`` and
``σ² = Σ d²/N`` are:

- ``std`` σ, ``rms`` √(Σ x²/N), ``min``, ``max``, ``ptp`` (max − min);
- ``skew`` Σ d³/N / σ³ and ``kurtosis`` Σ d⁴/N / σ⁴ − 3 (population moments, excess kurtosis);
- ``mcr`` mean-crossing rate: changes between ``d > 0`` and ``d ≤ 0`` over the ``N − 1`` sample pairs;
- ``denergy`` Σ (x_{k+1} − x_k)², the energy of the first difference;
- ``band0`` … ``band5``: energy of ``d`` in octave bands of the window's Nyquist frequency, relative frequency
  ``f = k/(N/2)`` of rFFT bin ``k`` in (0, 1/32], (1/32, 1/16], … (1/2, 1] (DC excluded). One-sided power
  ``c_k |D_k|²/N`` (``c_k = 2`` but 1 at Nyquist) makes the six bands add up to the energy (Parseval);
- ``share0`` … ``share5``: each band's fraction of that total;
- ``centroid``: power-weighted mean relative frequency in (0, 1]; ``entropy``: Shannon entropy of the power
  distribution over the non-DC bins divided by its maximum, log(bins), so in [0, 1].

Degenerate windows never give NaN: a constant window (σ ≤ 1e-12 · max |x|, which covers rounding) has
``skew``, ``kurtosis``, ``mcr``, every ``share``, ``centroid`` and ``entropy`` 0 (and its energy-like kinds are
≈ 0 by definition); a band holding no rFFT bin (a short window: N = 2 has only the Nyquist bin) has energy and
share 0; a window with a single non-DC bin has entropy 0.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from proprioterrain.errors import InputError
from proprioterrain.signals import UNLABELLED, Recording, feature_signals

__all__ = [
    "FEATURE_KINDS",
    "GAIT_KINDS",
    "PAPER_KINDS",
    "PRESETS",
    "RICH_KINDS",
    "FeaturePlan",
    "FeatureSpec",
    "Windows",
    "default_spec",
    "energy_and_mean",
    "families_spec",
    "family_features",
    "heading_dependent",
    "heading_free_spec",
    "parse_feature_name",
    "resolve_window",
    "window_features",
]

PAPER_KINDS = ("energy", "mean")
BAND_EDGES = (0.0, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)  # relative to the window's Nyquist frequency
_BANDS = tuple(f"band{i}" for i in range(len(BAND_EDGES) - 1))
_SHARES = tuple(f"share{i}" for i in range(len(BAND_EDGES) - 1))
RICH_KINDS = (
    "std",
    "rms",
    "min",
    "max",
    "ptp",
    "skew",
    "kurtosis",
    "mcr",
    "denergy",
    *_BANDS,
    *_SHARES,
    "centroid",
    "entropy",
)
GAIT_KINDS = ("cadence",)
"""Kinds only gait windows compute (:mod:`proprioterrain.gait`): ``cadence``, touchdowns per sample."""
FEATURE_KINDS = PAPER_KINDS + RICH_KINDS + GAIT_KINDS
PRESETS: dict[str, tuple[str, ...]] = {"paper": PAPER_KINDS, "rich": PAPER_KINDS + RICH_KINDS}
_CHUNK_VALUES = 4_000_000  # window×signal×N values materialised at once
_CONSTANT = 1e-12  # σ at or below this fraction of max |x| is rounding: the window is constant


def parse_feature_name(name: str) -> tuple[str, str]:
    """``"energy:joint.fl_hx.load"`` → ``("energy", "joint.fl_hx.load")``."""
    kind, sep, signal = name.partition(":")
    if not sep or kind not in FEATURE_KINDS or not signal:
        raise InputError(
            f"bad feature name {name!r} (expected <kind>:<signal>, kind one of {', '.join(FEATURE_KINDS)})"
        )
    return kind, signal


@dataclass(frozen=True)
class FeatureSpec:
    """Which signals contribute which feature kind; the order here is the feature-column order.

    ``energy`` and ``mean`` are the paper's kinds; ``other`` holds any further (kind, signal) pairs, after them.
    """

    energy: tuple[str, ...]
    mean: tuple[str, ...] = ()
    other: tuple[tuple[str, str], ...] = ()

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """Every (kind, signal) in column order."""
        return [("energy", s) for s in self.energy] + [("mean", s) for s in self.mean] + list(self.other)

    @property
    def names(self) -> list[str]:
        return [f"{k}:{s}" for k, s in self.pairs]

    @property
    def kinds(self) -> list[str]:
        """The distinct kinds used, in :data:`FEATURE_KINDS` order."""
        used = {k for k, _ in self.pairs}
        return [k for k in FEATURE_KINDS if k in used]

    @property
    def signals(self) -> list[str]:
        """The distinct signals needed, in first-use order."""
        return list(dict.fromkeys(s for _, s in self.pairs))

    @classmethod
    def from_names(cls, names: Iterable[str]) -> FeatureSpec:
        energy: list[str] = []
        mean: list[str] = []
        other: list[tuple[str, str]] = []
        for name in names:
            kind, signal = parse_feature_name(name)
            if kind == "energy":
                energy.append(signal)
            elif kind == "mean":
                mean.append(signal)
            else:
                other.append((kind, signal))
        return cls(tuple(energy), tuple(mean), tuple(other))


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


def families_spec(signals: Iterable[str], families: str | Sequence[str] = "paper") -> FeatureSpec:
    """Candidate features of ``signals`` for a preset name or kinds, e.g. ``"rich"`` or ``"paper,std,skew"``.

    ``paper`` is :func:`default_spec` (unchanged); a preset other than ``paper`` or a kind puts that kind on every
    feature signal. Items combine as a union, columns in kind order, then signal order.
    """
    items = [t.strip() for t in families.split(",")] if isinstance(families, str) else [str(t) for t in families]
    items = [t for t in items if t]
    if not items:
        raise InputError("no feature families given (use a preset: paper, rich, or a comma list of kinds)")
    usable = feature_signals(signals)
    if items == ["paper"]:
        return default_spec(usable)
    pairs: set[tuple[str, str]] = set()
    for item in items:
        if item == "paper":
            pairs.update(default_spec(usable).pairs)
        elif item in PRESETS:
            pairs.update((k, s) for k in PRESETS[item] for s in usable)
        elif item in PRESETS["rich"]:  # the gait kinds come with gait windows (gait.speed_spec), not per signal
            pairs.update((item, s) for s in usable)
        else:
            raise InputError(
                f"unknown feature family {item!r} (presets: {', '.join(PRESETS)}; kinds: {', '.join(PRESETS['rich'])})"
            )
    order = {s: i for i, s in enumerate(usable)}
    ranked = sorted(pairs, key=lambda p: (FEATURE_KINDS.index(p[0]), order[p[1]]))
    return FeatureSpec(
        energy=tuple(s for k, s in ranked if k == "energy"),
        mean=tuple(s for k, s in ranked if k == "mean"),
        other=tuple((k, s) for k, s in ranked if k not in PAPER_KINDS),
    )


_HEADING_DEPENDENT = re.compile(
    r"^(body\.(odom|vision)\.|body\.vel_(odom|vision)\.|foot\.[a-z]+\.(slip_distance|slip_velocity|contact_normal)\.[xy]$)"
)


def heading_dependent(signal: str) -> bool:
    """Whether ``signal`` changes with where the robot heads rather than with the ground under it: the body pose
    and twist in an odometry frame (``body.odom.*``, ``body.vel_odom.*``, ``vision`` alike; the trunk-frame twist
    ``body.vel_body.*`` carries the same motion) and the horizontal (x, y) axes of the feet's terrain vectors,
    which the driver gives in the odometry frame (slip distance, slip velocity, contact normal; z is vertical in
    every frame and stays)."""
    return bool(_HEADING_DEPENDENT.match(signal))


def heading_free_spec(spec: FeatureSpec) -> FeatureSpec:
    """``spec`` without the features of :func:`heading_dependent` signals.

    A model trained on straight runs meets a turn as a rotating heading: the energy of a heading-dependent signal
    (e.g. the yaw quaternion component) grows with the turn rate as if the ground were rough, so a turn on smooth
    ground reads as rocks. Features of the remaining signals are the same whichever way the robot faces.
    """
    keep = [not heading_dependent(s) for _, s in spec.pairs]
    n_e, n_m = len(spec.energy), len(spec.mean)
    return FeatureSpec(
        tuple(s for s, k in zip(spec.energy, keep[:n_e], strict=True) if k),
        tuple(s for s, k in zip(spec.mean, keep[n_e : n_e + n_m], strict=True) if k),
        tuple(p for p, k in zip(spec.other, keep[n_e + n_m :], strict=True) if k),
    )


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
    s = values.shape[1]
    cols = [str(j) for j in range(s)]
    out = FeaturePlan([*(f"energy:{c}" for c in cols), *(f"mean:{c}" for c in cols)]).compute(values, window, stride)
    return out[:, :s], out[:, s:]


@functools.lru_cache(maxsize=64)
def _band_bins(n: int) -> tuple[NDArray[np.float64], tuple[int, ...]]:
    """Relative frequency of each rFFT bin of an ``n``-sample window and the bin index bounds of the bands
    (the bins are in increasing frequency, so each band (lo, hi] is one contiguous run of them)."""
    rel = np.arange(n // 2 + 1) / (n / 2.0)
    rel.setflags(write=False)
    bounds = tuple(int(np.searchsorted(rel, edge, side="right")) for edge in BAND_EDGES)
    return rel, bounds


_MOMENT_KINDS = ("skew", "kurtosis", "mcr")  # need the deviations' powers or signs
_SPECTRAL_KINDS = (*_BANDS, *_SHARES, "centroid", "entropy")  # need the rFFT of the deviations
_CONSTANT_KINDS = (*_MOMENT_KINDS, *_SPECTRAL_KINDS)  # fixed at 0 for a constant window
_DEV_KINDS = ("energy", "std", "rms", *_CONSTANT_KINDS)  # read the deviations or the energy


def _positions(idx: Sequence[int], n: int) -> NDArray[np.intp] | None:
    """``idx`` as an index array, or None when it is every one of ``n`` in order (then no copy is needed)."""
    return None if list(idx) == list(range(n)) else np.asarray(idx, dtype=np.intp)


def _pick(values: NDArray[Any], idx: NDArray[np.intp] | None) -> NDArray[Any]:
    """``values[:, idx]`` (axis 1 is the signals), or ``values`` itself when ``idx`` is None."""
    return values if idx is None else values[:, idx]


class FeaturePlan:
    """How to compute exactly the columns ``names`` (``<kind>:<signal>``) of windows, and nothing else.

    A fitted model knows its selected columns. The plan computes only their kinds, each kind on only the group
    of signals that need it or a sibling kind, and shares what kinds of the same signal have in common: one
    two-pass mean and energy (the very operations the paper's energy and mean were always computed with, so
    they come out bit for bit), one minimum and maximum (which also give max |x| for the constant-window
    test), one set of deviation powers for skew, kurtosis and mcr, one rFFT for the spectral kinds. Input
    windows hold the plan's :attr:`signals` in that order. :func:`window_features`,
    :meth:`TerrainModel.windows` and the streaming classifier all compute through a plan; its values equal the
    full computation of every kind on every signal (the module docstring's definitions) to rounding.
    """

    def __init__(self, names: Sequence[str]) -> None:
        pairs = [parse_feature_name(n) for n in names]
        self.names: tuple[str, ...] = tuple(names)
        self.signals: tuple[str, ...] = tuple(dict.fromkeys(s for _, s in pairs))
        pos = {s: i for i, s in enumerate(self.signals)}
        n = len(self.signals)
        wanted: dict[str, set[int]] = {}
        for kind, signal in pairs:
            wanted.setdefault(kind, set()).add(pos[signal])
        self.kinds: tuple[str, ...] = tuple(k for k in FEATURE_KINDS if k in wanted)

        def union(kinds: Iterable[str]) -> list[int]:
            return sorted({i for k in kinds for i in wanted.get(k, ())})

        groups = {
            "all": list(range(n)),
            "extreme": union(("min", "max", "ptp", *_CONSTANT_KINDS)),
            "constant": union(_CONSTANT_KINDS),
            "moment": union(_MOMENT_KINDS),
            "spectral": union(_SPECTRAL_KINDS),
            "diff": union(("denergy",)),
        }
        # numpy reduces and multiplies the windows of ONE signal in another order than those of several (the
        # last bits differ): a group of one signal is computed on two copies of it (a plan of one signal gets
        # its values twice, see :meth:`_input`), so every column of a plan has the bits of the same column in
        # a plan of more signals: a model's plan, pass 2 of ``train_partitioned``, the candidates' plan
        groups = {g: v * 2 if len(v) == 1 else v for g, v in groups.items()}
        self._group = {k: self._group_of(k) for k in self.kinds}
        in_ext = {sig: j for j, sig in reversed(list(enumerate(groups["extreme"])))}
        in_const = {sig: j for j, sig in reversed(list(enumerate(groups["constant"])))}
        self._idx = {g: _positions(v, n) for g, v in groups.items()}
        self._idx["all"] = None  # the input holds the group of every signal (twice if one)
        self._const_of_ext = _positions([in_ext[i] for i in groups["constant"]], len(groups["extreme"]))
        self._const_sub = {
            g: _positions([in_const[i] for i in groups[g]], len(groups["constant"])) for g in ("moment", "spectral")
        }
        self._need_dev = any(k in wanted for k in _DEV_KINDS)
        self._need_mean = self._need_dev or "mean" in wanted
        self._bands = [i for i in range(len(_BANDS)) if _BANDS[i] in wanted or _SHARES[i] in wanted]
        # every kind is computed on its whole group, in kind order; ``_take`` gathers the asked-for columns
        offset: dict[str, int] = {}
        width = 0
        for kind in self.kinds:
            offset[kind] = width
            width += len(groups[self._group[kind]])
        local = {g: {sig: j for j, sig in reversed(list(enumerate(v)))} for g, v in groups.items()}
        self._take = np.asarray([offset[k] + local[self._group[k]][pos[s]] for k, s in pairs], dtype=np.intp)
        self._paper_only = set(self.kinds) <= set(PAPER_KINDS)

    @staticmethod
    def _group_of(kind: str) -> str:
        if kind in ("min", "max", "ptp"):
            return "extreme"
        if kind in _MOMENT_KINDS:
            return "moment"
        if kind in _SPECTRAL_KINDS:
            return "spectral"
        if kind == "denergy":
            return "diff"
        return "all"  # energy, mean, std, rms: from the shared mean and energy

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def of(names: tuple[str, ...]) -> FeaturePlan:
        """The plan of ``names``, built once per distinct tuple (building one parses every name)."""
        return FeaturePlan(names)

    def __len__(self) -> int:
        return len(self.names)

    def window(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """The feature row of one window ``values`` (N samples × :attr:`signals`)."""
        row: NDArray[np.float64] = self._block(self._input(np.asarray(values, dtype=np.float64)).T[None])[0]
        return row

    def _input(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """``values`` as the blocks are computed from: one signal twice, laid out as window_features picks columns."""
        return values[:, [0, 0]] if len(self.signals) == 1 else values

    def compute(self, values: NDArray[np.float64], window: int, stride: int) -> NDArray[np.float64]:
        """Feature rows of every window of ``values`` (samples × :attr:`signals`), windows × :attr:`names`;
        vectorised over windows and signals, chunked to bound memory for ``stride = 1``."""
        n, s = values.shape
        if n < window:
            return np.empty((0, len(self.names)))
        view = sliding_window_view(self._input(values), window, axis=0)[::stride]  # (m, s, N)
        m = view.shape[0]
        out = np.empty((m, len(self.names)))
        temporaries = 1 if self._paper_only else 8  # the paper's: the chunks of energy_and_mean before the plan
        step = max(1, _CHUNK_VALUES // (temporaries * max(1, s * window)))
        for a in range(0, m, step):
            out[a : a + step] = self._block(view[a : a + step])
        return out

    def _block(self, block: NDArray[np.float64]) -> NDArray[np.float64]:
        """Feature rows of the windows ``block`` (windows × signals × N)."""
        n = block.shape[-1]
        kinds, idx = self.kinds, self._idx
        if not kinds:
            return np.empty((block.shape[0], 0))
        got: dict[str, NDArray[np.float64]] = {}
        mu = dev = var = np.empty(0)
        if self._need_mean:
            mu = block.mean(axis=-1)
            got["mean"] = mu
        if self._need_dev:
            dev = block - mu[..., None]
            energy = np.einsum("msk,msk->ms", dev, dev)
            var = energy / n
            got["energy"] = energy
            if "std" in kinds:
                got["std"] = np.sqrt(var)
            if "rms" in kinds:
                got["rms"] = np.sqrt(var + mu * mu)
        ext = _pick(block, idx["extreme"])
        if ext.shape[1]:
            got["min"], got["max"] = ext.min(axis=-1), ext.max(axis=-1)
            if "ptp" in kinds:
                got["ptp"] = got["max"] - got["min"]
        if "denergy" in kinds:
            diff = np.diff(_pick(block, idx["diff"]), axis=-1)
            got["denergy"] = np.einsum("msk,msk->ms", diff, diff)
        if idx["constant"] is None or idx["constant"].size:
            scale = _pick(np.maximum(np.abs(got["min"]), np.abs(got["max"])), self._const_of_ext)
            var_c = _pick(var, idx["constant"])
            const = np.sqrt(var_c) <= _CONSTANT * scale  # σ is rounding: the window is constant
            if any(k in kinds for k in _MOMENT_KINDS):
                self._moments(got, _pick(dev, idx["moment"]), _pick(var_c, self._const_sub["moment"]),
                              _pick(const, self._const_sub["moment"]))  # fmt: skip
            if any(k in kinds for k in _SPECTRAL_KINDS):
                self._spectrum(got, _pick(dev, idx["spectral"]), _pick(const, self._const_sub["spectral"]))
        return np.concatenate([got[k] for k in kinds], axis=1)[:, self._take]

    def _moments(
        self,
        got: dict[str, NDArray[np.float64]],
        dev: NDArray[np.float64],
        var: NDArray[np.float64],
        const: NDArray[np.bool_],
    ) -> None:
        kinds = self.kinds
        safe = np.where(const, 1.0, var)
        if "skew" in kinds or "kurtosis" in kinds:
            dev2 = dev * dev
            if "skew" in kinds:
                got["skew"] = np.where(const, 0.0, (dev2 * dev).mean(axis=-1) / safe**1.5)
            if "kurtosis" in kinds:
                got["kurtosis"] = np.where(const, 0.0, (dev2 * dev2).mean(axis=-1) / safe**2 - 3.0)
        if "mcr" in kinds:
            above = dev > 0
            flips = np.count_nonzero(above[..., 1:] != above[..., :-1], axis=-1)
            got["mcr"] = np.where(const, 0.0, flips / (dev.shape[-1] - 1))

    def _spectrum(
        self, got: dict[str, NDArray[np.float64]], dev: NDArray[np.float64], const: NDArray[np.bool_]
    ) -> None:
        n = dev.shape[-1]
        spectrum = np.fft.rfft(dev, axis=-1)
        weight = _power_weights(n)
        power = (spectrum.real**2 + spectrum.imag**2) * weight  # sums to the energy over the bins
        rel, bounds = _band_bins(n)
        total = power.sum(axis=-1)
        flat = const | (total <= 0)
        tsafe = np.where(flat, 1.0, total)
        for i in self._bands:
            band = power[..., bounds[i] : bounds[i + 1]].sum(axis=-1)
            got[_BANDS[i]] = band
            got[_SHARES[i]] = np.where(flat, 0.0, band / tsafe)
        if "centroid" in self.kinds or "entropy" in self.kinds:
            share = power[..., 1:] / tsafe[..., None]
            centroid = (share * rel[1:]).sum(axis=-1)  # not ``share @ rel``: BLAS sums by how many signals
            got["centroid"] = np.where(flat, 0.0, centroid)
            if "entropy" in self.kinds:
                bins = share.shape[-1]
                plogp = np.where(share > 0, share * np.log(np.where(share > 0, share, 1.0)), 0.0)
                entropy = -plogp.sum(axis=-1) / np.log(bins) if bins > 1 else np.zeros_like(total)
                got["entropy"] = np.where(flat, 0.0, entropy)


@functools.lru_cache(maxsize=64)
def _power_weights(n: int) -> NDArray[np.float64]:
    """One-sided power weight of each rFFT bin of an ``n``-sample window: ``c_k / n`` (DC 0: no deviation has
    any; ``c_k = 2``, but 1 at Nyquist), so that the weighted powers sum to the energy (Parseval)."""
    weight = np.full(n // 2 + 1, 2.0 / n)
    weight[0] = 0.0
    if n % 2 == 0:
        weight[-1] = 1.0 / n
    weight.setflags(write=False)
    return weight


def family_features(
    values: NDArray[np.float64], window: int, stride: int, kinds: Sequence[str]
) -> dict[str, NDArray[np.float64]]:
    """The rich ``kinds`` (see the module docstring) of every window of ``values`` (samples × signals).

    Each is windows × signals: a :class:`FeaturePlan` of every asked-for kind on every signal.
    """
    bad = [k for k in kinds if k not in RICH_KINDS]
    if bad:
        raise InputError(f"not a rich feature kind: {bad[0]!r}")
    s = values.shape[1]
    out = FeaturePlan([f"{k}:{j}" for k in kinds for j in range(s)]).compute(values, window, stride)
    return {k: out[:, i * s : (i + 1) * s] for i, k in enumerate(kinds)}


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
    names = tuple(spec.names)
    plan = FeaturePlan.of(names)
    parts: list[Windows] = []
    for g, rec in enumerate(recs):
        idx = rec.index_of(plan.signals)
        labels = rec.labels if rec.labels is not None else np.full(len(rec), UNLABELLED)
        runs = _label_runs(labels)
        for a, b in rec.segments(max_gap_periods):
            if b - a < window:
                continue
            X = plan.compute(rec.values[a:b][:, idx], window, stride)
            starts = a + np.arange(X.shape[0]) * stride
            ends = starts + window - 1
            lab = labels[ends]
            pure = (runs[ends] <= starts) & (lab != UNLABELLED)
            parts.append(
                Windows(
                    X,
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
    return parts[0] if len(parts) == 1 else Windows.concat(parts)
