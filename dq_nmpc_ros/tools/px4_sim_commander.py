"""px4_sim's commander: COMMAND_LONG rules, arming, auto-disarm, the landed state.

A mixin of :class:`~dq_nmpc_ros.tools.px4_sim.Px4Sim` (PX4's ``Commander``; the sources
behind each rule are in docs/px4.md):

- MAV_CMD_COMPONENT_ARM_DISARM: arming in OFFBOARD needs the offboard signal; a disarm is
  refused unless the land detector says landed or maybe landed ("Disarming denied: not
  landed", TEMPORARILY_REJECTED) unless forced (param2 21196);
- MAV_CMD_DO_SET_MODE: POSCTL, OFFBOARD (when available), AUTO.LOITER, AUTO.TAKEOFF,
  AUTO.LAND; MAV_CMD_NAV_TAKEOFF (param7: the altitude, AMSL: px4_sim's local origin is at
  0 m AMSL, so ENU z; NaN: MIS_TAKEOFF_ALT above the vehicle) and MAV_CMD_NAV_LAND (land
  where it is);
- auto-disarm (``Commander::handleAutoDisarm``): after a takeoff was detected, landed for
  COM_DISARM_LAND; without one, COM_DISARM_PRFLT after arming;
- "Takeoff detected" / "Landing detected" when the land detector's landed state changes
  while armed (``Commander::landDetectorUpdate``);
- the COM_OF_LOSS_T failsafe (OFFBOARD -> POSCTL) and the simulated RC override;
- EXTENDED_SYS_STATE's landed state as PX4's stream composes it: landed -> ON_GROUND, else
  TAKEOFF / LANDING in AUTO.TAKEOFF / AUTO.LAND, else IN_AIR.
"""

from dq_nmpc_ros.mavlink.commands import (
    ARM_FORCE_MAGIC, PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_TAKEOFF, PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD, PX4_MAIN_MODE_POSCTL,
)
from dq_nmpc_ros.mavlink.connection import mavlink2
from dq_nmpc_ros.mission.land_detector import LandDetector

_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
_UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
#: The AUTO sub modes px4_sim flies.
AUTO_SUB_MODES = (PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_LAND)


