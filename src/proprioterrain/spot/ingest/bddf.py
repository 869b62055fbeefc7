"""Boston Dynamics SDK ``RobotState`` logs (``.bddf``, needs the optional ``bosdyn`` extra) → a recording."""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from proprioterrain._geometry import quat_inverse, quat_mul, quat_rotate
from proprioterrain.errors import InputError, first_line
from proprioterrain.schema import AXES, DOFS, JOINT_QUANTITIES, LEGS, POSE_FRAMES, TERRAIN_FIELDS, TERRAIN_VECTORS
from proprioterrain.signals import Recording
from proprioterrain.spot.ingest.assemble import add_body_velocity, check_exists, finish
from proprioterrain.spot.ingest.decode import Columns

__all__ = ["read_bddf"]

_ROBOT_STATE_TYPES = ("bosdyn.api.RobotState", "bosdyn.api.RobotStateResponse")

Pose = tuple[NDArray[np.float64], NDArray[np.float64]]  # (position, quaternion x y z w): parent_tform_child


def _compose(a: Pose, b: Pose) -> Pose:
    return a[0] + quat_rotate(a[1], b[0]), quat_mul(a[1], b[1])


def _inverse(a: Pose) -> Pose:
    q = quat_inverse(a[1])
    return -quat_rotate(q, a[0]), q


def _frame_tform(snapshot: Any, a: str, b: str) -> Pose | None:
    """``a_tform_b`` from a bosdyn ``FrameTreeSnapshot``, or ``None`` when either frame is absent."""
    edges = snapshot.child_to_parent_edge_map

    def root_tform(frame: str) -> Pose | None:
        pose: Pose = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
        seen = set()
        while frame in edges and edges[frame].parent_frame_name and frame not in seen:
            seen.add(frame)
            e = edges[frame]
            p, r = e.parent_tform_child.position, e.parent_tform_child.rotation
            pose = _compose((np.array([p.x, p.y, p.z]), np.array([r.x, r.y, r.z, r.w])), pose)
            frame = e.parent_frame_name
        if frame not in edges:
            return None
        return pose

    ra, rb = root_tform(a), root_tform(b)
    if ra is None or rb is None:
        return None
    return _compose(_inverse(ra), rb)


def read_bddf(path: str | os.PathLike[str], *, speed: float | None = None, progress: bool = False) -> Recording:
    """Read the ``RobotState`` series of a Boston Dynamics SDK ``.bddf`` log into an unlabelled recording.

    All 144 signals are available: joints with acceleration, feet with the terrain block when the robot sent
    it, odom and vision poses (from the transforms snapshot) and velocities; ``body.vel_body.*`` is the odom
    velocity rotated into the body frame. The clock is ``kinematic_state.acquisition_timestamp``.
    """
    src = Path(path)
    check_exists(src)
    try:
        from bosdyn.api import robot_state_pb2
        from bosdyn.bddf import DataError, DataReader, ProtobufReader
        from google.protobuf.message import DecodeError
    except ImportError as err:
        raise InputError(f"{src}: reading .bddf logs needs bosdyn-core (pip install 'proprioterrain[bosdyn]')") from err
    try:
        with src.open("rb") as fh:
            data = DataReader(fh)
            reader = ProtobufReader(data)
            series = [
                (name, desc)
                for name, desc in reader.channel_name_to_series_descriptor.items()
                if desc.message_type.type_name in _ROBOT_STATE_TYPES
            ]
            if not series:
                raise InputError(f"{src}: log holds no bosdyn.api.RobotState series")
            name, desc = series[0]
            index = reader.series_index(name)
            is_response = desc.message_type.type_name.endswith("Response")
            cls = robot_state_pb2.RobotStateResponse if is_response else robot_state_pb2.RobotState
            states = []
            stamps = []
            from proprioterrain.progress import track

            count = data.num_data_blocks(index)
            for i in track(range(count), f"reading {src.name}", enabled=progress):
                _, ts, msg = reader.get_message(index, cls, i)
                states.append(msg.robot_state if is_response else msg)
                stamps.append(ts)
    except InputError:
        raise
    except (DataError, DecodeError, EOFError, OSError, struct.error, KeyError, IndexError, ValueError) as err:
        # bosdyn's ParseError/ChecksumError/DataFormatError (DataError), protobuf's DecodeError, and EOFError,
        # struct.error or index errors from a truncated or damaged file
        raise InputError(f"{src}: not a readable .bddf log ({first_line(err)})") from err
    if not states:
        raise InputError(f"{src}: RobotState series {name!r} is empty")
    time, columns, extra = _robot_states(src, states, stamps)
    order = np.argsort(time, kind="stable")
    keep = np.ones(order.size, dtype=bool)
    keep[1:] = np.diff(time[order]) > 0
    rows = order[keep]
    extra["duplicate_stamps_dropped"] = int((~keep).sum())
    extra["series"] = name
    return finish(
        src, time[rows], {k: v[rows] for k, v in columns.items()}, extra, speed=speed, source_kind="bosdyn bddf"
    )


