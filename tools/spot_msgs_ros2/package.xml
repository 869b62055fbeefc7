<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spot_msgs</name>
  <version>0.1.0</version>
  <description>
    The spot_msgs messages of the spot_ros2 driver that proprioterrain subscribes to (FootState, FootStateArray),
    generated from proprioterrain.spot.msgs at build time (tools/setup_ros2.sh).
  </description>
  <maintainer email="proprioterrain@example.invalid">proprioterrain</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
