"""The flight around the controller: arena, land detection, missions, the flight phases.

Pure Python (no ROS): the flight manager node (:mod:`dq_nmpc_ros.ros.flight_manager_node`),
the controller, px4_sim and the preflight check wrap these modules. See docs/flight.md.
"""
