"""``python -m dq_nmpc_ros.tools.flight``: real closed-loop flights of separate ROS 2 processes.

The flights run the orchestrator as a subprocess (it starts the recorder, sim or px4_sim +
px4_bridge, controller and reference as processes of its own) on this test's own
``ROS_DOMAIN_ID`` with loopback-only discovery. Each test reaps every process the
orchestrator reported starting, even if the orchestrator itself had to be killed.

The 60 s soak is marked ``soak`` (deselect with ``-m "not soak"``). The offline tests at the
end check the orchestrator's pieces (command lines, metrics from a real rosbag2 file written
here) without ROS processes.
"""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_processes import fifo_allowed, kernel_has_custom_slices

from dq_nmpc_ros.ros.controller_diagnostics import format_window
from dq_nmpc_ros.tools.flight import cli, metrics
from dq_nmpc_ros.tools.flight import plan as flight_plan
from dq_nmpc_ros.tools.flight import run
from dq_nmpc_ros.tools.flight import summary as flight_summary
from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply

ROOT = Path(__file__).resolve().parent.parent
FLIGHT_KEYS = {'controller', 'trajectory', 'duration_s', 'pos_rmse_m', 'ori_rmse_rad',
               'control_rate_hz', 'latency_ms', 'stamp_latency_ms', 'step_ms', 'bag'}
SOAK_KEYS = {'duration_s', 'rss_mb', 'missed_ticks', 'ticks', 'step_ms', 'pos_rmse_m'}
#: A moderate circle (2 m radius at 1.5 m/s) that a 2-core machine shared with other work flies.
V_MAX = '1.5'
#: The phases of a whole flight, as flight/state reports them.
WHOLE_FLIGHT_PHASES = ['disarmed', 'armed', 'takeoff', 'mission', 'landing', 'landed',
                       'disarmed']
_PID_LINE = re.compile(r'flight: (\S+) up \(pid (\d+)[,)]')


def _alive(pid):
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat[stat.rindex(')') + 2] != 'Z'


def _reap(text):
    """Kill (group-wise) every child the orchestrator reported that is still alive."""
    survivors = []
    for name, pid in _PID_LINE.findall(text):
        pid = int(pid)
        if _alive(pid):
            survivors.append(name)
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    return survivors


def run_flight(env, *args, timeout=150.0, interrupt_after=None):
    """Run the orchestrator; returns (returncode, stdout, stderr); reaps its children.

    ``interrupt_after``: a regex; once stdout shows it, send SIGINT to the orchestrator.
    Asserts that no child it started outlives it.
    """
    argv = [sys.executable, '-m', 'dq_nmpc_ros.tools.flight', *map(str, args)]
    process = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    out_lines = []
    try:
        if interrupt_after is not None:
            pattern = re.compile(interrupt_after)
            deadline = time.monotonic() + timeout
            for line in process.stdout:
                out_lines.append(line)
                if pattern.search(line):
                    process.send_signal(signal.SIGINT)
                    break
                if time.monotonic() > deadline:
                    break
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGINT)
        try:
            stdout, stderr = process.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            stdout, stderr = process.communicate()
        survivors = _reap(''.join(out_lines) + stdout)
        pytest.fail(f'flight did not finish within {timeout} s (killed; reaped {survivors})\n'
                    f'{stdout}\n{stderr}')
    stdout = ''.join(out_lines) + stdout
    survivors = _reap(stdout)
    assert not survivors, f'processes outlived the orchestrator: {survivors}\n{stdout}'
    return process.returncode, stdout, stderr


def _domain(env):
    return env['ROS_DOMAIN_ID']


def _finite(value):
    return isinstance(value, (int, float)) and math.isfinite(value)


def _check_bag(bag, topics):
    """The bag opens with rosbags' own reader and holds messages on every topic."""
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        counts = {c.topic: 0 for c in reader.connections}
        for connection, _, _ in reader.messages():
            counts[connection.topic] += 1
        types = {c.topic: c.msgtype for c in reader.connections}
    for topic in topics:
        assert counts.get('/' + topic, 0) > 0, f'no messages on /{topic} in {bag}: {counts}'
        known = {**flight_plan.RECORDED_TOPICS, **flight_plan.PX4_TOPICS,
                 **flight_plan.WHOLE_FLIGHT_TOPICS, **flight_plan.ARENA_TOPICS}
        assert types['/' + topic] == known[topic]
    return counts


