# tf2_msgs/msg/TFMessage (geometry2 0.36.x, ROS 2 Jazzy), the type of /tf and /tf_static.
cmake_minimum_required(VERSION 3.21)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
include(${CMAKE_CURRENT_LIST_DIR}/../cmake/wheel_python_includes.cmake)
illm_fix_wheel_python_includes()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
