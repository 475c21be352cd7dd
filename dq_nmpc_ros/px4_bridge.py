"""Executable ``px4_bridge``: the PX4 bridge node (see :mod:`dq_nmpc_ros.ros.bridge_node`).

``python -m dq_nmpc_ros.px4_bridge [--ros-args --params-file config/bridge.yaml
-p url:=udpin:127.0.0.1:14540 -p vehicle:=px4_1500g]`` (or ``ros2 run dq_nmpc_ros
px4_bridge ...``). Spins the node in a single-threaded executor until SIGINT or SIGTERM, then
closes the MAVLink link and shuts ROS down. Exits 0 on SIGINT/SIGTERM and 1, with the reason
on stderr, for invalid parameters or a MAVLink port that cannot be opened.
"""

import sys


def main(args=None):
    """Run the bridge node until SIGINT/SIGTERM; return the exit code (0; 1: bad params)."""
    from dq_nmpc_ros.ros.bridge_node import BridgeNode
    from dq_nmpc_ros.ros.params import run_node

    return run_node(BridgeNode, args, 'px4_bridge')


if __name__ == '__main__':
    sys.exit(main())
