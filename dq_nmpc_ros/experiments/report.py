"""``report``: run every experiment and write docs/results.md with tables, figures and commands.

The default size fits about 15 minutes on 2 cores; ``--full`` runs the paper's
sizes (600 regulation trials, 20 SQP poses, 5 robustness seeds, 2000-step
timings). Each experiment runs through the same command line a reader would
type (the page lists those exact commands); the figures go to docs/figures/.
Statements comparing with the paper are computed from the numbers, not
written by hand.
"""

import datetime
import shlex
import time
from pathlib import Path


from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.experiments.report_sections import (
    _f, _figure, _regulation_schedule_section, _regulation_section, _section_start, _sqp_section,
)

NAME = 'report'
HELP = 'run all experiments (15-minute size, or --full) and write docs/results.md'
CHECKOUT = Path(__file__).resolve().parent.parent.parent
SIZES = {
    'small': {'trials': 100, 'poses': 10, 'seeds': 2, 'steps': 1000},
    'full': {'trials': 600, 'poses': 20, 'seeds': 5, 'steps': 2000},
}


def add_arguments(parser):
    """Arguments of ``report``."""
    parser.add_argument('--full', action='store_true', help='the paper\'s sizes')
    parser.add_argument('--out', default=str(CHECKOUT / 'docs' / 'results.md'),
                        help='markdown page to write (default docs/results.md)')
    parser.add_argument('--figures', default=None,
                        help='figure folder (default: figures/ next to --out)')
    parser.add_argument('--json-dir', default=None,
                        help='where the experiments\' JSON goes (default: out/report)')
    parser.add_argument('--only', nargs='+', default=None,
                        help='run only these experiments (names as in the subcommands)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--jobs', type=common.positive_int, default=2)
    parser.add_argument('--json', metavar='FILE', help='write all results as JSON to FILE')


def experiments(size, jobs, seed, figures, json_dir):
    """``[(key, argv)]`` of the experiments to run (argv without the program name)."""
    s = SIZES[size]
    common_args = ['--seed', seed]
    runs = [
        ('cost-landscape', ['cost-landscape', *common_args, '--plot',
                            figures / 'cost_landscape.png']),
        ('regulation', ['regulation', '--trials', s['trials'], '--jobs', jobs, *common_args,
                        '--plot', figures / 'regulation.png']),
        ('regulation controller', ['regulation', '--trials', s['trials'], '--schedule',
                                   'controller', '--jobs', jobs, *common_args]),
        ('sqp-iterations', ['sqp-iterations', '--poses', s['poses'], '--jobs', jobs,
                            *common_args, '--plot', figures / 'sqp_iterations.png']),
        ('robustness', ['robustness', '--seeds', s['seeds'], '--jobs', jobs, *common_args,
                        '--plot', figures / 'robustness_lissajous.png']),
        ('aggressive', ['aggressive', '--jobs', jobs, *common_args, '--plot',
                        figures / 'aggressive.png']),
    ]
    for controller in common.CONTROLLERS:
        for horizon in (20, 30):
            runs.append((f'solve-time {controller} N={horizon} hpipm',
                         ['solve-time', '--controller', controller, '--horizon-steps', horizon,
                          '--steps', s['steps'], *common_args]))
    runs.append(('solve-time dq N=20 daqp', ['solve-time', '--controller', 'dq',
                                             '--horizon-steps', 20, '--qp-solver', 'daqp',
                                             '--steps', s['steps'], *common_args]))
    out = []
    for key, argv in runs:
        slug = key.replace(' ', '_').replace('=', '')
        out.append((key, [str(a) for a in argv] + ['--json', str(json_dir / f'{slug}.json')]))
    return out