class Px4Commander:
    """px4_sim's command and arming rules; see the module docstring."""

    def init_commander(self):
        """Disarmed and landed; PX4's land detector with px4_sim's normalized thrust."""
        c = self.config
        self.land = LandDetector(c.land_detector, c.mpc_thr_min, c.mpc_thr_hover,
                                 c.mpc_manthr_min)
        self.have_taken_off = False
        self.auto_disarm_since_s = None
        self.disarms = {}  # reason -> count

    # -- commands ----------------------------------------------------------------------------

    def offboard_available(self, now):
        """PX4's offboardCheck: a (body-rate) setpoint within COM_OF_LOSS_T."""
        last = self.last_setpoint_s
        return last is not None and now - last < self.config.com_of_loss_t

    def execute(self, msg, now):
        """Carry out a COMMAND_LONG -> MAV_RESULT."""
        handler = {mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
                   mavlink2.MAV_CMD_DO_SET_MODE: self._set_mode,
                   mavlink2.MAV_CMD_NAV_TAKEOFF: self._nav_takeoff,
                   mavlink2.MAV_CMD_NAV_LAND: self._nav_land}.get(msg.command)
        return _UNSUPPORTED if handler is None else handler(msg, now)

    def _arm_disarm(self, msg, now):
        arm = int(round(msg.param1))
        if arm not in (0, 1):
            return _UNSUPPORTED
        forced = int(round(msg.param2)) == ARM_FORCE_MAGIC
        if not arm:
            return _ACCEPTED if self.disarm('external command', forced) else _REJECTED
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD and not self.offboard_available(now):
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, 'Arming denied: offboard signal lost')
            return _REJECTED
        if not self.armed:
            self.arm(now)
        return _ACCEPTED

    def _set_mode(self, msg, now):
        if not int(msg.param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _UNSUPPORTED
        mode, sub_mode = int(msg.param2), int(msg.param3)
        if mode == PX4_MAIN_MODE_OFFBOARD:
            if not self.offboard_available(now):
                self.statustext(mavlink2.MAV_SEVERITY_CRITICAL,
                                'Switching to Offboard is currently not available')
                return _REJECTED
            if self.main_mode != mode and self.rc_override_after_s is not None:
                self.rc_override_at_s = now + self.rc_override_after_s
                self.rc_override_after_s = None  # once
            self.main_mode, self.sub_mode = mode, 0
            return _ACCEPTED
        if mode == PX4_MAIN_MODE_POSCTL:
            self.enter_mode(mode)
            return _ACCEPTED
        if mode == PX4_MAIN_MODE_AUTO and sub_mode == PX4_AUTO_TAKEOFF:
            self._takeoff_to(float('nan'))
            return _ACCEPTED
        if mode == PX4_MAIN_MODE_AUTO and sub_mode in AUTO_SUB_MODES:
            self.enter_mode(mode, sub_mode)
            return _ACCEPTED
        return _UNSUPPORTED

    def _takeoff_to(self, altitude_amsl_m):
        """Navigator's takeoff: param7's altitude, else MIS_TAKEOFF_ALT above the vehicle."""
        height = self.estimate()[2]
        if altitude_amsl_m == altitude_amsl_m:  # finite: px4_sim's origin is at 0 m AMSL
            target = altitude_amsl_m
        else:
            target = height + self.config.mis_takeoff_alt
            self.statustext(mavlink2.MAV_SEVERITY_INFO, f'Using default takeoff altitude: '
                                                        f'{self.config.mis_takeoff_alt:.1f} m')
        if target < height:
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, 'Already higher than takeoff altitude')
        self.start_takeoff(target)

    def _nav_takeoff(self, msg, now):
        self._takeoff_to(float(msg.param7))
        return _ACCEPTED

    def _nav_land(self, msg, now):
        self.enter_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND)
        self.statustext(mavlink2.MAV_SEVERITY_INFO, 'Landing at current position')
        return _ACCEPTED

    # -- arming ------------------------------------------------------------------------------

    def arm(self, now):
        """Arm at ``now``; a vehicle held in the air is released in flight."""
        self.armed = True
        self.armed_at_s = now
        self.last_advance_s = now
        self.have_taken_off = False
        self.auto_disarm_since_s = None
        self.capture_hold()
        if self.held:  # as PX4 after an in-air restart: flying, not landed
            self.held = False
            self.land.reset(landed=False)
            self.takeoff_state = 'flight'
            # PX4's land detector would see this vehicle take off at once; without it
            # COM_DISARM_PRFLT asked for a disarm in the air 10 s on, at every loop.
            self.have_taken_off = True
        self.statustext(mavlink2.MAV_SEVERITY_INFO, 'Armed by external command')

    def disarm(self, reason, forced=False):
        """Disarm unless (not ``forced``) the vehicle is not landed -> True if disarmed."""
        if not self.armed:
            return True
        state = self.land.state
        if not forced and not (state.landed or state.maybe_landed):
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, 'Disarming denied: not landed')
            return False
        self.armed = False
        self.takeoff_state = 'disarmed'
        self.have_taken_off = False
        self.auto_disarm_since_s = None
        self.disarms[reason] = self.disarms.get(reason, 0) + 1
        self.statustext(mavlink2.MAV_SEVERITY_INFO, f'Disarmed by {reason}')
        return True

    def update_commander(self, now):
        """The land detector, takeoff / landing detection, auto-disarm, takeoff completion."""
        was_landed = self.land.state.landed
        estimate = self.estimate()
        state = self.land.update(now, estimate[3:6], estimate[10:13], self.thrust_normalized,
                                 self.armed, self.descent_commanded)
        if not self.armed:
            return
        if was_landed and not state.landed:
            self.have_taken_off = True
            self.statustext(mavlink2.MAV_SEVERITY_INFO, 'Takeoff detected')
        elif state.landed and not was_landed:
            self.statustext(mavlink2.MAV_SEVERITY_INFO, 'Landing detected')
        self.check_auto_disarm(now)
        self.check_takeoff_complete()

    def check_auto_disarm(self, now):
        """Commander::handleAutoDisarm's COM_DISARM_LAND and COM_DISARM_PRFLT hysteresis."""
        c = self.config
        if c.com_disarm_land > 0.0 and self.have_taken_off:
            delay, condition, reason = c.com_disarm_land, self.land.state.landed, 'landing'
        elif c.com_disarm_prflt > 0.0 and not self.have_taken_off:
            delay, condition, reason = c.com_disarm_prflt, True, 'auto preflight disarming'
        else:
            return
        if not condition:
            self.auto_disarm_since_s = None
            return
        if self.auto_disarm_since_s is None:
            self.auto_disarm_since_s = now
        if now - self.auto_disarm_since_s >= delay:
            self.disarm(reason)

    def landed_state(self):
        """MAV_LANDED_STATE as PX4's EXTENDED_SYS_STATE stream composes it."""
        if self.land.state.landed:
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.in_auto(PX4_AUTO_TAKEOFF):
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        if self.in_auto(PX4_AUTO_LAND):
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    # -- failsafes ---------------------------------------------------------------------------

    def check_offboard_loss(self, now):
        """COM_OF_LOSS_T: no setpoint for the timeout in OFFBOARD -> POSCTL hold."""
        if self.main_mode != PX4_MAIN_MODE_OFFBOARD or self.offboard_available(now):
            return
        self.enter_mode(PX4_MAIN_MODE_POSCTL)
        self.setpoint = None
        self.statustext(mavlink2.MAV_SEVERITY_WARNING,
                        'Failsafe: offboard control lost, Position mode')

    def check_rc_override(self, now):
        """The simulated RC mode switch: OFFBOARD -> POSCTL hold when its time comes."""
        if self.rc_override_at_s is None or now < self.rc_override_at_s:
            return
        self.rc_override_at_s = None
        if self.main_mode == PX4_MAIN_MODE_OFFBOARD:
            self.enter_mode(PX4_MAIN_MODE_POSCTL)
            self.statustext(mavlink2.MAV_SEVERITY_WARNING, 'RC override: Position mode')
