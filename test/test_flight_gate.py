"""The controller's phase rules (dq_nmpc_ros/ros/flight_gate.py), without ROS.

The node around them is tested with real processes in test_flight_phases.py.
"""

import math

import pytest

from dq_nmpc_ros.mission.phases import FLYING_PHASES, IDLE_PHASES
from dq_nmpc_ros.ros.flight_gate import IDLE, LOST, TRACK, FlightGate
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig

TIMEOUT_S = 1.0
AIRBORNE_M = 0.05


def _gate(wait=True):
    return FlightGate(wait, TIMEOUT_S, AIRBORNE_M)


def test_without_a_manager_it_always_tracks_and_never_freezes():
    gate = _gate(wait=False)
    for now in (0.0, 10.0, 100.0):
        assert gate.mode(0.0, now) == (TRACK, ())
        assert not gate.estimator_frozen
    gate.on_state('disarmed', 100.0)  # (the node does not even subscribe)
    assert gate.mode(0.0, 200.0) == (TRACK, ()) and not gate.estimator_frozen


def test_idle_before_any_state_and_in_the_idle_phases_without_a_heartbeat():
    gate = _gate()
    assert gate.mode(0.0, 0.0) == (IDLE, ()) and gate.estimator_frozen
    assert gate.phase is None and gate.state_age_s(0.0) == math.inf
    for phase in sorted(IDLE_PHASES):
        gate.on_state(phase, 1.0)
        assert gate.mode(0.01, 1.0 + 100.0 * TIMEOUT_S) == (IDLE, ())  # no heartbeat needed
        assert not gate.lost and gate.rest_z_m == 0.01


@pytest.mark.parametrize('phase', sorted(FLYING_PHASES))
def test_flying_phases_track_frozen_until_airborne(phase):
    gate = _gate()
    gate.on_state('armed', 0.0)
    assert gate.mode(0.02, 0.0)[0] == IDLE
    assert gate.on_state(phase, 0.1) == ('armed', False)
    assert gate.mode(0.02, 0.2) == (TRACK, ()) and gate.estimator_frozen
    assert gate.mode(0.02 + AIRBORNE_M, 0.3) == (TRACK, ()) and gate.estimator_frozen  # not >
    assert gate.mode(0.02 + AIRBORNE_M + 1e-6, 0.4) == (TRACK, ('airborne',))
    assert not gate.estimator_frozen
    assert gate.mode(0.0, 0.5) == (TRACK, ()) and not gate.estimator_frozen  # stays airborne


def test_a_first_phase_in_the_air_is_airborne_at_once():
    gate = _gate()
    gate.on_state('hold', 0.0)
    assert gate.mode(1.5, 0.0) == (TRACK, ()) and not gate.estimator_frozen


def test_the_manager_is_lost_after_the_timeout_while_flying_and_back_with_a_state():
    gate = _gate()
    gate.on_state('hold', 0.0)
    assert gate.mode(1.0, TIMEOUT_S) == (TRACK, ())  # not more than the timeout yet
    assert gate.manager_seen(TIMEOUT_S)
    assert gate.mode(1.0, TIMEOUT_S + 0.01) == (LOST, ('lost',))
    assert gate.mode(1.0, TIMEOUT_S + 5.0) == (LOST, ())  # one loss, one event
    assert gate.lost and gate.losses == 1 and not gate.manager_seen(TIMEOUT_S + 5.0)
    assert gate.on_state('hold', 7.0) == ('hold', True)
    assert gate.mode(1.0, 7.1) == (TRACK, ()) and not gate.lost and gate.losses == 1
    gate.set_limits(5.0, AIRBORNE_M)  # live: a longer timeout
    assert gate.mode(1.0, 11.0) == (TRACK, ())


def test_an_unknown_phase_is_refused_and_is_no_heartbeat():
    gate = _gate()
    gate.on_state('mission', 0.0)
    for text in ('flying', '', 'HOLD', 'hold ', 'x' * 10000):
        with pytest.raises(ValueError, match='is not a phase'):
            gate.on_state(text, 0.5)
    assert gate.phase == 'mission' and gate.last_state_s == 0.0
    assert gate.mode(1.0, TIMEOUT_S + 0.1) == (LOST, ('lost',))


def test_idle_after_flight_records_the_rest_height_again():
    gate = _gate()
    gate.on_state('landing', 0.0)
    assert gate.mode(0.3, 0.1)[0] == TRACK
    gate.on_state('landed', 0.2)
    assert gate.mode(0.004, 0.3) == (IDLE, ()) and gate.rest_z_m == 0.004
    gate.on_state('takeoff', 0.4)
    assert gate.mode(0.03, 0.5) == (TRACK, ()) and gate.estimator_frozen
    assert gate.mode(0.06, 0.6) == (TRACK, ('airborne',))


@pytest.mark.parametrize('changes, field', [
    ({'flight_manager_timeout_s': 0.0}, 'flight_manager_timeout_s'),
    ({'flight_manager_timeout_s': math.nan}, 'flight_manager_timeout_s'),
    ({'airborne_height_m': -0.01}, 'airborne_height_m'),
    ({'airborne_height_m': math.inf}, 'airborne_height_m'),
])
def test_bad_flight_parameters_are_refused_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        ControllerNodeConfig(**changes)
    config = ControllerNodeConfig()
    assert (config.wait_for_flight_manager, config.flight_manager_timeout_s,
            config.airborne_height_m, config.arena_file) == (True, 1.0, 0.05, '')
