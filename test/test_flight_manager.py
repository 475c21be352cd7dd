"""FlightManager (the core, no ROS): every transition, refusal and failure outcome.

A kinematic vehicle follows the manager's reference exactly (position and velocity), rests on
the floor at z = 0 with the minimum thrust, and answers the manager's commands (arm,
disarm, kill, offboard) as told. Time is explicit: ``Flight.run`` steps it at 25 Hz.
"""

import math
import re

import numpy as np
import pytest

from dq_nmpc_ros.mission.arena import Arena
from dq_nmpc_ros.mission.flight_config import FlightConfig
from dq_nmpc_ros.mission.manager import FlightManager
from dq_nmpc_ros.mission.mission import flight_mission, mission_from_dict
from dq_nmpc_ros.vehicles import load_vehicle

VEHICLE = load_vehicle('paper_quad')
DT = 0.04
CONFIG = FlightConfig(takeoff_height_m=1.0, takeoff_speed_m_s=1.0, land_speed_m_s=0.5,
                      land_depth_m=0.5, takeoff_timeout_s=1.5)
ARENA = Arena((-3.0, -3.0, 0.0), (3.0, 3.0, 3.0), 0.5)
SHORT_CIRCLE = mission_from_dict({'name': 'short', 'steps': [
    {'takeoff': {}},
    {'trajectory': {'name': 'circle', 'duration_s': 4.0, 'v_max_m_s': 1.0, 'ramp_s': 1.0,
                    'circle': {'radius_m': 0.5, 'height_m': 1.0, 'center_m': [-0.5, 0.0]}}},
    {'hold': {'duration_s': 0.5}},
    {'land': {}}]})


class Flight:
    """A manager and a kinematic vehicle (see the module docstring)."""

    def __init__(self, config=CONFIG, arena=None, mission=None, offboard=False,
                 position=(0.0, 0.0, 0.0), armed=False, landed_state='on_ground'):
        self.manager = FlightManager(config, VEHICLE, arena, mission, offboard, start_s=0.0)
        self.t = 0.0
        self.position, self.velocity = np.array(position, dtype=float), np.zeros(3)
        self.armed, self.follows, self.odometry = armed, True, True
        self.answers = {}  # kind -> (success, message)
        self.sent = []
        self.manager.on_armed(0.0, armed)
        self.manager.on_landed_state(0.0, landed_state)
        self.references = []

    def state(self):
        return np.concatenate([self.position, self.velocity, [1.0, 0.0, 0.0, 0.0],
                               np.zeros(3)])

    def execute(self, command):
        """The vehicle's answer to a command -> the manager's follow-up answer."""
        self.sent.append(command.kind)
        success, message = self.answers.get(command.kind, (True, 'ok'))
        if success and command.kind == 'arm':
            self.armed = True
        if success and command.kind in ('disarm', 'kill'):
            self.armed = False
        return self.manager.on_command_result(self.t, command, success, message)

    def answer(self, answer):
        while answer.command is not None:
            answer = self.execute(answer.command)
        return answer

    def request(self, name, *args):
        return self.answer(getattr(self.manager, f'request_{name}')(self.t, *args))

    def tick(self):
        self.t = round(self.t + DT, 9)
        m = self.manager
        thrust = VEHICLE.thrust_min_n
        if m.motion is not None and self.follows and self.armed:
            flat = m.motion.flat(self.t)
            self.references.append(flat.position.copy())
            self.position, self.velocity = flat.position.copy(), flat.velocity.copy()
            thrust = VEHICLE.mass_kg * (VEHICLE.gravity_m_s2 + flat.acceleration[2])
        if self.position[2] <= 0.0:
            self.position[2], self.velocity, thrust = 0.0, np.zeros(3), VEHICLE.thrust_min_n
        if self.odometry:
            m.on_odometry(self.t, self.state())
            m.on_thrust(self.t, thrust)
        m.on_landed_state(self.t, 'on_ground' if self.position[2] <= 0.01 else 'in_air')
        if m.vehicle_armed != self.armed:
            m.on_armed(self.t, self.armed)
        for command in m.update(self.t):
            self.execute(command)

    def run(self, seconds):
        for _ in range(int(round(seconds / DT))):
            self.tick()

    def run_until(self, phase, timeout=30.0):
        for _ in range(int(round(timeout / DT))):
            if self.manager.phase == phase:
                return
            self.tick()
        raise AssertionError(f'no phase {phase} within {timeout} s (phase '
                             f'{self.manager.phase}); events: {self.manager.events}')

    def events(self):
        return [text for _, text in self.manager.events]


