"""Which odometry the live controller solved, in which phase, with which reference.

:func:`plan_steps` turns a loaded :class:`~.bag_inputs.FlightBag` into :class:`Step` s in
solve order.

**Exact** (the bag has ``controller/step``): one step per record. The record names the
odometry (its stamp), the reference in force (kind and stamp: a window by its header
stamp, the newest such window recorded before the record; a hold or goal by the stamp of
the odometry it was planned from, a goal's pose the newest ``reference/pose`` recorded
before the record), the phase and the flags (warm start reset before the step, estimator
frozen). Idle records are the idle stream: no solve.

**Approximate** (no ``controller/step``, e.g. bags recorded before the controller published
it); the reasons go into :attr:`Schedule.approximations`:

- the steps are the odometry messages whose stamps the recorded ``cmd/rates_thrust``
  carry (all valid odometry when the bag has no setpoints);
- the reference in force is the newest valid window recorded before the previous setpoint
  (the node reads a window after the next setpoint it publishes), or before the odometry
  without setpoints; goals likewise, planned from the newest odometry before them; until
  the first one, a hold at the first solved odometry;
- with ``flight/state``: idle in the phases on the floor and before the first state
  (:data:`~dq_nmpc_ros.mission.phases.IDLE_PHASES`), a hold re-planned where the NMPC
  starts after idling; the estimator's freeze until airborne is not reproduced;
- the warm start is reset when no odometry or setpoint was recorded for longer than both
  ``odom_timeout_s`` and ``warm_start_reset_gap_s`` (the node measures the gap on its wall
  clock, the replay on stamps).
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.mission.phases import IDLE_PHASES
from dq_nmpc_ros.controllers.ocp import ReferenceWindow
from dq_nmpc_ros.ros.step_inputs import hold_references
from dq_nmpc_ros.ros.step_record import FLAG_ESTIMATOR_FROZEN, FLAG_WARM_START_RESET
from dq_nmpc_ros.trajectories.goal import plan_goal
from dq_nmpc_ros.tools.replay import STAMP_MATCH_S


@dataclasses.dataclass
class Step:
    """One control step.

    ``odometry`` (bag_inputs.Odometry), ``kind`` (``idle``, ``hold``, ``trajectory``,
    ``goal``), ``reference`` ((N+1, 17) rows for a hold, a ReferenceWindow otherwise, None
    idle), ``phase`` (str or None), ``reset`` (warm start reset before it), ``frozen``
    (estimator not updated), ``record`` (its StepRecord, or None).
    """

    odometry: object
    kind: str
    reference: object
    phase: str = None
    reset: bool = False
    frozen: bool = False
    record: object = None


@dataclasses.dataclass
class Schedule:
    """What to replay.

    ``steps`` (list of :class:`Step`), ``exact`` (bool), ``approximations`` (reasons),
    ``missing`` ({what: [stamps s]}: records or setpoints that could not be replayed),
    ``solved_stamps`` (stamps the live run solved, s).
    """

    steps: list
    exact: bool
    approximations: list
    missing: dict
    solved_stamps: list


def _latest_before(items, bag_ns):
    """Index of the last of ``items`` (``(bag_ns, ...)`` in bag order) before ``bag_ns``."""
    keys = [item[0] for item in items]
    return int(np.searchsorted(keys, bag_ns, side='left')) - 1


class _Planner:
    def __init__(self, bag, node_config, controller):
        self.bag, self.config = bag, node_config
        self.vehicle, self.count = bag.vehicle, controller.N + 1
        self.horizon_s = float(controller.stage_times_s[-1])
        self.missing = {}
        self._holds, self._goals = {}, {}

    def note(self, what, stamp_s):
        self.missing.setdefault(what, []).append(float(stamp_s))

    def hold(self, odometry):
        if odometry.stamp_s not in self._holds:
            self._holds[odometry.stamp_s] = hold_references(odometry.state, self.vehicle,
                                                            self.count)
        return self._holds[odometry.stamp_s]

    def goal(self, goal_index, start):
        key = (goal_index, start.stamp_s)
        if key not in self._goals:
            _, position, rotation = self.bag.goals[goal_index]
            samples, _ = plan_goal(start.state, start.stamp_s, position, rotation, self.vehicle,
                                   self.config.goal_speed_m_s, self.config.goal_min_duration_s,
                                   hold_s=self.horizon_s)
            self._goals[key] = ReferenceWindow(samples)
        return self._goals[key]

    def window(self, stamp_s, bag_ns):
        """The newest valid window stamped ``stamp_s`` recorded before ``bag_ns``, or None."""
        found = [w for w in self.bag.windows if w[2] is not None
                 and abs(w[1] - stamp_s) <= STAMP_MATCH_S]
        before = [w for w in found if w[0] <= bag_ns]
        chosen = (before or found or [None])[-1]
        return None if chosen is None else chosen[2]

    # --- exact --------------------------------------------------------------------------
    def exact(self):
        index, steps = self.bag.odometry_index, []
        for bag_ns, record in self.bag.steps:
            odometry = index.find(record.odom_stamp_s)
            if odometry is None or odometry.state is None:
                self.note('odometry of a step record', record.odom_stamp_s)
                continue
            kind, reference = record.reference_kind, None
            if kind == 'trajectory':
                reference = self.window(record.reference_stamp_s, bag_ns)
            elif kind in ('hold', 'goal'):
                start = index.find(record.reference_stamp_s)
                if start is not None and start.state is not None:
                    if kind == 'hold':
                        reference = self.hold(start)
                    else:
                        goal = _latest_before(self.bag.goals, bag_ns)
                        reference = self.goal(goal, start) if goal >= 0 else None
            if kind != 'idle' and reference is None:
                self.note(f'{kind} reference of a step record', record.odom_stamp_s)
                continue
            steps.append(Step(odometry, kind, reference, record.phase,
                              bool(record.flags & FLAG_WARM_START_RESET),
                              bool(record.flags & FLAG_ESTIMATOR_FROZEN), record))
        return steps

    # --- approximate --------------------------------------------------------------------
    def solved(self):
        """``[(odometry, bag_ns of the previous setpoint or None)]`` the live run solved."""
        bag, index = self.bag, self.bag.odometry_index
        if not bag.setpoints:
            valid = [o for o in bag.odometry if o.state is not None]
            return [(o, None) for o in valid]
        solved, previous = [], None
        for setpoint in sorted(bag.setpoints, key=lambda s: s.bag_ns):
            odometry = index.find(setpoint.stamp_s)
            if odometry is None or odometry.state is None:
                self.note('odometry of a recorded setpoint', setpoint.stamp_s)
            else:
                solved.append((odometry, previous))
            previous = setpoint.bag_ns
        return solved

    def references(self):
        """Windows and goals in bag order: ``[(bag_ns, kind, payload)]``."""
        events = [(w[0], 'trajectory', w[2]) for w in self.bag.windows if w[2] is not None]
        events += [(g[0], 'goal', k) for k, g in enumerate(self.bag.goals)]
        return sorted(events, key=lambda e: e[0])

    def approximate(self):
        bag, cfg = self.bag, self.config
        events = self.references()
        valid = [o for o in bag.odometry if o.state is not None]
        valid_bag_ns = [o.bag_ns for o in valid]
        recorded = np.sort([o.stamp_s for o in bag.odometry]
                           + [s.stamp_s for s in bag.setpoints])
        gap_limit = max(cfg.odom_timeout_s, cfg.warm_start_reset_gap_s)
        steps, hold, was_idle = [], None, True
        for odometry, previous_setpoint in self.solved():
            before = odometry.bag_ns if previous_setpoint is None else previous_setpoint
            phase = None
            if bag.phases:
                k = _latest_before(bag.phases, odometry.bag_ns + 1)
                phase = bag.phases[k][1] if k >= 0 else None
                if phase is None or phase in IDLE_PHASES:
                    steps.append(Step(odometry, 'idle', None, phase, True, True))
                    was_idle, hold = True, None
                    continue
            k = int(np.searchsorted(recorded, odometry.stamp_s - STAMP_MATCH_S)) - 1
            gap = odometry.stamp_s - recorded[k] if k >= 0 else 0.0
            reset = was_idle or gap > gap_limit
            event = _latest_before(events, before)
            if event < 0:
                if hold is None or was_idle:
                    hold = self.hold(odometry)
                kind, reference = 'hold', hold
            elif events[event][1] == 'trajectory':
                kind, reference = 'trajectory', events[event][2]
            else:
                goal_ns = bag.goals[events[event][2]][0]
                start = valid[max(0, int(np.searchsorted(valid_bag_ns, goal_ns,
                                                         side='right')) - 1)]
                kind, reference = 'goal', self.goal(events[event][2], start)
            steps.append(Step(odometry, kind, reference, phase, reset, False))
            was_idle = False
        return steps


def plan_steps(bag, node_config, controller):
    """The :class:`Schedule` of a loaded FlightBag for ``controller`` (NmpcController)."""
    planner = _Planner(bag, node_config, controller)
    approximations = []
    if bag.steps:
        steps, solved = planner.exact(), [r.odom_stamp_s for _, r in bag.steps]
        if bag.invalid_steps:
            approximations.append(f'{bag.invalid_steps} controller/step records could not be '
                                  f'decoded and were left out')
    else:
        steps = planner.approximate()
        solved = [s.stamp_s for s in bag.setpoints]
        approximations.append(
            'no controller/step in the bag: the solved odometry is taken from the recorded '
            'setpoints\' stamps' if bag.setpoints else
            'no controller/step and no recorded setpoints: every valid odometry is solved')
        approximations.append('the reference in force is the newest window recorded before '
                              'the previous setpoint (or before the odometry)')
        if bag.setpoints:
            approximations.append('odometry without a recorded setpoint counts as skipped (the '
                                  'live run skipped it, or the recorder lost its setpoint)')
        if bag.phases and node_config.nmpc.disturbance.enabled:
            approximations.append('the disturbance estimator\'s freeze until airborne is not '
                                  'reproduced')
    if planner.missing:
        approximations.append('not replayed: ' + '; '.join(
            f'{len(stamps)} x {what} missing from the bag (first at {stamps[0]:.6f} s)'
            for what, stamps in planner.missing.items()))
    return Schedule(steps, bool(bag.steps) and not approximations, approximations,
                    planner.missing, solved)
