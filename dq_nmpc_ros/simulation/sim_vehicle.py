"""The sim node's vehicle: a plant with arming, an emergency stop and a failsafe (no ROS).

:class:`SimVehicle` wraps a :class:`~dq_nmpc_ros.simulation.plant.Plant` (with a ground) and
behaves like a small autopilot in front of it:

- **arming**: armed, the motors run and commands are applied (from arming until the first
  command: idle, thrust at the lower bound, zero rates / torque); disarmed, the motors are
  stopped and commands are ignored (counted). A disarm is refused unless the plant rests
  on the floor, with PX4's words "Disarming denied: not landed". :meth:`kill` disarms
  anywhere: in the air the vehicle falls.
- **failsafe** (PX4's Descend / Land): armed, in the air, with no valid command for
  ``command_timeout_s`` after one arrived, it descends level at ``failsafe_descent_m_s`` on
  its true state (:class:`~dq_nmpc_ros.simulation.autopilot.VerticalSpeedHold`). As PX4
  stays in its failsafe until the operator switches mode, commands do not end it (they are
  ignored and counted); an arm request (the operator) does, and so does a disarm.
- **auto-disarm** (PX4's COM_DISARM_LAND): armed, after a touchdown since arming, it
  disarms once on the floor ``auto_disarm_s`` of plant time after that touchdown (0: never).

All times are the plant's (simulated) time, so a stalled process (a paused sim, a busy CPU:
the plant then skips time) does not count as the controller's silence. The methods return
what happened as ``(level, text)`` events (level ``'info'``, ``'warn'`` or ``'error'``) for
the caller to log: each happens once per episode.
"""

import numpy as np

from dq_nmpc_ros.algebra import yaw_of
from dq_nmpc_ros.simulation.autopilot import VerticalSpeedHold

#: ``landed_state`` names (as ``vehicle/landed_state`` carries them, MAV_LANDED_STATE).
ON_GROUND, IN_AIR, UNDEFINED = 'on_ground', 'in_air', 'undefined'
#: PX4's answer to a disarm in the air.
DISARM_DENIED = 'Disarming denied: not landed'


