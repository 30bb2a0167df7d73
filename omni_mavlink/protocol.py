"""MAVLink constants the bridge and the endpoint share (values from upstream common.xml / PX4)."""

from __future__ import annotations

# HEARTBEAT
MAV_TYPE_GENERIC = 0
MAV_TYPE_GCS = 6
MAV_TYPE_HEXAROTOR = 13
MAV_TYPE_OCTOROTOR = 14
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_NAMES = {0: "MAV_AUTOPILOT_GENERIC", 3: "MAV_AUTOPILOT_ARDUPILOTMEGA", 8: "MAV_AUTOPILOT_INVALID",
                       12: "MAV_AUTOPILOT_PX4"}
# HEARTBEAT.type values ArduPilot runs ArduCopter on (MAV_TYPE: quad, coaxial, heli, hexa, octo, tri, dodeca,
# decarotor).
ARDUCOPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191

# Commands and results
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
# Message ids the bridge asks the FC to stream (MAV_CMD_SET_MESSAGE_INTERVAL param1).
MSG_ID_HEARTBEAT = 0
MSG_ID_ATTITUDE_QUATERNION = 31
MSG_ID_HIGHRES_IMU = 105
MSG_ID_BATTERY_STATUS = 147
MSG_ID_ESC_STATUS = 291
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
COMMAND_NAMES = {176: "MAV_CMD_DO_SET_MODE", 400: "MAV_CMD_COMPONENT_ARM_DISARM", 511: "MAV_CMD_SET_MESSAGE_INTERVAL"}

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6

# SET_ATTITUDE_TARGET.type_mask
TYPEMASK_BODY_ROLL_RATE_IGNORE = 1
TYPEMASK_BODY_PITCH_RATE_IGNORE = 2
TYPEMASK_BODY_YAW_RATE_IGNORE = 4
TYPEMASK_BODY_RATES_IGNORE = 1 | 2 | 4
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128

# ODOMETRY
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
MAV_ESTIMATOR_TYPE_VISION = 2

# PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31 (px4_custom_mode.h).
PX4_MAIN_MANUAL = 1
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_LAND = 6
PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def px4_mode_name(custom_mode: int) -> str:
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    name = PX4_MAIN_NAMES.get(main, f"MODE{main}")
    if main == PX4_MAIN_AUTO and sub:
        name += "." + PX4_AUTO_SUB_NAMES.get(sub, str(sub))
    return name


def px4_main_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 16) & 0xFF


# ArduCopter custom_mode numbers (ArduCopter mode.h): not PX4's -- 4 is GUIDED here, 6 is RTL.
ARDUCOPTER_GUIDED = 4
ARDUCOPTER_LAND = 9
ARDUCOPTER_MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                         7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
                         16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
                         21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
                         26: "AUTOROTATE", 27: "AUTO_RTL"}


def arducopter_mode_name(custom_mode: int) -> str:
    return ARDUCOPTER_MODE_NAMES.get(int(custom_mode), f"MODE{int(custom_mode)}")


def autopilot_name(autopilot: int) -> str:
    return MAV_AUTOPILOT_NAMES.get(int(autopilot), f"MAV_AUTOPILOT {int(autopilot)}")
