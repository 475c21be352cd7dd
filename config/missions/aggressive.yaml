# The paper's aggressive Lissajous (x ±4.75, y ±1.5, z 1.25-1.75 m, 13.66 m/s peak, 4.2 g)
# for 20 s: 4 s speed ramp up, 12 s at full speed, 4 s down, then land. Inside the paper arena
# (config/arenas/paper.yaml, with its 0.5 m margin). Start on the floor at (0, 0).
name: aggressive
steps:
  - takeoff: {height_m: 1.5}
  - trajectory:
      name: aggressive
      duration_s: 20.0        # s
      v_max_m_s: 0.0          # 0: the paper's 13.66 m/s
      ramp_s: 4.0             # s
  - land: {}
