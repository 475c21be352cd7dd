"""The controller node's flight side: phases, the idle stream, the arena, the per-step record.

A mixin of ``ControllerCore`` (docs/flight.md, "The controller's side"). With
``wait_for_flight_manager`` the phase on ``flight/state`` decides each control step
(:class:`~dq_nmpc_ros.ros.flight_gate.FlightGate`):

- **idle** (``disarmed``, ``armed``, ``landed``, and before any ``flight/state``): the idle
  stream: thrust at the OCP's lower bound (``NmpcController.lbu[0]``, the vehicle's
  ``thrust_min_n``), zero body rates and torque, stamped with the odometry's stamp, on the
  same trigger, rate cap and odometry checks as the NMPC; no solve. Entering it resets the
  controller (``NmpcController.reset``: warm start and disturbance estimate), so the first
  NMPC step after it starts from the start-up SQP. The estimate is not updated while idle.
- **track** (``takeoff``, ``hold``, ``mission``, ``landing``): the NMPC. A hold in force when
  the NMPC starts (no window arrived meanwhile) is planned again from the odometry of that
  step. After idle the estimate stays frozen (``estimate_disturbance=False``) until the
  vehicle is ``airborne_height_m`` above where it rested.
- **lost** (flying, no valid ``flight/state`` for ``flight_manager_timeout_s``): a hold at
  the odometry's position and yaw, level, at rest (as the first-odometry hold), logged once
  as an error; reference windows are ignored (counted) until a valid ``flight/state``
  arrives, then the manager's next window takes over.

An unknown phase is refused (``refused_invalid_flight_state``, logged once): the last valid
phase stays. With ``arena_file``, windows with a position outside
``Arena.first_violation(positions, airborne=False)`` and goals outside
``first_violation(goal, airborne=True)`` are refused (``refused_outside_arena``). After every
setpoint the step's record goes out on ``controller/step``
(:mod:`dq_nmpc_ros.ros.step_record`). Needs from the node: ``config``, ``vehicle``,
``controller``, ``counts``, ``_reference``, ``_refuse`` and rclpy's ``get_logger``.
"""

import math
import time

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from dq_nmpc_ros.controllers.nmpc import ControlCommand
from dq_nmpc_ros.controllers.sqp import SolveStats
from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.flight_gate import IDLE, LOST, FlightGate
from dq_nmpc_ros.ros.params import ParameterError
from dq_nmpc_ros.ros.step_record import (
    FIELDS, FLAG_ESTIMATOR_FROZEN, FLAG_MANAGER_LOST, FLAG_SAFE, FLAG_WARM_START_RESET,
    StepRecord, encode,
)

#: ``status`` of the idle stream's commands and records.
STATUS_IDLE = 'idle'
#: Longest ``flight/state`` text quoted in a log line.
QUOTE_CHARS = 60


