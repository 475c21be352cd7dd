"""The controller's off-path jobs, through a real ControllerNode's callbacks (in process).

The odometry callback is the control path: a reference window that arrives as CDR bytes is
read after the next setpoint's publish, never inside a callback that odometry could wait
for, and the node has no timer besides its watchdog (each timer costs the executor a round;
see dq_nmpc_ros.ros.off_path).
"""

import time

import pytest
from rclpy.serialization import serialize_message

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.trajectories import ReferenceConfig, make_trajectory, sample_reference
from dq_nmpc_ros.vehicles import VehicleConfig
from ros_helpers import controller_parameter_overrides, in_process_context

HOVER = [0.0, 0.0, 1.5] + [0.0] * 3 + [1.0, 0.0, 0.0, 0.0] + [0.0] * 3


@pytest.fixture(scope='module')
def controller():
    from dq_nmpc_ros.ros.controller_node import ControllerNode

    with in_process_context() as context:
        node = ControllerNode(context=context,
                              parameter_overrides=controller_parameter_overrides())
        try:
            yield node
        finally:
            node.destroy_node()


def _odometry(node):
    now = node.get_clock().now().nanoseconds * 1e-9
    return conv.state_to_odometry(now, HOVER, 'world', 'base_link')


def _window_bytes(node, frame_id='world'):
    config = ReferenceConfig(trajectory='hover')
    now = node.get_clock().now().nanoseconds * 1e-9
    samples = sample_reference(make_trajectory(config), config.window_times(0.0),
                               VehicleConfig())
    msg = conv.samples_to_trajectory(samples, 0.0, frame_id, 'base_link')
    msg.header.stamp = conv.seconds_to_stamp(now)
    return serialize_message(msg)


def _step(node):
    """One odometry callback past the 200 Hz rate cap; True if it published a setpoint."""
    time.sleep(0.006)
    before = node.counts['setpoints']
    node._on_odometry(_odometry(node))
    return node.counts['setpoints'] > before


def test_the_watchdog_is_the_only_timer(controller):
    periods = [timer.timer_period_ns for timer in controller.timers]
    assert periods == [int(1e9 / 20.0)]


def test_only_the_subscriptions_carry_qos_event_handlers(controller):
    # Each handler is a waitable the executor walks on every wake-up (qos.QUIET_PUBLISHER_EVENTS);
    # 8 publishers: cmd/rates_thrust, cmd/wrench, predicted_path, reference/path, markers,
    # /diagnostics, disturbance/estimate, controller/step
    ours = [p for p in controller.publishers if p.topic_name != '/parameter_events']
    assert len(ours) == 8 and all(not p.event_handlers for p in ours), \
        {p.topic_name: len(p.event_handlers) for p in ours}
    # an incompatible QoS or type on our inputs is still logged
    assert all(len(s.event_handlers) == 2 for s in controller.subscriptions)
    assert len(list(controller.waitables)) == 2 * (len(list(controller.subscriptions)) + 1)


def test_a_window_is_read_after_the_next_setpoint_while_setpoints_flow(controller):
    assert _step(controller) and _step(controller)
    references = controller.counts['references']
    controller._on_trajectory_bytes(_window_bytes(controller))
    assert controller.counts['references'] == references  # not read in the callback
    assert 'reference' in controller._off_path.pending
    for _ in range(10):  # one job per setpoint; the periodic ones may be first
        assert _step(controller)
        if controller.counts['references'] > references:
            break
    assert controller.counts['references'] == references + 1
    assert controller._reference[0] == 'trajectory'


def test_an_idle_controller_reads_a_window_at_once_and_refuses_bad_bytes(controller):
    time.sleep(0.05)  # no setpoint for longer than the idle time (>= 20 ms)
    references = controller.counts['references']
    controller._on_trajectory_bytes(_window_bytes(controller))
    assert controller.counts['references'] == references + 1
    refused = controller.refused['invalid_reference']
    controller._on_trajectory_bytes(b'\x00\x01\x00\x00garbage')
    assert controller.refused['invalid_reference'] == refused + 1
    controller._on_trajectory_bytes(_window_bytes(controller, frame_id='map'))
    assert controller.refused['wrong_frame'] >= 1


def test_diagnostics_run_after_setpoints(controller):
    published = controller._diag_published
    started = time.monotonic()
    while time.monotonic() - started < 0.7:  # > one 2 Hz diagnostics period
        assert _step(controller)
    assert controller._diag_published > published  # the diagnostics job ran


def test_odometry_arrives_as_bytes_and_is_refused_as_a_message_would_be(controller):
    def fed(msg=None, data=None):
        time.sleep(0.006)  # the 200 Hz rate cap
        before = controller.counts['setpoints']
        controller._on_odometry_bytes(serialize_message(msg) if data is None else data)
        return controller.counts['setpoints'] > before

    assert fed(_odometry(controller))
    for frame_id, child_frame_id in (('map', 'base_link'), ('world', 'imu')):
        msg = _odometry(controller)
        msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
        wrong = controller.refused['wrong_frame']
        assert not fed(msg) and controller.refused['wrong_frame'] == wrong + 1
    msg = _odometry(controller)
    msg.pose.pose.orientation.w = 2.0
    invalid = controller.refused['invalid_odometry']
    assert not fed(msg) and controller.refused['invalid_odometry'] == invalid + 1
    # bytes the reader does not take (big-endian CDR here) go through rclpy's message
    assert not fed(data=b'\x00\x00\x00\x00garbage')
    assert controller.refused['invalid_odometry'] == invalid + 2
    assert fed(_odometry(controller))
