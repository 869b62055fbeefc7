"""The node survives its driver (issue 15, item 2), without middleware: :class:`NodeCore` and the real streaming
classifier fed a driver bag's messages with the faults a field run has — a driver restart after silence, a clock
that jumps back (bag played in a loop), a burst of queued messages, two publishers on one topic, a model
replaced on disk or reloaded on request. After each fault the outputs are a fresh classifier's again within one
window (the expected outputs come from :func:`ros_testing.expected_outputs`, a streaming classifier fed the
samples directly). The same faults with real middleware: tests/test_ros1.py, tests/test_ros2.py.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from proprioterrain.spot.ros.common import MODEL_CHECK_PERIOD, NodeCore, Output, load_classifier
from proprioterrain.streaming import StreamingClassifier
from ros_testing import Expected, defective_bag, expected_outputs, replay_recording, trained_model

WINDOW = 5  # trained_model's window
TOPICS = ("/joint_states", "/spot/status/feet", "/spot/odometry/twist")


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, float, Any]], Expected]:
    """Model, the defective ROS 1 bag's messages (topic, bag receive time s, message) and the expected outputs."""
    from rosbags.highlevel import AnyReader

    tmp = tmp_path_factory.mktemp("faults")
    model = trained_model("ros1", tmp / "model.npz")
    rec = replay_recording("ros1")
    bag = defective_bag(rec, tmp / "spot.bag", "ros1")
    messages = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in TOPICS]
        for conn, stamp, raw in reader.messages(connections=conns):
            messages.append((conn.topic, stamp * 1e-9, reader.deserialize(raw, conn.msgtype)))
    return model, messages, expected_outputs(rec, model)


def _core(model: Path, warnings: list[str]) -> NodeCore:
    return NodeCore(
        load_classifier(model, "ros1"),
        warnings.append,
        burst_window=0.03,
        model=model,
        loader=lambda path: load_classifier(path, "ros1"),
    )


def _play(
    core: NodeCore,
    messages: list[tuple[str, float, Any]],
    received: Callable[[int, float], float],
    stamp_shift: float = 0.0,
) -> list[Output]:
    """Feed ``messages`` (receive time from ``received(index, bag time)``), stamps shifted; one output per
    joint_states once the last burst window is closed."""
    handler = {TOPICS[0]: core.on_joint_states, TOPICS[1]: core.on_feet, TOPICS[2]: core.on_twist}
    outputs: list[Output] = []
    now = 0.0
    for i, (topic, t, msg) in enumerate(messages):
        now = received(i, t)
        if stamp_shift and hasattr(msg, "header"):
            msg = _shifted(msg, stamp_shift)
        outputs += core.poll(now)
        outputs += handler[topic](msg, now)
    outputs += core.poll(now + 0.1)
    outputs += core.poll(now + 0.2)  # the window was closed by the previous poll
    return outputs


def _shifted(msg: Any, shift: float) -> Any:
    from dataclasses import replace

    stamp = msg.header.stamp
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec + round(shift * 1e9)
    new_stamp = replace(stamp, sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    return replace(msg, header=replace(msg.header, stamp=new_stamp))


def _said(warnings: list[str], needle: str) -> int:
    return sum(needle in w for w in warnings)


def _at_pace(offset: float) -> Callable[[int, float], float]:
    return lambda _i, t: t + offset


def test_a_bag_played_in_a_loop_resets_and_classifies_as_the_first_time(setup: Any) -> None:
    model, messages, expected = setup
    warnings: list[str] = []
    core = _core(model, warnings)
    first = _play(core, messages, _at_pace(0.0))
    span = messages[-1][1] - messages[0][1]
    second = _play(core, messages, _at_pace(span + 0.06))  # the same stamps again: the clock jumps back
    assert [o.label for o in first] == expected.labels
    # a streaming classifier alone would skip the whole second pass as out-of-order
    assert [o.label for o in second] == expected.labels
    assert [o.reason for o in second] == expected.reasons
    assert _said(warnings, "clock jumped back") == 1 and core.events["clock_jump"] == 1


def test_a_driver_restart_after_silence_is_said_once_and_correct_within_a_window(setup: Any) -> None:
    model, messages, expected = setup
    warnings: list[str] = []
    core = _core(model, warnings)
    _play(core, messages, _at_pace(0.0))
    span = messages[-1][1] - messages[0][1]
    # 3 s of silence, then the driver's clock goes on (stamps later by the silence)
    after = _play(core, messages, _at_pace(span + 3.0), stamp_shift=span + 3.0)
    assert "buffer reset" in after[0].reason
    assert [o.label for o in after[WINDOW:]] == expected.labels[WINDOW:]
    assert [o.reason for o in after[WINDOW:]] == expected.reasons[WINDOW:]
    assert _said(warnings, "of silence (driver restart?)") == 1 and core.events["restart"] == 1
    assert core.events["clock_jump"] == 0


def test_a_burst_of_queued_messages_is_said_once_and_classified(setup: Any) -> None:
    model, messages, expected = setup
    warnings: list[str] = []
    core = _core(model, warnings)
    # every message of the bag delivered within 10 ms, in order (a queue released at once)
    outputs = _play(core, messages, lambda i, _t: 100.0 + i * 1e-5)
    assert [o.label for o in outputs] == expected.labels
    assert _said(warnings, "burst of queued joint_states") == 1 and core.events["burst"] == 1


def test_two_publishers_on_one_topic_are_said_and_the_repeats_skipped(setup: Any) -> None:
    model, messages, expected = setup
    warnings: list[str] = []
    core = _core(model, warnings)
    core.publishers("/joint_states", 1)
    core.publishers("/joint_states", 2)
    core.publishers("/joint_states", 2)
    # a second driver publishes the same bursts 5 ms after the first
    bursts: list[list[tuple[str, float, Any]]] = []
    for m in messages:
        if m[0] == TOPICS[0] or not bursts:
            bursts.append([])
        bursts[-1].append(m)
    doubled = [(topic, t + dt, msg) for burst in bursts for dt in (0.0, 0.005) for topic, t, msg in burst]
    outputs = _play(core, doubled, lambda _i, t: t)
    firsts, repeats = outputs[0::2], outputs[1::2]
    assert [o.label for o in firsts] == expected.labels
    assert {o.label for o in repeats} == {"unknown"}
    # a repeat of a usable burst is skipped as a duplicate (the others are unusable anyway)
    usable = ["skipped" not in r for r in expected.reasons]
    assert [("duplicate stamp" in o.reason) for o in repeats] == usable and sum(usable) > 100
    assert _said(warnings, "/joint_states has 2 publishers") == 1
    assert _said(warnings, "two publishers on one topic?") == 1


def _swap_in(src: Path, dest: Path) -> None:
    """Replace ``dest`` as a careful user does: a copy beside it renamed over it (a new inode)."""
    tmp = dest.with_name(dest.name + ".new")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dest)


