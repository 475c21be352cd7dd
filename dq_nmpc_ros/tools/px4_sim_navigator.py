"""px4_sim's flight modes: PX4's navigator and multicopter position controller, simplified.

A mixin of :class:`~dq_nmpc_ros.tools.px4_sim.Px4Sim` (it uses the sim's ``plant``,
``vehicle``, ``config``, ``estimate()``, ``land`` (the land detector), ``armed``, the mode
and the OFFBOARD ``setpoint``). The flying is :mod:`dq_nmpc_ros.simulation.autopilot`'s:

- POSCTL and AUTO.LOITER hold the position and heading captured when the mode began
  (px4_sim has no sticks);
- AUTO.TAKEOFF climbs over the takeoff point at ``min(MPC_TKO_SPEED, MPC_Z_P x the height
  left)``; within NAV_MC_ALT_RAD below the takeoff altitude the mode is complete and
  px4_sim holds there in AUTO.LOITER (PX4: ``Takeoff::on_active`` reports the mode
  completed, Commander switches to Hold);
- AUTO.LAND descends at MPC_LAND_SPEED over the point where it began (PX4 ``Land``);
- OFFBOARD flies the body-rate setpoints as they come.

PX4's takeoff state machine (``TakeoffHandling::updateTakeoffState``, mc_pos_control) gates
the climb-rate modes: after arming, ``spoolup`` for COM_SPOOLUP_TIME, then
``ready_for_takeoff`` until a takeoff is wanted (a position setpoint > 0.2 m above or a
climb > 0.3 m/s: ``FlightTask::_checkTakeoff``), ``rampup`` until the land detector loses
ground contact (PX4's MPC_TKO_RAMP_T speed ramp is not modelled), ``flight``, and back to
``ready_for_takeoff`` once landed. Before ``rampup``, and in ``flight`` with ground contact,
the motors idle (zero thrust: ``MulticopterPositionControl::Run``'s "not taken off or
flying but ground contact"). Without climb-rate control (OFFBOARD rates) the takeoff is
skipped (``flight`` once armed). The thrust the land detector sees is the commanded one,
normalized: the setpoint's in OFFBOARD, else ``T / (m g) x MPC_THR_HOVER``.
"""

import numpy as np

from dq_nmpc_ros.algebra import yaw_of
from dq_nmpc_ros.mavlink.commands import (
    PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_TAKEOFF, PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD,
)
from dq_nmpc_ros.simulation.autopilot import VerticalSpeedHold, hold_command

#: FlightTask::_checkTakeoff: a takeoff is wanted for a position setpoint this far above
#: (m) or a climb setpoint faster than this (m/s).
TAKEOFF_MIN_HEIGHT_M, TAKEOFF_MIN_CLIMB_M_S = 0.2, 0.3
#: PX4's land detector counts a descent as commanded at 90 % of MPC_LAND_SPEED.
DESCENT_FRACTION = 0.9
#: Takeoff states that command no thrust (before PX4's rampup).
_IDLE_STATES = ('disarmed', 'spoolup', 'ready_for_takeoff')


