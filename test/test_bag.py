"""dq_nmpc_ros.tools.bag: real rosbag2 files (rosbags), play/record between rclpy processes."""

import json
import re
import signal
import sys
import textwrap
import time

import pytest
from rclpy.serialization import deserialize_message

from dq_nmpc_ros.tools.bag_files import bag_info, read_bag, read_raw, write_bag
from dq_nmpc_ros.ros.processes import NodeProcess

ODOM_TYPE = 'nav_msgs/msg/Odometry'
TRAJ_TYPE = 'trajectory_msgs/msg/MultiDOFJointTrajectory'
START_NS = 1_700_000_000_000_000_000


def _odometry(i):
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec = 100 + i
    msg.header.stamp.nanosec = 1000 * i
    msg.header.frame_id = 'world'
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x = float(i)
    msg.pose.pose.position.y = -0.5 * i
    msg.pose.pose.position.z = 1.25
    msg.pose.pose.orientation.w = 0.6
    msg.pose.pose.orientation.z = 0.8
    msg.pose.covariance[0] = 0.01 * i
    msg.twist.twist.linear.x = 0.1 * i
    msg.twist.twist.angular.z = -0.2 * i
    return msg


def _trajectory(i):
    from geometry_msgs.msg import Transform, Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
    msg = MultiDOFJointTrajectory()
    msg.header.frame_id = 'world'
    msg.joint_names = ['base_link']
    for k in range(3):
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        transform.translation.x = float(i) + 0.1 * k
        transform.rotation.w = 1.0
        twist = Twist()
        twist.linear.z = 0.5 * k
        point.transforms = [transform]
        point.velocities = [twist]
        point.time_from_start.nanosec = 50_000_000 * k
        msg.points.append(point)
    return msg


