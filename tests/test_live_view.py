"""``replay --mcap`` and ``replay --live``: every channel in one MCAP (read back with ``mcap`` and rosbags), the
shipped Foxglove layout, and the live view received by a real Foxglove WebSocket client."""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from proprioterrain.cli import main
from proprioterrain.errors import InputError
from proprioterrain.io import save_model, write_recording
from proprioterrain.mobility import HintDecider, model_profiles
from proprioterrain.model import train
from proprioterrain.replay import Timeline, decisions, read_source, replay
from proprioterrain.schema import DRIVER_JOINTS, LEGS
from proprioterrain.signals import Recording
from proprioterrain.spot.bags import write_spot_bag
from proprioterrain.spot.channels import Channel, MessageStream
from proprioterrain.spot.live import SUBPROTOCOLS, paced, serve
from proprioterrain.spot.msgs import typestore_for
from proprioterrain.streaming import StreamingClassifier

from conftest import TERRAIN_STYLE, synthetic_recording

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "foxglove" / "proprioterrain-layout.json"
SIGNALS = ("joint.fl_kn.load", "joint.fl_kn.velocity", "foot.fl.penetration_mean", "foot.fl.penetration_std")
DRIVER = ["/spot/joint_states", "/spot/status/feet", "/spot/odometry", "/spot/odometry/twist"]
OUTPUTS = {
    "/spot/terrain/label": "std_msgs/msg/String",
    "/spot/terrain/probabilities": "std_msgs/msg/Float32MultiArray",
    "/spot/terrain/cost": "std_msgs/msg/Float32",
    "/spot/terrain/reason": "std_msgs/msg/String",
    "/spot/terrain/novelty": "std_msgs/msg/Float32",
    "/spot/terrain/mobility_hint": "std_msgs/msg/String",
    "/speed_limit": "nav2_msgs/msg/SpeedLimit",
    "/spot/terrain/map/cost": "nav_msgs/msg/OccupancyGrid",
    "/spot/terrain/map/class": "nav_msgs/msg/OccupancyGrid",
}
MAP_TOPICS = {"/spot/terrain/map/cost", "/spot/terrain/map/class"}
T0 = 1.7e9  # bag time of the ROS 2 bag source
SPEED = 0.8  # m/s along x: the mixed recording's walk, so the map has cells


def walking(rec: Recording) -> Recording:
    """``rec`` with an odometry pose walking along x at :data:`SPEED` from the origin, four feet always in stance
    at (±0.3, ±0.15) m of the body: the map's cells are the two rows either side of the path."""
    n = len(rec)
    pose = {
        "body.odom.position.x": SPEED * (rec.time - rec.time[0]),
        "body.odom.position.y": np.zeros(n),
        "body.odom.position.z": np.full(n, 0.5),
        **{f"body.odom.orientation.{a}": np.zeros(n) for a in "xyz"},
        "body.odom.orientation.w": np.ones(n),
    }
    for leg, (x, y) in zip(LEGS, [(0.3, 0.15), (0.3, -0.15), (-0.3, 0.15), (-0.3, -0.15)], strict=True):
        pose |= {f"foot.{leg}.position_rt_body.x": np.full(n, x), f"foot.{leg}.position_rt_body.y": np.full(n, y)}
        pose |= {f"foot.{leg}.position_rt_body.z": np.full(n, -0.5), f"foot.{leg}.contact": np.ones(n)}
    signals = {name: rec.values[:, i] for i, name in enumerate(rec.names)} | pose
    return Recording.from_arrays(rec.time, signals, labels=rec.labels, meta=rec.meta)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("live")
    recs = [synthetic_recording([t], seed=s).select(SIGNALS) for s, t in enumerate(TERRAIN_STYLE)]
    model = save_model(train(recs, window=9, n_features=4, variance=0.9), root / "model.npz")
    joints = [r.select(SIGNALS[:2]) for r in recs]  # a ROS 2 driver bag has no terrain block
    ros2_model = save_model(train(joints, window=9, n_features=3, variance=0.9), root / "ros2-model.npz")
    mixed = walking(synthetic_recording(["rocks", "grass"], seconds_each=4.0, seed=41))
    return {
        "model": model,
        "ros2_model": ros2_model,
        "parquet": write_recording(mixed, root / "mixed.parquet"),
        "bag": write_spot_bag(mixed, root / "spot.mcap", time_offset=T0),
        "ros1_bag": write_spot_bag(mixed, root / "spot.bag", time_offset=T0),
    }


def timeline_of(files: dict[str, Path], source: str, model: str = "model") -> Timeline:
    """What the replay itself says per sample (the values the channels must carry)."""
    return replay(StreamingClassifier.load(files[model]), read_source(files[source]))


