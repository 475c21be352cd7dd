controller:
  ros__parameters:
    body_frame: base_link
    diagnostics_rate_hz: 2.0
    goal_min_duration_s: 2.0
    goal_speed_m_s: 0.5
    max_odom_age_s: 0.5
    mocap_filter_cutoff_hz: 20.0
    nmpc:
      attitude_hysteresis: 0.02
      baseline:
        attitude: [5.0, 5.0, 200.0]
        input: [1.5, 104.0, 104.0, 5860.0]
        position: [200.0, 200.0, 500.0]
        rates: [1.0, 1.0, 1.0]
        terminal_attitude: [5.0, 5.0, 200.0]
        terminal_position: [200.0, 200.0, 500.0]
        terminal_rates: [1.0, 1.0, 1.0]
        terminal_velocity: [1.0, 1.0, 1.0]
        velocity: [1.0, 1.0, 1.0]
      body_rate_slack_l1: 0.0
      body_rate_slack_l2: 0.0
      bound_body_rates: true
      compile: true
      controller_type: dq
      disturbance:
        drag_max_n_s_m: 2.0
        drag_time_constant_s: 0.2
        enabled: true
        estimate_drag: true
        estimate_thrust: true
        estimate_torque: true
        force_limit_weight_fraction: 0.8
        force_time_constant_s: 0.2
        input_mode: rates_thrust
        rate_bias_deadband_rad_s: 0.05
        rate_bias_max_rad_s: 1.0
        rate_bias_time_constant_s: 2.0
        reset_gap_s: 0.5
        thrust_error_max: 0.5
        thrust_time_constant_s: 0.1
        torque_limit_fraction: 0.3
        torque_time_constant_s: 0.2
      dq:
        input: [1.5, 104.0, 104.0, 5860.0]
        pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        terminal_pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        terminal_twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
        twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      exact_cost_angle_rad: 1.0
      exact_cost_position_m: 1.0
      horizon_s: 1.5
      horizon_steps: 20
      hpipm_build: auto
      hpipm_interface: direct
      hpipm_mode: speed_abs
      hpipm_mu0: 100.0
      hpipm_newton_mu0: 10.0
      hpipm_riccati_first: true
      hpipm_sqp_blocks: 10
      hpipm_tol_comp: 1.0e-05
      integrator_substeps: 1
      large_error_hessian: auto
      manifold_projection: none
      max_consecutive_failures: 3
      pose_error_branch: hysteresis
      qp_inf: 10000.0
      qp_max_iter: 50
      qp_solver: hpipm
      recovery_sqp_iterations: 10
      sqp_globalization: filter
      sqp_hessian: gauss_newton
      sqp_levenberg_marquardt: 0.0
      sqp_max_iter: 100
      sqp_mode: rti
      sqp_qp_max_iter: 100
      sqp_tol: 1.0e-06
      start_sqp_angle_rad: 1.0
      start_sqp_position_m: 1.0
      unit_norm: soft
      unit_norm_band: 0.001
      unit_norm_weight: 1000.0
    odom_queue_depth: 1
    odom_timeout_s: 0.1
    predicted_path_rate_hz: 20.0
    publish_predicted_path: true
    publish_visualization: true
    publish_wrench: true
    quaternion_tolerance: 0.05
    rate_cap_hz: 200.0
    timer_rate_hz: 100.0
    trigger: odometry
    use_mocap_pose: false
    vehicle: paper_quad
    visualization_rate_hz: 10.0
    warm_start_reset_gap_s: 0.5
    world_frame: world
