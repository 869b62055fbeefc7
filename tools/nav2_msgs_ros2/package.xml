<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>nav2_msgs</name>
  <version>0.1.0</version>
  <description>
    Nav2's nav2_msgs/msg/SpeedLimit only (no wheel provides nav2_msgs), which the proprioterrain ROS 2 node
    publishes; generated from proprioterrain.spot.msgs at build time (tools/setup_ros2.sh). Same name, fields and
    type hash as Nav2's, so Nav2's controller server reads it; do not install it beside a real nav2_msgs.
  </description>
  <maintainer email="proprioterrain@example.invalid">proprioterrain</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