def rosbags_messages(path: Path) -> dict[str, list[tuple[int, Any, bytes]]]:
    out: dict[str, list[tuple[int, Any, bytes]]] = {}
    with AnyReader([path]) as reader:
        for conn, ts, raw in reader.messages():
            out.setdefault(conn.topic, []).append((ts, reader.deserialize(raw, conn.msgtype), bytes(raw)))
    return out


def check_outputs(tl: Timeline, got: dict[str, list[tuple[int, Any]]]) -> None:
    """``got`` (topic → (log time ns, message)) holds exactly the replay's outputs, stamped with the samples' time."""
    stamps = np.rint(tl.time * 1e9).astype(np.int64) + 4000
    pred = np.flatnonzero(tl.predicted)
    assert 0 < pred.size < len(tl)  # some samples while the buffer fills, then predictions
    labels = got["/spot/terrain/label"]
    assert [t for t, _ in labels] == stamps.tolist()
    assert [m.data for _, m in labels] == [str(x) if x else "unknown" for x in tl.label]
    assert [m.data for _, m in got["/spot/terrain/reason"]] == tl.reason.tolist()
    probs = got["/spot/terrain/probabilities"]
    assert [t for t, _ in probs] == stamps[pred].tolist()
    assert {m.layout.dim[0].label for _, m in probs} == {",".join(tl.classes)}
    np.testing.assert_array_equal(np.array([m.data for _, m in probs]), tl.probabilities[pred].astype(np.float32))
    for topic, values in (("/spot/terrain/cost", tl.cost), ("/spot/terrain/novelty", tl.novelty)):
        assert [t for t, _ in got[topic]] == stamps[pred].tolist()
        np.testing.assert_array_equal([m.data for _, m in got[topic]], values[pred].astype(np.float32))
    check_mobility(tl, got)
    check_map(tl, got)


def check_mobility(tl: Timeline, got: dict[str, list[tuple[int, Any]]]) -> None:
    """One hint and one speed limit per decision the nodes' decider takes on the same predictions (shipped
    profiles, default hysteresis), stamped with the deciding sample's time: the ROS 2 node's messages."""
    taken = decisions(tl, HintDecider(model_profiles(tl.classes)))
    assert taken  # rocks then grass: at least one decision to check
    at = [int(np.rint((d.time) * 1e9)) + 4000 for d in taken]
    hints = got["/spot/terrain/mobility_hint"]
    assert [t for t, _ in hints] == at
    for (_, m), d in zip(hints, taken, strict=True):
        p = d.profile
        assert json.loads(m.data) == {
            "time": d.time, "terrain": d.terrain, "cost": p.cost, "ground_mu_hint": p.ground_mu_hint,
            "grated_surfaces_mode": p.grated_surfaces_mode, "speed_limit": p.speed_limit,
            "grated_surfaces_code": {"off": 1, "on": 2, "auto": 3}[p.grated_surfaces_mode],
            "terrain_params_service": None,
        }  # fmt: skip
    limits = got["/speed_limit"]
    assert [t for t, _ in limits] == at
    assert [(m.percentage, m.speed_limit) for _, m in limits] == [(False, d.profile.speed_limit) for d in taken]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in limits] == [t - 4000 for t in at]


def check_map(tl: Timeline, got: dict[str, list[tuple[int, Any]]]) -> None:
    """The cost and class grids once per second of recording (the default map rate) from the first second on, on
    one grid (0.5 m cells, 60 m), growing along the walk (:func:`walking`): visited cells never become unknown
    again, the cost grid is unknown exactly where the class grid is, and classes index the model's."""
    cost, klass = got["/spot/terrain/map/cost"], got["/spot/terrain/map/class"]
    ticks = tl.time[0] + np.arange(1, int(tl.time[-1] - tl.time[0]) + 1)
    first = np.searchsorted(tl.time, ticks)
    assert (
        [t for t, _ in cost]
        == [t for t, _ in klass]
        == (np.rint(tl.time[first] * 1e9).astype(np.int64) + 4000).tolist()
    )
    before = np.zeros(120 * 120, dtype=bool)
    for (t, c), (_, k) in zip(cost, klass, strict=True):
        for m in (c, k):
            assert (m.info.width, m.info.height, m.info.resolution) == (120, 120, 0.5)
            assert m.header.frame_id == "odom" and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec <= t
        seen = k.data >= 0
        np.testing.assert_array_equal(c.data >= 0, seen)
        assert set(c.data[seen].tolist()) <= set(range(101)) and set(k.data[seen].tolist()) <= set(
            range(len(tl.classes))
        )
        assert np.all(seen[before])
        before = seen
    walked = SPEED * (tl.time[first[-1]] - tl.time[0])
    assert 2 * walked / 0.5 - 4 <= before.sum() <= 2 * (walked + 0.6) / 0.5 + 4  # two rows along the walk so far


