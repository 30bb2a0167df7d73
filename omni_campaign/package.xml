<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>omni_campaign</name>
  <version>0.1.0</version>
  <description>Monte-Carlo robustness campaigns of the ROS-free closed loop: declared uncertainties (mass, inertia, centre of mass, efficacy, latency, noise, motor time constant, f_max), uniform/normal/Latin-hypercube/Sobol designs, flown on Dask distributed (LocalCluster or a scheduler), results in Parquet, summary and plots.</description>
  <maintainer email="maintainers@omni-stack.example.org">omni-stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>omni_model</exec_depend>
  <exec_depend>omni_position_ctrl</exec_depend>
  <exec_depend>omni_attitude_ctrl</exec_depend>
  <exec_depend>omni_allocator</exec_depend>
  <exec_depend>omni_sim</exec_depend>
  <exec_depend>omni_harness</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>
  <exec_depend>python3-optuna</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
