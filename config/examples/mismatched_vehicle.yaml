# A vehicle that is not the model (issue 12's check of the main job): heavier, draggier, pushed
# by wind, with a moment and motor lag. Use: bash scripts/run_flight.sh --trajectory circle
#   --duration 15 --params config/examples/mismatched_vehicle.yaml
sim:
  ros__parameters:
    plant:
      mass_factor: 1.2
      extra_drag_n_s_m: [0.4, 0.4, 0.2]
      external_force_n: [3.0, 2.0, 0.0]
      external_moment_n_m: [0.01, -0.01, 0.0]
      motor_time_constant_s: 0.03
