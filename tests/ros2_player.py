"""Play a Spot driver bag into ROS 2 as the driver would: its stored CDR bytes on the driver's topics, with the
driver's message types, at the recorded pace (sensor-data QoS). Run by tests/test_ros2.py in its own process:

    python tests/ros2_player.py BAG [--wait S] [--repeat N] [--pause S] [--burst] [--odometry] [--rate R]

Once every topic has a matched subscription (bounded by ``--wait``; exit status 3 if that never happens) it
prints ``READY`` and starts publishing when a line arrives on its standard input: matching is not symmetric in
time, and the test first waits for the subscriber's side to report its match too.

Faults of a driver (tests/test_ros2.py): ``--repeat`` plays the bag again with the same stamps (a bag played in a
loop: the clock jumps back) after ``--pause`` s of silence (a driver restart); ``--burst`` publishes the first
play 50 times faster than recorded (a queue released at once: ~1 ms between messages stamped 60 ms apart; with
no pacing at all best-effort QoS may hand the node only the last 5 messages, and then nothing looks like a burst).
``--odometry`` also plays the ``nav_msgs/Odometry`` topic (the terrain map's pose).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import TwistWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from spot_msgs.msg import FootStateArray

BURST_SPEEDUP = 50.0

TYPES = {
    "sensor_msgs/msg/JointState": JointState,
    "spot_msgs/msg/FootStateArray": FootStateArray,
    "geometry_msgs/msg/TwistWithCovarianceStamped": TwistWithCovarianceStamped,
}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("bag", type=Path)
    parser.add_argument("--wait", type=float, default=20.0, help="seconds to wait for subscribers")
    parser.add_argument("--repeat", type=int, default=1, help="plays of the bag")
    parser.add_argument("--pause", type=float, default=0.0, help="seconds of silence between plays")
    parser.add_argument("--burst", action="store_true", help=f"first play {BURST_SPEEDUP:g}x faster than recorded")
    parser.add_argument("--odometry", action="store_true", help="also play the odometry (nav_msgs/Odometry)")
    parser.add_argument("--rate", type=float, default=1.0, help="pace relative to the recorded one (0.25: slower)")
    args = parser.parse_args()
    types = {**TYPES, "nav_msgs/msg/Odometry": Odometry} if args.odometry else TYPES
    rclpy.init()
    node = rclpy.create_node("bag_player")
    try:
        with AnyReader([args.bag]) as reader:
            conns = [c for c in reader.connections if c.msgtype in types]
            pubs = {c.topic: node.create_publisher(types[c.msgtype], c.topic, qos_profile_sensor_data) for c in conns}
            deadline = time.monotonic() + args.wait
            while not all(p.get_subscription_count() > 0 for p in pubs.values()):
                if time.monotonic() > deadline:
                    missing = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
                    print(f"no subscriber on {missing}", file=sys.stderr)
                    return 3
                time.sleep(0.02)
            print("READY", flush=True)
            sys.stdin.readline()
            count = 0
            for play in range(args.repeat):
                if play:
                    time.sleep(args.pause)
                start, first = time.monotonic(), None
                for conn, stamp, raw in reader.messages(connections=conns):
                    first = stamp if first is None else first
                    # a burst is a backlog delivered 50x faster than the driver's pace: "at once" for the node (its
                    # 60 ms stamps arrive ~1 ms apart), yet not so fast that best-effort QoS keeps only its last 5
                    pace = BURST_SPEEDUP if args.burst and play == 0 else args.rate
                    delay = start + (stamp - first) * 1e-9 / pace - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    pubs[conn.topic].publish(bytes(raw))
                    count += 1
            print(f"played {count} messages", flush=True)
            time.sleep(0.5)  # let best-effort writers flush before the participant goes away
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
