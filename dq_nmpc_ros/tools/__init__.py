"""Tools run as plain processes (may import rclpy): px4_sim, bag, flight."""
