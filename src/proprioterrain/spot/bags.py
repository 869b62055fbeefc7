"""Write a :class:`~proprioterrain.signals.Recording` as the bag a real Spot driver would have recorded.

Used by the simulator (so its runs can be replayed and ingested like real ones) and by tests. The topics and
message types are the driver's (see the Spot interface notes):

========================  ==========================  ==========================================
ROS 1 ``spot_ros``        ROS 2 ``spot_ros2``         type
========================  ==========================  ==========================================
``/joint_states``         ``/<ns>/joint_states``      ``sensor_msgs/JointState`` (effort = load)
``/spot/status/feet``     ``/<ns>/status/feet``       ``spot_msgs/FootStateArray`` (FL FR HL HR)
``/spot/odometry``        ``/<ns>/odometry``          ``nav_msgs/Odometry`` (odom frame)
``/spot/odometry/twist``  ``/<ns>/odometry/twist``    ``geometry_msgs/TwistWithCovarianceStamped``
========================  ==========================  ==========================================

The format follows the path: ``.bag`` → ROS 1; ``.mcap`` → a bare ROS 2 MCAP file; ``.db3`` → a bare ROS 2
sqlite3 file; anything else → a ROS 2 bag folder (sqlite3 unless ``storage="mcap"``).

What is written, per sample of the recording (header stamp = sample time; bag receive time = sample time, the
feet 1 µs, the odometry 2 µs and the twist 3 µs after the joint states of the same sample, as one driver
callback publishes them):

- joint states: the 12 leg joints by their driver names (``front_left_hip_x`` ...), optionally prefixed
  (``joint_prefix``, ROS 2), from ``joint.<leg>_<dof>.{position,velocity,load}``; acceleration is not
  published by the drivers and is dropped;
- feet: ``foot.<leg>.position_rt_body.*`` and ``foot.<leg>.contact`` (rounded to the ``uint8`` contact enum),
  plus for ``footstate_layout="terrain"`` (ROS 1 only) the terrain block (``ground_mu_est``, slip distance and
  velocity, contact normal, penetration mean/std; ``frame_name`` = ``odom``; the float32 fields are rounded);
- odometry: pose from ``body.odom.position.*``/``body.odom.orientation.*``, twist from ``body.vel_odom.*``
  (odom frame, like the driver); the twist topic carries ``body.vel_odom.*`` too.

Signals the recording lacks are not written: their message fields stay zero (a missing orientation is the
all-zero quaternion). ``body.vision.*``, ``body.vel_vision.*`` and ``body.vel_body.*`` are never written (the
reader derives ``body.vel_body.*`` from the odometry). Covariances are zero.

The output appears atomically: it is written under a temporary name beside the target and renamed when
complete. An existing file is replaced; an existing folder is refused.
"""

from __future__ import annotations

import os
import sqlite3
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys.store import Typestore

from proprioterrain.errors import InputError
from proprioterrain.io import atomic_path
from proprioterrain.schema import (
    AXES,
    DRIVER_JOINTS,
    LEGS,
    MSGTYPES,
    ROS1_TOPICS,
    ROS2_TOPICS,
    TERRAIN_FIELDS,
    TERRAIN_SIGNALS,
    TERRAIN_VECTORS,
)
from proprioterrain.signals import Recording
from proprioterrain.spot.msgs import FootStateLayout, typestore_for

__all__ = ["bag_format", "driver_messages", "write_spot_bag"]

Driver = Literal["ros1", "ros2"]
Storage = Literal["sqlite3", "mcap"]

_RECEIVE_OFFSET_NS = {"joints": 0, "feet": 1000, "odometry": 2000, "twist": 3000}


def bag_format(path: Path, storage: Storage | None = None) -> tuple[Driver, Storage | None, bool]:
    """``(driver, storage, bare_file)`` implied by a bag path's suffix (and an explicit ``storage``)."""
    suffix = path.suffix.lower()
    if suffix == ".bag":
        if storage is not None:
            raise InputError(f"{path}: a .bag is a ROS 1 bag; storage={storage!r} applies to ROS 2 only")
        return "ros1", None, True
    if suffix == ".mcap":
        if storage not in (None, "mcap"):
            raise InputError(f"{path}: a .mcap file cannot use storage={storage!r}")
        return "ros2", "mcap", True
    if suffix == ".db3":
        if storage not in (None, "sqlite3"):
            raise InputError(f"{path}: a .db3 file cannot use storage={storage!r}")
        return "ros2", "sqlite3", True
    return "ros2", storage or "sqlite3", False


