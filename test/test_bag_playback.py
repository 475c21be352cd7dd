"""Rosbag playback of the committed bag with ``bag replay``: offline and into a controller.

The committed bag ``test/data/circle_bag`` (made by ``scripts/make_test_bag.py``: odometry at
100 Hz and reference windows at 20 Hz from the offline simulator, the commands flown with
their ``controller/step`` records, the controller's ``params.yaml``) and the expected
commands ``test/data/controller_setpoints.json`` (the bag's offline replay, ``bag replay
--record-expectation``'s format, written by the same script).

- Offline (no ROS processes): the bag holds what the script says; ``bag replay`` today
  still gives the committed expectation to :data:`OFFLINE_TOLERANCE_ULPS` (if this fails the
  core changed: re-run ``scripts/make_test_bag.py --record-expectation``), and reproduces the
  bag's own recorded commands (the same code on the same inputs in one process: exactly).
- ``bag replay --live`` (``bag play --clock --rate 0.25``: odometry every 40 ms of wall time,
  so no message arrives while a solve still runs) into a controller process (odometry
  triggered, ``use_sim_time``, the bag's ``params.yaml`` and :data:`CONTROLLER_OVERRIDES`):
  one setpoint per odometry message, carrying its stamp, matching the expectation to
  :data:`TOLERANCE` (``--expect`` / ``--tolerance``).
- Recorded afresh: ``bag record`` of a ``bag play`` of the committed bag's inputs (a new bag
  with live receipt times), replayed live twice: identical setpoints, matching the
  expectation too.

Tolerance: node and offline replay run the same float64 code on the same float64 inputs
(CDR carries doubles exactly), and the bag's windows lie on one shared time grid, so which
window is current when an odometry message arrives changes the interpolated reference only
by rounding of the sample times (~1e-16 s). :data:`TOLERANCE` = 1e-6 (N and rad/s) is six
orders of magnitude above that, after RTI's amplification over 300 steps, and three below
anything physically meaningful. A skipped odometry message (a stall longer than the playback
period on a busy machine: documented node behaviour, not a determinism defect) changes the
warm start of all later solves; the playback is then retried once and the failure names the
missing stamps.
"""

import importlib.util
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import write_params

from dq_nmpc_ros.ros.processes import NodeProcess
from dq_nmpc_ros.tools.bag_files import BagWriter, bag_info, read_bag, read_raw
from dq_nmpc_ros.tools.replay.compare import read_expectation, values
from dq_nmpc_ros.tools.replay.offline import replay_bag
from dq_nmpc_ros.tools.replay.params import PARAMS_FILE_NAME
from dq_nmpc_ros.tools.replay.testing import assert_replay_matches

DATA = Path(__file__).resolve().parent / 'data'
BAG = DATA / 'circle_bag'
EXPECTATION = DATA / 'controller_setpoints.json'
SCRIPT = Path(__file__).resolve().parent.parent / 'scripts' / 'make_test_bag.py'
TOLERANCE = 1e-6
#: Offline replay vs the committed expectation: ulps of each quantity's scale (its largest
#: |value| in the expectation: thrust 10.8 N, rates 1.2 rad/s). Not bit for bit: the
#: expectation was recorded on one CPU (an AMD EPYC, 2026-12-25), and the replay runs BLAS
#: kernels (OpenBLAS picks them per CPU) and CasADi C built with -march=native, which round
#: differently on another CPU: with OPENBLAS_CORETYPE=Prescott here, 104 ulps of the rate
#: scale; the previous expectation, recorded on an Intel CPU, replayed on the AMD EPYC within
#: 326 ulps, and over 16 builds (OPENBLAS_CORETYPE Prescott..SapphireRapids x generated C at
#: -O3 -march=native or -O0) within 363 ulps. 4096 ulps is eleven times that, and a 0.01 %
#: change of one twist weight moves the commands by 8.5e-6 rad/s (3.8e10 ulps; docs/replay.md,
#: "Regression tests").
OFFLINE_TOLERANCE_ULPS = 4096
PLAY_RATE = 0.25
#: The fresh recording plays the committed bag this slowly (odometry 30 ms apart) and is
#: replayed at rate 1, so its recorded spacing leaves room for every solve.
RECORD_RATE = 1.0 / 3.0
#: Wall-clock stalls of the player must not stop setpoints or reset the warm start (both
#: would make the result depend on the machine's load), and a burst after a stall is queued
#: and solved in order, not skipped. The fresh recording's bag times are receipt times, far
#: from its stamps: no clock-skew check.
CONTROLLER_OVERRIDES = {'max_odom_age_s': 0.0, 'publish_predicted_path': False,
                        'odom_timeout_s': 5.0, 'warm_start_reset_gap_s': 1000.0,
                        'odom_queue_depth': 200}
