"""Executable ``sim``: the sim node (see :mod:`dq_nmpc_ros.ros.sim_node`).

``python -m dq_nmpc_ros.sim [--ros-args --params-file config/sim.yaml -p NAME:=VALUE]``
(or ``ros2 run dq_nmpc_ros sim ...``). Exits 0 on SIGINT/SIGTERM and 1, with the reason on
stderr, when the parameters are invalid.
"""

import sys


def main(args=None):
    """Run the sim node until SIGINT/SIGTERM; return the exit code (0; 1: bad parameters)."""
    from dq_nmpc_ros.ros.sim_node import SimNode
    from dq_nmpc_ros.ros.params import run_node

    return run_node(SimNode, args, 'sim')


if __name__ == '__main__':
    sys.exit(main())
