<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_allocator</name>
  <version>0.1.0</version>
  <description>Onboard rate loop of the omnidirectional multirotor: angular-velocity law (Brescianini &amp; D'Andrea 2018, eq. 68; Lee et al., eq. 10-11) and power-optimal null-space control allocation with rotor-reversal hysteresis (eq. 72-79); node rate_loop.</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>omni_model</exec_depend>
  <exec_depend>omni_ros</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>omni_msgs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