def airborne_flight(**kwargs):
    flight = Flight(**kwargs)
    flight.run(0.2)
    assert flight.request('arm', True).success
    assert flight.request('takeoff').success
    flight.run_until('hold', 10.0)
    return flight


def test_takes_over_the_phase_the_vehicle_is_in():
    flight = Flight()
    assert flight.manager.phase is None
    flight.tick()
    assert flight.manager.phase == 'disarmed'
    armed = Flight(armed=True)
    armed.tick()
    assert armed.manager.phase == 'armed'
    up = Flight(armed=True, landed_state='in_air', position=(1.0, 0.0, 1.2))
    up.velocity = np.array([0.5, 0.0, 0.0])
    up.tick()
    assert up.manager.phase == 'hold'
    assert 'phase None -> hold: the vehicle is armed, in the air: holding where it stops' in \
        up.events()
    up.run(3.0)
    assert up.position[0] > 1.0 and np.allclose(up.velocity, 0.0)  # stopped smoothly
    silent = FlightManager(CONFIG, VEHICLE, start_s=0.0)
    assert silent.update(CONFIG.vehicle_state_timeout_s - 0.1) == [] and silent.phase is None
    silent.update(CONFIG.vehicle_state_timeout_s + 0.1)
    assert silent.phase == 'disarmed'
    assert silent.request_takeoff(1.0).message == 'takeoff refused: phase is disarmed (arm first)'
    unknown = FlightManager(CONFIG, VEHICLE, start_s=0.0)
    assert unknown.request_arm(0.0, True).message == (
        "arm refused: the vehicle's state is not known yet (waiting for vehicle/armed)")


@pytest.mark.parametrize('setup, request_name, args, message', [
    ('disarmed', 'takeoff', (), 'takeoff refused: phase is disarmed (arm first)'),
    ('disarmed', 'land', (), 'land refused: the vehicle is on the floor (phase disarmed)'),
    ('disarmed', 'hold', (), 'hold refused: the vehicle is on the floor (phase disarmed)'),
    ('disarmed', 'start_mission', (), 'start_mission refused: phase is disarmed (start it '
                                      'from hold, or from armed with a takeoff step)'),
    ('disarmed', 'goal', ((0, 0, 1), 0.0), 'goal refused: phase is disarmed (goals are taken '
                                           'in hold only)'),
    ('armed', 'arm', (True,), 'arm refused: already armed (phase armed)'),
    ('armed', 'land', (), 'land refused: the vehicle is on the floor (phase armed)'),
    ('hold', 'takeoff', (), 'takeoff refused: already in the air (phase hold)'),
    ('hold', 'arm', (False,), 'disarm refused: the vehicle is in the air (phase hold); land '
                              'first, or ~/kill in an emergency'),
    ('hold', 'arm', (True,), 'arm refused: already armed (phase hold)'),
    ('mission', 'start_mission', (), 'start_mission refused: the mission is already running '
                                     '(step 2/4 trajectory circle)'),
    ('mission', 'goal', ((0, 0, 1), 0.0), 'goal refused: phase is mission (goals are taken in '
                                          'hold only)'),
    ('landed', 'takeoff', (), 'takeoff refused: landed (phase landed)'),
])
def test_refusals_name_their_reason(setup, request_name, args, message):
    flight = Flight(mission=SHORT_CIRCLE)
    flight.answers['disarm'] = (False, 'not yet')  # keeps a landed vehicle in 'landed'
    flight.tick()
    if setup != 'disarmed':
        assert flight.request('arm', True).success
    if setup in ('hold', 'mission', 'landed'):
        assert flight.request('takeoff').success
        flight.run_until('hold', 10.0)
    if setup == 'mission':
        assert flight.request('start_mission').success
        flight.run_until('mission')
    if setup == 'landed':
        assert flight.request('land').success
        flight.run_until('landed', 20.0)
    answer = flight.request(request_name, *args)
    assert (answer.success, answer.message) == (False, message)
    assert flight.manager.last_refusal == message and flight.manager.counters['refusals'] == 1
    assert flight.manager.phase == setup


