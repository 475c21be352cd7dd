"""``solve-time``: the controller's step time over K consecutive RTI steps in closed loop.

The controller flies ``--trajectory`` on the ideal plant (rates_thrust mode) at
``--control-rate-hz``: ``lissajous`` (default) is the paper's Lissajous at
4.68 m/s peak speed, where no bound is active; ``aggressive`` is ``paper_trajectory
('aggressive')``, the paper's 13.66 m/s Lissajous, whose thrust (43.6 N > 42 N) and body
rates (about 18 rad/s > 10) exceed the bounds, so HPIPM's interior point runs on most steps.
The first ``--warmup`` steps (the start-up SQP and the phase ramp) are flown but not timed;
the next ``--steps`` steps are. Only the controller's own step is timed (its
``SolveStats.step_ms``, ``linearization_ms`` and ``qp_ms``, wall clock), not
the plant or the reference. The disturbance estimator's update runs before the
solve and is timed separately (``estimator_us``, µs; issue 12: <= 20 µs at p50).
Timings on a loaded machine are inflated. The JSON also
holds how many pure RTI steps' QPs the Riccati recursion solved alone (``riccati_first_qps``,
``hpipm_riccati_first``: no inequality active), HPIPM's iterations per step on the others
(``hpipm_iterations``: p50, p99, max; NaN and 0 when there are none), the QP time per
interior-point iteration on those steps (``hpipm_us_per_iteration``: p50, p99 of ``qp_ms``
over the step's HPIPM iterations, µs; it includes the failed Riccati attempt and the
binding's set-up) and the BLASFEO build HPIPM ran on (``--hpipm-build`` chooses it; ``auto``
takes the fast build when the CPU and the install allow, see
:mod:`dq_nmpc_ros.controllers.hpipm_build`).
``--arena FILE`` flies with that arena's soft position constraints (the Lissajous stays inside
them: what the rows cost when inactive) and adds ``arena`` (:mod:`~.arena_metrics`) to the
JSON; with ``--compare-arena`` also ``interleaved`` (:func:`~.arena_metrics.interleaved_rti`:
the same steps through the controllers with and without it, alternately, timed over the
timed steps).
"""

import numpy as np

from dq_nmpc_ros.controllers.config import HPIPM_BUILDS
from dq_nmpc_ros.experiments import arena_metrics, common
from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.simulation.metrics import percentiles
from dq_nmpc_ros.trajectories.sources import PAPER_ROBUSTNESS_V_MAX_M_S, paper_trajectory

NAME = 'solve-time'
HELP = 'time K consecutive RTI steps in closed loop on the Lissajous (4.68 or 13.66 m/s)'
#: Issue 14's target for both controllers at N = 20 with HPIPM (ms).
TARGET_P50_MS = 0.25
TARGET_P99_MS = 0.40
#: --trajectory -> (paper_trajectory name, peak speed m/s or None: its default).
TRAJECTORIES = {'lissajous': ('lissajous', PAPER_ROBUSTNESS_V_MAX_M_S),
                'aggressive': ('aggressive', None)}


def add_arguments(parser):
    """Arguments of ``solve-time``."""
    parser.add_argument('--controller', choices=common.CONTROLLERS, default='dq')
    parser.add_argument('--trajectory', choices=tuple(TRAJECTORIES), default='lissajous',
                        help='lissajous: 4.68 m/s, no bound active; aggressive: 13.66 m/s, '
                             'thrust and rate bounds active (default %(default)s)')
    parser.add_argument('--horizon-steps', type=common.positive_int, default=20)
    parser.add_argument('--qp-solver', choices=('hpipm', 'daqp'), default='hpipm')
    parser.add_argument('--hpipm-build', choices=HPIPM_BUILDS, default='auto',
                        help='BLASFEO/HPIPM build of the direct binding (default %(default)s)')
    parser.add_argument('--no-riccati-first', action='store_true',
                        help='every QP to HPIPM (hpipm_riccati_first false), for comparison')
    parser.add_argument('--steps', type=common.positive_int, default=1000,
                        help='timed steps (default %(default)s)')
    parser.add_argument('--warmup', type=int, default=200,
                        help='untimed steps before (default %(default)s)')
    parser.add_argument('--control-rate-hz', type=common.positive_float, default=100.0)
    arena_metrics.add_arena_argument(parser)
    parser.add_argument('--compare-arena', action='store_true',
                        help='with --arena: also time the same steps with and without it, '
                             'interleaved')
    common.add_common_arguments(parser, jobs=False, plot=False)


