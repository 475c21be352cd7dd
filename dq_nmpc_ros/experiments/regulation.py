"""``regulation``: pose regulation from random initial poses (paper Fig. all_simulation_pose, KKT).

Setup (issue 6): initial position uniform in [-4, -4, 0]-[4, 4, 4] m, at rest;
rotation axis uniform on the sphere and angle ``|ln r|`` uniform in [0, π];
target: the origin, identity attitude, at rest. Ideal model (the plant is the
controller's rigid body, no motor lag, no noise), by default in ``wrench``
mode (thrust and torque applied directly, the model's own input), for
``--duration`` s (default 6) at ``--control-rate-hz`` (default 50).

Solver schedule, ``--schedule`` (the paper ran acados SQP; full SQP at every step
does not fit 600 trials in 10 minutes on 2 cores):

- ``experiment`` (default): at the first step a full SQP (``SqpSolver.solve`` with
  the line search; ``--no-line-search`` takes full steps as acados' default SQP
  does; KKT tolerance :data:`SQP_TOLERANCE`, at most :data:`SQP_MAX_ITERATIONS`
  iterations) with the Hessian ``--sqp-hessian`` (default ``exact``: Newton
  steps, Gauss-Newton where they are refused) from the guess ``--initial-guess``
  (default ``interpolated``, see :func:`start_from`), then one RTI step per
  control step (its Hessian ``--large-error-hessian``, by default the controller's: for DQ-NMPC
  the cost's exact Hessian, convexified, from large errors, Gauss-Newton otherwise; the
  controller's large-error SQP switch is turned off so that the rest of the run is pure
  RTI);
- ``controller``: the controller exactly as configured by default
  (``NmpcController.step`` from a reset controller: ``recovery_sqp_iterations``
  SQP iterations at the first step and whenever the pose error is large, RTI
  otherwise); ``initial_sqp`` then records the first control step.

The KKT residuals of every solve are recorded.

A trial converged if the position error is below 5 cm and the attitude error
below 0.05 rad over the last :data:`HOLD_S` s of the run ("at the end, and
staying there"); its settling time is the first time after which both stay
below those bounds until the end.
"""

import argparse
from pathlib import Path

import numpy as np

from dq_nmpc_ros.algebra import quat_exp
from dq_nmpc_ros.controllers.config import LARGE_ERROR_HESSIANS, SQP_HESSIANS, ControllerConfig
from dq_nmpc_ros.controllers.ocp import hover_reference
from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.simulation.metrics import orientation_errors

NAME = 'regulation'
HELP = 'pose regulation from random initial poses (Fig. all_simulation_pose and Fig. KKT)'
POSITION_LOW_M = (-4.0, -4.0, 0.0)
POSITION_HIGH_M = (4.0, 4.0, 4.0)
POSITION_TOLERANCE_M = 0.05
ANGLE_TOLERANCE_RAD = 0.05
HOLD_S = 1.0
SQP_TOLERANCE = 1e-4
SQP_MAX_ITERATIONS = 200
SCHEDULES = {'experiment': 'full SQP at the first step, then RTI',
             'controller': "the controller's own (SQP iterations at start-up and on large "
                           'errors, RTI otherwise)'}
KKT_NAMES = ('stationarity', 'equality', 'inequality', 'complementarity')
#: Optional task keys and the ControllerConfig fields they set.
TASK_OPTIONS = {'pose_error_branch': 'pose_error_branch',
                'large_error_hessian': 'large_error_hessian'}
#: Diverged: the state became non-finite or the vehicle is this far from the target (m).
DIVERGED_DISTANCE_M = 50.0
#: Error histories for the plot are kept every this many control steps.
HISTORY_STRIDE = 2


