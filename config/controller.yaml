# DQ-NMPC controller node parameters (a ROS 2 parameter file; also read by the Python API:
# ControllerConfig.from_yaml('config/controller.yaml', node='controller', section='nmpc')).
# Units: SI. Weights are diagonals; see dq_nmpc_ros/controllers/config.py for every field.
controller:
  ros__parameters:
    nmpc:
      controller_type: dq
      horizon_steps: 20
      horizon_s: 1.5
      integrator_substeps: 1
      qp_solver: hpipm
      hpipm_mode: speed
      qp_max_iter: 50
      qp_inf: 10000.0
      sqp_mode: rti
      sqp_max_iter: 100
      sqp_tol: 1.0e-06
      sqp_levenberg_marquardt: 0.0
      unit_norm: soft
      unit_norm_weight: 10.0
      unit_norm_band: 0.001
      bound_body_rates: true
      start_sqp_position_m: 1.0
      start_sqp_angle_rad: 1.0
      recovery_sqp_iterations: 10
      max_consecutive_failures: 3
      compile: true
      dq:
        pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
        input: [1.5, 104.0, 104.0, 5860.0]
        terminal_pose: [5.0, 5.0, 200.0, 800.0, 800.0, 2000.0]
        terminal_twist: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      baseline:
        position: [200.0, 200.0, 500.0]
        velocity: [1.0, 1.0, 1.0]
        attitude: [5.0, 5.0, 200.0]
        rates: [1.0, 1.0, 1.0]
        input: [1.5, 104.0, 104.0, 5860.0]
        terminal_position: [200.0, 200.0, 500.0]
        terminal_velocity: [1.0, 1.0, 1.0]
        terminal_attitude: [5.0, 5.0, 200.0]
        terminal_rates: [1.0, 1.0, 1.0]
