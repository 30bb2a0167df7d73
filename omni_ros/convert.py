"""Messages <-> core records, at the node boundary only.

Conventions (omni_model.rotation): cores hold quaternions as (w, x, y, z) body -> world;
ROS messages as (x, y, z, w).  Every ``*_from_msg`` returns ``None`` for a message with a
non-finite field (or a zero quaternion) instead of raising: node callbacks drop and count
such messages (STYLE item 4), they never pass them on.

Times: a message stamp is integer nanoseconds; :func:`stamp_ns` / :func:`to_time` convert
from seconds by rounding to the nanosecond so that lockstep stamps computed from step counts
compare exactly.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Vector3, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from omni_ros.topics import BODY_FRAME, WORLD_FRAME
from omni_model.rotation import quat_from_ros, quat_to_ros
from omni_model.state import Reference, RigidBodyState

NS = 1_000_000_000


# -- time --------------------------------------------------------------------
def stamp_ns(t_s: float) -> int:
    """Seconds -> integer nanoseconds (rounded)."""
    return int(round(t_s * NS))


def to_time(t_s: float | int, *, is_ns: bool = False) -> Time:
    """A builtin_interfaces/Time from seconds (or nanoseconds with ``is_ns``)."""
    ns = int(t_s) if is_ns else stamp_ns(float(t_s))
    return Time(sec=ns // NS, nanosec=ns % NS)


def time_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def time_s(stamp: Time) -> float:
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


# -- frames --------------------------------------------------------------------
def frame_mismatch(msg: Any, topic_name: str) -> str | None:
    """Why ``msg``'s frame ids do not match what omni_ros.topics gives ``topic_name`` (None: they do).

    Odometry also carries its ``child_frame_id``, which must be the body frame.
    """
    from omni_ros.topics import topic

    expected = topic(topic_name).frame
    got = msg.header.frame_id
    if expected and got != expected:
        return f"frame_id {got!r}, expected {expected!r}"
    child = getattr(msg, "child_frame_id", None)
    if child is not None and child != BODY_FRAME:
        return f"child_frame_id {child!r}, expected {BODY_FRAME!r}"
    return None


# -- small pieces ------------------------------------------------------------
def _vec(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _set_vec(target: Any, v: Sequence[float]) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def _set_quat(target: Any, q_wxyz: Sequence[float]) -> None:
    target.x, target.y, target.z, target.w = quat_to_ros(np.asarray(q_wxyz, dtype=float))


def _quat(msg_q: Any) -> np.ndarray | None:
    """ROS quaternion -> core (w, x, y, z), or None if non-finite or zero."""
    raw = (msg_q.x, msg_q.y, msg_q.z, msg_q.w)
    if not all(math.isfinite(c) for c in raw):
        return None
    try:
        return quat_from_ros(*raw)
    except ValueError:
        return None


def finite(*arrays: Iterable[float] | np.ndarray | float) -> bool:
    """True when every element of every argument is finite."""
    for a in arrays:
        if not np.all(np.isfinite(np.asarray(a, dtype=float))):
            return False
    return True


# -- pose (mocap) --------------------------------------------------------------
def pose_msg(t_s: float, position_m: Sequence[float], q_wxyz: Sequence[float], frame: str = WORLD_FRAME) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = frame
    _set_vec(msg.pose.position, position_m)
    _set_quat(msg.pose.orientation, q_wxyz)
    return msg


def pose_from_msg(msg: PoseStamped) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(capture time s, position m, quaternion (w,x,y,z)) or None when not finite."""
    p = _vec(msg.pose.position)
    q = _quat(msg.pose.orientation)
    if q is None or not finite(p):
        return None
    return time_s(msg.header.stamp), p, q


# -- odometry (state estimate, ground truth) -----------------------------------
def odometry_msg(t_s: float, state: RigidBodyState) -> Odometry:
    """Odometry of a core state: twist.linear in world (m/s), twist.angular in body (rad/s)."""
    msg = Odometry()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = BODY_FRAME
    _set_vec(msg.pose.pose.position, state.position_m)
    _set_quat(msg.pose.pose.orientation, state.quaternion)
    _set_vec(msg.twist.twist.linear, state.velocity_m_s)
    _set_vec(msg.twist.twist.angular, state.angular_velocity_rad_s)
    return msg


def state_from_odometry(msg: Odometry) -> tuple[float, RigidBodyState] | None:
    q = _quat(msg.pose.pose.orientation)
    p = _vec(msg.pose.pose.position)
    v = _vec(msg.twist.twist.linear)
    w = _vec(msg.twist.twist.angular)
    if q is None or not finite(p, v, w):
        return None
    return time_s(msg.header.stamp), RigidBodyState(p, v, q, w)


