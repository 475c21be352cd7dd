# The paper's figure-of-eight Lissajous (amplitudes 3, 1.5, 0.5 m around (0, 0, 1.5) m) at a
# 2 m/s peak speed for 30 s, between a takeoff and a landing. Fits the paper arena
# (config/arenas/paper.yaml). Start on the floor at (0, 0): the curve starts at its centre.
name: lissajous
steps:
  - takeoff: {height_m: 1.5}
  - trajectory:
      name: lissajous
      duration_s: 30.0        # s
      v_max_m_s: 2.0          # m/s peak speed (0: the paper's 4.68)
      ramp_s: 3.0             # s
      lissajous:
        amplitudes_m: [3.0, 1.5, 0.5]
        frequencies: [1.0, 2.0, 1.0]
        phases_rad: [0.0, 0.0, 0.0]
        center_m: [0.0, 0.0, 1.5]
        yaw_rad: 0.0
  - land: {}