class _Columns:
    """Recording columns by name, zeros for those it lacks."""

    def __init__(self, rec: Recording) -> None:
        self._index = {name: i for i, name in enumerate(rec.names)}
        self._values = rec.values
        self._zeros = np.zeros(len(rec))

    def __call__(self, name: str) -> NDArray[np.float64]:
        i = self._index.get(name)
        return self._zeros if i is None else self._values[:, i]

    def block(self, names: list[str]) -> NDArray[np.float64]:
        return np.column_stack([self(n) for n in names])


def _stamp_ns(time: NDArray[np.float64], offset: float, path: Path) -> NDArray[np.int64]:
    ns = np.rint((np.asarray(time, dtype=np.float64) + offset) * 1e9)
    if ns[0] < 0:
        raise InputError(
            f"{path}: samples start at {time[0] + offset:g} s but bag time cannot be negative (use time_offset)"
        )
    if ns[-1] > 2**63 - 1 - 10_000:
        raise InputError(f"{path}: sample times beyond what bag time can hold")
    return ns.astype(np.int64)


def _messages(
    rec: Recording, store: Typestore, *, ros1: bool, terrain: bool, joint_prefix: str
) -> dict[str, Callable[[int, int], Any]]:
    """Per stream, a function (sample index, stamp ns) → message object."""
    T = store.types
    col = _Columns(rec)
    joint_names = [joint_prefix + name for name in DRIVER_JOINTS]
    ours = list(DRIVER_JOINTS.values())
    pos = col.block([f"joint.{j}.position" for j in ours])
    vel = col.block([f"joint.{j}.velocity" for j in ours])
    eff = col.block([f"joint.{j}.load" for j in ours])

    def foot_block(field: str) -> NDArray[np.float64]:
        return col.block([f"foot.{leg}.{field}" for leg in LEGS])

    foot_xyz = {axis: foot_block(f"position_rt_body.{axis}") for axis in "xyz"}
    contact = np.clip(np.rint(foot_block("contact")), 0, 255).astype(np.uint8)
    terr = {name: foot_block(name) for name in TERRAIN_SIGNALS}
    odom_p = col.block([f"body.odom.position.{a}" for a in "xyz"])
    odom_q = col.block([f"body.odom.orientation.{a}" for a in "xyzw"])
    lin = col.block([f"body.vel_odom.linear.{a}" for a in "xyz"])
    ang = col.block([f"body.vel_odom.angular.{a}" for a in "xyz"])

    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    Point, Vector3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Vector3"]
    Quaternion, Pose, Twist = (
        T["geometry_msgs/msg/Quaternion"],
        T["geometry_msgs/msg/Pose"],
        T["geometry_msgs/msg/Twist"],
    )
    PoseCov, TwistCov = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
    seq = {"joints": 0, "odometry": 0, "twist": 0}

    def header(stream: str, ns: int, frame: str) -> Any:
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if ros1:
            seq[stream] += 1
            return Header(seq=seq[stream], stamp=stamp, frame_id=frame)
        return Header(stamp=stamp, frame_id=frame)

    def joints(i: int, ns: int) -> Any:
        return T[MSGTYPES["joints"]](
            header=header("joints", ns, ""),
            name=joint_names,
            position=pos[i].copy(),
            velocity=vel[i].copy(),
            effort=eff[i].copy(),
        )

    def vec(block: str, i: int, k: int) -> Any:
        return Vector3(**{a: terr[f"{block}.{a}"][i, k] for a in AXES})

    def terrain_state(i: int, k: int) -> Any:
        fields = {
            theirs: vec(ours, i, k) if ours in TERRAIN_VECTORS else float(terr[ours][i, k])
            for ours, theirs in TERRAIN_FIELDS.items()
        }
        return T["spot_msgs/msg/TerrainState"](frame_name="odom", **fields)

    def foot(i: int, k: int) -> Any:
        fields: dict[str, Any] = {
            "foot_position_rt_body": Point(x=foot_xyz["x"][i, k], y=foot_xyz["y"][i, k], z=foot_xyz["z"][i, k]),
            "contact": int(contact[i, k]),
        }
        if terrain:
            fields["terrain"] = terrain_state(i, k)
        return T["spot_msgs/msg/FootState"](**fields)

    def feet(i: int, ns: int) -> Any:
        return T[MSGTYPES["feet"]](states=[foot(i, k) for k in range(len(LEGS))])

    def twist(i: int) -> Any:
        return TwistCov(
            twist=Twist(
                linear=Vector3(x=lin[i, 0], y=lin[i, 1], z=lin[i, 2]),
                angular=Vector3(x=ang[i, 0], y=ang[i, 1], z=ang[i, 2]),
            ),
            covariance=np.zeros(36),
        )

    def odometry(i: int, ns: int) -> Any:
        pose = Pose(
            position=Point(x=odom_p[i, 0], y=odom_p[i, 1], z=odom_p[i, 2]),
            orientation=Quaternion(x=odom_q[i, 0], y=odom_q[i, 1], z=odom_q[i, 2], w=odom_q[i, 3]),
        )
        return T[MSGTYPES["odometry"]](
            header=header("odometry", ns, "odom"),
            child_frame_id="body",
            pose=PoseCov(pose=pose, covariance=np.zeros(36)),
            twist=twist(i),
        )

    def twist_stamped(i: int, ns: int) -> Any:
        return T[MSGTYPES["twist"]](header=header("twist", ns, "odom"), twist=twist(i))

    return {"joints": joints, "feet": feet, "odometry": odometry, "twist": twist_stamped}


