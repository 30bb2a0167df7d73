# Full-state setpoint of the vehicle: what the position and attitude controllers track
# (position, its first two derivatives, attitude and its first two derivatives).

# stamp: the time this setpoint is for (the sample time on the reference trajectory), not
# the time it was published. frame_id: "world" (z up, REP-103 ENU).
std_msgs/Header header

# Position of the body-frame origin, m, in world.
geometry_msgs/Point position

# Linear velocity, m/s, in world.
geometry_msgs/Vector3 velocity

# Linear acceleration, m/s^2, in world (kinematic, gravity not included).
geometry_msgs/Vector3 acceleration

# Attitude as a unit quaternion rotating body vectors into world (body->world),
# ROS order x y z w, dimensionless.
geometry_msgs/Quaternion orientation

# Angular velocity of the body relative to world, rad/s, expressed in body.
geometry_msgs/Vector3 angular_velocity

# Angular acceleration (time derivative of angular_velocity), rad/s^2, expressed in body.
geometry_msgs/Vector3 angular_acceleration
