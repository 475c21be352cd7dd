"""``robustness``: Table 3 of the paper, model mismatch and external disturbances.

Scenarios (each a change to the ideal plant, :func:`~.common.ideal_plant_config`):

- ``ideal``: none;
- ``drag``: "+78 % drag". The controller's model has no drag and the paper gives
  no coefficients, so the rule here is: a nominal linear rotor drag
  :data:`NOMINAL_DRAG_N_S_M` (N·s/m, body axes; 0.3 N per m/s horizontally,
  typical of a 1 kg quadrotor) scaled by 1.78 goes into the plant only
  (``extra_drag_n_s_m`` = nominal, ``drag_factor`` = 1.78); at 4.68 m/s that
  is a 2.5 N horizontal drag force;
- ``mass``: +20 % mass; ``inertia``: +20 % inertia;
- ``force``: a constant world force (5, 5, 0) N (norm 7.07 N);
- ``moment``: a constant body moment (0.01414, 0.01414, 0) N·m (norm 0.02 N·m).

Each on the paper's circle and Lissajous at 4.68 m/s peak speed, for
``--seeds`` seeds (mocap-like noise :data:`NOISE` and a random start offset of
up to :data:`START_OFFSET_M` m per axis and :data:`START_ANGLE_RAD` rad),
SQP-RTI with HPIPM, the controller at 100 Hz, for ``--duration`` s; metrics
over ``t >= 1 s``. Rate of change: the **sum** over the metric window of
``|Δf|`` (N) and of ``|Δω_cmd|`` (rad/s) between consecutive control steps.

Input modes: the paper says both methods send thrust and body-rate commands to
a low-level rate controller, so ``rates_thrust`` is the paper's mode; ``wrench``
is run as well.

Estimator (``--estimator off|on|both``): each flight runs with the disturbance
estimator off or on (every ``scenarios`` entry has ``estimator``). In the force and
moment rows the estimate's steady-state error is recorded: the norm of the mean force
(world) / torque (body) estimate over the second half of the flight minus the injected
force / moment (``force_error_n``, ``torque_error_n_m``; the latter in ``wrench`` mode
only: in ``rates_thrust`` mode the estimator learns the rate loop's offset instead).
"""

import numpy as np

from dq_nmpc_ros.algebra import quat_exp, quat_multiply
from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.trajectories.sources import PAPER_ROBUSTNESS_V_MAX_M_S, paper_trajectory

NAME = 'robustness'
HELP = 'Table 3: model mismatch and disturbances on the circle and Lissajous at 4.68 m/s'
NOMINAL_DRAG_N_S_M = (0.3, 0.3, 0.1)
_MOMENT = 0.02 / np.sqrt(2.0)
SCENARIOS = {
    'ideal': {},
    'drag': {'extra_drag_n_s_m': NOMINAL_DRAG_N_S_M, 'drag_factor': 1.78},
    'mass': {'mass_factor': 1.2},
    'inertia': {'inertia_factor': 1.2},
    'force': {'external_force_n': (5.0, 5.0, 0.0)},
    'moment': {'external_moment_n_m': (_MOMENT, _MOMENT, 0.0)},
}
SCENARIO_LABELS = {'ideal': 'Disturbance-free ideal model', 'drag': '+78 % drag',
                   'mass': '+20 % mass', 'inertia': '+20 % inertia',
                   'force': '7.07 N external force', 'moment': '0.02 N·m external moment'}
TRAJECTORIES = ('circle', 'lissajous')
PAPER_INPUT_MODE = 'rates_thrust'
NOISE = {'position_noise_m': 0.002, 'velocity_noise_m_s': 0.01, 'attitude_noise_rad': 0.002,
         'rate_noise_rad_s': 0.01}
