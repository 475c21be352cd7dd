"""Offline flights in an arena: what the vehicle and the NMPC's prediction did near its walls.

:func:`fly_in_arena` flies a controller built with the arena's soft position constraints
(``NmpcController(..., arena=...)``) and returns the closed loop's result with
:func:`arena_summary`'s dict:

- ``inside``: the true position never crossed a wall or the ceiling (``min_margin_m >= 0``);
- ``min_margin_m``: the smallest :meth:`~dq_nmpc_ros.mission.arena.Arena.wall_distance_m` of
  the true position over the flight (m; the margin is not subtracted);
- ``prediction_max_violation_m``: the largest distance (m) by which a predicted node position
  (nodes 1..N, every step with a prediction) lies beyond ``Arena.constraint_bounds()`` (the
  walls and ceiling less the margin), 0 if none did;
- ``max_multiplier``: the largest multiplier of an arena side in the solver's iterate over the
  flight (CasADi's sign, magnitude): an ``arena_slack_l1`` above it is an exact penalty.

:func:`interleaved_rti` measures what the arena costs: a closed loop without it is recorded,
then its steps are replayed through a controller with and one without the arena, one after
the other at each step, so that the machine's load falls on both alike.
"""

import numpy as np

from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.simulation.metrics import percentiles


def add_arena_argument(parser):
    """Add ``--arena FILE`` (a YAML file or a shipped arena's name; default none)."""
    parser.add_argument('--arena', metavar='FILE', default=None,
                        help='fly with this arena\'s soft position constraints (a YAML file, '
                             'e.g. config/arenas/paper.yaml, or a shipped name); default none')


def bounds_violation_m(positions, low, high):
    """Largest distance (m) by which ``positions`` (K, 3) lie beyond ``low``, ``high`` (3,).

    0 when every position is within them.
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    if not p.size:
        return 0.0
    return float(max(np.max(low - p), np.max(p - high), 0.0))


class PredictionMonitor:
    """An NmpcController that records how far its predictions go beyond the arena's bounds.

    Forwards everything to ``controller``; :meth:`step` asks for the prediction and keeps the
    largest violation of nodes 1..N (:attr:`max_violation_m`).
    """

    def __init__(self, controller, arena):
        self.controller = controller
        self.low, self.high = arena.constraint_bounds()
        self.max_violation_m = 0.0
        self.max_multiplier = 0.0

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def reset(self):
        """The controller's reset; the record starts again."""
        self.max_violation_m = self.max_multiplier = 0.0
        self.controller.reset()

    def step(self, x_ne, refs, time_s=None, predict=True):
        """The controller's step, its predicted positions checked against the bounds."""
        command = self.controller.step(x_ne, refs, time_s=time_s, predict=True)
        if command.predicted_states is not None:
            violation = bounds_violation_m(command.predicted_states[1:, 0:3], self.low, self.high)
            self.max_violation_m = max(self.max_violation_m, violation)
        solver = self.controller.solver
        if solver.lam_a is not None:
            sides = (solver.lam_a[solver._soft_rows], solver.lam_x[solver._soft_entries])
            self.max_multiplier = max(self.max_multiplier,
                                      *(float(np.abs(m).max(initial=0.0)) for m in sides))
        return command


def arena_summary(arena, positions, prediction_max_violation_m, max_multiplier=None):
    """``{inside, min_margin_m, prediction_max_violation_m, max_multiplier}`` of a flight.

    ``positions`` (K, 3) m, world ENU: the true positions.
    """
    margin = float(np.min(arena.wall_distance_m(positions))) if len(positions) else float('nan')
    return {'inside': bool(margin >= 0.0), 'min_margin_m': margin,
            'prediction_max_violation_m': float(prediction_max_violation_m),
            'max_multiplier': max_multiplier}


def fly_in_arena(config, source, plant_config, duration_s, control_rate_hz, arena_file):
    """:func:`~.common.fly` with ``arena_file``'s arena -> (ClosedLoopResult, summary dict).

    The summary (:func:`arena_summary`) also names the file and the constraint bounds.
    """
    arena = load_arena(arena_file)
    monitors = []

    def monitored(controller):
        monitors.append(PredictionMonitor(controller, arena))
        return monitors[-1]

    result = common.fly(config, source, plant_config, duration_s, control_rate_hz, arena=arena,
                        wrap=monitored)
    monitor = monitors[-1]
    low, high = arena.constraint_bounds()
    summary = arena_summary(arena, result.states[:, 0:3], monitor.max_violation_m,
                            monitor.max_multiplier)
    summary.update(file=str(arena_file), constraint_low_m=low.tolist(),
                   constraint_high_m=high.tolist())
    return result, summary


class _Recorder:
    """A controller that records the inputs of its steps (for :func:`interleaved_rti`)."""

    def __init__(self, controller):
        self.controller = controller
        self.steps = []

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def step(self, x_ne, refs, time_s=None, predict=True):
        """The controller's step; its inputs kept."""
        self.steps.append((np.array(x_ne, dtype=float), np.array(refs, dtype=float), time_s))
        return self.controller.step(x_ne, refs, time_s=time_s, predict=predict)


def interleaved_rti(config, source, plant_config, duration_s, control_rate_hz, arena_file,
                    after_s=0.0):
    """RTI step times with and without ``arena_file``'s arena on the same inputs.

    Flies ``source`` without the arena (recording each step's state, references, time), then
    replays those steps through two fresh controllers, the one without and the one with the
    arena, alternately. -> ``{'none': ..., 'arena': ...}``, each with ``step_ms`` percentiles
    of the pure RTI steps at ``t >= after_s``, ``rti_steps``, ``riccati_qps`` (of those) and
    ``hpipm_iterations`` (summed over them). Statuses are counted over every step.
    """
    from dq_nmpc_ros.controllers.nmpc import NmpcController
    recorders = []

    def recorded(controller):
        recorders.append(_Recorder(controller))
        return recorders[-1]

    common.fly(config, source, plant_config, duration_s, control_rate_hz, wrap=recorded)
    config = config.replace(disturbance__input_mode=plant_config.input_mode)
    controllers = {'none': NmpcController(config, common.vehicle()),
                   'arena': NmpcController(config, common.vehicle(),
                                           arena=load_arena(arena_file))}
    records = {key: {'ms': [], 'riccati': 0, 'hpipm': 0, 'statuses': []} for key in controllers}
    for x_ne, refs, time_s in recorders[-1].steps:
        for key, controller in controllers.items():
            stats = controller.step(x_ne, refs, time_s=time_s, predict=False).stats
            record = records[key]
            record['statuses'].append(stats.status)
            if stats.sqp_iterations == 1 and time_s is not None and time_s >= after_s:
                record['ms'].append(stats.step_ms)
                record['riccati'] += stats.riccati_qps
                record['hpipm'] += stats.qp_iterations
    return {key: {'step_ms': percentiles(np.asarray(r['ms'])), 'rti_steps': len(r['ms']),
                  'riccati_qps': r['riccati'], 'hpipm_iterations': r['hpipm'],
                  'statuses': common.status_counts(r['statuses'])}
            for key, r in records.items()}
