"""Listen to the ROS 1 node's two terrain-map grids (``nav_msgs/OccupancyGrid``) and write each as a JSON line; run
by tests/test_ros1.py under the ROS 1 interpreter (Debian's rospy):

    python tests/ros1_map_listener.py OUT.jsonl NAMESPACE

Prints ``READY`` once both subscriptions are connected to the node's publishers (bounded, 120 s: exit status 3).
"""

from __future__ import annotations

import json
import sys
import threading
from typing import Any

import rospy
from nav_msgs.msg import OccupancyGrid

from ros_testing import ros1_listen


def main() -> int:
    out = open(sys.argv[1], "w")  # noqa: SIM115 (closed at exit)
    ns = sys.argv[2].rstrip("/")
    lock = threading.Lock()

    def record(layer: str) -> Any:
        def callback(msg: Any) -> None:
            info = msg.info
            value = {
                "stamp": msg.header.stamp.to_sec(),
                "frame": msg.header.frame_id,
                "resolution": info.resolution,
                "width": info.width,
                "height": info.height,
                "origin": [info.origin.position.x, info.origin.position.y, info.origin.orientation.w],
                "data": list(msg.data),
            }
            with lock:
                out.write(json.dumps({"topic": layer, "value": value}) + "\n")
                out.flush()

        return callback

    rospy.init_node("test_map_listener")
    subs = [
        rospy.Subscriber(f"{ns}/terrain/map/{layer}", OccupancyGrid, record(layer), queue_size=50)
        for layer in ("cost", "class")
    ]
    return ros1_listen(rospy, subs, 120)  # a loaded machine: the node starts slowly


if __name__ == "__main__":
    sys.exit(main())
