"""Labelled multichannel recordings: the one in-memory type every step of the pipeline consumes.

A :class:`Recording` holds time stamps in seconds, a ``(n_samples, n_signals)`` float array of named signals, an
optional per-sample terrain label (``""`` = unlabelled) and metadata. It knows nothing of files, bags or ROS;
readers and writers live in :mod:`proprioterrain.io`.

Signal names follow the 144-signal scheme of the Spot interface notes (``joint.fl_hx.position``,
``foot.hr.penetration_mean``, ``body.vel_odom.linear.x`` ...). Columns whose name starts with ``cmd.`` hold what
the operator commanded (e.g. ``cmd.linear.x``); they describe the run and are never used as features.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from proprioterrain.errors import InputError

__all__ = [
    "COMMAND_PREFIX",
    "UNLABELLED",
    "Recording",
    "RecordingError",
    "RecordingMeta",
    "feature_signals",
]

UNLABELLED = ""
COMMAND_PREFIX = "cmd."


class RecordingError(InputError):
    """A recording is malformed; the message is one line and names the problem."""


@dataclass(frozen=True)
class RecordingMeta:
    """What is known about how a recording was made.

    ``rate_hz`` is the nominal sampling rate (the measured one is :attr:`Recording.measured_rate`);
    ``speed`` the commanded forward speed in m/s when it was constant over the run.
    """

    robot: str = "spot"
    source: str = ""
    rate_hz: float | None = None
    speed: float | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "source": self.source,
            "rate_hz": self.rate_hz,
            "speed": self.speed,
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RecordingMeta:
        def _opt_float(key: str) -> float | None:
            value = data.get(key)
            return None if value is None else float(value)

        return cls(
            robot=str(data.get("robot", "spot")),
            source=str(data.get("source", "")),
            rate_hz=_opt_float("rate_hz"),
            speed=_opt_float("speed"),
            extra=dict(data.get("extra", {}) or {}),
        )


def feature_signals(names: Iterable[str]) -> list[str]:
    """The signals that may become features: everything but the ``cmd.*`` columns."""
    return [name for name in names if not name.startswith(COMMAND_PREFIX)]


@dataclass(frozen=True, eq=False)
class Recording:
    """A validated, time-ordered multichannel recording.

    Construct with :meth:`from_arrays` (which validates); the fields are read-only views.
    """

    time: NDArray[np.float64]
    values: NDArray[np.float64]
    names: tuple[str, ...]
    labels: NDArray[np.str_] | None = None
    meta: RecordingMeta = field(default_factory=RecordingMeta)

    @classmethod
    def from_arrays(
        cls,
        time: ArrayLike,
        signals: Mapping[str, ArrayLike] | None = None,
        *,
        values: ArrayLike | None = None,
        names: Sequence[str] | None = None,
        labels: ArrayLike | None = None,
        meta: RecordingMeta | None = None,
    ) -> Recording:
        """Build and validate a recording from a time vector and either a name→array mapping or a 2-D array.

        Raises :class:`RecordingError` on empty data, non-monotonic or duplicate time, non-finite values,
        mismatched lengths, duplicate names or labels that are not strings.
        """
        t = np.asarray(time, dtype=np.float64)
        if t.ndim != 1:
            raise RecordingError("time must be one-dimensional")
        if signals is not None:
            if values is not None or names is not None:
                raise RecordingError("give either signals or values+names, not both")
            names = list(signals)
            cols = [np.asarray(signals[n], dtype=np.float64) for n in names]
            for name, col in zip(names, cols, strict=True):
                if col.shape != t.shape:
                    raise RecordingError(f"signal {name!r} has {col.size} samples, time has {t.size}")
            v = np.column_stack(cols) if cols else np.empty((t.size, 0))
        else:
            if values is None or names is None:
                raise RecordingError("give signals, or values and names")
            v = np.asarray(values, dtype=np.float64)
            names = list(names)
        if v.ndim != 2 or v.shape != (t.size, len(names)):
            raise RecordingError(f"values have shape {v.shape}, expected ({t.size}, {len(names)})")
        if t.size == 0:
            raise RecordingError("recording is empty (no samples)")
        if not names:
            raise RecordingError("recording has no signals")
        if len(set(names)) != len(names):
            dup = next(n for n in names if list(names).count(n) > 1)
            raise RecordingError(f"signal {dup!r} appears more than once")
        if not np.all(np.isfinite(t)):
            raise RecordingError(f"time is not finite at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.flatnonzero(steps <= 0)[0]) + 1
            kind = "duplicate" if steps[i - 1] == 0 else "non-monotonic"
            raise RecordingError(f"{kind} time at sample {i} (t={t[i]:.6f} s after {t[i - 1]:.6f} s)")
        bad = ~np.isfinite(v)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise RecordingError(
                f"signal {names[col]!r} is {v[row, col]} at sample {row} (t={t[row]:.3f} s); "
                "NaN/inf are not accepted: drop or fill those samples before loading"
            )
        lab: NDArray[np.str_] | None = None
        if labels is not None:
            raw = np.asarray(labels)
            if raw.shape != t.shape:
                raise RecordingError(f"labels have {raw.size} entries, time has {t.size}")
            if raw.dtype.kind not in "UO":
                raise RecordingError("labels must be strings (terrain names)")
            lab = np.array(["" if x is None else str(x) for x in raw.tolist()], dtype=np.str_)
            if lab.dtype.itemsize == 0:
                lab = lab.astype("<U1")
        t.setflags(write=False)
        v.setflags(write=False)
        if lab is not None:
            lab.setflags(write=False)
        return cls(time=t, values=v, names=tuple(names), labels=lab, meta=meta or RecordingMeta())

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return int(self.time.size)

    @property
    def n_signals(self) -> int:
        return len(self.names)

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self) > 1 else 0.0

    @property
    def measured_rate(self) -> float:
        """Samples per second from the median time step (robust to gaps)."""
        if len(self) < 2:
            return float("nan")
        return float(1.0 / np.median(np.diff(self.time)))

    @property
    def rate(self) -> float:
        """The nominal rate when known, else the measured one."""
        return self.meta.rate_hz if self.meta.rate_hz else self.measured_rate

    @property
    def is_labelled(self) -> bool:
        return self.labels is not None and bool(np.any(self.labels != UNLABELLED))

    def signal(self, name: str) -> NDArray[np.float64]:
        """One signal by name."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise RecordingError(f"recording has no signal {name!r}") from None

    def index_of(self, names: Iterable[str]) -> NDArray[np.intp]:
        """Column indices of ``names``; a one-line error lists the ones missing."""
        lookup = {n: i for i, n in enumerate(self.names)}
        wanted = list(names)
        missing = [n for n in wanted if n not in lookup]
        if missing:
            more = f" (+{len(missing) - 3} more)" if len(missing) > 3 else ""
            raise RecordingError(f"recording lacks signals {', '.join(missing[:3])}{more}")
        return np.array([lookup[n] for n in wanted], dtype=np.intp)

    def select(self, names: Iterable[str]) -> Recording:
        """A recording with only ``names``, in that order."""
        wanted = list(names)
        idx = self.index_of(wanted)
        return replace(self, values=self.values[:, idx], names=tuple(wanted))

    def slice(self, start: int, stop: int) -> Recording:
        """Samples ``start:stop`` as a new recording."""
        return replace(
            self,
            time=self.time[start:stop],
            values=self.values[start:stop],
            labels=None if self.labels is None else self.labels[start:stop],
        )

    def with_labels(self, labels: ArrayLike | None) -> Recording:
        return Recording.from_arrays(self.time, values=self.values, names=self.names, labels=labels, meta=self.meta)

    def with_meta(self, **changes: Any) -> Recording:
        return replace(self, meta=replace(self.meta, **changes))

    # ------------------------------------------------------------------ gaps
    def gaps(self, max_periods: float = 2.0) -> NDArray[np.intp]:
        """Sample indices ``i`` where ``time[i] - time[i-1]`` exceeds ``max_periods`` nominal periods."""
        if len(self) < 2:
            return np.empty(0, dtype=np.intp)
        period = 1.0 / self.rate
        return np.flatnonzero(np.diff(self.time) > max_periods * period).astype(np.intp) + 1

    def segments(self, max_periods: float = 2.0) -> Iterator[tuple[int, int]]:
        """``(start, stop)`` index ranges of the gap-free stretches; no window may span two of them."""
        bounds = [0, *self.gaps(max_periods).tolist(), len(self)]
        yield from itertools.pairwise(bounds)

    def terrains(self) -> list[str]:
        """The distinct terrain labels present, sorted (unlabelled excluded)."""
        if self.labels is None:
            return []
        return sorted(set(self.labels.tolist()) - {UNLABELLED})
