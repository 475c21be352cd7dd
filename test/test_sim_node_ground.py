"""The sim node's floor, arming, kill and failsafe over real ROS (a separate process).

The probe (this process, loopback discovery, a random domain) calls ``sim/arm`` and
``sim/kill``, publishes ``cmd/rates_thrust`` and reads ``vehicle/armed``,
``vehicle/landed_state``, ``sim/ground_truth`` and the ``plant`` diagnostics.
"""

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from ros_helpers import Probe, node_argv
from std_msgs.msg import Bool, String
from std_srvs.srv import SetBool, Trigger

from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import ProcessGroup

pytestmark = pytest.mark.ros

G = 9.81
READY_S = 60.0  # a loaded 2-core machine can take half a minute to start a node


class SimProbe:
    """The probe's topics, services and command stream for one sim node."""

    def __init__(self, probe):
        self.probe = probe
        self.armed = probe.record(qos.TOPIC_VEHICLE_ARMED, Bool, qos.VEHICLE_STATE_QOS)
        self.landed = probe.record(qos.TOPIC_VEHICLE_LANDED_STATE, String, qos.VEHICLE_STATE_QOS)
        self.truth = probe.record(qos.TOPIC_GROUND_TRUTH, Odometry, qos.SENSOR_QOS)
        self.diagnostics = probe.record(qos.TOPIC_DIAGNOSTICS, DiagnosticArray, qos.DEFAULT_QOS)
        self.cmd = probe.publisher(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        self.arm_client = probe.node.create_client(SetBool, 'sim/arm')
        self.kill_client = probe.node.create_client(Trigger, 'sim/kill')
        self.accel = None  # m/s² streamed at 50 Hz while spinning, None: silent

    def spin(self, seconds):
        self.probe.spin_for(seconds, every=self._publish, period=0.02)

    def wait(self, predicate, timeout, what):
        self.probe.wait_for(predicate, timeout, what, every=self._publish, period=0.02)

    def _publish(self):
        if self.accel is None:
            return
        msg = TwistStamped()
        msg.header.stamp = self.probe.node.get_clock().now().to_msg()
        msg.twist.linear.z = float(self.accel)
        self.cmd.publish(msg)

    def call(self, client, request, what):
        self.wait(lambda: client.service_is_ready(), 20.0, f'{what} service')
        return self.probe.first_answer(lambda: client.call_async(request), what)

    def arm(self, value):
        return self.call(self.arm_client, SetBool.Request(data=value), 'sim/arm')

    def kill(self):
        return self.call(self.kill_client, Trigger.Request(), 'sim/kill')

    def state(self):
        """(armed, landed_state) last received."""
        return (self.armed[-1][1].data if self.armed else None,
                self.landed[-1][1].data if self.landed else None)

    def z(self):
        return self.truth[-1][1].pose.pose.position.z

    def plant(self):
        """The latest ``sim: plant`` status: (level, message, values)."""
        for _, msg in reversed(self.diagnostics):
            status = diag_msgs.find_status(msg, 'sim: plant')
            if status is not None:
                return status.level, status.message, diag_msgs.diagnostic_values(msg)
        return None, '', {}


@pytest.mark.flaky(reruns=1, reruns_delay=2)  # real processes on 2 shared cores
def test_disarmed_on_the_floor_arm_lift_refused_disarm_and_kill(ros_domain_env, tmp_path):
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        sim = SimProbe(probe)
        node = group.start(node_argv('sim', overrides={'start_armed': False,
                                                       'initial_position': [0.0, 0.0, 0.0]}),
                           name='sim', ready_pattern='sim ready', timeout_ready=READY_S)
        sim.wait(lambda: sim.state() == (False, 'on_ground') and sim.truth, 20.0,
                 'disarmed on the floor')
        # Motors stopped: hover-and-more thrust commands leave it on the floor.
        sim.accel = 1.5 * G
        sim.spin(1.5)
        assert abs(sim.z()) < 1e-9, sim.z()
        sim.wait(lambda: int(sim.plant()[2].get('commands_ignored_disarmed', 0)) > 30, 5.0,
                 'ignored commands in the diagnostics')
        level, message, values = sim.plant()
        assert level == DiagnosticStatus.OK and message == 'disarmed, on_ground', message
        assert values['armed'] == 'False' and values['on_ground'] == 'True'
        assert sim.arm(False).success  # already disarmed

        response = sim.arm(True)
        assert response.success and 'armed on the floor' in response.message, response
        sim.wait(lambda: sim.state() == (True, 'in_air') and sim.z() > 0.3, 10.0,
                 'armed, lifted off')
        # In the air a disarm is refused with PX4's words; the vehicle keeps flying.
        response = sim.arm(False)
        assert not response.success and response.message == 'Disarming denied: not landed'
        assert sim.state()[0] is True
        # The kill stops the motors anywhere: it falls and touches down hard.
        sim.accel = G
        sim.spin(0.5)
        height = sim.z()
        response = sim.kill()
        assert response.success and 'the vehicle falls' in response.message, response
        sim.wait(lambda: sim.state() == (False, 'on_ground'), 10.0, 'fallen to the floor')
        sim.wait(lambda: sim.plant()[2].get('hard_landings') == '1', 5.0, 'the hard landing')
        level, message, values = sim.plant()
        assert level == DiagnosticStatus.WARN and 'hard landing' in message, message
        speed = float(values['last_touchdown_speed_m_s'])
        assert speed > 1.0 and speed == pytest.approx((2 * G * height) ** 0.5, rel=0.15)
        assert float(values['max_penetration_m']) <= 1e-3
        assert abs(sim.z()) < 1e-9
        log = node.log_text()
        assert 'disarm refused: Disarming denied: not landed' in log
        assert 'killed in the air' in log and 'hard touchdown' in log
        codes = group.stop_all()
    assert codes == {'sim': 0}, codes
    # vehicle/armed went False -> True -> False (on change; repeated at 1 Hz).
    changes = [m.data for _, m in sim.armed]
    changes = [a for i, a in enumerate(changes) if i == 0 or a != changes[i - 1]]
    assert changes == [False, True, False], changes


@pytest.mark.flaky(reruns=1, reruns_delay=2)  # real processes on 2 shared cores
def test_a_silent_controller_makes_the_sim_descend_and_disarm(ros_domain_env, tmp_path):
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        sim = SimProbe(probe)
        node = group.start(node_argv('sim', overrides={'initial_position': [0.0, 0.0, 1.0]}),
                           name='sim', ready_pattern='sim ready', timeout_ready=READY_S)
        # start_armed (the default): holding hover thrust, in the air, until a command comes.
        sim.wait(lambda: sim.state() == (True, 'in_air') and sim.truth, 20.0, 'armed in the air')
        sim.spin(1.0)
        assert sim.plant()[2].get('failsafe', 'False') == 'False'
        sim.accel = G  # a controller hovering, then silent
        sim.spin(1.0)
        sim.accel = None
        sim.wait(lambda: sim.plant()[2].get('failsafe') == 'True', 5.0, 'the failsafe')
        level, message, _ = sim.plant()
        assert level == DiagnosticStatus.ERROR and 'failsafe' in message
        sim.wait(lambda: sim.state() == (True, 'on_ground'), 10.0, 'the failsafe landing')
        sim.wait(lambda: sim.state() == (False, 'on_ground'), 5.0, 'the auto-disarm')
        values = sim.plant()[2]
        sim.wait(lambda: sim.plant()[2].get('auto_disarms') == '1', 5.0, 'auto_disarms 1')
        values = sim.plant()[2]
        assert float(values['last_touchdown_speed_m_s']) == pytest.approx(0.5, abs=0.1)
        assert values['hard_landings'] == '0'
        log = node.log_text()
        assert log.count('failsafe: no valid command') == 1, log
        assert 'auto-disarm' in log
        codes = group.stop_all()
    assert codes == {'sim': 0}, codes