def _messages(odom_count=41, odom_step_ns=50_000_000, traj_every=10):
    """Odometry every 50 ms (2 s), a trajectory with every 10th odometry, in time order."""
    out = []
    for i in range(odom_count):
        stamp = START_NS + i * odom_step_ns
        out.append(('/odom', ODOM_TYPE, stamp, _odometry(i)))
        if i % traj_every == 0:
            out.append(('reference/trajectory', None, stamp + 1, _trajectory(i // traj_every)))
    return out


def _assert_odometry_equal(a, b):
    assert a.header.stamp.sec == b.header.stamp.sec
    assert a.header.stamp.nanosec == b.header.stamp.nanosec
    assert a.header.frame_id == b.header.frame_id
    assert a.child_frame_id == b.child_frame_id
    for name in 'xyz':
        assert getattr(a.pose.pose.position, name) == getattr(b.pose.pose.position, name)
        assert getattr(a.twist.twist.linear, name) == getattr(b.twist.twist.linear, name)
        assert getattr(a.twist.twist.angular, name) == getattr(b.twist.twist.angular, name)
    for name in 'wxyz':
        assert getattr(a.pose.pose.orientation, name) == getattr(b.pose.pose.orientation, name)
    assert list(a.pose.covariance) == list(b.pose.covariance)
    assert list(a.twist.covariance) == list(b.twist.covariance)


def _assert_trajectory_equal(a, b):
    assert a.header.frame_id == b.header.frame_id
    assert list(a.joint_names) == list(b.joint_names)
    assert len(a.points) == len(b.points)
    for p, q in zip(a.points, b.points):
        assert p.time_from_start.nanosec == q.time_from_start.nanosec
        assert len(p.transforms) == len(q.transforms) == 1
        assert p.transforms[0].translation.x == q.transforms[0].translation.x
        assert p.transforms[0].rotation.w == q.transforms[0].rotation.w
        assert p.velocities[0].linear.z == q.velocities[0].linear.z


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_write_read_round_trip_and_info(tmp_path, storage, ros_domain_env):
    bag = tmp_path / 'bag'
    messages = _messages()
    counts = write_bag(bag, messages, storage=storage)
    assert counts == {'/odom': 41, '/reference/trajectory': 5}
    assert any(bag.glob('*.mcap' if storage == 'mcap' else '*.db3'))

    info = bag_info(bag)
    assert info['storage'] == storage
    assert info['message_count'] == 46
    assert info['topics'] == {'/odom': {'type': ODOM_TYPE, 'count': 41},
                              '/reference/trajectory': {'type': TRAJ_TYPE, 'count': 5}}
    assert info['duration_s'] == pytest.approx(2.0, abs=1e-6)

    read = list(read_bag(bag))
    assert len(read) == len(messages)
    for (topic, typename, stamp, msg), (rtopic, rtype, rstamp, rmsg) in zip(messages, read):
        assert rtopic == (topic if topic.startswith('/') else '/' + topic)
        assert rtype == (typename or TRAJ_TYPE)
        assert rstamp == stamp
        if rtype == ODOM_TYPE:
            _assert_odometry_equal(msg, rmsg)
        else:
            _assert_trajectory_equal(msg, rmsg)
    only = list(read_bag(bag, topics=['reference/trajectory']))
    assert [m[3].points[0].transforms[0].translation.x for m in only] == [0.0, 1.0, 2.0, 3.0,
                                                                          4.0]

    result = NodeProcess([sys.executable, '-m', 'dq_nmpc_ros.tools.bag', 'info', str(bag)],
                         env=ros_domain_env, log_path=tmp_path / 'info.log').start()
    assert result.wait(timeout=60) == 0
    text = result.log_text()
    assert re.search(r'^  /odom +41  nav_msgs/msg/Odometry$', text, re.M), text
    assert re.search(r'^  /reference/trajectory +5  ' + TRAJ_TYPE + '$', text, re.M), text
    assert 'duration: 2.000 s' in text and 'messages: 46' in text


def test_rosbags_reads_what_write_bag_wrote(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    bag = tmp_path / 'bag'
    write_bag(bag, _messages(odom_count=3))
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        rows = [(c.topic, t, store.deserialize_cdr(d, c.msgtype)) for c, t, d in
                reader.messages()]
    odom = [m for topic, _, m in rows if topic == '/odom']
    assert [m.pose.pose.position.x for m in odom] == [0.0, 1.0, 2.0]
    assert odom[2].child_frame_id == 'base_link'


@pytest.mark.parametrize('command', ['info', 'play'])
def test_bad_bag_path_exits_2_with_a_clear_error(tmp_path, command, ros_domain_env):
    missing = tmp_path / 'no_such_bag'
    child = NodeProcess([sys.executable, '-m', 'dq_nmpc_ros.tools.bag', command, str(missing)],
                        env=ros_domain_env, log_path=tmp_path / 'bad.log').start()
    try:
        assert child.wait(timeout=60) == 2
    finally:
        child.stop()
    assert f'error: not a rosbag2 folder (no metadata.yaml): {missing}' in child.log_text()


def test_record_refuses_an_existing_folder(tmp_path, ros_domain_env):
    child = NodeProcess([sys.executable, '-m', 'dq_nmpc_ros.tools.bag', 'record', str(tmp_path),
                         '--topics', 'odom'], env=ros_domain_env,
                        log_path=tmp_path / 'rec.log').start()
    try:
        assert child.wait(timeout=60) == 2
    finally:
        child.stop()
    assert 'exists already' in child.log_text()


SUBSCRIBER = """
import json, sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from nav_msgs.msg import Odometry
from trajectory_msgs.msg import MultiDOFJointTrajectory
out = open(sys.argv[1], 'w')
rclpy.init()
node = rclpy.create_node('bag_test_listener')
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

def log(topic, key):
    out.write(json.dumps([topic, key, time.monotonic()]) + '\\n')
    out.flush()

node.create_subscription(Odometry, 'odom_played',
                         lambda m: log('odom', [m.pose.pose.position.x, m.child_frame_id]), qos)
node.create_subscription(
    MultiDOFJointTrajectory, 'reference/trajectory',
    lambda m: log('traj', [m.points[0].transforms[0].translation.x, len(m.points)]), qos)
print('ready', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


@pytest.mark.ros
def test_play_delivers_every_message_in_order_at_the_rate(tmp_path, ros_domain_env):
    bag = tmp_path / 'bag'
    write_bag(bag, _messages())  # 2.0 s of data
    received = tmp_path / 'received.jsonl'
    script = tmp_path / 'listener.py'
    script.write_text(textwrap.dedent(SUBSCRIBER))
    with NodeProcess([sys.executable, str(script), str(received)], env=ros_domain_env,
                     log_path=tmp_path / 'listener.log') as listener:
        listener.wait_for_line('^ready$', timeout=30)
        with NodeProcess([sys.executable, '-m', 'dq_nmpc_ros.tools.bag', 'play', str(bag),
                          '--rate', '2.0', '--remap', '/odom:=/odom_played',
                          '--wait-for-subscribers', '2', '--wait-timeout', '20'],
                         env=ros_domain_env, log_path=tmp_path / 'play.log') as player:
            assert player.wait(timeout=60) == 0, player.log_text()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if received.exists() and len(received.read_text().splitlines()) >= 46:
                break
            time.sleep(0.05)
        assert listener.stop() in (0, -signal.SIGINT)
    rows = [json.loads(line) for line in received.read_text().splitlines()]
    odom = [r for r in rows if r[0] == 'odom']
    traj = [r for r in rows if r[0] == 'traj']
    assert [r[1] for r in odom] == [[float(i), 'base_link'] for i in range(41)]
    assert [r[1] for r in traj] == [[float(i), 3] for i in range(5)]
    # Played at rate 2: the 2.0 s of recorded time take about 1.0 s.
    span = odom[-1][2] - odom[0][2]
    assert 0.6 < span < 1.7, span
    # Interleaving follows the bag: trajectory k arrives around odometry 10 k.
    for k, row in enumerate(traj):
        assert abs(row[2] - odom[10 * k][2]) < 0.2
    assert '/odom_played: 41 messages' in player.log_text()


PUBLISHER = """
import signal, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from nav_msgs.msg import Odometry
rclpy.init()
node = rclpy.create_node('bag_test_talker')
reliability = ReliabilityPolicy.BEST_EFFORT if sys.argv[1] == 'best_effort' else (
    ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Odometry, 'odom', QoSProfile(depth=10, reliability=reliability))
print('ready', flush=True)
i = 0
try:
    while True:
        msg = Odometry()
        msg.header.frame_id = 'world'
        msg.child_frame_id = 'base_link'
        msg.pose.pose.position.x = float(i)
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)
        i += 1
        time.sleep(0.02)
except KeyboardInterrupt:
    node.destroy_node()
    rclpy.try_shutdown()
"""


@pytest.mark.ros
@pytest.mark.parametrize('storage, reliability, typed', [
    ('mcap', 'reliable', False),
    ('sqlite3', 'best_effort', True),
])
def test_record_a_live_topic_until_sigint(tmp_path, ros_domain_env, storage, reliability,
                                          typed):
    from rosbags.rosbag2 import Reader
    script = tmp_path / 'talker.py'
    script.write_text(textwrap.dedent(PUBLISHER))
    out = tmp_path / 'recorded'
    argv = [sys.executable, '-m', 'dq_nmpc_ros.tools.bag', 'record', str(out), '--topics', 'odom',
            'not_published', '--storage', storage]
    if typed:
        argv += ['--types', f'odom={ODOM_TYPE}']
    with NodeProcess([sys.executable, str(script), reliability], env=ros_domain_env,
                     log_path=tmp_path / 'talker.log') as talker:
        talker.wait_for_line('^ready$', timeout=30)
        with NodeProcess(argv, env=ros_domain_env, log_path=tmp_path / 'rec.log') as recorder:
            recorder.wait_for_line(r'^recording /odom \[nav_msgs/msg/Odometry\]', timeout=30)
            time.sleep(2.0)
            recorder.popen.send_signal(signal.SIGINT)
            assert recorder.wait(timeout=30) == 0, recorder.log_text()
        log = recorder.log_text()
    assert 'never seen (no publisher discovered)' in log and 'not_published' in log

    with Reader(out) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {'/odom': ODOM_TYPE}
        raw = [(c.topic, t, d) for c, t, d in reader.messages()]
    assert len(raw) >= 40, len(raw)  # 50 Hz for ~2 s
    assert f'/odom: {len(raw)} messages' in log
    rows = list(read_bag(out))
    xs = [m.pose.pose.position.x for _, _, _, m in rows]
    assert xs == sorted(xs) and len(set(xs)) == len(xs)
    if reliability == 'reliable':  # best effort may drop samples, even on loopback
        assert xs[-1] - xs[0] == len(xs) - 1  # nothing dropped
    assert all(m.child_frame_id == 'base_link' and m.header.frame_id == 'world' and
               m.pose.pose.orientation.w == 1.0 for _, _, _, m in rows)
    stamps = [t for _, _, t, _ in rows]
    assert stamps == sorted(stamps)
    assert 1.0 < (stamps[-1] - stamps[0]) / 1e9 < 10.0
    first = deserialize_message(raw[0][2], type(rows[0][3]))
    assert first.pose.pose.position.x == xs[0]
    assert [r[:3] for r in read_raw(out)][0][2] == stamps[0]
