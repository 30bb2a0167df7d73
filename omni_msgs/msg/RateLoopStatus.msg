# Health of the onboard rate loop (angular-velocity control and allocation).

# stamp: the sample time of the tick this status describes. frame_id: empty.
std_msgs/Header header

# Number of rate-loop ticks executed since start, count.
uint64 ticks

# Number of ticks that finished after their deadline (one period), count.
uint64 missed_deadlines

# Number of input messages rejected (stale, non-finite or out of range), count.
uint64 rejected_inputs

# True while the loop holds the safe output (inputs missing or invalid) instead of tracking.
bool safe_hold

# Human-readable reason for safe_hold or the last rejection; empty when nominal.
string reason

# Wall-clock compute time of this tick, s.
float64 compute_time_s

# True while the loop runs below deadline.min_rate_fraction of its nominal rate over
# deadline.window_s of wall time (realtime only; always false in lockstep).
bool degraded

# Tick rate over the last deadline window (wall time), Hz; the nominal rate in lockstep.
float64 rate_hz

# Total wall time spent DEGRADED since start, s.
float64 degraded_s

# The rotor the loop's fault detection (rate_loop fault.enabled) found failed and dropped from the
# allocation, 1-based; 0: none.
uint8 fault_rotor

# Its fault: stop, stuck, no-reverse (from ESC telemetry) or thrust-loss (from the torque residual);
# empty: none.
string fault_kind

# The detector that found it: esc or residual; empty: none.
string fault_source

# Onboard time of the detection, s; NaN: none.
float64 fault_detected_s
