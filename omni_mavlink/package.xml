<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_mavlink</name>
  <version>0.1.0</version>
  <description>MAVLink link of the omnidirectional multirotor: the offboard bridge to a Pixhawk-class flight computer, the flight-computer endpoint for simulation, the link emulator; nodes mavlink_bridge, fc_endpoint, link_emulator.</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>omni_model</exec_depend>
  <exec_depend>omni_ros</exec_depend>
  <exec_depend>omni_harness</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>omni_msgs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-pymavlink</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
