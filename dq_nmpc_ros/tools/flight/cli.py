"""``python -m dq_nmpc_ros.tools.flight``: options, checks, the run and its exit code.

Exit codes: 0 success; 1 a node did not come up or died, or the flight failed (the message
shows the tail of the node's log); 2 bad options or files; 130 interrupted.
"""

import argparse
import json
import math
import signal
import sys
import threading
from pathlib import Path

from dq_nmpc_ros.common.config_io import read_yaml
from dq_nmpc_ros.tools.flight.errors import FlightError, Interrupted
from dq_nmpc_ros.tools.flight.plan import (
    BACKGROUND_NICE, CONTROL_PRIORITY, CONTROL_SLICE_MS, TRAJECTORIES, Plan,
)
from dq_nmpc_ros.tools.flight.run import Flight
from dq_nmpc_ros.tools.flight.soak import soak
from dq_nmpc_ros.tools.flight.summary import format_summary, nan_to_none

CONTROLLERS = ('dq', 'baseline')

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def build_parser():
    """Command-line options of ``python -m dq_nmpc_ros.tools.flight``."""
    parser = argparse.ArgumentParser(
        prog='python -m dq_nmpc_ros.tools.flight',
        description='Fly sim (or px4_sim + px4_bridge), reference and controller as ROS 2 '
                    'processes; record a bag; print the tracking and timing summary.')
    parser.add_argument('--trajectory', choices=TRAJECTORIES, default='circle',
                        help='trajectory of the mission "takeoff, --duration s of it, land" '
                             '(default circle)')
    parser.add_argument('--duration', type=float, default=None,
                        help='time (s) of the trajectory step (with --in-air: from the '
                             'reference start); needed unless --mission or --soak')
    parser.add_argument('--mission', default=None, metavar='FILE',
                        help='fly this mission file (or shipped name, config/missions) '
                             'instead of --trajectory')
    parser.add_argument('--arena', default=None, metavar='FILE',
                        help='arena file (or shipped name, config/arenas) of the controller '
                             'and the flight manager; default none')
    parser.add_argument('--in-air', action='store_true',
                        help='no flight manager: start in the air on the reference node\'s '
                             'trajectory and track it from the first odometry')
    parser.add_argument('--controller', choices=CONTROLLERS, default=None,
                        help='NMPC type (default: the parameter files\')')
    parser.add_argument('--rate', type=float, default=None, metavar='HZ',
                        help='controller timer mode at HZ (default: odometry-triggered, '
                             'with the rate cap)')
    parser.add_argument('--params', default=None, metavar='FILE',
                        help='ROS parameter file applied to every node after the shipped one')
    parser.add_argument('--bag', default=None, metavar='DIR',
                        help='bag folder to create (default out/flight-<time>/bag)')
    parser.add_argument('--json', default=None, metavar='FILE', help='write the summary here')
    parser.add_argument('--plot', default=None, metavar='FILE',
                        help='draw the flight from its bag (path, errors, commands, solve time, '
                             'disturbance) to FILE (.png, .pdf, .svg)')
    parser.add_argument('--px4', action='store_true',
                        help='fly through px4_bridge and the PX4-like MAVLink vehicle px4_sim')
    parser.add_argument('--soak', type=float, default=None, metavar='S',
                        help='soak for S seconds, cycling through the trajectories')
    parser.add_argument('--vehicle', default=None, metavar='NAME',
                        help='vehicle (shipped name or YAML file) for every process')
    parser.add_argument('--v-max', type=float, default=None, metavar='V',
                        help='circle speed / Lissajous peak speed (m/s)')
    parser.add_argument('--seed', type=int, default=None, help='plant noise seed')
    parser.add_argument('--skip', type=float, default=1.0, metavar='S',
                        help='seconds after each reference start left out of the metrics '
                             '(a flight first holds the start for 1 s, not counted either)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID of the flight (default: a random one in 1..100)')
    parser.add_argument('--ready-timeout', type=float, default=60.0, metavar='S',
                        help='how long each process may take to come up (s)')
    parser.add_argument('--background-nice', type=int, default=BACKGROUND_NICE, metavar='N',
                        help='niceness (0-19) added to the bag recorder and the reference '
                             f'node, off the control loop (default {BACKGROUND_NICE}; 0: none)')
    parser.add_argument('--pin-controller', action=argparse.BooleanOptionalAction,
                        default=True, help='run the controller alone on the last CPU and '
                        'every other process of the flight on the others (default: on with '
                        '>= 2 CPUs)')
    parser.add_argument('--control-slice-ms', type=float, default=CONTROL_SLICE_MS,
                        metavar='MS', help='scheduler slice (0.1-100 ms; Linux >= 6.12) of the '
                        'sim/px4 and controller processes, so that they preempt background '
                        f'work when woken (default {CONTROL_SLICE_MS:g}: the kernel\'s; a '
                        'fair-scheduler setting, so only with --control-priority 0)')
    parser.add_argument('--control-priority', type=int, default=CONTROL_PRIORITY, metavar='N',
                        help='SCHED_FIFO priority (1-99) of the sim/px4 and controller '
                        'processes; needs root or an rtprio limit >= N, else they run '
                        f'normally and the start-up line says so (default {CONTROL_PRIORITY}; '
                        '0: the normal policy)')
    return parser