def add_arguments(parser):
    """Arguments of ``regulation``."""
    parser.add_argument('--trials', type=common.positive_int, default=600)
    parser.add_argument('--duration', type=common.positive_float, default=6.0)
    parser.add_argument('--control-rate-hz', type=common.positive_float, default=50.0)
    parser.add_argument('--input-mode', choices=common.INPUT_MODES, default='wrench')
    parser.add_argument('--controllers', nargs='+', choices=common.CONTROLLERS,
                        default=list(common.CONTROLLERS))
    parser.add_argument('--line-search', action=argparse.BooleanOptionalAction, default=True,
                        help='backtracking line search in the first (full) SQP solve (default '
                             'on; --no-line-search: full Gauss-Newton steps, as acados\' default '
                             'SQP, which oscillate from large errors)')
    parser.add_argument('--sqp-hessian', choices=SQP_HESSIANS, default='exact',
                        help="the experiment schedule's full SQP: Hessian (default exact)")
    parser.add_argument('--initial-guess', choices=GUESSES, default='interpolated',
                        help="the experiment schedule's full SQP: initial guess (default "
                             'interpolated)')
    common.add_pose_error_branch_argument(parser)
    parser.add_argument('--large-error-hessian', choices=LARGE_ERROR_HESSIANS,
                        default=ControllerConfig.large_error_hessian,
                        help="the RTI steps' Hessian (default %(default)s: the exact cost's from "
                             'large errors for DQ-NMPC, Gauss-Newton for the baseline; '
                             'ControllerConfig.large_error_hessian)')
    parser.add_argument('--schedule', choices=tuple(SCHEDULES), default='experiment',
                        help='experiment: one full SQP, then pure RTI (default); controller: '
                             "the controller's own schedule")
    common.add_common_arguments(parser)


def random_pose(rng, low=POSITION_LOW_M, high=POSITION_HIGH_M, angle_range=(0.0, np.pi),
                min_distance_m=0.0):
    """``(position (3,), rotation (4,), angle)``: uniform position, axis and angle.

    The position is uniform in the box ``low``-``high`` (m), rejected until at
    least ``min_distance_m`` from the origin; the axis uniform on the sphere; the
    angle (rad) uniform in ``angle_range``.
    """
    for _ in range(10000):
        position = rng.uniform(low, high)
        if np.linalg.norm(position) >= min_distance_m:
            break
    else:
        raise ValueError(f'no position in the box at >= {min_distance_m} m from the origin')
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = float(rng.uniform(*angle_range))
    return position, quat_exp(axis * angle), angle


#: Initial guesses of :func:`start_from`.
GUESSES = ('hover', 'interpolated')


def start_from(controller, x_ne, refs, guess='hover'):
    """Reset ``controller`` and set its SQP's initial guess for a solve from ``x_ne`` (13,).

    ``refs`` (N+1, 17). ``guess``: 'hover' (``x_ne`` at every node, hover inputs) or
    'interpolated' (:func:`~dq_nmpc_ros.controllers.ocp.interpolated_states` to the last
    reference over the horizon, hover inputs). Returns the initial state in the OCP's form.
    Raises ValueError for another ``guess``.
    """
    if guess not in GUESSES:
        raise ValueError(f'guess must be one of {GUESSES}, got {guess!r}')
    x_ne = np.asarray(x_ne, dtype=float)
    x0 = controller.to_ocp_state(x_ne)
    states = controller.interpolated_guess(x_ne, refs) if guess == 'interpolated' else None
    controller.reset()
    controller.solver.initialize(x0, states=states)
    return x0


def full_sqp(controller, x_ne, refs, max_iterations=SQP_MAX_ITERATIONS,
             tolerance=SQP_TOLERANCE, line_search=False, guess='hover'):
    """One full SQP solve of ``controller``'s OCP from ``x_ne`` (13,), guess :func:`start_from`.

    ``refs`` (N+1, 17). Leaves the solution as the controller's warm start and returns its
    SolveStats (``sqp_iterations`` = iterations run).
    """
    x0 = start_from(controller, x_ne, refs, guess)
    return controller.solver.solve(x0, refs.T, max_iterations=max_iterations,
                                   tolerance=tolerance, line_search=line_search)


