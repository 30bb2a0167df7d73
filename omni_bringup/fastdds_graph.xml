<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS defaults for the node graph's processes (omni_bringup.graph sets
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless it is set already).  ROS QoS (reliability,
  durability, history, depth: omni_ros/topics.py) still comes from the nodes; this only changes
  what ROS QoS does not cover.

  heartbeatPeriod 100 ms instead of Fast DDS's 3 s: a reliable writer learns what its readers have
  and repairs what they lack (a sample dropped by a full shared-memory port of a reader short of
  CPU) at each heartbeat.  With 3 s a lockstep step whose sample was dropped waited up to 3 s, and
  at the end of a flight the repair came after the writer had exited: an outside reader (a test's
  monitor) lost the tail.  The nodes wait at shutdown for their readers' acknowledgements
  (omni_ros.node_main), which now come within one period.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="omni_graph_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
