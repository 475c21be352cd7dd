"""State estimation from measurements, without ROS: mocap pose streams -> full state
(mocap.py); external force, torque, drag and thrust error -> the NMPC (disturbance.py)."""
