# Gotos with headings and holds: a square tour at 1.5 m with a quarter turn at each corner,
# a lower corner, then back over the start and down. Inside the paper arena.
name: tour
steps:
  - takeoff: {height_m: 1.5}
  - goto: {position_m: [1.0, 1.0, 1.5], yaw_rad: 1.5708, speed_m_s: 0.5}   # m, rad, m/s
  - hold: {duration_s: 2.0}                                                 # s
  - goto: {position_m: [-1.0, 1.0, 1.0], yaw_rad: 3.1416}                   # goto_speed_m_s
  - hold: {duration_s: 2.0}
  - goto: {position_m: [-1.0, -1.0, 1.5], yaw_rad: -1.5708}
  - hold: {duration_s: 2.0}
  - goto: {position_m: [0.0, 0.0, 1.5]}                                     # yaw kept
  - land: {}
