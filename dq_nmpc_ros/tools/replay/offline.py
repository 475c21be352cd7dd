"""Replay a bag offline and summarize it: :func:`replay_bag` -> :class:`ReplayResult`.

The summary (``ReplayResult.summary``, the JSON of ``bag replay --json``) holds:
``bag``, ``mode`` (``offline``/``live``), ``exact`` (bool) and ``approximations`` (why
not), ``controller``, ``params`` (where they came from), ``odometry_topic``,
``odometry_messages``, ``odometry_rate_hz``, ``steps_replayed``, ``idle_steps``,
``commands_recorded``, ``tolerance``, the differences to the recorded commands
(:func:`~.compare.differences`: ``commands_compared``, ``thrust_rms_diff_n``,
``thrust_max_diff_n``, ``rates_rms_diff_rad_s``, ``rates_max_diff_per_axis_rad_s``,
``rates_max_diff_rad_s``, ``first_divergence_stamp_s``, ``first_divergence``),
``statuses`` (:func:`~.compare.status_comparison`), ``skipped_odometry`` ({count,
stamps_s}: valid odometry between the first and the last solved one that the live run did
not solve), ``missing`` ({what: count}), ``solve_ms`` {p50, p99, max, samples} (the
replay's NMPC steps), ``recorded_solve_ms`` (the live run's, from ``controller/step``; None
without), ``budget_ms`` (one odometry period), ``over_budget`` (replayed steps slower than
it), ``wall_s`` (the replay, solver build excluded), ``total_s`` (reading the bag, building
the solver and the replay), ``bag_duration_s``, ``cpu_model``.
"""

import dataclasses
import math
import time

import numpy as np

from dq_nmpc_ros.experiments.common import cpu_model
from dq_nmpc_ros.tools.replay.bag_inputs import (
    REFERENCE_TOPIC, FlightBag, ReplayError, StampIndex, missing_topic_error,
)
from dq_nmpc_ros.tools.replay import DEFAULT_TOLERANCE
from dq_nmpc_ros.tools.replay.compare import differences, status_comparison
from dq_nmpc_ros.tools.replay.engine import ReplayController
from dq_nmpc_ros.tools.replay.params import controller_parameters
from dq_nmpc_ros.tools.replay.schedule import plan_steps
from dq_nmpc_ros.vehicles import load_vehicle


@dataclasses.dataclass
class ReplayResult:
    """A replay's outcome.

    ``summary`` (dict, see the module docstring), ``commands`` (replayed, list of
    engine.Command), ``bag`` (the loaded FlightBag), ``schedule``, ``config``
    (ControllerNodeConfig), ``vehicle``.
    """

    summary: dict
    commands: list
    bag: object
    schedule: object
    config: object
    vehicle: object


def percentiles(values_ms):
    """``{p50, p99, max, samples}`` of the finite values (ms), None-valued when empty."""
    values = np.asarray([v for v in values_ms if v is not None and math.isfinite(v)])
    if not values.size:
        return {'p50': None, 'p99': None, 'max': None, 'samples': 0}
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max()), 'samples': int(values.size)}


@dataclasses.dataclass
class _Stamp:
    stamp_s: float


def skipped_odometry(bag, solved_stamps):
    """Valid odometry stamps (s) between the first and last solved that were not solved."""
    if not solved_stamps:
        return []
    solved = StampIndex([_Stamp(s) for s in solved_stamps])
    first, last = min(solved_stamps), max(solved_stamps)
    return [o.stamp_s for o in bag.odometry if o.state is not None
            and first <= o.stamp_s <= last and solved.find(o.stamp_s) is None]


def load_flight(bag_dir, params=None, controller=None, namespace='', odom_topic=None):
    """A bag read with the flight's parameters (:mod:`.params`).

    Returns ``(FlightBag, ControllerNodeConfig, VehicleConfig, provenance)``.
    """
    config, provenance = controller_parameters(bag_dir, params, controller)
    if config.use_mocap_pose:
        raise ReplayError('the flight ran with use_mocap_pose: its states came from the mocap '
                          'filter over every mocap/pose message, which the replay does not '
                          'reproduce (it reads odometry)')
    vehicle = load_vehicle(config.vehicle)
    bag = FlightBag(bag_dir, namespace, odom_topic)
    bag.load(config, vehicle)
    return bag, config, vehicle, provenance


