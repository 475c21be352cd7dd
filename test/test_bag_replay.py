"""``bag replay``: a flight's bag through the controller, compared with what was flown.

Real rosbag2 files: the committed bag (``test/data/circle_bag``: its ``controller/step``
records make the replay exact), bags that ``scripts/make_test_bag.py``'s closed loop writes
with odometry the controller skipped and an idle stream before takeoff, copies of them
without a topic, and a bag that the main job records (``python -m dq_nmpc_ros.tools.flight``,
the ``ros`` tests). The command line runs in this process (``bag.main``) except where its
exit code as a process is the subject. The live replay's own test is
``test_bag_playback.py`` (the committed bag into a controller process).
"""

import importlib.util
import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import write_params

from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig
from dq_nmpc_ros.tools import bag as bag_tool
from dq_nmpc_ros.tools.bag_files import BagWriter, bag_info, read_raw, write_bag
from dq_nmpc_ros.tools.plots import PANELS, plot_flight
from dq_nmpc_ros.tools.replay.cdr_commands import multiarray_data, stamped_doubles
from dq_nmpc_ros.tools.replay.compare import read_expectation, values
from dq_nmpc_ros.tools.replay.offline import replay_bag
from dq_nmpc_ros.tools.replay.params import PARAMS_FILE_NAME, write_params_file
from dq_nmpc_ros.tools.replay.testing import (
    EXPECTATION_SUFFIX, RECORDED, UPDATE_VARIABLE, assert_replay_matches, bag_cases,
)

DATA = Path(__file__).resolve().parent / 'data'
BAG = DATA / 'circle_bag'
EXPECTATION = DATA / 'controller_setpoints.json'
SCRIPT = Path(__file__).resolve().parent.parent / 'scripts' / 'make_test_bag.py'
#: The interface keys of ``--json`` (and those of ``solve_ms``).
JSON_KEYS = {'commands_compared', 'thrust_max_diff_n', 'rates_max_diff_rad_s',
             'first_divergence_stamp_s', 'solve_ms', 'budget_ms'}
#: The synthetic flight: odometry the controller did not solve, and the idle stream first.
SKIPPED = (13, 14, 31, 57)
IDLE_STEPS = 10


