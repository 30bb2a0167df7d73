<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_model</name>
  <version>0.1.0</version>
  <description>Vehicle and rotor models of the omnidirectional multirotor stack: parameters, rotor geometries, the thrust/torque map (Brescianini &amp; D'Andrea 2018, eq. 4, 15), null space, attainable sets, design optimisation (eq. 9), rotations. No ROS.</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