class Px4Navigator:
    """px4_sim's modes and takeoff handling; see the module docstring."""

    def init_navigator(self):
        """Idle, disarmed; the hold captured from the current estimate."""
        v = self.vehicle
        self.vertical = VerticalSpeedHold(v.mass_kg, v.gravity_m_s2, v.body_rate_max_rad_s)
        self.takeoff_state = 'disarmed'
        self.armed_at_s = None
        self.takeoff_target = None  # (x, y, z) m ENU of AUTO.TAKEOFF
        self.land_xy = None
        self.thrust_normalized = 0.0
        self.descent_commanded = None
        self.capture_hold()

    @property
    def climb_rate_control(self):
        """True in the modes PX4's position controller flies (all but OFFBOARD)."""
        return self.main_mode != PX4_MAIN_MODE_OFFBOARD

    def in_auto(self, sub_mode):
        """True in AUTO with this sub mode."""
        return self.main_mode == PX4_MAIN_MODE_AUTO and self.sub_mode == sub_mode

    def capture_hold(self):
        """Hold the estimated position and heading."""
        estimate = self.estimate()
        self.hold_position = estimate[0:3].copy()
        self.hold_yaw = yaw_of(estimate[6:10])

    def enter_mode(self, main_mode, sub_mode=0):
        """Switch to a mode: a hold or a landing starts from where the vehicle is."""
        if (main_mode, sub_mode) == (self.main_mode, self.sub_mode):
            return
        self.main_mode, self.sub_mode = int(main_mode), int(sub_mode)
        self.capture_hold()
        self.vertical.reset()
        if self.in_auto(PX4_AUTO_LAND):
            self.land_xy = self.hold_position[0:2].copy()

    def start_takeoff(self, altitude_m):
        """AUTO.TAKEOFF to ``altitude_m`` (m ENU z; not below the current height)."""
        self.enter_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_TAKEOFF)
        position = self.estimate()[0:3]
        self.takeoff_target = np.array([position[0], position[1],
                                        max(float(altitude_m), float(position[2]))])

    def update_takeoff_state(self, now, want_takeoff):
        """One step of PX4's TakeoffHandling (see the module docstring)."""
        state = self.takeoff_state
        if not self.armed:
            state = 'disarmed'
        elif state == 'disarmed':
            state = 'spoolup'
        if state == 'spoolup' and now - self.armed_at_s >= self.config.com_spoolup_time:
            state = 'ready_for_takeoff'
        if state == 'ready_for_takeoff' and want_takeoff:
            state = 'rampup'
        if state == 'rampup' and not self.land.state.ground_contact:
            state = 'flight'
        if state == 'flight' and self.land.state.landed:
            state = 'ready_for_takeoff'
        if self.armed and not self.climb_rate_control:
            state = 'flight'
        self.takeoff_state = state

    def mode_command(self, state, dt_s):
        """(rates, thrust N, takeoff wanted, descent commanded) of a climb-rate mode."""
        v = self.vehicle
        if self.in_auto(PX4_AUTO_TAKEOFF) and self.takeoff_target is not None:
            target = self.takeoff_target
            climb = min(self.config.mpc_tko_speed, self.config.mpc_z_p * (target[2] - state[2]))
            rates, thrust = self.vertical.command(state, climb, self.hold_yaw, dt_s, target[0:2])
            wanted = climb > TAKEOFF_MIN_CLIMB_M_S or target[2] > state[2] + TAKEOFF_MIN_HEIGHT_M
            return rates, thrust, wanted, climb <= -DESCENT_FRACTION * self.config.mpc_land_speed
        if self.in_auto(PX4_AUTO_LAND):
            rates, thrust = self.vertical.command(state, -self.config.mpc_land_speed,
                                                  self.hold_yaw, dt_s, self.land_xy)
            return rates, thrust, False, True
        rates, thrust = hold_command(state, self.hold_position, self.hold_yaw, v.mass_kg,
                                     v.gravity_m_s2, v.body_rate_max_rad_s)
        return rates, thrust, self.hold_position[2] > state[2] + TAKEOFF_MIN_HEIGHT_M, False

    def command_plant(self, now, dt_s):
        """Feed the plant the OFFBOARD setpoint or the mode's command (``dt_s``: its period)."""
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD and self.setpoint is not None:
            rates, thrust, normalized = self.setpoint
            self.update_takeoff_state(now, False)
            self.descent_commanded = None
        else:
            rates, thrust, wanted, descent = self.mode_command(self.estimate(), dt_s)
            self.update_takeoff_state(now, wanted)
            if self.takeoff_state in _IDLE_STATES or (
                    self.takeoff_state == 'flight' and self.land.state.ground_contact):
                rates, thrust = np.zeros(3), 0.0
                self.vertical.reset()
            v = self.vehicle
            normalized = thrust / (v.mass_kg * v.gravity_m_s2) * self.config.mpc_thr_hover
            self.descent_commanded = descent
        self.thrust_normalized = float(normalized)
        self.plant.command_rates_thrust(np.asarray(rates, dtype=float), float(thrust))

    def check_takeoff_complete(self):
        """AUTO.TAKEOFF within NAV_MC_ALT_RAD of its altitude -> AUTO.LOITER there."""
        if not self.in_auto(PX4_AUTO_TAKEOFF) or self.takeoff_target is None:
            return
        if self.estimate()[2] >= self.takeoff_target[2] - self.config.nav_mc_alt_rad:
            target = self.takeoff_target
            self.enter_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
            self.hold_position = target.copy()
            self.takeoff_target = None
