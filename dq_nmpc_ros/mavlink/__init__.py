"""MAVLink side of the PX4 bridge, without ROS.

- :mod:`~dq_nmpc_ros.mavlink.frames`: ENU/FLU <-> NED/FRD (the only place);
- :mod:`~dq_nmpc_ros.mavlink.thrust_map`: newtons <-> PX4 normalized thrust;
- :mod:`~dq_nmpc_ros.mavlink.config`: :class:`BridgeConfig`;
- :mod:`~dq_nmpc_ros.mavlink.connection`: URLs, opening a port, reading messages (imported on
  demand: importing it selects MAVLink 2 in pymavlink for the whole process);
- :mod:`~dq_nmpc_ros.mavlink.signing`, :mod:`~dq_nmpc_ros.mavlink.telemetry`,
  :mod:`~dq_nmpc_ros.mavlink.commands`: signing keys, telemetry types, PX4 modes and commands;
- :mod:`~dq_nmpc_ros.mavlink.link`: :class:`MavlinkLink`, the link that uses them.
"""

from dq_nmpc_ros.mavlink.config import BridgeConfig  # noqa: F401
from dq_nmpc_ros.mavlink.thrust_map import ThrustMap, ThrustMapConfig  # noqa: F401
