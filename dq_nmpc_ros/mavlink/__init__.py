"""MAVLink side of the PX4 bridge, without ROS.

- :mod:`~dq_nmpc_ros.mavlink.frames`: ENU/FLU <-> NED/FRD (the only place);
- :mod:`~dq_nmpc_ros.mavlink.thrust_map`: newtons <-> PX4 normalized thrust;
- :mod:`~dq_nmpc_ros.mavlink.config`: :class:`BridgeConfig`;
- :mod:`~dq_nmpc_ros.mavlink.link`: :class:`MavlinkLink` on pymavlink (imported on
  demand: importing it selects MAVLink 2 in pymavlink for the whole process).
"""

from dq_nmpc_ros.mavlink.config import BridgeConfig  # noqa: F401
from dq_nmpc_ros.mavlink.thrust_map import ThrustMap, ThrustMapConfig  # noqa: F401
