<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- Built by illm_planner's set-up only where ROS does not provide bond: the subset of its
     interfaces the planner node uses, with the upstream (ROS 2 Jazzy) definitions. -->
<package format="3">
  <name>bond</name>
  <version>4.0.0</version>
  <description>Subset of bond for illm_planner (upstream definitions, unchanged)</description>
  <maintainer email="maintainers@illm-planner.invalid">illm_planner maintainers</maintainer>
  <license>BSD</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
