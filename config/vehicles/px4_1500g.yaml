# A PX4-class 1.5 kg quadrotor (450 mm frame, 10-inch props): about 2.5:1 thrust to weight.
name: px4_1500g
mass_kg: 1.5
inertia_kg_m2: [0.029125, 0.029125, 0.055225]
gravity_m_s2: 9.81
thrust_min_n: 0.5
thrust_max_n: 36.0
torque_max_n_m: [1.2, 1.2, 0.3]
body_rate_max_rad_s: [3.84, 3.84, 3.49]
motor_time_constant_s: 0.033
drag_coefficients_n_s_m: [0.1, 0.1, 0.05]
arm_length_m: 0.225
rotor_thrust_constant: 1.7e-05
rotor_torque_constant: 2.7e-07
