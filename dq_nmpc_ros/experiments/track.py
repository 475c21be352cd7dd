"""``track``: fly one controller along one trajectory in the offline simulator, print metrics.

The plant is the ideal model (see :func:`~.common.ideal_plant_config`), the
controller runs at ``--control-rate-hz`` in the chosen input mode, and the
metrics (:meth:`ClosedLoopResult.metrics`) are taken over ``t >= --after`` s:
position RMSE (m), orientation RMSE (rad), the summed step-to-step change of
the thrust (N) and body-rate (rad/s) commands, and the controller's step-time
percentiles (ms, wall clock on this machine). ``--arena FILE`` flies with the arena's soft
position constraints and adds ``arena`` (:mod:`~.arena_metrics`) to the result;
``--radius`` sets the circle's radius (e.g. one that leaves the arena). The result also names
the BLASFEO build HPIPM ran on and why (``blasfeo_build``, ``blasfeo_reason``).
"""

from dq_nmpc_ros.experiments import arena_metrics, common
from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.trajectories.sources import (
    PAPER_ROBUSTNESS_V_MAX_M_S, Circle, paper_trajectory,
)

NAME = 'track'
HELP = 'fly the offline simulator along a trajectory and print the tracking metrics'
TRAJECTORIES = ('hover', 'circle', 'lissajous', 'aggressive')


def add_arguments(parser):
    """Arguments of ``track``."""
    parser.add_argument('--controller', choices=common.CONTROLLERS, default='dq')
    parser.add_argument('--trajectory', choices=TRAJECTORIES, default='lissajous')
    parser.add_argument('--v-max', type=common.positive_float, default=None,
                        help='peak speed (m/s); default: the paper\'s for the trajectory '
                             '(4.68, aggressive 13.66); ignored for hover')
    parser.add_argument('--duration', type=common.positive_float, default=10.0,
                        help='flight time (s), default %(default)s')
    parser.add_argument('--input-mode', choices=common.INPUT_MODES, default='rates_thrust')
    parser.add_argument('--control-rate-hz', type=common.positive_float, default=100.0)
    parser.add_argument('--estimator', choices=common.ESTIMATOR_CHOICES, default='on',
                        help='the disturbance estimator (default %(default)s)')
    parser.add_argument('--after', type=float, default=common.METRICS_AFTER_S,
                        help='metrics over t >= AFTER s (default %(default)s)')
    parser.add_argument('--radius', type=common.positive_float, default=None,
                        help="circle radius (m); default the paper's 2.0")
    arena_metrics.add_arena_argument(parser)
    common.add_common_arguments(parser, jobs=False, plot=True)


def trajectory(args):
    """The paper trajectory of ``args`` (the circle with ``--radius``, if given)."""
    source = paper_trajectory(args.trajectory, v_max=args.v_max)
    if args.radius is not None:
        if args.trajectory != 'circle':
            raise ValueError(f'--radius applies to the circle only, not {args.trajectory!r}')
        source = Circle(radius_m=args.radius, speed_m_s=source.speed_m_s,
                        height_m=source.height_m, center=source.center,
                        ramp_s=source.phase.ramp_s)
    return source


def run(args):
    """Fly and return the metrics dict (issue 3's keys plus details)."""
    source = trajectory(args)
    v_max = peak_speed(source)
    config = common.controller_config(args.controller, estimator=args.estimator)
    plant = common.ideal_plant_config(args.input_mode, seed=args.seed)
    arena = None
    if args.arena is None:
        result = common.fly(config, common.CachedSource(source), plant, args.duration,
                            args.control_rate_hz)
    else:
        result, arena = arena_metrics.fly_in_arena(config, common.CachedSource(source), plant,
                                                   args.duration, args.control_rate_hz,
                                                   args.arena)
    metrics = result.metrics(after_s=args.after)
    flown = common.get_controller(config, None if args.arena is None else load_arena(args.arena))
    build, reason = common.blasfeo_build(flown.solver.qp)
    return {
        'controller': args.controller, 'trajectory': args.trajectory,
        'v_max': float(v_max) if v_max is not None else None,
        'input_mode': args.input_mode, 'duration_s': args.duration,
        'estimator': args.estimator, 'estimator_ms': metrics['estimator_ms'],
        'disturbance': _final_estimate(result),
        'control_rate_hz': args.control_rate_hz, 'metrics_after_s': args.after,
        'pos_rmse_m': metrics['pos_rmse_m'], 'ori_rmse_rad': metrics['ori_rmse_rad'],
        'du_rate': metrics['du_rate'], 'step_ms': metrics['step_ms'],
        'linearization_ms': metrics['linearization_ms'], 'qp_ms': metrics['qp_ms'],
        'final_pos_err_m': metrics['final_pos_err_m'],
        'final_ori_err_rad': metrics['final_ori_err_rad'],
        'converged': metrics['converged'], 'diverged': bool(result.diverged),
        'flown_s': float(result.time_s[-1]) if len(result.time_s) else 0.0,
        'statuses': common.status_counts(result.statuses),
        'radius_m': getattr(source, 'radius_m', None), 'arena': arena,
        'blasfeo_build': build, 'blasfeo_reason': reason,
        '_series': {'t': result.time_s, 'pos_err': result.position_errors,
                    'ori_err': result.orientation_errors},
    }


