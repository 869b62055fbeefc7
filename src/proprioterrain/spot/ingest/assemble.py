"""Decoded streams → columns of the signal scheme: joints by name, feet, odometry, time matching; finishing.

- the clock is the joint-states header stamp. Feet messages carry no stamp: each is given to the joint-states
  message received nearest to it (within half a period: the same driver callback). Odometry and twist are
  matched by their stamps (by receive time if their stamps are on another clock). A sample lacking a message of
  a present stream is dropped and counted;
- ``body.odom.*`` (or ``body.vision.*`` when the odometry frame is ``vision``) is the odometry pose;
  ``body.vel_odom.*`` is the twist topic (else the odometry twist), both odom-frame as the drivers publish them;
  ``body.vel_body.*`` is that velocity rotated into the body frame by the inverse of the odometry orientation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain._geometry import rotate_inverse
from proprioterrain.errors import InputError
from proprioterrain.schema import (
    AXES,
    DRIVER_JOINTS,
    JOINT_STATE_FIELDS,
    LEGS,
    POSE_FRAMES,
    SIGNAL_GROUPS,
    SIGNALS,
    TERRAIN_FIELDS,
    TERRAIN_VECTORS,
)
from proprioterrain.signals import Recording, RecordingError, RecordingMeta
from proprioterrain.spot.ingest.decode import Columns, Stream, gather, stamp_ns

__all__ = ["Assembled", "add_body_velocity", "assemble", "check_exists", "finish"]


def _joint_index(path: Path, names: Sequence[str], prefix: str | None) -> NDArray[np.intp]:
    """Index into ``names`` of each driver leg joint, in driver order; arm joints are ignored."""
    index = []
    missing = []
    for driver_name in DRIVER_JOINTS:
        if prefix is not None:
            hits = [i for i, n in enumerate(names) if n == prefix + driver_name]
        else:
            hits = [i for i, n in enumerate(names) if n == driver_name or n.endswith("/" + driver_name)]
        if len(hits) != 1:
            missing.append(driver_name)
        else:
            index.append(hits[0])
    if missing:
        more = f" (+{len(missing) - 2} more)" if len(missing) > 2 else ""
        pre = f" with prefix {prefix!r}" if prefix else ""
        raise InputError(
            f"{path}: joint_states lack leg joints{pre} {', '.join(missing[:2])}{more} "
            f"(names: {', '.join(names[:4])}...)"
        )
    return np.asarray(index, dtype=np.intp)


def _joints(path: Path, st: Stream, prefix: str | None) -> tuple[NDArray[np.int64], dict[str, Columns | None]]:
    """Stamps and per-quantity ``(n, 12)`` arrays (``None`` when the bag's joint states leave it empty)."""
    n = st.n
    stamps = stamp_ns(st.groups, n)
    fields = JOINT_STATE_FIELDS
    out: dict[str, Columns | None] = {}
    present: dict[str, int] = dict.fromkeys(fields, 0)
    arrays = {q: np.zeros((n, len(DRIVER_JOINTS))) for q in fields}
    for g in st.groups:
        names = list(g.ref.name)
        idx = _joint_index(path, names, prefix)
        for quantity, field in fields.items():
            values = g.values[field]
            if values.shape[1] == 0:
                continue
            if values.shape[1] != len(names):
                raise InputError(
                    f"{path}: joint_states {field} has {values.shape[1]} entries for {len(names)} joint names"
                )
            arrays[quantity][g.rows] = values[:, idx]
            present[quantity] += g.rows.size
    for quantity in fields:
        if present[quantity] == 0:
            out[quantity] = None
        elif present[quantity] != n:
            raise InputError(f"{path}: joint_states {fields[quantity]} is empty in {n - present[quantity]} messages")
        else:
            out[quantity] = {
                f"joint.{ours}.{quantity}": arrays[quantity][:, j] for j, ours in enumerate(DRIVER_JOINTS.values())
            }
    return stamps, out


def _feet(path: Path, st: Stream) -> tuple[Columns, Columns | None]:
    """Position + contact columns, and the terrain block's columns when the bag's FootState has it."""
    n = st.n
    for g in st.groups:
        if len(g.ref.states) != len(LEGS):
            raise InputError(f"{st.topic} in {path}: FootStateArray has {len(g.ref.states)} feet, expected 4")
    has_terrain = all("states.0.terrain.ground_mu_est" in g.values for g in st.groups)
    basic: Columns = {}
    terrain: Columns = {}
    for k, leg in enumerate(LEGS):
        pre = f"states.{k}."
        for axis in AXES:
            basic[f"foot.{leg}.position_rt_body.{axis}"] = gather(st.groups, n, f"{pre}foot_position_rt_body.{axis}")
        basic[f"foot.{leg}.contact"] = gather(st.groups, n, f"{pre}contact")
        if has_terrain:
            for ours, field in TERRAIN_FIELDS.items():
                if ours in TERRAIN_VECTORS:
                    for axis in AXES:
                        terrain[f"foot.{leg}.{ours}.{axis}"] = gather(st.groups, n, f"{pre}terrain.{field}.{axis}")
                else:
                    terrain[f"foot.{leg}.{ours}"] = gather(st.groups, n, f"{pre}terrain.{field}")
    return basic, terrain if has_terrain else None


def _frame_kind(frame_id: str) -> str:
    """``vision`` or ``odom`` from a header frame id (prefixes like ``spot/`` ignored)."""
    return "vision" if frame_id.rsplit("/", 1)[-1] == "vision" else "odom"


def _twist_columns(st: Stream, prefix: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n = st.n
    lin = np.column_stack([gather(st.groups, n, f"{prefix}twist.linear.{a}") for a in AXES])
    ang = np.column_stack([gather(st.groups, n, f"{prefix}twist.angular.{a}") for a in AXES])
    return lin, ang


def _stream_frame(path: Path, st: Stream) -> str:
    kinds = {_frame_kind(str(g.ref.header.frame_id)) for g in st.groups}
    if len(kinds) > 1:
        raise InputError(f"{st.topic} in {path}: messages switch between the odom and vision frames")
    return kinds.pop()


def _match(ref: NDArray[np.int64], query: NDArray[np.int64], tol_ns: float) -> NDArray[np.intp]:
    """For each ``ref`` time, the index of the nearest ``query`` time within ``tol_ns`` (each used once), or -1."""
    out = np.full(ref.size, -1, dtype=np.intp)
    if not ref.size or not query.size:
        return out
    order = np.argsort(ref, kind="stable")
    sref = ref[order]
    pos = np.searchsorted(sref, query)
    lo = np.clip(pos - 1, 0, sref.size - 1)
    hi = np.clip(pos, 0, sref.size - 1)
    d_lo = np.abs(query - sref[lo])
    d_hi = np.abs(query - sref[hi])
    nearest = np.where(d_hi < d_lo, hi, lo)
    dist = np.minimum(d_lo, d_hi)
    ok = dist <= tol_ns
    cand_q = np.flatnonzero(ok)
    # nearest query first, so the first claim of a sample is the best one
    cand_q = cand_q[np.argsort(dist[cand_q], kind="stable")]
    targets = nearest[cand_q]
    _, first = np.unique(targets, return_index=True)
    out[order[targets[first]]] = cand_q[first]
    return out


@dataclass
class Assembled:
    """One bag's streams matched sample by sample: sample times, columns, and what happened on the way."""

    time: NDArray[np.float64]
    columns: Columns
    extra: dict[str, Any]


def _ordered(columns: Columns) -> tuple[list[str], list[str]]:
    """Present names in canonical order, and the groups that are absent."""
    names = [n for n in SIGNALS if n in columns]
    missing = [g for g, members in SIGNAL_GROUPS.items() if not any(m in columns for m in members)]
    return names, missing


def assemble(path: Path, streams: dict[str, Stream], prefix: str | None) -> Assembled:
    """The joint-states samples with the other streams' messages matched to them (see the module docstring)."""
    js = streams["joints"]
    stamps, joints = _joints(path, js, prefix)
    order = np.argsort(stamps, kind="stable")
    keep = np.ones(order.size, dtype=bool)
    keep[1:] = np.diff(stamps[order]) > 0
    extra: dict[str, Any] = {"duplicate_stamps_dropped": int((~keep).sum())}
    rows = order[keep]
    t_ns = stamps[rows]
    rx_ns = js.receive_ns[rows]
    if t_ns.size < 2:
        raise InputError(f"{path}: only {t_ns.size} joint_states sample(s); a recording needs at least 2")
    period_ns = float(np.median(np.diff(t_ns)))
    tol = 0.5 * period_ns
    columns: Columns = {}
    for values in joints.values():
        if values is not None:
            columns.update({k: v[rows] for k, v in values.items()})
    valid = np.ones(rows.size, dtype=bool)
    dropped: dict[str, int] = {}

    def take(name: str, query_stamp: NDArray[np.int64] | None, st: Stream) -> NDArray[np.intp]:
        if query_stamp is not None:
            idx = _match(t_ns, query_stamp, tol)
            if (idx >= 0).mean() < 0.5:
                alt = _match(rx_ns, st.receive_ns, tol)
                if (alt >= 0).sum() > (idx >= 0).sum():
                    extra.setdefault("matched_by_receive_time", []).append(name)
                    idx = alt
        else:
            idx = _match(rx_ns, st.receive_ns, tol)
        dropped[name] = int((idx < 0).sum())
        valid[idx < 0] = False
        return idx

    if "feet" in streams:
        st = streams["feet"]
        basic, terrain = _feet(path, st)
        idx = take("feet", None, st)
        for block in (basic, terrain or {}):
            columns.update({k: v[np.maximum(idx, 0)] for k, v in block.items()})
    vel: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    orientation: dict[str, NDArray[np.float64]] = {}
    if "odometry" in streams:
        st = streams["odometry"]
        frame = _stream_frame(path, st)
        idx = np.maximum(take("odometry", stamp_ns(st.groups, st.n), st), 0)
        for a in AXES:
            columns[f"body.{frame}.position.{a}"] = gather(st.groups, st.n, f"pose.pose.position.{a}")[idx]
        quat = np.column_stack([gather(st.groups, st.n, f"pose.pose.orientation.{a}") for a in "xyzw"])[idx]
        for j, a in enumerate("xyzw"):
            columns[f"body.{frame}.orientation.{a}"] = quat[:, j]
        orientation[frame] = quat
        lin, ang = _twist_columns(st, "twist.")
        vel[frame] = (lin[idx], ang[idx])
    if "twist" in streams:
        st = streams["twist"]
        frame = _stream_frame(path, st)
        idx = np.maximum(take("twist", stamp_ns(st.groups, st.n), st), 0)
        lin, ang = _twist_columns(st, "twist.")
        vel[frame] = (lin[idx], ang[idx])
        extra["velocity_from"] = st.topic
    elif "odometry" in streams:
        extra["velocity_from"] = streams["odometry"].topic
    for frame, (lin, ang) in vel.items():
        for a, j in zip(AXES, range(3), strict=True):
            columns[f"body.vel_{frame}.linear.{a}"] = lin[:, j]
            columns[f"body.vel_{frame}.angular.{a}"] = ang[:, j]
    add_body_velocity(columns, vel, orientation, valid, extra)
    extra["dropped_unmatched"] = dropped
    if not valid.any():
        raise InputError(f"{path}: no joint_states sample has a matching message on every other stream")
    keep_rows = np.flatnonzero(valid)
    return Assembled(
        time=t_ns[keep_rows] / 1e9,
        columns={k: np.asarray(v, dtype=np.float64)[keep_rows] for k, v in columns.items()},
        extra=extra,
    )


def add_body_velocity(
    columns: Columns,
    vel: Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]],
    orientation: Mapping[str, NDArray[np.float64]],
    valid: NDArray[np.bool_],
    extra: dict[str, Any],
) -> None:
    """``body.vel_body.*``: the odom (else vision) velocity rotated by the inverse of that frame's orientation."""
    for frame in POSE_FRAMES:
        if frame in vel and frame in orientation:
            quat = orientation[frame]
            norm = np.linalg.norm(quat, axis=1)
            if np.any(norm[valid] < 1e-6):
                extra["vel_body_skipped"] = f"{frame} orientation is not a unit quaternion"
                return
            quat = np.where(norm[:, None] < 1e-6, [[0.0, 0.0, 0.0, 1.0]], quat)
            lin = rotate_inverse(quat, vel[frame][0])
            ang = rotate_inverse(quat, vel[frame][1])
            for j, a in enumerate(AXES):
                columns[f"body.vel_body.linear.{a}"] = lin[:, j]
                columns[f"body.vel_body.angular.{a}"] = ang[:, j]
            return


