# Flight manager node (dq_nmpc_ros.ros.flight_manager_config.FlightManagerNodeConfig), world
# ENU, SI units. Every parameter is read-only (fixed for the node's lifetime). The rules and
# the failure outcomes: docs/flight.md. Load with
# FlightManagerNodeConfig.from_yaml(path, node='flight_manager').
flight_manager:
  ros__parameters:
    # Vehicle name (config/vehicles/<name>.yaml) or file: its minimum and hover thrust feed
    # the land detector, its mass turns cmd/rates_thrust linear.z (m/s²) into newtons.
    vehicle: paper_quad
    # Frame ids of the reference windows: world (ENU) and body (FLU, the joint name).
    world_frame: world
    body_frame: base_link
    # The odometry the manager reads (nav_msgs/Odometry; relative names are in the namespace).
    odom_topic: odom
    # The vehicle's services: arm (std_srvs/SetBool: true arms, false disarms), kill
    # (std_srvs/Trigger: forced disarm) and OFFBOARD (std_srvs/Trigger, asked before arming;
    # '' for none). The sim: sim/arm, sim/kill, ''. PX4: px4_bridge/arm, px4_bridge/kill,
    # px4_bridge/offboard.
    arm_service: sim/arm
    kill_service: sim/kill
    offboard_service: ''
    # A mission file or shipped name (config/missions/<name>.yaml) for ~/start_mission; ''
    # for none. Checked against the arena when the node starts (from its start hint) and
    # again before arming and starting (from where the vehicle is).
    mission_file: ''
    # An arena file or shipped name (config/arenas/<name>.yaml); '' for none.
    arena_file: ''
    # Takeoff: climb takeoff_height_m (m) above where the vehicle rests, at a peak speed of
    # takeoff_speed_m_s (m/s): a minimum-jerk climb of 1.875 h / v seconds (5.6 s here).
    takeoff_height_m: 1.5
    takeoff_speed_m_s: 0.5
    # A vehicle that has not climbed takeoff_min_climb_m (m) takeoff_timeout_s (s) after
    # the takeoff started is disarmed (the reference is then 0.82 m up). The takeoff is
    # complete once its reference is and the vehicle is within takeoff_tolerance_m (m).
    takeoff_timeout_s: 3.0
    takeoff_min_climb_m: 0.1
    takeoff_tolerance_m: 0.1
    # Landing: descend at land_speed_m_s (m/s) and go on land_depth_m (m) below the rest
    # height, so the controller keeps pushing down and the thrust falls (land detection).
    # 0.3 m/s: the touchdown target is <= 0.5 m/s, and the vehicle lags its reference.
    land_speed_m_s: 0.3
    land_depth_m: 1.0
    # Peak speed (m/s) and yaw rate (rad/s) of a goto, a flight/goal and a trajectory's
    # approach.
    goto_speed_m_s: 1.0
    yaw_rate_rad_s: 0.5
    # Peak deceleration (m/s²) of a stop (hold, land from a moving state) and of the
    # descent's speed ramps; the shortest stop, goto or approach (s).
    stop_acceleration_m_s2: 3.0
    transition_min_s: 1.0
    # Arena breach: a measured position more than breach_tolerance_m (m) beyond the margin
    # -> hold at the nearest point inside for breach_hold_s (s), then land.
    breach_tolerance_m: 0.1
    breach_hold_s: 2.0
    # No valid odometry for this long (s) is odometry lost (in the air: land).
    odom_timeout_s: 0.5
    # At start-up, wait this long (s) for vehicle/armed before taking the vehicle as
    # disarmed; after a landing, a refused disarm is asked again at this period (s).
    vehicle_state_timeout_s: 3.0
    disarm_retry_s: 1.0
    # How long (s) a call to the vehicle's services may take before it counts as failed.
    vehicle_call_timeout_s: 5.0
    # Reference windows while flying: window_points samples window_dt_s (s) apart, at
    # publish_rate_hz (Hz, >= 20; also the manager's update rate), as the reference node's.
    window_points: 31
    window_dt_s: 0.06
    publish_rate_hz: 25.0
    # flight/state, flight/step heartbeat and diagnostics rate (Hz); also on every change.
    state_rate_hz: 2.0
    # Odometry and goal quaternions whose norm is within this of 1 are normalized, others
    # refused.
    quaternion_tolerance: 0.05
    # PX4's multicopter land detector (dq_nmpc_ros.mission.land_detector): the three stages
    # take trigger_time_s / 3 each (s); the largest vertical and horizontal speeds (m/s) and
    # roll/pitch rate (rad/s) of a landed vehicle; the ground-contact and maybe-landed thrust
    # thresholds as fractions of the range from the minimum to the hover thrust.
    land_detector:
      trigger_time_s: 1.0
      z_vel_max_m_s: 0.25
      xy_vel_max_m_s: 1.5
      rot_max_rad_s: 0.3490658503988659
      low_thrust_fraction: 0.3
      min_thrust_fraction: 0.1
