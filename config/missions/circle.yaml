# The main job's mission: take off to 1.5 m, fly the 2 m-radius circle at 2 m/s for 20 s,
# land and disarm (world ENU, SI units; format: docs/flight.md, "Missions").
# Start the vehicle below the circle's start, at (2, 0) on the floor
# (dq_nmpc_ros.mission.mission.start_position_hint): the takeoff then ends where the circle
# starts, and the circle needs no approach. Not for the paper arena (config/arenas/paper.yaml:
# 4.5 m wide less 0.5 m margins leaves 3.5 m for the circle's 4 m).
name: circle
steps:
  - takeoff:
      height_m: 1.5           # m above where the vehicle rests
  - trajectory:
      name: circle
      duration_s: 20.0        # s: 2 s speed ramp up, 16 s at 2 m/s, 2 s ramp down
      v_max_m_s: 2.0          # m/s
      ramp_s: 2.0             # s
      circle:
        radius_m: 2.0
        height_m: 1.5
        center_m: [0.0, 0.0]
        clockwise: false
        yaw_mode: constant
        yaw_rad: 0.0
  - land: {}                  # at the manager's land_speed_m_s, then disarm
