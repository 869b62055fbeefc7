"""Many inputs at once: expand folders, read each bag or log, label, write one Parquet per input; describe."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from proprioterrain.errors import InputError
from proprioterrain.signals import Recording
from proprioterrain.spot.ingest.bag import BAG_SUFFIXES, read_bag
from proprioterrain.spot.ingest.bddf import read_bddf
from proprioterrain.spot.ingest.labels import label_recordings, read_labels

__all__ = ["INPUT_SUFFIXES", "describe", "expand_inputs", "ingest", "output_name", "plan_ingest", "read_input"]

INPUT_SUFFIXES = (*BAG_SUFFIXES, ".bddf")


def expand_inputs(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Inputs as given; folders that are not ROS 2 bags expanded (recursively, sorted) to the bags and logs
    inside (bag files and ROS 2 bag folders)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if p.is_file() or (p / "metadata.yaml").is_file():
            out.append(p)
            continue
        found: list[Path] = []
        bag_dirs = sorted(d.parent for d in p.rglob("metadata.yaml"))
        found.extend(bag_dirs)
        for f in sorted(p.rglob("*")):
            known = f.suffix in INPUT_SUFFIXES or f.name.endswith(".bag.active")
            if f.is_file() and known and not any(d in f.parents for d in bag_dirs):
                found.append(f)
        if not found:
            raise InputError(f"{p}: folder holds no bags or .bddf logs")
        out.extend(sorted(found))
    return out


def read_input(
    path: str | os.PathLike[str],
    *,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    speed: float | None = None,
    progress: bool = False,
    strict: bool = False,
) -> Recording:
    """:func:`read_bddf` for ``.bddf`` logs, :func:`read_bag` for everything else."""
    src = Path(path)
    if src.suffix == ".bddf":
        return read_bddf(src, speed=speed, progress=progress)
    return read_bag(src, topics=topics, joint_prefix=joint_prefix, speed=speed, progress=progress, strict=strict)


def output_name(path: Path) -> str:
    """``run.bag`` → ``run.parquet``; a ROS 2 bag folder ``run/`` → ``run.parquet``."""
    name = path.name.removesuffix(".active")
    return (name if path.is_dir() else Path(name).stem) + ".parquet"


def plan_ingest(
    paths: Iterable[str | os.PathLike[str]],
    *,
    terrain: str | None = None,
    labels: str | os.PathLike[str] | None = None,
    speed: float | None = None,
) -> list[Path]:
    """Check the options and expand the inputs; refuse two inputs that would write the same output."""
    if terrain is not None and labels is not None:
        raise InputError("give either a terrain for the whole file or a labels file, not both")
    if terrain is not None and not terrain.strip():
        raise InputError("terrain name is empty")
    if speed is not None and not math.isfinite(speed):
        raise InputError(f"speed must be a finite number of m/s, got {speed}")
    inputs = expand_inputs(paths)
    if not inputs:
        raise InputError("no inputs given")
    targets: dict[str, Path] = {}
    for p in inputs:
        name = output_name(p)
        if name in targets:
            raise InputError(f"{p}: output {name} would overwrite the one from {targets[name]}; rename one input")
        targets[name] = p
    return inputs


def ingest(
    paths: Iterable[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    terrain: str | None = None,
    labels: str | os.PathLike[str] | None = None,
    speed: float | None = None,
    topics: Mapping[str, str] | None = None,
    joint_prefix: str | None = None,
    progress: bool = False,
    report: Callable[[Path, Recording, Path], None] | None = None,
    strict: bool = False,
) -> list[tuple[Path, Recording]]:
    """Read every input, label it, and write one Parquet per input into ``out_dir``.

    Everything is read and checked before anything is written, so a bad input leaves no output at all; each
    file is written atomically. ``strict`` refuses crashed recordings instead of recovering them. Returns
    ``(output path, recording)`` pairs.
    """
    from proprioterrain.io import write_recording

    inputs = plan_ingest(paths, terrain=terrain, labels=labels, speed=speed)
    label_set = read_labels(labels) if labels is not None else None
    out = Path(out_dir)
    recs = [
        read_input(p, topics=topics, joint_prefix=joint_prefix, speed=speed, progress=progress, strict=strict)
        for p in inputs
    ]
    if terrain is not None:
        recs = [r.with_labels(np.full(len(r), terrain.strip(), dtype=object)) for r in recs]
    elif label_set is not None:
        recs = label_recordings(recs, label_set)
    results = []
    for p, rec in zip(inputs, recs, strict=True):
        target = write_recording(rec, out / output_name(p))
        if report is not None:
            report(p, rec, target)
        results.append((target, rec))
    return results


def describe(rec: Recording, max_gaps: int = 5) -> str:
    """One line about an ingested recording: size, measured rate, gaps, missing groups, dropped samples."""
    extra = rec.meta.extra
    parts = [f"{len(rec)} samples, {rec.duration:.1f} s, {rec.measured_rate:.2f} Hz measured, {rec.n_signals} signals"]
    gaps = extra.get("gaps", [])
    if gaps:
        listed = ", ".join(f"at {g['after']:.2f} s ({g['seconds']:.2f} s)" for g in gaps[:max_gaps])
        more = f" +{len(gaps) - max_gaps} more" if len(gaps) > max_gaps else ""
        parts.append(f"{len(gaps)} gap(s) > 2 periods: {listed}{more}")
    else:
        parts.append("no gaps")
    dropped = {k: v for k, v in (extra.get("dropped_unmatched") or {}).items() if v}
    if dropped:
        parts.append("samples dropped (no matching message): " + ", ".join(f"{k} {v}" for k, v in dropped.items()))
    if extra.get("duplicate_stamps_dropped"):
        parts.append(f"{extra['duplicate_stamps_dropped']} duplicate stamps dropped")
    if extra.get("recovered"):
        parts.append(extra["recovered"])
    if extra.get("missing"):
        parts.append("absent: " + ", ".join(extra["missing"]))
    if extra.get("vel_body_skipped"):
        parts.append(f"no body.vel_body ({extra['vel_body_skipped']})")
    if rec.labels is not None:
        parts.append(
            "labels: " + (", ".join(rec.terrains()) or "none") + f" ({int((rec.labels == '').sum())} unlabelled)"
        )
    return "; ".join(parts)
