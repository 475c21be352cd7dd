"""Bags keep each topic's QoS (rosbag2's rules) and play with ``/clock`` for ``use_sim_time``.

- Offline: rclpy QoS <-> the bag's ``offered_qos_profiles`` (metadata.yaml, version 9, policy
  names as rosbag2 Jazzy writes them), and rosbag2's request/offer adaptation rules.
- Recording, between real processes: a transient-local (latched) message published once,
  before the recorder started, and a reliable burst of :data:`BURST` messages published back
  to back are all recorded, with the publishers' profiles in metadata.yaml.
- Playback: the player offers the recorded QoS (a reliable, transient-local subscription
  matches it; a volatile offer would not match it at all).
- ``--clock``: the committed bag (old stamps) played into a controller with
  ``use_sim_time:=true`` and the default ``max_odom_age_s`` (0.5 s) gives setpoints; the
  ``/clock`` it publishes follows the bag's time.
"""

import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import Probe, node_argv

from dq_nmpc_ros.ros import bag_qos, qos
from dq_nmpc_ros.ros.processes import NodeProcess, ProcessGroup
from dq_nmpc_ros.tools.bag_files import BagWriter, read_bag

DATA = Path(__file__).resolve().parent / 'data'
BURST = 500
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _python_m(module, *args):
    return [sys.executable, '-m', module, *[str(a) for a in args]]


def test_qos_round_trip_and_metadata_format(tmp_path):
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=7,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    back = bag_qos.from_bag(bag_qos.to_bag(profile))
    assert (back.history, back.depth, back.reliability, back.durability) == (
        HistoryPolicy.KEEP_LAST, 7, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
    with BagWriter(tmp_path / 'bag') as writer:
        writer.add_topic('/latched', 'std_msgs/msg/String', offered_qos=[profile])
        writer.add_topic('/plain', 'std_msgs/msg/String')
    meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in meta['rosbag2_bagfile_information']['topics_with_message_count']}
    offered = topics['/latched']['offered_qos_profiles']
    assert offered[0]['reliability'] == 'reliable'
    assert offered[0]['durability'] == 'transient_local'
    assert offered[0]['history'] == 'keep_last' and offered[0]['depth'] == 7
    assert offered[0]['deadline'] == {'sec': 0, 'nsec': 0}
    assert topics['/plain']['offered_qos_profiles'] == []


def test_adaptation_rules():
    reliable_latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
    request = bag_qos.request_for_offers([reliable_latched])
    assert (request.reliability, request.durability, request.history) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, HistoryPolicy.KEEP_ALL)
    mixed = bag_qos.request_for_offers([reliable_latched, best_effort])
    assert (mixed.reliability, mixed.durability) == (ReliabilityPolicy.BEST_EFFORT,
                                                     DurabilityPolicy.VOLATILE)
    offer = bag_qos.offer_for_recorded([reliable_latched])
    assert (offer.reliability, offer.durability, offer.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 1)
    offer = bag_qos.offer_for_recorded([best_effort])
    assert (offer.reliability, offer.depth) == (ReliabilityPolicy.BEST_EFFORT,
                                                bag_qos.PLAY_DEPTH)
    for recorded in ([], [reliable_latched, best_effort]):
        offer = bag_qos.offer_for_recorded(recorded)
        assert (offer.reliability, offer.durability) == (ReliabilityPolicy.RELIABLE,
                                                         DurabilityPolicy.VOLATILE)


TALKER = """
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String, UInt32
rclpy.init()
node = rclpy.create_node('qos_talker')
latched = node.create_publisher(String, 'latched', QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL))
burst = node.create_publisher(UInt32, 'burst', QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=2 * BURST, reliability=ReliabilityPolicy.RELIABLE))
latched.publish(String(data='latched before the recorder'))
print('latched published', flush=True)
while burst.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(0.5)
for i in range(BURST):
    burst.publish(UInt32(data=i))
print('burst published', flush=True)
print('acked' if burst.wait_for_all_acked(Duration(seconds=20.0)) else 'not acked', flush=True)
try:
    while True:
        rclpy.spin_once(node, timeout_sec=0.1)
except KeyboardInterrupt:
    pass
"""