def regulation_config(controller_type, sqp_hessian='exact', **options):
    """Default config with the large-error SQP switch off (pure RTI after the first step).

    ``options``: other ControllerConfig fields to set.
    """
    return common.controller_config(controller_type, start_sqp_position_m=1.0e6,
                                    start_sqp_angle_rad=10.0, sqp_hessian=sqp_hessian,
                                    **options)


def _trial(task):
    """Worker: one regulation flight (top level, for the process pool)."""
    from dq_nmpc_ros.simulation.plant import Plant
    schedule = task.get('schedule', 'experiment')
    options = common.config_options(task, TASK_OPTIONS)
    config = (regulation_config(task['controller'], task['sqp_hessian'], **options)
              if schedule == 'experiment'
              else common.controller_config(task['controller'], **options))
    controller = common.get_controller(config)
    v = common.vehicle()
    refs = hover_reference(np.zeros(3), mass_kg=v.mass_kg, gravity=v.gravity_m_s2,
                           count=controller.N + 1)
    x = np.concatenate([task['position'], np.zeros(3), task['rotation'], np.zeros(3)])
    plant = Plant(v, common.ideal_plant_config(task['input_mode'], seed=task['seed']))
    plant.reset(x)
    initial = None
    if schedule == 'experiment':
        initial = full_sqp(controller, x, refs, line_search=task['line_search'],
                           guess=task['initial_guess'])
    else:
        controller.reset()
    period = 1.0 / task['control_rate_hz']
    steps = int(round(task['duration_s'] * task['control_rate_hz']))
    pos_err, ori_err, statuses = [], [], []
    kkt = {name: [] for name in KKT_NAMES}
    diverged = False
    for k in range(steps):
        _, measured = plant.measured_state()
        command = controller.step(measured, refs, time_s=k * period)
        if initial is None:  # the controller schedule: its first step's solve
            initial = command.stats
        for name in KKT_NAMES:
            kkt[name].append(command.stats.kkt.get(name, np.nan))
        statuses.append('safe' if command.safe else command.stats.status)
        if task['input_mode'] == 'wrench':
            plant.command_wrench(command.thrust_n, command.torque_n_m)
        else:
            plant.command_rates_thrust(command.body_rates_rad_s, command.thrust_n)
        try:
            state = plant.advance(period)
        except FloatingPointError:
            diverged = True
            break
        pos_err.append(float(np.linalg.norm(state[0:3])))
        ori_err.append(float(orientation_errors([[1.0, 0.0, 0.0, 0.0]], [state[6:10]])[0]))
        if pos_err[-1] > DIVERGED_DISTANCE_M:
            diverged = True
            break
    pos_err, ori_err = np.asarray(pos_err), np.asarray(ori_err)
    inside = (pos_err < POSITION_TOLERANCE_M) & (ori_err < ANGLE_TOLERANCE_RAD)
    hold = max(int(round(HOLD_S / period)), 1)
    converged = bool(not diverged and len(inside) == steps and np.all(inside[-hold:]))
    settling = float('nan')
    if converged:
        outside = np.flatnonzero(~inside)
        settling = 0.0 if not outside.size else float((outside[-1] + 1) * period)
    return {
        'controller': task['controller'], 'index': task['index'],
        'initial_distance_m': float(np.linalg.norm(task['position'])),
        'initial_angle_rad': task['angle'], 'converged': converged, 'diverged': diverged,
        'final_pos_err_m': float(pos_err[-1]) if pos_err.size else float('nan'),
        'final_ori_err_rad': float(ori_err[-1]) if ori_err.size else float('nan'),
        'settling_time_s': settling,
        'kkt': {name: {'median': float(np.nanmedian(values)), 'max': float(np.nanmax(values))}
                for name, values in kkt.items()},
        'initial_sqp': {'iterations': initial.sqp_iterations, 'status': initial.status,
                        'kkt': dict(initial.kkt)},
        'statuses': common.status_counts(statuses),
        'pos_history': pos_err[::HISTORY_STRIDE].tolist(),
        'ori_history': ori_err[::HISTORY_STRIDE].tolist(),
    }


