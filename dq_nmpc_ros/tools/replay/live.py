"""``bag replay --live``: the same replay through a controller process.

A controller node (``python -m dq_nmpc_ros.ros.controller_node``) starts with the flight's
effective parameters (:mod:`.params`) plus ``use_sim_time: true`` (and, for a bag without
``flight/state``, ``wait_for_flight_manager: false`` when the node has that parameter), on a
fresh random ``ROS_DOMAIN_ID`` (or the one given) on loopback only, so that a replay never
publishes into the caller's ROS graph. ``bag record`` records its ``cmd/rates_thrust``,
``cmd/wrench``, ``controller/step`` and ``/diagnostics``; ``bag play --clock`` plays the
bag's odometry (remapped onto the controller's ``odom``), ``reference/trajectory``,
``reference/pose`` and, for a node that waits for a flight manager, ``flight/state``, at
``rate`` (the node's wall-clock limits scaled with it: :func:`live_parameters`). The newest
reference window recorded before the first odometry is delivered before the playback
starts (:func:`lead_bag`): the flight's controller, running before the recording began, had
it in force, while a fresh node reads a window after its next setpoint or at its watchdog's
tick. Every process is stopped at the end, also on an error. The node's setpoints are then compared
with the bag's recorded ones like an offline replay's; which odometry the node solved is
its own timing's choice (rate cap, queue, the machine's load), and the summary's
``skipped_odometry`` lists what it skipped. Failures raise RuntimeError (exit 1).
"""

import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dq_nmpc_ros.ros.node_config import CONTROLLER_RANGES
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES, ProcessGroup, ros_environment
from dq_nmpc_ros.ros.step_record import TOPIC_CONTROLLER_STEP
from dq_nmpc_ros.tools.bag_files import BagWriter, read_raw
from dq_nmpc_ros.tools.replay.bag_inputs import (
    DIAGNOSTICS_TOPIC, FLIGHT_STATE_TOPIC, GOAL_TOPIC, ODOMETRY_TOPICS, RATES_TOPIC,
    REFERENCE_TOPIC, WRENCH_TOPIC, FlightBag, StampIndex, missing_topic_error,
)
from dq_nmpc_ros.tools.replay.engine import Command
from dq_nmpc_ros.tools.replay.offline import (
    ReplayResult, base_summary, load_flight, percentiles, summarize,
)
from dq_nmpc_ros.tools.replay.params import CONTROLLER_NODE, write_params_file

