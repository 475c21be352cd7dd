"""``aggressive``: the Lissajous reaching 13.66 m/s and 4.2 g in an 11 x 4.5 x 3.65 m box.

Both controllers fly ``paper_trajectory('aggressive')`` (4 s start ramp, then
full speed) on the ideal plant, SQP-RTI with HPIPM at 100 Hz, in the paper's
``rates_thrust`` mode by default. Its flatness thrust peaks at 43.6 N (the
bound is 42 N) and its body rates at about 18 rad/s (the rate limits are
10, 10, 4 rad/s), so no controller can track it exactly with this vehicle.
The outcome of each controller is reported as it happens: solver status counts,
divergence (and when), RMSE, the speed and acceleration reached, and whether
the vehicle stayed inside the arena. Metrics are over t >= 1 s. ``--arena FILE``: both fly
with that arena's soft position constraints, and each flight adds ``arena``
(:mod:`~.arena_metrics`).
"""

import numpy as np

from dq_nmpc_ros.experiments import arena_metrics, common
from dq_nmpc_ros.trajectories.sources import (
    PAPER_AGGRESSIVE_V_MAX_M_S, PAPER_ARENA_M, paper_trajectory,
)

NAME = 'aggressive'
HELP = 'the aggressive Lissajous (13.66 m/s, 4.2 g) with both controllers'
GRAVITY = 9.81


def add_arguments(parser):
    """Arguments of ``aggressive``."""
    parser.add_argument('--duration', type=common.positive_float, default=12.0,
                        help='s (default %(default)s: the 4 s ramp and about 3 periods)')
    parser.add_argument('--input-mode', choices=common.INPUT_MODES, default='rates_thrust')
    parser.add_argument('--estimator', choices=common.ESTIMATOR_CHOICES, default='on',
                        help='the disturbance estimator (default %(default)s)')
    arena_metrics.add_arena_argument(parser)
    common.add_common_arguments(parser)


def _flight(task):
    """Worker: one controller's flight (top level, for the process pool)."""
    from dq_nmpc_ros.trajectories.flatness import sample_reference
    source = common.CachedSource(paper_trajectory('aggressive'))
    config = common.controller_config(task['controller'], estimator=task['estimator'])
    plant = common.ideal_plant_config(task['input_mode'], seed=task['seed'])
    arena = None
    if task.get('arena') is None:
        result = common.fly(config, source, plant, task['duration_s'])
    else:
        result, arena = arena_metrics.fly_in_arena(config, source, plant, task['duration_s'],
                                                   100.0, task['arena'])
    metrics = result.metrics(after_s=common.METRICS_AFTER_S)
    t = result.time_s
    velocity = result.states[:, 3:6]
    speed = np.linalg.norm(velocity, axis=1)
    acceleration = (np.linalg.norm(np.gradient(velocity, t, axis=0), axis=1)
                    if len(t) > 2 else np.zeros(len(t)))
    reference = sample_reference(source, t, common.vehicle()) if len(t) else None
    ref_speed = np.linalg.norm(reference.velocity, axis=1) if len(t) else np.zeros(0)
    ref_acc = np.linalg.norm(reference.acceleration, axis=1) if len(t) else np.zeros(0)
    half = np.asarray(PAPER_ARENA_M[:2]) / 2.0
    positions = result.states[:, 0:3]
    inside = bool(np.all(np.abs(positions[:, 0:2]) <= half)
                  and np.all((positions[:, 2] >= 0.0) & (positions[:, 2] <= PAPER_ARENA_M[2])))
    thrust_max = common.vehicle().thrust_max_n
    return {
        'controller': task['controller'], 'input_mode': task['input_mode'],
        'estimator': task['estimator'],
        'pos_rmse_m': metrics['pos_rmse_m'], 'ori_rmse_rad': metrics['ori_rmse_rad'],
        'max_pos_err_m': float(np.max(result.position_errors)) if len(t) else float('nan'),
        'max_ori_err_rad': float(np.max(result.orientation_errors)) if len(t) else float('nan'),
        'du_rate': metrics['du_rate'], 'converged': metrics['converged'],
        'diverged': bool(result.diverged),
        'diverged_at_s': float(t[-1]) if result.diverged and len(t) else None,
        'flown_s': float(t[-1]) if len(t) else 0.0,
        'statuses': common.status_counts(result.statuses),
        'max_speed_m_s': float(np.max(speed)) if len(t) else float('nan'),
        'max_acceleration_g': float(np.max(acceleration) / GRAVITY) if len(t) else float('nan'),
        'reference_max_speed_m_s': float(np.max(ref_speed)) if len(t) else float('nan'),
        'reference_max_acceleration_g': (float(np.max(ref_acc) / GRAVITY) if len(t)
                                         else float('nan')),
        'thrust_saturated_fraction': float(np.mean(result.thrust_n >= thrust_max - 1e-6))
        if len(t) else float('nan'),
        'inside_arena': inside, 'arena': arena,
        'step_ms': metrics['step_ms'],
        'series': {'t': t.tolist(), 'speed': speed.tolist(), 'acc_g': (acceleration / GRAVITY)
                   .tolist(), 'ref_speed': ref_speed.tolist(),
                   'ref_acc_g': (ref_acc / GRAVITY).tolist(),
                   'pos_err': result.position_errors.tolist(),
                   'ori_err': result.orientation_errors.tolist()},
    }


