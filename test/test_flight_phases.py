"""The controller obeys the flight phases: nothing pushes the vehicle before takeoff.

Real processes (docs/flight.md, "The controller's side"): a controller node process and the
test's probe node, which plays the flight manager (``flight/state``, reliable, transient
local, a 2 Hz heartbeat) and the vehicle (crafted odometry at 100 Hz, test_faults.Rig), and
records ``cmd/rates_thrust``, ``cmd/wrench``, ``/diagnostics`` and ``controller/step``.
"""

import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64MultiArray, String
from test_faults import (  # noqa: F401 (rig_factory: the fixture flight_rigs uses)
    VEHICLE, Rig, assert_bounded, rig_factory, window,
)

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import NodeProcess
from dq_nmpc_ros.ros.step_record import (
    FLAG_ESTIMATOR_FROZEN, FLAG_MANAGER_LOST, FLAG_WARM_START_RESET, TOPIC_CONTROLLER_STEP,
    decode,
)
from ros_helpers import node_argv

pytestmark = pytest.mark.ros

FLOOR = np.concatenate([[0.3, -0.2, 0.0], np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3)])
HEARTBEAT_PERIOD_S = 0.5  # the manager's state_rate_hz (2 Hz)
#: The idle stream's linear.z: the OCP's lower thrust bound over the mass (m/s^2).
IDLE_ACCELERATION = VEHICLE.thrust_min_n / VEHICLE.mass_kg
MANAGER = {'wait_for_flight_manager': True}


class FlightRig(Rig):
    """:class:`test_faults.Rig` with a flight manager's ``flight/state`` and the step records.

    ``set_phase(name)`` publishes ``name`` at once and then every 0.5 s while the rig spins;
    ``heartbeat = None`` stops that (the manager dies). ``stamps`` holds every odometry stamp
    sent (s); ``steps`` the decoded ``controller/step`` records as ``(perf_counter, record)``.
    """

    def __init__(self, env, tmp_path, overrides, feed_state=FLOOR):
        self.heartbeat = None
        self._next_beat = 0.0
        self.stamps = set()
        self._decoded = []
        super().__init__(env, tmp_path, overrides=overrides)
        self.feed_state = feed_state.copy()
        probe = self.probe
        self.flight_pub = probe.publisher(qos.TOPIC_FLIGHT_STATE, String, qos.FLIGHT_STATE_QOS)
        self.goal_pub = probe.publisher(qos.TOPIC_REFERENCE_POSE, PoseStamped,
                                        qos.REFERENCE_SUBSCRIPTION_QOS)
        self.step_msgs = probe.record(TOPIC_CONTROLLER_STEP, Float64MultiArray,
                                      qos.STEP_RECORD_QOS)
        probe.wait_for(lambda: self.goal_pub.get_subscription_count() > 0
                       and probe.node.count_publishers(TOPIC_CONTROLLER_STEP) > 0, 10.0,
                       'the controller on reference/pose and controller/step')
        if overrides.get('wait_for_flight_manager'):
            probe.wait_for(lambda: self.flight_pub.get_subscription_count() > 0, 10.0,
                           'the controller subscribing to flight/state')

    @property
    def steps(self):
        for t, msg in self.step_msgs[len(self._decoded):]:
            self._decoded.append((t, decode(msg.data)))
        return self._decoded

    def steps_after(self, t):
        return [r for s, r in self.steps if s > t]

    def set_phase(self, phase):
        self.heartbeat = phase
        self.flight_pub.publish(String(data=phase))
        self._next_beat = time.monotonic() + HEARTBEAT_PERIOD_S

    def _feed(self):
        if self.heartbeat is not None and time.monotonic() >= self._next_beat:
            self.set_phase(self.heartbeat)
        super()._feed()
        if self.feeding and self.mutate is None:
            self.stamps.add(self.last_stamp)

    def goal(self, position):
        self.goal_pub.publish(conv.pose_to_pose_stamped(self.probe.now_s(), position,
                                                        (1.0, 0.0, 0.0, 0.0)))

    def flight_status(self):
        return diag_msgs.find_status(self.diags[-1][1], ': flight')

    def wait_line(self, text, timeout=10.0):
        """Feed until the controller's log holds ``text``."""
        self.wait_for(lambda: text in self.controller.log_text(), timeout, f'log line {text!r}')

    def wait_diag(self, key, value, timeout=5.0):
        self.wait_for(lambda: self.diag().get(key) == value, timeout,
                      f'diagnostics {key} == {value!r} (now {self.diag().get(key)!r})')


