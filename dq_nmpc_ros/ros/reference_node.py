"""The reference node: a trajectory from YAML, published as windows of coming points.

At ``publish_rate_hz`` (>= 20 Hz) it publishes on ``reference/trajectory``
(trajectory_msgs/MultiDOFJointTrajectory, reliable, transient local) the flat-output
reference of :func:`~dq_nmpc_ros.trajectories.make_trajectory` sampled at
``t, t + window_dt_s, ..., t + (window_points - 1) window_dt_s``, where ``t`` (s) is the time
since the node started (the trajectory's own ``start_delay_s`` hold included). Each message
is stamped with the node clock's now; ``time_from_start`` of point k is ``k window_dt_s``.
Poses are in ``world_frame``; ``joint_names = [body_frame]``. Velocities: linear world,
angular body; accelerations the same (see :mod:`dq_nmpc_ros.ros.conversions`).

Parameters: :class:`~dq_nmpc_ros.trajectories.ReferenceConfig` (every field, dotted names for
the nested blocks) plus ``world_frame`` / ``body_frame`` (read-only) and ``vehicle`` (whose
gravity the flatness uses; read-only). A live parameter change rebuilds the trajectory
(the time origin is kept). Logs ``reference ready``.
"""

import sys

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.node_config import REFERENCE_RANGES, REFERENCE_READ_ONLY
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.trajectories import ReferenceConfig, make_trajectory, sample_reference
from dq_nmpc_ros.vehicles import load_vehicle

_EXTRA = {'world_frame': ('world', 'world frame id (ENU) of the reference poses'),
          'body_frame': ('base_link', 'body frame id (FLU): the joint name of the points'),
          'vehicle': ('paper_quad', 'vehicle name or file (gravity for the flatness)')}


def reference_window(source, source_time_s, times_s, vehicle, stamp_s, world_frame,
                     body_frame):
    """A ``reference/trajectory`` message: ``source`` sampled at its own times ``times_s``.

    ``source_time_s`` (s): the source's time at ``stamp_s`` (s, the node clock), so point k's
    ``time_from_start`` is ``times_s[k] - source_time_s``; full references by flatness for
    ``vehicle`` (a VehicleConfig). Shared by this node and the flight manager.
    """
    samples = sample_reference(source, times_s, vehicle)
    msg = conv.samples_to_trajectory(samples, source_time_s, world_frame, body_frame)
    msg.header.stamp = conv.seconds_to_stamp(stamp_s)
    return msg


class ReferenceNode(Node):
    """See the module docstring. Raises ValueError (ParameterError) for bad parameters."""

    def __init__(self, node_name='reference', **kwargs):
        super().__init__(node_name, **kwargs)
        for name, (default, text) in _EXTRA.items():
            self.declare_parameter(name, default,
                                   ParameterDescriptor(description=text, read_only=True))
        self.world_frame = self.get_parameter('world_frame').value
        self.body_frame = self.get_parameter('body_frame').value
        try:
            self.vehicle = load_vehicle(self.get_parameter('vehicle').value)
        except ValueError as error:
            raise ParameterError(f'vehicle: {error}') from error
        self.params = ConfigParameters(self, ReferenceConfig, REFERENCE_READ_ONLY,
                                       REFERENCE_RANGES, apply=self._apply_config,
                                       extra_names=_EXTRA)
        self.config = self.params.config
        self.source = make_trajectory(self.config)
        self.start_s = self._now_s()
        self.published = 0
        self.pub = self.create_publisher(MultiDOFJointTrajectory, qos.TOPIC_REFERENCE_TRAJECTORY,
                                         qos.REFERENCE_PUBLISHER_QOS)
        self.create_timer(1.0 / self.config.publish_rate_hz, self._on_timer)
        self._on_timer()
        c = self.config
        self.get_logger().info(
            f'reference ready: {c.trajectory}, {c.window_points} points x {c.window_dt_s:g} s '
            f'at {c.publish_rate_hz:g} Hz')

    def _now_s(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _apply_config(self, config):
        """Rebuild the trajectory source (ValueError refuses the change)."""
        self.source = make_trajectory(config)
        self.config = config

    def window(self, now_s):
        """The message for node-clock time ``now_s`` (s)."""
        t = now_s - self.start_s
        return reference_window(self.source, t, self.config.window_times(t), self.vehicle,
                                now_s, self.world_frame, self.body_frame)

    def _on_timer(self):
        self.pub.publish(self.window(self._now_s()))
        self.published += 1


def main(args=None):
    """Executable ``reference``: spin until SIGINT/SIGTERM; exit code 0 (1: bad parameters)."""
    return run_node(ReferenceNode, args, 'reference')


if __name__ == '__main__':
    sys.exit(main())
