"""Label files (CSV or YAML intervals) and labelling recordings from them, in either clock."""

from __future__ import annotations

import csv
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from proprioterrain.errors import InputError, first_line
from proprioterrain.signals import Recording

__all__ = ["Clock", "Interval", "Labels", "label_recordings", "read_labels"]


@dataclass(frozen=True)
class Interval:
    """``[start, end)`` in seconds, labelled ``terrain``."""

    start: float
    end: float
    terrain: str


Clock = Literal["relative", "absolute"]


@dataclass(frozen=True)
class Labels:
    """Labelled intervals from a CSV or YAML file; ``clock`` says whether times count from each recording's
    start (``relative``) or are absolute bag time (``absolute``); ``None`` = detect."""

    path: Path
    intervals: tuple[Interval, ...]
    clock: Clock | None = None


def _clock(path: Path, value: Any) -> Clock | None:
    if value is None or value == "":
        return None
    text = str(value).strip().lower()
    aliases: dict[str, Clock] = {"relative": "relative", "start": "relative", "absolute": "absolute", "bag": "absolute"}
    if text not in aliases:
        raise InputError(f"{path}: clock must be 'relative' (seconds from the start) or 'absolute', got {value!r}")
    return aliases[text]


def read_labels(path: str | os.PathLike[str]) -> Labels:
    """Read an intervals file.

    CSV: a header with ``start,end,terrain`` and optionally ``clock`` (``relative``/``absolute``, the same on every
    row); ``#`` lines are comments. YAML: a list of ``{start, end, terrain}`` mappings, or a mapping with
    ``intervals:`` (that list) and optionally ``clock:``. Intervals must not overlap; one-line
    :class:`InputError` otherwise.
    """
    src = Path(path)
    if not src.is_file():
        raise InputError(f"{src}: no such labels file")
    suffix = src.suffix.lower()
    try:
        text = src.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{src}: unreadable labels file ({first_line(err)})") from err
    clock: Clock | None = None
    rows: list[Mapping[str, Any]]
    if suffix == ".csv":
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        reader = csv.DictReader(lines, skipinitialspace=True)
        fields = [f.strip().lower() for f in reader.fieldnames or []]
        missing = {"start", "end", "terrain"} - set(fields)
        if missing:
            raise InputError(
                f"{src}: labels CSV needs columns start,end,terrain (missing {', '.join(sorted(missing))})"
            )
        rows = [{(k or "").strip().lower(): v for k, v in row.items()} for row in reader]
        clocks = {_clock(src, r.get("clock")) for r in rows} if "clock" in fields else {None}
        if len(clocks) > 1:
            raise InputError(f"{src}: rows disagree on the clock column")
        clock = clocks.pop() if clocks else None
    elif suffix in (".yaml", ".yml"):
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise InputError(f"{src}: not valid YAML ({first_line(err)})") from err
        if isinstance(data, Mapping):
            clock = _clock(src, data.get("clock"))
            data = data.get("intervals")
        if not isinstance(data, list) or not all(isinstance(r, Mapping) for r in data):
            raise InputError(f"{src}: labels YAML must be a list of {{start, end, terrain}} or have 'intervals:'")
        rows = data
    else:
        raise InputError(f"{src}: unknown labels format {src.suffix or '(no suffix)'!r} (use .csv, .yaml or .yml)")
    intervals = []
    for k, row in enumerate(rows, start=1):
        try:
            start, end = float(row["start"]), float(row["end"])
            terrain = str(row["terrain"]).strip()
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"{src}: interval {k} needs numeric start, end and a terrain") from err
        if not (math.isfinite(start) and math.isfinite(end)) or end <= start:
            raise InputError(f"{src}: interval {k} ({start:g}..{end:g} s) must have start < end")
        if not terrain or terrain == "None":
            raise InputError(f"{src}: interval {k} has no terrain name")
        intervals.append(Interval(start, end, terrain))
    if not intervals:
        raise InputError(f"{src}: labels file holds no intervals")
    intervals.sort(key=lambda iv: iv.start)
    for a, b in itertools.pairwise(intervals):
        if b.start < a.end:
            raise InputError(
                f"{src}: intervals overlap ({a.terrain} {a.start:g}..{a.end:g} s "
                f"and {b.terrain} {b.start:g}..{b.end:g} s)"
            )
    return Labels(src, tuple(intervals), clock)


def _fits(iv: Interval, lo: float, hi: float, slack: float) -> bool:
    return iv.start >= lo - slack and iv.end <= hi + slack


def label_recordings(recs: Sequence[Recording], labels: Labels) -> list[Recording]:
    """Label each recording from ``labels``; samples outside every interval stay unlabelled.

    Every interval must lie within one of the recordings (one period of slack at either end), in the labels'
    clock; when the file does not say which clock, the one under which all intervals fit is used (an error if
    both fit and differ, or neither does).
    """
    if not recs:
        return []
    spans = [(r.time[0], r.time[-1], 1.0 / r.rate) for r in recs]

    def all_fit(clock: Clock) -> Interval | None:
        for iv in labels.intervals:
            ok = any(_fits(iv, 0.0, hi - lo, p) if clock == "relative" else _fits(iv, lo, hi, p) for lo, hi, p in spans)
            if not ok:
                return iv
        return None

    def span(clock: Clock) -> str:
        parts = [f"0..{hi - lo:.3f}" if clock == "relative" else f"{lo:.3f}..{hi:.3f}" for lo, hi, _ in spans]
        where = "s from the start" if clock == "relative" else "s absolute bag time"
        return f"{', '.join(parts)} {where}"

    def out_of_range(bad: Interval, clocks: Sequence[Clock]) -> InputError:
        spans_text = " or ".join(span(c) for c in clocks)
        return InputError(
            f"{labels.path}: interval {bad.terrain} {bad.start:g}..{bad.end:g} s is out of range "
            f"(recording spans {spans_text})"
        )

    clock = labels.clock
    if clock is None:
        rel_bad, abs_bad = all_fit("relative"), all_fit("absolute")
        if rel_bad is None and abs_bad is None and any(lo != 0.0 for lo, _, _ in spans):
            raise InputError(
                f"{labels.path}: interval times fit both seconds-from-start and absolute bag time; "
                "say which with a clock column/key (relative or absolute)"
            )
        if rel_bad is not None and abs_bad is not None:
            raise out_of_range(rel_bad, ("relative", "absolute"))
        clock = "relative" if rel_bad is None else "absolute"
    bad = all_fit(clock)
    if bad is not None:
        raise out_of_range(bad, (clock,))
    out = []
    for rec in recs:
        t = rec.time - rec.time[0] if clock == "relative" else rec.time
        lab = np.full(len(rec), "", dtype=object)
        for iv in labels.intervals:
            lab[(t >= iv.start) & (t < iv.end)] = iv.terrain
        out.append(rec.with_labels(lab).with_meta(extra={**rec.meta.extra, "labels": str(labels.path), "clock": clock}))
    return out