@pytest.fixture
def flight_rigs(request):
    """``make(overrides, **kwargs)``: a FlightRig, stopped after the test (test_faults')."""
    make = request.getfixturevalue('rig_factory')
    return lambda overrides, **kwargs: make(rig_type=FlightRig, overrides=overrides, **kwargs)


def _assert_idle(rig, phase, count=20):
    """The records of ``phase`` (``count``+) and their setpoints are the idle stream.

    Exact lower bound thrust, zero rates and torque, the odometry's stamps, no solve.
    """
    def of_phase():
        return [r for _, r in rig.steps if r.phase == phase]

    rig.wait_for(lambda: len(of_phase()) > count, 10.0, f'{count} records in phase {phase}')
    records = of_phase()
    for record in records:
        assert (record.status, record.reference_kind) == ('idle', 'idle'), record
        assert math.isnan(record.solve_ms) and math.isnan(record.reference_stamp_s)
        assert record.flags == FLAG_WARM_START_RESET | FLAG_ESTIMATOR_FROZEN
        assert record.odom_stamp_s in rig.stamps
    stamps = {r.odom_stamp_s for r in records}
    cmds = [m for _, m in rig.cmds if conv.stamp_to_seconds(m.header.stamp) in stamps]
    assert len(cmds) > count // 2, len(cmds)  # (best effort: a few may be lost)
    for msg in cmds:
        assert msg.twist.linear.z == IDLE_ACCELERATION, msg.twist
        assert conv.vector_from_ros(msg.twist.angular).tolist() == [0.0, 0.0, 0.0]
    wrenches = [m for _, m in rig.wrenches if conv.stamp_to_seconds(m.header.stamp) in stamps]
    assert wrenches
    for msg in wrenches:
        assert msg.wrench.force.z == VEHICLE.thrust_min_n
        assert conv.vector_from_ros(msg.wrench.torque).tolist() == [0.0, 0.0, 0.0]


def _median_thrust(rig, count=50):
    """The median thrust (N) of the last ``count`` setpoints."""
    return float(np.median([m.twist.linear.z for _, m in rig.cmds[-count:]])) * VEHICLE.mass_kg


def _flying(rig, phase):
    """The NMPC records of ``phase``, in order."""
    return [r for _, r in rig.steps if r.phase == phase and r.status != 'idle']


