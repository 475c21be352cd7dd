"""Rosbag playback into a running controller (issue 4, "Rosbag playback").

The committed bag ``test/data/circle_bag`` (odometry at 100 Hz and reference windows at
20 Hz from the offline simulator, made by ``scripts/make_test_bag.py``) and the expected
setpoints ``test/data/controller_setpoints.json`` (the bag replayed through the controller's
conversions and core, offline, by the same script).

- Offline (no ROS processes): the bag holds what the script says, and replaying it through
  the core today still gives the committed expectation (bit for bit: same code, same inputs;
  if this fails the core or config/controller.yaml changed: re-run
  ``scripts/make_test_bag.py --record-expectation``).
- ``python -m dq_nmpc_ros.tools.bag play`` (``--rate 0.25``: odometry every 40 ms of wall time, so
  no message arrives while a solve still runs) into a controller process (odometry
  triggered, shipped parameters, ``max_odom_age_s: 0`` as the bag's stamps are old): one
  setpoint per odometry message, carrying its stamp, matching the expectation to
  :data:`TOLERANCE`.
- Recorded afresh: ``bag record`` of a ``bag play`` of the committed bag (a new bag with
  live receipt times), replayed into two fresh controller processes: identical setpoints,
  and they match the expectation too.

Tolerance: node and offline replay run the same float64 code on the same float64 inputs
(CDR carries doubles exactly), and the bag's windows lie on one shared time grid, so which
window is current when an odometry message arrives changes the interpolated reference only
by rounding of the sample times (~1e-16 s). :data:`TOLERANCE` = 1e-6 (rad/s and m/s²) is six
orders of magnitude above that, after RTI's amplification over 300 steps, and three below
anything physically meaningful. A skipped odometry message (a stall longer than the playback
period on a busy machine: documented node behaviour, not a determinism defect) changes the
warm start of all later solves; the playback is then retried once and the failure names the
missing stamps.
"""

import importlib.util
import json
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped
from ros_helpers import Probe, node_argv

from dq_nmpc_ros.tools.bag_files import bag_info, read_bag, read_raw
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import NodeProcess, ProcessGroup

DATA = Path(__file__).resolve().parent / 'data'
BAG = DATA / 'circle_bag'
EXPECTATION = DATA / 'controller_setpoints.json'
SCRIPT = Path(__file__).resolve().parent.parent / 'scripts' / 'make_test_bag.py'
TOLERANCE = 1e-6
PLAY_RATE = 0.25
#: The fresh recording plays the committed bag this slowly (odometry 30 ms apart) and is
#: replayed at rate 1, so its recorded spacing leaves room for every solve.
RECORD_RATE = 1.0 / 3.0
READY_TIMEOUT_S = 60.0
#: Bag stamps are old (no clock-skew check); wall-clock stalls of the player must not stop
#: setpoints or reset the warm start (both would make the result depend on the machine's load),
#: and a burst after a stall is queued and solved in order, not skipped.
CONTROLLER_OVERRIDES = {'max_odom_age_s': 0.0, 'publish_predicted_path': False,
                        'odom_timeout_s': 5.0, 'warm_start_reset_gap_s': 1000.0,
                        'odom_queue_depth': 200}
ODOM_TYPE = 'nav_msgs/msg/Odometry'
REFERENCE_TYPE = 'trajectory_msgs/msg/MultiDOFJointTrajectory'


