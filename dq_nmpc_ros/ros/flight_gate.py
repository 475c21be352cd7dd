"""What the controller does in each flight phase: idle, track, or hold because the manager is lost.

Pure Python (no rclpy), so the rules are testable without ROS; the controller node feeds it
``flight/state`` messages and asks it at each control step (docs/flight.md, "The controller's
side"):

- without a flight manager (``wait=False``): always :data:`TRACK`, never frozen;
- before any valid ``flight/state`` and in the phases of
  :data:`~dq_nmpc_ros.mission.phases.IDLE_PHASES`: :data:`IDLE` (the idle stream); the
  odometry height of each idle step is where the vehicle rests;
- in a flying phase: :data:`TRACK`, with the disturbance estimate frozen until the vehicle
  is more than ``airborne_height_m`` above where it rested (no rest height, e.g. the first
  phase a controller sees is a flying one: airborne at once);
- in a flying phase with no valid ``flight/state`` for ``timeout_s``: :data:`LOST` until
  the next valid one (idle phases need no heartbeat);
- a ``flight/state`` that names no phase is refused: the last valid phase stays, and it
  does not count as a heartbeat.

Times are monotonic seconds (the caller's clock).
"""

import math

from dq_nmpc_ros.mission.phases import FLYING_PHASES, PHASES

IDLE = 'idle'
TRACK = 'track'
LOST = 'lost'


class FlightGate:
    """The controller's flight mode (see the module docstring).

    ``wait``: the controller waits for a flight manager; ``timeout_s`` (s, > 0): heartbeat
    timeout while flying; ``airborne_height_m`` (m, >= 0). Attributes: ``phase`` (a phase
    name, None before the first valid one), ``lost`` (bool), ``losses`` (count),
    ``airborne`` (False from an idle step until the vehicle climbs clear), ``rest_z_m``
    (m or None), ``last_state_s`` (time of the last valid ``flight/state`` or None).
    """

    def __init__(self, wait, timeout_s, airborne_height_m):
        self.wait = bool(wait)
        self.set_limits(timeout_s, airborne_height_m)
        self.phase = None
        self.last_state_s = None
        self.lost = False
        self.losses = 0
        self.airborne = True
        self.rest_z_m = None

    def set_limits(self, timeout_s, airborne_height_m):
        """Take a new heartbeat timeout (s) and airborne height (m) (live parameters)."""
        self.timeout_s = float(timeout_s)
        self.airborne_height_m = float(airborne_height_m)

    def on_state(self, text, now_s):
        """A ``flight/state`` message ``text`` at ``now_s``.

        Returns ``(previous phase, was lost)``; ValueError naming the phases if ``text`` is
        none of them (nothing changes).
        """
        if text not in PHASES:
            raise ValueError(f'flight/state {text!r} is not a phase; phases: {list(PHASES)}')
        previous, was_lost = self.phase, self.lost
        self.phase = text
        self.last_state_s = now_s
        self.lost = False
        return previous, was_lost

    def state_age_s(self, now_s):
        """Seconds since the last valid ``flight/state`` (inf if none)."""
        return math.inf if self.last_state_s is None else now_s - self.last_state_s

    def manager_seen(self, now_s):
        """A valid ``flight/state`` arrived within ``timeout_s``."""
        return self.state_age_s(now_s) <= self.timeout_s

    @property
    def flying(self):
        """The manager mode's phase is one in the air."""
        return self.wait and self.phase in FLYING_PHASES

    def mode(self, z_m, now_s):
        """The mode of a control step at height ``z_m`` (m, odometry) and time ``now_s``.

        Returns ``(mode, events)``: mode :data:`IDLE`, :data:`TRACK` or :data:`LOST`;
        events a tuple of ``'airborne'`` (the vehicle climbed clear at this step) and
        ``'lost'`` (the manager was lost at this step), usually empty.
        """
        if not self.wait:
            return TRACK, ()
        if not self.flying:
            self.rest_z_m = z_m
            self.airborne = False
            return IDLE, ()
        events = ()
        if not self.airborne and (self.rest_z_m is None
                                  or z_m > self.rest_z_m + self.airborne_height_m):
            self.airborne = True
            events += ('airborne',)
        if not self.lost and self.state_age_s(now_s) > self.timeout_s:
            self.lost = True
            self.losses += 1
            events += ('lost',)
        return (LOST if self.lost else TRACK), events

    @property
    def estimator_frozen(self):
        """The disturbance estimate is held: idle, or flying but not yet airborne."""
        return self.wait and not (self.flying and self.airborne)