# -- reference -------------------------------------------------------------------
def full_state_msg(ref: Reference, stamp_s: float | None = None) -> Any:
    from omni_msgs.msg import FullState

    msg = FullState()
    msg.header.stamp = to_time(ref.time_s if stamp_s is None else stamp_s)
    msg.header.frame_id = WORLD_FRAME
    _set_vec(msg.position, ref.position_m)
    _set_vec(msg.velocity, ref.velocity_m_s)
    _set_vec(msg.acceleration, ref.acceleration_m_s2)
    _set_quat(msg.orientation, ref.quaternion)
    _set_vec(msg.angular_velocity, ref.angular_velocity_rad_s)
    _set_vec(msg.angular_acceleration, ref.angular_acceleration_rad_s2)
    return msg


def reference_from_msg(msg: Any) -> Reference | None:
    q = _quat(msg.orientation)
    parts = [_vec(msg.position), _vec(msg.velocity), _vec(msg.acceleration),
             _vec(msg.angular_velocity), _vec(msg.angular_acceleration)]
    if q is None or not finite(*parts):
        return None
    return Reference(time_s(msg.header.stamp), parts[0], parts[1], parts[2], q, parts[3], parts[4])


# -- commands ----------------------------------------------------------------------
def vector3_msg(t_s: float, v: Sequence[float], frame: str = BODY_FRAME) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = frame
    _set_vec(msg.vector, v)
    return msg


def vector3_from_msg(msg: Vector3Stamped) -> tuple[float, np.ndarray] | None:
    v = _vec(msg.vector)
    if not finite(v):
        return None
    return time_s(msg.header.stamp), v


def wrench_msg(t_s: float, wrench: Sequence[float]) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = BODY_FRAME
    _set_vec(msg.wrench.force, wrench[:3])
    _set_vec(msg.wrench.torque, wrench[3:6])
    return msg


# -- imu -----------------------------------------------------------------------------
def imu_msg(t_s: float, omega_body: Sequence[float], accel_body: Sequence[float] | None = None) -> Imu:
    """Gyro sample; orientation not provided (covariance[0] = -1 per sensor_msgs/Imu)."""
    msg = Imu()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = BODY_FRAME
    msg.orientation_covariance[0] = -1.0
    _set_vec(msg.angular_velocity, omega_body)
    if accel_body is None:
        msg.linear_acceleration_covariance[0] = -1.0
    else:
        _set_vec(msg.linear_acceleration, accel_body)
    return msg


def omega_from_imu(msg: Imu) -> tuple[float, np.ndarray] | None:
    w = _vec(msg.angular_velocity)
    if not finite(w):
        return None
    return time_s(msg.header.stamp), w


# -- rotors ----------------------------------------------------------------------------
def rotor_command_msg(t_s: float, result: Any) -> Any:
    """RotorCommand of an allocator AllocationResult (rotor_speed, rotor_thrust, bias, ...)."""
    from omni_msgs.msg import RotorCommand

    msg = RotorCommand()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = BODY_FRAME
    msg.speed_cmd_rad_s = [float(x) for x in result.rotor_speed]
    msg.thrust_cmd_n = [float(x) for x in result.rotor_thrust]
    msg.bias_n = [float(x) for x in np.atleast_1d(result.bias)]
    msg.reversal_locked = [bool(x) for x in result.reversal_locked]
    msg.hysteresis_s = float(result.hysteresis_s)
    msg.saturated = bool(result.saturated)
    msg.scale = float(result.scale)
    w = np.asarray(result.wrench, dtype=float)
    _set_vec(msg.wrench_achieved.force, w[:3])
    _set_vec(msg.wrench_achieved.torque, w[3:6])
    return msg


def rotor_speeds_from_command(msg: Any, rotor_count: int) -> tuple[float, np.ndarray] | None:
    """(stamp s, signed speeds rad/s) or None when non-finite or of the wrong length."""
    speeds = np.asarray(msg.speed_cmd_rad_s, dtype=float)
    if speeds.shape != (rotor_count,) or not finite(speeds):
        return None
    return time_s(msg.header.stamp), speeds


def rotor_state_msg(t_s: float, speed_rad_s: Sequence[float], thrust_n: Sequence[float],
                    open_loop: Sequence[bool]) -> Any:
    from omni_msgs.msg import RotorState

    msg = RotorState()
    msg.header.stamp = to_time(t_s)
    msg.header.frame_id = BODY_FRAME
    msg.speed_rad_s = [float(x) for x in speed_rad_s]
    msg.thrust_n = [float(x) for x in thrust_n]
    msg.open_loop = [bool(x) for x in open_loop]
    return msg


def rotor_speeds_from_state(msg: Any, rotor_count: int) -> tuple[float, np.ndarray] | None:
    speeds = np.asarray(msg.speed_rad_s, dtype=float)
    if speeds.shape != (rotor_count,) or not finite(speeds):
        return None
    return time_s(msg.header.stamp), speeds


def vector3(v: Sequence[float]) -> Vector3:
    out = Vector3()
    _set_vec(out, v)
    return out
