<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>illm_planner</name>
  <version>0.1.0</version>
  <description>
    iLLM-A* global planner for nav_msgs/OccupancyGrid maps: an LLM (or the built-in
    coarse planner) proposes waypoints, at most two nearest the start are kept, and an
    optimised A* (Opt-A*) plans through them. Serves nav_msgs/srv/GetPlan.
  </description>
  <maintainer email="maintainers@illm-planner.invalid">illm_planner maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- The Nav2 planner-server interfaces (illm_planner/ros/nav2): from the distribution here;
       without ROS, `make venv` builds their subset into .venv (interfaces/build.py). -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>nav2_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>bond</exec_depend>
  <exec_depend>bondpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-requests</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