def base_summary(bag, config, provenance, tolerance, mode):
    """The summary's keys that do not depend on the replayed commands."""
    rate = bag.odometry_rate_hz()
    return {
        'bag': str(bag.path), 'mode': mode, 'controller': config.nmpc.controller_type,
        'params': provenance, 'odometry_topic': bag.odometry_topic,
        'odometry_messages': len(bag.odometry), 'odometry_rate_hz': rate,
        'bag_duration_s': bag.info['duration_s'], 'commands_recorded': len(bag.setpoints),
        'tolerance': tolerance,
        'budget_ms': 1e3 / rate if math.isfinite(rate) else None,
        'recorded_solve_ms': percentiles([r.solve_ms for _, r in bag.steps
                                          if r.reference_kind != 'idle'])
        if bag.steps else None,
        'cpu_model': cpu_model(),
    }


def summarize(summary, commands, bag, solved_stamps):
    """Add the command comparison, statuses, skipped odometry and solve times to ``summary``."""
    summary.update(differences(commands, bag.setpoints, summary['tolerance']))
    summary['statuses'] = status_comparison(commands, [r for _, r in bag.steps])
    skipped = skipped_odometry(bag, solved_stamps)
    summary['skipped_odometry'] = {'count': len(skipped), 'stamps_s': skipped}
    solve = [c.solve_ms for c in commands if c.kind != 'idle']
    summary['solve_ms'] = percentiles(solve)
    budget = summary['budget_ms']
    summary['over_budget'] = None if budget is None else int(sum(
        1 for v in solve if math.isfinite(v) and v > budget))
    summary['steps_replayed'] = len(commands)
    summary['idle_steps'] = sum(1 for c in commands if c.kind == 'idle')
    return summary


def replay_bag(bag_dir, params=None, controller=None, namespace='', odom_topic=None,
               tolerance=DEFAULT_TOLERANCE):
    """Replay ``bag_dir`` offline (see the package docstring); returns a ReplayResult.

    ``params``: a ROS 2 parameter file overriding the flight's (``params.yaml`` beside the
    bag); ``controller``: ``'dq'`` or ``'baseline'`` instead of the flown one. Raises
    ReplayError for a missing topic, BagError for a path that is not a bag, ValueError for
    bad parameters.
    """
    began = time.perf_counter()
    bag, config, vehicle, provenance = load_flight(bag_dir, params, controller, namespace,
                                                   odom_topic)
    replay = ReplayController(config, vehicle)
    schedule = plan_steps(bag, config, replay.controller)
    kinds = {s.kind for s in schedule.steps}
    if not bag.has(REFERENCE_TOPIC) and ('trajectory' in kinds or not bag.steps):
        raise missing_topic_error(bag.path, bag.name(REFERENCE_TOPIC),
                                  'the reference the controller tracked', bag.topics)
    started = time.perf_counter()
    commands = replay.run(schedule.steps)
    wall_s = time.perf_counter() - started
    approximations = list(schedule.approximations)
    if replay.cannot_freeze:
        approximations.append(f'{replay.cannot_freeze} steps froze the disturbance estimate '
                              'live; this build\'s NmpcController.step cannot freeze it')
    summary = base_summary(bag, config, provenance, tolerance, 'offline')
    summary.update(exact=schedule.exact and not replay.cannot_freeze,
                   approximations=approximations,
                   missing={what: len(stamps) for what, stamps in schedule.missing.items()},
                   wall_s=wall_s, total_s=time.perf_counter() - began)
    summarize(summary, commands, bag, schedule.solved_stamps)
    return ReplayResult(summary, commands, bag, schedule, config, vehicle)


def replayable_setpoints(result):
    """The bag's recorded setpoints whose odometry the bag holds (the others cannot replay)."""
    missing = StampIndex([_Stamp(s) for s in result.schedule.missing.get(
        'odometry of a recorded setpoint', [])]) if result.schedule is not None else None
    return [s for s in result.bag.setpoints
            if missing is None or missing.find(s.stamp_s) is None]
