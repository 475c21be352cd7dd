"""State estimation without ROS: mocap pose -> full state; the NMPC's disturbance estimate."""
