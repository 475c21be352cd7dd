"""What the flight manager does on its own, a mixin of :class:`~.manager.FlightManager`.

Taking over the vehicle's phase at start (disarmed; armed on the floor: ``armed``; armed in
the air or unknown: ``hold`` where it stops), the takeoff's progress and its abort, the
mission's steps one after another, stops and landings (along a trajectory's path when it
can stop there), odometry loss, land detection and the arena's breach rule. The rules:
docs/flight.md. Needs the manager's attributes and its ``_set_phase``, ``_emit``,
``_command`` and ``_end_mission``.
"""

import math

import numpy as np

from dq_nmpc_ros.algebra import yaw_of
from dq_nmpc_ros.mission import motions
from dq_nmpc_ros.mission.mission import GROUND_STEPS, step_kind
from dq_nmpc_ros.trajectories.base import FlatOutput
from dq_nmpc_ros.trajectories.composed import Chain

#: ``vehicle/landed_state`` values that mean the vehicle is in the air (MAV_LANDED_STATE).
AIR_STATES = frozenset(('in_air', 'takeoff', 'landing'))
#: Without a landed state, an armed vehicle this far (m) above the arena's floor is in the air.
AIRBORNE_HEIGHT_M = 0.2


class FlightProgress:
    """The manager's own transitions and watchdogs (see the module docstring)."""

    def _no_odometry(self, t):
        if self._odometry is None:
            return 'no odometry received'
        return (f'no odometry for {t - self._odometry[0]:.2f} s (odom_timeout_s = '
                f'{self.config.odom_timeout_s:g} s)')

    def _fresh_state(self, t):
        if self._odometry is None or t - self._odometry[0] > self.config.odom_timeout_s:
            return None
        return self._odometry[1]

    def _measured(self, state):
        """The measured state as a flat output: position, velocity, yaw (no acceleration)."""
        zero = np.zeros(3)
        return FlatOutput(state[0:3], state[3:6], zero, zero, zero, yaw_of(state[6:10]))

    def _reference(self, t):
        """The reference's flat output at ``t`` (the measured state without a reference)."""
        if self.motion is not None:
            return self.motion.flat(t)
        return self._measured(self._odometry[1])

    def _floor_z(self):
        if self.rest_z_m is not None:
            return self.rest_z_m
        return None if self.arena is None else self.arena.floor_z_m

    def _take_over(self, t):
        """The first phase: the one the vehicle is in (disarmed; armed on the floor; hold)."""
        if self.vehicle_armed is None:
            if t - self.start_s < self.config.vehicle_state_timeout_s:
                return
            self._set_phase(t, 'disarmed', f'no vehicle/armed within '
                                           f'{self.config.vehicle_state_timeout_s:g} s: '
                                           f'taking the vehicle as disarmed', 'warn')
        elif not self.vehicle_armed:
            self._set_phase(t, 'disarmed', 'the vehicle is disarmed')
        else:
            self._adopt_armed(t, 'the vehicle is armed')

    def _adopt_armed(self, t, why):
        state = self._fresh_state(t)
        if self.landed_state == 'on_ground':
            in_air = False
        elif self.landed_state in AIR_STATES:
            in_air = True
        elif state is not None and self.arena is not None:
            in_air = state[2] - self.arena.floor_z_m > AIRBORNE_HEIGHT_M
        else:
            in_air = True  # unknown: flying is the safe side (the controller holds)
        if not in_air:
            self.rest_z_m = None if state is None else float(state[2])
            self._set_phase(t, 'armed', f'{why}, on the floor')
            return
        if state is None:
            if not self._waiting_logged:
                self._waiting_logged = True
                self._emit('warn', f'{why}, maybe in the air: waiting for odometry to hold')
            return
        self.motion = motions.stop_motion(self._measured(state), t, self.config)
        self._set_phase(t, 'hold', f'{why}, in the air: holding where it stops', 'warn')

    def _start_takeoff(self, t, position, yaw, height_m, speed_m_s):
        self.rest_z_m = float(position[2])
        self._takeoff_rest_z = self._takeoff_peak_z = float(position[2])
        self.motion = motions.takeoff_motion(position, yaw, t, height_m, speed_m_s)
        self.counters['takeoffs'] += 1
        self._set_phase(t, 'takeoff', 'takeoff requested' if self.step_index is None
                        else f'mission step {self.step_text}')

    def _progress_takeoff(self, t, state, commands):
        if state is not None:
            self._takeoff_peak_z = max(self._takeoff_peak_z, float(state[2]))
            close = abs(state[2] - self.motion.target[2]) <= self.config.takeoff_tolerance_m
            if self.motion.complete(t) and close:
                if self.step_index is not None:
                    self._next_step(t)
                else:
                    self._set_phase(t, 'hold', 'takeoff complete')
                return
        climbed = self._takeoff_peak_z - self._takeoff_rest_z
        if self.motion.local_s(t) >= self.config.takeoff_timeout_s and \
                climbed < self.config.takeoff_min_climb_m:
            self.counters['takeoff_aborts'] += 1
            self._end_mission()
            self._set_phase(t, 'landed', f'takeoff aborted: climbed {climbed:.2f} m in '
                                         f'{self.config.takeoff_timeout_s:g} s (< '
                                         f'takeoff_min_climb_m = '
                                         f'{self.config.takeoff_min_climb_m:g} m): disarming',
                            'error')
            self._last_disarm_s = t
            commands.append(self._command('disarm', 'takeoff aborted: disarm', t))

    def _begin_step(self, t, index, entry):
        self.step_index = index
        step = self.mission.steps[index]
        kind = step_kind(step)
        if kind == 'takeoff':
            self._start_takeoff(t, entry.position, entry.yaw,
                                step.height_m or self.config.takeoff_height_m,
                                step.speed_m_s or self.config.takeoff_speed_m_s)
            return
        self.motion = motions.step_motion(step, entry, t, self.config, self._floor_z())
        phase = 'landing' if kind == 'land' else 'mission'
        if phase == self.phase:
            self._emit('info', f'mission step {self.step_text}')
        self._set_phase(t, phase, f'mission step {self.step_text}')

    def _next_step(self, t):
        index = self.step_index + 1
        if index < len(self.mission.steps):
            self._begin_step(t, index, self._reference(t))
            return
        self._end_mission(completed=True)
        self._stop_and_hold(t, f'mission {self.mission.name} complete')

    def _stopping(self, t):
        """A motion from the reference at ``t`` to rest (on a trajectory's path if it can)."""
        if self.motion is not None:
            along = motions.path_stop(self.motion, t)
            if along is not None:
                return along
        return motions.stop_motion(self._reference(t), t, self.config)

    def _stop_and_hold(self, t, why):
        self.motion = self._stopping(t)
        self._end_mission()
        self._set_phase(t, 'hold', why)

    def _start_landing(self, t, why, level='info'):
        """Stop (along a trajectory's path if it can), then descend from where it rests."""
        stopping = self._stopping(t)
        rest_s = stopping.origin_s + stopping.length_s
        descent = motions.landing_motion(stopping.flat(rest_s), rest_s,
                                         self.config.land_speed_m_s, self._floor_z(),
                                         self.config)
        source = Chain([(stopping.source, stopping.length_s), (descent.source, math.inf)])
        self.motion = motions.Motion('landing', source, stopping.origin_s,
                                     stopping.length_s + descent.length_s)
        self._land_at_s = None
        self._end_mission()
        self._set_phase(t, 'landing', why, level)

    def _watch_odometry(self, t, state, commands):
        if state is not None:
            if self._odometry_lost:
                self._odometry_lost = False
                self._emit('info', f'odometry resumed (phase {self.phase})')
            return
        if self._odometry_lost or self.phase == 'disarmed':
            return
        self._odometry_lost = True
        self.counters['odometry_losses'] += 1
        lost = f'odometry lost ({self._no_odometry(t)}) in phase {self.phase}'
        if self.phase in ('takeoff', 'hold', 'mission'):
            self._start_landing(t, f'{lost}: landing (touchdown is detected once odometry '
                                   f'returns)', 'error')
        elif self.phase == 'armed':
            self._emit('error', f'{lost}: disarming')
            if self.pending is None:
                commands.append(self._command('disarm', 'odometry lost on the floor', t))
        else:
            self._emit('error' if self.phase == 'landing' else 'warn',
                       f'{lost}: {self.phase} continues')

    def _detect_landing(self, t, state):
        armed = self.vehicle_armed if self.vehicle_armed is not None else \
            self.phase != 'disarmed'
        thrust = self._thrust[1] if self._thrust is not None and \
            t - self._thrust[0] <= self.config.odom_timeout_s else math.inf
        velocity = None if state is None else state[3:6]
        rates = np.zeros(3) if state is None else state[10:13]
        self.land_state = self.detector.update(t, velocity, rates, thrust, bool(armed),
                                               descent_commanded=self.phase == 'landing')

    def _watch_arena(self, t, state):
        if self.arena is None or self._breach:
            return
        ground = self.phase in ('takeoff', 'landing') or (
            self.step_index is not None
            and step_kind(self.mission.steps[self.step_index]) in GROUND_STEPS)
        low, high = self.arena.constraint_bounds() if ground else self.arena.flight_box()
        position, tolerance = state[0:3], self.config.breach_tolerance_m
        if not (np.any(position < low - tolerance) or np.any(position > high + tolerance)):
            return
        bound = self.arena.first_violation([position], airborne=not ground)[1]
        target = self.arena.nearest_inside(position)
        self._breach = True
        self.counters['breaches'] += 1
        self.motion = motions.goto_motion(self._reference(t), t, target, None,
                                          self.config.goto_speed_m_s, self.config)
        self._land_at_s = t + self.motion.length_s + self.config.breach_hold_s
        self._end_mission()
        self._emit('error', f'arena breach: {bound} (beyond the margin by more than '
                            f'breach_tolerance_m = {tolerance:g} m): holding at the nearest '
                            f'inside point ({target[0]:.2f}, {target[1]:.2f}, '
                            f'{target[2]:.2f}) m, then landing')
        self._set_phase(t, 'hold', 'arena breach', 'error')