def run(args):
    """Run the experiments and write the page."""
    from dq_nmpc_ros.experiments.__main__ import run_command
    out = Path(args.out)
    figures = Path(args.figures) if args.figures else out.parent / 'figures'
    json_dir = Path(args.json_dir or 'out/report')
    json_dir.mkdir(parents=True, exist_ok=True)
    size = 'full' if args.full else 'small'
    machine_before = common.machine_info()
    results, commands, durations, failures = {}, {}, {}, {}
    started = time.perf_counter()
    for key, argv in experiments(size, args.jobs, args.seed, figures, json_dir):
        if args.only and key.split()[0] not in args.only:
            continue
        print(f'== {key}: python -m dq_nmpc_ros.experiments {" ".join(argv)}', flush=True)
        t0 = time.perf_counter()
        command = 'python -m dq_nmpc_ros.experiments ' + shlex.join(argv)
        try:
            results[key] = run_command(argv)
        except Exception as error:  # noqa: BLE001 - report the failure on the page, go on
            failures[key] = f'{type(error).__name__}: {error}'[:300]
            print(f'!! {key} failed: {failures[key]}', flush=True)
        durations[key] = time.perf_counter() - t0
        commands[key] = command.replace(str(CHECKOUT) + '/', '')
    total = time.perf_counter() - started
    machine_after = common.machine_info()
    page = render(results, commands, durations, total, size, machine_before, machine_after,
                  out, figures, failures)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return {'page': str(out), 'size': size, 'total_s': total, 'durations_s': durations,
            'commands': commands, 'failures': failures,
            'results': {k: {kk: vv for kk, vv in v.items() if not kk.startswith('_')}
                        for k, v in results.items()}}


def table(result):
    """Where the page went and how long each experiment took."""
    rows = [[k, f'{v:.0f}'] for k, v in result['durations_s'].items()]
    return common.format_table(['experiment', 'seconds'], rows,
                               f'report ({result["size"]}): wrote {result["page"]} in '
                               f'{result["total_s"]:.0f} s')


# --- the page ------------------------------------------------------------------------------
def _timing_note(machine):
    """Whether the machine was busy before the run, judged by its 1-minute load average."""
    load = machine['load_average'][0]
    if load > 0.5 * machine['cores']:
        return (f'- **Timings may be inflated**: the machine was busy when the run started (load '
                f'{load:.2f} on {machine["cores"]} cores); the trials ran on all cores '
                '(`--jobs`), the solve-time runs one at a time after them.')
    return ('- The machine was otherwise idle when the run started (load average above); the '
            'trials ran on all cores (`--jobs`), the solve-time runs one at a time after them.')


def _speed_lines(machine, machine_after):
    """The speed probe and the host's steal over the run, where they were measured."""
    lines = []
    before, after = machine.get('speed_probe_ms'), machine_after.get('speed_probe_ms')
    if before is not None and after is not None:
        lines.append(f'- speed probe before/after (`common.speed_probe_ms`, a fixed single-'
                     f'threaded workload; lower is faster): {before:.0f} / {after:.0f} ms. '
                     'Wall times scale with it: compare it before comparing run times of two '
                     'machines.')
    steal = common.steal_fraction(machine.get('cpu_times'), machine_after.get('cpu_times'))
    if steal is not None:
        lines.append(f'- CPU time taken by the host during the run (steal): {100 * steal:.1f} %')
    return lines


