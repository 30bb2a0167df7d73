<?xml version="1.0"?>
<!--
  The project's MAVLink dialect: only the messages omni_mavlink sends or reads.

  Why a dialect of our own: the dialects shipped with pymavlink 2.4.50 on PyPI come from a fork whose
  SET_ATTITUDE_TARGET lacks the upstream extension field `thrust_body` (and which has no ESC_STATUS).
  Every message below is declared with the field names, types and order of the upstream common.xml
  (mavlink/mavlink), so CRC_EXTRA (computed from the message name and the non-extension fields) and
  the wire layout are identical to upstream; extension fields follow <extensions/> as upstream and
  travel only in MAVLink 2 frames.  Descriptions are short summaries written for this project.
  Enum entries listed are the subset the code uses; their values are upstream's.
-->
<mavlink>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="MAV_TYPE">
      <description>Vehicle or component type (subset).</description>
      <entry value="0" name="MAV_TYPE_GENERIC"><description>Generic micro air vehicle.</description></entry>
      <entry value="2" name="MAV_TYPE_QUADROTOR"><description>Quadrotor.</description></entry>
      <entry value="6" name="MAV_TYPE_GCS"><description>Ground control station.</description></entry>
      <entry value="13" name="MAV_TYPE_HEXAROTOR"><description>Hexarotor.</description></entry>
      <entry value="14" name="MAV_TYPE_OCTOROTOR"><description>Octorotor.</description></entry>
      <entry value="18" name="MAV_TYPE_ONBOARD_CONTROLLER"><description>Onboard companion controller.</description></entry>
    </enum>
    <enum name="MAV_AUTOPILOT">
      <description>Autopilot class (subset).</description>
      <entry value="0" name="MAV_AUTOPILOT_GENERIC"><description>Generic autopilot.</description></entry>
      <entry value="8" name="MAV_AUTOPILOT_INVALID"><description>Not a flight controller.</description></entry>
      <entry value="12" name="MAV_AUTOPILOT_PX4"><description>PX4 autopilot.</description></entry>
    </enum>
    <enum name="MAV_MODE_FLAG" bitmask="true">
      <description>HEARTBEAT.base_mode bits.</description>
      <entry value="1" name="MAV_MODE_FLAG_CUSTOM_MODE_ENABLED"><description>custom_mode is valid.</description></entry>
      <entry value="4" name="MAV_MODE_FLAG_AUTO_ENABLED"><description>Autonomous mode.</description></entry>
      <entry value="8" name="MAV_MODE_FLAG_GUIDED_ENABLED"><description>Guided mode.</description></entry>
      <entry value="128" name="MAV_MODE_FLAG_SAFETY_ARMED"><description>Motors armed.</description></entry>
    </enum>
    <enum name="MAV_STATE">
      <description>System status.</description>
      <entry value="0" name="MAV_STATE_UNINIT"><description>Uninitialised.</description></entry>
      <entry value="1" name="MAV_STATE_BOOT"><description>Booting.</description></entry>
      <entry value="2" name="MAV_STATE_CALIBRATING"><description>Calibrating.</description></entry>
      <entry value="3" name="MAV_STATE_STANDBY"><description>Grounded, ready.</description></entry>
      <entry value="4" name="MAV_STATE_ACTIVE"><description>Motors engaged, flying.</description></entry>
      <entry value="5" name="MAV_STATE_CRITICAL"><description>Failsafe running, still in control.</description></entry>
      <entry value="6" name="MAV_STATE_EMERGENCY"><description>Lost control, mayday.</description></entry>
      <entry value="7" name="MAV_STATE_POWEROFF"><description>Shutting down.</description></entry>
      <entry value="8" name="MAV_STATE_FLIGHT_TERMINATION"><description>Terminating flight.</description></entry>
    </enum>
    <enum name="MAV_COMPONENT">
      <description>Component ids (subset).</description>
      <entry value="1" name="MAV_COMP_ID_AUTOPILOT1"><description>Autopilot.</description></entry>
      <entry value="191" name="MAV_COMP_ID_ONBOARD_COMPUTER"><description>Onboard (companion) computer.</description></entry>
    </enum>
    <enum name="MAV_CMD">
      <description>Commands (subset).</description>
      <entry value="176" name="MAV_CMD_DO_SET_MODE"><description>Set mode: param1 base mode, param2 custom main mode, param3 custom sub mode.</description></entry>
      <entry value="400" name="MAV_CMD_COMPONENT_ARM_DISARM"><description>Arm (param1 = 1) or disarm (0); param2 = 21196 forces.</description></entry>
      <entry value="511" name="MAV_CMD_SET_MESSAGE_INTERVAL"><description>param1 message id, param2 interval in us.</description></entry>
      <entry value="512" name="MAV_CMD_REQUEST_MESSAGE"><description>param1 message id.</description></entry>
    </enum>
    <enum name="MAV_RESULT">
      <description>Result of a command.</description>
      <entry value="0" name="MAV_RESULT_ACCEPTED"><description>Accepted and executed.</description></entry>
      <entry value="1" name="MAV_RESULT_TEMPORARILY_REJECTED"><description>Valid but not now.</description></entry>
      <entry value="2" name="MAV_RESULT_DENIED"><description>Refused.</description></entry>
      <entry value="3" name="MAV_RESULT_UNSUPPORTED"><description>Unknown command.</description></entry>
      <entry value="4" name="MAV_RESULT_FAILED"><description>Executed but failed.</description></entry>
      <entry value="5" name="MAV_RESULT_IN_PROGRESS"><description>Still running.</description></entry>
      <entry value="6" name="MAV_RESULT_CANCELLED"><description>Cancelled.</description></entry>
    </enum>
    <enum name="MAV_SEVERITY">
      <description>STATUSTEXT severity (RFC 5424).</description>
      <entry value="0" name="MAV_SEVERITY_EMERGENCY"><description>Emergency.</description></entry>
      <entry value="1" name="MAV_SEVERITY_ALERT"><description>Alert.</description></entry>
      <entry value="2" name="MAV_SEVERITY_CRITICAL"><description>Critical.</description></entry>
      <entry value="3" name="MAV_SEVERITY_ERROR"><description>Error.</description></entry>
      <entry value="4" name="MAV_SEVERITY_WARNING"><description>Warning.</description></entry>
      <entry value="5" name="MAV_SEVERITY_NOTICE"><description>Notice.</description></entry>
      <entry value="6" name="MAV_SEVERITY_INFO"><description>Info.</description></entry>
      <entry value="7" name="MAV_SEVERITY_DEBUG"><description>Debug.</description></entry>
    </enum>
    <enum name="MAV_FRAME">
      <description>Coordinate frames (subset).</description>
      <entry value="1" name="MAV_FRAME_LOCAL_NED"><description>Local north-east-down.</description></entry>
      <entry value="12" name="MAV_FRAME_BODY_FRD"><description>Body forward-right-down.</description></entry>
      <entry value="20" name="MAV_FRAME_LOCAL_FRD"><description>Local forward-right-down.</description></entry>
    </enum>
    <enum name="MAV_ESTIMATOR_TYPE">
      <description>Estimator source of an ODOMETRY (subset).</description>
      <entry value="0" name="MAV_ESTIMATOR_TYPE_UNKNOWN"><description>Unknown.</description></entry>
      <entry value="2" name="MAV_ESTIMATOR_TYPE_VISION"><description>Computer vision / motion capture pose.</description></entry>
      <entry value="3" name="MAV_ESTIMATOR_TYPE_VIO"><description>Visual-inertial.</description></entry>
      <entry value="6" name="MAV_ESTIMATOR_TYPE_MOCAP"><description>Motion capture.</description></entry>
    </enum>
    <enum name="ATTITUDE_TARGET_TYPEMASK" bitmask="true">
      <description>SET_ATTITUDE_TARGET.type_mask: set bits mark ignored inputs, except THRUST_BODY_SET.</description>
      <entry value="1" name="ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE"><description>Ignore body roll rate.</description></entry>
      <entry value="2" name="ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE"><description>Ignore body pitch rate.</description></entry>
      <entry value="4" name="ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE"><description>Ignore body yaw rate.</description></entry>
      <entry value="32" name="ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET"><description>Use thrust_body instead of the scalar thrust.</description></entry>
      <entry value="64" name="ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE"><description>Ignore throttle.</description></entry>
      <entry value="128" name="ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE"><description>Ignore attitude.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="0" name="HEARTBEAT">
      <description>Presence of a system or component (1 Hz).</description>
      <field type="uint8_t" name="type" enum="MAV_TYPE">Vehicle or component type.</field>
      <field type="uint8_t" name="autopilot" enum="MAV_AUTOPILOT">Autopilot class; INVALID for non-autopilots.</field>
      <field type="uint8_t" name="base_mode" enum="MAV_MODE_FLAG">Mode bitmap.</field>
      <field type="uint32_t" name="custom_mode">Autopilot-specific mode (PX4: main mode in bits 16-23).</field>
      <field type="uint8_t" name="system_status" enum="MAV_STATE">System status.</field>
      <field type="uint8_t_mavlink_version" name="mavlink_version">MAVLink version (filled in by the protocol).</field>
    </message>
    <message id="31" name="ATTITUDE_QUATERNION">
      <description>Attitude, NED/FRD, as a quaternion.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since boot.</field>
      <field type="float" name="q1">w</field>
      <field type="float" name="q2">x</field>
      <field type="float" name="q3">y</field>
      <field type="float" name="q4">z</field>
      <field type="float" name="rollspeed" units="rad/s">Roll rate.</field>
      <field type="float" name="pitchspeed" units="rad/s">Pitch rate.</field>
      <field type="float" name="yawspeed" units="rad/s">Yaw rate.</field>
      <extensions/>
      <field type="float[4]" name="repr_offset_q">Display rotation offset (w, x, y, z).</field>
    </message>
    <message id="76" name="COMMAND_LONG">
      <description>A command with up to seven parameters.</description>
      <field type="uint8_t" name="target_system">Target system.</field>
      <field type="uint8_t" name="target_component">Target component, 0 for all.</field>
      <field type="uint16_t" name="command" enum="MAV_CMD">Command id.</field>
      <field type="uint8_t" name="confirmation">0 first transmission, then 1-255 for retransmissions.</field>
      <field type="float" name="param1">Parameter 1.</field>
      <field type="float" name="param2">Parameter 2.</field>
      <field type="float" name="param3">Parameter 3.</field>
      <field type="float" name="param4">Parameter 4.</field>
      <field type="float" name="param5">Parameter 5.</field>
      <field type="float" name="param6">Parameter 6.</field>
      <field type="float" name="param7">Parameter 7.</field>
    </message>
    <message id="77" name="COMMAND_ACK">
      <description>Result of a command.</description>
      <field type="uint16_t" name="command" enum="MAV_CMD">Command id acknowledged.</field>
      <field type="uint8_t" name="result" enum="MAV_RESULT">Result.</field>
      <extensions/>
      <field type="uint8_t" name="progress" units="%">Progress when IN_PROGRESS.</field>
      <field type="int32_t" name="result_param2">Command-specific reason.</field>
      <field type="uint8_t" name="target_system">System that sent the command.</field>
      <field type="uint8_t" name="target_component">Component that sent the command.</field>
    </message>
    <message id="82" name="SET_ATTITUDE_TARGET">
      <description>Attitude / body-rate / thrust setpoint from an external controller.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since boot.</field>
      <field type="uint8_t" name="target_system">Target system.</field>
      <field type="uint8_t" name="target_component">Target component.</field>
      <field type="uint8_t" name="type_mask" enum="ATTITUDE_TARGET_TYPEMASK">Ignored inputs bitmap.</field>
      <field type="float[4]" name="q">Attitude quaternion (w, x, y, z), LOCAL_NED to BODY_FRD.</field>
      <field type="float" name="body_roll_rate" units="rad/s">Body roll rate.</field>
      <field type="float" name="body_pitch_rate" units="rad/s">Body pitch rate.</field>
      <field type="float" name="body_yaw_rate" units="rad/s">Body yaw rate.</field>
      <field type="float" name="thrust">Collective thrust, normalised 0..1 (-1..1 if reversible).</field>
      <extensions/>
      <field type="float[3]" name="thrust_body">3-D thrust setpoint in the body FRD frame, normalised to -1..1.</field>
    </message>
    <message id="83" name="ATTITUDE_TARGET">
      <description>The attitude / rate / thrust setpoint the autopilot is following.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Time since boot.</field>
      <field type="uint8_t" name="type_mask" enum="ATTITUDE_TARGET_TYPEMASK">Ignored inputs bitmap.</field>
      <field type="float[4]" name="q">Attitude quaternion (w, x, y, z).</field>
      <field type="float" name="body_roll_rate" units="rad/s">Body roll rate.</field>
      <field type="float" name="body_pitch_rate" units="rad/s">Body pitch rate.</field>
      <field type="float" name="body_yaw_rate" units="rad/s">Body yaw rate.</field>
      <field type="float" name="thrust">Collective thrust, normalised.</field>
    </message>
    <message id="105" name="HIGHRES_IMU">
      <description>IMU readings, SI units, body FRD.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
      <field type="float" name="xacc" units="m/s/s">x acceleration.</field>
      <field type="float" name="yacc" units="m/s/s">y acceleration.</field>
      <field type="float" name="zacc" units="m/s/s">z acceleration.</field>
      <field type="float" name="xgyro" units="rad/s">x rate.</field>
      <field type="float" name="ygyro" units="rad/s">y rate.</field>
      <field type="float" name="zgyro" units="rad/s">z rate.</field>
      <field type="float" name="xmag" units="gauss">x magnetic field.</field>
      <field type="float" name="ymag" units="gauss">y magnetic field.</field>
      <field type="float" name="zmag" units="gauss">z magnetic field.</field>
      <field type="float" name="abs_pressure" units="hPa">Absolute pressure.</field>
      <field type="float" name="diff_pressure" units="hPa">Differential pressure.</field>
      <field type="float" name="pressure_alt">Pressure altitude.</field>
      <field type="float" name="temperature" units="degC">Temperature.</field>
      <field type="uint16_t" name="fields_updated">Bitmap of updated fields.</field>
      <extensions/>
      <field type="uint8_t" name="id" instance="true">IMU id.</field>
    </message>
    <message id="111" name="TIMESYNC">
      <description>Time synchronisation request (tc1 = 0) or response.</description>
      <field type="int64_t" name="tc1" units="ns">Responder time; 0 in a request.</field>
      <field type="int64_t" name="ts1" units="ns">Requester time, mirrored in the response.</field>
      <extensions/>
      <field type="uint8_t" name="target_system">Target system.</field>
      <field type="uint8_t" name="target_component">Target component.</field>
    </message>
    <message id="147" name="BATTERY_STATUS">
      <description>Battery state.</description>
      <field type="uint8_t" name="id" instance="true">Battery id.</field>
      <field type="uint8_t" name="battery_function">Battery function.</field>
      <field type="uint8_t" name="type">Chemistry.</field>
      <field type="int16_t" name="temperature" units="cdegC">Temperature; INT16_MAX unknown.</field>
      <field type="uint16_t[10]" name="voltages" units="mV">Cell voltages; total in cell 0 if cells unknown.</field>
      <field type="int16_t" name="current_battery" units="cA">Current; -1 unknown.</field>
      <field type="int32_t" name="current_consumed" units="mAh">Consumed charge; -1 unknown.</field>
      <field type="int32_t" name="energy_consumed" units="hJ">Consumed energy; -1 unknown.</field>
      <field type="int8_t" name="battery_remaining" units="%">Remaining; -1 unknown.</field>
      <extensions/>
      <field type="int32_t" name="time_remaining" units="s">Remaining time.</field>
      <field type="uint8_t" name="charge_state">Charge state.</field>
      <field type="uint16_t[4]" name="voltages_ext" units="mV">Cells 11-14.</field>
      <field type="uint8_t" name="mode">Battery mode.</field>
      <field type="uint32_t" name="fault_bitmask">Faults.</field>
    </message>
    <message id="253" name="STATUSTEXT">
      <description>Status text.</description>
      <field type="uint8_t" name="severity" enum="MAV_SEVERITY">Severity.</field>
      <field type="char[50]" name="text">Text, UTF-8, not necessarily NUL-terminated.</field>
      <extensions/>
      <field type="uint16_t" name="id">Chunked message id; 0 single chunk.</field>
      <field type="uint8_t" name="chunk_seq">Chunk index.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>ESC data for up to four ESCs starting at index.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Motor speed, negative when reversed.</field>
      <field type="float[4]" name="voltage" units="V">ESC voltage.</field>
      <field type="float[4]" name="current" units="A">ESC current.</field>
    </message>
    <message id="331" name="ODOMETRY">
      <description>Odometry (pose, twist, covariances); REP 147 style.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
      <field type="uint8_t" name="frame_id" enum="MAV_FRAME">Pose frame.</field>
      <field type="uint8_t" name="child_frame_id" enum="MAV_FRAME">Twist frame.</field>
      <field type="float" name="x" units="m">x position.</field>
      <field type="float" name="y" units="m">y position.</field>
      <field type="float" name="z" units="m">z position.</field>
      <field type="float[4]" name="q">Quaternion (w, x, y, z).</field>
      <field type="float" name="vx" units="m/s">x velocity.</field>
      <field type="float" name="vy" units="m/s">y velocity.</field>
      <field type="float" name="vz" units="m/s">z velocity.</field>
      <field type="float" name="rollspeed" units="rad/s">Roll rate.</field>
      <field type="float" name="pitchspeed" units="rad/s">Pitch rate.</field>
      <field type="float" name="yawspeed" units="rad/s">Yaw rate.</field>
      <field type="float[21]" name="pose_covariance">Pose covariance upper triangle; NaN first if unknown.</field>
      <field type="float[21]" name="velocity_covariance">Twist covariance upper triangle; NaN first if unknown.</field>
      <extensions/>
      <field type="uint8_t" name="reset_counter">Estimate reset counter.</field>
      <field type="uint8_t" name="estimator_type" enum="MAV_ESTIMATOR_TYPE">Estimator type.</field>
      <field type="int8_t" name="quality" units="%">Quality; -1 failed, 0 unknown.</field>
    </message>
  </messages>
</mavlink>
