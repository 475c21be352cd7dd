"""FlightManager: the flight's phases, driven by explicit inputs, with no clock or ROS of its own.

Inputs (times in seconds of one clock, the caller's): ``on_odometry`` (the Newton-Euler state
(13,), world ENU), ``on_thrust`` (the commanded collective thrust, N), ``on_armed`` and
``on_landed_state`` (what the vehicle says), the requests (``request_arm``, ``request_takeoff``,
``request_land``, ``request_hold``, ``request_start_mission``, ``request_kill``,
``request_goal``: each returns an :class:`Answer` at once), ``on_command_result`` (how the
vehicle answered a :class:`VehicleCommand`) and ``update(t)`` (call it at a steady rate, >= 20
Hz: timeouts, progress, land detection, the arena; returns the commands to send).

Outputs: ``phase`` (None until the vehicle's state is known, then one of
:data:`~dq_nmpc_ros.mission.phases.PHASES`), ``step_text`` (flight/step), ``motion`` (the
reference while flying: :class:`~dq_nmpc_ros.mission.motions.Motion`), ``land_state``,
``counters``, ``last_refusal`` and ``events`` (``(level, text)`` log lines for the caller to
drain). Commands go to the vehicle one at a time (``pending``), except a kill, which is
always sent. Every rule, refusal and failure outcome: docs/flight.md.
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.algebra import yaw_of
from dq_nmpc_ros.mission import motions
from dq_nmpc_ros.mission.flight_progress import FlightProgress
from dq_nmpc_ros.mission.land_detector import LandDetector
from dq_nmpc_ros.mission.phases import FLYING_PHASES
from dq_nmpc_ros.mission.plan import MissionError, check_plan, plan_mission
from dq_nmpc_ros.trajectories.base import FlatOutput

COUNTERS = ('refusals', 'takeoffs', 'takeoff_aborts', 'missions_started', 'missions_completed',
            'landings', 'kills', 'breaches', 'odometry_losses', 'goals_accepted',
            'vehicle_command_failures', 'vehicle_disarms')


@dataclasses.dataclass(frozen=True, eq=False)
class VehicleCommand:
    """A vehicle command: ``kind`` ``'offboard'``, ``'arm'``, ``'disarm'`` or ``'kill'``."""

    kind: str
    reason: str


@dataclasses.dataclass(frozen=True)
class Answer:
    """A request's outcome: ``success``, ``message``, and a ``command`` to send now (or None)."""

    success: bool
    message: str
    command: VehicleCommand | None = None


