"""The flight manager node in its own process, the test's probe acting as the vehicle.

The probe (an rclpy node in the test process, loopback discovery, a random domain) serves
real std_srvs services ``sim/arm`` and ``sim/kill``, publishes ``odom``, ``cmd/rates_thrust``,
``vehicle/armed`` and ``vehicle/landed_state``, and calls the manager's services. Its
"vehicle" follows the manager's reference windows (the first point of the latest window)
down to the floor at z = 0, where it rests with the minimum thrust; ``climbs = False`` keeps
it on the floor. Checked: every phase from the floor and back, each refusal's reason, the
takeoff timeout, a vehicle that refuses to arm, odometry lost in the air and on the floor,
a manager restarted over a flying vehicle, a kill in the air, and the arena's rules.
"""

import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from ros_helpers import Probe, node_argv
from std_msgs.msg import Bool, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import ProcessGroup
from dq_nmpc_ros.vehicles import load_vehicle

pytestmark = pytest.mark.ros

READY_TIMEOUT_S = 60.0
VEHICLE = load_vehicle('paper_quad')
FEED_PERIOD_S = 0.02  # 50 Hz odometry and commands from the probe's vehicle
#: Quick flights: a 1 m climb at 1 m/s (1.9 s), a fast landing, short timeouts.
FAST = {'takeoff_height_m': 1.0, 'takeoff_speed_m_s': 1.0, 'land_speed_m_s': 0.5,
        'land_depth_m': 0.5, 'takeoff_timeout_s': 1.5, 'vehicle_state_timeout_s': 2.0,
        'disarm_retry_s': 0.5, 'vehicle_call_timeout_s': 3.0}
MISSION = {'name': 'test_circle', 'steps': [
    {'takeoff': {}},
    {'trajectory': {'name': 'circle', 'duration_s': 30.0, 'v_max_m_s': 1.0, 'ramp_s': 1.0,
                    'circle': {'radius_m': 0.5, 'height_m': 1.0, 'center_m': [-0.5, 0.0]}}},
    {'land': {}}]}