# --- real flights ----------------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_flight_circle(tmp_path, ros_domain_env):
    summary_path, bag = tmp_path / 'summary.json', tmp_path / 'bag'
    code, out, err = run_flight(
        ros_domain_env, '--trajectory', 'circle', '--duration', 8, '--v-max', V_MAX,
        '--json', summary_path, '--bag', bag, '--domain-id', _domain(ros_domain_env))
    assert code == 0, f'{out}\n{err}'
    summary = json.loads(summary_path.read_text())
    assert FLIGHT_KEYS <= set(summary), set(summary)
    assert summary['controller'] == 'dq' and summary['trajectory'] == 'circle'
    assert summary['duration_s'] == 8.0
    assert summary['bag'] == str(bag)
    assert 0.0 < summary['speed_probe_ms'] < 10_000.0
    assert summary['cpu_model'] and 'machine ' in out
    # What each process got, as its start-up line said (SCHED_FIFO where the kernel allows).
    controller = summary['scheduling']['controller']
    assert 'SCHED_FIFO 10' in controller and ('refused' in controller) != fifo_allowed(), \
        summary['scheduling']
    assert 'SCHED_FIFO' not in summary['scheduling']['recorder'], summary['scheduling']
    assert 'controller scheduling ' in out
    assert summary['pos_rmse_m'] < 0.05, summary
    assert summary['ori_rmse_rad'] < 0.1, summary
    # Odometry at 240 Hz with the 200 Hz cap: sane, not necessarily 200 Hz on a busy machine.
    assert 20.0 < summary['control_rate_hz'] <= 1.05 * 200.0, summary
    for key in ('latency_ms', 'stamp_latency_ms', 'step_ms'):
        p50, p99 = summary[key]['p50'], summary[key]['p99']
        assert _finite(p50) and _finite(p99) and 0.0 < p50 <= p99, summary
        # Pooled over every step of the flight (a few per diagnostics window would be ~20).
        assert summary[key]['samples'] > 0.5 * summary['ticks'], summary
    # From the stamp: also the sim's publish, DDS and the executor, so never below receipt's.
    for q in ('p50', 'p99'):
        assert summary['stamp_latency_ms'][q] >= summary['latency_ms'][q] - 0.05, summary
    assert 'stamp latency p50 / p99 (ms)' in out
    # Ground truth at 240 Hz over the 7 s scored: the niced recorder keeps up at least partly
    # on a 2-core machine shared with the FIFO control loop.
    assert summary['samples'] > 300, summary
    assert 'position RMSE (m)' in out and 'control rate (Hz)' in out
    _check_bag(bag, {**flight_plan.RECORDED_TOPICS, **flight_plan.WHOLE_FLIGHT_TOPICS})
    # The whole flight: from the floor, disarmed, and back.
    assert [p['name'] for p in summary['phases']] == WHOLE_FLIGHT_PHASES, summary['phases']
    assert all(p['start_s'] <= p['end_s'] for p in summary['phases'])
    takeoff, landing = summary['takeoff'], summary['landing']
    assert takeoff['setpoints_before_takeoff'] > 10, takeoff
    assert takeoff['max_thrust_before_takeoff_n'] <= takeoff['thrust_lower_bound_n'] + 1e-6, \
        takeoff
    assert takeoff['climb_speed_max_m_s'] <= 1.1 * takeoff['takeoff_speed_m_s'], takeoff
    assert 0.0 <= takeoff['overshoot_m'] < 0.1, takeoff
    assert landing == {'touchdown_speed_m_s': landing['touchdown_speed_m_s'], 'landed': True,
                       'disarmed': True}, landing
    assert 0.0 < landing['touchdown_speed_m_s'] <= 0.5, landing
    assert 0.0 <= summary['ground']['max_penetration_m'] <= 1e-3, summary['ground']
    assert summary['arena'] is None
    start, end = summary['trajectory_window_s']
    mission_phase = next(p for p in summary['phases'] if p['name'] == 'mission')
    assert mission_phase['start_s'] < start < end <= mission_phase['end_s'] + 0.5
    assert 'phase takeoff' in out and 'touchdown speed (m/s)' in out


