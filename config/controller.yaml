# DQ-NMPC controller node parameters (a ROS 2 parameter file; also read by the Python API:
# ControllerConfig.from_yaml('config/controller.yaml', node='controller', section='nmpc')).
# Units: SI. Weights are diagonals; see dq_nmpc_ros/controllers/config.py for every field.
controller:
  ros__parameters:
    # --- node (dq_nmpc_ros.ros.node_config.ControllerNodeConfig) ---
    vehicle: paper_quad            # config/vehicles/<name>.yaml or a file path (read-only)
    world_frame: world             # ENU (read-only)
    body_frame: base_link          # FLU; also the reference's joint name (read-only)
    trigger: odometry              # odometry: solve per odom message | timer (read-only)
    timer_rate_hz: 100.0           # timer mode rate (Hz, read-only)
    rate_cap_hz: 200.0             # odometry mode: max average solve rate (Hz)
    odom_timeout_s: 0.1            # no valid odometry this long: stop publishing setpoints
    odom_queue_depth: 1            # >1 solves every queued odometry (bag playback); read-only
    warm_start_reset_gap_s: 0.5    # reset the NMPC warm start after a longer odometry gap
    max_odom_age_s: 0.5            # refuse stamps this far from the node clock (s); 0 = off
    quaternion_tolerance: 0.05     # | |q| - 1 | above: refuse; below: normalize
    use_mocap_pose: false          # mocap/pose (PoseStamped) instead of odom (read-only)
    mocap_filter_cutoff_hz: 20.0   # low-pass of the mocap pose's finite-difference twist
    publish_wrench: true           # also cmd/wrench (thrust N, torque N m)
    publish_predicted_path: true   # predicted_path for RViz, at most predicted_path_rate_hz
    predicted_path_rate_hz: 20.0
    diagnostics_rate_hz: 2.0       # (read-only)
    # reference/path and visualization/markers for RViz (only with subscribers; read-only)
    publish_visualization: true
    visualization_rate_hz: 10.0
    goal_speed_m_s: 0.5            # reference/pose goal: minimum-jerk move over
    goal_min_duration_s: 2.0       #   max(goal_min_duration_s, distance / goal_speed_m_s)
    # --- flight phases (docs/flight.md, "The controller's side") ---
    # true: fly only in the phases the flight manager's flight/state names (takeoff, hold,
    # mission, landing); before that, on the floor and without any flight/state: the idle
    # stream (thrust at thrust_min_n, zero rates, no solve). reference/pose goals refused (the
    # manager takes them on flight/goal). false: track references from the first odometry.
    wait_for_flight_manager: true  # (read-only)
    flight_manager_timeout_s: 1.0  # flying, no flight/state this long (s): hold in place
    airborne_height_m: 0.05        # estimator frozen until this far above the rest height (m)
    arena_file: ''                 # arena YAML or shipped name (paper); '' = none (read-only)
    # --- the NMPC (dq_nmpc_ros.controllers.config.ControllerConfig) ---
    nmpc:
      controller_type: dq
      horizon_steps: 20
      horizon_s: 1.5
      integrator_substeps: 1
      qp_solver: hpipm
      hpipm_mode: speed_abs
      hpipm_interface: direct       # direct (persistent C binding) or casadi (conic)
      hpipm_build: auto             # auto (Haswell BLASFEO if the CPU has AVX2+FMA), generic
      hpipm_riccati_first: true     # the equality-constrained minimizer first, HPIPM if it is not the solution
      hpipm_mu0: 100.0              # HPIPM's initial barrier parameter
      hpipm_tol_comp: 1.0e-05       # HPIPM's complementarity tolerance (speed_abs exit test)
      hpipm_newton_mu0: 10.0        # sqp_hessian exact: HPIPM's mu0 for the Newton QPs
      hpipm_sqp_blocks: 10          # full SQP: HPIPM on the QP partially condensed into 10 stage blocks (0: none)
      qp_max_iter: 50               # HPIPM's iteration cap in the RTI
      sqp_qp_max_iter: 100          #   and in multi-iteration SQPs (start-up, recovery, sqp mode)
      qp_inf: 10000.0
      sqp_mode: rti
      sqp_max_iter: 100
      sqp_tol: 1.0e-06
      sqp_levenberg_marquardt: 0.0
      sqp_hessian: gauss_newton     # gauss_newton, exact_cost (convexified, no dynamics terms), exact (full SQP: Lagrangian)
      sqp_globalization: filter     # full-SQP line search: filter (IPOPT's) or merit (l1, Armijo)
      large_error_hessian: auto     # the controller's solves: auto (DQ-NMPC exact_cost, baseline
      exact_cost_position_m: 1.0    #   gauss_newton), gauss_newton, or exact_cost (the cost's,
      exact_cost_angle_rad: 1.0     #   convexified) from errors above these, Gauss-Newton below
      unit_norm: soft
      unit_norm_weight: 1000.0
      unit_norm_band: 0.001
      manifold_projection: none     # none (unit_norm penalty) or normalize (unit by construction)
      bound_body_rates: true
      body_rate_slack_l1: 0.0       # soft body-rate bounds: slack penalty l1 |s| + l2 s^2/2
      body_rate_slack_l2: 0.0       #   (either > 0; direct HPIPM only; 0, 0 = hard bounds)
      arena_slack_l1: 10000.0       # arena (soft position bounds): slack penalty l1 s + l2 s^2/2
      arena_slack_l2: 100.0         #   (s in m; l1 > 0 above the multipliers: exact; read-only)
      arena_backoff_m: 0.02         # the prediction kept this far inside the arena's bounds (m, read-only)
      pose_error_branch: hysteresis # DQ-NMPC: hysteresis (a node keeps its branch through pi
      attitude_hysteresis: 0.02     #   up to pi + 2 asin(attitude_hysteresis)) or short_way
      start_sqp_position_m: 1.0
      start_sqp_angle_rad: 1.0
      recovery_sqp_iterations: 10
      max_consecutive_failures: 3
      compile: true
      dq:
        pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
        input: [1.5, 104.0, 104.0, 5860.0]
        terminal_pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        terminal_twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      disturbance:                  # external force/torque/drag/thrust-error estimator
        enabled: true               # false: predict with zero disturbance (as before)
        force_time_constant_s: 0.2  # filter time constants (s)
        torque_time_constant_s: 0.2
        drag_time_constant_s: 0.2   # learning time constants (s)
        thrust_time_constant_s: 0.1
        force_limit_weight_fraction: 0.8   # |F| <= this * m g
        torque_limit_fraction: 0.3         # |tau_i| <= this * torque_max_i
        drag_max_n_s_m: 2.0
        thrust_error_max: 0.5
        estimate_torque: true
        estimate_drag: true
        estimate_thrust: true
        reset_gap_s: 0.5            # a longer gap between states resets the estimate
        input_mode: rates_thrust    # what the vehicle applies: rates_thrust (a rate-tracking
                                    # bias replaces the torque estimate) or wrench
        rate_bias_time_constant_s: 2.0   # low-pass of the rate-tracking bias (s)
        rate_bias_max_rad_s: 1.0         # its clamp per axis (rad/s)
        rate_bias_deadband_rad_s: 0.05   # only the bias beyond this is fed forward (rad/s)
      baseline:
        position: [200.0, 200.0, 500.0]
        velocity: [1.0, 1.0, 1.0]
        attitude: [5.0, 5.0, 200.0]
        rates: [1.0, 1.0, 1.0]
        input: [1.5, 104.0, 104.0, 5860.0]
        terminal_position: [200.0, 200.0, 500.0]
        terminal_velocity: [1.0, 1.0, 1.0]
        terminal_attitude: [5.0, 5.0, 200.0]
        terminal_rates: [1.0, 1.0, 1.0]