#: The summary lists this many slowest-settling trials (worst cases to look at).
SLOWEST = 10


def make_tasks(args):
    """The trials: the same random initial poses for every controller."""
    rng = np.random.default_rng(args.seed)
    poses = [random_pose(rng) for _ in range(args.trials)]
    return [{'controller': c, 'index': i, 'position': p, 'rotation': r, 'angle': a,
             'duration_s': args.duration, 'control_rate_hz': args.control_rate_hz,
             'input_mode': args.input_mode, 'seed': args.seed + i,
             'line_search': args.line_search, 'schedule': args.schedule,
             'sqp_hessian': args.sqp_hessian, 'initial_guess': args.initial_guess,
             'pose_error_branch': args.pose_error_branch,
             'large_error_hessian': args.large_error_hessian}
            for c in args.controllers for i, (p, r, a) in enumerate(poses)]


def summarize(trials):
    """Per-controller summary with issue 6's stable keys."""
    converged = [t for t in trials if t['converged']]
    kkt = {}
    for name in KKT_NAMES:
        medians = [t['kkt'][name]['median'] for t in trials]
        maxima = [t['kkt'][name]['max'] for t in trials]
        kkt[name] = {'median_of_trial_medians': common.summary(medians)['median'],
                     'median_of_trial_max': common.summary(maxima)['median'],
                     'max_of_trial_max': common.summary(maxima)['max']}
    initial_iterations = [t['initial_sqp']['iterations'] for t in trials]
    return {
        'trials': len(trials), 'converged': len(converged),
        'diverged': sum(t['diverged'] for t in trials),
        'final_pos_err_m': common.summary([t['final_pos_err_m'] for t in trials]),
        'final_ori_err_rad': common.summary([t['final_ori_err_rad'] for t in trials]),
        'settling_time_s': common.summary([t['settling_time_s'] for t in converged]),
        'kkt': kkt,
        'initial_sqp': {
            'iterations': common.summary(initial_iterations),
            'statuses': common.status_counts([t['initial_sqp']['status'] for t in trials]),
            'kkt_max': common.summary([max(t['initial_sqp']['kkt'].values(), default=np.nan)
                                       for t in trials])},
        'not_converged': [{'index': t['index'], 'initial_distance_m': t['initial_distance_m'],
                           'initial_angle_rad': t['initial_angle_rad'],
                           'final_pos_err_m': t['final_pos_err_m'],
                           'final_ori_err_rad': t['final_ori_err_rad']}
                          for t in trials if not t['converged']],
        'slowest': [{'index': t['index'], 'initial_distance_m': t['initial_distance_m'],
                     'initial_angle_rad': t['initial_angle_rad'],
                     'settling_time_s': t['settling_time_s']}
                    for t in sorted(converged, key=lambda t: -t['settling_time_s'])[:SLOWEST]],
    }


def run(args):
    """Run every trial and summarize per controller."""
    trials = common.run_trials(_trial, make_tasks(args), args.jobs, label=NAME)
    controllers = {c: summarize([t for t in trials if t['controller'] == c])
                   for c in args.controllers}
    return {
        'controllers': controllers,
        'settings': {'trials': args.trials, 'duration_s': args.duration,
                     'control_rate_hz': args.control_rate_hz, 'input_mode': args.input_mode,
                     'seed': args.seed, 'sqp_tolerance': SQP_TOLERANCE,
                     'sqp_max_iterations': SQP_MAX_ITERATIONS,
                     'line_search': args.line_search, 'sqp_hessian': args.sqp_hessian,
                     'initial_guess': args.initial_guess,
                     'pose_error_branch': args.pose_error_branch,
                     'large_error_hessian': args.large_error_hessian,
                     'position_tolerance_m': POSITION_TOLERANCE_M,
                     'angle_tolerance_rad': ANGLE_TOLERANCE_RAD, 'hold_s': HOLD_S,
                     'schedule': SCHEDULES[args.schedule], 'schedule_name': args.schedule},
        '_trials': trials,
    }