def test_no_mission_and_on_the_floor_without_a_takeoff_step():
    flight = Flight()
    flight.tick()
    flight.request('arm', True)
    assert flight.request('start_mission').message == (
        'start_mission refused: no mission loaded (parameter mission_file is empty)')
    hovering = Flight(mission=mission_from_dict({'steps': [{'hold': {'duration_s': 1}}]}))
    hovering.tick()
    hovering.request('arm', True)
    assert hovering.request('start_mission').message == (
        'start_mission refused: the vehicle is on the floor and the mission does not start '
        'with a takeoff step')
    stale = Flight()
    stale.tick()
    stale.odometry = False
    stale.run(1.0)
    assert stale.request('arm', True).message.startswith('arm refused: no odometry for ')


def test_arming_asks_offboard_first_and_reports_vehicle_refusals():
    flight = Flight(offboard=True)
    flight.tick()
    flight.answers['offboard'] = (False, 'refused: no fresh setpoint stream')
    answer = flight.request('arm', True)
    assert (answer.success, answer.message) == (
        False, 'arm failed: OFFBOARD refused: refused: no fresh setpoint stream')
    assert flight.sent == ['offboard'] and flight.manager.phase == 'disarmed'
    flight.answers['offboard'] = (True, 'accepted')
    flight.answers['arm'] = (False, 'PX4: arming denied')
    assert flight.request('arm', True).message == 'arm failed: PX4: arming denied'
    assert flight.sent == ['offboard', 'offboard', 'arm'] and flight.manager.phase == 'disarmed'
    flight.answers['arm'] = (True, 'armed')
    assert flight.request('arm', True).message == 'armed: armed'
    assert flight.manager.phase == 'armed'
    pending = Flight()
    pending.tick()
    command = pending.manager.request_arm(pending.t, True).command
    assert pending.manager.request_takeoff(pending.t).message == (
        'takeoff refused: the vehicle has not answered the arm request yet')
    pending.manager.on_command_result(pending.t, command, True, 'armed')
    assert pending.manager.phase == 'armed'


def test_from_the_floor_and_back():
    flight = Flight(mission=SHORT_CIRCLE, position=(0.0, 0.0, 0.0))
    flight.tick()
    assert flight.request('arm', True).message == 'armed: ok'
    assert flight.request('takeoff').message == 'takeoff to 1.00 m at up to 1 m/s'
    assert flight.manager.phase == 'takeoff'
    flight.run(1.0)
    assert flight.manager.phase == 'takeoff'  # the climb takes 1.875 s
    flight.run_until('hold', 5.0)
    assert flight.position[2] == pytest.approx(1.0)
    answer = flight.request('start_mission')
    assert answer.message == ('mission short started: 2/4 trajectory circle (takeoff step '
                              'skipped: in the air)')
    assert flight.manager.step_text == '2/4 trajectory circle'
    flight.run_until('landing', 10.0)
    assert flight.manager.step_text == '4/4 land'
    assert 'mission step 3/4 hold' in flight.events()
    flight.run_until('disarmed', 17.0)  # landed, then disarmed in the same update
    assert flight.position[2] == 0.0
    events = flight.events()
    landed = events.index('phase landing -> landed: touchdown detected (land detector: '
                          'landed)')
    assert events[landed + 1] == 'phase landed -> disarmed: landed: disarm'
    assert flight.sent == ['arm', 'disarm'] and not flight.armed
    assert flight.manager.step_text == ''
    counters = flight.manager.counters
    assert counters['missions_started'] == counters['missions_completed'] == 1
    assert counters['landings'] == 1 and counters['takeoffs'] == 1
    # A whole mission from the floor: its takeoff step is flown.
    again = Flight(mission=SHORT_CIRCLE)
    again.tick()
    again.request('arm', True)
    assert again.request('start_mission').message == 'mission short started: 1/4 takeoff'
    assert again.manager.phase == 'takeoff'
    again.run_until('mission', 5.0)
    assert again.manager.step_text == '2/4 trajectory circle'
    again.run_until('disarmed', 30.0)


