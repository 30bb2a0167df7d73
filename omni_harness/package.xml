<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_harness</name>
  <version>0.1.0</version>
  <description>The closed-loop harness of the omnidirectional multirotor stack: the ROS-free flight of every scenario, the MAVLink link flight, the vehicle side behind an emulated flight computer, metrics and benchmarks.</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>omni_model</exec_depend>
  <exec_depend>omni_sim</exec_depend>
  <exec_depend>omni_allocator</exec_depend>
  <exec_depend>omni_position_ctrl</exec_depend>
  <exec_depend>omni_attitude_ctrl</exec_depend>
  <exec_depend>omni_mocap_bridge</exec_depend>
  <exec_depend>omni_mavlink</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
