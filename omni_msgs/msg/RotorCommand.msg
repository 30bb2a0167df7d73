# Per-rotor command of the onboard rate loop (angular-velocity law and control allocation).
# Every array has one entry per rotor, in the rotor order of the vehicle geometry.

# stamp: the sample time of the rate-loop tick that computed this command.
# frame_id: "base_link" (the body frame the wrench is expressed in).
std_msgs/Header header

# Commanded rotor speed, rad/s, signed: positive speed gives positive thrust along the
# rotor's thrust axis, negative speed reverses the rotor.
float64[] speed_cmd_rad_s

# Commanded rotor thrust, N, signed along the rotor's thrust axis (positive = positive thrust).
float64[] thrust_cmd_n

# Null-space biases phi_1, phi_2, ..., N: the coefficients of the null-space basis of the
# thrust/torque map added to the minimum-norm allocation (one entry per null-space dimension,
# not per rotor).
float64[] bias_n

# True for a rotor that reversed its direction within the last hysteresis_s seconds and so
# may not reverse again yet.
bool[] reversal_locked

# The reversal hysteresis time tau_hyst actually used this tick, s.
float64 hysteresis_s

# True when at least one rotor command hit its thrust or speed limit this tick.
bool saturated

# Fraction of the requested wrench that was delivered, dimensionless in [0, 1]:
# 1 = command fully delivered, below 1 = scaled down by saturation handling.
float64 scale

# Wrench the allocated thrusts produce, in body: force in N, torque in N m.
geometry_msgs/Wrench wrench_achieved
