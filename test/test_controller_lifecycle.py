"""The managed (lifecycle) controller in its own process, driven through lifecycle_msgs services.

The probe feeds hover odometry (stamped with its clock) and drives the node in the namespace
``/uav1``: unconfigured (no topics) -> configure (solver built, no setpoints) -> activate
(setpoints, RViz topics) -> deactivate (no setpoint computed from odometry stamped after the
transition returned) -> cleanup (topics gone). A node whose vehicle cannot be loaded fails
configure through the error transition and stays alive, unconfigured. The diagnostics of the
namespaced node carry ``hardware_id`` ``/uav1``.
"""

import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry, Path
from ros_helpers import Probe, controller_override_args
from visualization_msgs.msg import Marker, MarkerArray

from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES, ProcessGroup
from dq_nmpc_ros.ros.visualization import MARKER_M_PER_WEIGHT

NAMESPACE = '/uav1'
NODE = f'{NAMESPACE}/controller'
HOVER = np.array([0.5, -0.2, 1.2, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0])
ODOM_PERIOD_S = 0.01
READY_TIMEOUT_S = 90.0


def _argv(overrides=()):
    argv = [sys.executable, '-m', EXECUTABLE_MODULES['controller_lifecycle'], '--ros-args',
            '-r', f'__ns:={NAMESPACE}', '--params-file', str(config_file('controller.yaml')),
            *controller_override_args()]
    for item in overrides:
        argv += ['-p', item]
    return argv


class Lifecycle:
    """ChangeState/GetState clients of ``node`` on the probe."""

    def __init__(self, probe, node):
        self.probe = probe
        self.change = probe.node.create_client(ChangeState, f'{node}/change_state')
        self.get = probe.node.create_client(GetState, f'{node}/get_state')
        probe.wait_for(lambda: self.change.service_is_ready() and self.get.service_is_ready(),
                       30.0, f'the lifecycle services of {node}')
        # GetState is idempotent: it is retried until answered, so that the reply path is
        # matched before the first (non-idempotent) ChangeState goes out.
        probe.first_answer(lambda: self.get.call_async(GetState.Request()),
                           f'{node}/get_state')

    def _call(self, client, request, timeout=READY_TIMEOUT_S):
        future = client.call_async(request)
        self.probe.wait_for(future.done, timeout, f'{client.srv_name}')
        return future.result()

    def state(self):
        return self._call(self.get, GetState.Request()).current_state.id

    def transition(self, transition_id, **spin):
        return self._call(self.change, ChangeState.Request(
            transition=Transition(id=transition_id))).success