def run(args):
    """Fly both controllers."""
    tasks = [{'controller': c, 'input_mode': args.input_mode, 'seed': args.seed,
              'duration_s': args.duration, 'estimator': args.estimator, 'arena': args.arena}
             for c in common.CONTROLLERS]
    flights = common.run_trials(_flight, tasks, args.jobs, label=NAME)
    series = {f['controller']: f.pop('series') for f in flights}
    return {'controllers': {f['controller']: f for f in flights},
            'settings': {'duration_s': args.duration, 'input_mode': args.input_mode,
                         'estimator': args.estimator,
                         'v_max_m_s': PAPER_AGGRESSIVE_V_MAX_M_S, 'arena_m': PAPER_ARENA_M,
                         'arena_file': args.arena},
            '_series': series}


def table(result):
    """Outcome per controller."""
    rows = []
    for c, f in result['controllers'].items():
        outcome = ('diverged at %.2f s' % f['diverged_at_s'] if f['diverged']
                   else 'flew the whole run')
        rows.append([common.LABELS[c], outcome, f['statuses'], f['pos_rmse_m'],
                     f['ori_rmse_rad'], f['max_pos_err_m'], f['max_speed_m_s'],
                     f['max_acceleration_g'], f['inside_arena']])
    headers = ['', 'outcome', 'statuses', 'pos RMSE m', 'ori RMSE rad', 'max pos err m',
               'max speed m/s', 'max acc g', 'in arena']
    if result['settings'].get('arena_file'):
        headers += ['min margin m', 'prediction beyond m']
        for row, f in zip(rows, result['controllers'].values()):
            row += [f['arena']['min_margin_m'], f['arena']['prediction_max_violation_m']]
    any_flight = next(iter(result['controllers'].values()))
    title = (f'aggressive: reference peaks {any_flight["reference_max_speed_m_s"]:.2f} m/s, '
             f'{any_flight["reference_max_acceleration_g"]:.2f} g; '
             f'{result["settings"]["input_mode"]} (paper: DQ-NMPC tracks it, the baseline '
             'finds no feasible solution)')
    return common.format_table(headers, rows, title)


def plot(result, path):
    """Speed, acceleration, position and orientation errors over time (Fig. b-e)."""
    plt = common.pyplot()
    figure, axes = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    first = True
    for c, s in result['_series'].items():
        if first:
            axes[0].plot(s['t'], s['ref_speed'], 'k:', label='reference')
            axes[1].plot(s['t'], s['ref_acc_g'], 'k:', label='reference')
            first = False
        axes[0].plot(s['t'], s['speed'], label=common.LABELS[c], lw=0.9)
        axes[1].plot(s['t'], s['acc_g'], label=common.LABELS[c], lw=0.9)
        axes[2].plot(s['t'], s['pos_err'], label=common.LABELS[c], lw=0.9)
        axes[3].plot(s['t'], s['ori_err'], label=common.LABELS[c], lw=0.9)
    for axis, label in zip(axes, ('speed (m/s)', 'acceleration (g)', '‖p_d − p‖ (m)',
                                  '‖ln(r_d* ⊗ r)‖ (rad)')):
        axis.set_ylabel(label)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel('t (s)')
    common.save_figure(figure, path)