def _topics(driver: Driver, namespace: str) -> dict[str, str]:
    if driver == "ros1":
        return dict(ROS1_TOPICS)
    ns = namespace.strip("/")
    return {key: f"/{ns}/{rel}" if ns else f"/{rel}" for key, rel in ROS2_TOPICS.items()}


def driver_messages(
    rec: Recording,
    store: Typestore,
    *,
    driver: Driver = "ros2",
    namespace: str = "spot",
    terrain: bool = False,
    joint_prefix: str = "",
    time_offset: float = 0.0,
    source: Path | None = None,
) -> tuple[dict[str, tuple[str, str]], Iterator[tuple[int, str, bytes | memoryview]]]:
    """The driver's messages for ``rec``: ``{stream: (topic, msgtype)}`` and, in time order, ``(receive time ns,
    stream, serialized message)`` (ROS 1 or CDR bytes), timed as the module doc says."""
    ros1 = driver == "ros1"
    stamps = _stamp_ns(rec.time, time_offset, source or Path(rec.meta.source or "recording"))
    make = _messages(rec, store, ros1=ros1, terrain=terrain, joint_prefix=joint_prefix)
    topics = _topics(driver, namespace)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr

    def stream() -> Iterator[tuple[int, str, bytes | memoryview]]:
        for i, ns in enumerate(stamps.tolist()):
            for key, msgtype in MSGTYPES.items():
                yield ns + _RECEIVE_OFFSET_NS[key], key, serialize(make[key](i, ns), msgtype)

    return {key: (topics[key], MSGTYPES[key]) for key in MSGTYPES}, stream()


def _to_humble_sqlite(db: Path) -> None:
    """Rewrite a rosbags-written ``.db3`` into the Humble schema (version 3): no embedded definitions."""
    con = sqlite3.connect(db)
    try:
        con.executescript(
            """
            DROP TABLE message_definitions;
            ALTER TABLE topics DROP COLUMN type_description_hash;
            UPDATE schema SET schema_version = 3, ros_distro = 'humble';
            """
        )
        con.commit()
    finally:
        con.close()


