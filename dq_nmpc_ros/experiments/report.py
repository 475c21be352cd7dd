"""``report``: run every experiment and write docs/results.md with tables, figures and commands.

The default size fits about 15 minutes on 2 cores; ``--full`` runs the paper's
sizes (600 regulation trials, 20 SQP poses, 5 robustness seeds, 2000-step
timings). Each experiment runs through the same command line a reader would
type (the page lists those exact commands); the figures go to docs/figures/.
Statements comparing with the paper are computed from the numbers, not
written by hand.
"""

import datetime
import json
import shlex
import time
from pathlib import Path

from dq_nmpc_ros.experiments import common
from dq_nmpc_ros.experiments.report_page import render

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
    parser.add_argument('--reuse', action='store_true',
                        help='with --only: take the other experiments\' results from their JSON '
                             'in --json-dir (an earlier report run); the page names them')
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
        # Each formulation with the other's large-error Hessian (large_error_hessian auto
        # gives them different ones).
        ('regulation large-error gauss_newton',
         ['regulation', '--trials', s['trials'], '--jobs', jobs, '--controllers', 'dq',
          '--large-error-hessian', 'gauss_newton', *common_args]),
        ('regulation large-error exact_cost',
         ['regulation', '--trials', s['trials'], '--jobs', jobs, '--controllers', 'baseline',
          '--large-error-hessian', 'exact_cost', *common_args]),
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
    results, commands, durations, failures, reused = {}, {}, {}, {}, {}
    started = time.perf_counter()
    for key, argv in experiments(size, args.jobs, args.seed, figures, json_dir):
        if args.only and key.split()[0] not in args.only:
            if args.reuse:
                _reuse(key, Path(argv[argv.index('--json') + 1]), results, commands, reused)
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
                  out, figures, failures, reused)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return {'page': str(out), 'size': size, 'total_s': total, 'durations_s': durations,
            'commands': commands, 'failures': failures,
            'results': {k: {kk: vv for kk, vv in v.items() if not kk.startswith('_')}
                        for k, v in results.items()}}


def _reuse(key, path, results, commands, reused):
    """Load experiment ``key``'s result from ``path`` (its JSON of an earlier run), if any."""
    if not path.is_file():
        print(f'-- {key}: no earlier result at {path}; left out', flush=True)
        return
    result = json.loads(path.read_text())
    results[key] = result
    commands[key] = result.get('command', '').replace(str(CHECKOUT) + '/', '')
    machine = result.get('machine', {})
    reused[key] = (f'{datetime.datetime.fromtimestamp(path.stat().st_mtime):%Y-%m-%d %H:%M}, '
                   f'{machine.get("cpu", "unknown CPU")}')


def table(result):
    """Where the page went and how long each experiment took."""
    rows = [[k, f'{v:.0f}'] for k, v in result['durations_s'].items()]
    return common.format_table(['experiment', 'seconds'], rows,
                               f'report ({result["size"]}): wrote {result["page"]} in '
                               f'{result["total_s"]:.0f} s')
