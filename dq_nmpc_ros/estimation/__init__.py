"""State estimation in the pure core: the disturbance observer (and the mocap estimator)."""