def run(args):
    """Fly warm-up + K steps and return the timing percentiles (ms)."""
    if args.warmup < 0:
        raise ValueError(f'--warmup must be >= 0, got {args.warmup}')
    config = common.controller_config(args.controller, horizon_steps=args.horizon_steps,
                                      qp_solver=args.qp_solver, hpipm_build=args.hpipm_build,
                                      hpipm_riccati_first=not args.no_riccati_first)
    if args.compare_arena and args.arena is None:
        raise ValueError('--compare-arena needs --arena FILE')
    name, v_max = TRAJECTORIES[args.trajectory]
    trajectory = paper_trajectory(name, v_max=v_max)
    source = common.CachedSource(trajectory)
    total = args.warmup + args.steps
    plant = common.ideal_plant_config('rates_thrust', seed=args.seed)
    arena = None
    if args.arena is None:
        result = common.fly(config, source, plant, total / args.control_rate_hz,
                            args.control_rate_hz)
    else:
        result, arena = arena_metrics.fly_in_arena(config, source, plant,
                                                   total / args.control_rate_hz,
                                                   args.control_rate_hz, args.arena)
    timed = slice(args.warmup, None)
    step_ms = np.asarray(result.step_ms)[timed]
    iterations = np.asarray(result.sqp_iterations)[timed]
    statuses = result.statuses[timed]
    rti = iterations == 1
    by_riccati = np.asarray(result.riccati_qps)[timed][rti] > 0
    # HPIPM's iterations on the RTI QPs it solved (the others took the Riccati recursion alone)
    qp_iterations = np.asarray(result.qp_iterations)[timed][rti][~by_riccati]
    hpipm_qp_ms = np.asarray(result.qp_ms)[timed][rti][~by_riccati]
    ran = qp_iterations > 0
    us_per_iteration = 1e3 * hpipm_qp_ms[ran] / qp_iterations[ran]
    flown = common.get_controller(config, None if args.arena is None else load_arena(args.arena))
    build, reason = common.blasfeo_build(flown.solver.qp)
    interleaved = None
    if args.compare_arena:
        interleaved = arena_metrics.interleaved_rti(
            config, source, plant, total / args.control_rate_hz, args.control_rate_hz,
            args.arena, after_s=args.warmup / args.control_rate_hz)
    return {
        'controller': args.controller, 'trajectory': args.trajectory,
        'v_max_m_s': float(trajectory.v_max_m_s),
        'horizon_steps': args.horizon_steps,
        'qp_solver': args.qp_solver, 'riccati_first': not args.no_riccati_first,
        'steps': int(step_ms.size), 'requested_steps': args.steps,
        'warmup_steps': args.warmup, 'control_rate_hz': args.control_rate_hz,
        'step_ms': percentiles(step_ms),
        'linearization_ms': percentiles(np.asarray(result.linearization_ms)[timed]),
        'qp_ms': percentiles(np.asarray(result.qp_ms)[timed]),
        # The disturbance estimator's update (+ writing the OCP's parameters), outside step_ms.
        'estimator_us': {k: v * 1e3 for k, v in
                         percentiles(np.asarray(result.estimator_ms)[timed]).items()},
        'rti_steps': int(np.sum(rti)),
        'riccati_first_qps': int(np.sum(by_riccati)),
        'hpipm_iterations': _iteration_percentiles(qp_iterations, int(np.sum(by_riccati))),
        'hpipm_us_per_iteration': {key: value for key, value in
                                   _nan_percentiles(us_per_iteration).items()
                                   if key in ('p50', 'p99')},
        # None for DAQP (no BLASFEO); the reason says which HPIPM build and why.
        'blasfeo_build': build, 'blasfeo_reason': reason,
        'statuses': common.status_counts(statuses), 'diverged': bool(result.diverged),
        'pos_rmse_m': result.metrics(after_s=args.warmup / args.control_rate_hz)['pos_rmse_m'],
        'cpu': common.cpu_model(), 'arena': arena,
        'interleaved': interleaved,
    }


