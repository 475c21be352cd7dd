# MAVLink link to PX4 (dq_nmpc_ros.mavlink.config.BridgeConfig). Times in s, rates in Hz.
px4_bridge:
  ros__parameters:
    # PX4 SITL sends its offboard-API stream to port 14540; listen on loopback.
    # Real vehicle: serial:/dev/ttyACM0:921600 (or udpin:0.0.0.0:14540 for a networked one).
    url: udpin:127.0.0.1:14540
    # We are the companion computer of system 1 (component 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    source_system: 1
    source_component: 191
    target_system: 1
    target_component: 1
    heartbeat_rate_hz: 1.0
    link_loss_timeout_s: 3.0
    # Controller silent this long => stop forwarding (PX4 then falls back after COM_OF_LOSS_T).
    setpoint_timeout_s: 0.2
    # The bridge's own policy: ask for OFFBOARD only after >= 1 s of a > 2 Hz stream
    # (PX4 itself needs only a setpoint within COM_OF_LOSS_T).
    pre_offboard_stream_s: 1.0
    # Vision odometry into EKF2: 30-50 Hz.
    odometry_rate_hz: 30.0
    thrust_map:
      # linear: T_norm = hover_thrust_normalized * f / (m g); polynomial: thrust-stand fit.
      model: linear
      hover_thrust_normalized: 0.5
      # polynomial model only: YAML file with "table: [[normalized, newtons], ...]".
      table_file: ''
      polynomial_degree: 2
      min_normalized: 0.0
      max_normalized: 1.0
    # MAVLink 2 signing: 32 raw bytes or 64 hex characters; '' = off.
    signing_key_file: ''
    # Command protocol: retransmit (confirmation + 1) after each ack timeout, up to
    # command_retransmissions times; IN_PROGRESS waits command_in_progress_timeout_s for the
    # final ACK; TEMPORARILY_REJECTED is sent afresh after command_retry_delay_s, up to
    # command_rejected_retries times.
    command_ack_timeout_s: 0.5
    command_retransmissions: 3
    command_in_progress_timeout_s: 5.0
    command_retry_delay_s: 0.3
    command_rejected_retries: 2
    # MAVLink TIMESYNC (PX4's filter): our requests; the autopilot's are always answered with
    # the ROS clock, the time base of the ODOMETRY stamps sent to EKF2.
    timesync:
      rate_hz: 10.0
      convergence_samples: 500
      max_rtt_s: 0.01
      max_deviation_s: 0.1
      max_high_deviation: 10
    statustext_history: 50