def _script():
    spec = importlib.util.spec_from_file_location('make_test_bag', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _expected():
    return json.loads(EXPECTATION.read_text())['setpoints']


def _values(setpoint):
    return np.array([*setpoint['body_rates_rad_s'], setpoint['collective_acceleration_m_s2']])


def _compare(expected, got):
    """Max |difference| over matched stamps; AssertionError naming missing/extra stamps."""
    by_stamp = {s['stamp_ns']: s for s in got}
    assert len(by_stamp) == len(got), 'several setpoints carry the same odometry stamp'
    missing = [s['stamp_ns'] for s in expected if s['stamp_ns'] not in by_stamp]
    extra = sorted(set(by_stamp) - {s['stamp_ns'] for s in expected})
    assert not missing and not extra, (
        f'setpoints do not pair with the odometry one to one: {len(missing)} missing '
        f'(first {missing[:5]}), {len(extra)} extra (first {extra[:5]}) of {len(expected)}')
    return max(float(np.max(np.abs(_values(s) - _values(by_stamp[s['stamp_ns']]))))
               for s in expected)


def _setpoint(msg):
    stamp = msg.header.stamp
    return {'stamp_ns': stamp.sec * 1_000_000_000 + stamp.nanosec,
            'body_rates_rad_s': [msg.twist.angular.x, msg.twist.angular.y,
                                 msg.twist.angular.z],
            'collective_acceleration_m_s2': msg.twist.linear.z}


def _python_m(module, *args):
    import sys
    return [sys.executable, '-m', module, *[str(a) for a in args]]


def _play_into_controller(env, bag, log_dir, expected_count, rate=PLAY_RATE):
    """Start a controller, play ``bag`` into it, return the setpoints (dicts) it published."""
    with ProcessGroup(env=env, log_dir=log_dir) as group, Probe(env) as probe:
        controller = group.start(node_argv('controller', overrides=CONTROLLER_OVERRIDES),
                                 name='controller', ready_pattern='controller ready',
                                 timeout_ready=READY_TIMEOUT_S)
        records = probe.record(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        probe.wait_for(lambda: probe.node.count_publishers(qos.TOPIC_CMD_RATES_THRUST) >= 1,
                       10.0, 'the controller on cmd/rates_thrust')
        probe.spin_for(0.3)  # let the match settle on both sides
        player = group.start(_python_m('dq_nmpc_ros.tools.bag', 'play', bag, '--rate', rate,
                                       '--wait-for-subscribers', 2, '--wait-timeout', 15),
                             name='play')
        deadline = time.monotonic() + 60.0
        while player.running():
            assert time.monotonic() < deadline, 'bag play did not finish within 60 s'
            probe.spin_for(0.1)
        assert player.returncode == 0, player.log_text()
        deadline = time.monotonic() + 3.0
        while len(records) < expected_count and time.monotonic() < deadline:
            probe.spin_for(0.05)
        probe.spin_for(0.2)
        assert controller.running(), controller.log_text()
        return [_setpoint(msg) for _, msg in records]


def _play_and_compare(env, bag, tmp_path, expected, label, rate=PLAY_RATE):
    """Play with one retry when odometry messages were skipped; returns (setpoints, diff)."""
    for attempt in (1, 2):
        got = _play_into_controller(env, bag, tmp_path / f'{label}-{attempt}', len(expected),
                                    rate)
        stamps = {s['stamp_ns'] for s in got}
        if attempt == 1 and any(s['stamp_ns'] not in stamps for s in expected):
            continue  # a skipped message (busy CPU); see the module docstring
        return got, _compare(expected, got)
    raise AssertionError('unreachable')


# --- offline ------------------------------------------------------------------------------------
def test_committed_bag_content():
    info = bag_info(BAG)
    assert info['storage'] == 'mcap'
    assert info['topics'] == {'/odom': {'type': ODOM_TYPE, 'count': 300},
                              '/reference/trajectory': {'type': REFERENCE_TYPE, 'count': 60}}
    size = sum(p.stat().st_size for p in BAG.iterdir())
    assert size < 700_000, f'the committed bag grew to {size} bytes'
    odom_stamps, windows = [], []
    for topic, _type, bag_ns, msg in read_bag(BAG):
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if topic == '/odom':
            assert stamp_ns == bag_ns
            assert (msg.header.frame_id, msg.child_frame_id) == ('world', 'base_link')
            odom_stamps.append(stamp_ns)
        else:
            assert msg.joint_names == ['base_link'] and len(msg.points) == 19
            assert stamp_ns <= bag_ns - 5_000_000  # starts at or before the previous odometry
            windows.append(bag_ns)
    assert np.all(np.diff(odom_stamps) == 10_000_000)
    assert np.all(np.diff(windows) == 50_000_000)
    assert [s['stamp_ns'] for s in _expected()] == odom_stamps


def test_expectation_is_the_offline_replay_of_the_bag():
    script = _script()
    replayed = script.replay_bag(BAG)
    assert script.max_difference(replayed, _expected()) == 0.0, (
        'the committed expectation is stale: run scripts/make_test_bag.py --record-expectation')


def test_script_is_deterministic(tmp_path):
    script = _script()
    messages_a, flown_a = script.fly(duration_s=0.5, seed=3)
    messages_b, flown_b = script.fly(duration_s=0.5, seed=3)
    assert script.max_difference(flown_a, flown_b) == 0.0
    _, flown_c = script.fly(duration_s=0.5, seed=4)
    assert script.max_difference(flown_a, flown_c) > 1e-4  # the seed matters: noise is real
    assert script.main(['--out', str(tmp_path / 'bag'), '--expectation',
                        str(tmp_path / 'sp.json'), '--duration', '0.5', '--seed', '3']) == 0
    written = json.loads((tmp_path / 'sp.json').read_text())['setpoints']
    assert script.max_difference(written, flown_a) == 0.0
    odom_count = sum(1 for m in messages_a if m[0] == '/odom')
    assert bag_info(tmp_path / 'bag')['topics']['/odom']['count'] == odom_count == 50


# --- into a controller process ------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_playback_matches_expectation(ros_domain_env, tmp_path):
    expected = _expected()
    got, difference = _play_and_compare(ros_domain_env, BAG, tmp_path, expected, 'committed')
    assert difference <= TOLERANCE, f'max |setpoint - expected| = {difference:.3g}'


def _record_fresh(env, out, log_dir):
    """``bag record`` of a ``bag play --rate RECORD_RATE`` of the committed bag into ``out``.

    Returns None (the caller records again) when the best-effort recording lost a message.
    Bunched messages (a stalled recorder or player) are fine: the controller queues them
    (``odom_queue_depth``) and solves each in order.
    """
    recorder = NodeProcess(
        _python_m('dq_nmpc_ros.tools.bag', 'record', out, '--topics', 'odom',
                  'reference/trajectory', '--types', f'odom={ODOM_TYPE}',
                  f'reference/trajectory={REFERENCE_TYPE}'),
        env=env, log_path=log_dir / f'{out.name}-record.log', name='record')
    with recorder:
        recorder.wait_for_line('recording to', 20.0)
        player = NodeProcess(_python_m('dq_nmpc_ros.tools.bag', 'play', BAG, '--rate', RECORD_RATE,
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
    assert per_topic(recorded) == per_topic(read_raw(BAG))
    assert recorded[0][2] > 1_000_000_000_000_000_000

    expected = _expected()
    first, diff_first = _play_and_compare(env, fresh, tmp_path, expected, 'replay-a', 1.0)
    second, diff_second = _play_and_compare(env, fresh, tmp_path, expected, 'replay-b', 1.0)
    between = _compare(first, second)
    assert between <= TOLERANCE, f'the two replays differ by {between:.3g}'
    assert max(diff_first, diff_second) <= TOLERANCE, (diff_first, diff_second)
