<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_position_ctrl</name>
  <version>0.1.0</version>
  <description>Position control of the omnidirectional multirotor (Brescianini &amp; D'Andrea 2018, eq. 56-60; Lee et al., eq. 8-9), reference trajectories, and their nodes (position_controller, trajectory).</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>omni_model</exec_depend>
  <exec_depend>omni_ros</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>omni_msgs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