def test_idle_stream_on_the_floor_takeoff_frozen_until_airborne_manager_lost_and_landed(
        flight_rigs):
    rig = flight_rigs(MANAGER)
    # Before any flight/state: the idle stream, phase None in the records.
    _assert_idle(rig, None)
    rig.wait_for(lambda: rig.flight_status() is not None
                 and rig.flight_status().message == 'no flight/state yet: idle stream', 5.0,
                 'the flight status before any flight/state')
    assert rig.flight_status().level == diag_msgs.LEVELS['warn']
    rig.wait_diag('status', 'idle')
    assert rig.diag()['solve_ms_window'] == '' and int(rig.diag()['idle_setpoints']) > 0
    # The setpoints' records, with the setpoints' stamps (keep last 100: a probe starved for
    # a second by a loaded machine may lose some, so 90 % of them).
    setpoints = {conv.stamp_to_seconds(m.header.stamp) for _, m in rig.cmds}
    assert setpoints <= rig.stamps
    rig.wait_for(lambda: len(setpoints & {r.odom_stamp_s for _, r in rig.steps})
                 >= 0.9 * len(setpoints), 10.0, 'a controller/step record for each setpoint')

    for phase in ('disarmed', 'armed'):
        rig.set_phase(phase)
        rig.wait_diag('phase', phase)
        _assert_idle(rig, phase)
    assert rig.log_count('flight phase: none -> disarmed') == 1
    assert rig.log_count('flight phase: disarmed -> armed') == 1

    # An unknown phase: refused, counted, logged once; the last valid phase stays. (Keep last
    # 1: a newer message may replace one not yet taken, so one at a time, no heartbeat.)
    rig.heartbeat = None
    for count, text in enumerate(('flying', 'ARMED'), 1):
        rig.flight_pub.publish(String(data=text))
        rig.wait_count('refused_invalid_flight_state', count)
    assert rig.diag()['phase'] == 'armed' and rig.log_count('refused invalid flight state') == 1
    assert "flight/state 'flying' is not a phase; keeping phase armed" in \
        rig.controller.log_text()
    rig.wait_for(lambda: rig.flight_status().level == diag_msgs.LEVELS['warn'], 5.0,
                 'the flight status warning of the refusal')
    armed = len([r for _, r in rig.steps if r.phase == 'armed'])
    _assert_idle(rig, 'armed', count=armed + 10)  # idle phases need no heartbeat
    rig.set_phase('armed')

    # A goal on reference/pose: the manager owns the reference.
    rig.goal([0.3, -0.2, 1.0])
    rig.wait_count('refused_invalid_goal', 1)
    assert 'flight manager owns the reference (send goals to its flight/goal)' in \
        rig.controller.log_text()
    assert rig.diag()['reference'] == 'hold'

    # Takeoff from the floor: the manager's climb window, the NMPC from the start-up SQP, the
    # estimator frozen (the floor holds the vehicle while the NMPC asks it to climb).
    climb = window(rig.probe.now_s(), [(0.3, -0.2, 0.0), (0.3, -0.2, 1.0)], times=[0.0, 2.0])
    rig.ref_pub.publish(climb)
    rig.wait_count('references_received', 1)
    takeoff = time.perf_counter()
    rig.set_phase('takeoff')
    rig.wait_for(lambda: len(_flying(rig, 'takeoff')) > 40, 10.0, 'NMPC steps in takeoff')
    flying = _flying(rig, 'takeoff')
    assert flying[0].flags == FLAG_WARM_START_RESET | FLAG_ESTIMATOR_FROZEN, flying[0]
    assert all(r.flags == FLAG_ESTIMATOR_FROZEN for r in flying[1:]), \
        [r.flags for r in flying[1:]]
    assert {(r.reference_kind, r.status) for r in flying} == {('trajectory', 'ok')}
    assert {r.reference_stamp_s for r in flying} == {conv.stamp_to_seconds(climb.header.stamp)}
    assert all(r.solve_ms > 0.0 for r in flying)
    thrust = [m.twist.linear.z * VEHICLE.mass_kg for m in rig.cmds_after(takeoff)]
    assert max(thrust) > VEHICLE.hover_thrust_n + 1.0  # pushing to climb, on the floor
    rig.spin(0.6)
    values = rig.diag()
    assert values['estimator_frozen'] == 'True' and values['mode'] == 'track'
    # Frozen: the floor's reaction is not learned as a force (the estimate stays zero).
    for axis in 'xyz':
        assert float(values[f'disturbance_force_n_{axis}']) == 0.0, values
    assert float(values['disturbance_thrust_error']) == 0.0
    assert rig.flight_status().message.endswith('(disturbance estimate frozen until airborne)')

    # Within airborne_height_m (0.05 m) of the rest height: still frozen. Above: airborne,
    # the estimator runs (it learns from the held pose, which does not climb).
    low_stamp = rig.probe.now_s()
    rig.feed_state[2] = FLOOR[2] + 0.04
    rig.spin(0.3)
    high_stamp = rig.probe.now_s()
    rig.feed_state[2] = FLOOR[2] + 0.5
    rig.wait_line('airborne: ')
    rig.spin(0.5)
    flying = _flying(rig, 'takeoff')
    low = [r for r in flying if low_stamp < r.odom_stamp_s < high_stamp]
    assert len(low) > 5 and all(r.flags == FLAG_ESTIMATOR_FROZEN for r in low)
    first = next(k for k, r in enumerate(flying) if not r.flags & FLAG_ESTIMATOR_FROZEN)
    assert flying[first].odom_stamp_s > high_stamp
    assert len(flying) - first > 10 and all(r.flags == 0 for r in flying[first:])
    rig.wait_diag('estimator_frozen', 'False')
    rig.wait_for(lambda: float(rig.diag()['disturbance_force_n_z']) != 0.0, 5.0,
                 'the estimator learning once airborne')

    # The manager dies while flying: after flight_manager_timeout_s (1 s), a hold where the
    # vehicle is; windows are ignored until flight/state returns.
    rig.set_phase('hold')
    last_state_stamp = rig.probe.now_s()
    rig.heartbeat = None
    rig.wait_line('flight manager lost')
    rig.wait_diag('manager_lost', 'True')
    assert rig.flight_status().level == diag_msgs.LEVELS['error']
    assert rig.count('manager_losses') == 1
    rig.ref_pub.publish(window(rig.probe.now_s(), [(0.0, 0.0, 2.0)]))
    rig.wait_count('references_while_manager_lost', 1)
    assert rig.count('references_received') == 1
    rig.spin(0.6)
    assert rig.log_count('flight manager lost') == 1  # once per loss
    held = [r for r in _flying(rig, 'hold') if r.flags & FLAG_MANAGER_LOST]
    assert len(held) > 20
    # Not before the timeout (a step acts on odometry at most odom_timeout_s old).
    assert held[0].odom_stamp_s > last_state_stamp + 1.0 - 0.1 - 0.05, \
        held[0].odom_stamp_s - last_state_stamp
    assert all(r.reference_kind == 'hold' and r.reference_stamp_s == held[0].odom_stamp_s
               for r in held)
    # The manager is back: the loss ends (its next window takes over).
    rig.set_phase('hold')
    back_stamp = rig.probe.now_s()
    rig.wait_line('flight manager back')
    rig.wait_diag('manager_lost', 'False')
    rig.wait_for(lambda: any(r.odom_stamp_s > back_stamp + 0.2 for r in _flying(rig, 'hold')),
                 5.0, 'records after the manager is back')
    later = [r for r in _flying(rig, 'hold') if r.odom_stamp_s > back_stamp + 0.2]
    assert all(not r.flags & FLAG_MANAGER_LOST for r in later)
    rig.ref_pub.publish(window(rig.probe.now_s(), [(0.3, -0.2, 0.5)]))
    rig.wait_count('references_received', 2)

    # Landing, then landed: the idle stream again.
    rig.set_phase('landing')
    rig.spin(0.3)
    rig.feed_state[2] = FLOOR[2]
    rig.set_phase('landed')
    rig.wait_diag('phase', 'landed')
    _assert_idle(rig, 'landed')
    assert rig.log_count('flight phase: landing -> landed') == 1

    # A second takeoff: the idle stream reset the warm start and the estimate; no window came
    # since the landing, so the hold is planned from the rest pose of the first NMPC step.
    earlier = len(_flying(rig, 'takeoff'))
    rig.set_phase('takeoff')
    rig.wait_for(lambda: len(_flying(rig, 'takeoff')) > earlier + 20, 10.0,
                 'NMPC steps in the second takeoff')
    second = _flying(rig, 'takeoff')[earlier:]
    assert second[0].flags == FLAG_WARM_START_RESET | FLAG_ESTIMATOR_FROZEN, second[0]
    assert all(r.flags == FLAG_ESTIMATOR_FROZEN for r in second[1:])
    assert {(r.reference_kind, r.reference_stamp_s) for r in second} == \
        {('hold', second[0].odom_stamp_s)}
    rig.spin(0.6)
    values = rig.diag()
    assert values['phase'] == 'takeoff' and values['estimator_frozen'] == 'True'
    assert [float(values[f'disturbance_force_n_{axis}']) for axis in 'xyz'] == [0.0] * 3
    assert_bounded(rig.cmds, rig.wrenches)
    assert rig.close() == {'controller': 0}