class SimVehicle:
    """See the module docstring.

    ``SimVehicle(plant, armed=True, command_timeout_s=0.5, failsafe_descent_m_s=0.5,
    auto_disarm_s=2.0)``; ``plant`` is used as is (its state, commands and ground).
    """

    def __init__(self, plant, armed=True, command_timeout_s=0.5, failsafe_descent_m_s=0.5,
                 auto_disarm_s=2.0):
        self.plant = plant
        self.command_timeout_s = float(command_timeout_s)
        self.failsafe_descent_m_s = float(failsafe_descent_m_s)
        self.auto_disarm_s = float(auto_disarm_s)
        v = plant.vehicle
        self.descent = VerticalSpeedHold(v.mass_kg, v.gravity_m_s2, v.body_rate_max_rad_s)
        self.armed = bool(armed)
        plant.set_motors(self.armed)
        self.failsafe = False
        self.failsafe_yaw = 0.0
        self.last_command_s = None  # plant time of the last one since arming (None: none)
        self.armed_at_plant_s = plant.time_s
        self.counts = {'commands_applied': 0, 'commands_ignored_disarmed': 0,
                       'commands_ignored_failsafe': 0, 'failsafes': 0, 'auto_disarms': 0,
                       'kills': 0, 'disarms_refused': 0}

    @property
    def on_ground(self):
        """True while the plant rests on the floor."""
        return bool(self.plant.on_ground)

    @property
    def landed_state(self):
        """``'on_ground'`` resting on the floor, else ``'in_air'``; no ground: ``'undefined'``."""
        if not self.plant.ground:
            return UNDEFINED
        return ON_GROUND if self.on_ground else IN_AIR

    # -- arming ------------------------------------------------------------------------------

    def arm(self):
        """Arm -> ``(accepted, message, events)``; armed during a failsafe: it ends it."""
        if self.armed:
            if not self.failsafe:
                return True, 'already armed', []
            self.failsafe = False
            return True, 'failsafe cleared: commands are applied again', [
                ('warn', 'failsafe cleared by an arm request: commands are applied again')]
        self.armed = True
        self.plant.set_motors(True)
        self._idle()
        self.last_command_s, self.armed_at_plant_s = None, self.plant.time_s
        where = 'on the floor' if self.on_ground else 'in the air'
        return True, f'armed {where}: motors idle', [('info', f'armed {where}')]

    def disarm(self):
        """Disarm (only resting on the floor) -> ``(accepted, message, events)``."""
        if not self.armed:
            return True, 'already disarmed', []
        if not self.on_ground:
            self.counts['disarms_refused'] += 1
            return False, DISARM_DENIED, [('warn', f'disarm refused: {DISARM_DENIED}')]
        self._stop()
        return True, 'disarmed: motors stopped', [('info', 'disarmed on the floor')]

    def kill(self):
        """Forced disarm anywhere -> ``(message, events)``: the motors stop."""
        self.counts['kills'] += 1
        in_air = not self.on_ground
        self._stop()
        if in_air:
            text = 'killed in the air: motors stopped, the vehicle falls'
        else:
            text = 'killed on the floor: motors stopped'
        return text, [('error', text)]

    def _stop(self):
        self.armed = False
        self.failsafe = False
        self.plant.set_motors(False)

    def _idle(self):
        if self.plant.config.input_mode == 'wrench':
            self.plant.command_wrench(0.0, np.zeros(3))
        else:
            self.plant.command_rates_thrust(np.zeros(3), 0.0)

    # -- commands ----------------------------------------------------------------------------

    def command(self, apply):
        """A valid command -> True if ``apply()`` fed it to the plant.

        Applied when armed and not in the failsafe; else ignored and counted.
        """
        if not self.armed:
            self.counts['commands_ignored_disarmed'] += 1
            return False
        if self.failsafe:
            self.counts['commands_ignored_failsafe'] += 1
            return False
        apply()
        self.last_command_s = self.plant.time_s
        self.counts['commands_applied'] += 1
        return True

    # -- simulation --------------------------------------------------------------------------

    def advance(self, duration_s, silent_s=None):
        """Failsafe check and command, ``plant.advance(duration_s)``, touchdowns, auto-disarm.

        ``silent_s`` (s, optional): how long the caller has really gone without a valid
        command (its wall clock); the failsafe then needs both silences over the timeout, so
        a plant catching up after a stall of its host is no silence of the controller.
        Returns the events. Raises FloatingPointError as ``Plant.advance`` does.
        """
        events = []
        plant = self.plant
        really_silent = silent_s is None or silent_s > self.command_timeout_s
        if self.armed and not self.failsafe and not self.on_ground and really_silent and \
                self.last_command_s is not None and \
                plant.time_s - self.last_command_s > self.command_timeout_s:
            self.failsafe = True
            self.counts['failsafes'] += 1
            self.failsafe_yaw = yaw_of(plant.state[6:10])
            self.descent.reset()
            events.append(('error', f'failsafe: no valid command for more than '
                                    f'{self.command_timeout_s:g} s in the air; descending level '
                                    f'at {self.failsafe_descent_m_s:g} m/s (commands are '
                                    f'ignored until an arm request or a disarm)'))
        if self.failsafe:
            rates, thrust = self.descent.command(plant.state, -self.failsafe_descent_m_s,
                                                 self.failsafe_yaw, duration_s)
            plant.command_rates_thrust(rates, thrust)
        touchdowns = len(plant.touchdowns)
        plant.advance(duration_s)
        for time_s, speed in plant.touchdowns[touchdowns:]:
            hard = speed > plant.config.ground.hard_landing_speed_m_s
            events.append(('warn' if hard else 'info',
                           f'{"hard " if hard else ""}touchdown at {speed:.2f} m/s '
                           f'(plant time {time_s:.3f} s)'))
        events += self._check_auto_disarm()
        return events

    def _check_auto_disarm(self):
        last = self.plant.last_touchdown
        if not self.armed or not self.on_ground or self.auto_disarm_s <= 0.0 or last is None \
                or last[0] <= self.armed_at_plant_s \
                or self.plant.time_s - last[0] < self.auto_disarm_s:
            return []
        self._stop()
        self.counts['auto_disarms'] += 1
        return [('info', f'auto-disarm: on the floor for {self.auto_disarm_s:g} s after '
                         f'landing (motors stopped)')]

    def status(self):
        """The vehicle's state for diagnostics: a flat dict (str -> bool/int/float/str)."""
        plant = self.plant
        last = plant.last_touchdown
        values = {
            'armed': self.armed, 'on_ground': self.on_ground, 'landed_state': self.landed_state,
            'failsafe': self.failsafe, 'touchdowns': len(plant.touchdowns),
            'last_touchdown_speed_m_s': float('nan') if last is None else last[1],
            'hard_landings': plant.hard_landings,
            'max_penetration_m': float(plant.max_penetration_m),
        }
        values.update(self.counts)
        return values