def render(results, commands, durations, total, size, machine, machine_after, out, figures,
           failures=None):
    """The markdown page (str)."""
    from dq_nmpc_ros.controllers.config import ControllerConfig
    defaults = ControllerConfig()
    full_flag = ' --full' if size == 'full' else ''
    lines = [
        '# Simulation results: DQ-NMPC against the baseline NMPC',
        '',
        f'Generated by `python -m dq_nmpc_ros.experiments report{full_flag}` '
        f'on {datetime.datetime.now().strftime("%Y-%m-%d %H:%M")} ({size} size, '
        f'{total / 60:.1f} min). Every number below is what the code gave; where it '
        'disagrees with the paper, the text says so.',
        '',
        '## Machine',
        '',
        f'- CPU: {machine["cpu"]}, {machine["cores"]} logical cores',
        f'- load average before/after: {machine["load_average"]} / '
        f'{machine_after["load_average"]}',
        f'- {machine["platform"]}, Python {machine["python"]}, numpy {machine["numpy"]}, '
        f'CasADi {machine["casadi"]}',
        *_speed_lines(machine, machine_after),
        _timing_note(machine),
        '',
        '## Choices that apply everywhere',
        '',
        '- One weight set per controller, the `ControllerConfig` defaults, in every experiment '
        '(no per-experiment tuning):',
        f'  DQ-NMPC pose {list(defaults.dq.pose)}, twist {list(defaults.dq.twist)}, input '
        f'{list(defaults.dq.input)}; baseline position {list(defaults.baseline.position)}, '
        f'velocity {list(defaults.baseline.velocity)}, attitude '
        f'{list(defaults.baseline.attitude)}, rates {list(defaults.baseline.rates)}, input '
        f'{list(defaults.baseline.input)}. Horizon {defaults.horizon_s} s, N = '
        f'{defaults.horizon_steps}, SQP-RTI with HPIPM unless stated.',
        '- The vehicle is `paper_quad` (1 kg, thrust 0.2-42 N, torque ±0.45 N·m, rate limits '
        '10, 10, 4 rad/s). "Ideal model": the plant is the controller\'s rigid body with no '
        'motor lag; in `rates_thrust` mode a PX4-like rate PID sits between the NMPC and the '
        'body.',
        '- The paper says both controllers send thrust and body rates to a low-level rate '
        'controller, so `rates_thrust` is taken as the paper\'s input mode; `wrench` (thrust '
        'and torque applied directly) is also reported.',
        '',
    ]
    if 'cost-landscape' in results:
        _cost_section(lines, results['cost-landscape'], commands['cost-landscape'], figures, out)
    if 'regulation' in results:
        _regulation_section(lines, results['regulation'], commands['regulation'], figures, out)
    if 'regulation controller' in results:
        _regulation_schedule_section(lines, results['regulation controller'],
                                     commands['regulation controller'])
    if 'sqp-iterations' in results:
        _sqp_section(lines, results['sqp-iterations'], commands['sqp-iterations'], figures, out)
    if 'robustness' in results:
        _robustness_section(lines, results['robustness'], commands['robustness'], figures, out)
    if 'aggressive' in results:
        _aggressive_section(lines, results['aggressive'], commands['aggressive'], figures, out)
    timing = {k: v for k, v in results.items() if k.startswith('solve-time')}
    if timing:
        _timing_section(lines, timing, {k: commands[k] for k in timing})
    if failures:
        lines += ['## Experiments that failed', '',
                  'These raised an exception in the core code; they are reported, not hidden:',
                  '']
        lines += [f'- `{commands[k]}`: {v}' for k, v in failures.items()] + ['']
    lines += ['## Run times', '',
              common.markdown_table(['experiment', 'wall time (s)'],
                                    [[k, f'{v:.0f}'] for k, v in durations.items()]), '']
    return '\n'.join(lines) + '\n'


def _cost_section(lines, r, command, figures, out):
    ratio = r['slope_at_pi_over_max_slope']
    base = max(ratio['baseline roll (x)'], ratio['baseline yaw (z)'])
    dq = min(ratio['dq roll (x)'], ratio['dq yaw (z)'])
    _section_start(lines, '## Orientation cost against the rotation angle (Fig. "comparison")',
                   command)
    lines += [
        'The attitude terms of each OCP\'s own stage residual with the default weights, for a '
        'rotation error θ about a body axis. DQ-NMPC\'s `|½φ|²` grows like θ²; the baseline\'s '
        '`|sin(θ/2) n|²` has a slope proportional to sin θ.',
        '',
        f'- Slope at θ = π over the largest slope: DQ-NMPC {dq:.2f}, baseline {base:.2f}. '
        + ('**Agrees with the paper**: the baseline\'s cost flattens at large errors, '
           'DQ-NMPC\'s does not.' if base < 0.1 and dq > 0.9 else
           '**Disagrees with the paper\'s flattening claim** at these weights.'),
        '']
    _figure(lines, figures, out, 'cost_landscape.png', 'orientation cost')