ODOM_TYPE = 'nav_msgs/msg/Odometry'
REFERENCE_TYPE = 'trajectory_msgs/msg/MultiDOFJointTrajectory'
INPUTS = ('/odom', '/reference/trajectory')


def _script():
    spec = importlib.util.spec_from_file_location('make_test_bag', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _python_m(module, *args):
    return [sys.executable, '-m', module, *[str(a) for a in args]]


def _live_replay(env, bag, tmp_path, label, rate):
    """``bag replay --live --expect EXPECTATION`` of ``bag``; returns (exit code, summary)."""
    overrides = write_params(tmp_path / f'{label}-overrides.yaml', 'controller',
                             CONTROLLER_OVERRIDES)
    out = tmp_path / f'{label}.json'
    child = NodeProcess(_python_m('dq_nmpc_ros.tools.bag', 'replay', bag, '--live',
                                  '--live-rate', rate, '--live-out', tmp_path / label,
                                  '--live-domain-id', env['ROS_DOMAIN_ID'],
                                  '--params', overrides, '--expect', EXPECTATION,
                                  '--tolerance', TOLERANCE, '--json', out),
                        env=env, log_path=tmp_path / f'{label}.log', name=label)
    with child:
        code = child.wait(timeout=600)
    assert out.is_file(), child.log_text()
    return code, json.loads(out.read_text())


def _play_and_compare(env, bag, tmp_path, label, rate=PLAY_RATE):
    """Live replay with one retry when odometry was skipped; returns the summary."""
    for attempt in (1, 2):
        code, summary = _live_replay(env, bag, tmp_path, f'{label}-{attempt}', rate)
        if attempt == 1 and summary['skipped_odometry']['count']:
            continue  # a skipped message (busy CPU); see the module docstring
        assert code == 0, summary['expect']['message']
        return summary
    raise AssertionError('unreachable')


# --- offline ------------------------------------------------------------------------------------
def test_committed_bag_content():
    info = bag_info(BAG)
    assert info['storage'] == 'mcap'
    assert info['topics'] == {
        '/odom': {'type': ODOM_TYPE, 'count': 300},
        '/reference/trajectory': {'type': REFERENCE_TYPE, 'count': 60},
        '/cmd/rates_thrust': {'type': 'geometry_msgs/msg/TwistStamped', 'count': 300},
        '/cmd/wrench': {'type': 'geometry_msgs/msg/WrenchStamped', 'count': 300},
        '/controller/step': {'type': 'std_msgs/msg/Float64MultiArray', 'count': 300}}
    assert (BAG / PARAMS_FILE_NAME).is_file()
    size = sum(p.stat().st_size for p in BAG.iterdir())
    assert size < 700_000, f'the committed bag grew to {size} bytes'
    odom_stamps, windows, setpoints = [], [], []
    for topic, _type, bag_ns, msg in read_bag(BAG, ['/odom', '/reference/trajectory',
                                                    '/cmd/rates_thrust']):
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if topic == '/odom':
            assert stamp_ns == bag_ns
            assert (msg.header.frame_id, msg.child_frame_id) == ('world', 'base_link')
            odom_stamps.append(stamp_ns)
        elif topic == '/cmd/rates_thrust':
            assert bag_ns == stamp_ns + 1_000_000  # logged 1 ms after its odometry
            setpoints.append(stamp_ns)
        else:
            assert msg.joint_names == ['base_link'] and len(msg.points) == 19
            assert stamp_ns <= bag_ns - 5_000_000  # starts at or before the previous odometry
            windows.append(bag_ns)
    assert np.all(np.diff(odom_stamps) == 10_000_000)
    assert np.all(np.diff(windows) == 50_000_000)
    assert setpoints == odom_stamps
    assert [c['stamp_ns'] for c in read_expectation(EXPECTATION)] == odom_stamps


def test_expectation_is_the_offline_replay_of_the_bag():
    result = replay_bag(BAG)
    expected = read_expectation(EXPECTATION)
    assert [c.stamp_ns for c in result.commands] == [c['stamp_ns'] for c in expected]
    got = np.array([values(c) for c in result.commands])
    want = np.array([values(c) for c in expected])
    ulp = np.spacing(np.max(np.abs(want), axis=0))  # per quantity: thrust, three rates
    ulps = np.max(np.abs(got - want), axis=0) / ulp
    assert np.all(ulps <= OFFLINE_TOLERANCE_ULPS), (
        f'max |replay - expected| = {ulps} ulps of scale (thrust; rates x, y, z): the '
        'committed expectation is stale: run scripts/make_test_bag.py --record-expectation')
    # The bag's own commands: the exact replay of its controller/step records, with the
    # parameters in its params.yaml.
    summary = result.summary
    assert summary['exact'] and summary['params']['source'] == 'bag'
    assert summary['commands_compared'] == 300
    assert summary['first_divergence_stamp_s'] is None
    assert summary['statuses']['mismatches'] == 0
    assert max(summary['thrust_max_diff_n'], summary['rates_max_diff_rad_s']) <= 1e-9
    # The helper a user's own suite calls (docs/replay.md) says the same.
    assert_replay_matches(BAG, 'recorded', tolerance=1e-9)


def test_script_is_deterministic(tmp_path):
    script = _script()
    messages_a, flown_a = script.fly(duration_s=0.5, seed=3)
    messages_b, flown_b = script.fly(duration_s=0.5, seed=3)
    # Bit for bit is right here: both flights run the same binaries in this one process.
    assert script.max_difference(flown_a, flown_b) == 0.0
    _, flown_c = script.fly(duration_s=0.5, seed=4)
    assert script.max_difference(flown_a, flown_c) > 1e-4  # the seed matters: noise is real
    assert script.main(['--out', str(tmp_path / 'bag'), '--expectation',
                        str(tmp_path / 'sp.json'), '--duration', '0.5', '--seed', '3']) == 0
    written = read_expectation(tmp_path / 'sp.json')
    # Same process and binaries, and JSON's shortest repr round-trips float64 exactly.
    assert script.max_difference(written, flown_a) == 0.0
    odom_count = sum(1 for m in messages_a if m[0] == '/odom')
    assert bag_info(tmp_path / 'bag')['topics']['/odom']['count'] == odom_count == 50


# --- into a controller process ------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_playback_matches_expectation(ros_domain_env, tmp_path):
    summary = _play_and_compare(ros_domain_env, BAG, tmp_path, 'committed')
    assert summary['mode'] == 'live' and summary['live']['setpoints'] == 300
    expect = summary['expect']
    assert expect['passed'] and expect['commands_compared'] == 300, expect['message']
    # The node's setpoints against the bag's recorded commands, too.
    assert summary['commands_compared'] == 300
    assert max(summary['thrust_max_diff_n'], summary['rates_max_diff_rad_s']) <= TOLERANCE
    # With the node's own controller/step records beside the bag's inputs, the offline
    # replay solves what the node solved and reproduces its setpoints (the same binaries on
    # this machine; the tolerance only allows for the processes).
    recording = Path(summary['live']['recording'])
    if bag_info(recording)['topics'].get('/controller/step', {}).get('count'):
        combined = tmp_path / 'live_flight'
        with BagWriter(combined) as writer:
            for row in sorted([*read_raw(BAG, INPUTS), *read_raw(recording)],
                              key=lambda row: row[2]):
                writer.write(*row)
        shutil.copy(Path(summary['live']['out_dir']) / 'controller_params.yaml',
                    combined / PARAMS_FILE_NAME)
        offline = replay_bag(combined).summary
        assert offline['exact'] and offline['commands_compared'] == 300, offline
        assert max(offline['thrust_max_diff_n'], offline['rates_max_diff_rad_s']) <= 1e-9


def _record_fresh(env, out, log_dir):
    """``bag record`` of a ``bag play --rate RECORD_RATE`` of the committed bag's inputs.

    Returns None (the caller records again) when the best-effort recording lost a message.
    Bunched messages (a stalled recorder or player) are fine: the controller queues them
    (``odom_queue_depth``) and solves each in order. The flight's ``params.yaml`` goes beside
    it, as the main job writes it.
    """
    recorder = NodeProcess(
        _python_m('dq_nmpc_ros.tools.bag', 'record', out, '--topics', *INPUTS, '--types',
                  f'odom={ODOM_TYPE}', f'reference/trajectory={REFERENCE_TYPE}'),
        env=env, log_path=log_dir / f'{out.name}-record.log', name='record')
    with recorder:
        recorder.wait_for_line('recording to', 20.0)
        player = NodeProcess(_python_m('dq_nmpc_ros.tools.bag', 'play', BAG, '--rate',
                                       RECORD_RATE, '--topics', *INPUTS,
                                       '--wait-for-subscribers', 2, '--wait-timeout', 15),
                             env=env, log_path=log_dir / f'{out.name}-play.log', name='play')
        with player:
            assert player.wait(60.0) == 0, player.log_text()
        time.sleep(0.3)
        assert recorder.stop() == 0, recorder.log_text()
    info = bag_info(out)
    if info['topics']['/odom']['count'] != 300 or \
            info['topics']['/reference/trajectory']['count'] != 60:
        return None
    shutil.copy(BAG / PARAMS_FILE_NAME, out / PARAMS_FILE_NAME)
    return out


@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_fresh_recording_replays_identically(ros_domain_env, tmp_path):
    env = ros_domain_env
    fresh = _record_fresh(env, tmp_path / 'fresh_a', tmp_path) or \
        _record_fresh(env, tmp_path / 'fresh_b', tmp_path)
    assert fresh is not None, 'two recordings lost messages (see the logs)'
    # The same messages (raw bytes, in order on each topic) with receipt times: a recording
    # of its own. The interleaving of the two topics may differ (receipt order under load).
    def per_topic(rows):
        topics = {}
        for topic, _, _, data in rows:
            topics.setdefault(topic, []).append(data)
        return topics

    recorded = list(read_raw(fresh))
    assert per_topic(recorded) == per_topic(read_raw(BAG, INPUTS))
    assert recorded[0][2] > 1_000_000_000_000_000_000

    first = _play_and_compare(env, fresh, tmp_path, 'replay-a', 1.0)
    second = _play_and_compare(env, fresh, tmp_path, 'replay-b', 1.0)
    runs = [first, second]
    assert all(r['expect']['passed'] for r in runs), [r['expect']['message'] for r in runs]
    between = _setpoint_difference(runs[0]['live']['recording'], runs[1]['live']['recording'])
    assert between <= TOLERANCE, f'the two replays differ by {between:.3g}'


def _setpoint_difference(a, b):
    """Max |difference| of two recordings' setpoints (N via cmd/wrench, rad/s), by stamp."""
    def commands(recording):
        out = {}
        for topic, _, _, msg in read_bag(recording, ['/cmd/rates_thrust', '/cmd/wrench']):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            row = out.setdefault(stamp, [np.nan] * 4)
            if topic == '/cmd/wrench':
                row[0] = msg.wrench.force.z
            else:
                row[1:] = [msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z]
        return out

    first, second = commands(a), commands(b)
    assert set(first) == set(second), 'the two replays solved different odometry'
    return max(float(np.max(np.abs(np.subtract(first[s], second[s])))) for s in first)
