"""Executable ``reference``: the reference node (see :mod:`dq_nmpc_ros.ros.reference_node`).

``python -m dq_nmpc_ros.reference [--ros-args --params-file config/reference.yaml -p NAME:=VALUE]``
(or ``ros2 run dq_nmpc_ros reference ...``). Exits 0 on SIGINT/SIGTERM and 1, with the reason on
stderr, when the parameters are invalid.
"""

import sys


def main(args=None):
    """Run the reference node until SIGINT/SIGTERM; return the exit code (0; 1: bad parameters)."""
    from dq_nmpc_ros.ros.reference_node import ReferenceNode
    from dq_nmpc_ros.ros.params import run_node

    return run_node(ReferenceNode, args, 'reference')


if __name__ == '__main__':
    sys.exit(main())