@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_flight_px4_chain(tmp_path, ros_domain_env):
    summary_path, bag = tmp_path / 'summary.json', tmp_path / 'bag'
    code, out, err = run_flight(
        ros_domain_env, '--px4', '--trajectory', 'circle', '--duration', 6, '--v-max', V_MAX,
        '--json', summary_path, '--bag', bag, '--domain-id', _domain(ros_domain_env))
    assert code == 0, f'{out}\n{err}'
    summary = json.loads(summary_path.read_text())
    assert FLIGHT_KEYS <= set(summary)
    assert summary['truth_topic'] == 'px4/odom'
    assert summary['pos_rmse_m'] < 0.05, summary
    link = summary['link']
    assert set(link) >= {'setpoint_rate_hz', 'thrust_clamps', 'offboard', 'armed'}
    assert link['offboard'] is True and link['armed'] is True, link
    assert link['setpoint_rate_hz'] > 2.0 and link['thrust_clamps'] == 0, link
    assert 'MAV_RESULT_ACCEPTED' in out
    _check_bag(bag, ['px4/odom', 'cmd/rates_thrust', 'reference/trajectory', 'diagnostics'])


@pytest.mark.ros
def test_bad_params_file_fails_with_the_node_log(tmp_path, ros_domain_env):
    params = tmp_path / 'bad.yaml'
    params.write_text('controller:\n  ros__parameters:\n    nmpc:\n      horizon_steps: -3\n')
    summary_path = tmp_path / 'summary.json'
    code, out, err = run_flight(
        ros_domain_env, '--trajectory', 'hover', '--duration', 5, '--params', params,
        '--json', summary_path, '--bag', tmp_path / 'bag', '--domain-id',
        _domain(ros_domain_env), timeout=90.0)
    assert code == cli.EXIT_FAILED, f'{out}\n{err}'
    assert 'controller did not come up' in err, err
    assert 'horizon_steps' in err and 'refusing to start' in err, err  # the log's tail
    assert not summary_path.exists()


@pytest.mark.ros
def test_sigint_stops_every_process(tmp_path, ros_domain_env):
    summary_path = tmp_path / 'summary.json'
    code, out, err = run_flight(
        ros_domain_env, '--trajectory', 'hover', '--duration', 60, '--json', summary_path,
        '--bag', tmp_path / 'bag', '--domain-id', _domain(ros_domain_env),
        interrupt_after=r'flight: flying mission hover', timeout=90.0)
    assert code == cli.EXIT_INTERRUPTED, f'{out}\n{err}'
    assert 'interrupted' in err
    names = {name for name, _ in _PID_LINE.findall(out)}
    assert names >= {'recorder', 'sim', 'controller', 'flight_manager'}, out
    assert not summary_path.exists()
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()  # the recorder closed its bag


@pytest.mark.ros
@pytest.mark.soak
def test_soak_60_s(tmp_path, ros_domain_env):
    summary_path = tmp_path / 'soak.json'
    code, out, err = run_flight(
        ros_domain_env, '--soak', 60, '--v-max', V_MAX, '--json', summary_path,
        '--bag', tmp_path / 'bag', '--domain-id', _domain(ros_domain_env), timeout=200.0)
    assert code == 0, f'{out}\n{err}'
    summary = json.loads(summary_path.read_text())
    assert SOAK_KEYS <= set(summary), set(summary)
    assert 58.0 <= summary['duration_s'] <= 85.0, summary['duration_s']  # + node start-ups
    rss = summary['rss_mb']
    assert {'sim', 'controller', 'reference', 'recorder'} <= set(rss['per_process'])
    assert rss['start'] > 100.0 and rss['end'] > 100.0, rss
    assert rss['end'] - rss['start'] < max(50.0, 0.1 * rss['start']), rss
    for name, entry in rss['per_process'].items():
        assert entry['end'] - entry['start'] < 30.0, (name, entry)
    assert isinstance(summary['ticks'], int) and summary['ticks'] > 60 * 20, summary
    assert isinstance(summary['missed_ticks'], int) and summary['missed_ticks'] >= 0
    p50, p99 = summary['step_ms']['p50'], summary['step_ms']['p99']
    assert _finite(p50) and _finite(p99) and 0.0 < p50 <= p99
    assert len(summary['step_ms_windows']) >= 6
    # Tracking in the air over a minute: bounded (it diverges otherwise), on a busy machine.
    assert _finite(summary['pos_rmse_m']) and summary['pos_rmse_m'] < 0.5, summary
    flown = [s['trajectory'] for s in summary['segments']]
    assert flown[:3] == ['circle', 'transition to lissajous', 'lissajous'], flown


