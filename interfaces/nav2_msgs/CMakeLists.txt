# The subset of nav2_msgs (Nav2 Jazzy, navigation2 1.3.13) that a global
# planner server uses; definitions unchanged, so the types match a real Nav2.
cmake_minimum_required(VERSION 3.21)
project(nav2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(action_msgs REQUIRED)
include(${CMAKE_CURRENT_LIST_DIR}/../cmake/wheel_python_includes.cmake)
illm_fix_wheel_python_includes()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Costmap.msg"
  "msg/CostmapMetaData.msg"
  "srv/IsPathValid.srv"
  "srv/ClearEntireCostmap.srv"
  "action/ComputePathToPose.action"
  "action/ComputePathThroughPoses.action"
  DEPENDENCIES builtin_interfaces geometry_msgs std_msgs action_msgs nav_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
