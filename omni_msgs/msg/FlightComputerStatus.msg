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