def test_takeoff_timeout_aborts_and_disarms():
    flight = Flight()
    flight.tick()
    flight.request('arm', True)
    flight.follows = False  # the vehicle does not climb
    flight.request('takeoff')
    flight.run(CONFIG.takeoff_timeout_s - 0.1)
    assert flight.manager.phase == 'takeoff'
    flight.run(0.2)
    assert flight.manager.phase == 'disarmed'
    assert flight.sent == ['arm', 'disarm']
    assert ('phase takeoff -> landed: takeoff aborted: climbed 0.00 m in 1.5 s (< '
            'takeoff_min_climb_m = 0.1 m): disarming') in flight.events()
    assert flight.manager.counters['takeoff_aborts'] == 1


def test_land_during_takeoff_stops_the_climb_then_descends():
    flight = Flight()
    flight.tick()
    flight.request('arm', True)
    flight.request('takeoff')
    flight.run(0.6)
    climbing, height = flight.velocity[2], flight.position[2]
    assert climbing > 0.5
    assert flight.request('land').message == 'landing'
    flight.run_until('disarmed', 15.0)
    peak = max(p[2] for p in flight.references)
    # The climb stops smoothly (in 1 s: v T / 2 + a T² / 12 higher), well below the target.
    assert height < peak < 0.8
    descent = np.diff([p[2] for p in flight.references]) / DT
    assert descent.min() >= -CONFIG.land_speed_m_s - 1e-6


def test_hold_during_a_mission_stops_on_the_path_and_the_mission_can_restart():
    flight = airborne_flight(mission=SHORT_CIRCLE)
    flight.request('start_mission')
    flight.run(2.0)
    assert flight.request('hold').message == 'holding'
    assert flight.manager.phase == 'hold' and flight.manager.step_text == ''
    flight.run(2.0)
    assert np.allclose(flight.velocity, 0.0)
    radius = np.hypot(flight.position[0] + 0.5, flight.position[1])
    assert radius == pytest.approx(0.5)  # stopped on the circle
    assert flight.request('start_mission').message.startswith('mission short started: 2/4')


def test_kill_in_any_phase_disarms_at_once():
    for phase in ('armed', 'takeoff', 'hold'):
        flight = Flight()
        flight.tick()
        flight.request('arm', True)
        if phase != 'armed':
            flight.request('takeoff')
            flight.run(0.5 if phase == 'takeoff' else 3.0)
        assert flight.manager.phase == phase
        answer = flight.request('kill')
        assert (answer.success, answer.message) == (True, 'kill: ok')
        assert flight.manager.phase == 'disarmed' and flight.sent[-1] == 'kill'
        assert flight.manager.motion is None
        if phase != 'armed':
            assert (f'kill requested in phase {phase}: forced disarm in the air: the vehicle '
                    f'falls') in flight.events()
    flight.answers['kill'] = (False, 'no answer from sim/kill within 5 s')
    answer = flight.request('kill')
    assert (answer.success, answer.message) == (False, 'kill: no answer from sim/kill within '
                                                       '5 s')