def check_args(args):
    """Raise ValueError naming a bad option value (``args`` from :func:`build_parser`)."""
    if args.mission is not None and (args.soak is not None or args.in_air):
        raise ValueError('--mission is a whole flight: not with --soak or --in-air')
    if args.arena is not None and (args.soak is not None or args.in_air):
        raise ValueError('--arena needs the flight manager: not with --soak or --in-air')
    if args.soak is None and args.mission is None:
        if args.duration is None:
            raise ValueError('--duration is required (or --mission, or --soak)')
        if not (math.isfinite(args.duration) and args.duration > args.skip):
            raise ValueError(f'--duration must be a finite number > --skip ({args.skip} s), '
                             f'got {args.duration}')
    elif args.soak is not None and not (math.isfinite(args.soak) and args.soak >= 15.0):
        raise ValueError(f'--soak must be >= 15 s, got {args.soak}')
    if not (math.isfinite(args.skip) and args.skip >= 0.0):
        raise ValueError(f'--skip must be >= 0 s, got {args.skip}')
    if args.rate is not None and not (math.isfinite(args.rate) and 1.0 <= args.rate <= 1000.0):
        raise ValueError(f'--rate must be in [1, 1000] Hz, got {args.rate}')
    if args.v_max is not None and not (math.isfinite(args.v_max) and args.v_max > 0.0):
        raise ValueError(f'--v-max must be a positive speed (m/s), got {args.v_max}')
    if not (math.isfinite(args.ready_timeout) and args.ready_timeout > 0.0):
        raise ValueError(f'--ready-timeout must be positive, got {args.ready_timeout}')
    if not 0 <= args.background_nice <= 19:
        raise ValueError(f'--background-nice must be in [0, 19], got {args.background_nice}')
    if not (args.control_slice_ms == 0.0 or 0.1 <= args.control_slice_ms <= 100.0):
        raise ValueError(f'--control-slice-ms must be 0 or in [0.1, 100] ms, '
                         f'got {args.control_slice_ms}')
    if not 0 <= args.control_priority <= 99:
        raise ValueError(f'--control-priority must be 0 or in [1, 99], '
                         f'got {args.control_priority}')
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        raise ValueError(f'--domain-id must be in [0, 101], got {args.domain_id}')
    if args.params is not None:
        read_yaml(args.params)  # ValueError: missing file, bad YAML, not a mapping
    if args.bag is not None and Path(args.bag).exists():
        raise ValueError(f'--bag folder already exists: {args.bag}')


def install_signal_handlers():
    """Make SIGINT and SIGTERM raise :class:`Interrupted` (main thread only).

    Returns the previous handlers ({signal: handler}).
    """
    def handler(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    return previous


def main(argv=None):
    """Run a flight (or a soak) per ``argv``; print its summary; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_args(args)
        plan = Plan(args)
    except (ValueError, FileNotFoundError) as error:
        print(f'flight: {error}', file=sys.stderr)
        return EXIT_USAGE
    flight = Flight(plan)
    code = EXIT_OK
    summary = None
    previous = install_signal_handlers()
    try:
        try:
            summary = soak(flight) if args.soak is not None else flight.fly()
        except FlightError as error:
            print(f'flight: FAILED: {error}', file=sys.stderr)
            code = EXIT_FAILED
        except Interrupted as signame:
            print(f'flight: interrupted ({signame}); stopping every process', file=sys.stderr)
            code = EXIT_INTERRUPTED
    finally:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)  # the clean-up must not be interrupted
        try:
            flight.stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if summary is not None:
        # Read after the processes stopped: how fast this machine runs one thread (timings and
        # rates above scale with it; 18-20 ms on the README's VM type at its fastest).
        from dq_nmpc_ros.experiments.common import cpu_model, speed_probe_ms
        summary['speed_probe_ms'] = speed_probe_ms()
        summary['cpu_model'] = cpu_model()
        summary['scheduling'] = dict(flight.scheduling)
        if args.plot:
            summary['plot'] = flight.plot(args.plot)
        print(format_summary(summary), flush=True)
        if args.json:
            path = Path(args.json)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(nan_to_none(summary), indent=2) + '\n')
    return code
