# bond/msg/Status and Constants (bond_core, ROS 2): the heartbeats
# nav2_lifecycle_manager exchanges with each node it manages.
cmake_minimum_required(VERSION 3.21)
project(bond)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
include(${CMAKE_CURRENT_LIST_DIR}/../cmake/wheel_python_includes.cmake)
illm_fix_wheel_python_includes()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Constants.msg"
  "msg/Status.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
