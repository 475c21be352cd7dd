"""Offline simulator: the plant, the closed loop and its metrics."""

from dq_nmpc_ros.simulation.config import (  # noqa: F401
    GroundConfig, PlantConfig, RateLoopConfig,
)
from dq_nmpc_ros.simulation.plant import Plant, hover_state  # noqa: F401