# --- offline: options, command lines, metrics ------------------------------------------------
def _plan(*argv):
    args = cli.build_parser().parse_args(list(argv))
    cli.check_args(args)
    return flight_plan.Plan(args)


def _pairs(argv, flag):
    return [argv[i + 1] for i, a in enumerate(argv) if a == flag]


def test_usage_errors_exit_2(tmp_path, capsys):
    assert cli.main(['--trajectory', 'circle']) == cli.EXIT_USAGE
    assert '--duration is required' in capsys.readouterr().err
    missing = tmp_path / 'missing.yaml'
    assert cli.main(['--duration', '5', '--params', str(missing)]) == cli.EXIT_USAGE
    assert str(missing) in capsys.readouterr().err
    (tmp_path / 'bag').mkdir()
    assert cli.main(['--duration', '5', '--bag', str(tmp_path / 'bag')]) == \
        cli.EXIT_USAGE
    assert 'already exists' in capsys.readouterr().err
    assert cli.main(['--duration', '5', '--rate', '0']) == cli.EXIT_USAGE
    assert '--rate' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('reference: [unclosed\n')
    assert cli.main(['--duration', '5', '--params', str(bad)]) == cli.EXIT_USAGE
    assert 'invalid YAML' in capsys.readouterr().err


def test_command_lines(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('controller:\n  ros__parameters:\n    rate_cap_hz: 150.0\n')
    plan = _plan('--in-air', '--trajectory', 'circle', '--duration', '5', '--controller',
                 'baseline', '--rate', '150', '--params', str(params), '--seed', '7',
                 '--bag', str(tmp_path / 'bag'))
    controller = plan.controller_argv()
    assert controller[:3] == [sys.executable, '-m', 'dq_nmpc_ros.ros.controller_node']
    files = _pairs(controller, '--params-file')
    assert files[0].endswith('config/controller.yaml') and files[1] == str(params)
    overrides = _pairs(controller, '-p')
    assert 'nmpc.controller_type:=baseline' in overrides
    assert 'trigger:=timer' in overrides and 'timer_rate_hz:=150.0' in overrides
    assert 'wait_for_flight_manager:=false' in overrides  # --in-air: no flight manager
    assert plan.rate_cap_hz == 150.0  # read from the user's file
    [(name, sim, ready)] = plan.vehicle_processes()
    assert name == 'sim' and re.search(ready, 'sim ready: ...')
    sim_overrides = _pairs(sim, '-p')
    assert 'initial_position:=[2.0,0.0,1.5]' in sim_overrides  # the circle's start
    assert 'plant.seed:=7' in sim_overrides and 'vehicle:=paper_quad' in sim_overrides
    reference = _pairs(plan.reference_argv('circle'), '-p')
    assert 'trajectory:=circle' in reference
    recorder = plan.recorder_argv()
    assert recorder[3:5] == ['record', str(tmp_path / 'bag')]
    assert 'sim/ground_truth=nav_msgs/msg/Odometry' in recorder


def test_whole_flight_command_lines_and_mission(tmp_path):
    # The main job: the sim on its floor, disarmed, below the circle's start; the controller
    # waits for the manager's phases; the manager flies the mission built from the options.
    plan = _plan('--trajectory', 'circle', '--duration', '8', '--v-max', '1.5',
                 '--bag', str(tmp_path / 'bag'))
    assert plan.whole and plan.start_position == [2.0, 0.0, 0.0]
    [(_, sim, _)] = plan.vehicle_processes()
    sim_overrides = _pairs(sim, '-p')
    for override in ('start_armed:=false', 'plant.ground.enabled:=true',
                     'initial_position:=[2.0,0.0,0.0]'):
        assert override in sim_overrides, sim_overrides
    assert 'wait_for_flight_manager:=true' in _pairs(plan.controller_argv(), '-p')
    manager = plan.manager_argv()
    assert manager[:3] == [sys.executable, '-m', 'dq_nmpc_ros.ros.flight_manager_node']
    mission_file = tmp_path / 'bag-logs' / 'mission.yaml'
    assert f'mission_file:={mission_file}' in _pairs(manager, '-p')
    assert not any(o.startswith('arena_file') for o in _pairs(manager, '-p'))
    from dq_nmpc_ros.mission.mission import load_mission
    mission = load_mission(mission_file)
    assert [type(step).__name__ for step in mission.steps] == ['TakeoffStep', 'TrajectoryStep',
                                                               'LandStep']
    assert (mission.steps[1].name, mission.steps[1].duration_s,
            mission.steps[1].v_max_m_s) == ('circle', 8.0, 1.5)
    assert {'flight/state', 'flight/step', 'vehicle/armed', 'controller/step'} <= \
        set(plan.topics)
    assert 'predicted_path' not in plan.topics
    # With an arena: both nodes read the same file, and the prediction is recorded.
    arena = ROOT / 'config' / 'arenas' / 'paper.yaml'
    plan = _plan('--trajectory', 'aggressive', '--duration', '5', '--arena', str(arena),
                 '--px4', '--bag', str(tmp_path / 'agg'))
    assert f'arena_file:={arena}' in _pairs(plan.controller_argv(), '-p')
    manager = _pairs(plan.manager_argv(), '-p')
    assert f'arena_file:={arena}' in manager and 'arm_service:=px4_bridge/arm' in manager
    assert 'offboard_service:=px4_bridge/offboard' in manager
    assert 'predicted_path' in plan.topics
    (_, px4_sim, _), _ = plan.vehicle_processes()
    start = px4_sim.index('--initial-position') + 1
    assert px4_sim[start:start + 3] == ['0.0', '0.0', '0.0']  # on the floor


def test_a_mission_outside_the_arena_is_refused_before_anything_starts(tmp_path, capsys):
    # The shipped circle (2 m radius) does not fit the paper arena's 4.5 m less the margins.
    code = cli.main(['--mission', 'circle', '--arena', 'paper', '--bag', str(tmp_path / 'b')])
    assert code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert 'mission step 2/3 trajectory circle leaves the arena' in err, err
    assert 'y = 1.7' in err and 'max 2.25 m - margin 0.5 m' in err, err
    assert not (tmp_path / 'b').exists()
    for argv, message in ((['--mission', 'circle', '--soak', '20'], '--mission is a whole'),
                          (['--in-air', '--duration', '5', '--arena', 'paper'],
                           '--arena needs the flight manager'),
                          (['--mission', 'no_such_mission'], 'no mission file'),
                          (['--duration', '5', '--arena', 'no_such_arena'], 'no arena file')):
        assert cli.main(argv) == cli.EXIT_USAGE, argv
        assert message in capsys.readouterr().err, argv


def _children_report(bag, option, report, word):
    """Start ``report`` as the flight's recorder, reference, sim and controller (with the
    flight's ``option``); ``{name: the words after word}`` of the line each prints."""
    flight = run.Flight(_plan('--duration', '5', '--bag', str(bag), *option),
                        out=open(os.devnull, 'w'))
    try:
        processes = flight.start_all([(name, report, f'^{word} ') for name in (
            'recorder', 'reference', 'sim', 'controller')])
        return {p.name: p.wait_for_line(f'^{word} ').split()[1:] for p in processes}
    finally:
        flight.stop()


def test_background_processes_start_niced(tmp_path):
    # The recorder and the reference node (off the control loop) get --background-nice (default
    # 10; not the recorder beside a SCHED_FIFO loop); the sim and the controller keep the
    # caller's priority, and get the
    # --control-slice-ms scheduler slice (default none; when the kernel has custom slices).
    # A real child reports both.
    base = os.getpriority(os.PRIO_PROCESS, 0)
    # The sim and the controller run SCHED_FIFO at --control-priority (default 10) where the
    # kernel allows it, the others normally.
    report = [sys.executable, '-c', 'import os; from dq_nmpc_ros.ros.scheduling import '
              'get_slice_ns as s, get_fifo_priority as f; print("nice", os.getpriority(0, 0), '
              's(), f(), flush=True)']
    default_slice = None
    allowed = fifo_allowed()
    for option, expected, slice_ns, fifo in (
            ((), 10, None, '10'),
            (('--background-nice', '4', '--control-slice-ms', '0.3', '--control-priority',
              '0'), 4, 300_000, 'None'),
            (('--background-nice', '0', '--control-slice-ms', '0.1', '--control-priority',
              '30'), 0, 100_000, '30')):
        lines = _children_report(tmp_path / f'bag{expected}', option, report, 'nice')
        fifo = fifo if allowed else 'None'
        assert {name: line[2] for name, line in lines.items()} == {
            'recorder': 'None', 'reference': 'None', 'sim': fifo, 'controller': fifo}, option
        niceness = {name: int(line[0]) for name, line in lines.items()}
        recorder = base if fifo != 'None' else min(19, base + expected)  # FIFO: not niced
        assert niceness == {'recorder': recorder,
                            'reference': min(19, base + expected), 'sim': base,
                            'controller': base}, (option, niceness)
        slices = {name: line[1] for name, line in lines.items()}
        default_slice = slices['recorder']
        assert slices['reference'] == default_slice, slices
        if fifo != 'None':  # a slice is a SCHED_OTHER setting; SCHED_FIFO replaces it
            assert slices['sim'] == slices['controller'] == 'None', (option, slices)
        elif slice_ns is None or kernel_has_custom_slices():
            expected_slice = default_slice if slice_ns is None else str(slice_ns)
            assert slices['sim'] == slices['controller'] == expected_slice, (option, slices)
    # --pin-controller (default): the controller alone on the last CPU, the sim on the others;
    # the background processes too, unless the loop runs SCHED_FIFO (then on every CPU).
    available = sorted(os.sched_getaffinity(0))
    report = [sys.executable, '-c', 'import os; print("cpus", *sorted(os.sched_getaffinity(0)))']
    rest = [str(c) for c in available[:-1]]
    every = [str(c) for c in available] if fifo_allowed() else rest  # beside a FIFO loop
    for option, expected in (((), {'recorder': every, 'reference': every, 'sim': rest,
                                   'controller': [str(available[-1])]}),
                             (('--no-pin-controller',), None)):
        cpus = _children_report(tmp_path / f'bag-{len(option)}', option, report, 'cpus')
        if expected is None or len(available) < 2:
            expected = dict.fromkeys(cpus, [str(c) for c in available])
        assert cpus == expected, (option, cpus)
    with pytest.raises(ValueError, match='--background-nice'):
        _plan('--duration', '5', '--background-nice', '20')
    with pytest.raises(ValueError, match='--control-slice-ms'):
        _plan('--duration', '5', '--control-slice-ms', '0.05')
    for bad in ('-1', '100'):
        with pytest.raises(ValueError, match='--control-priority'):
            _plan('--duration', '5', '--control-priority', bad)


def test_monitor_stops_following_the_streams_after_bring_up(ros_domain_env):
    # After bring-up the flight's own node leaves the 200-240 Hz streams (its DDS threads would
    # wake for each message); a soak keeps the vehicle's odometry for its goals.
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from ros_helpers import Probe

    from dq_nmpc_ros.ros.qos import SENSOR_QOS
    from dq_nmpc_ros.tools.flight.monitor import Monitor

    with Probe(ros_domain_env) as probe:
        setpoints = probe.publisher('cmd/rates_thrust', TwistStamped, SENSOR_QOS)
        truth = probe.publisher('sim/ground_truth', Odometry, SENSOR_QOS)
        monitor = Monitor('sim/ground_truth')
        try:
            def counts():
                return setpoints.get_subscription_count(), truth.get_subscription_count()

            probe.wait_for(lambda: counts() == (1, 1), 10.0, 'the monitor subscribing')
            monitor.stop_following(truth=False)
            probe.wait_for(lambda: counts() == (0, 1), 10.0, 'setpoints left, truth kept')
            monitor.stop_following()
            monitor.stop_following()  # idempotent
            probe.wait_for(lambda: counts() == (0, 0), 10.0, 'both left')
        finally:
            monitor.close()


def test_px4_command_lines(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('px4_bridge:\n  ros__parameters:\n    vehicle: paper_quad\n'
                      '    thrust_map:\n      hover_thrust_normalized: 0.45\n')
    plan = _plan('--px4', '--in-air', '--trajectory', 'lissajous', '--duration', '5',
                 '--v-max', '1.5',
                 '--bag', str(tmp_path / 'bag'), '--params', str(params), '--seed', '3')
    assert plan.log_dir == tmp_path / 'bag-logs'
    assert _pairs(plan.controller_argv(), '-r') == ['odom:=px4/odom']
    (sim_name, sim, _), (bridge_name, bridge, ready) = plan.vehicle_processes()
    assert (sim_name, bridge_name) == ('px4_sim', 'px4_bridge')
    url = _pairs(sim, '--url')[0]
    port = int(url.rsplit(':', 1)[1])
    assert url == f'udpout:127.0.0.1:{port}'
    assert f'url:=udpin:127.0.0.1:{port}' in _pairs(bridge, '-p')
    start = sim.index('--initial-position') + 1
    assert sim[start:start + 3] == ['0.0', '0.0', '1.5']  # the Lissajous start
    assert 'v_max_m_s:=1.5' in _pairs(plan.reference_argv('lissajous'), '-p')
    assert _pairs(sim, '--seed') == ['3'] and not _pairs(sim, '--sim-params')
    # The user's thrust map goes to the bridge only: px4_sim has its own motors.
    assert str(params) in _pairs(bridge, '--params-file')
    assert not _pairs(sim, '--bridge-params') and not _pairs(sim, '--params')
    assert plan.truth_topic == 'px4/odom' and 'px4/odom' in plan.topics


def _circle_window(stamp, count=31, dt=0.06, radius=2.0, speed=2.0):
    """A MultiDOFJointTrajectory window of a circle (yaw = phase) from ``stamp`` (s)."""
    from dq_nmpc_ros.ros.conversions import samples_to_trajectory
    from dq_nmpc_ros.trajectories.flatness import ReferenceSamples

    times = stamp + dt * np.arange(count)
    phase = speed / radius * times
    position = np.column_stack([radius * np.cos(phase), radius * np.sin(phase),
                                np.full(count, 1.5)])
    rotation = np.array([quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), p) for p in phase])
    zeros = np.zeros((count, 3))
    samples = ReferenceSamples(time_s=times, position=position, velocity=zeros,
                               acceleration=zeros, rotation=rotation, body_rates=zeros,
                               angular_acceleration=zeros, thrust_n=np.ones(count),
                               torque_n_m=zeros)
    return samples_to_trajectory(samples, stamp)