def _robustness_section(lines, r, command, figures, out):
    from dq_nmpc_ros.experiments.robustness import HEADERS, entry, table_rows
    st = r['settings']
    _section_start(lines, '## Robustness (Table 3)', command)
    lines += [
        f'Circle (2 m radius) and Lissajous at {st["v_max_m_s"]} m/s peak speed, '
        f'{st["seeds"]} seeds each (noise {st["noise"]}, start offsets up to '
        f'{st["start_offset_m"]} m and {st["start_angle_rad"]} rad per axis), '
        f'{st["duration_s"]} s flights, metrics over t >= {st["metrics_after_s"]} s, '
        f'{st["scheme"]}. Drag: the model has none; the plant gets a nominal linear drag '
        f'{list(st["nominal_drag_n_s_m"])} N·s/m scaled by 1.78 (the paper gives no '
        'coefficients). Force (5, 5, 0) N world; moment (0.0141, 0.0141, 0) N·m body. '
        f'Rate of change: {r["du_definition"]}; it grows with the flight length, so compare its '
        'ratios, not its values, with the paper. RMSE: mean ± std over both trajectories '
        'and all seeds (the paper pools them the same way, as far as it says).',
        '']
    modes = list(dict.fromkeys(e['input_mode'] for e in r['scenarios']))
    modes.sort(key=lambda m: m != r['paper_input_mode'])
    for mode in modes:
        note = " (the paper's mode)" if mode == r['paper_input_mode'] else ''
        lines += [f'### Input mode `{mode}`{note}', '',
                  common.markdown_table(HEADERS, table_rows(r, mode)), '']
        names = list(dict.fromkeys(e['name'] for e in r['scenarios']))
        agree_ori = agree_pos = 0
        diffs = []
        from dq_nmpc_ros.experiments.robustness import PAPER_TABLE3, SCENARIO_LABELS
        for name in names:
            dq, base = entry(r, name, 'dq', mode), entry(r, name, 'baseline', mode)
            if dq is None or base is None or dq['ori_rmse_rad']['mean'] is None:
                continue
            paper = PAPER_TABLE3[name]
            here_ori = dq['ori_rmse_rad']['mean'] < base['ori_rmse_rad']['mean']
            here_pos = dq['pos_rmse_m']['mean'] < base['pos_rmse_m']['mean']
            paper_pos = paper['dq']['pos'][0] < paper['baseline']['pos'][0]
            agree_ori += here_ori
            agree_pos += here_pos == paper_pos
            if not here_ori:
                diffs.append(f'{SCENARIO_LABELS[name]}: the baseline\'s orientation RMSE is '
                             'lower here (the paper: DQ-NMPC lower)')
            if here_pos != paper_pos:
                diffs.append(f'{SCENARIO_LABELS[name]}: the lower position RMSE belongs to '
                             f'{"DQ-NMPC" if here_pos else "the baseline"} here, to '
                             f'{"DQ-NMPC" if paper_pos else "the baseline"} in the paper')
        lines += [f'DQ-NMPC has the lower orientation RMSE in {agree_ori} of {len(names)} '
                  f'scenarios (paper: all of them); the ordering of the position RMSE matches '
                  f'the paper in {agree_pos} of {len(names)}.', '']
        lines += [f'- {d}' for d in diffs] + ([''] if diffs else [])
    lines += ['Absolute values differ from the paper\'s: its simulator, trajectories\' '
              'dimensions, noise, rate controller and weights are not published in enough '
              'detail to reproduce; the ideal-model errors here are much smaller because the '
              'plant equals the model. Per-trajectory entries are in the JSON '
              '(`trajectory`: circle / lissajous / both).', '']
    _figure(lines, figures, out, 'robustness_lissajous.png', 'Lissajous tracking errors')