def test_mcap_opens_with_mcap_and_rosbags_and_holds_every_channel(files: dict[str, Path], tmp_path: Path) -> None:
    out, js = tmp_path / "run.mcap", tmp_path / "run.json"
    assert (
        main(["replay", "--model", str(files["model"]), str(files["parquet"]), "--mcap", str(out), "--json", str(js)])
        == 0
    )
    rec, tl = read_source(files["parquet"]), timeline_of(files, "parquet")
    n, npred = len(rec), int(tl.predicted.sum())
    expected = {**dict.fromkeys(DRIVER, n), "/spot/terrain/label": n, "/spot/terrain/reason": n}
    expected |= dict.fromkeys(["/spot/terrain/probabilities", "/spot/terrain/cost", "/spot/terrain/novelty"], npred)
    report = json.loads(js.read_text())
    expected |= dict.fromkeys(["/spot/terrain/mobility_hint", "/speed_limit"], len(report["decisions"]))
    expected |= dict.fromkeys(MAP_TOPICS, int(rec.time[-1] - rec.time[0]))  # one grid per recorded second
    assert report["mcap"]["messages"] == expected
    assert all(expected.values())  # every channel carries messages

    with out.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        chans = {c.id: c for c in summary.channels.values()}
        assert {c.topic: summary.statistics.channel_message_counts[i] for i, c in chans.items()} == expected
        assert {c.message_encoding for c in chans.values()} == {"cdr"}
        assert {summary.schemas[c.schema_id].encoding for c in chans.values()} == {"ros2msg"}
        assert {c.topic: summary.schemas[c.schema_id].name for c in chans.values() if c.topic in OUTPUTS} == OUTPUTS
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        assert times == sorted(times)

    got = rosbags_messages(out)
    assert {t: len(v) for t, v in got.items()} == expected
    check_outputs(tl, {t: [(ts, m) for ts, m, _ in v] for t, v in got.items()})
    knee = list(DRIVER_JOINTS.values()).index("fl_kn")
    joints = got["/spot/joint_states"]
    assert [ts for ts, _, _ in joints] == np.rint(rec.time * 1e9).astype(np.int64).tolist()
    loads = [m.effort[knee] for _, m, _ in joints]
    np.testing.assert_array_equal(loads, rec.values[:, rec.index_of(["joint.fl_kn.load"])[0]])