def _final_estimate(result):
    """The last disturbance estimate of a flight, as JSON-friendly lists (None if none)."""
    if result.disturbance is None or not len(result.disturbance):
        return None
    last = result.disturbance[-1]
    return {'force_n': last[0:3].tolist(), 'torque_n_m': last[3:6].tolist(),
            'drag_n_s_m': last[6:9].tolist(), 'thrust_error': float(last[9])}


def peak_speed(source):
    """Peak speed (m/s) of a paper trajectory: v_max of a Lissajous, the circle's speed, 0."""
    for name in ('v_max_m_s', 'speed_m_s'):
        if hasattr(source, name):
            return float(getattr(source, name))
    return 0.0


def table(result):
    """The metrics, beside the paper's Table 3 ideal row where it applies."""
    from dq_nmpc_ros.experiments.robustness import PAPER_TABLE3
    rows = [['this run', result['pos_rmse_m'], result['ori_rmse_rad'],
             ', '.join(f'{v:.2f}' for v in result['du_rate']), result['step_ms']['p50'],
             result['step_ms']['p99'], result['converged']]]
    paper = PAPER_TABLE3['ideal'][result['controller']]
    if (result['trajectory'] in ('circle', 'lissajous') and result['v_max'] is not None
            and abs(result['v_max'] - PAPER_ROBUSTNESS_V_MAX_M_S) < 0.05):
        rows.append(['paper Table 3 (ideal, circle+lissajous)', mean_pm(paper['pos']),
                     mean_pm(paper['ori']), ', '.join(str(v) for v in paper['du']), '-', '-',
                     '-'])
    title = (f'track: {common.LABELS[result["controller"]]} on {result["trajectory"]} '
             f'(v_max {result["v_max"]} m/s, {result["input_mode"]}, estimator '
             f'{result["estimator"]}, '
             f'{result["flown_s"]:.2f} s flown, metrics after {result["metrics_after_s"]} s; '
             f'du = summed |Δf| N, |Δω| rad/s; BLASFEO {result.get("blasfeo_build")}: '
             f'{result.get("blasfeo_reason")})')
    arena = result.get('arena')
    if arena:
        title += (f'; arena {arena["file"]}: inside {arena["inside"]}, min margin '
                  f'{arena["min_margin_m"]:.4f} m, prediction beyond the bounds by at most '
                  f'{arena["prediction_max_violation_m"]:.2e} m')
    return common.format_table(['', 'pos RMSE m', 'ori RMSE rad', 'du (f, ω)', 'step p50 ms',
                                'step p99 ms', 'converged'], rows, title)


def mean_pm(pair):
    """``'m ± s'`` of a (mean, std) pair."""
    return f'{pair[0]} ± {pair[1]}'


def plot(result, path):
    """Position and orientation error over time."""
    plt = common.pyplot()
    series = result['_series']
    figure, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    axes[0].plot(series['t'], series['pos_err'])
    axes[0].set_ylabel('‖p_d − p‖ (m)')
    axes[1].plot(series['t'], series['ori_err'])
    axes[1].set_ylabel('‖ln(r_d* ⊗ r)‖ (rad)')
    axes[1].set_xlabel('t (s)')
    axes[0].set_title(f'{common.LABELS[result["controller"]]}, {result["trajectory"]}')
    common.save_figure(figure, path)