def test_odometry_lost_in_each_phase():
    outcomes = {}
    for phase in ('disarmed', 'armed', 'takeoff', 'hold', 'mission', 'landing', 'landed'):
        flight = Flight(mission=SHORT_CIRCLE)
        flight.answers['disarm'] = (False, 'not landed') if phase == 'landed' else (True, 'ok')
        flight.tick()
        if phase != 'disarmed':
            flight.request('arm', True)
        if phase in ('takeoff', 'hold', 'mission', 'landing', 'landed'):
            flight.request('takeoff')
            flight.run(0.5)
        if phase in ('hold', 'mission', 'landing', 'landed'):
            flight.run_until('hold', 5.0)
        if phase == 'mission':
            flight.request('start_mission')
            flight.run(1.0)
        if phase in ('landing', 'landed'):
            flight.request('land')
            flight.run(0.5)
        if phase == 'landed':
            flight.run_until('landed', 10.0)
        assert flight.manager.phase == phase
        flight.odometry = False
        flight.follows = False
        flight.run(1.0)
        outcomes[phase] = (flight.manager.phase, flight.manager.counters['odometry_losses'])
    assert outcomes == {'disarmed': ('disarmed', 0), 'armed': ('disarmed', 1),
                        'takeoff': ('landing', 1), 'hold': ('landing', 1),
                        'mission': ('landing', 1), 'landing': ('landing', 1),
                        'landed': ('landed', 1)}


def test_no_touchdown_without_odometry_then_it_lands():
    flight = airborne_flight()
    flight.odometry = False
    flight.run(1.0)
    assert flight.manager.phase == 'landing'
    flight.run(10.0)  # the vehicle follows the descent to the floor, unseen
    assert flight.position[2] == 0.0 and flight.manager.phase == 'landing'
    flight.odometry = True
    flight.run_until('disarmed', 3.0)
    assert 'odometry resumed (phase landing)' in flight.events()


def test_arena_breach_holds_at_the_nearest_inside_point_then_lands():
    flight = airborne_flight(arena=ARENA)
    flight.follows = False
    flight.position = np.array([2.65, 0.0, 1.0])  # 0.15 m beyond the 2.5 m margin
    flight.tick()
    assert flight.manager.phase == 'hold'
    assert ('arena breach: x = 2.65 m > 2.50 m (max 3 m - margin 0.5 m) (beyond the margin by '
            'more than breach_tolerance_m = 0.1 m): holding at the nearest inside point (2.50, '
            '0.00, 1.00) m, then landing') in flight.events()
    assert flight.request('hold').message == ('hold refused: returning inside the arena after '
                                              'a breach, then landing')
    flight.follows = True
    goto = flight.manager.motion
    flight.run(goto.length_s + CONFIG.breach_hold_s - 0.2)
    np.testing.assert_allclose(flight.position, [2.5, 0.0, 1.0], atol=1e-9)
    assert flight.manager.phase == 'hold'
    flight.run_until('landing', 1.0)
    flight.run_until('disarmed', 15.0)
    assert flight.manager.counters['breaches'] == 1
    # Within the tolerance: no breach.
    quiet = airborne_flight(arena=ARENA)
    quiet.follows = False
    quiet.position = np.array([2.55, 0.0, 1.0])
    quiet.run(0.5)
    assert quiet.manager.phase == 'hold' and quiet.manager.counters['breaches'] == 0


