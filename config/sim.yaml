# Simulator node parameters (a ROS 2 parameter file; the plant block is also read by
# PlantConfig.from_yaml('config/sim.yaml', node='sim', section='plant')).
sim:
  ros__parameters:
    # --- node (dq_nmpc_ros.ros.node_config.SimNodeConfig); read-only unless noted ---
    vehicle: paper_quad
    odom_rate_hz: 240.0            # odom and sim/ground_truth rate (the mocap rate, Hz)
    world_frame: world
    body_frame: base_link
    initial_position: [0.0, 0.0, 1.0]   # m, world ENU; level, at rest
    initial_yaw_rad: 0.0
    hold_hover_thrust: true        # with start_armed: hover thrust until the 1st command (live)
    start_armed: true              # armed at start; false: disarmed, motors stopped, until ~/arm
    command_timeout_s: 0.5         # armed in the air, no command this long: failsafe (s, live)
    failsafe_descent_m_s: 0.5      # the failsafe's level descent (m/s, live)
    auto_disarm_s: 2.0             # after a landing, disarm on the floor this long; 0 never (live)
    max_catch_up_s: 0.05           # most simulated time per tick after a stall (live)
    # --- the plant (dq_nmpc_ros.simulation.config.PlantConfig); live except rate_hz and
    # input_mode ---
    plant:
      rate_hz: 1000.0
      input_mode: rates_thrust
      rate_loop:
        kp: [25.0, 25.0, 12.0]
        ki: [5.0, 5.0, 2.0]
        kd: [0.0, 0.0, 0.0]
        integrator_limit: [0.3, 0.3, 0.3]  # I term, fraction of torque_max (PX4 MC_RR_INT_LIM)
      ground:                      # the floor: the vehicle rests on it, touchdowns recorded
        enabled: true
        height_m: 0.0              # world z of the vehicle's origin when it rests on the floor
        hard_landing_speed_m_s: 1.0  # a faster touchdown counts as a hard landing
      mass_factor: 1.0
      inertia_factor: 1.0
      drag_factor: 1.0
      extra_drag_n_s_m: [0.0, 0.0, 0.0]
      motor_time_constant_s: -1.0
      external_force_n: [0.0, 0.0, 0.0]
      external_moment_n_m: [0.0, 0.0, 0.0]
      position_noise_m: 0.0
      velocity_noise_m_s: 0.0
      attitude_noise_rad: 0.0
      rate_noise_rad_s: 0.0
      latency_s: 0.0
      seed: 0