def test_tracking_metrics_from_a_real_bag(tmp_path):
    """Truth offset by 0.1 m and rotated by 0.05 rad from the circle gives those RMSEs."""
    from dq_nmpc_ros.tools.bag_files import write_bag
    from dq_nmpc_ros.ros.conversions import state_to_odometry
    from dq_nmpc_ros.ros.diagnostic_messages import diagnostic_array

    t0, offset, tilt = 1000.0, np.array([0.0, 0.0, 0.1]), 0.05
    tilt_q = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), tilt)
    messages = []
    for k in range(100):  # reference windows at 50 Hz over 2 s
        stamp = t0 + 0.02 * k
        messages.append(('reference/trajectory', None, int(stamp * 1e9), _circle_window(stamp)))
    for k in range(480):  # ground truth at 240 Hz
        t = t0 + k / 240.0
        phase = t
        yaw_q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), phase)
        state = np.concatenate([[2.0 * np.cos(phase), 2.0 * np.sin(phase), 1.5] + offset,
                                np.zeros(3), quat_multiply(yaw_q, tilt_q), np.zeros(3)])
        messages.append(('sim/ground_truth', None, int(t * 1e9), state_to_odometry(t, state)))
        messages.append(('odom', None, int(t * 1e9), state_to_odometry(t, state)))
    windows = []
    for k in range(4):  # controller diagnostics at 2 Hz: 90 ticks per 0.5 s window
        t = t0 + 0.5 * (k + 1)
        latency = 0.5 + 0.01 * np.arange(90) + (5.0 if k == 3 else 0.0) * (np.arange(90) < 3)
        values = {'solve_ms_p50': 1.0 + k, 'solve_ms_p99': 2.0 + k, 'latency_ms_p50': 0.5,
                  'latency_ms_p99': float(np.percentile(latency, 99)), 'control_rate_hz': 180.0,
                  'setpoints_published': 90 * (k + 1),
                  'latency_ms_window': format_window(latency)}
        windows.append(latency)
        messages.append(('diagnostics', None, int(t * 1e9),
                         diagnostic_array(t, '/controller: solver', '/', 'ok', 'tracking',
                                          values)))
    messages.sort(key=lambda m: m[2])
    bag = tmp_path / 'bag'
    write_bag(bag, messages)

    data = metrics.FlightData(bag, 'sim/ground_truth', 'paper_quad')
    pos_err, ori_err = data.tracking_errors(t0 + 0.5, t0 + 2.0)
    assert pos_err.size > 300
    np.testing.assert_allclose(pos_err, 0.1, atol=2e-3)  # window interpolation error only
    np.testing.assert_allclose(ori_err, tilt, atol=2e-3)
    assert data.input_rate_hz(t0, t0 + 2.0) == pytest.approx(240.0, rel=1e-6)
    statuses = data.statuses('controller', key='solve_ms_p50')
    assert len(statuses) == 4
    percentiles = metrics.window_percentiles(statuses, 'solve_ms_p50', 'solve_ms_p99')
    assert percentiles['p50'] == pytest.approx(2.5)
    assert 4.0 < percentiles['p99'] <= 5.0
    # Pooled: the percentiles of all 360 steps (3 slow ones: under 1 %), not of the windows'.
    pooled = metrics.step_percentiles(statuses, 'latency_ms_window', 'latency_ms_p50',
                                      'latency_ms_p99')
    everything = np.concatenate(windows)
    assert pooled['samples'] == 360
    assert pooled['p50'] == pytest.approx(np.percentile(everything, 50), abs=0.006)
    assert pooled['p99'] == pytest.approx(np.percentile(everything, 99), abs=0.006)
    assert pooled['p99'] < 1.5 < 5.0 < pooled['p99_windows']  # the worst window's p99
    # A controller without the windows' lists: the windows' percentiles.
    older = metrics.step_percentiles(statuses, 'solve_ms_window', 'solve_ms_p50',
                                     'solve_ms_p99')
    assert (older['p50'], older['p99'], older['samples']) == (
        percentiles['p50'], percentiles['p99'], 0)
    # 90 ticks per 0.5 s window where 200 Hz would give 100: 10 missed per interval.
    ticks, missed, source = metrics.missed_ticks(statuses, 200.0)
    assert (ticks, missed, source) == (270, 30, 'estimated')
    ticks, missed, _ = metrics.missed_ticks(statuses, 180.0)
    assert missed == 0


def test_summary_table_and_json_values():
    summary = {'controller': 'dq', 'trajectory': 'circle', 'duration_s': 8.0,
               'pos_rmse_m': 0.01, 'ori_rmse_rad': float('nan'), 'control_rate_hz': 199.0,
               'latency_ms': {'p50': 1.0, 'p99': 3.0}, 'step_ms': {'p50': 0.5, 'p99': 2.0},
               'bag': 'out/bag'}
    table = flight_summary.format_summary(summary)
    assert 'position RMSE (m)' in table and '0.01' in table and 'n/a' in table
    assert 'speed probe' not in table
    assert 'machine speed probe (ms)  21.5' in flight_summary.format_summary({**summary,
                                                                     'speed_probe_ms': 21.5})
    assert flight_summary.nan_to_none(summary)['ori_rmse_rad'] is None
    json.dumps(flight_summary.nan_to_none(summary), allow_nan=False)
