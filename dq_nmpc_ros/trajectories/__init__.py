"""Trajectory sources (flat outputs), differential flatness and ReferenceConfig."""

from dq_nmpc_ros.trajectories.base import FlatOutput, TrajectorySource  # noqa: F401
from dq_nmpc_ros.trajectories.composed import Chain, Delayed, Translated  # noqa: F401
from dq_nmpc_ros.trajectories.config import (  # noqa: F401
    CircleParams, HoverParams, LissajousParams, ReferenceConfig, SetpointParams,
    make_trajectory,
)
from dq_nmpc_ros.trajectories.flatness import (  # noqa: F401
    FullReference, ReferenceSamples, continuous_quaternions, flat_to_reference, reference_at,
    sample_reference,
)
from dq_nmpc_ros.trajectories.sources import (  # noqa: F401
    PAPER_AGGRESSIVE_V_MAX_M_S, PAPER_ROBUSTNESS_V_MAX_M_S, PAPER_TRAJECTORIES, Circle, Hover,
    Lissajous, PhaseRamp, Sampled, Setpoint, paper_trajectory,
)
from dq_nmpc_ros.trajectories.transitions import Line, Quintic, stop  # noqa: F401