def _robot_states(
    src: Path, states: Sequence[Any], stamps: Sequence[int]
) -> tuple[NDArray[np.float64], Columns, dict[str, Any]]:
    n = len(states)
    time = np.empty(n)
    cols: dict[str, NDArray[np.float64]] = {}
    present: dict[str, NDArray[np.bool_]] = {}

    def put(name: str, i: int, value: float) -> None:
        if name not in cols:
            cols[name] = np.zeros(n)
            present[name] = np.zeros(n, dtype=bool)
        cols[name][i] = value
        present[name][i] = True

    sdk_legs = {f"{leg}.{dof}": f"{leg}_{dof}" for leg in LEGS for dof in DOFS}
    for i, state in enumerate(states):
        ks = state.kinematic_state
        acq = ks.acquisition_timestamp
        time[i] = acq.seconds + acq.nanos * 1e-9 if ks.HasField("acquisition_timestamp") else stamps[i] / 1e9
        for js in ks.joint_states:
            ours = sdk_legs.get(js.name)
            if ours is None:
                continue  # arm joints
            for q in JOINT_QUANTITIES:
                if js.HasField(q):
                    put(f"joint.{ours}.{q}", i, getattr(js, q).value)
        if state.foot_state and len(state.foot_state) != len(LEGS):
            raise InputError(f"{src}: RobotState {i} has {len(state.foot_state)} feet, expected 4")
        for leg, foot in zip(LEGS, state.foot_state, strict=False):
            if foot.HasField("foot_position_rt_body"):
                p = foot.foot_position_rt_body
                for a in AXES:
                    put(f"foot.{leg}.position_rt_body.{a}", i, getattr(p, a))
            put(f"foot.{leg}.contact", i, float(foot.contact))
            if foot.HasField("terrain"):
                ter = foot.terrain
                for ours, field in TERRAIN_FIELDS.items():
                    if ours in TERRAIN_VECTORS:
                        vec = getattr(ter, field)
                        for a in AXES:
                            put(f"foot.{leg}.{ours}.{a}", i, getattr(vec, a))
                    else:
                        put(f"foot.{leg}.{ours}", i, getattr(ter, field))
        snap = ks.transforms_snapshot
        for frame in POSE_FRAMES:
            pose = _frame_tform(snap, frame, "body")
            if pose is not None:
                for a, v in zip(AXES, pose[0], strict=True):
                    put(f"body.{frame}.position.{a}", i, float(v))
                for a, v in zip("xyzw", pose[1], strict=True):
                    put(f"body.{frame}.orientation.{a}", i, float(v))
            field = f"velocity_of_body_in_{frame}"
            if ks.HasField(field):
                vel = getattr(ks, field)
                for kind in ("linear", "angular"):
                    for a in AXES:
                        put(f"body.vel_{frame}.{kind}.{a}", i, getattr(getattr(vel, kind), a))
    # a group present in only some states cannot be a column: report and leave it out
    partial = sorted(name for name, mask in present.items() if not mask.all())
    columns = {name: v for name, v in cols.items() if present[name].all()}
    extra: dict[str, Any] = {"driver": "bosdyn sdk"}
    if partial:
        extra["partial_signals_dropped"] = partial
    velocities: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    orientation: dict[str, NDArray[np.float64]] = {}
    for frame in POSE_FRAMES:
        lin_names = [f"body.vel_{frame}.linear.{a}" for a in AXES]
        ang_names = [f"body.vel_{frame}.angular.{a}" for a in AXES]
        quat_names = [f"body.{frame}.orientation.{a}" for a in "xyzw"]
        if all(nm in columns for nm in lin_names + ang_names + quat_names):
            velocities[frame] = (
                np.column_stack([columns[nm] for nm in lin_names]),
                np.column_stack([columns[nm] for nm in ang_names]),
            )
            orientation[frame] = np.column_stack([columns[nm] for nm in quat_names])
    add_body_velocity(columns, velocities, orientation, np.ones(n, dtype=bool), extra)
    return time, columns, extra