def test_arena_refuses_missions_goals_and_low_holds_before_anything_flies():
    wide = mission_from_dict({'steps': [{'takeoff': {}}, {'goto': {'position_m': [0, 2.9, 1]}},
                                        {'land': {}}]})
    flight = Flight(arena=ARENA, mission=wide)
    flight.tick()
    answer = flight.request('arm', True)
    assert not answer.success and answer.message.startswith(
        'arm refused: mission step 2/3 goto leaves the arena ')
    assert answer.message.endswith('(max 3 m - margin 0.5 m)') and flight.sent == []
    low = Flight(arena=ARENA, config=FlightConfig(takeoff_height_m=0.3))
    low.tick()
    low.request('arm', True)
    assert low.request('takeoff').message == ('takeoff refused: the hold 0.3 m up would be '
                                              'outside the arena: z = 0.30 m < 0.50 m (min 0 m '
                                              '+ margin 0.5 m)')
    outside = Flight(arena=ARENA, position=(3.5, 0.0, 0.0))
    outside.tick()
    assert outside.request('arm', True).message == (
        'arm refused: the vehicle is outside the arena: x = 3.50 m > 2.50 m (max 3 m - margin '
        '0.5 m)')
    flight = airborne_flight(arena=ARENA)
    answer = flight.request('goal', (0.0, 2.8, 1.0), 0.0)
    assert answer.message.startswith('goal refused: the move leaves the arena ')
    assert flight.request('goal', (1.0, 1.0, 1.5), math.pi / 2).message.startswith('goto in ')
    flight.run(6.0)
    np.testing.assert_allclose(flight.position, [1.0, 1.0, 1.5], atol=1e-9)
    assert flight.manager.phase == 'hold' and flight.manager.counters['goals_accepted'] == 1


def test_the_vehicle_disarming_itself_in_the_air_is_taken_over():
    flight = airborne_flight()
    flight.armed = False  # e.g. a failsafe on the vehicle
    flight.tick()
    assert flight.manager.phase == 'disarmed'
    assert ('error', 'phase hold -> disarmed: the vehicle reports disarmed') in \
        flight.manager.events
    flight.armed = True  # armed again by someone else, on the floor
    flight.position = np.zeros(3)
    flight.tick()
    assert flight.manager.phase == 'armed'


def test_a_refused_disarm_after_landing_is_retried():
    flight = airborne_flight()
    flight.answers['disarm'] = (False, 'Disarming denied: not landed')
    flight.request('land')
    flight.run_until('landed', 15.0)
    flight.run(1.2)
    assert flight.sent.count('disarm') == 2  # at once, then after disarm_retry_s (1 s)
    flight.answers['disarm'] = (True, 'disarmed')
    flight.run_until('disarmed', 2.0)
    assert flight.manager.last_refusal == 'disarm failed: Disarming denied: not landed'


def test_the_flight_tool_mission_flies_from_its_start_hint():
    mission = flight_mission('circle', 6.0, 2.0)
    flight = Flight(config=FlightConfig(), mission=mission, position=(2.0, 0.0, 0.0))
    flight.tick()
    flight.request('arm', True)
    flight.request('start_mission')
    flight.run_until('mission', 10.0)
    assert flight.manager.motion.approach_s == 0.0  # the takeoff ends at the circle's start
    flight.run_until('disarmed', 30.0)


def test_config_names_bad_values_and_the_shipped_file_holds_the_defaults():
    from dq_nmpc_ros.common.paths import config_file
    from dq_nmpc_ros.ros.flight_manager_config import FlightManagerNodeConfig

    shipped = FlightManagerNodeConfig.from_yaml(config_file('flight_manager.yaml'),
                                                node='flight_manager')
    assert shipped == FlightManagerNodeConfig() and shipped.core() == FlightConfig()
    for fields, message in (({'land_speed_m_s': 0.0}, 'land_speed_m_s must be in [0.01, 5.0]'),
                            ({'odom_timeout_s': math.nan}, 'odom_timeout_s must be finite'),
                            ({'takeoff_min_climb_m': 2.0}, 'takeoff_min_climb_m (2.0) must be '
                                                           'below takeoff_height_m (1.5)'),
                            ({'publish_rate_hz': 5.0}, 'publish_rate_hz must be >= 20.0'),
                            ({'arm_service': ''}, 'arm_service must be a ROS name'),
                            ({'land_detector': {'trigger_time_s': -1.0}},
                             'trigger_time_s must be positive')):
        with pytest.raises(ValueError, match=re.escape(message)):
            FlightManagerNodeConfig.from_dict(fields)
