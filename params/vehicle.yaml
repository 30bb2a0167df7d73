# The cubic octorotor of seed 000 (Brescianini & D'Andrea 2018), Tables I-III.
# --params-file layout: every node that needs the vehicle declares these parameters.
/**:
  ros__parameters:
    vehicle:
      name: omni_octorotor
      geometry: cubic_octorotor          # built-in name (eq. 11-12) or path to a geometry YAML
      body:
        mass_kg: 0.892                   # kg, Table I
        inertia_diag_kg_m2: [1.16e-2, 1.13e-2, 1.13e-2]   # kg m^2, Jxx Jyy Jzz, Table I (rotors included)
        gravity_m_s2: 9.81               # m/s^2
      rotor:
        arm_length_m: 0.184              # m, ||p_i||, Table I
        inertia_kg_m2: 3.41e-5           # kg m^2, J_rot, Table I
        thrust_coefficient: 4.721e-6     # N/(rad/s)^2, c_f, Table II
        torque_coefficient: 6.976e-8     # N m/(rad/s)^2, c_t, Table II (kappa = 1.478e-2 N m/N)
        f_min_N: 0.15                    # N, Table I
        f_max_N: 6.25                    # N, Table I
      motor:
        cu2: 3.292e-6                    # V/(rad/s)^2, Table III
        cu1: 8.230e-3                    # V/(rad/s), Table III
        cu0: 3.580e-2                    # V, Table III
        voltage_gain: 992.6              # (rad/s^2)/V, k_e/(J_rot R), Table III
        battery_voltage_V: 16.8          # V, four-cell LiPo fully charged (§III-B); not in the tables
        min_closed_loop_speed_rad_s: 178.0   # rad/s, back-EMF detection limit (§III-B)
        delay_s: 4.7e-3                  # s, Fig. 10
# This vehicle's defaults for single nodes.  Loaded after control.yaml and sim.yaml (omni launch,
# omni fly, omni sim), so they win over those generic values; a user's own files and -p win over them.
# Seed 003's law on this vehicle: its §V gains (k_omega = 1 N m s, control.yaml) are far too stiff
# for J = 0.0113 kg m^2 and 32 ms motors (4.5 m RMSE on figure8), and alpha is the motor time
# constant (Table IV tau_mot).  These fly figure8 at 0.009 m / 0.0015 rad (profile paper), but
# eq. 21 asks k_omega > c2 + 1/4 N m s, which no well-damped gain for this inertia meets: the
# nodes and omni sim warn at start.
/**/position_controller:
  ros__parameters:
    geometric:
      k_p: 8.0                           # N/m
      k_v: 4.0                           # N s/m
      k_R: 0.5                           # N m
      k_omega: 0.1                       # N m s
      alpha_s: 0.032                     # s, Table IV tau_mot
      c2: 0.02                           # -, design constant of eq. 21
/**/rate_loop:
  ros__parameters:
    geometric:                         # the same gains: both nodes run seed 003's law
      k_p: 8.0                           # N/m
      k_v: 4.0                           # N s/m
      k_R: 0.5                           # N m
      k_omega: 0.1                       # N m s
      alpha_s: 0.032                     # s, Table IV tau_mot
      c2: 0.02                           # -, design constant of eq. 21