def test_without_a_manager_it_tracks_at_once_and_the_arena_refuses(flight_rigs, tmp_path,
                                                                   ros_domain_env):
    # A bad arena file stops the node before it builds anything, like a bad vehicle.
    bad = NodeProcess(node_argv('controller', overrides={'arena_file': 'no_such_arena'}),
                      env=ros_domain_env, log_path=tmp_path / 'bad_arena.log').start()
    try:
        assert bad.wait(60) == 1, bad.log_text()
        log = bad.log_text()
        assert 'refusing to start' in log and "arena_file: no arena file 'no_such_arena'" in log
    finally:
        bad.stop()

    hover = FLOOR.copy()
    hover[2] = 1.0
    rig = flight_rigs({'wait_for_flight_manager': False, 'arena_file': 'paper'},
                      feed_state=hover)
    rig.wait_for_setpoints('setpoints from the first odometry')
    rig.spin(1.0)
    # The NMPC holding the first pose (about hover thrust), not the idle stream.
    assert _median_thrust(rig) == pytest.approx(VEHICLE.hover_thrust_n, abs=0.3)
    records = [r for _, r in rig.steps]
    assert records[0].flags == FLAG_WARM_START_RESET
    assert {(r.phase, r.reference_kind, r.status) for r in records} == {(None, 'hold', 'ok')}
    assert {r.reference_stamp_s for r in records} == {records[0].odom_stamp_s}
    assert all(r.flags == 0 for r in records[1:])
    # flight/state is not even subscribed: a phase changes nothing.
    rig.flight_pub.publish(String(data='disarmed'))
    rig.spin(0.6)
    values = rig.diag()
    assert values['phase'] == 'none' and values['idle_setpoints'] == '0'
    assert rig.flight_status().message == 'no flight manager: tracking from the first odometry'
    assert _median_thrust(rig) == pytest.approx(VEHICLE.hover_thrust_n, abs=0.3)
    # Read-only: what needs other subscriptions or a rebuild; live: the limits.
    for name, value in (('wait_for_flight_manager', True), ('arena_file', '')):
        result = rig.probe.set_parameters('controller', {name: value})[0]
        assert not result.successful and 'read-only' in result.reason, (name, result.reason)
    result = rig.probe.set_parameters('controller', {'airborne_height_m': 0.1})[0]
    assert result.successful, result.reason
    result = rig.probe.set_parameters('controller', {'flight_manager_timeout_s': 0.0})[0]
    assert not result.successful

    # Windows beyond the walls or the ceiling less the margin are refused; the floor is no
    # wall for a window (takeoff and landing). One at a time: the newest replaces one unread.
    stamp = rig.probe.now_s()
    for count, positions in enumerate(([(0.0, 0.0, 1.0), (5.3, 0.0, 1.0)], [(0.0, 0.0, 3.5)]),
                                      1):
        rig.ref_pub.publish(window(stamp, positions))
        rig.wait_count('refused_outside_arena', count)
    log = rig.controller.log_text()
    assert 'the OCP keeps the prediction in: arena paper' in log
    assert 'reference point 1 is outside the arena: x = 5.30 m > 5.00 m (max 5.5 m - margin ' \
        '0.5 m)' in log
    assert rig.log_count('refused outside arena') == 1
    assert rig.count('references_received') == 0 and rig.diag()['reference'] == 'hold'
    rig.ref_pub.publish(window(rig.probe.now_s(), [(0.0, 0.0, 1.0), (0.0, 0.0, 0.1)]))
    rig.wait_count('references_received', 1)
    # Goals keep the margin above the floor too.
    for count, position in enumerate(([0.0, 0.0, 0.2], [6.0, 0.0, 1.0]), 3):
        rig.goal(position)
        rig.wait_count('refused_outside_arena', count)
    assert rig.diag()['reference'] == 'trajectory'
    rig.goal([1.0, 0.5, 1.5])
    rig.wait_for(lambda: rig.diag().get('reference') == 'goal', 5.0, 'the goal inside')
    goal_records = [r for _, r in rig.steps if r.reference_kind == 'goal']
    assert goal_records and goal_records[0].reference_stamp_s in rig.stamps
    assert rig.count('refused_invalid_goal') == 0
    assert_bounded(rig.cmds, rig.wrenches)
    assert rig.close() == {'controller': 0}
