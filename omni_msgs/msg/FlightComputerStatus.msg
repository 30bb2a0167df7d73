# Link and state of the (real or emulated) flight computer, as seen by the MAVLink bridge.

# stamp: the time this status was assembled on the offboard side. frame_id: empty.
std_msgs/Header header

# True while heartbeats from the flight computer arrive within the link timeout.
bool connected

# True when the flight computer reports its motors armed.
bool armed

# Flight mode reported by the flight computer (free text, e.g. "OFFBOARD").
string mode

# Battery voltage, V.
float64 battery_voltage_v

# Estimated one-way link latency, s.
float64 link_latency_s

# Number of MAVLink frames received since start, count.
uint64 frames_received

# Number of frames dropped as bad (CRC or parse error), count.
uint64 frames_bad

# Text of the most recent STATUSTEXT message from the flight computer; empty if none.
string last_status_text

# Autopilot named by the flight computer's HEARTBEAT (e.g. "MAV_AUTOPILOT_PX4"); empty before it.
string autopilot

# The bridge's state (waiting_heartbeat, streaming, set_mode, arming, active, refused, released,
# link_lost): "released" = the flight computer left offboard or disarmed (pilot, RC, failsafe);
# the bridge then sends no mode or arming command until the operator asks.
string bridge_state
# Why the bridge is in that state (free text); empty when nominal.
string bridge_reason

# True while an OFFBOARD (GUIDED) of the operator's was accepted and not left since.
bool engaged

# Setpoints (SET_ATTITUDE_TARGET) sent since start, count.
uint64 setpoints_sent

# Flight computer clock minus the bridge's clock from TIMESYNC (least round trip of the last 32), s;
# 0 until the first reply.
float64 timesync_offset_s
# Round trip of the TIMESYNC sample the offset comes from, s; 0 until the first reply.
float64 timesync_rtt_s

# Link budget: capacity per direction, B/s (0 = not limited).
float64 link_capacity_bytes_per_s
# What the bridge plans to send (setpoints, odometry, heartbeat), B/s.
float64 link_planned_bytes_per_s
# What the bridge sent over the last second, B/s.
float64 link_bytes_per_s
# The ODOMETRY rate the budget allows, Hz.
float64 odometry_rate_hz

# Frames dropped, by reason (same length): bad_frame, unknown_message, bad_signature,
# replayed_timestamp, stale_new_stream, unsigned, foreign_address, not_from_flight_computer,
# before_flight_computer_heartbeat,
# ack_for_another_system, ack_unexpected, esc_index_out_of_range, non_finite_telemetry,
# timesync_reply_unknown, timesync_request_rate_limited.
string[] rejected_reasons
# Frames dropped for the reason at the same index of rejected_reasons, count.
uint64[] rejected_counts
