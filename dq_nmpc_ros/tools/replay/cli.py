"""``python -m dq_nmpc_ros.tools.bag replay BAG ...``: the command line (see the package).

Exit codes: 0 done (with ``--expect``: the replay matched); 1 a topic the replay needs is
missing (named, with the bag's topics), the replay parted from ``--expect`` by more than
``--tolerance`` (the first stamp and quantity named), or ``--live`` failed; 2 bad arguments,
parameters or a path that is not a bag.
"""

import json
import math
import sys
from pathlib import Path

from dq_nmpc_ros.tools.bag_files import BagError
from dq_nmpc_ros.tools.replay import DEFAULT_TOLERANCE

#: ``--expect recorded``: compare with the bag's own recorded commands.
EXPECT_RECORDED = 'recorded'
#: At most this many stamps are quoted in the printed summary.
QUOTED_STAMPS = 5


def add_parser(subparsers):
    """Add the ``replay`` subcommand to the bag tool's ``subparsers``."""
    rep = subparsers.add_parser(
        'replay', help='replay a flight\'s odometry and reference through the controller '
                       'and compare its commands with the recorded ones')
    rep.add_argument('bag_dir', type=Path)
    rep.add_argument('--params', type=Path, default=None, metavar='FILE',
                     help='ROS 2 parameter file over the flight\'s (params.yaml in the bag)')
    rep.add_argument('--controller', choices=('dq', 'baseline'), default=None)
    rep.add_argument('--json', type=Path, default=None, metavar='FILE')
    rep.add_argument('--plot', type=Path, default=None, metavar='FILE',
                     help='draw the flight and the replay (PNG, PDF, SVG)')
    rep.add_argument('--expect', default=None, metavar='FILE|recorded',
                     help='exit 1 when the replay parts from this expectation JSON '
                          '(or "recorded": the bag\'s commands) by more than --tolerance')
    rep.add_argument('--tolerance', type=float, default=DEFAULT_TOLERANCE,
                     help=f'N and rad/s (default {DEFAULT_TOLERANCE:g})')
    rep.add_argument('--record-expectation', type=Path, default=None, metavar='FILE',
                     help='write the replayed commands as an expectation JSON')
    rep.add_argument('--live', action='store_true',
                     help='through a controller process: bag play --clock, use_sim_time')
    rep.add_argument('--live-rate', type=float, default=1.0, metavar='FACTOR',
                     help='--live: playback rate (default 1)')
    rep.add_argument('--live-out', type=Path, default=None, metavar='DIR',
                     help='--live: folder for the recording and logs (default: a new '
                          'temporary folder, kept)')
    rep.add_argument('--live-domain-id', type=int, default=None, metavar='N',
                     help='--live: ROS_DOMAIN_ID of its processes (default: a random one in '
                          '1-100, never the caller\'s)')
    rep.add_argument('--namespace', default='', help='the vehicle\'s namespace (e.g. /quad1)')
    rep.add_argument('--odom-topic', default=None, metavar='TOPIC',
                     help='the odometry the controller solved (default odom or px4/odom)')
    return rep


def _number(value, unit='', digits=3):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    return f'{value:.{digits}g}{unit}'


def _stamps(stamps):
    shown = ', '.join(f'{s:.6f}' for s in stamps[:QUOTED_STAMPS])
    return shown + (', ...' if len(stamps) > QUOTED_STAMPS else '')