def _script():
    spec = importlib.util.spec_from_file_location('make_test_bag', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _replay(argv, capsys):
    """``bag.main(['replay', *argv])`` in this process: (exit code, stdout, stderr)."""
    code = bag_tool.main(['replay', *[str(a) for a in argv]])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _copy_without(source, out, drop):
    """A copy of bag ``source`` without the topics ``drop`` (params.yaml copied too)."""
    with BagWriter(out) as writer:
        for topic, typename, stamp, data in read_raw(source):
            if topic not in drop:
                writer.write(topic, typename, stamp, data)
    if (source / PARAMS_FILE_NAME).is_file():
        shutil.copy(source / PARAMS_FILE_NAME, out / PARAMS_FILE_NAME)
    return out


@pytest.fixture(scope='module')
def synthetic(tmp_path_factory):
    """``(bag, flown commands)``: 1 s of the script's closed loop with skips and idle."""
    script = _script()
    messages, flown = script.fly(duration_s=1.0, seed=5, skip=SKIPPED, idle_steps=IDLE_STEPS)
    bag = tmp_path_factory.mktemp('synthetic') / 'bag'
    write_bag(bag, sorted(messages, key=lambda m: m[2]))
    config, _ = script.controller_parts()
    write_params_file(bag / PARAMS_FILE_NAME, {'controller': config.to_flat()})
    return bag, flown


# --- exact replay ------------------------------------------------------------------------------
def test_json_reports_the_interface_keys(tmp_path, capsys):
    out = tmp_path / 'replay.json'
    code, text, _ = _replay([BAG, '--json', out], capsys)
    assert code == 0
    summary = json.loads(out.read_text())
    assert JSON_KEYS <= set(summary) and {'p50', 'p99'} <= set(summary['solve_ms'])
    assert summary['commands_compared'] == 300 and summary['exact'] is True
    assert summary['thrust_max_diff_n'] <= 1e-6 and summary['rates_max_diff_rad_s'] <= 1e-6
    assert summary['first_divergence_stamp_s'] is None
    assert summary['budget_ms'] == pytest.approx(10.0)  # 100 Hz odometry
    assert summary['solve_ms']['p50'] > 0.0 and summary['solve_ms']['samples'] == 300
    assert summary['skipped_odometry'] == {'count': 0, 'stamps_s': []}
    assert 'exact' in text and 'first divergence (> 1e-06): none' in text


def test_replay_is_deterministic(synthetic):
    bag, _ = synthetic
    first, second = replay_bag(bag), replay_bag(bag)
    # Bit for bit is right here: the same binaries in this one process.
    assert [c.stamp_ns for c in first.commands] == [c.stamp_ns for c in second.commands]
    assert np.array_equal([values(c) for c in first.commands],
                          [values(c) for c in second.commands])
    assert [c.status for c in first.commands] == [c.status for c in second.commands]


def test_skipped_odometry_and_idle_stream_replay_as_flown(synthetic):
    bag, flown = synthetic
    result = replay_bag(bag)
    summary = result.summary
    assert summary['exact'], summary['approximations']
    # Exactly the odometry the controller solved, in its phase: the skipped ones named.
    stamps = [1.0 + k * 0.01 for k in SKIPPED]
    assert summary['skipped_odometry']['count'] == len(SKIPPED)
    assert np.allclose(summary['skipped_odometry']['stamps_s'], stamps, atol=1e-9)
    assert [c.stamp_ns for c in result.commands] == [c.stamp_ns for c in flown]
    assert summary['idle_steps'] == IDLE_STEPS
    assert summary['statuses']['replayed']['idle'] == IDLE_STEPS
    assert summary['statuses']['mismatches'] == 0
    idle = result.commands[:IDLE_STEPS]
    assert all(c.thrust_n == result.vehicle.thrust_min_n and not np.any(c.body_rates_rad_s)
               for c in idle)
    assert summary['commands_compared'] == len(flown)
    assert max(summary['thrust_max_diff_n'], summary['rates_max_diff_rad_s']) == 0.0


def test_approximate_without_step_records_says_so(synthetic, tmp_path):
    bag, flown = synthetic
    copy = _copy_without(bag, tmp_path / 'no_steps', {'/controller/step'})
    summary = replay_bag(copy).summary
    assert summary['exact'] is False
    assert any('no controller/step' in reason for reason in summary['approximations'])
    # The recorded setpoints name the solved odometry, flight/state the idle phase; the
    # windows interpolate alike, so the approximation meets these commands to rounding.
    assert summary['commands_compared'] == len(flown)
    assert summary['skipped_odometry']['count'] == len(SKIPPED)
    assert summary['idle_steps'] == IDLE_STEPS
    assert max(summary['thrust_max_diff_n'], summary['rates_max_diff_rad_s']) <= 1e-6


def test_a_changed_weight_parts_and_says_where(tmp_path, capsys):
    base = ControllerNodeConfig.from_yaml(config_file('controller.yaml'), node='controller')
    twist = list(base.nmpc.dq.twist)
    twist[0] *= 1.5
    params = write_params(tmp_path / 'retuned.yaml', 'controller', {'nmpc': {'dq': {
        'twist': twist}}})
    out = tmp_path / 'retuned.json'
    code, _, _ = _replay([BAG, '--params', params, '--json', out], capsys)
    assert code == 0  # reporting only, without --expect
    summary = json.loads(out.read_text())
    assert summary['params']['files'][-1] == str(params)
    assert summary['rates_max_diff_rad_s'] > 1e-4
    first = summary['first_divergence']
    assert first is not None and first['stamp_s'] == summary['first_divergence_stamp_s']
    assert 1.0 <= first['stamp_s'] <= 3.0 and first['quantity'] in (
        'thrust_n', 'rate_x_rad_s', 'rate_y_rad_s', 'rate_z_rad_s')
    # As a regression check against the bag's own commands: exit 1, naming stamp and quantity.
    code, text, _ = _replay([BAG, '--params', params, '--expect', 'recorded'], capsys)
    assert code == 1
    assert f'{first["stamp_s"]:.9f} s: {first["quantity"]}' in text


# --- regression mode ---------------------------------------------------------------------------
def test_expect_and_tolerance_exit_codes(tmp_path, capsys):
    assert _replay([BAG, '--expect', EXPECTATION], capsys)[0] == 0
    assert _replay([BAG, '--expect', 'recorded'], capsys)[0] == 0
    document = json.loads(EXPECTATION.read_text())
    command = document['commands'][100]
    command['thrust_n'] += 1e-3
    perturbed = tmp_path / 'perturbed.json'
    perturbed.write_text(json.dumps(document))
    code, text, _ = _replay([BAG, '--expect', perturbed], capsys)
    assert code == 1
    stamp_s = command['stamp_ns'] * 1e-9
    assert f'parts from the expectation at {stamp_s:.9f} s: thrust_n' in text
    assert _replay([BAG, '--expect', perturbed, '--tolerance', 1e-2], capsys)[0] == 0
    del document['commands'][200]  # a replayed command the expectation does not have
    perturbed.write_text(json.dumps(document))
    code, text, _ = _replay([BAG, '--expect', perturbed, '--tolerance', 1e-2], capsys)
    assert code == 1 and 'have no expected one' in text
    assert _replay([BAG, '--tolerance', 0], capsys)[0] == 2


def test_record_expectation_round_trip(tmp_path, capsys):
    path = tmp_path / 'expected.json'
    assert _replay([BAG, '--record-expectation', path], capsys)[0] == 0
    commands = read_expectation(path)
    assert len(commands) == 300
    committed = read_expectation(EXPECTATION)
    assert [c['stamp_ns'] for c in commands] == [c['stamp_ns'] for c in committed]
    assert _replay([BAG, '--expect', path, '--tolerance', 1e-12], capsys)[0] == 0


def test_missing_odometry_exits_1_naming_it(tmp_path):
    # As a process: the exit code and the message are the interface.
    copy = _copy_without(BAG, tmp_path / 'no_odom', {'/odom'})
    result = subprocess.run([sys.executable, '-m', 'dq_nmpc_ros.tools.bag', 'replay',
                             str(copy)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stderr
    assert 'has no /odom (the odometry the controller solved)' in result.stderr
    for topic in bag_info(copy)['topics']:
        assert topic in result.stderr
    assert '/reference/trajectory [trajectory_msgs/msg/MultiDOFJointTrajectory, 60 ' \
        'messages]' in result.stderr


def test_missing_reference_exits_1(tmp_path, capsys):
    copy = _copy_without(BAG, tmp_path / 'no_reference',
                         {'/reference/trajectory', '/controller/step'})
    code, _, err = _replay([copy], capsys)
    assert code == 1 and 'has no /reference/trajectory' in err and '/odom [' in err
    assert _replay([tmp_path / 'not_a_bag'], capsys)[0] == 2
    mocap = write_params(tmp_path / 'mocap.yaml', 'controller', {'use_mocap_pose': True})
    code, _, err = _replay([BAG, '--params', mocap], capsys)
    assert code == 1 and 'use_mocap_pose' in err


# --- plots -------------------------------------------------------------------------------------
def test_plot_has_the_panels(tmp_path, capsys, synthetic):
    out = tmp_path / 'flight.png'
    assert _replay([BAG, '--plot', out], capsys)[0] == 0
    assert out.is_file() and out.stat().st_size > 50_000
    bag, _ = synthetic
    result = replay_bag(bag)
    figure = plot_flight(result.bag, tmp_path / 'synthetic.svg', replay=result)
    axes = {a.get_title(): a for a in figure.axes}
    assert set(PANELS) <= set(axes)
    assert (axes['Path'].get_xlabel(), axes['Path'].get_ylabel(),
            axes['Path'].get_zlabel()) == ('x (m)', 'y (m)', 'z (m)')
    labels = {name: axes[name].get_ylabel() for name in PANELS[1:]}
    assert labels == {'Position error': 'position error (m)',
                      'Attitude error': 'attitude error (rad)', 'Thrust': 'thrust (N)',
                      'Body rates': 'body rate (rad/s)', 'Solve time': 'solve time (ms)',
                      'Disturbance estimate': 'force (N, world)'}
    assert all(axes[name].get_xlabel() == 'time (s)' for name in PANELS[1:])
    legends = {name: [t.get_text() for t in axes[name].get_legend().get_texts()]
               for name in ('Path', 'Thrust', 'Solve time')}
    assert legends['Path'][:2] == ['reference', 'odometry (/odom)']
    assert legends['Thrust'] == ['recorded', 'replayed']
    assert 'replay' in legends['Solve time'] and 'budget 10 ms' in legends['Solve time']
    # The bounds: thrust min/max and the rate limits as horizontal lines.
    thrust_levels = {line.get_ydata()[0] for line in axes['Thrust'].get_lines()
                     if line.get_linestyle() == ':' and line.get_ydata()[0] ==
                     line.get_ydata()[1]}
    assert thrust_levels == {result.vehicle.thrust_min_n, result.vehicle.thrust_max_n}
    # The phases are marked: armed, then takeoff.
    texts = [t.get_text().strip() for t in axes['Thrust'].texts]
    assert 'armed' in texts and 'takeoff' in texts
    # The position error is the odometry against the reference it tracked.
    error = axes['Position error'].get_lines()[0].get_ydata()
    assert 0.0 < np.max(error) < 0.5


# --- the helper for a user's own pytest suite ---------------------------------------------------
def test_helper_checks_a_users_bags(tmp_path, monkeypatch):
    bags = tmp_path / 'bags'
    shutil.copytree(BAG, bags / 'circle')
    shutil.copy(EXPECTATION, bags / f'circle{EXPECTATION_SUFFIX}')
    _copy_without(BAG, bags / 'nested' / 'no_file', set())  # compared with its own commands
    cases = bag_cases(bags)
    assert cases == [(bags / 'circle', bags / f'circle{EXPECTATION_SUFFIX}'),
                     (bags / 'nested' / 'no_file', RECORDED)]
    for bag, expectation in cases:
        assert assert_replay_matches(bag, expectation).summary['commands_compared'] == 300
    document = json.loads(EXPECTATION.read_text())
    document['commands'][42]['body_rates_rad_s'][2] += 1e-4
    (bags / f'circle{EXPECTATION_SUFFIX}').write_text(json.dumps(document))
    stamp_s = document['commands'][42]['stamp_ns'] * 1e-9
    with pytest.raises(AssertionError, match=f'at {stamp_s:.9f} s: rate_z_rad_s'):
        assert_replay_matches(*cases[0])
    assert_replay_matches(*cases[0], tolerance=1e-3)
    # Rewritten from the replay when asked, then it matches again.
    monkeypatch.setenv(UPDATE_VARIABLE, '1')
    assert_replay_matches(*cases[0])
    monkeypatch.delenv(UPDATE_VARIABLE)
    assert_replay_matches(*cases[0], tolerance=1e-12)
    with pytest.raises(AssertionError, match='record it with'):
        assert_replay_matches(bags / 'circle', tmp_path / 'absent.json')


# --- reading the commands from their CDR bytes ---------------------------------------------
@pytest.mark.parametrize('frame_id', ['', 'b', 'base_link', 'a_frame_id_of_thirteen'])
def test_command_bytes_read_as_rclpy_reads_them(frame_id):
    from geometry_msgs.msg import TwistStamped, WrenchStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    rng = np.random.default_rng(len(frame_id))
    twist, wrench = TwistStamped(), WrenchStamped()
    for msg in (twist, wrench):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1_798_000_000, 123_456_789
        msg.header.frame_id = frame_id
    numbers = rng.normal(size=12)
    for vector, values_ in zip((twist.twist.linear, twist.twist.angular, wrench.wrench.force,
                                wrench.wrench.torque), numbers.reshape(4, 3)):
        vector.x, vector.y, vector.z = map(float, values_)
    stamp, got = stamped_doubles(serialize_message(twist), 6)
    assert stamp == 1_798_000_000_123_456_789 and np.array_equal(got, numbers[0:6])
    assert np.array_equal(stamped_doubles(serialize_message(wrench), 6)[1], numbers[6:12])
    array = Float64MultiArray(data=list(rng.normal(size=8)))
    array.layout.dim = [MultiArrayDimension(label=frame_id, size=8, stride=8)]
    assert np.array_equal(multiarray_data(serialize_message(array)), array.data)
    assert multiarray_data(serialize_message(Float64MultiArray())).size == 0
    # Not plain little-endian CDR, or cut short: None (the caller deserializes with rclpy).
    data = serialize_message(twist)
    assert stamped_doubles(b'\x00\x00' + data[2:], 6) is None
    assert stamped_doubles(data[:-8], 6) is None
    assert multiarray_data(serialize_message(array)[:-8]) is None


# --- a bag the main job recorded ----------------------------------------------------------------
@pytest.fixture(scope='module')
def main_job_bag(tmp_path_factory, ros_env):
    """A whole 4 s circle flight, floor to floor, by ``python -m dq_nmpc_ros.tools.flight``.

    The main job writes the nodes' parameters to ``params.yaml`` in the bag folder, which the
    replay reads. The flight's scheduling options are off (``--background-nice 0
    --control-priority 0``): the replay needs a bag, not the best latency.
    """
    folder = tmp_path_factory.mktemp('main_job')
    bag = folder / 'bag'
    result = subprocess.run(
        [sys.executable, '-m', 'dq_nmpc_ros.tools.flight', '--trajectory', 'circle',
         '--duration', '4', '--bag', str(bag), '--json', str(folder / 'flight.json'),
         '--domain-id', ros_env['ROS_DOMAIN_ID'], '--background-nice', '0',
         '--control-priority', '0'], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (bag / PARAMS_FILE_NAME).is_file()
    return bag


@pytest.mark.ros
def test_main_job_bag_replays_deterministically(main_job_bag, tmp_path, capsys):
    first, second = replay_bag(main_job_bag), replay_bag(main_job_bag)
    assert np.array_equal([values(c) for c in first.commands],
                          [values(c) for c in second.commands])
    summary = first.summary
    assert summary['params']['source'] == 'bag' and summary['odometry_topic'] == '/odom'
    has_steps = '/controller/step' in bag_info(main_job_bag)['topics']
    assert summary['exact'] == has_steps or summary['approximations']
    if not has_steps:
        assert any('no controller/step' in a for a in summary['approximations'])
    assert summary['commands_compared'] > 100 and summary['solve_ms']['p50'] > 0.0
    assert summary['budget_ms'] == pytest.approx(1e3 / summary['odometry_rate_hz'])
    # Floor to floor: the idle stream on the floor and every solve, as recorded.
    if has_steps:
        assert summary['thrust_max_diff_n'] <= 1e-6 and summary['rates_max_diff_rad_s'] <= 1e-6
        statuses = summary['statuses']
        assert statuses['replayed'] == statuses['recorded'] and statuses['mismatches'] == 0
        assert summary['idle_steps'] > 10 and statuses['replayed'].get('idle', 0) > 10
    # Its own replay as the expectation; one weight changed parts from it, and says where.
    expectation = tmp_path / 'expected.json'
    assert _replay([main_job_bag, '--record-expectation', expectation], capsys)[0] == 0
    retuned = write_params(tmp_path / 'retuned.yaml', 'controller', {'nmpc': {'dq': {
        'pose': [w * (2.0 if k == 2 else 1.0) for k, w in enumerate(
            ControllerNodeConfig().nmpc.dq.pose)]}}})
    out = tmp_path / 'retuned.json'
    code, text, _ = _replay([main_job_bag, '--params', retuned, '--expect', expectation,
                             '--json', out], capsys)
    assert code == 1 and 'parts from the expectation at' in text
    failure = json.loads(out.read_text())['expect']['first_divergence']
    assert failure['stamp_s'] >= first.commands[0].stamp_s and abs(
        failure['difference']) > 1e-6


@pytest.mark.ros
def test_main_job_bag_is_drawn(main_job_bag, tmp_path):
    result = replay_bag(main_job_bag)
    out = tmp_path / 'flight.png'
    figure = plot_flight(result.bag, out, replay=result)
    assert out.stat().st_size > 50_000
    axes = {a.get_title(): a for a in figure.axes}
    path_legend = [t.get_text() for t in axes['Path'].get_legend().get_texts()]
    assert path_legend == ['reference', 'odometry (/odom)', 'true state']
    solve = [t.get_text() for t in axes['Solve time'].get_legend().get_texts()]
    assert solve[0].startswith('flight') and 'replay' in solve
    assert len(axes['Body rates'].get_legend().get_texts()) == 6


def test_px4_odometry_is_the_one_the_setpoints_match(tmp_path, capsys):
    # A `flight --px4`-like bag: the controller solved px4/odom; odom (the mocap stream into
    # the bridge) is stamped 3 ms apart from it.
    out = tmp_path / 'px4'
    with BagWriter(out) as writer:
        for topic, typename, stamp, data in read_raw(BAG):
            if topic == '/odom':
                writer.write('/px4/odom', typename, stamp, data)
                sec, nanosec = struct.unpack_from('<iI', data, 4)
                shifted = bytearray(data)
                struct.pack_into('<iI', shifted, 4, sec, nanosec + 3_000_000)
                writer.write('/odom', typename, stamp + 3_000_000, bytes(shifted))
            else:
                writer.write(topic, typename, stamp, data)
    shutil.copy(BAG / PARAMS_FILE_NAME, out / PARAMS_FILE_NAME)
    summary = replay_bag(out).summary
    assert summary['odometry_topic'] == '/px4/odom' and summary['exact']
    assert summary['commands_compared'] == 300 and summary['rates_max_diff_rad_s'] == 0.0
    # Told to replay the other one: no step record finds its odometry.
    code, text, _ = _replay([out, '--odom-topic', 'odom'], capsys)
    assert code == 0 and 'odometry /odom' in text and '300 x odometry of a step record' in text


def test_live_parameters_follow_the_playback_rate():
    from dq_nmpc_ros.tools.replay.live import live_parameters
    from dq_nmpc_ros.tools.replay.offline import load_flight
    bag, config, _, _ = load_flight(BAG)
    flat, notes = live_parameters(config, bag)
    assert flat['use_sim_time'] is True and flat['odom_timeout_s'] == config.odom_timeout_s
    assert not any('rate' in note for note in notes)
    slow, notes = live_parameters(config, bag, rate=0.25)
    assert slow['odom_timeout_s'] == pytest.approx(4 * config.odom_timeout_s)
    assert slow['warm_start_reset_gap_s'] == pytest.approx(4 * config.warm_start_reset_gap_s)
    assert slow['rate_cap_hz'] == pytest.approx(config.rate_cap_hz / 4)
    assert any('rate 0.25' in note for note in notes)
    assert live_parameters(config, bag, rate=0.001)[0]['odom_timeout_s'] == 10.0  # its range
    ControllerNodeConfig.from_flat({k: v for k, v in slow.items() if k != 'use_sim_time'})