@pytest.mark.ros
def test_lifecycle_transitions_gate_the_setpoints(ros_domain_env, tmp_path):
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        node = group.start(_argv(), name='controller_lifecycle',
                           ready_pattern='controller unconfigured', timeout_ready=30.0)
        ns = NAMESPACE + '/'
        cmds = probe.record(ns + qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        paths = probe.record(ns + qos.TOPIC_REFERENCE_PATH, Path, qos.DEFAULT_QOS)
        markers = probe.record(ns + qos.TOPIC_MARKERS, MarkerArray, qos.DEFAULT_QOS)
        diags = probe.record(qos.TOPIC_DIAGNOSTICS, DiagnosticArray, qos.DEFAULT_QOS)
        odom = probe.publisher(ns + qos.TOPIC_ODOM, Odometry, qos.SENSOR_QOS)
        sent = []

        def feed():
            stamp = probe.now_s()
            sent.append(stamp)
            odom.publish(conv.state_to_odometry(stamp, HOVER))

        lifecycle = Lifecycle(probe, NODE)
        assert lifecycle.state() == State.PRIMARY_STATE_UNCONFIGURED
        assert probe.node.count_publishers(ns + qos.TOPIC_CMD_RATES_THRUST) == 0

        assert lifecycle.transition(Transition.TRANSITION_CONFIGURE)
        assert lifecycle.state() == State.PRIMARY_STATE_INACTIVE
        node.wait_for_line('controller configured', 5.0)
        probe.spin_for(1.5, every=feed, period=ODOM_PERIOD_S)
        assert cmds == [], 'an inactive controller published setpoints'
        probe.wait_for(lambda: diags, 5.0, 'diagnostics of the inactive node')
        solver = diag_msgs.find_status(diags[-1][1], ': solver')
        assert solver.name == f'{NODE}: solver' and solver.hardware_id == NAMESPACE
        assert solver.message.startswith('inactive')

        assert lifecycle.transition(Transition.TRANSITION_ACTIVATE)
        assert lifecycle.state() == State.PRIMARY_STATE_ACTIVE
        probe.wait_for(lambda: len(cmds) > 30 and paths and markers, 10.0,
                       'setpoints and RViz topics of the active node', every=feed,
                       period=ODOM_PERIOD_S)
        hover = cmds[-1][1].twist
        assert abs(hover.linear.z - 9.81) < 0.5  # hover: thrust / mass = g
        path = paths[-1][1]
        assert path.header.frame_id == 'world' and len(path.poses) == 21
        assert np.allclose([conv.vector_from_ros(p.pose.position) for p in path.poses],
                           HOVER[0:3], atol=1e-9)  # holding the first odometry's position
        thrust = next(m for m in markers[-1][1].markers if m.ns == 'thrust')
        assert thrust.type == Marker.ARROW and thrust.header.frame_id == 'world'
        start, end = (conv.vector_from_ros(p) for p in thrust.points)
        assert np.allclose(start, HOVER[0:3], atol=1e-9)
        np.testing.assert_allclose(end - start, [0, 0, MARKER_M_PER_WEIGHT], atol=0.05)
        disturbance = next(m for m in markers[-1][1].markers if m.ns == 'disturbance')
        # The estimator is on by default: its arrow is drawn (short at hover: no disturbance).
        assert disturbance.action == Marker.ADD and disturbance.type == Marker.ARROW
        tail, head = (conv.vector_from_ros(p) for p in disturbance.points)
        assert np.allclose(tail, HOVER[0:3], atol=1e-9)
        assert np.linalg.norm(head - tail) < 0.2 * MARKER_M_PER_WEIGHT

        assert lifecycle.transition(Transition.TRANSITION_DEACTIVATE)
        stopped = probe.now_s()
        assert lifecycle.state() == State.PRIMARY_STATE_INACTIVE
        probe.spin_for(1.5, every=feed, period=ODOM_PERIOD_S)
        late = [m for _, m in cmds if conv.stamp_to_seconds(m.header.stamp) > stopped]
        assert late == [], f'{len(late)} setpoints from odometry sent after deactivate'
        assert any(s > stopped for s in sent)

        assert lifecycle.transition(Transition.TRANSITION_CLEANUP)
        assert lifecycle.state() == State.PRIMARY_STATE_UNCONFIGURED
        probe.wait_for(lambda: probe.node.count_publishers(
            ns + qos.TOPIC_CMD_RATES_THRUST) == 0, 10.0, 'the setpoint publisher to go')
        assert node.running()
    assert 'controller active' in node.log_text() and 'controller inactive' in node.log_text()


@pytest.mark.ros
def test_configure_failure_takes_the_error_transition(ros_domain_env, tmp_path):
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        node = group.start(_argv(['vehicle:=no_such_vehicle']), name='controller_lifecycle',
                           ready_pattern='controller unconfigured', timeout_ready=30.0)
        lifecycle = Lifecycle(probe, NODE)
        assert not lifecycle.transition(Transition.TRANSITION_CONFIGURE)
        assert lifecycle.state() == State.PRIMARY_STATE_UNCONFIGURED
        node.wait_for_line('controller error: configure failed: vehicle', 5.0)
        node.wait_for_line('error processing done: unconfigured', 5.0)
        assert not lifecycle.transition(Transition.TRANSITION_ACTIVATE)  # not available
        node.wait_for_line('refused lifecycle transition', 5.0)
        time.sleep(0.2)
        assert node.running()
        assert probe.node.count_publishers(f'{NAMESPACE}/{qos.TOPIC_CMD_RATES_THRUST}') == 0