def step_record_message():
    """A Float64MultiArray for ``controller/step``: one dimension labelled with FIELDS."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=','.join(FIELDS), size=len(FIELDS),
                                          stride=len(FIELDS))]
    msg.data = [0.0] * len(FIELDS)
    return msg


class ControllerFlight:
    """Flight phases, arena and per-step record of the controller (see the module docstring)."""

    arena = None

    # --- set-up -----------------------------------------------------------------------------
    def _load_arena(self):
        """``self.arena``: the Arena of ``arena_file``, or None (ParameterError: a bad file)."""
        self.arena = None
        if self.config.arena_file:
            try:
                self.arena = load_arena(self.config.arena_file)
            except ValueError as error:
                raise ParameterError(f'arena_file: {error}') from error

    def _init_flight(self):
        cfg = self.config
        self._gate = FlightGate(cfg.wait_for_flight_manager, cfg.flight_manager_timeout_s,
                                cfg.airborne_height_m)
        self._mode = None              # the mode of the last control step
        thrust = float(self.controller.lbu[0])
        zeros = np.zeros(3)
        self._idle_command = ControlCommand(
            status=STATUS_IDLE, thrust_n=thrust, torque_n_m=zeros, body_rates_rad_s=zeros,
            collective_acceleration_m_s2=thrust / self.vehicle.mass_kg, safe=False,
            stats=SolveStats(status=STATUS_IDLE, step_ms=math.nan), disturbance_force_n=zeros,
            disturbance_torque_n_m=zeros, disturbance_drag_n_s_m=zeros, rate_bias_rad_s=zeros)

    def _apply_flight_config(self, config):
        """Take the live flight parameters (timeout, airborne height)."""
        if getattr(self, '_gate', None) is not None:
            self._gate.set_limits(config.flight_manager_timeout_s, config.airborne_height_m)

    # --- flight/state -----------------------------------------------------------------------
    def _on_flight_state(self, msg):
        text = msg.data
        try:
            previous, was_lost = self._gate.on_state(text, time.monotonic())
        except ValueError:
            self._refuse('invalid_flight_state',
                         f'flight/state {text[:QUOTE_CHARS]!r} is not a phase; keeping phase '
                         f'{self._gate.phase or "none"}')
            return
        if previous != text:
            self.get_logger().info(f'flight phase: {previous or "none"} -> {text}')
        if was_lost:
            self.get_logger().info(f'flight manager back (phase {text}): its reference takes '
                                   f'over with its next window')

    def _flight_mode(self, stamp_s, state):
        """This control step's mode (IDLE, TRACK, LOST), with the transitions' side effects."""
        mode, events = self._gate.mode(float(state[2]), time.monotonic())
        previous, self._mode = self._mode, mode
        if mode == IDLE:
            if previous != IDLE:
                self.controller.reset()
                if previous is not None:  # landed: the last flight's reference ends
                    self._reference = self._hold(stamp_s, state)
            return mode
        if previous == IDLE and self._reference[0] == 'hold':
            self._reference = self._hold(stamp_s, state)  # from where the vehicle rests
        if 'airborne' in events:
            self.get_logger().info(
                f'airborne: {state[2] - self._gate.rest_z_m:.3f} m above the rest height '
                f'(airborne_height_m = {self.config.airborne_height_m:g}): the disturbance '
                f'estimator runs')
        if 'lost' in events:
            self._reference = self._hold(stamp_s, state)
            timeout = self.config.flight_manager_timeout_s
            self.get_logger().error(
                f'flight manager lost: no flight/state for {timeout:g} s '
                f'(flight_manager_timeout_s) in phase {self._gate.phase}: holding position '
                f'{np.round(state[0:3], 3).tolist()}; reference windows ignored until '
                f'flight/state returns')
        return mode

    def _ignored_while_lost(self):
        """True (counted) while the manager is lost: a reference window is not taken."""
        if self._gate.lost:
            self.counts['references_while_manager_lost'] += 1
            return True
        return False

    def _outside_arena(self, what, positions, airborne):
        """True (refused as ``outside_arena``) if a position (K, 3) m is outside the arena.

        ``airborne``: :meth:`~dq_nmpc_ros.mission.arena.Arena.first_violation`'s flag.
        """
        violation = None if self.arena is None else self.arena.first_violation(positions,
                                                                                airborne)
        if violation is None:
            return False
        index, text = violation
        where = f' point {index}' if len(positions) > 1 else ''
        self._refuse('outside_arena', f'{what}{where} is outside the arena: {text}')
        return True

    def _goal_owned_by_manager(self):
        """True (refused as ``invalid_goal``) with ``wait_for_flight_manager``."""
        if not self.config.wait_for_flight_manager:
            return False
        self._refuse('invalid_goal', f'reference/pose goals are not taken while '
                                     f'wait_for_flight_manager is true: the flight manager owns '
                                     f'the reference (send goals to its {qos.TOPIC_FLIGHT_GOAL})')
        return True

    # --- the per-step record ----------------------------------------------------------------
    def _step_flags(self, mode, reset, safe=False):
        """The record's flags of a step (``reset``: the warm start was reset before it)."""
        flags = FLAG_WARM_START_RESET if reset else 0
        if self._gate.estimator_frozen:
            flags |= FLAG_ESTIMATOR_FROZEN
        if safe:
            flags |= FLAG_SAFE
        if mode == LOST:
            flags |= FLAG_MANAGER_LOST
        return flags

    def _publish_step_record(self, stamp_s, mode, status, solve_ms, latency_ms, flags):
        """``controller/step`` for the setpoint just published (reused message)."""
        if mode == IDLE:
            kind, reference_stamp_s = 'idle', math.nan
        else:
            kind, reference_stamp_s = self._reference[0], self._reference[2]
        record = StepRecord(stamp_s, kind, reference_stamp_s,
                            self._gate.phase if self._gate.wait else None, status, solve_ms,
                            latency_ms, flags)
        data = self._step_msg.data
        for index, value in enumerate(encode(record)):
            data[index] = value
        self.pub_step.publish(self._step_msg)

    # --- diagnostics ------------------------------------------------------------------------
    def flight_values(self):
        """The flight concern's diagnostics values (flat dict)."""
        gate, now = self._gate, time.monotonic()
        return {
            'wait_for_flight_manager': gate.wait,
            'phase': gate.phase or 'none',
            'mode': self._mode or 'none',
            'flight_manager_seen': gate.manager_seen(now),
            'flight_state_age_s': gate.state_age_s(now),
            'manager_lost': gate.lost,
            'manager_losses': gate.losses,
            'idle_setpoints': self.counts['idle_setpoints'],
            'estimator_frozen': gate.estimator_frozen,
            'references_while_manager_lost': self.counts['references_while_manager_lost'],
            'arena': self.config.arena_file or 'none',
        }

