"""ROS adapters: the ROS 1 (rospy) and ROS 2 (rclpy) terrain nodes on the Spot drivers' topics.

:mod:`~proprioterrain.spot.ros.common` is pure Python (no ROS import) and holds what both nodes share; the node
modules import their ROS client library and are only imported by the ``ros1`` / ``ros2`` sub-commands.
"""
