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
# Commander: auto-disarm (s; <= 0 never). COM_DISARM_LAND: landed this long after a takeoff;
# COM_DISARM_PRFLT: this long after arming without a takeoff. COM_SPOOLUP_TIME: no takeoff
# sooner after arming.
com_disarm_land: 2.0
com_disarm_prflt: 10.0
com_spoolup_time: 1.0
# Navigator / position control: MAV_CMD_NAV_TAKEOFF without an altitude climbs MIS_TAKEOFF_ALT
# (m); the takeoff is done within NAV_MC_ALT_RAD (m) of its altitude; climb MPC_TKO_SPEED,
# land MPC_LAND_SPEED (m/s); MPC_Z_P (1/s) slows the climb near the altitude.
mis_takeoff_alt: 2.5
nav_mc_alt_rad: 0.8
mpc_tko_speed: 1.5
mpc_land_speed: 0.7
mpc_z_p: 1.0
# The land detector's thrust thresholds (normalized): MPC_THR_MIN, MPC_THR_HOVER, MPC_MANTHR_MIN.
mpc_thr_min: 0.12
mpc_thr_hover: 0.5
mpc_manthr_min: 0.08
# The multicopter land detector (LNDMC_TRIG_TIME s, LNDMC_Z_VEL_MAX and LNDMC_XY_VEL_MAX m/s,
# LNDMC_ROT_MAX rad/s; the ground-contact and maybe-landed thrust fractions).
land_detector:
  trigger_time_s: 1.0
  z_vel_max_m_s: 0.25
  xy_vel_max_m_s: 1.5
  rot_max_rad_s: 0.3490658503988659
  low_thrust_fraction: 0.3
  min_thrust_fraction: 0.1
# EXTENDED_SYS_STATE (landed state) rate, Hz: PX4's onboard-link stream rate.
extended_sys_state_rate_hz: 5.0
