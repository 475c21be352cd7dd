# Reference node (dq_nmpc_ros.trajectories.config.ReferenceConfig), world ENU, SI units.
# Load with ReferenceConfig.from_yaml(path, node='reference').
reference:
  ros__parameters:
    # hover | setpoint | circle | lissajous | aggressive (the paper's 13.66 m/s Lissajous)
    trajectory: hover
    # Circle speed / Lissajous peak speed (m/s); 0 = the paper's value
    # (4.68 for circle and lissajous, 13.66 for aggressive).
    v_max_m_s: 0.0
    # Phase-rate start ramp (s) of circle, lissajous and aggressive; 0 = none.
    ramp_s: 2.0
    # Hold the trajectory's start this long (s) before it begins.
    start_delay_s: 0.0
    # Published window: window_points samples window_dt_s apart (31 x 0.06 s spans 1.8 s,
    # more than the controller's 1.5 s horizon), published at publish_rate_hz (>= 20). A
    # window costs about 2.2 ms of CPU to build (Intel Xeon: sampling 1.7 ms, the message
    # 0.5 ms); the controller reads it from its CDR bytes in about 0.2 ms, after a setpoint.
    # 25 Hz keeps the reference node light, and the 0.3 s beyond the horizon covers a window
    # 40 ms old many times over.
    window_points: 31
    window_dt_s: 0.06
    publish_rate_hz: 25.0
    hover:
      position_m: [0.0, 0.0, 1.5]
      yaw_rad: 0.0
    setpoint:
      start_position_m: [0.0, 0.0, 1.5]
      start_yaw_rad: 0.0
      goal_position_m: [1.0, 0.0, 1.5]
      goal_yaw_rad: 0.0
      duration_s: 3.0
    circle:
      radius_m: 2.0
      height_m: 1.5
      center_m: [0.0, 0.0]
      clockwise: false
      yaw_mode: constant   # constant | tangent
      yaw_rad: 0.0
    lissajous:
      amplitudes_m: [3.0, 1.5, 0.5]
      frequencies: [1.0, 2.0, 1.0]
      phases_rad: [0.0, 0.0, 0.0]
      center_m: [0.0, 0.0, 1.5]
      yaw_rad: 0.0