def test_a_model_replaced_on_disk_is_loaded_and_a_bad_one_refused(setup: Any, tmp_path: Path) -> None:
    model, messages, expected = setup
    live = tmp_path / "live.npz"
    shutil.copyfile(model, live)
    other = trained_model("ros2", tmp_path / "other.npz")  # another model the ROS 1 topics can feed
    warnings: list[str] = []
    core = _core(live, warnings)
    before = core.classifier
    # the first half of the bag, then garbage appears as the model file: refused, the old model keeps running
    half = len(messages) // 2
    out1 = _play(core, messages[:half], _at_pace(0.0))
    live.write_bytes(b"not a model")
    out1 += core.poll(messages[half][1] + MODEL_CHECK_PERIOD)
    assert core.classifier is before and core.events["reload_refused"] == 1
    assert _said(warnings, f"refused the new model {live}") == 1 and "the old model keeps running" in warnings[-1]
    out2 = _play(core, messages[half:], _at_pace(0.0))
    assert [o.label for o in out1 + out2] == expected.labels
    # a good file replaces it: loaded, the buffer refills, and the outputs are the new model's within a window
    _swap_in(other, live)
    span = messages[-1][1] - messages[0][1]
    core.poll(messages[-1][1] + 2 * MODEL_CHECK_PERIOD + 1.0)
    assert core.classifier is not before and core.events["reload"] == 1
    assert _said(warnings, "(model file replaced on disk;") == 1
    out3 = _play(core, messages, _at_pace(span + 10.0))
    fresh = expected_outputs(replay_recording("ros1"), other)
    assert [o.label for o in out3] == fresh.labels and [o.reason for o in out3] == fresh.reasons
    # a reload request (SIGHUP, the service) with an unchanged good file loads it again
    core.request_reload()
    core.poll(1e6)
    assert core.events["reload"] == 2 and _said(warnings, "(SIGHUP;") == 1
    ok, message = core.reload()
    assert ok and message.startswith(f"loaded the model {live} (on request;")
    live.unlink()
    ok, message = core.reload()
    assert not ok and "the old model keeps running" in message


def test_a_core_without_a_model_path_cannot_reload() -> None:
    model_free = NodeCore(_Fixed(), lambda _: None)
    assert model_free.reload() == (False, "this node cannot reload its model (no model path)")


class _Fixed:
    signals = ("joint.fl_hx.load",)
    status = ""

    def update(self, t: float, sample: Any) -> None:
        return None

    def require(self, available: Any, *, source: str = "") -> None:
        pass

    def reset(self) -> None:
        pass


def test_loader_refusal_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\0" * 10)
    core = NodeCore(_Fixed(), lambda _: None, model=bad, loader=StreamingClassifier.load)
    ok, message = core.reload()
    assert not ok and str(bad) in message and "\n" not in message


def test_after_silence_the_old_twist_is_dropped_but_not_one_of_the_new_burst(setup: Any) -> None:
    model, messages, _ = setup
    warnings: list[str] = []
    core = _core(model, warnings)
    joints = [m for m in messages if m[0] == TOPICS[0]]
    twists = [m for m in messages if m[0] == TOPICS[2]]
    core.on_twist(twists[0][2], 1.0)
    core.on_joint_states(joints[0][2], 1.001)
    core.poll(1.1)
    # 5 s later: the new burst's twist arrives just before its joint_states, and is used
    core.on_twist(twists[1][2], 6.000)
    core.on_joint_states(joints[1][2], 6.002)
    core.poll(6.1)
    assert _said(warnings, "of silence (driver restart?)") == 1
    assert core.counts["twist.late"] == 0 and core.counts["twist.missing"] == 0
    # after more silence without a new twist: the old one is not used (reported missing instead)
    core.on_joint_states(joints[2][2], 12.0)
    core.poll(12.1)
    core.poll(12.2)
    assert core.counts["twist.missing"] == 1 and core.events["restart"] == 2