def _to_humble_metadata(meta: Path) -> None:
    data = yaml.safe_load(meta.read_text())
    info = data["rosbag2_bagfile_information"]
    info["version"] = 5
    for key in ("custom_data", "ros_distro"):
        info.pop(key, None)
    for topic in info.get("topics_with_message_count", []):
        topic["topic_metadata"].pop("type_description_hash", None)
    meta.write_text(yaml.safe_dump(data, sort_keys=False))


def write_spot_bag(
    rec: Recording,
    path: str | os.PathLike[str],
    *,
    driver: Driver | None = None,
    namespace: str = "spot",
    footstate_layout: Literal["terrain", "legacy"] = "terrain",
    joint_prefix: str = "",
    storage: Storage | None = None,
    embed_definitions: bool = True,
    compression: Literal["none", "bz2", "lz4"] = "none",
    time_offset: float = 0.0,
) -> Path:
    """Write ``rec`` as a Spot driver bag at ``path`` (format from the suffix, see the module doc); return it.

    ``driver`` defaults to what the suffix implies and must agree with it. ``namespace`` and ``joint_prefix``
    apply to ROS 2 (``joint_prefix="spot/"`` gives ``spot/front_left_hip_x``); ``footstate_layout`` to ROS 1
    (``"legacy"`` = the pre-2022 FootState without the terrain block; ROS 2 never has it).
    ``embed_definitions=False`` (sqlite3 only) writes a Humble-era bag that embeds no message definitions;
    ``compression`` (ROS 1 only) compresses the chunks as ``rosbag record --bz2/--lz4`` does.
    ``time_offset`` (s) is added to the sample times (bag time cannot be negative: a simulated run starting at
    0 with jitter needs one, e.g. ``1.7e9``); ingest then returns the shifted times.
    """
    target = Path(path)
    implied, store_kind, bare = bag_format(target, storage)
    driver = driver or implied
    if driver != implied:
        raise InputError(f"{target}: a {target.suffix or 'folder'} path holds a {implied} bag, not {driver}")
    if footstate_layout not in ("terrain", "legacy"):
        raise InputError(f"{target}: unknown footstate_layout {footstate_layout!r} (use terrain or legacy)")
    if compression != "none" and driver != "ros1":
        raise InputError(f"{target}: compression={compression!r} applies to ROS 1 bags only")
    if not embed_definitions and store_kind != "sqlite3":
        raise InputError(f"{target}: only sqlite3 bags can be written without message definitions")
    layout: FootStateLayout = footstate_layout if driver == "ros1" else "ros2"
    store = typestore_for(layout)
    ros1 = driver == "ros1"
    topics, messages = driver_messages(
        rec, store, driver=driver, namespace=namespace, terrain=layout == "terrain",
        joint_prefix=joint_prefix, time_offset=time_offset, source=target,
    )  # fmt: skip

    def fill(writer: Writer1 | Writer2) -> None:
        conns = {key: writer.add_connection(*topics[key], typestore=store) for key in topics}
        for ns, key, data in messages:
            writer.write(conns[key], ns, data)

    if ros1:
        with atomic_path(target) as tmp:
            tmp.unlink()
            w1 = Writer1(tmp)
            if compression != "none":
                w1.set_compression(Writer1.CompressionFormat[compression.upper()])
            with w1:
                fill(w1)
        return target

    if not bare and target.exists():
        raise InputError(f"{target}: exists already, not overwriting a bag folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    plugin = StoragePlugin.MCAP if store_kind == "mcap" else StoragePlugin.SQLITE3
    with tempfile.TemporaryDirectory(prefix=f".{target.name}.", dir=target.parent) as tmpdir:
        folder = Path(tmpdir) / (target.stem if bare else target.name)
        with Writer2(folder, version=9, storage_plugin=plugin) as w2:
            fill(w2)
        inner = folder / f"{folder.name}.{'mcap' if store_kind == 'mcap' else 'db3'}"
        if not embed_definitions:
            _to_humble_sqlite(inner)
            _to_humble_metadata(folder / "metadata.yaml")
        if bare:
            with atomic_path(target) as tmp:
                os.replace(inner, tmp)
        else:
            os.replace(folder, target)
    return target