def table(result):
    """Converged counts, final errors, settling time and KKT, per controller."""
    rows = []
    for name, s in result['controllers'].items():
        rows.append([common.LABELS[name], f'{s["converged"]}/{s["trials"]}',
                     s['final_pos_err_m']['median'], s['final_pos_err_m']['max'],
                     s['final_ori_err_rad']['median'], s['final_ori_err_rad']['max'],
                     s['settling_time_s']['median'], s['settling_time_s']['max'],
                     s['kkt']['stationarity']['median_of_trial_medians'],
                     s['kkt']['equality']['median_of_trial_medians'],
                     s['initial_sqp']['iterations']['mean']])
    settings = result['settings']
    title = (f'regulation: {settings["trials"]} random poses, {settings["duration_s"]} s, '
             f'{settings["input_mode"]}, {settings["schedule"]} (paper: DQ-NMPC converges from '
             f'all 600, the baseline not from every large error)')
    return common.format_table(
        ['', 'converged', 'pos med m', 'pos max m', 'ori med rad', 'ori max rad',
         'settle med s', 'settle max s', 'KKT stat med', 'KKT eq med', 'SQP it (start)'],
        rows, title)


def plot(result, path):
    """Error histories of every trial per controller; also ``<stem>_kkt.png`` (Fig. KKT)."""
    plt = common.pyplot()
    controllers = list(result['controllers'])
    figure, axes = plt.subplots(2, len(controllers), figsize=(5 * len(controllers), 6),
                                sharex=True, squeeze=False)
    period = HISTORY_STRIDE / result['settings']['control_rate_hz']
    for column, name in enumerate(controllers):
        for trial in (t for t in result['_trials'] if t['controller'] == name):
            color = 'tab:blue' if trial['converged'] else 'tab:red'
            for row, key in enumerate(('pos_history', 'ori_history')):
                history = trial[key]
                axes[row, column].plot(np.arange(len(history)) * period, history, color=color,
                                       lw=0.4, alpha=0.35)
        s = result['controllers'][name]
        axes[0, column].set_title(f'{common.LABELS[name]}: {s["converged"]}/{s["trials"]} '
                                  'converged (red: not)')
        axes[0, column].set_ylabel('‖p_d − p‖ (m)')
        axes[1, column].set_ylabel('‖ln(r_d* ⊗ r)‖ (rad)')
        axes[1, column].set_xlabel('t (s)')
    common.save_figure(figure, path)
    path = Path(path)
    plot_kkt(result, path.with_name(path.stem + '_kkt' + path.suffix))


def plot_kkt(result, path):
    """Histograms of the per-trial median KKT residuals (log10), per controller (Fig. KKT)."""
    plt = common.pyplot()
    controllers = list(result['controllers'])
    figure, axes = plt.subplots(len(KKT_NAMES), len(controllers),
                                figsize=(5 * len(controllers), 8), squeeze=False)
    for column, name in enumerate(controllers):
        trials = [t for t in result['_trials'] if t['controller'] == name]
        for row, kkt_name in enumerate(KKT_NAMES):
            values = np.array([t['kkt'][kkt_name]['median'] for t in trials])
            values = np.log10(np.maximum(values[np.isfinite(values)], 1e-16))
            axes[row, column].hist(values, bins=30, color='tab:blue')
            axes[row, column].set_ylabel(f'{kkt_name}\n(trials)')
        axes[0, column].set_title(f'{common.LABELS[name]}: per-trial median KKT residual')
        axes[-1, column].set_xlabel('log10 residual')
    common.save_figure(figure, path)
