# Simulated plant and sensors (omni_sim) and the pose observer (omni_mocap_bridge), --params-file layout.
# Values are profile "paper" (seed 000 §VI); profile "ideal" is the same with efficacy 1 and no sensor noise.
# Sections are keyed /**/<node>: they apply to the node in any namespace (ros2 run ... -r __ns:=/omni).
/**/plant:
  ros__parameters:
    plant:
      rotor_model: motor                 # -, motor (eq. 45-49 + eq. 80-83) | dcmd | td (seed 003 first-order models)
      rotor_time_constant_s: 0.1         # s, dcmd/td time constant alpha (seed 003 §V: 0.1 s)
      thrust_efficacy: 0.858             # -, true/modelled thrust, 1 - 14.2 % (§VI-B)
      torque_efficacy: 0.805             # -, true/modelled torque, 1 - 19.5 % (§VI-B)
      integration_step_s: 0.001          # s, largest integration substep (1 kHz, also the motor control rate)
      tau_mot_s: 0.032                   # s, motor control time constant (Table IV)
      tau_mot_int_s: 0.199               # s, motor control integral time constant (Table IV)
      motor_voltage_gain_scale: 1.0      # -, true motor gain / identified k_e/(J_rot R) (Table III)
      reversal_acceleration_rad_s2: 1500.0   # rad/s^2, open-loop commutation ramp below 178 rad/s (assumed)
      rotor_reaction_torque: true        # -, keep J_rot dOmega/dt n_i in eq. 54
      disturbance_force_world_N: [0.0, 0.0, 0.0]     # N, constant external force, world frame
      disturbance_torque_body_N_m: [0.0, 0.0, 0.0]   # N m, constant external torque, body frame
    mocap:
      rate_hz: 200.0                     # Hz, pose rate (§VI-A)
      position_noise_m: 0.0003           # m, standard deviation per axis (assumed, motion capture sub-mm; runner profile paper)
      attitude_noise_rad: 0.002          # rad, standard deviation per axis (assumed)
      delay_s: 0.0                       # s, capture to delivery; the observer bridges it by capture stamps
                                         #    (this file puts all 39 ms after the observer; profile paper,
                                         #    which `omni launch/fly` apply, splits them 10 + 29 ms)
    gyro:
      rate_hz: 1000.0                    # Hz, MPU-9250 sample rate (§III-C)
      noise_rad_s: 0.005                 # rad/s, white noise standard deviation per axis (assumed)
      bias_rad_s: [0.0, 0.0, 0.0]        # rad/s, constant bias per axis
      resolution_rad_s: 1.06e-3          # rad/s, quantisation (§III-C)
/**/mocap_bridge:
  ros__parameters:
    observer:
      position_bandwidth_rad_s: 20.0     # rad/s, double pole of the position/velocity error dynamics
      attitude_bandwidth_rad_s: 20.0     # rad/s, double pole of the attitude/rate-offset error dynamics
      prediction_horizon_s: 0.039        # s, command send to effect (§VI-A: 39 ms closed-loop latency)
      stale_after_s: 0.1                 # s, no pose for longer than this: estimate stale
      propagation_step_s: 0.005          # s, largest model integration step
/**/rate_loop:
  ros__parameters:
    command_delay_s: 0.039               # s, simulated link: a command acts this long after it was sent, the
                                         #    observer's horizon above (§VI-A: 39 ms); 0 on a real vehicle
