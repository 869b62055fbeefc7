"""Listen to the ROS 1 node's four output topics and write each message as a JSON line; run by tests/test_ros1.py
under the ROS 1 interpreter (Debian's rospy):

    python tests/ros1_listener.py OUT.jsonl NAMESPACE [filtered]

``filtered``: also the smoothed outputs, ``terrain/filtered/{label,probabilities}``.

Prints ``READY`` once every subscription is connected to the node's publisher (bounded: exit status 3).
"""

from __future__ import annotations

import json
import sys
import threading
from typing import Any

import rospy
from std_msgs.msg import Float32, Float32MultiArray, String

from ros_testing import ros1_listen


def main() -> int:
    out = open(sys.argv[1], "w")  # noqa: SIM115 (closed at exit)
    ns = sys.argv[2].rstrip("/")
    lock = threading.Lock()

    def record(topic: str, value: Any) -> None:
        with lock:
            out.write(json.dumps({"topic": topic, "value": value}) + "\n")
            out.flush()

    def proba(msg: Any, topic: str = "probabilities") -> None:
        record(topic, {"labels": [d.label for d in msg.layout.dim], "data": list(msg.data)})

    rospy.init_node("test_listener")
    subs = [
        rospy.Subscriber(f"{ns}/terrain/label", String, lambda m: record("label", m.data), queue_size=500),
        rospy.Subscriber(f"{ns}/terrain/reason", String, lambda m: record("reason", m.data), queue_size=500),
        rospy.Subscriber(f"{ns}/terrain/cost", Float32, lambda m: record("cost", m.data), queue_size=500),
        rospy.Subscriber(f"{ns}/terrain/probabilities", Float32MultiArray, proba, queue_size=500),
    ]
    if sys.argv[3:] == ["filtered"]:
        subs += [
            rospy.Subscriber(
                f"{ns}/terrain/filtered/label", String, lambda m: record("filtered_label", m.data), queue_size=500
            ),
            rospy.Subscriber(
                f"{ns}/terrain/filtered/probabilities",
                Float32MultiArray,
                lambda m: proba(m, "filtered_probabilities"),
                queue_size=500,
            ),
        ]
    return ros1_listen(rospy, subs, 30)


if __name__ == "__main__":
    sys.exit(main())