def format_summary(summary):
    """Human-readable lines of a replay summary (str)."""
    lines = [f'replay: {summary["bag"]} ({summary["mode"]}, '
             f'{"exact" if summary["exact"] else "approximate"})']
    lines += [f'  approximate: {reason}' for reason in summary['approximations']]
    params = summary['params']
    source = 'the bag\'s params.yaml' if params['source'] == 'bag' else \
        'the shipped config/controller.yaml (no params.yaml beside the bag)'
    lines.append(f'  controller {summary["controller"]}'
                 + (' (--controller)' if params['controller_type_override'] else '')
                 + f', parameters from {source}'
                 + (f' + {params["files"][-1]}' if len(params['files']) > 1 + (
                     params['source'] == 'bag') else ''))
    lines.append(f'  odometry {summary["odometry_topic"]}: {summary["odometry_messages"]} '
                 f'messages at {_number(summary["odometry_rate_hz"], " Hz", 4)}; '
                 f'{summary["steps_replayed"]} steps replayed ({summary["idle_steps"]} idle)')
    skipped = summary['skipped_odometry']
    if skipped['count']:
        lines.append(f'  the live run skipped {skipped["count"]} odometry messages: '
                     f'{_stamps(skipped["stamps_s"])} s')
    lines.append(f'  compared with the recorded commands: {summary["commands_compared"]} of '
                 f'{summary["commands_recorded"]}')
    if summary['commands_compared']:
        lines.append(f'    thrust: RMS {_number(summary["thrust_rms_diff_n"], " N")}, max '
                     f'{_number(summary["thrust_max_diff_n"], " N")}')
        rms = ', '.join(_number(v) for v in summary['rates_rms_diff_rad_s'])
        peak = ', '.join(_number(v) for v in summary['rates_max_diff_per_axis_rad_s'])
        lines.append(f'    body rates x, y, z: RMS {rms} rad/s, max {peak} rad/s')
        first = summary['first_divergence']
        lines.append(f'    first divergence (> {summary["tolerance"]:g}): ' + (
            'none' if first is None else
            f'{first["stamp_s"]:.6f} s, {first["quantity"]} replayed {first["replayed"]:.6g}'
            f', recorded {first["recorded"]:.6g}'))
    statuses = summary['statuses']
    lines.append(f'  statuses: replayed {statuses["replayed"]}'
                 + ('' if statuses['recorded'] is None else
                    f', recorded {statuses["recorded"]}, {statuses["mismatches"]} differ'))
    solve, recorded = summary['solve_ms'], summary['recorded_solve_ms']
    lines.append(f'  solve time p50 {_number(solve["p50"], " ms")}, p99 '
                 f'{_number(solve["p99"], " ms")}'
                 + ('' if not recorded or not recorded['samples'] else
                    f' (flight: p50 {_number(recorded["p50"], " ms")}, p99 '
                    f'{_number(recorded["p99"], " ms")})')
                 + f'; budget {_number(summary["budget_ms"], " ms")} (one odometry period), '
                   f'{summary["over_budget"]} steps over')
    if 'total_s' in summary:
        lines.append(f'  replay took {summary["wall_s"]:.2f} s ({summary["total_s"]:.2f} s with '
                     f'reading the bag and building the solver) for a '
                     f'{summary["bag_duration_s"]:.1f} s bag ({summary["cpu_model"]})')
    elif 'wall_s' in summary:
        lines.append(f'  live replay took {summary["wall_s"]:.1f} s for a '
                     f'{summary["bag_duration_s"]:.1f} s bag')
    return '\n'.join(lines)


def _expected_commands(args, result, read_expectation):
    from dq_nmpc_ros.tools.replay.bag_inputs import RATES_TOPIC, missing_topic_error
    from dq_nmpc_ros.tools.replay.offline import replayable_setpoints
    if args.expect != EXPECT_RECORDED:
        return read_expectation(args.expect)
    if not result.bag.setpoints:
        raise missing_topic_error(result.bag.path, result.bag.name(RATES_TOPIC),
                                  '--expect recorded compares with it', result.bag.topics)
    return replayable_setpoints(result)


def run(args, out=None):
    """Run the ``replay`` subcommand for parsed ``args``; returns the exit code.

    ``out``: where the summary goes (default ``sys.stdout``); errors go to ``sys.stderr``.
    """
    out = sys.stdout if out is None else out
    if not args.tolerance > 0:
        print(f'error: --tolerance must be > 0, got {args.tolerance}', file=sys.stderr)
        return 2
    from dq_nmpc_ros.tools.replay.bag_inputs import ReplayError
    from dq_nmpc_ros.tools.replay.compare import (
        check_expectation, expectation_document, read_expectation, write_expectation,
    )
    from dq_nmpc_ros.tools.replay.offline import replay_bag
    try:
        if args.live:
            from dq_nmpc_ros.tools.replay.live import replay_live
            result = replay_live(args.bag_dir, params=args.params, controller=args.controller,
                                 namespace=args.namespace, odom_topic=args.odom_topic,
                                 tolerance=args.tolerance, rate=args.live_rate,
                                 out_dir=args.live_out, domain_id=args.live_domain_id,
                                 log=out)
        else:
            result = replay_bag(args.bag_dir, params=args.params, controller=args.controller,
                                namespace=args.namespace, odom_topic=args.odom_topic,
                                tolerance=args.tolerance)
        code = 0
        if args.expect is not None:
            expected = _expected_commands(args, result, read_expectation)
            passed, message, stats = check_expectation(result.commands, expected,
                                                       args.tolerance)
            result.summary['expect'] = {'source': str(args.expect), 'passed': passed,
                                        'message': message, **stats}
            code = 0 if passed else 1
    except ReplayError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    except RuntimeError as error:  # --live: a process failed
        print(f'error: {error}', file=sys.stderr)
        return 1
    except (BagError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    print(format_summary(result.summary), file=out)
    if args.expect is not None:
        print(f'expect {args.expect}: {"passed" if code == 0 else "FAILED"}: '
              f'{result.summary["expect"]["message"]}', file=out)
    if args.record_expectation is not None:
        write_expectation(args.record_expectation, expectation_document(
            result.commands, args.bag_dir, result.summary['controller'],
            result.summary['params']))
        print(f'wrote {args.record_expectation} ({len(result.commands)} commands)', file=out)
    if args.plot is not None:
        from dq_nmpc_ros.tools.plots import plot_flight
        plot_flight(result.bag, args.plot, replay=result)
        print(f'wrote {args.plot}', file=out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_plain(result.summary), indent=1) + '\n')
        print(f'wrote {args.json}', file=out)
    return code


def _plain(value):
    """JSON-ready: nan/inf -> None, numpy -> Python."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, 'tolist'):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