START_OFFSET_M = 0.05
START_ANGLE_RAD = 0.05
#: The paper's Table 3: (mean, std) of position RMSE (m) and orientation RMSE (rad), and the
#: rate of change (thrust, rates), per scenario and controller (circle and Lissajous pooled).
PAPER_TABLE3 = {
    'ideal': {'dq': {'pos': (0.039, 0.005), 'ori': (0.083, 0.011), 'du': (25.95, 14.17)},
              'baseline': {'pos': (0.103, 0.039), 'ori': (0.269, 0.121), 'du': (40.06, 13.26)}},
    'drag': {'dq': {'pos': (0.136, 0.029), 'ori': (0.182, 0.036), 'du': (16.92, 6.21)},
             'baseline': {'pos': (0.268, 0.106), 'ori': (0.322, 0.082), 'du': (31.90, 11.12)}},
    'mass': {'dq': {'pos': (0.132, 0.013), 'ori': (0.088, 0.014), 'du': (29.32, 12.58)},
             'baseline': {'pos': (0.128, 0.026), 'ori': (0.240, 0.075), 'du': (47.71, 12.16)}},
    'inertia': {'dq': {'pos': (0.039, 0.005), 'ori': (0.088, 0.014), 'du': (23.75, 18.16)},
                'baseline': {'pos': (0.081, 0.021), 'ori': (0.239, 0.095),
                             'du': (42.39, 34.38)}},
    'force': {'dq': {'pos': (0.279, 0.174), 'ori': (0.226, 0.097), 'du': (30.53, 15.88)},
              'baseline': {'pos': (0.240, 0.119), 'ori': (0.375, 0.126), 'du': (46.54, 17.58)}},
    'moment': {'dq': {'pos': (0.152, 0.012), 'ori': (0.157, 0.052), 'du': (26.37, 16.10)},
               'baseline': {'pos': (0.183, 0.080), 'ori': (0.651, 0.560),
                            'du': (50.01, 21.56)}},
}
_SOURCES = {}
_KEYS = ('scenario', 'trajectory', 'controller', 'input_mode', 'seed', 'estimator')


