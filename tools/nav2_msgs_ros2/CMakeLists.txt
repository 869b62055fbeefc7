# A nav2_msgs interface package holding only SpeedLimit, for the ROS 2 node, built with plain CMake against the
# ROS 2 wheels (tools/setup_ros2.sh), exactly as tools/spot_msgs_ros2: setup_ros2.sh writes msg/SpeedLimit.msg
# into a staging copy of this folder from proprioterrain.spot.msgs.
cmake_minimum_required(VERSION 3.16)
project(nav2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

file(GLOB _msg_files RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg")
if(NOT _msg_files)
  message(FATAL_ERROR "no msg/*.msg files: build this package with tools/setup_ros2.sh")
endif()
list(SORT _msg_files)

rosidl_generate_interfaces(${PROJECT_NAME} ${_msg_files} DEPENDENCIES std_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