def _record(env, tmp_path):
    """Record /latched and /burst from the talker; returns the bag path."""
    script = tmp_path / 'talker.py'
    script.write_text(textwrap.dedent(TALKER).replace('BURST', str(BURST)))
    out = tmp_path / 'recorded'
    with NodeProcess([sys.executable, str(script)], env=env,
                     log_path=tmp_path / 'talker.log') as talker:
        talker.wait_for_line('^latched published$', timeout=30)
        time.sleep(1.0)  # the latched message is long published when the recorder starts
        with NodeProcess(_python_m('dq_nmpc_ros.tools.bag', 'record', out, '--topics',
                                   'latched', 'burst'),
                         env=env, log_path=tmp_path / 'record.log') as recorder:
            talker.wait_for_line('^(acked|not acked)$', timeout=60)
            assert 'not acked' not in talker.log_text()
            time.sleep(0.5)
            assert recorder.stop() == 0, recorder.log_text()
    return out


@pytest.mark.ros
def test_record_keeps_latched_and_reliable_messages_and_their_qos(tmp_path, ros_domain_env):
    bag = _record(ros_domain_env, tmp_path)
    rows = list(read_bag(bag))
    latched = [m.data for topic, _, _, m in rows if topic == '/latched']
    burst = [m.data for topic, _, _, m in rows if topic == '/burst']
    assert latched == ['latched before the recorder']
    assert burst == list(range(BURST)), f'{BURST - len(burst)} of the burst lost'
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in meta['rosbag2_bagfile_information']['topics_with_message_count']}
    latched_qos = topics['/latched']['offered_qos_profiles']
    assert [(q['reliability'], q['durability']) for q in latched_qos] == [
        ('reliable', 'transient_local')]
    assert [(q['reliability'], q['durability']) for q in
            topics['/burst']['offered_qos_profiles']] == [('reliable', 'volatile')]
    # Infinite deadline as rosbag2 writes it (RMW_DURATION_INFINITE).
    assert latched_qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}

    # Playback offers the recorded QoS: a reliable transient-local subscription matches.
    from std_msgs.msg import String
    with Probe(ros_domain_env) as probe:
        received = probe.record('latched', String, LATCHED_QOS)
        with NodeProcess(_python_m('dq_nmpc_ros.tools.bag', 'play', bag, '--topics', 'latched',
                                   '--wait-for-subscribers', 1, '--wait-timeout', 15),
                         env=ros_domain_env, log_path=tmp_path / 'play.log') as player:
            # A transient-local request matches only a transient-local offer: with a volatile
            # offer the player would wait for the subscriber in vain (exit 1).
            probe.wait_for(lambda: received, 30.0, 'the latched message from the player')
            assert player.wait(30.0) == 0, player.log_text()
    assert [m.data for _, m in received] == ['latched before the recorder']


@pytest.mark.ros
@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_clock_playback_into_a_sim_time_controller(tmp_path, ros_domain_env):
    from rosgraph_msgs.msg import Clock
    bag = DATA / 'circle_bag'
    stamps = [t for topic, _, t, _ in read_bag(bag, ['odom'])]
    overrides = {'use_sim_time': True, 'publish_predicted_path': False}
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        controller = group.start(node_argv('controller', overrides=overrides),
                                 name='controller', ready_pattern='controller ready',
                                 timeout_ready=60.0)
        setpoints = probe.record(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        clock = probe.record('/clock', Clock, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        probe.wait_for(lambda: probe.node.count_publishers(qos.TOPIC_CMD_RATES_THRUST) >= 1,
                       10.0, 'the controller on cmd/rates_thrust')
        player = group.start(_python_m('dq_nmpc_ros.tools.bag', 'play', bag, '--clock',
                                       '--wait-for-subscribers', 2, '--wait-timeout', 15),
                             name='play')
        probe.spin_until_exit(player, 60.0)
        probe.spin_for(0.5)
        assert controller.running(), controller.log_text()
        log = controller.log_text()
    clock_ns = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for _, c in clock]
    assert clock_ns == sorted(clock_ns) and len(clock_ns) > 20
    assert stamps[0] - 100_000_000 <= clock_ns[0] and clock_ns[-1] <= stamps[-1] + 100_000_000
    played = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
              for _, m in setpoints}
    print(f'--clock playback: {len(played & set(stamps))} of {len(stamps)} odometry stamps '
          f'got a setpoint; {len(clock_ns)} /clock messages')
    assert len(played & set(stamps)) >= 0.8 * len(stamps), (len(played), log[-2000:])
    assert 'refused clock skew' not in log
