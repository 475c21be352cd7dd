"""``python -m dq_nmpc_ros.experiments <subcommand>``: the paper's experiments and benchmarks.

Subcommands: ``track``, ``solve-time``, ``regulation``, ``sqp-iterations``,
``robustness``, ``aggressive``, ``cost-landscape`` and ``report``. Each one
prints a table at the end (beside the paper's numbers where the paper has
them), and takes ``--seed`` and ``--json FILE`` (plus ``--jobs`` and
``--plot FILE.png`` where they make sense). Run ``... <subcommand> --help``.

Each subcommand module provides ``NAME``, ``HELP``, ``add_arguments(parser)``,
``run(args) -> dict``, ``table(result) -> str`` and, if it plots,
``plot(result, path)``. Keys of the result starting with ``_`` (bulky time
series for the plots) are not written to the JSON.
"""

import argparse
import importlib
import shlex
import sys

from dq_nmpc_ros.experiments.common import machine_info, write_json

MODULES = ('track', 'solve_time', 'regulation', 'sqp_iterations', 'robustness', 'aggressive',
           'cost_landscape', 'report')


def _modules():
    return [importlib.import_module(f'dq_nmpc_ros.experiments.{name}') for name in MODULES]


def build_parser():
    """The argparse parser with one sub-parser per experiment."""
    parser = argparse.ArgumentParser(
        prog='python -m dq_nmpc_ros.experiments',
        description='Reproduce the DQ-NMPC paper\'s simulation results (offline simulator).')
    subparsers = parser.add_subparsers(dest='command', required=True, metavar='SUBCOMMAND')
    for module in _modules():
        sub = subparsers.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(module=module)
    return parser


def run_command(argv, quiet=False):
    """Parse ``argv`` (list of str, without the program name), run it and return its result.

    Writes ``--json`` and ``--plot`` if given, and prints the table unless ``quiet``.
    """
    argv = [str(a) for a in argv]
    args = build_parser().parse_args(argv)
    module = args.module
    result = module.run(args)
    result.setdefault('command', 'python -m dq_nmpc_ros.experiments ' + shlex.join(argv))
    result.setdefault('machine', machine_info())
    if getattr(args, 'plot', None) and hasattr(module, 'plot'):
        module.plot(result, args.plot)
    if args.json:
        write_json(args.json, {k: v for k, v in result.items() if not k.startswith('_')})
    if not quiet:
        print(module.table(result))
    return result


def main(argv=None):
    """Command-line entry point; returns the exit code (0 on success)."""
    run_command(sys.argv[1:] if argv is None else argv)
    return 0


if __name__ == '__main__':
    sys.exit(main())