def _estimate_errors(result, scenario):
    """Steady-state errors of the force/torque estimates vs the injected ones (N, N·m)."""
    out = {}
    if result.disturbance is None or len(result.disturbance) < 2:
        return out
    late = result.disturbance[len(result.disturbance) // 2:]
    for key, name, rows in (('external_force_n', 'force_error_n', slice(0, 3)),
                            ('external_moment_n_m', 'torque_error_n_m', slice(3, 6))):
        if key in scenario:
            error = np.mean(late[:, rows], axis=0) - np.asarray(scenario[key])
            out[name] = float(np.linalg.norm(error))
    return out


def add_arguments(parser):
    """Arguments of ``robustness``."""
    parser.add_argument('--seeds', type=common.positive_int, default=5)
    parser.add_argument('--duration', type=common.positive_float, default=10.0)
    parser.add_argument('--scenarios', nargs='+', choices=list(SCENARIOS),
                        default=list(SCENARIOS))
    parser.add_argument('--trajectories', nargs='+', choices=TRAJECTORIES,
                        default=list(TRAJECTORIES))
    parser.add_argument('--input-modes', nargs='+', choices=common.INPUT_MODES,
                        default=list(common.INPUT_MODES))
    parser.add_argument('--estimator', choices=(*common.ESTIMATOR_CHOICES, 'both'),
                        default='both', help='the disturbance estimator (default %(default)s)')
    common.add_common_arguments(parser)


def _source(name):
    if name not in _SOURCES:
        _SOURCES[name] = common.CachedSource(
            paper_trajectory(name, v_max=PAPER_ROBUSTNESS_V_MAX_M_S))
    return _SOURCES[name]


def _flight(task):
    """Worker: one flight (top level, for the process pool); an exception becomes a result."""
    try:
        return _fly(task)
    except Exception as error:  # noqa: BLE001 - one broken flight must not sink the table
        out = {key: task[key] for key in _KEYS}
        nan = float('nan')
        out.update({'pos_rmse_m': nan, 'ori_rmse_rad': nan, 'du': [nan, nan],
                    'converged': False, 'diverged': True,
                    'statuses': {f'exception: {type(error).__name__}: {error}'[:160]: 1},
                    'step_ms_p50': nan})
        return out


def _fly(task):
    rng = np.random.default_rng(task['seed'])
    source = _source(task['trajectory'])
    start = common.reference_state(source, 0.0)
    start[0:3] += rng.uniform(-START_OFFSET_M, START_OFFSET_M, 3)
    start[6:10] = quat_multiply(start[6:10],
                                quat_exp(rng.uniform(-START_ANGLE_RAD, START_ANGLE_RAD, 3)))
    plant = common.ideal_plant_config(task['input_mode'], seed=task['seed'], **NOISE,
                                      **SCENARIOS[task['scenario']])
    config = common.controller_config(task['controller'], estimator=task['estimator'])
    result = common.fly(config, source, plant, task['duration_s'], initial_state=start)
    metrics = result.metrics(after_s=common.METRICS_AFTER_S)
    out = {key: task[key] for key in _KEYS}
    scenario = SCENARIOS[task['scenario']]
    if task['input_mode'] == 'rates_thrust':
        # The torque is not estimated there (the rate loop's offset is, as a rate bias).
        scenario = {k: v for k, v in scenario.items() if k != 'external_moment_n_m'}
    out.update(_estimate_errors(result, scenario))
    out.update({'pos_rmse_m': metrics['pos_rmse_m'], 'ori_rmse_rad': metrics['ori_rmse_rad'],
                'du': metrics['du_rate'], 'converged': metrics['converged'],
                'diverged': bool(result.diverged),
                'statuses': common.status_counts(result.statuses),
                'step_ms_p50': metrics['step_ms']['p50']})
    if task.get('keep_series'):
        out['series'] = {'t': result.time_s.tolist(),
                         'pos_err': result.position_errors.tolist(),
                         'ori_err': result.orientation_errors.tolist()}
    return out


def _aggregate(flights, **key):
    pos = common.summary([f['pos_rmse_m'] for f in flights])
    ori = common.summary([f['ori_rmse_rad'] for f in flights])
    du = np.mean([f['du'] for f in flights], axis=0) if flights else [np.nan, np.nan]
    out = dict(key, pos_rmse_m={'mean': pos['mean'], 'std': pos['std']},
               ori_rmse_rad={'mean': ori['mean'], 'std': ori['std']},
               du=[float(du[0]), float(du[1])], flights=len(flights),
               converged=sum(f['converged'] for f in flights),
               diverged=sum(f['diverged'] for f in flights))
    for name in ('force_error_n', 'torque_error_n_m'):
        values = [f[name] for f in flights if name in f]
        if values:
            error = common.summary(values)
            out[name] = {'mean': error['mean'], 'std': error['std']}
    return out


def _estimators(choice):
    return list(common.ESTIMATOR_CHOICES) if choice == 'both' else [choice]


def run(args):
    """Fly every (scenario, trajectory, controller, input mode, estimator, seed), aggregate."""
    tasks = []
    estimators = _estimators(getattr(args, 'estimator', 'both'))
    for mode in args.input_modes:
        for scenario in args.scenarios:
            for trajectory in args.trajectories:
                for controller in common.CONTROLLERS:
                    for estimator in estimators:
                        for s in range(args.seeds):
                            tasks.append({
                                'scenario': scenario, 'trajectory': trajectory,
                                'controller': controller, 'input_mode': mode,
                                'estimator': estimator,
                                'seed': args.seed * 1000 + s, 'duration_s': args.duration,
                                'keep_series': (s == 0 and scenario == 'ideal'
                                                and trajectory == 'lissajous')})
    flights = common.run_trials(_flight, tasks, args.jobs, label=NAME)
    entries = []
    for mode in args.input_modes:
        for scenario in args.scenarios:
            for controller in common.CONTROLLERS:
                for estimator in estimators:
                    mine = [f for f in flights if f['input_mode'] == mode
                            and f['scenario'] == scenario and f['controller'] == controller
                            and f['estimator'] == estimator]
                    key = {'name': scenario, 'controller': controller, 'input_mode': mode,
                           'estimator': estimator}
                    for trajectory in args.trajectories:
                        entries.append(_aggregate(
                            [f for f in mine if f['trajectory'] == trajectory],
                            trajectory=trajectory, **key))
                    entries.append(_aggregate(mine, trajectory='both', **key))
    series = {f'{f["controller"]} {f["input_mode"]} {f["estimator"]}': f.pop('series')
              for f in flights if 'series' in f}
    return {
        'scenarios': entries,
        'paper': {k: {c: {'pos_rmse_m': v[c]['pos'], 'ori_rmse_rad': v[c]['ori'],
                          'du': v[c]['du']} for c in v} for k, v in PAPER_TABLE3.items()},
        'paper_input_mode': PAPER_INPUT_MODE,
        'du_definition': 'sum over control steps (t >= 1 s) of |Δf| (N) and |Δω_cmd| (rad/s)',
        'settings': {'seeds': args.seeds, 'duration_s': args.duration,
                     'estimators': estimators,
                     'v_max_m_s': PAPER_ROBUSTNESS_V_MAX_M_S, 'noise': NOISE,
                     'start_offset_m': START_OFFSET_M, 'start_angle_rad': START_ANGLE_RAD,
                     'nominal_drag_n_s_m': NOMINAL_DRAG_N_S_M, 'control_rate_hz': 100.0,
                     'metrics_after_s': common.METRICS_AFTER_S, 'qp_solver': 'hpipm',
                     'scheme': 'SQP-RTI (start-up/large-error SQP as the controller does)'},
        'flights': flights,
        '_series': series,
    }


def entry(result, name, controller, mode, trajectory='both', estimator='off'):
    """The aggregated entry of one scenario/controller/mode/estimator (None if absent).

    Entries without an ``estimator`` key (JSON from before the estimator) count as 'off'.
    """
    for e in result['scenarios']:
        if (e['name'], e['controller'], e['input_mode'], e['trajectory'],
                e.get('estimator', 'off')) == (name, controller, mode, trajectory, estimator):
            return e
    return None


#: Column order of Table 3 here: (controller, estimator).
COLUMNS = (('dq', 'off'), ('dq', 'on'), ('baseline', 'off'), ('baseline', 'on'))


def _estimate_error(entries):
    parts = []
    for e in entries:
        if e is None:
            continue
        for name, unit, digits in (('force_error_n', 'N', 2), ('torque_error_n_m', 'N·m', 4)):
            if name in e and e[name]['mean'] is not None and e['estimator'] == 'on':
                parts.append(f'{common.LABELS[e["controller"]]} {e[name]["mean"]:.{digits}f} '
                             f'{unit}')
    return ', '.join(parts) or '-'


def table_rows(result, mode, paper=True):
    """Rows (lists of str) of the Table 3 layout for one input mode, paper rows interleaved.

    Per metric four columns: DQ-NMPC and the baseline, each with the estimator off, on.
    """
    rows = []
    names = list(dict.fromkeys(e['name'] for e in result['scenarios']))
    for name in names:
        cells = [entry(result, name, c, mode, estimator=est) for c, est in COLUMNS]
        if all(e is None for e in cells):
            continue
        row = [SCENARIO_LABELS[name] + ' (here)']
        row += [common.mean_std(e['pos_rmse_m']) if e else '-' for e in cells]
        row += [common.mean_std(e['ori_rmse_rad']) if e else '-' for e in cells]
        row += [_du(e['du']) if e else '-' for e in cells]
        row += [_estimate_error(cells),
                ', '.join(f'{e["converged"]}/{e["flights"]}' if e else '-' for e in cells)]
        rows.append(row)
        if paper:
            p = PAPER_TABLE3[name]
            rows.append(['    paper', _pm(p['dq']['pos']), '-', _pm(p['baseline']['pos']), '-',
                         _pm(p['dq']['ori']), '-', _pm(p['baseline']['ori']), '-',
                         _du(p['dq']['du']), '-', _du(p['baseline']['du']), '-', '-', '-'])
    return rows


HEADERS = ['scenario', 'pos DQ off', 'pos DQ on', 'pos base off', 'pos base on',
           'ori DQ off', 'ori DQ on', 'ori base off', 'ori base on',
           'du DQ off', 'du DQ on', 'du base off', 'du base on',
           'estimate error (on, steady state)', 'converged (DQ off, on, base off, on)']


#: Issue 12's targets: DQ-NMPC with the estimator on the Lissajous (rates_thrust).
ESTIMATOR_TARGET_M = 0.03
ESTIMATOR_TARGET_ROWS = ('ideal', 'drag', 'mass', 'force', 'moment')
ESTIMATOR_IDEAL_RATIO = 1.1


def estimator_lines(r, mode, names):
    """The estimator's effect and issue 12's targets, computed from the entries."""
    lines = []
    for controller in ('dq', 'baseline'):
        parts = []
        for name in names:
            off, on = (entry(r, name, controller, mode, estimator=e) for e in ('off', 'on'))
            if off and on and off['pos_rmse_m']['mean'] and on['pos_rmse_m']['mean']:
                parts.append(f'{SCENARIO_LABELS[name]} {off["pos_rmse_m"]["mean"]:.3f} -> '
                             f'{on["pos_rmse_m"]["mean"]:.3f} m')
        if parts:
            lines.append(f'- {common.LABELS[controller]}, estimator off -> on (position RMSE, '
                         f'both trajectories): ' + '; '.join(parts) + '.')
    if mode != r['paper_input_mode']:
        return lines + ([''] if lines else [])
    checks = []
    for name in ESTIMATOR_TARGET_ROWS:
        on = entry(r, name, 'dq', mode, trajectory='lissajous', estimator='on')
        if on is None or on['pos_rmse_m']['mean'] is None:
            continue
        value = on['pos_rmse_m']['mean']
        checks.append(f'{SCENARIO_LABELS[name]} {value:.3f} m '
                      f'({"met" if value <= ESTIMATOR_TARGET_M else "**not met**"})')
    off = entry(r, 'ideal', 'dq', mode, trajectory='lissajous', estimator='off')
    on = entry(r, 'ideal', 'dq', mode, trajectory='lissajous', estimator='on')
    if checks:
        lines.append(f'- Issue 12 target, DQ-NMPC with the estimator on the Lissajous, position '
                     f'RMSE <= {ESTIMATOR_TARGET_M} m: ' + '; '.join(checks) + '.')
    if off and on and off['pos_rmse_m']['mean'] and on['pos_rmse_m']['mean']:
        ratio = on['pos_rmse_m']['mean'] / off['pos_rmse_m']['mean']
        lines.append(f'- Ideal row with / without the estimator (DQ-NMPC, Lissajous): '
                     f'{ratio:.2f}x (target <= {ESTIMATOR_IDEAL_RATIO}x: '
                     f'{"met" if ratio <= ESTIMATOR_IDEAL_RATIO else "**not met**"}).')
    return lines + ([''] if lines else [])


def _pm(pair):
    return f'{pair[0]:.3f} ± {pair[1]:.3f}'


def _du(values):
    return ', '.join('-' if v is None else f'{v:.2f}' for v in values)


def table(result):
    """Table 3 beside the paper, for each input mode (paper's mode first)."""
    modes = list(dict.fromkeys(e['input_mode'] for e in result['scenarios']))
    modes.sort(key=lambda m: m != PAPER_INPUT_MODE)
    parts = []
    for mode in modes:
        note = ' (the paper\'s mode)' if mode == PAPER_INPUT_MODE else ''
        title = (f'robustness, input mode {mode}{note}: circle + Lissajous at 4.68 m/s, '
                 f'{result["settings"]["seeds"]} seeds each, RMSE (m, rad) mean ± std over '
                 f'flights, estimator off/on; '
                 f'du = {result["du_definition"]}, mean over flights')
        parts.append(common.format_table(HEADERS, table_rows(result, mode), title))
    return '\n\n'.join(parts)


def plot(result, path):
    """Position and orientation error on the ideal Lissajous, seed 0 (Fig. Simulation_complete)."""
    plt = common.pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for label, series in sorted(result['_series'].items()):
        controller, mode, *estimator = label.split()
        name = f'{common.LABELS[controller]} ({mode}{", estimator " if estimator else ""}' \
               f'{" ".join(estimator)})'
        axes[0].plot(series['t'], series['pos_err'], label=name, lw=0.9)
        axes[1].plot(series['t'], series['ori_err'], label=name, lw=0.9)
    axes[0].set_ylabel('‖p_d − p‖ (m)')
    axes[1].set_ylabel('‖ln(r_d* ⊗ r)‖ (rad)')
    axes[1].set_xlabel('t (s)')
    axes[0].set_title('Lissajous at 4.68 m/s, ideal model, seed 0')
    if result['_series']:
        axes[0].legend(fontsize=8)
    common.save_figure(figure, path)
