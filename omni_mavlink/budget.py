"""The link budget: what the bridge's streams need in bytes per second, against what the link carries.

A serial radio carries ``baud / 10`` bytes/s (8N1: ten bit times per byte); a UDP radio (a WiFi or
IP modem) is given as ``link.bandwidth_Bps``; plain UDP on a LAN is unlimited (capacity 0).  Each
direction is planned on its own (SiK-class radios share the air time, but both halves must fit in
any case).

Frame size: a MAVLink 2 frame is 10 header bytes + payload + 2 CRC bytes (+ 13 signature bytes when
signed).  The plan uses the full payload length of each message (the wire truncates trailing zeros,
so real frames are at most this long): the plan is an upper bound.

Uplink (bridge -> FC), by priority: setpoints at ``setpoint_rate_hz``, our HEARTBEAT, TIMESYNC
(our requests and the replies to the FC's, each at ``timesync_rate_hz``), a reserve of one
COMMAND_LONG per second; these must fit in ``max_utilisation`` x capacity or the configuration is
refused (:class:`~omni_model.params.ParameterError` naming every number).  ODOMETRY gets what is
left: its rate is decimated to fit.  Downlink (FC -> bridge): the telemetry the bridge asks for with
MAV_CMD_SET_MESSAGE_INTERVAL, scaled down together until it fits beside the FC's heartbeat, ACK and
STATUSTEXT reserve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from omni_model.params import ParameterError

HEADER_CRC_BYTES = 12
MIN_ODOMETRY_HZ = 1.0  # below this ODOMETRY is switched off rather than trickled
SIGNATURE_BYTES = 13
# Telemetry the bridge reads, by message id (the SET_MESSAGE_INTERVAL param1): (name, dialect class).
TELEMETRY = {31: ("ATTITUDE_QUATERNION", "MAVLink_attitude_quaternion_message"),
             105: ("HIGHRES_IMU", "MAVLink_highres_imu_message"),
             147: ("BATTERY_STATUS", "MAVLink_battery_status_message"),
             291: ("ESC_STATUS", "MAVLink_esc_status_message")}


def frame_bytes(module: Any, class_name: str, signed: bool) -> int:
    """The longest MAVLink 2 frame of a message of the dialect ``module``."""
    payload = getattr(module, class_name).unpacker.size
    return payload + HEADER_CRC_BYTES + (SIGNATURE_BYTES if signed else 0)


def serial_capacity_Bps(baud: int) -> float:
    """8N1: one start, eight data and one stop bit per byte."""
    return float(baud) / 10.0


@dataclass
class LinkPlan:
    capacity_Bps: float  # 0 = unlimited (no budget applies)
    max_utilisation: float
    signed: bool
    setpoint_Bps: float = 0.0
    fixed_Bps: float = 0.0  # heartbeat, timesync, command reserve
    odometry_rate_hz: float = 0.0
    odometry_Bps: float = 0.0
    downlink_Bps: float = 0.0
    telemetry_rates_hz: dict[int, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def uplink_Bps(self) -> float:
        return self.setpoint_Bps + self.fixed_Bps + self.odometry_Bps

    @property
    def limit_Bps(self) -> float:
        return self.capacity_Bps * self.max_utilisation if self.capacity_Bps > 0 else math.inf


def plan(params: Any, module: Any, capacity_Bps: float, signed: bool, esc_count: int = 8,
         max_utilisation: float = 0.65) -> LinkPlan:
    """The rates the bridge uses on a link of ``capacity_Bps`` (0 = unlimited).

    ``params``: :class:`omni_mavlink.bridge.BridgeParams` (the rates asked for).  Raises ParameterError
    when the setpoint stream and its companions alone do not fit.
    """
    size = {name: frame_bytes(module, cls, signed) for name, cls in (
        ("sp", "MAVLink_set_attitude_target_message"), ("odom", "MAVLink_odometry_message"),
        ("hb", "MAVLink_heartbeat_message"), ("ts", "MAVLink_timesync_message"),
        ("cmd", "MAVLink_command_long_message"), ("ack", "MAVLink_command_ack_message"),
        ("text", "MAVLink_statustext_message"))}
    out = LinkPlan(float(capacity_Bps), float(max_utilisation), bool(signed))
    p = params
    sp_Bps = p.setpoint_rate_hz * size["sp"]
    ts_Bps = 2.0 * p.timesync_rate_hz * size["ts"]
    fixed = p.heartbeat_rate_hz * size["hb"] + ts_Bps + 1.0 * size["cmd"]
    out.setpoint_Bps, out.fixed_Bps = sp_Bps, fixed
    limit = out.limit_Bps
    if sp_Bps + fixed > limit:
        raise ParameterError(
            f"link budget: setpoints {p.setpoint_rate_hz:g} Hz x {size['sp']} B = {sp_Bps:.0f} B/s + heartbeat, "
            f"timesync and command reserve {fixed:.0f} B/s = {sp_Bps + fixed:.0f} B/s exceed "
            f"{100 * max_utilisation:.0f} % of the link's {capacity_Bps:.0f} B/s ({limit:.0f} B/s"
            f"{', signed frames' if signed else ''}); lower mavlink.setpoint_rate_hz to at most "
            f"{max(0.0, (limit - fixed) / size['sp']):.1f} Hz or use a faster link")
    odom_rate = p.odometry_rate_hz
    if odom_rate > 0 and math.isfinite(limit):
        fits = max(0.0, (limit - sp_Bps - fixed) / size["odom"])
        if fits < odom_rate:
            fits = math.floor(fits * 10.0) / 10.0
            if fits < MIN_ODOMETRY_HZ:
                fits = 0.0  # a pose every few seconds helps no estimator: say so, send none
            out.notes.append(f"ODOMETRY {'off' if fits == 0 else 'decimated'}: {odom_rate:g} Hz asked, {fits:g} Hz "
                             f"sent; {size['odom']} B frames beside {sp_Bps + fixed:.0f} B/s of setpoints fit "
                             f"{100 * max_utilisation:.0f} % of {capacity_Bps:.0f} B/s")
            odom_rate = fits
    out.odometry_rate_hz = odom_rate
    out.odometry_Bps = odom_rate * size["odom"]
    # Downlink: the FC's heartbeat, an ACK and a STATUSTEXT per second, our TIMESYNC requests answered and
    # the FC's own requests, then the telemetry we ask for.
    esc_banks = max(1, math.ceil(esc_count / 4))
    wanted = {31: p.attitude_telemetry_hz, 105: p.imu_telemetry_hz, 147: p.battery_telemetry_hz,
              291: p.esc_telemetry_hz}
    tele_size = {mid: frame_bytes(module, TELEMETRY[mid][1], signed) * (esc_banks if mid == 291 else 1)
                 for mid in TELEMETRY}
    # Streams of at most 1 Hz (battery) are kept as asked; the fast ones are scaled down together.
    down_fixed = 1.0 * size["hb"] + size["ack"] + size["text"] + ts_Bps + sum(
        r * tele_size[m] for m, r in wanted.items() if r <= 1.0)
    tele_Bps = sum(r * tele_size[m] for m, r in wanted.items() if r > 1.0)
    rates = dict(wanted)
    if math.isfinite(limit) and down_fixed + tele_Bps > limit:
        room = max(0.0, limit - down_fixed)
        factor = room / tele_Bps if tele_Bps > 0 else 0.0
        rates = {m: (math.floor(r * factor * 10.0) / 10.0 if r > 1.0 else r) for m, r in wanted.items()}
        out.notes.append("telemetry scaled to {:.0f} % to fit the downlink: {}".format(
            100 * factor, ", ".join(f"{TELEMETRY[m][0]} {rates[m]:g} Hz" for m in rates)))
    out.telemetry_rates_hz = rates
    out.downlink_Bps = down_fixed + sum(rates[m] * tele_size[m] for m in rates if wanted[m] > 1.0)
    return out


def describe(plan_: LinkPlan) -> str:
    if plan_.capacity_Bps <= 0:
        return "link capacity not limited (UDP): no budget applied"
    return (f"link budget: uplink {plan_.uplink_Bps:.0f} B/s ({100 * plan_.uplink_Bps / plan_.capacity_Bps:.0f} % of "
            f"{plan_.capacity_Bps:.0f} B/s: setpoints {plan_.setpoint_Bps:.0f}, ODOMETRY {plan_.odometry_rate_hz:g} Hz "
            f"{plan_.odometry_Bps:.0f}, heartbeat/timesync/commands {plan_.fixed_Bps:.0f}), downlink "
            f"{plan_.downlink_Bps:.0f} B/s ({100 * plan_.downlink_Bps / plan_.capacity_Bps:.0f} %)")
