"""The controller's disturbance estimate on ROS: ``disturbance/estimate`` and diagnostics keys.

``disturbance/estimate`` (geometry_msgs/WrenchStamped, the body frame): the estimated
external force rotated into body axes with the measured attitude (N) and the external
torque (body, N·m), stamped with the odometry it was computed from, published with the
commands at most ``rate_hz`` (the node's predicted_path_rate_hz, faster than the
diagnostics). Drag and thrust error go to the diagnostics only.
"""

import time

import numpy as np
from geometry_msgs.msg import WrenchStamped

from dq_nmpc_ros.algebra.quaternion import rotate_inverse
from dq_nmpc_ros.ros import conversions as conv

TOPIC_DISTURBANCE_ESTIMATE = 'disturbance/estimate'


def estimate_message(estimate, rotation, stamp_s, frame_id):
    """WrenchStamped of an estimate (10,) with the body attitude ``rotation`` (4,)."""
    msg = WrenchStamped()
    msg.header.stamp = conv.seconds_to_stamp(stamp_s)
    msg.header.frame_id = frame_id
    conv.vector_to_ros(np.asarray(rotate_inverse(rotation, estimate[0:3])), msg.wrench.force)
    conv.vector_to_ros(estimate[3:6], msg.wrench.torque)
    return msg


class DisturbancePublisher:
    """Publishes a controller's estimate, throttled; see the module docstring."""

    def __init__(self, make_publisher, qos_profile, rate_hz, frame_id):
        self.publisher = make_publisher(WrenchStamped, TOPIC_DISTURBANCE_ESTIMATE, qos_profile)
        self.period_s = 1.0 / rate_hz
        self.frame_id = frame_id
        self._last = -np.inf

    def maybe_publish(self, controller, state, stamp_s):
        """Publish the estimate for the measured ``state`` (13,) if a period has passed."""
        now = time.monotonic()
        if now - self._last < self.period_s or state is None:
            return
        self._last = now
        self.publisher.publish(estimate_message(controller.disturbance_estimate, state[6:10],
                                                stamp_s, self.frame_id))


def disturbance_diagnostics(controller):
    """Diagnostics keys of the estimate and the estimator's counters (clamps included)."""
    estimate = controller.disturbance_estimate
    values = {'disturbance_enabled': controller.config.disturbance.enabled}
    for prefix, rows in (('disturbance_force_n', slice(0, 3)),
                         ('disturbance_torque_n_m', slice(3, 6)),
                         ('disturbance_drag_n_s_m', slice(6, 9))):
        for axis, value in zip('xyz', estimate[rows]):
            values[f'{prefix}_{axis}'] = float(value)
    values['disturbance_thrust_error'] = float(estimate[9])
    values['disturbance_input_mode'] = controller.config.disturbance.input_mode
    for axis, value in zip('xyz', controller.rate_bias_rad_s):
        values[f'disturbance_rate_bias_rad_s_{axis}'] = float(value)
    values.update({f'disturbance_{k}': v for k, v in controller.estimator.counters().items()})
    return values
