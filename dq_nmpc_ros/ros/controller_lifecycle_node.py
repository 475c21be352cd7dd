"""The controller as a managed (lifecycle) node: executable ``controller_lifecycle``.

The same controller as :mod:`dq_nmpc_ros.ros.controller_node` (topics, parameters,
behaviour), driven through the standard lifecycle services (``~/change_state``,
``~/get_state``, lifecycle_msgs). The plain ``controller`` executable stays the default.

- **unconfigured** (at start): parameters declared and validated (a bad parameter file still
  stops the process with exit 1, as for the plain node); nothing built, no topics.
- **configure**: loads the vehicle, builds and compiles the solver, solves once (warm-up),
  creates the subscriptions, publishers and timers. Logs ``controller configured``.
- **activate**: setpoints (``cmd/rates_thrust``, ``cmd/wrench``) and the RViz topics start
  with the next odometry. Logs ``controller active``.
- **deactivate**: setpoints stop at once: no solve runs and the lifecycle publishers drop
  anything after the transition; ``/diagnostics`` continues (the solver status reads
  ``inactive``). Activating again resets the warm start.
- **cleanup**: destroys the topics and the solver (back to unconfigured); **shutdown** the same,
  to finalized.
- **Failure paths -> the error transition**: an exception while configuring (the vehicle
  cannot be loaded, the solver cannot be built), activating or deactivating returns
  ``ERROR``: the node goes through ErrorProcessing, ``on_error`` releases everything and
  returns to unconfigured (logged as ``controller error: ...``); the ChangeState call
  answers ``success: false``. The process keeps running and can be configured again.
- A transition that is not available in the current state (e.g. activate while
  unconfigured) is refused with ``success: false`` and a warning; rclpy 7.1 would raise it in
  the executor (for a transition given by id) and end the process.
"""

import sys

from rclpy._rclpy_pybind11 import RCLError
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from dq_nmpc_ros.ros.controller_node import ControllerCore
from dq_nmpc_ros.ros.params import run_node


class LifecycleControllerNode(ControllerCore, LifecycleNode):
    """See the module docstring. Raises ParameterError for bad parameters at construction."""

    def __init__(self, node_name='controller', **kwargs):
        super().__init__(node_name, **kwargs)
        self._active = False
        self._declare()
        self.get_logger().info('controller unconfigured (lifecycle node): waiting for '
                               'configure')

    def _LifecycleNodeMixin__on_change_state(self, request, response):
        """The ``~/change_state`` service: rclpy's, refusing unavailable transitions."""
        try:
            return super()._LifecycleNodeMixin__on_change_state(request, response)
        except RCLError as error:
            self.get_logger().warning(
                f'refused lifecycle transition {request.transition.id} '
                f'{request.transition.label!r}: not available in this state ({error})')
            response.success = False
            return response

    def _fail(self, what, error):
        self.get_logger().error(f'controller error: {what} failed: {error}')
        return TransitionCallbackReturn.ERROR

    def on_configure(self, state):
        """Build the solver and the topics; ERROR on any failure."""
        try:
            self._build()
            self._create_interfaces(self.create_lifecycle_publisher)
        except Exception as error:  # every failure takes the error transition
            return self._fail('configure', error)
        self.get_logger().info('controller configured: solver built, waiting for activate')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Start setpoints (warm start reset); ERROR on a failure."""
        try:
            self.controller.reset()
            result = super().on_activate(state)
        except Exception as error:
            return self._fail('activate', error)
        self._active = True
        self.get_logger().info('controller active: setpoints start with the next odometry')
        return result

    def on_deactivate(self, state):
        """Stop setpoints at once; ERROR on a failure."""
        self._active = False  # first: no solve and no setpoint from here on
        try:
            result = super().on_deactivate(state)
        except Exception as error:
            return self._fail('deactivate', error)
        self.get_logger().info('controller inactive: setpoints stopped')
        return result

    def _release(self):
        self._active = False
        self._destroy_interfaces()
        self.controller = None

    def on_cleanup(self, state):
        """Release the topics and the solver."""
        self._release()
        self.get_logger().info('controller cleaned up: unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Release the topics and the solver."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Release everything; back to unconfigured."""
        self._release()
        self.get_logger().error('controller error processing done: unconfigured (configure '
                                'again to retry)')
        return TransitionCallbackReturn.SUCCESS


def main(args=None):
    """``controller_lifecycle`` executable: exit 0 on SIGINT/SIGTERM, 1 on bad parameters."""
    return run_node(LifecycleControllerNode, args=args, name='controller_lifecycle')


if __name__ == '__main__':
    sys.exit(main())