def test_mcap_of_a_ros2_bag_copies_its_raw_messages(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "bag.mcap"
    assert main(["replay", "--model", str(files["ros2_model"]), str(files["bag"]), "--mcap", str(out)]) == 0
    source, got = rosbags_messages(files["bag"]), rosbags_messages(out)
    assert set(got) == set(source) | set(OUTPUTS)
    for topic, msgs in source.items():
        assert [(ts, raw) for ts, _, raw in got[topic]] == [(ts, raw) for ts, _, raw in msgs], topic
    check_outputs(timeline_of(files, "bag", "ros2_model"), {t: [(ts, m) for ts, m, _ in got[t]] for t in OUTPUTS})
    assert got["/spot/terrain/label"][0][0] >= T0 * 1e9  # stamped with the bag's own time

    again = tmp_path / "again.mcap"  # an MCAP that has outputs already: this replay's replace them
    assert main(["replay", "--model", str(files["ros2_model"]), str(out), "--mcap", str(again)]) == 0
    twice = rosbags_messages(again)
    assert {t: len(v) for t, v in twice.items()} == {t: len(v) for t, v in got.items()}
    for topic, msgs in source.items():
        assert [raw for _, _, raw in twice[topic]] == [raw for _, _, raw in msgs], topic


def test_mcap_of_a_ros1_bag_holds_its_messages_converted_to_cdr(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "ros1.mcap"
    assert main(["replay", "--model", str(files["model"]), str(files["ros1_bag"]), "--mcap", str(out)]) == 0
    source, got = rosbags_messages(files["ros1_bag"]), rosbags_messages(out)
    assert set(got) == set(source) | set(OUTPUTS)
    for topic, msgs in source.items():
        assert [ts for ts, _, _ in got[topic]] == [ts for ts, _, _ in msgs], topic
    joints = [
        (m.header.stamp.sec, m.header.stamp.nanosec, m.name, m.effort.tolist()) for _, m, _ in got["/joint_states"]
    ]
    assert joints == [
        (m.header.stamp.sec, m.header.stamp.nanosec, m.name, m.effort.tolist()) for _, m, _ in source["/joint_states"]
    ]
    penetration = [
        [f.terrain.visual_surface_ground_penetration_mean for f in m.states] for _, m, _ in source["/spot/status/feet"]
    ]
    assert penetration == [
        [f.terrain.visual_surface_ground_penetration_mean for f in m.states] for _, m, _ in got["/spot/status/feet"]
    ]  # the terrain block survives the conversion
    check_outputs(timeline_of(files, "ros1_bag"), {t: [(ts, m) for ts, m, _ in got[t]] for t in OUTPUTS})


def test_mcap_output_refuses_a_path_not_ending_in_mcap(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "out.bag"
    assert main(["replay", "--model", str(files["model"]), str(files["parquet"]), "--mcap", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and ".mcap" in err[0]
    assert not bad.exists()


def layout_topics(layout: dict[str, Any]) -> set[str]:
    """Every topic a layout's panels name: message paths (topic before the first '.') and 3D panel topics."""
    topics: set[str] = set()
    for config in layout["configById"].values():
        for path in config.get("paths", []):
            topics.add(path["value"].split(".", 1)[0])
        if "topicPath" in config:
            topics.add(config["topicPath"].split(".", 1)[0])
        topics |= set(config.get("topics", {}))
    return topics


def mosaic_panels(node: Any) -> set[str]:
    if isinstance(node, str):
        return {node}
    return mosaic_panels(node["first"]) | mosaic_panels(node["second"])


def test_layout_parses_and_names_only_topics_of_the_mcap(files: dict[str, Path], tmp_path: Path) -> None:
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert mosaic_panels(layout["layout"]) == set(layout["configById"])
    kinds = {panel.split("!")[0] for panel in layout["configById"]}
    assert {"StateTransitions", "Plot", "3D"} <= kinds
    out = tmp_path / "run.mcap"
    assert main(["replay", "--model", str(files["model"]), str(files["parquet"]), "--mcap", str(out)]) == 0
    with out.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    in_mcap = {c.topic for c in summary.channels.values()}
    named = layout_topics(layout)
    assert set(OUTPUTS) | {"/spot/joint_states"} <= named
    assert named <= in_mcap


def _sdk(cls: Any, config: dict[str, Any], **nested: Any) -> Any:
    """``config`` (the app's camelCase keys) built as the Foxglove SDK's layout class ``cls``: an unknown key
    raises TypeError."""
    plain = {re.sub(r"(?<!^)([A-Z])", r"_\1", k).lower(): v for k, v in config.items() if k not in nested}
    return cls(**plain, **nested)


def test_layout_panels_are_configured_as_the_foxglove_sdk_layout_schema_says() -> None:
    """Each panel's config is rebuilt with ``foxglove.layouts`` (Foxglove's own model of panel configurations) and
    must serialize back to exactly what the file says: no key or nesting the app does not know."""
    import foxglove.layouts as fl

    def topic_settings(topic: str, settings: dict[str, Any]) -> Any:
        kind = fl.BaseRendererRosOccupancyGridTopicSettings if topic in MAP_TOPICS else fl.BaseRendererBaseSettings
        return _sdk(kind, settings)

    models = {
        "Plot": lambda c: _sdk(fl.PlotConfig, c, paths=[_sdk(fl.PlotSeries, p) for p in c["paths"]]),
        "StateTransitions": lambda c: _sdk(
            fl.StateTransitionsConfig, c, paths=[_sdk(fl.StateTransitionsSeries, p) for p in c["paths"]]
        ),
        "RawMessages": lambda c: _sdk(fl.RawMessagesConfig, c),
        "3D": lambda c: _sdk(
            fl.ThreeDeeConfig,
            c,
            layers={k: _sdk(fl.BaseRendererGridLayerSettings, v) for k, v in c["layers"].items()},
            topics={t: topic_settings(t, v) for t, v in c["topics"].items()},
        ),
    }
    layout = json.loads(LAYOUT.read_text())
    for panel, config in layout["configById"].items():
        rebuilt = models[panel.split("!")[0]](config)
        assert json.loads(rebuilt.to_json()) == config, panel
    three_d = layout["configById"]["3D!map"]["topics"]
    assert {three_d[t]["colorMode"] for t in MAP_TOPICS} == {"costmap", "raw"}


def test_paced_holds_messages_to_the_recorded_rate_times_speed() -> None:
    now = [0.0]
    waits: list[float] = []

    def sleep(s: float) -> None:
        waits.append(s)
        now[0] += s

    msgs = [(int(t * 1e9), 0, b"") for t in (10.0, 10.5, 10.5, 12.0)]
    sent = [(m[0], now[0]) for m in paced(msgs, 2.0, clock=lambda: now[0], sleep=sleep)]
    assert [t for _, t in sent] == [0.0, 0.25, 0.25, 1.0]
    assert waits == [0.25, 0.75]
    assert list(paced(msgs, 0, clock=lambda: now[0], sleep=sleep)) == msgs and len(waits) == 2


def receive_live(port: int, deadline: float) -> tuple[dict[int, dict[str, Any]], dict[int, list[tuple[int, bytes]]]]:
    """A Foxglove WebSocket client: subscribe to every advertised channel, collect message data until the server
    closes the connection."""
    channels: dict[int, dict[str, Any]] = {}
    data: dict[int, list[tuple[int, bytes]]] = {}
    offered = [Subprotocol(name) for name in SUBPROTOCOLS]
    with connect(f"ws://127.0.0.1:{port}", subprotocols=offered, open_timeout=30) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        while time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=max(deadline - time.monotonic(), 0.1))
            except TimeoutError:
                break
            except Exception:  # the server stopped: connection closed
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    new = [c for c in msg["channels"] if c["id"] not in channels]
                    channels |= {c["id"]: c for c in new}
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 0x01:  # message data: subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                data.setdefault(sub, []).append((log_time, bytes(frame[13:])))
    return channels, data


def test_live_view_sends_every_channel_to_a_websocket_client(files: dict[str, Path], tmp_path: Path) -> None:
    mcap = tmp_path / "same.mcap"
    cmd = [
        sys.executable, "-m", "proprioterrain.cli", "replay", "--model", str(files["model"]), str(files["parquet"]),
        "--live", "--port", "0", "--speed", "0", "--wait-client", "60", "--linger", "3", "--mcap", str(mcap),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        port = None
        assert proc.stdout is not None
        while port is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            found = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
            port = int(found.group(1)) if found else None
        assert port, f"no live view address printed: {proc.stderr.read() if proc.poll() is not None else ''}"
        channels, data = receive_live(port, deadline)
        assert proc.wait(timeout=max(deadline - time.monotonic(), 1)) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)

    assert {c["encoding"] for c in channels.values()} == {"cdr"}
    assert {c["schemaEncoding"] for c in channels.values()} == {"ros2msg"}
    by_topic = {c["topic"]: c for c in channels.values()}
    assert set(by_topic) == set(DRIVER) | set(OUTPUTS)
    store = typestore_for("ros2")
    live = {
        topic: [(t, store.deserialize_cdr(raw, c["schemaName"])) for t, raw in data.get(c["id"], [])]
        for topic, c in by_topic.items()
    }
    recorded = rosbags_messages(mcap)  # the same run's MCAP: the live view sends what it records
    assert {t: len(v) for t, v in live.items()} == {t: len(v) for t, v in recorded.items()}
    assert all(live.values())  # every channel, the mobility outputs and map grids included, was received
    for topic in DRIVER:
        assert [t for t, _ in live[topic]] == [t for t, _, _ in recorded[topic]]
    check_outputs(timeline_of(files, "parquet"), {t: live[t] for t in OUTPUTS})


def small_stream() -> MessageStream:
    store = typestore_for("ros2")
    msgtype = "std_msgs/msg/String"
    channel = Channel("/spot/terrain/label", msgtype, store.generate_msgdef(msgtype, 2)[0], store.hash_rihs01(msgtype))
    data = bytes(store.serialize_cdr(store.types[msgtype](data="grass"), msgtype))
    return MessageStream((channel,), ((1_000_000_000, 0, data),))


def test_live_view_refuses_a_taken_port_and_a_bad_speed_with_one_line() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"cannot serve on 127.0.0.1:{port}") as err:
            serve(small_stream(), port=port, say=lambda _: None)
        assert "\n" not in str(err.value)
    for speed in (-1.0, math.inf, math.nan):
        with pytest.raises(InputError, match="speed must be"):
            serve(small_stream(), port=0, speed=speed, say=lambda _: None)


def test_live_view_without_a_client_gives_up_after_the_wait() -> None:
    said: list[str] = []
    start = time.monotonic()
    assert serve(small_stream(), port=0, wait_for_client=0.3, say=said.append) == 0
    assert time.monotonic() - start < 30
    assert re.search(r"ws://127\.0\.0\.1:\d+ \(1 channels\)", said[0]) and "no client subscribed" in said[1]
