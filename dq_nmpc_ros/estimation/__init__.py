"""State estimation from measurements, without ROS (mocap pose streams -> full state)."""
