"""Executable ``controller``: the controller node (see :mod:`dq_nmpc_ros.ros.controller_node`).

``python -m dq_nmpc_ros.controller [--ros-args --params-file config/controller.yaml]``
(or ``ros2 run dq_nmpc_ros controller ...``). Exits 0 on SIGINT/SIGTERM and 1, with the reason on
stderr, when the parameters are invalid.
"""

import sys


def main(args=None):
    """Run the controller node until SIGINT/SIGTERM; return the exit code (1: bad params)."""
    from dq_nmpc_ros.ros.controller_node import ControllerNode
    from dq_nmpc_ros.ros.params import run_node

    return run_node(ControllerNode, args, 'controller')


if __name__ == '__main__':
    sys.exit(main())
