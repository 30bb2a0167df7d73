# Measured (or simulated) state of every rotor. Arrays have one entry per rotor, in the
# rotor order of the vehicle geometry.

# stamp: the sample time of the measurement. frame_id: "base_link".
std_msgs/Header header

# Measured rotor speed, rad/s, signed with the same convention as
# RotorCommand.speed_cmd_rad_s (positive speed = positive thrust).
float64[] speed_rad_s

# Thrust estimated from the measured speed with the rotor model, N, signed along the
# rotor's thrust axis.
float64[] thrust_n

# True for a rotor spinning below its closed-loop speed, where the ESC commutates open loop
# (no speed feedback; e.g. while it passes through zero during a reversal).
bool[] open_loop
