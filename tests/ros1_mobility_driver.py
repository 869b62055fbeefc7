"""Stand in for the spot_ros driver's ``/spot/terrain_params`` service and listen to the node's mobility outputs;
run by tests/test_ros1_mobility.py under the ROS 1 interpreter (Debian's rospy):

    python tests/ros1_mobility_driver.py OUT.jsonl

A real rospy service server of ``spot_msgs/SetTerrainParams`` (the class the node itself uses, whose MD5 sum the
test checks against the driver's) writes every request it serves as a JSON line, as do the subscriptions to
``/spot/terrain/mobility_hint`` and ``/speed_limit``. Prints ``READY`` once the service is registered, then
``CONNECTED`` once both subscriptions have a publisher (bounded: exit status 3).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

import rospy
from std_msgs.msg import String

from proprioterrain.spot.ros.ros1_node import speed_limit_class, terrain_params_service
from ros_testing import ros1_listen


def main() -> int:
    out = open(sys.argv[1], "w")  # noqa: SIM115 (closed at exit)
    lock = threading.Lock()

    def record(kind: str, value: Any) -> None:
        with lock:
            out.write(json.dumps({"kind": kind, "value": value, "received": time.monotonic()}) + "\n")
            out.flush()

    service = terrain_params_service()

    def serve(request: Any) -> Any:
        params = request.terrain_params
        record("call", {"ground_mu_hint": params.ground_mu_hint, "grated_surfaces_mode": params.grated_surfaces_mode})
        return service._response_class(success=True, message="")

    def limit(msg: Any) -> None:
        stamp = msg.header.stamp.secs + msg.header.stamp.nsecs * 1e-9
        record("speed_limit", {"stamp": stamp, "percentage": msg.percentage, "speed_limit": msg.speed_limit})

    rospy.init_node("fake_spot_driver")
    rospy.Service("/spot/terrain_params", service, serve)
    print("READY", flush=True)
    subs = [
        rospy.Subscriber("/spot/terrain/mobility_hint", String, lambda m: record("hint", json.loads(m.data))),
        rospy.Subscriber("/speed_limit", speed_limit_class(), limit),
    ]
    return ros1_listen(rospy, subs, 180, say="CONNECTED")  # the node may take long to start on a loaded machine


if __name__ == "__main__":
    sys.exit(main())