class FlightManager(FlightProgress):
    """The phase state machine (see the module docstring).

    ``config``: :class:`~dq_nmpc_ros.mission.flight_config.FlightConfig`; ``vehicle``: a
    VehicleConfig (its minimum and hover thrust for the land detector); ``arena``: an
    :class:`~dq_nmpc_ros.mission.arena.Arena` or None; ``mission``: a
    :class:`~dq_nmpc_ros.mission.mission.Mission` or None; ``offboard``: ask for OFFBOARD
    before arming (PX4); ``start_s``: the time the manager starts (s).
    """

    def __init__(self, config, vehicle, arena=None, mission=None, offboard=False, start_s=0.0):
        self.config, self.arena, self.mission, self.offboard = config, arena, mission, offboard
        self.detector = LandDetector(config.land_detector, vehicle.thrust_min_n,
                                     vehicle.hover_thrust_n)
        self.land_state = self.detector.state
        self.start_s = float(start_s)
        self.phase = None
        self.motion = None
        self.step_index = None
        self.pending = None
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.last_refusal = ''
        self.events = []
        self.vehicle_armed = None
        self.landed_state = None
        self.rest_z_m = None
        self._odometry = None  # (time s, state (13,))
        self._thrust = None    # (time s, N)
        self._odometry_lost = False
        self._waiting_logged = False
        self._breach = False
        self._land_at_s = None
        self._takeoff_rest_z = None
        self._takeoff_peak_z = -math.inf
        self._last_disarm_s = -math.inf

    # -- inputs ------------------------------------------------------------------------------
    def on_odometry(self, t, state):
        """A valid odometry state (13,) at ``t`` (s)."""
        self._odometry = (float(t), np.asarray(state, dtype=float))

    def on_thrust(self, t, thrust_n):
        """The controller's commanded collective thrust (N) at ``t`` (s)."""
        self._thrust = (float(t), float(thrust_n))

    def on_landed_state(self, t, text):
        """The vehicle's landed state (``vehicle/landed_state``)."""
        self.landed_state = str(text)

    def on_armed(self, t, armed):
        """The vehicle's armed state (``vehicle/armed``): changes are taken over at once."""
        previous, self.vehicle_armed = self.vehicle_armed, bool(armed)
        if self.phase is None or previous == self.vehicle_armed:
            return
        if not armed and self.phase != 'disarmed':
            if self._pending('disarm'):  # ours, seen before the service's answer
                self._set_phase(t, 'disarmed', self.pending.reason)
                return
            self.counters['vehicle_disarms'] += 1
            level = 'error' if self.phase in FLYING_PHASES else 'info'
            self._set_phase(t, 'disarmed', 'the vehicle reports disarmed', level)
        elif armed and self.phase == 'disarmed' and not self._pending('arm'):
            self._adopt_armed(t, 'the vehicle armed without an arm request')

    # -- requests ----------------------------------------------------------------------------
    def request_arm(self, t, arm):
        """``~/arm``: True arms on the floor (OFFBOARD first if configured), False disarms."""
        verb = 'arm' if arm else 'disarm'
        refusal = self._common_refusal(verb)
        if refusal:
            return refusal
        if not arm:
            if self.phase == 'disarmed':
                return Answer(True, 'already disarmed')
            if self.phase in FLYING_PHASES:
                return self.refuse(verb, f'the vehicle is in the air (phase {self.phase}); '
                                          f'land first, or ~/kill in an emergency')
            return Answer(True, 'disarming', self._command('disarm', 'disarm requested', t))
        if self.phase != 'disarmed':
            return self.refuse(verb, f'already armed (phase {self.phase})')
        state = self._fresh_state(t)
        if state is None:
            return self.refuse(verb, self._no_odometry(t))
        if self.arena is not None:
            outside = self.arena.first_violation([state[0:3]], airborne=False)
            if outside is not None:
                return self.refuse(verb, f'the vehicle is outside the arena: {outside[1]}')
        problem = self._mission_problem(FlatOutput.stationary(state[0:3], yaw_of(state[6:10])),
                                        in_air=False)
        if problem:
            return self.refuse(verb, problem)
        kind = 'offboard' if self.offboard else 'arm'
        return Answer(True, 'arming', self._command(kind, 'arm requested', t))

    def request_takeoff(self, t):
        """``~/takeoff``: from ``armed``, climb ``takeoff_height_m``, then ``hold``."""
        refusal = self._common_refusal('takeoff') or self._floor_refusal('takeoff', t)
        if refusal:
            return refusal
        state = self._fresh_state(t)
        height = self.config.takeoff_height_m
        if self.arena is not None:
            target = state[0:3] + (0.0, 0.0, height)
            violation = self.arena.first_violation([target], airborne=True)
            if violation is not None:
                return self.refuse('takeoff', f'the hold {height:g} m up would be outside '
                                               f'the arena: {violation[1]}')
        self._start_takeoff(t, state[0:3], yaw_of(state[6:10]), height,
                            self.config.takeoff_speed_m_s)
        return Answer(True, f'takeoff to {self.motion.target[2]:.2f} m at up to '
                            f'{self.config.takeoff_speed_m_s:g} m/s')

    def request_start_mission(self, t):
        """``~/start_mission``: from ``hold``; from ``armed`` if the first step is a takeoff."""
        what = 'start_mission'
        refusal = self._common_refusal(what)
        if refusal:
            return refusal
        if self.mission is None:
            return self.refuse(what, 'no mission loaded (parameter mission_file is empty)')
        if self.phase == 'mission':
            return self.refuse(what, f'the mission is already running (step '
                                      f'{self.step_text})')
        if self._breach:
            return self.refuse(what, 'returning inside the arena after a breach, then landing')
        if self.phase == 'armed':
            if not self.mission.starts_with_takeoff:
                return self.refuse(what, 'the vehicle is on the floor and the mission does '
                                          'not start with a takeoff step')
            floor = self._floor_refusal(what, t)
            if floor:
                return floor
            state = self._fresh_state(t)
            entry = FlatOutput.stationary(state[0:3], yaw_of(state[6:10]))
            problem = self._mission_problem(entry, in_air=False)
            if problem:
                return self.refuse(what, problem)
            self.counters['missions_started'] += 1
            self._begin_step(t, 0, entry)
            return Answer(True, f'mission {self.mission.name} started: {self.step_text}')
        if self.phase != 'hold':
            return self.refuse(what, f'phase is {self.phase} (start it from hold, or from '
                                      f'armed with a takeoff step)')
        entry = self._reference(t)
        problem = self._mission_problem(entry, in_air=True)
        if problem:
            return self.refuse(what, problem)
        first = 1 if self.mission.starts_with_takeoff else 0
        if first == len(self.mission.steps):
            return self.refuse(what, 'the mission has only a takeoff step, and the vehicle '
                                      'is in the air')
        self.counters['missions_started'] += 1
        self._begin_step(t, first, entry)
        return Answer(True, f'mission {self.mission.name} started: {self.step_text}'
                      + (' (takeoff step skipped: in the air)' if first else ''))

    def request_hold(self, t):
        """``~/hold``: in the air, stop smoothly and hold where the reference comes to rest."""
        refusal = self._common_refusal('hold') or self._air_refusal('hold')
        if refusal:
            return refusal
        if self._breach:
            return self.refuse('hold', 'returning inside the arena after a breach, then '
                                        'landing')
        self._stop_and_hold(t, 'hold requested')
        return Answer(True, 'holding')

    def request_land(self, t):
        """``~/land``: in the air (also during takeoff), stop, descend, then disarm."""
        refusal = self._common_refusal('land') or self._air_refusal('land')
        if refusal:
            return refusal
        if self.phase == 'landing':
            return Answer(True, 'already landing')
        self._start_landing(t, 'land requested')
        return Answer(True, 'landing')

    def request_kill(self, t):
        """``~/kill``: forced disarm in any phase; in the air the vehicle falls."""
        self.counters['kills'] += 1
        level = 'error' if self.phase in FLYING_PHASES else 'warn'
        self._emit(level, f'kill requested in phase {self.phase}: forced disarm'
                   + (' in the air: the vehicle falls' if self.phase in FLYING_PHASES else ''))
        if self.phase is not None:
            self._set_phase(t, 'disarmed', 'killed')
        command = VehicleCommand('kill', 'kill requested')
        self.pending = command
        return Answer(True, 'kill sent', command)

    def request_goal(self, t, position, yaw):
        """A ``flight/goal`` pose: in ``hold``, a minimum-jerk goto there, then hold."""
        refusal = self._common_refusal('goal')
        if refusal:
            return refusal
        if self.phase != 'hold' or self._breach:
            return self.refuse('goal', f'phase is {self.phase}' + (' after a breach'
                                if self._breach else '') + ' (goals are taken in hold only)')
        motion = motions.goto_motion(self._reference(t), t, position, yaw,
                                     self.config.goto_speed_m_s, self.config)
        if self.arena is not None:
            times = np.append(np.arange(0.0, motion.length_s, 0.05), motion.length_s)
            violation = self.arena.first_violation(
                [motion.source.flat_output(s).position for s in times], airborne=True)
            if violation is not None:
                return self.refuse('goal', f'the move leaves the arena '
                                            f'{times[violation[0]]:.2f} s into it: '
                                            f'{violation[1]}')
        self.motion = motion
        self.counters['goals_accepted'] += 1
        p = motion.source.flat_output(motion.length_s).position
        self._emit('info', f'goal accepted: goto ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m in '
                           f'{motion.length_s:.1f} s')
        return Answer(True, f'goto in {motion.length_s:.1f} s')

    def on_command_result(self, t, command, success, message):
        """The vehicle's answer to ``command`` -> the :class:`Answer` (maybe a follow-up).

        It changes the phase, not ``vehicle_armed``: only ``vehicle/armed`` does, so a stale
        ``vehicle/armed`` sample that arrives after the answer is not taken as a change.
        """
        if self.pending is command:
            self.pending = None
        if not success:
            self.counters['vehicle_command_failures'] += 1
        kind = command.kind
        if kind == 'offboard':
            if not success:
                return self._failed('arm', f'OFFBOARD refused: {message}')
            return Answer(True, f'OFFBOARD: {message}; arming', self._command('arm', 'arm', t))
        if kind == 'arm':
            if not success:
                return self._failed('arm', message)
            if self.phase == 'disarmed':
                state = self._fresh_state(t)
                self.rest_z_m = None if state is None else float(state[2])
                self._set_phase(t, 'armed', 'armed on request')
            return Answer(True, f'armed: {message}')
        if kind == 'disarm':
            if not success:
                return self._failed('disarm', message)
            if self.phase in ('armed', 'landed'):
                self._set_phase(t, 'disarmed', command.reason)
            return Answer(True, f'disarmed: {message}')
        if not success:
            self._emit('error', f'kill failed: {message} (phase disarmed: the controller '
                                f'sends its idle stream)')
        return Answer(bool(success), f'kill: {message}')

    # -- progress ----------------------------------------------------------------------------
    def update(self, t):
        """Timeouts, progress, land detection and the arena at ``t`` -> list of commands."""
        commands = []
        if self.phase is None:
            self._take_over(t)
            if self.phase is None:
                return commands
        state = self._fresh_state(t)
        self._watch_odometry(t, state, commands)
        self._detect_landing(t, state)
        if state is not None and self.phase in FLYING_PHASES:
            self._watch_arena(t, state)
        if self.phase == 'takeoff':
            self._progress_takeoff(t, state, commands)
        elif self.phase == 'mission' and self.motion.complete(t):
            self._next_step(t)
        elif self.phase == 'hold' and self._land_at_s is not None and t >= self._land_at_s:
            self._start_landing(t, f'breach hold of {self.config.breach_hold_s:g} s over')
        elif self.phase == 'landing' and state is not None and self.land_state.landed:
            self.counters['landings'] += 1
            self._set_phase(t, 'landed', 'touchdown detected (land detector: landed)')
        if self.phase == 'landed':
            if self.vehicle_armed is False:
                self._set_phase(t, 'disarmed', 'the vehicle reports disarmed')
            elif self.pending is None and t - self._last_disarm_s >= self.config.disarm_retry_s:
                self._last_disarm_s = t
                commands.append(self._command('disarm', 'landed: disarm', t))
        return commands

    @property
    def odometry_time_s(self):
        """Time (s) of the last valid odometry, or None."""
        return None if self._odometry is None else self._odometry[0]

    @property
    def step_text(self):
        """flight/step: ``''`` outside a mission, else ``'<index>/<count> <kind>[ <name>]'``."""
        if self.step_index is None:
            return ''
        return self.mission.step_text(self.step_index)

    # -- internals ---------------------------------------------------------------------------
    def _emit(self, level, text):
        self.events.append((level, text))

    def _set_phase(self, t, phase, why, level='info'):
        if phase == self.phase:
            return
        self._emit(level, f'phase {self.phase} -> {phase}: {why}')
        self.phase = phase
        if phase not in FLYING_PHASES:
            self.motion, self._breach, self._land_at_s = None, False, None
            self._end_mission(completed=phase == 'landed')
        if phase == 'disarmed' and self._pending('disarm'):
            self.pending = None

    def _end_mission(self, completed=False):
        if self.step_index is not None and completed:
            self.counters['missions_completed'] += 1
        self.step_index = None

    def _pending(self, kind):
        return self.pending is not None and self.pending.kind == kind

    def _command(self, kind, reason, t):
        self.pending = VehicleCommand(kind, reason)
        return self.pending

    def refuse(self, what, reason):
        """Count and log a refusal of ``what`` -> ``Answer(False, '<what> refused: <reason>')``."""
        self.counters['refusals'] += 1
        self.last_refusal = f'{what} refused: {reason}'
        self._emit('warn', self.last_refusal)
        return Answer(False, self.last_refusal)

    def _failed(self, what, message):
        self.last_refusal = f'{what} failed: {message}'
        self._emit('warn', self.last_refusal)
        return Answer(False, self.last_refusal)

    def _common_refusal(self, what):
        if self.phase is None:
            return self.refuse(what, "the vehicle's state is not known yet (waiting for "
                                      "vehicle/armed)")
        if self.pending is not None and what != 'goal':
            return self.refuse(what, f'the vehicle has not answered the {self.pending.kind} '
                                      f'request yet')
        return None

    def _floor_refusal(self, what, t):
        """Why ``what`` cannot start from the floor now, or None (phase armed, odometry)."""
        if self.phase == 'disarmed':
            return self.refuse(what, 'phase is disarmed (arm first)')
        if self.phase != 'armed':
            where = 'already in the air' if self.phase in FLYING_PHASES else 'landed'
            return self.refuse(what, f'{where} (phase {self.phase})')
        if self._fresh_state(t) is None:
            return self.refuse(what, self._no_odometry(t))
        return None

    def _air_refusal(self, what):
        if self.phase in FLYING_PHASES:
            return None
        return self.refuse(what, f'the vehicle is on the floor (phase {self.phase})')

    def _mission_problem(self, entry, in_air):
        """Why the loaded mission cannot be flown from ``entry`` ('' if it can, or none)."""
        if self.mission is None or self.arena is None:
            return ''
        rest_z = self.rest_z_m if self.rest_z_m is not None else self.arena.floor_z_m
        try:
            check_plan(plan_mission(self.mission, entry, self.config, in_air, rest_z),
                       self.arena)
        except MissionError as error:
            return str(error)
        return ''