#: Building and compiling the solver on a busy 2-core machine took up to a minute.
READY_TIMEOUT_S = 180.0
#: After the recorder subscribed: time for the subscriptions to match (s).
SETTLE_S = 1.0
#: After the player finished: time for the last setpoints to reach the recorder (s).
DRAIN_S = 1.0
RECORDED_TYPES = {RATES_TOPIC: 'geometry_msgs/msg/TwistStamped',
                  WRENCH_TOPIC: 'geometry_msgs/msg/WrenchStamped',
                  TOPIC_CONTROLLER_STEP: 'std_msgs/msg/Float64MultiArray',
                  DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray'}
P_WAIT_FOR_FLIGHT_MANAGER = 'wait_for_flight_manager'
#: The controller's parameters (s) measured on its wall clock, not the bag's.
WALL_CLOCK_SECONDS = ('odom_timeout_s', 'warm_start_reset_gap_s', 'flight_manager_timeout_s')


def _python_m(executable, *args):
    return [sys.executable, '-m', EXECUTABLE_MODULES[executable], *[str(a) for a in args]]


def live_parameters(config, bag, rate=1.0):
    """``(flat parameters, notes)`` of the replaying controller (see the module docstring).

    At ``rate`` != 1 the node's wall-clock limits follow the playback: its timeouts and
    the warm-start reset gap (:data:`WALL_CLOCK_SECONDS`) are divided by ``rate`` and the
    rate cap multiplied by it (within the parameters' ranges), so that a message the flight
    solved in time is solved in time again.
    """
    flat = dict(config.to_flat(), use_sim_time=True)
    notes = []
    if rate != 1.0:
        for name in WALL_CLOCK_SECONDS:
            if name in flat:
                low, high = CONTROLLER_RANGES.get(name, (0.0, math.inf))
                flat[name] = min(max(float(flat[name]) / rate, low), high)
        low, high = CONTROLLER_RANGES['rate_cap_hz']
        flat['rate_cap_hz'] = min(max(float(flat['rate_cap_hz']) * rate, low), high)
        notes.append(f'live at rate {rate:g}: the node\'s timeouts and reset gap divided by it, '
                     f'its rate cap multiplied by it')
    if P_WAIT_FOR_FLIGHT_MANAGER in flat and flat[P_WAIT_FOR_FLIGHT_MANAGER] and \
            not bag.has(FLIGHT_STATE_TOPIC):
        flat[P_WAIT_FOR_FLIGHT_MANAGER] = False
        notes.append(f'the bag has no {bag.name(FLIGHT_STATE_TOPIC)}: the node tracks from the '
                     f'first odometry ({P_WAIT_FOR_FLIGHT_MANAGER}: false)')
    return flat, notes


def lead_bag(bag, out):
    """A bag ``out`` with the newest reference window recorded before the first odometry.

    Returns ``out``, or None when no window precedes the odometry (the flight's controller
    then started with a hold, as the fresh node does).
    """
    if not bag.odometry:
        return None
    first_ns = min(o.bag_ns for o in bag.odometry)
    lead = None
    for row in read_raw(bag.path, [bag.name(REFERENCE_TOPIC)]):
        if row[2] >= first_ns:
            break
        lead = row
    if lead is None:
        return None
    with BagWriter(out) as writer:
        writer.write(*lead)
    return out


def live_commands(recording, config, vehicle):
    """``(commands, recorded FlightBag)``: the node's setpoints, with their step records."""
    live = FlightBag(recording).load(config, vehicle, need_odometry=False)
    records = StampIndex([_Record(r.odom_stamp_s, r) for _, r in live.steps])
    commands = []
    for setpoint in live.setpoints:
        found = records.find(setpoint.stamp_s)
        record = None if found is None else found.record
        commands.append(Command(
            setpoint.stamp_s, setpoint.stamp_ns, setpoint.thrust_n, setpoint.body_rates_rad_s,
            'unknown' if record is None else record.status,
            math.nan if record is None else record.solve_ms, False,
            'unknown' if record is None else record.reference_kind, np.full(17, math.nan),
            np.zeros(3)))
    return commands, live


@dataclasses.dataclass
class _Record:
    stamp_s: float
    record: object


def _tail(process, lines=15):
    return '\n'.join(process.log_text().splitlines()[-lines:])


def replay_live(bag_dir, params=None, controller=None, namespace='', odom_topic=None,
                tolerance=1e-6, rate=1.0, out_dir=None, domain_id=None, log=sys.stdout):
    """Replay ``bag_dir`` through a controller process; returns a ReplayResult.

    ``rate``: the playback rate (> 0); ``out_dir``: folder for the node's parameter file,
    the recording (``setpoints/``) and the logs (``logs/``), created (default: a new
    temporary folder); ``domain_id``: the processes' ROS_DOMAIN_ID (None: random in
    1-100); progress lines go to ``log``. Other arguments as
    :func:`~.offline.replay_bag`.
    """
    if not rate > 0:
        raise ValueError(f'--live-rate must be > 0, got {rate!r}')
    bag, config, vehicle, provenance = load_flight(bag_dir, params, controller, namespace,
                                                   odom_topic)
    if not bag.has(REFERENCE_TOPIC) and not bag.steps:
        raise missing_topic_error(bag.path, bag.name(REFERENCE_TOPIC),
                                  'the reference the controller tracked', bag.topics)
    out_dir = Path(out_dir) if out_dir is not None else \
        Path(tempfile.mkdtemp(prefix='dq_nmpc_ros-replay-live-'))
    out_dir.mkdir(parents=True, exist_ok=True)
    recording = out_dir / 'setpoints'
    if recording.exists():
        raise ValueError(f'{recording} exists already, not overwriting')
    flat, notes = live_parameters(config, bag, rate)
    params_file = write_params_file(out_dir / 'controller_params.yaml', {CONTROLLER_NODE: flat})
    played = [bag.odometry_topic] + [bag.name(t) for t in (REFERENCE_TOPIC, GOAL_TOPIC)
                                     if bag.has(t)]
    if flat.get(P_WAIT_FOR_FLIGHT_MANAGER) and bag.has(FLIGHT_STATE_TOPIC):
        played.append(bag.name(FLIGHT_STATE_TOPIC))
    remaps = [] if bag.odometry_topic == bag.name(ODOMETRY_TOPICS[0]) else \
        ['--remap', f'{bag.odometry_topic}:={bag.name(ODOMETRY_TOPICS[0])}']
    recorded = {bag.name(t): typename for t, typename in RECORDED_TYPES.items()}
    node_args = ['--ros-args', '--params-file', params_file]
    if bag.namespace:
        node_args += ['-r', f'__ns:={bag.namespace}']
    print(f'replay --live: logs and recording in {out_dir}', file=log, flush=True)
    started = time.perf_counter()
    with ProcessGroup(env=ros_environment(domain_id), log_dir=out_dir / 'logs') as group:
        node = group.start(_python_m('controller', *node_args), name='controller',
                           ready_pattern='controller ready', timeout_ready=READY_TIMEOUT_S)
        group.start(_python_m('bag', 'record', recording, '--topics', *recorded, '--types',
                              *[f'{t}={typename}' for t, typename in recorded.items()]),
                    name='record', ready_pattern=f'recording {bag.name(RATES_TOPIC)} ',
                    timeout_ready=60.0)
        time.sleep(SETTLE_S)
        lead = lead_bag(bag, out_dir / 'lead')
        if lead is not None:  # delivered (reliable) before the clock starts
            code = group.start(_python_m('bag', 'play', lead, '--wait-for-subscribers', 1,
                                         '--wait-timeout', 60), name='lead').wait(120.0)
            if code != 0:
                raise RuntimeError(f'bag play of the lead window exited with code {code}')
        player = group.start(_python_m('bag', 'play', bag.path, '--clock', '--rate', rate,
                                       '--topics', *played, *remaps, '--wait-for-subscribers',
                                       len(played), '--wait-timeout', 60), name='play')
        try:
            code = player.wait(timeout=bag.info['duration_s'] / rate + 120.0)
        except Exception as error:
            raise RuntimeError(f'bag play did not finish: {error}') from error
        if code != 0:
            raise RuntimeError(f'bag play exited with code {code}:\n{_tail(player)}')
        time.sleep(DRAIN_S)
        if not node.running():
            raise RuntimeError(f'the controller exited with code {node.returncode}:\n'
                               f'{_tail(node)}')
    commands, live = live_commands(recording, config, vehicle)
    summary = base_summary(bag, config, provenance, tolerance, 'live')
    summary.update(
        exact=False, missing={}, wall_s=time.perf_counter() - started,
        approximations=notes + ['live: the node\'s own timing (rate cap, queue, load) decides '
                                'which odometry it solves'],
        live={'out_dir': str(out_dir), 'recording': str(recording), 'rate': rate,
              'setpoints': len(commands), 'controller_log': str(node.log_path)})
    summarize(summary, commands, bag, [c.stamp_s for c in commands])
    if not live.steps:  # a node without controller/step: its diagnostics' per-step times
        summary['solve_ms'] = percentiles(diagnostics_solve_ms(live.diagnostics))
    return ReplayResult(summary, commands, bag, None, config, vehicle)


def diagnostics_solve_ms(diagnostics):
    """Every step's solve time (ms) listed in the controller's ``solver`` diagnostics."""
    times = []
    for _, name, values in diagnostics:
        if name.endswith(': solver'):
            times += [float(v) for v in values.get('solve_ms_window', '').split()]
    return times
