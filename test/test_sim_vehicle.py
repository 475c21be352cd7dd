"""The sim node's vehicle without ROS: arming, the kill, the failsafe descent, auto-disarm.

A real plant with a floor, advanced in 250 Hz ticks on a simulated clock.
"""

import numpy as np
import pytest

from dq_nmpc_ros.simulation import GroundConfig, Plant, PlantConfig, hover_state
from dq_nmpc_ros.simulation.sim_vehicle import DISARM_DENIED, SimVehicle
from dq_nmpc_ros.vehicles import load_vehicle

VEHICLE = load_vehicle('paper_quad')
WEIGHT = VEHICLE.hover_thrust_n
TICK_S = 0.004  # whole plant steps: the plant clock keeps up with this one


class Clock:
    """The simulated clock and a vehicle advanced on it."""

    def __init__(self, position=(0.0, 0.0, 0.0), **kwargs):
        plant = Plant(VEHICLE, PlantConfig(ground=GroundConfig(enabled=True)))
        plant.reset(hover_state(position))
        self.now = 0.0
        self.sim = SimVehicle(plant, **kwargs)
        self.plant = plant
        self.events = []

    def run(self, seconds, thrust=None, rates=(0.0, 0.0, 0.0)):
        """Advance ``seconds``, sending ``thrust`` (N) each tick unless None."""
        for _ in range(int(round(seconds / TICK_S))):
            self.now += TICK_S
            if thrust is not None:
                self.sim.command(lambda: self.plant.command_rates_thrust(
                    np.asarray(rates, dtype=float), thrust))
            self.events += self.sim.advance(TICK_S)
        return self.plant.state

    def texts(self, level=None):
        return [text for lvl, text in self.events if level in (None, lvl)]


def test_disarmed_the_motors_stop_and_commands_are_ignored():
    clock = Clock(armed=False)
    assert clock.sim.landed_state == 'on_ground' and not clock.sim.armed
    clock.run(2.0, thrust=2.0 * WEIGHT)  # a controller pushing hard: nothing happens
    assert clock.plant.state[2] == 0.0 and clock.sim.on_ground
    assert clock.sim.counts['commands_ignored_disarmed'] == 500
    assert clock.plant.applied[0] < 1e-9  # spun down through the motor lag
    ok, message, _ = clock.sim.arm()
    assert ok and 'armed on the floor' in message
    clock.run(1.0)  # armed, no command yet: idle on the floor
    assert clock.sim.on_ground
    assert clock.plant.applied[0] == pytest.approx(VEHICLE.thrust_min_n, rel=1e-9)
    clock.run(1.0, thrust=1.3 * WEIGHT)
    assert not clock.sim.on_ground and clock.sim.landed_state == 'in_air'
    assert clock.plant.state[2] > 0.5


def test_disarm_is_refused_in_the_air_and_accepted_on_the_floor_then_auto_disarm():
    clock = Clock(armed=True, auto_disarm_s=2.0)
    clock.run(0.5, thrust=1.3 * WEIGHT)
    ok, message, events = clock.sim.disarm()
    assert not ok and message == DISARM_DENIED == 'Disarming denied: not landed'
    assert clock.sim.armed and clock.sim.counts['disarms_refused'] == 1
    clock.run(1.8, thrust=0.7 * WEIGHT)  # sink back to the floor
    assert clock.sim.on_ground and clock.plant.touchdowns
    ok, message, _ = clock.sim.disarm()  # before the auto-disarm: by request
    assert ok and not clock.sim.armed
    # Again, and let the auto-disarm (COM_DISARM_LAND) act 2 s after the touchdown.
    clock.sim.arm()
    clock.run(0.5, thrust=1.3 * WEIGHT)
    clock.run(1.8, thrust=0.7 * WEIGHT)
    assert clock.sim.on_ground and clock.sim.armed
    landed_at = clock.plant.touchdowns[-1][0]
    while clock.sim.armed:
        clock.run(TICK_S, thrust=0.7 * WEIGHT)
    assert clock.plant.time_s - landed_at == pytest.approx(2.0, abs=0.02)
    assert clock.sim.counts['auto_disarms'] == 1
    assert any('auto-disarm' in text for text in clock.texts('info'))


def test_no_auto_disarm_before_a_takeoff_or_with_zero():
    clock = Clock(armed=True, auto_disarm_s=2.0)
    clock.run(5.0, thrust=0.5 * WEIGHT)  # armed on the floor, never left it
    assert clock.sim.armed
    never = Clock(armed=True, auto_disarm_s=0.0)
    never.run(0.5, thrust=1.3 * WEIGHT)
    never.run(6.0, thrust=0.5 * WEIGHT)
    assert never.sim.on_ground and never.sim.armed