def _aggressive_section(lines, r, command, figures, out):
    _section_start(lines, '## Aggressive Lissajous (13.66 m/s, 4.2 g)', command)
    rows = []
    for c, f in r['controllers'].items():
        outcome = (f'diverged at {f["diverged_at_s"]:.2f} s' if f['diverged']
                   else 'flew the whole run')
        rows.append([common.LABELS[c], outcome, f['statuses'], _f(f['pos_rmse_m']),
                     _f(f['ori_rmse_rad']), _f(f['max_pos_err_m']), _f(f['max_speed_m_s'], 2),
                     _f(f['max_acceleration_g'], 2), _f(f['thrust_saturated_fraction'], 2),
                     f['inside_arena']])
    first = next(iter(r['controllers'].values()))
    lines += [
        f'`paper_trajectory(\'aggressive\')`: reference peaks '
        f'{first["reference_max_speed_m_s"]:.2f} m/s and '
        f'{first["reference_max_acceleration_g"]:.2f} g within the flown time; '
        f'{r["settings"]["duration_s"]} s, `{r["settings"]["input_mode"]}`, ideal model. Its '
        'flatness thrust (43.6 N peak) exceeds the 42 N bound and its body rates (about '
        '18 rad/s) the 10 rad/s limits, so exact tracking is impossible for this vehicle.',
        '',
        common.markdown_table(['', 'outcome', 'statuses', 'pos RMSE (m)', 'ori RMSE (rad)',
                               'max pos err (m)', 'max speed (m/s)', 'max acc (g)',
                               'thrust saturated', 'in arena'], rows), '']
    dq, base = r['controllers'].get('dq'), r['controllers'].get('baseline')
    if dq and base:
        def tracked(flight):
            return not flight['diverged'] and flight['max_pos_err_m'] < 1.0

        if tracked(dq) and not tracked(base):
            verdict = ('**Agrees with the paper**: DQ-NMPC tracks it with bounded error (max '
                       'position error below 1 m, no divergence); the baseline does not.')
        elif tracked(dq):
            verdict = ('**Differs from the paper**: both controllers tracked it here with '
                       'bounded error (the paper reports the baseline finding no feasible '
                       'solution); see the solver statuses for QP failures along the way.')
        else:
            verdict = ('**Differs from the paper**: DQ-NMPC did not track it with bounded error '
                       'here (max position error above 1 m or divergence).')
        lines += [verdict, '']
    _figure(lines, figures, out, 'aggressive.png', 'aggressive Lissajous')


def _timing_section(lines, timing, commands):
    lines += ['## Solve time of one RTI step', '',
              'Closed loop on the Lissajous at 4.68 m/s, timing only the controller\'s step '
              '(linearization + QP + bookkeeping), after a 200-step warm-up. Issue 3\'s target '
              'for DQ-NMPC at N = 20 with HPIPM: p50 <= 0.5 ms, p99 <= 1.0 ms. Wall-clock '
              'times; a loaded machine inflates them (see the load average under Machine).', '']
    rows = []
    for key, r in timing.items():
        s = r['step_ms']
        rows.append([common.LABELS[r['controller']], r['horizon_steps'], r['qp_solver'],
                     r['steps'], _f(s['p50']), _f(s['p90']), _f(s['p99']), _f(s['max']),
                     _f(r['linearization_ms']['p50']), _f(r['qp_ms']['p50'])])
    lines += [common.markdown_table(['', 'N', 'QP', 'steps', 'p50 ms', 'p90 ms', 'p99 ms',
                                     'max ms', 'linearization p50', 'QP p50'], rows), '']
    for key, r in timing.items():
        if r['controller'] == 'dq' and r['horizon_steps'] == 20 and r['qp_solver'] == 'hpipm':
            met = (r['step_ms']['p50'] <= 0.5 and r['step_ms']['p99'] <= 1.0)
            lines += [f'Target {"met" if met else "**not met**"} on this machine '
                      f'(p50 {r["step_ms"]["p50"]:.3f} ms, p99 {r["step_ms"]["p99"]:.3f} ms).',
                      '']
    lines += ['Commands:', '', '```'] + [commands[k] for k in timing] + ['```', '']
