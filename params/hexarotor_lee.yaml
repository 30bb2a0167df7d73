# The six-rotor vehicle of seed 003's simulation (Lee et al., §V): the octahedron
# configuration of seed 000 Fig. 3a with Lee's parameters.
/**:
  ros__parameters:
    vehicle:
      name: lee_hexarotor
      geometry: octahedron_hexarotor     # Fig. 3a of seed 000
      body:
        mass_kg: 1.0                     # kg, seed 003 §V
        inertia_diag_kg_m2: [0.03, 0.03, 0.03]   # kg m^2, seed 003 §V
        gravity_m_s2: 9.81               # m/s^2
      rotor:
        arm_length_m: 0.15               # m, ||l_i||, seed 003 §V
        inertia_kg_m2: 1.0e-5            # kg m^2, not given by seed 003; small 5-inch propeller
        thrust_coefficient: 1.0e-5       # N/(rad/s)^2, not given; f_max 10 N at 1000 rad/s
        # Seed 003 writes "mu/kappa = 0.15"; read literally that is 6.7 N m of drag
        # torque per N of thrust, which no propeller has. We use the drag-to-thrust
        # ratio kappa/mu = 0.015 m (Table II of seed 000 has 0.0148 m).
        torque_coefficient: 1.5e-7       # N m/(rad/s)^2
        f_min_N: 0.0                     # N, seed 003 models no dead band
        f_max_N: 10.0                    # N, seed 003 §V
      motor:
        cu2: 3.292e-6                    # V/(rad/s)^2, seed 000 Table III reused (seed 003 gives none)
        cu1: 8.230e-3                    # V/(rad/s)
        cu0: 3.580e-2                    # V
        voltage_gain: 992.6              # (rad/s^2)/V
        battery_voltage_V: 16.8          # V
        min_closed_loop_speed_rad_s: 0.0 # rad/s, seed 003's rotors reverse without an open-loop phase
        delay_s: 0.0                     # s
# This vehicle's defaults for single nodes.  Loaded after control.yaml and sim.yaml (omni launch,
# omni fly, omni sim), so they win over those generic values; a user's own files and -p win over them.
/**/plant:
  ros__parameters:
    plant:
      rotor_model: dcmd                  # -, seed 003 §V simulates its rotors with the DCMD model
      rotor_time_constant_s: 0.1         # s, alpha_m of seed 003 §V
