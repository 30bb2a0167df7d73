# Controller parameters (seed 000 Table IV; seed 003 §V for the geometric law), --params-file layout.
# One section per node, keyed /**/<node> so that it applies in any namespace (ros2 run -r __ns:=/omni);
# the keys are the fields of the core dataclasses (omni_position_ctrl.position,
# omni_attitude_ctrl.attitude, omni_allocator.rate/allocation/geometric), declared by the nodes.
/**/position_controller:
  ros__parameters:
    law: cascaded                      # -, cascaded (seed 000 eq. 56-60) | geometric (seed 003 eq. 8-9)
    tau_pos_s: 0.325                   # s, position control time constant tau_pos (Table IV)
    tau_pos_i_s: 1.33                  # s, position control integral time constant tau_pos,i (Table IV)
    zeta_pos: 1.0                      # -, position control damping ratio zeta_pos (Table IV)
    integral_limit_m_s2: 2.0           # m/s^2, largest acceleration the integral may contribute (anti-windup clamp)
    geometric:
      k_p: 3.0                         # N/m, position gain (seed 003 §V)
      k_v: 1.0                         # N s/m, velocity gain (seed 003 §V)
      k_R: 1.0                         # N m, attitude gain (seed 003 §V)
      k_omega: 1.0                     # N m s, angular velocity gain (seed 003 §V)
      alpha_s: 0.1                     # s, rotor time constant compensated by eq. 9/11 (seed 003 §V)
      rotor_compensation: true         # -, on: F_d + alpha dF_d/dt; off: seed 003's conventional law
      derivative_filter_s: 0.01        # s, low-pass on the finite-difference derivatives
      c1: 0.1                          # -, design constant of eq. 12
      c2: 0.05                         # -, design constant of eq. 21
/**/attitude_controller:
  ros__parameters:
    law: cascaded                      # -, cascaded (eq. 61-67) | geometric (the rate loop runs seed 003 eq. 10-11)
    tau_att_s: 0.39                    # s, attitude control time constant tau_att (Table IV)
    tau_att_i_s: 1.5                   # s, attitude control integral time constant tau_att,i (Table IV)
    integral_limit_rad_s: 0.5          # rad/s, largest rate the integral may contribute (anti-windup clamp)
/**/rate_loop:
  ros__parameters:
    law: cascaded                      # -, cascaded (eq. 68) | geometric (seed 003 eq. 10-11)
    tau_omega_s: 0.044                 # s, angular velocity control time constant tau_omega (Table IV)
    rotor_momentum: true               # -, rotors' angular momentum in eq. 68's gyroscopic term
    rate_hz: 500.0                     # Hz, onboard loop rate (§VI-A)
    command_timeout_s: 0.25            # s, older offboard commands put the loop into safe hold
    max_rate_cmd_rad_s: 20.0           # rad/s, per-axis clip of commanded angular velocity
    max_thrust_cmd_N: 200.0            # N, clip of the commanded thrust norm
    reaction_lead_s: 0.2               # s, rotor-momentum lead against the rotors' reaction torque (0: off)
    reversal_redistribution: true      # -, give the wrench of rotors the ESC cannot control (reversing) to the others
    uncontrolled_speed_ratio: 0.97     # -, below this fraction of min_closed_loop_speed a rotor is uncontrolled
    allocator:
      epsilon: 0.95                    # -, short- vs long-term objective weight (Table IV)
      hysteresis_s: 0.75               # s, temporal hysteresis tau_hyst on rotation direction (Table IV)
    geometric:
      k_p: 3.0                         # N/m, position gain (seed 003 §V)
      k_v: 1.0                         # N s/m, velocity gain (seed 003 §V)
      k_R: 1.0                         # N m, attitude gain (seed 003 §V)
      k_omega: 1.0                     # N m s, angular velocity gain (seed 003 §V)
      alpha_s: 0.1                     # s, rotor time constant compensated by eq. 9/11 (seed 003 §V)
      rotor_compensation: true         # -, on: M_d + alpha dM_d/dt; off: seed 003's conventional law
      derivative_filter_s: 0.01        # s, low-pass on the finite-difference derivatives
      c1: 0.1                          # -, design constant of eq. 12
      c2: 0.05                         # -, design constant of eq. 21
/**/trajectory:
  ros__parameters:
    scenario: hover                    # -, hover | hover-attitudes | figure8 | flip-x | lee-circle
    seed: 0                            # -, seed of the random attitudes (hover-attitudes)
    lookahead_s: 0.1                   # s, setpoints are published this far ahead of the clock
    start_time_s: 0.0                  # s, simulation time at which the trajectory starts
    fault_attitude: margin             # -, margin | keep: after rate_loop/status names a failed rotor, turn
                                       #    to the attitude of most torque margin (omni_model.fault_attitude)
