# px4_sim's parameters (dq_nmpc_ros.tools.px4_sim_config.Px4SimConfig), PX4's names and defaults.
# python -m dq_nmpc_ros.tools.px4_sim --params config/px4_sim.yaml ...
# COM_OF_LOSS_T (s): a setpoint this recent makes OFFBOARD available; silence this long in
# OFFBOARD triggers the offboard-loss failsafe (Position mode).
com_of_loss_t: 1.0
telemetry_rate_hz: 50.0
# NAMED_VALUE_INT/_FLOAT status (EV rejections, TIMESYNC, commands).
status_rate_hz: 1.0
# The motors: thrust = max_thrust_to_weight * m g * (f u^2 + (1 - f) u), f = motor_curve_factor;
# PX4 turns normalized thrust n into u by inverting the same curve with THR_MDL_FAC.
thrust:
  thr_mdl_fac: 0.3
  motor_curve_factor: 0.3
  max_thrust_to_weight: 2.0
# EKF2 external vision (EKF2_EV_CTRL bits: 0 horizontal pos, 1 vertical pos, 2 vel, 3 yaw).
ev:
  ev_ctrl: 15
  ev_delay_ms: 0.0
  ev_qmin: 0
  ev_noise_md: 0
  evp_noise: 0.1
  evv_noise: 0.1
  eva_noise: 0.05
  evp_gate: 5.0
  evv_gate: 3.0
# PX4's own TIMESYNC requests to the companion; converged after convergence_samples samples,
# its estimate converts ODOMETRY stamps (before that, the receipt time is used).
timesync:
  rate_hz: 10.0
  convergence_samples: 500
  max_rtt_s: 0.01
  max_deviation_s: 0.1
  max_high_deviation: 10
# Tests only: scripted COMMAND_ACK answers, e.g. "400=IN_PROGRESS;176=TEMPORARILY_REJECTED".
command_script: ''