def finish(
    path: Path,
    time: NDArray[np.float64],
    columns: Columns,
    extra: dict[str, Any],
    *,
    speed: float | None,
    source_kind: str,
) -> Recording:
    """The recording of ``columns`` in canonical order; its measured rate, gaps and absent groups go in the meta."""
    names, missing = _ordered(columns)
    if time.size < 2:
        raise InputError(f"{path}: only {time.size} usable sample(s); a recording needs at least 2")
    meta = RecordingMeta(robot="spot", source=str(path), speed=speed)
    try:
        rec = Recording.from_arrays(time, values=np.column_stack([columns[n] for n in names]), names=names, meta=meta)
    except RecordingError as err:
        raise InputError(f"{path}: {err}") from err
    rate = rec.measured_rate
    steps = np.diff(rec.time)
    start = float(rec.time[0])
    gaps = [
        {"after": float(rec.time[i - 1]) - start, "seconds": float(steps[i - 1]), "at_time": float(rec.time[i - 1])}
        for i in rec.gaps().tolist()
    ]
    extra = {"format": source_kind, **extra, "missing": missing, "gaps": gaps, "measured_rate_hz": rate}
    return rec.with_meta(rate_hz=rate, extra=extra)


def check_exists(src: Path) -> None:
    """Refuse, with one line, a source that is missing, empty, or a folder that is not a ROS 2 bag."""
    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    if src.is_file() and src.stat().st_size == 0:
        raise InputError(f"{src}: file is empty")
    if src.is_dir() and not (src / "metadata.yaml").is_file():
        raise InputError(f"{src}: folder is not a ROS 2 bag (no metadata.yaml)")