class VehicleRig:
    """The manager process and the probe's vehicle (see the module docstring)."""

    def __init__(self, env, tmp_path, overrides=None, position=(0.0, 0.0, 0.0), armed=False,
                 landed_state='on_ground'):
        self.tmp_path = tmp_path
        self.group = ProcessGroup(env=env, log_dir=tmp_path)
        self.probe = probe = Probe(env)
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.armed, self.landed_state = armed, landed_state
        self.climbs, self.feeding = True, True
        self.arm_answer = (True, 'armed')  # (success, message) of the next arm request
        self.arm_calls, self.kill_calls = [], []
        self.states = probe.record(qos.TOPIC_FLIGHT_STATE, String, qos.FLIGHT_STATE_QOS)
        self._phase_cursor = 0
        self.steps = probe.record(qos.TOPIC_FLIGHT_STEP, String, qos.FLIGHT_STATE_QOS)
        self.windows = probe.record(qos.TOPIC_REFERENCE_TRAJECTORY, MultiDOFJointTrajectory,
                                    qos.REFERENCE_SUBSCRIPTION_QOS)
        self.diags = probe.record(qos.TOPIC_DIAGNOSTICS, DiagnosticArray, qos.DEFAULT_QOS)
        self.odom_pub = probe.publisher(qos.TOPIC_ODOM, Odometry, qos.SENSOR_QOS)
        self.cmd_pub = probe.publisher(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        self.armed_pub = probe.publisher(qos.TOPIC_VEHICLE_ARMED, Bool, qos.FLIGHT_STATE_QOS)
        self.landed_pub = probe.publisher(qos.TOPIC_VEHICLE_LANDED_STATE, String,
                                          qos.FLIGHT_STATE_QOS)
        self.goal_pub = probe.publisher(qos.TOPIC_FLIGHT_GOAL, PoseStamped,
                                        qos.REFERENCE_SUBSCRIPTION_QOS)
        probe.node.create_service(SetBool, 'sim/arm', self._on_arm)
        probe.node.create_service(Trigger, 'sim/kill', self._on_kill)
        self.clients = {name: probe.node.create_client(
            SetBool if name == 'arm' else Trigger, f'flight_manager/{name}')
            for name in ('arm', 'takeoff', 'land', 'hold', 'start_mission', 'kill')}
        self._publish_vehicle_state()
        self.overrides = dict(FAST, **(overrides or {}))
        self.manager = None
        self.start_manager()

    def start_manager(self):
        self.manager = self.group.start(
            node_argv('flight_manager', 'default', self.overrides), name='flight_manager',
            ready_pattern='flight_manager ready', timeout_ready=READY_TIMEOUT_S)
        self.probe.wait_for(lambda: self.odom_pub.get_subscription_count() > 0
                            and self.probe.node.count_clients('sim/arm') > 0, 20.0,
                            'the manager subscribing to odom and finding sim/arm', self._feed,
                            FEED_PERIOD_S)

    # -- the vehicle -----------------------------------------------------------------------
    def _publish_vehicle_state(self):
        self.armed_pub.publish(Bool(data=self.armed))
        self.landed_pub.publish(String(data=self.landed_state))

    def _on_arm(self, request, response):
        self.arm_calls.append(bool(request.data))
        if request.data:
            response.success, response.message = self.arm_answer
            self.armed = self.armed or response.success
        elif self.landed_state != 'on_ground':
            response.success, response.message = False, 'disarm refused: not landed'
        else:
            response.success, response.message, self.armed = True, 'disarmed', False
        self._publish_vehicle_state()
        return response

    def _on_kill(self, request, response):
        self.kill_calls.append(time.monotonic())
        self.armed = False
        self._publish_vehicle_state()
        response.success, response.message = True, 'killed: motors stopped'
        return response

    def _reference_now(self):
        """Position and velocity of the latest window's first point, or None."""
        if not self.windows:
            return None
        samples, reason = conv.trajectory_to_samples(self.windows[-1][1], VEHICLE)
        assert samples is not None, reason
        return samples.position[0], samples.velocity[0]

    def _feed(self):
        if not self.feeding:
            return
        flying = self.states and self.states[-1][1].data in ('takeoff', 'hold', 'mission',
                                                             'landing')
        thrust = VEHICLE.thrust_min_n
        reference = self._reference_now() if flying and self.armed else None
        if reference is not None and self.climbs:
            self.position, self.velocity = reference[0].copy(), reference[1].copy()
            thrust = VEHICLE.hover_thrust_n
        if self.position[2] <= 0.0:
            self.position[2], self.velocity, thrust = 0.0, np.zeros(3), VEHICLE.thrust_min_n
        landed_state = 'on_ground' if self.position[2] <= 0.01 else 'in_air'
        if landed_state != self.landed_state:
            self.landed_state = landed_state
            self._publish_vehicle_state()
        now = self.probe.now_s()
        state = np.concatenate([self.position, self.velocity, [1.0, 0.0, 0.0, 0.0],
                                np.zeros(3)])
        self.odom_pub.publish(conv.state_to_odometry(now, state))
        command = TwistStamped()
        command.header.stamp = conv.seconds_to_stamp(now)
        command.twist.linear.z = thrust / VEHICLE.mass_kg
        self.cmd_pub.publish(command)

    def spin(self, seconds):
        self.probe.spin_for(seconds, self._feed, FEED_PERIOD_S)

    def wait_phase(self, phase, timeout=15.0):
        """Wait until ``phase`` is published after the previous wait's (or is the current one).

        A phase may last a few ms (``landed`` -> ``disarmed`` once the disarm is accepted), so
        the history is searched, not only the newest message.
        """
        def seen():
            for index in range(self._phase_cursor, len(self.states)):
                if self.states[index][1].data == phase:
                    self._phase_cursor = index + 1
                    return True
            return self.phase() == phase

        self.probe.wait_for(seen, timeout, f'flight/state {phase} (last {self.phase()!r})',
                            self._feed, FEED_PERIOD_S)

    def phase(self):
        return self.states[-1][1].data if self.states else None

    def call(self, name, data=None, timeout=20.0):
        """Call the manager's ``~/<name>``; ``(success, message, seconds to the answer)``."""
        client = self.clients[name]
        self.probe.wait_for(client.service_is_ready, 10.0, f'flight_manager/{name}',
                            self._feed, FEED_PERIOD_S)
        request = SetBool.Request(data=data) if name == 'arm' else Trigger.Request()
        start = time.monotonic()
        future = client.call_async(request)
        self.probe.wait_for(future.done, timeout, f'the answer of {name}', self._feed,
                            FEED_PERIOD_S)
        result = future.result()
        return result.success, result.message, time.monotonic() - start

    def first_call(self, name, data=None):
        """An idempotent first call (a refusal), repeated until its reply path is matched."""
        client = self.clients[name]
        self.probe.wait_for(client.service_is_ready, 10.0, f'flight_manager/{name}',
                            self._feed, FEED_PERIOD_S)
        request = SetBool.Request(data=data) if name == 'arm' else Trigger.Request()
        result = self.probe.first_answer(lambda: client.call_async(request), name)
        return result.success, result.message

    def diagnostics(self):
        for _, msg in reversed(self.diags):
            status = diag_msgs.find_status(msg, ': flight')
            if status is not None:
                return {kv.key: kv.value for kv in status.values}
        return {}

    def close(self):
        self.group.stop_all()
        self.probe.close()


@pytest.fixture
def rig_factory(ros_domain_env, tmp_path):
    rigs = []

    def make(**kwargs):
        rig = VehicleRig(ros_domain_env, tmp_path, **kwargs)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def window_positions(records):
    """First-point positions (K, 3) of recorded windows."""
    out = []
    for _, msg in records:
        p = msg.points[0].transforms[0].translation
        out.append((p.x, p.y, p.z))
    return np.array(out)


def test_phases_from_the_floor_and_back(rig_factory, tmp_path):
    mission = tmp_path / 'mission.yaml'
    mission.write_text(yaml.safe_dump(MISSION))
    rig = rig_factory(overrides={'mission_file': str(mission)})
    rig.wait_phase('disarmed')
    # Refusals on the floor, answered at once with their reasons; nothing is flown.
    assert rig.first_call('takeoff') == (False, 'takeoff refused: phase is disarmed (arm '
                                                'first)')
    for name, reason in (('land', 'land refused: the vehicle is on the floor (phase '
                                  'disarmed)'),
                         ('hold', 'hold refused: the vehicle is on the floor (phase disarmed)'),
                         ('start_mission', 'start_mission refused: phase is disarmed (start it '
                                           'from hold, or from armed with a takeoff step)')):
        assert rig.first_call(name) == (False, reason)
    assert rig.first_call('arm', False) == (True, 'already disarmed')
    assert rig.windows == [] and rig.arm_calls == []

    success, message, _ = rig.call('arm', True)
    assert (success, message) == (True, 'armed: armed') and rig.arm_calls == [True]
    rig.wait_phase('armed')
    success, message, seconds = rig.call('land')
    assert not success and message == 'land refused: the vehicle is on the floor (phase armed)'
    assert seconds < 1.0

    success, message, _ = rig.call('takeoff')
    assert success and message == 'takeoff to 1.00 m at up to 1 m/s', message
    rig.wait_phase('takeoff', 2.0)
    rig.wait_phase('hold', 10.0)
    climb = window_positions(rig.windows)
    assert climb[0, 2] < 0.2 and climb[-1, 2] == pytest.approx(1.0, abs=0.02)
    assert np.all(np.diff(climb[:, 2]) >= -1e-9) and climb[:, 2].max() <= 1.0 + 1e-9
    success, message, _ = rig.call('takeoff')
    assert (success, message) == (False, 'takeoff refused: already in the air (phase hold)')

    before = len(rig.windows)
    success, message, _ = rig.call('start_mission')
    assert success and message == ('mission test_circle started: 2/3 trajectory circle '
                                   '(takeoff step skipped: in the air)'), message
    rig.wait_phase('mission', 2.0)
    assert rig.steps[-1][1].data == '2/3 trajectory circle'
    rig.spin(3.0)
    flown = window_positions(rig.windows[before:])
    assert np.ptp(flown[:, 0]) > 0.3 and np.ptp(flown[:, 1]) > 0.3  # the circle, not a hold
    success, message, _ = rig.call('start_mission')
    assert not success and message.startswith('start_mission refused: the mission is already '
                                              'running (step 2/3 trajectory circle)')

    success, message, _ = rig.call('land')
    assert (success, message) == (True, 'landing')
    rig.wait_phase('landing', 2.0)
    assert rig.steps[-1][1].data == ''
    rig.wait_phase('landed', 20.0)
    rig.wait_phase('disarmed', 10.0)
    assert rig.arm_calls == [True, False] and not rig.armed
    descent = window_positions(rig.windows)
    assert descent[-1, 2] < 0.0  # the descent reference went on below the floor

    # Again, and a kill in the air: sim/kill called, the phase at once disarmed.
    assert rig.call('arm', True)[0]
    rig.wait_phase('armed')
    assert rig.call('takeoff')[0]
    rig.wait_phase('takeoff', 2.0)
    rig.spin(0.5)
    success, message, _ = rig.call('kill')
    assert (success, message) == (True, 'kill: killed: motors stopped')
    assert len(rig.kill_calls) == 1
    rig.wait_phase('disarmed', 2.0)
    log = rig.manager.log_text()
    assert 'kill requested in phase takeoff: forced disarm in the air: the vehicle falls' in log
    rig.spin(1.0)
    values = rig.diagnostics()
    assert values['phase'] == 'disarmed' and values['kills'] == '1'
    assert values['landings'] == '1' and values['takeoffs'] == '2', values


def test_vehicle_refusal_and_takeoff_timeout(rig_factory):
    rig = rig_factory(overrides={'kill_service': 'nowhere/kill'})
    rig.wait_phase('disarmed')
    rig.first_call('takeoff')
    rig.arm_answer = (False, 'PX4: arming denied: preflight checks failed')
    success, message, _ = rig.call('arm', True)
    assert (success, message) == (False, 'arm failed: PX4: arming denied: preflight checks '
                                         'failed')
    rig.spin(0.5)
    assert rig.phase() == 'disarmed'
    rig.arm_answer = (True, 'armed')
    assert rig.call('arm', True)[0]
    rig.wait_phase('armed')
    rig.climbs = False  # e.g. PX4 not following the offboard setpoints
    assert rig.call('takeoff')[0]
    rig.wait_phase('takeoff', 2.0)
    rig.wait_phase('landed', 5.0)
    rig.wait_phase('disarmed', 5.0)
    assert rig.arm_calls == [True, True, False]
    assert ('takeoff aborted: climbed 0.00 m in 1.5 s (< takeoff_min_climb_m = 0.1 m): '
            'disarming') in rig.manager.log_text()
    # A kill with no kill service: refused by ROS, reported; the phase is disarmed anyway.
    assert rig.call('kill')[:2] == (False, 'kill: service /nowhere/kill is not available')
    assert rig.phase() == 'disarmed' and rig.kill_calls == []


def test_odometry_lost_in_the_air_lands_and_on_the_floor_disarms(rig_factory):
    rig = rig_factory()
    rig.wait_phase('disarmed')
    rig.first_call('takeoff')
    assert rig.call('arm', True)[0]
    rig.wait_phase('armed')
    rig.feeding = False
    rig.wait_phase('disarmed', 5.0)  # no odometry on the floor: disarmed
    assert rig.arm_calls == [True, False]
    assert 'odometry lost (no odometry for' in rig.manager.log_text()
    rig.feeding = True
    rig.spin(0.5)
    assert rig.call('arm', True)[0]
    rig.wait_phase('armed')
    assert rig.call('takeoff')[0]
    rig.wait_phase('hold', 10.0)
    rig.feeding = False
    rig.wait_phase('landing', 3.0)
    assert 'in phase hold: landing (touchdown is detected once odometry returns)' in \
        rig.manager.log_text()
    rig.spin(2.0)
    assert rig.phase() == 'landing'  # no touchdown without odometry
    rig.feeding = True
    rig.wait_phase('landed', 15.0)
    rig.wait_phase('disarmed', 5.0)


def test_restarted_manager_holds_a_flying_vehicle(rig_factory):
    rig = rig_factory(position=(0.5, -0.3, 1.2), armed=True, landed_state='in_air')
    rig.wait_phase('hold', 10.0)
    rig.spin(1.0)
    held = window_positions(rig.windows)
    np.testing.assert_allclose(held[-1], [0.5, -0.3, 1.2], atol=1e-6)
    assert rig.arm_calls == []
    rig.manager.stop()  # the manager dies; the vehicle stays where it is, armed
    rig.spin(1.0)  # take the old manager's last messages
    rig.states.clear()
    rig.start_manager()
    line = 'phase None -> hold: the vehicle is armed, in the air: holding where it stops'
    rig.probe.wait_for(lambda: line in rig.manager.log_text(), 15.0, 'the takeover',
                       rig._feed, FEED_PERIOD_S)
    rig.wait_phase('hold', 10.0)
    assert rig.states[0][1].data == 'hold' and rig.arm_calls == []


def test_arena_refusals_goal_and_breach(rig_factory, tmp_path):
    rig = rig_factory(overrides={'arena_file': 'paper'})
    rig.wait_phase('disarmed')
    rig.first_call('takeoff')
    assert rig.call('arm', True)[0]
    rig.wait_phase('armed')
    assert rig.call('takeoff')[0]
    rig.wait_phase('hold', 10.0)

    def goal(x, y, z):
        msg = conv.pose_to_pose_stamped(rig.probe.now_s(), [x, y, z], [1.0, 0.0, 0.0, 0.0])
        rig.goal_pub.publish(msg)

    rig.probe.wait_for(lambda: rig.goal_pub.get_subscription_count() > 0, 10.0, 'flight/goal')
    wrong = conv.pose_to_pose_stamped(rig.probe.now_s(), [1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0],
                                      frame_id='map')
    rig.goal_pub.publish(wrong)
    rig.spin(0.5)  # keep last 1: one goal at a time
    goal(0.0, 3.0, 1.0)  # beyond the 2.25 m wall
    rig.spin(1.0)
    assert "goal refused: the move leaves the arena" in rig.manager.log_text()
    assert "goal refused: frame_id 'map' is not world_frame 'world'" in rig.manager.log_text()
    assert '> 1.75 m (max 2.25 m - margin 0.5 m)' in rig.manager.log_text()
    goal(1.0, 1.0, 1.5)
    rig.probe.wait_for(lambda: np.allclose(window_positions(rig.windows[-1:])[0],
                                           [1.0, 1.0, 1.5], atol=1e-3), 10.0,
                       'the goto reaching the goal', rig._feed, FEED_PERIOD_S)
    # A breach: the vehicle is pushed past the wall margin; hold inside, then land.
    rig.climbs = False
    rig.position = np.array([1.0, 1.95, 1.5])
    rig.spin(0.5)
    log = rig.manager.log_text()
    assert ('arena breach: y = 1.95 m > 1.75 m (max 2.25 m - margin 0.5 m) (beyond the '
            'margin by more than breach_tolerance_m = 0.1 m): holding at the nearest inside '
            'point (1.00, 1.75, 1.50) m, then landing') in log, log
    rig.climbs = True
    rig.wait_phase('landing', 10.0)
    rig.wait_phase('disarmed', 20.0)
    assert window_positions(rig.windows)[:, 1].max() <= 1.75 + 1e-6


def test_mission_outside_the_arena_is_refused_before_anything_starts(ros_domain_env,
                                                                     tmp_path):
    mission = tmp_path / 'wide.yaml'
    mission.write_text(yaml.safe_dump({'steps': [
        {'takeoff': {}}, {'goto': {'position_m': [0.0, 2.0, 1.5]}}, {'land': {}}]}))
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        manager = group.start(node_argv('flight_manager', 'default',
                                        {'arena_file': 'paper', 'mission_file': str(mission)}),
                              name='flight_manager')
        assert manager.wait(timeout=120) == 1
    text = manager.log_text()
    assert ('refusing to start: mission ' in text and 'mission step 2/3 goto leaves the arena'
            in text and '> 1.75 m (max 2.25 m - margin 0.5 m)' in text), text
