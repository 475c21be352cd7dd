# The DQ-NMPC paper's vehicle (Recalde et al.), from the authors' public configuration.
name: paper_quad
mass_kg: 1.0
inertia_kg_m2: [0.00305587, 0.00159695, 0.00159687]
gravity_m_s2: 9.81
thrust_min_n: 0.2
thrust_max_n: 42.0
torque_max_n_m: [0.45, 0.45, 0.45]
body_rate_max_rad_s: [10.0, 10.0, 4.0]
motor_time_constant_s: 0.02
drag_coefficients_n_s_m: [0.0, 0.0, 0.0]
arm_length_m: 0.17
rotor_thrust_constant: 8.54858e-06
rotor_torque_constant: 1.3677728e-07