def test_kill_in_the_air_falls_and_touches_down_hard():
    clock = Clock((0.0, 0.0, 1.5), armed=True)
    clock.plant.command_rates_thrust(np.zeros(3), WEIGHT)
    clock.run(0.5)
    message, events = clock.sim.kill()
    assert 'the vehicle falls' in message and events[0][0] == 'error'
    assert not clock.sim.armed
    clock.run(1.5, thrust=WEIGHT)  # commands after the kill are ignored
    assert clock.sim.on_ground and clock.plant.hard_landings == 1
    speed = clock.plant.touchdowns[0][1]
    assert speed == pytest.approx(np.sqrt(2 * VEHICLE.gravity_m_s2 * 1.5), rel=0.05)
    assert any('hard touchdown' in text for text in clock.texts('warn'))


def test_a_silent_controller_makes_it_descend_level_then_disarm():
    clock = Clock((0.0, 0.0, 2.0), armed=True, command_timeout_s=0.5,
                  failsafe_descent_m_s=0.5, auto_disarm_s=2.0)
    clock.run(1.0)  # no command yet: no failsafe (the controller has not spoken)
    assert not clock.sim.failsafe
    clock.run(1.0, thrust=WEIGHT, rates=(0.3, 0.0, 0.0))  # a command tilting it, then silence
    silent_at = clock.now
    while not clock.sim.failsafe:
        clock.run(TICK_S)
    assert clock.now - silent_at == pytest.approx(0.5, abs=2 * TICK_S)
    assert len(clock.texts('error')) == 1 and 'failsafe' in clock.texts('error')[0]
    clock.run(3.0)
    state = clock.plant.state
    assert state[5] == pytest.approx(-0.5, abs=0.05)  # descending at 0.5 m/s
    up = 1.0 - 2.0 * (state[7] ** 2 + state[8] ** 2)
    assert up > np.cos(np.radians(2.0))  # level
    # Commands do not end the failsafe (PX4 stays in it until the operator acts).
    clock.run(0.5, thrust=2.0 * WEIGHT)
    assert clock.sim.failsafe and clock.sim.counts['commands_ignored_failsafe'] == 125
    assert clock.plant.state[5] < 0.0
    while clock.sim.armed:
        clock.run(TICK_S)
    assert clock.plant.touchdowns[0][1] == pytest.approx(0.5, abs=0.05)
    assert clock.plant.hard_landings == 0 and clock.sim.on_ground
    assert clock.plant.time_s - clock.plant.touchdowns[0][0] == pytest.approx(2.0, abs=0.02)
    assert len(clock.texts('error')) == 1  # logged once


def test_a_stalled_host_catching_up_is_no_silence_of_the_controller():
    # The sim node's tick came 1 s late (its host stalled) and advances the plant at once;
    # the command taken at that tick is 1 s old in plant time but just arrived: no failsafe.
    clock = Clock((0.0, 0.0, 2.0), armed=True, command_timeout_s=0.5)
    clock.run(0.5, thrust=WEIGHT)
    clock.sim.command(lambda: clock.plant.command_rates_thrust(np.zeros(3), WEIGHT))
    clock.sim.advance(1.0, silent_s=0.0)
    clock.sim.advance(TICK_S, silent_s=TICK_S)  # the next command is on its way
    assert not clock.sim.failsafe
    clock.sim.command(lambda: clock.plant.command_rates_thrust(np.zeros(3), WEIGHT))
    # A real silence is one on both clocks.
    clock.sim.advance(0.6, silent_s=0.4)
    assert not clock.sim.failsafe
    clock.sim.advance(TICK_S, silent_s=0.6)
    assert clock.sim.failsafe and clock.sim.counts['failsafes'] == 1


def test_an_arm_request_ends_the_failsafe():
    clock = Clock((0.0, 0.0, 2.0), armed=True, command_timeout_s=0.3)
    clock.run(0.2, thrust=WEIGHT)
    clock.run(0.5)
    assert clock.sim.failsafe
    ok, message, events = clock.sim.arm()
    assert ok and 'failsafe cleared' in message and not clock.sim.failsafe
    clock.run(0.2, thrust=1.5 * WEIGHT)  # applied again: it climbs
    assert clock.plant.state[5] > 0.0 and clock.sim.counts['commands_applied'] > 40
