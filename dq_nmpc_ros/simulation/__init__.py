"""Offline simulator: the plant, the closed loop and its metrics."""

from dq_nmpc_ros.simulation.config import PlantConfig, RateLoopConfig  # noqa: F401
from dq_nmpc_ros.simulation.plant import Plant, hover_state  # noqa: F401