def _nan_percentiles(values):
    """:func:`percentiles` of ``values``, NaN for each when there are none."""
    if values.size:
        return percentiles(values)
    return dict.fromkeys(percentiles(np.zeros(1)), float('nan'))


def _iteration_percentiles(iterations, riccati_qps):
    """HPIPM's iterations per QP it solved (p50, p99, max) and how many QPs it solved.

    ``riccati_qps``: the QPs the Riccati recursion solved alone, reported beside them.
    """
    spread = _nan_percentiles(iterations.astype(float))
    return {'p50': spread['p50'], 'p99': spread['p99'],
            'max': int(iterations.max()) if iterations.size else 0,
            'hpipm_qps': int(iterations.size), 'riccati_first_qps': riccati_qps}


def qp_paths(result):
    """How the run's RTI QPs were solved, in words (HPIPM: Riccati alone or interior point)."""
    if result['qp_solver'] != 'hpipm':
        return f'{result["qp_solver"]} on every QP'
    alone, total = result.get('riccati_first_qps', 0), result['rti_steps']
    iterations = result['hpipm_iterations']
    text = f'{alone} of {total} QPs solved by the Riccati recursion alone (no inequality active)'
    if alone < total:
        text += (f', HPIPM iterations on the others p50 {iterations["p50"]:g} max '
                 f'{iterations["max"]}')
        per = result.get('hpipm_us_per_iteration')
        if per:
            text += f', {per["p50"]:.1f} µs per iteration (p50; p99 {per["p99"]:.1f})'
    return text


def table(result):
    """Percentiles; the issue's target beside DQ-NMPC at N = 20 with HPIPM."""
    s, lin, qp = result['step_ms'], result['linearization_ms'], result['qp_ms']
    rows = [['step', s['p50'], s['p90'], s['p99'], s['max']],
            ['linearization', lin['p50'], lin['p90'], lin['p99'], lin['max']],
            ['qp', qp['p50'], qp['p90'], qp['p99'], qp['max']]]
    est = result.get('estimator_us')
    if est:
        rows.append(['estimator (µs)', est['p50'], est['p90'], est['p99'], est['max']])
    for key, record in (result.get('interleaved') or {}).items():
        s = record['step_ms']
        label = 'step (interleaved, arena)' if key == 'arena' else 'step (interleaved, none)'
        rows.append([label, s['p50'], s['p90'], s['p99'], s['max']])
    if result['horizon_steps'] == 20 and result['qp_solver'] == 'hpipm':
        rows.append(['target (issue 14)', TARGET_P50_MS, '-', TARGET_P99_MS, '-'])
    trajectory = result.get('trajectory', 'lissajous')
    title = (f'solve-time: {common.LABELS[result["controller"]]} on the '
             f'{"aggressive " if trajectory == "aggressive" else ""}Lissajous '
             f'({result.get("v_max_m_s", PAPER_ROBUSTNESS_V_MAX_M_S)} m/s), '
             f'N={result["horizon_steps"]}, '
             f'{result["qp_solver"]}, {result["steps"]} timed steps ({result["rti_steps"]} '
             f'pure RTI; {qp_paths(result)}), statuses {result["statuses"]}, '
             f'BLASFEO {result["blasfeo_build"]} ({result["blasfeo_reason"]}), cpu '
             f'{result["cpu"]} (ms, wall clock)'
             + (f', arena {result["arena"]["file"]}' if result.get('arena') else ''))
    return common.format_table(['', 'p50', 'p90', 'p99', 'max'], rows, title)
