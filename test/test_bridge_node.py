"""The px4_bridge node as a real process, with px4_sim (or a pymavlink peer) on loopback UDP.

The test process is itself an rclpy node (its own context, the test's random domain,
localhost discovery): it streams ``cmd/rates_thrust``, calls ``~/arm`` and ``~/offboard`` and
listens to ``px4/odom``, ``px4/battery`` and ``diagnostics``. The bridge and px4_sim run as
separate processes and are stopped by the test.
"""

import math
import re
import os
import socket
import sys
import threading
import time

import numpy as np
import pytest

from dq_nmpc_ros.ros.processes import ProcessGroup

pytestmark = pytest.mark.ros

GRAVITY = 9.81
BRIDGE_READY = 'px4_bridge ready'


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def bridge_argv(port, *params):
    """Command line of the bridge listening on loopback ``port``; ``params``: 'name:=value'."""
    argv = [sys.executable, '-m', 'dq_nmpc_ros.ros.bridge_node', '--ros-args',
            '-p', f'url:=udpin:127.0.0.1:{port}']
    for param in params:
        argv += ['-p', param]
    return argv


def px4_sim_argv(port, *extra):
    return [sys.executable, '-m', 'dq_nmpc_ros.tools.px4_sim', '--url', f'udpout:127.0.0.1:{port}',
            '--telemetry-rate', '50', *extra]


class RosPeer:
    """The test's own rclpy node, spun in a background thread.

    ``streaming``: when set to a tuple ``(rates FLU (3,), accel m/s²)`` a 50 Hz timer
    publishes it on ``cmd/rates_thrust``; ``None`` stops it. ``odom``, ``battery`` and
    ``diagnostics`` keep the latest message of each topic (diagnostics as a dict).
    """

    def __init__(self, env, bridge='px4_bridge', odom_topic='px4/odom', rate_hz=50.0):
        import rclpy
        from dq_nmpc_ros.ros import qos
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import BatteryState
        from std_srvs.srv import SetBool, Trigger

        self._saved_env = {k: os.environ.get(k) for k in
                           ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                            'ROS_DOMAIN_ID', 'ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS')}
        for key in self._saved_env:
            if key in env:
                os.environ[key] = env[key]
            else:
                os.environ.pop(key, None)
        assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env['ROS_DOMAIN_ID']),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('bridge_test_peer', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.streaming = None
        self.published = 0
        self.odom = None
        self.odom_count = 0
        self.battery = None
        self.diagnostics = None
        self.diagnostics_history = []
        self.TwistStamped = TwistStamped
        self.bridge_name = bridge
        self.cmd_pub = self.node.create_publisher(TwistStamped, 'cmd/rates_thrust', 10)
        self.node.create_subscription(Odometry, odom_topic, self._on_odom, qos.SENSOR_QOS)
        self.node.create_subscription(BatteryState, 'px4/battery', self._on_battery, 10)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 10)
        self.arm_client = self.node.create_client(SetBool, f'{bridge}/arm')
        self.offboard_client = self.node.create_client(Trigger, f'{bridge}/offboard')
        self.SetBool, self.Trigger = SetBool, Trigger
        self.node.create_timer(1.0 / rate_hz, self._on_timer)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.01)

    def _on_timer(self):
        setpoint = self.streaming
        if setpoint is None:
            return
        self.publish(*setpoint)

    def publish(self, rates, accel):
        msg = self.TwistStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = 'base_link'
        msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (float(r) for r in rates)
        msg.twist.linear.z = float(accel)
        self.cmd_pub.publish(msg)
        self.published += 1

    def _on_odom(self, msg):
        with self.lock:
            self.odom = msg
            self.odom_count += 1

    def _on_battery(self, msg):
        self.battery = msg

    def record(self, topic, msg_type, qos_profile):
        """Record every message of ``topic`` as ``(time.monotonic(), msg)``; returns the list."""
        records = []
        self.node.create_subscription(msg_type, topic,
                                      lambda msg: records.append((time.monotonic(), msg)),
                                      qos_profile)
        return records

    def _on_diagnostics(self, msg):
        if not msg.status or not msg.status[0].name.startswith(self.bridge_name):
            return  # another node's diagnostics (the controller's, in the end-to-end test)
        values = {kv.key: kv.value for kv in msg.status[0].values}
        values['_level'] = msg.status[0].level
        values['_message'] = msg.status[0].message
        with self.lock:
            self.diagnostics = values
            self.diagnostics_history.append((time.monotonic(), values))

    def wait_for(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.02)
        raise AssertionError(f'timed out after {timeout} s waiting for {what}; last diagnostics '
                             f'{self.diagnostics}')

    def diag(self, key):
        values = self.diagnostics
        return None if values is None else values.get(key)

    def _call(self, client, request, timeout):
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f'service {client.srv_name} not available')
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        assert future.done(), f'no answer from {client.srv_name} within {timeout} s'
        return future.result()

    def arm(self, value=True, timeout=10.0):
        return self._call(self.arm_client, self.SetBool.Request(data=value), timeout)

    def offboard(self, timeout=10.0):
        return self._call(self.offboard_client, self.Trigger.Request(), timeout)

    def position(self):
        with self.lock:
            p = self.odom.pose.pose.position
            return np.array([p.x, p.y, p.z])

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self.rclpy.try_shutdown(context=self.context)
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture
def peer_factory(ros_domain_env):
    peers = []

    def make(**kwargs):
        peer = RosPeer(ros_domain_env, **kwargs)
        peers.append(peer)
        return peer

    yield make
    for peer in peers:
        peer.close()


def test_bridge_with_px4_sim(tmp_path, ros_domain_env, peer_factory):
    """Streams, OFFBOARD and arm via the services, telemetry, failsafes, link loss."""
    port = free_udp_port()
    start = np.array([1.0, 2.0, 3.0])
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        sim = group.start(px4_sim_argv(port, '--vehicle', 'paper_quad', '--initial-position',
                                       *map(str, start)), name='px4_sim')
        bridge = group.start(bridge_argv(port, 'vehicle:=paper_quad', 'link_loss_timeout_s:=1.5'),
                             name='px4_bridge', ready_pattern=BRIDGE_READY, timeout_ready=30)
        peer = peer_factory()
        from nav_msgs.msg import Odometry

        from dq_nmpc_ros.ros import qos
        records = peer.record('px4/odom', Odometry, qos.SENSOR_QOS)
        peer.wait_for(lambda: peer.diag('link') == 'up' and peer.odom is not None, 20,
                      'link up and px4/odom')
        # px4/odom: px4_sim's true state (NED/FRD on the wire) back in ENU/FLU.
        odom = peer.odom
        assert odom.header.frame_id == 'world' and odom.child_frame_id == 'base_link'
        np.testing.assert_allclose(peer.position(), start, atol=1e-3)
        q = odom.pose.pose.orientation
        np.testing.assert_allclose([q.w, q.x, q.y, q.z], [1.0, 0.0, 0.0, 0.0], atol=1e-6)
        peer.wait_for(lambda: peer.battery is not None, 5, 'px4/battery')
        assert peer.battery.voltage == pytest.approx(16.2)
        assert peer.battery.percentage == pytest.approx(0.95)
        assert peer.diag('mode') == 'POSCTL' and peer.diag('armed') == 'False'

        # Before any stream: both refused, with the reason.
        response = peer.offboard()
        assert not response.success and 'no fresh setpoint stream' in response.message
        response = peer.arm(True)
        assert not response.success and 'no fresh setpoint stream' in response.message

        # A non-finite command is refused and counted, never forwarded.
        peer.publish([math.nan, 0.0, 0.0], GRAVITY)
        peer.wait_for(lambda: peer.diag('setpoints_rejected') == '1', 5, 'rejected count')

        # Stream hover; too short a stream is refused by the bridge, > 1 s is accepted.
        peer.streaming = ([0.0, 0.0, 0.0], GRAVITY)
        time.sleep(0.4)
        response = peer.offboard()
        assert not response.success and 'refused: setpoint stream' in response.message, response
        time.sleep(1.2)
        response = peer.offboard()
        assert response.success, response.message
        response = peer.arm(True)
        assert response.success, response.message
        peer.wait_for(lambda: peer.diag('mode') == 'OFFBOARD' and peer.diag('armed') == 'True',
                      5, 'OFFBOARD and armed')
        peer.wait_for(lambda: float(peer.diag('setpoint_rate_hz')) > 40.0, 5, 'stream rate')
        rate = float(peer.diag('setpoint_rate_hz'))
        time.sleep(1.0)
        np.testing.assert_allclose(peer.position(), start, atol=0.1)  # hover holds

        # The setpoints reach the plant: more thrust climbs, a FLU yaw rate comes back.
        peer.streaming = ([0.0, 0.0, 0.3], 1.3 * GRAVITY)
        time.sleep(0.8)
        odom = peer.odom
        assert odom.twist.twist.linear.z > 0.3 and peer.position()[2] > start[2] + 0.05, odom
        assert odom.twist.twist.angular.z == pytest.approx(0.3, abs=0.05)

        # Stop streaming: the bridge stops forwarding and says so once; px4_sim's
        # COM_OF_LOSS_T (1 s) leaves OFFBOARD, and the bridge reports it.
        peer.streaming = None
        stopped = time.monotonic()
        peer.wait_for(lambda: peer.diag('forwarding') == 'False', 3, 'forwarding stopped')
        peer.wait_for(lambda: peer.diag('mode') == 'POSCTL', 5, 'px4_sim leaving OFFBOARD')
        elapsed = time.monotonic() - stopped
        assert 0.8 < elapsed < 4.0, elapsed
        assert peer.diag('offboard_exits') == '1' and peer.diag('armed') == 'True'
        log = bridge.log_text()
        assert log.count('not forwarding') == 1, log
        assert 'autopilot left OFFBOARD on its own' in log, log

        # A resumed stream is forwarded, but the bridge never re-enters OFFBOARD by itself.
        peer.streaming = ([0.0, 0.0, 0.0], GRAVITY)
        peer.wait_for(lambda: peer.diag('forwarding') == 'True', 3, 'forwarding resumed')
        time.sleep(1.5)
        assert peer.diag('mode') == 'POSCTL', peer.diagnostics
        assert 'OFFBOARD requested' not in log.split('autopilot left OFFBOARD')[1]

        # Link cut: px4_sim stops -> link down in diagnostics, arm/offboard refused.
        cut = time.monotonic()
        assert sim.stop() == 0
        assert peer.diag('link') == 'up'
        peer.wait_for(lambda: peer.diag('link') == 'down', 5, 'link down')
        assert time.monotonic() - cut < 4.0  # link_loss_timeout_s 1.5 + one heartbeat period
        assert peer.diagnostics['_level'] == b'\x02'  # DiagnosticStatus.ERROR
        for response in (peer.arm(True), peer.arm(False), peer.offboard()):
            assert not response.success and 'link lost' in response.message, response
        assert 'link down' in bridge.log_text()
        peer.streaming = None
        assert bridge.stop() == 0  # SIGINT: clean exit
    # px4/odom stamps: px4_sim's measurement times (50 Hz) on the ROS clock, increasing even
    # when messages arrive in bursts.
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in records])
    assert len(stamps) > 100 and np.all(np.diff(stamps) > 0.0)
    intervals = np.diff(stamps)
    assert 0.015 < float(np.median(intervals)) < 0.025, np.median(intervals)  # 50 Hz
    print(f'bridge setpoint rate {rate:.1f} Hz')


def test_wrench_thrust_and_mocap_forwarding(tmp_path, ros_domain_env, peer_factory):
    """cmd/wrench newtons -> normalized thrust; odom -> ODOMETRY NED/FRD at 30 Hz."""
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry

    from dq_nmpc_ros.algebra import quat_from_axis_angle
    from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages

    port = free_udp_port()
    autopilot = open_connection(f'udpout:127.0.0.1:{port}', 1, 1)  # plays PX4
    try:
        with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
            group.start(bridge_argv(port, 'vehicle:=px4_1500g', 'use_wrench:=true',
                                    'odometry_rate_hz:=30.0'),
                        name='px4_bridge', ready_pattern=BRIDGE_READY, timeout_ready=30)
            peer = peer_factory()
            wrench_pub = peer.node.create_publisher(WrenchStamped, 'cmd/wrench', 10)
            odom_pub = peer.node.create_publisher(Odometry, 'odom', 10)
            q_enu_flu = quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)  # yaw 90° ENU
            received = []
            deadline = time.monotonic() + 20.0
            sent = 0
            next_hb = 0.0
            while time.monotonic() < deadline:
                now = time.monotonic()
                if now >= next_hb:
                    autopilot.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR,
                                                 mavlink2.MAV_AUTOPILOT_PX4, 0, 6 << 16, 3)
                    next_hb = now + 0.5
                stamp = peer.node.get_clock().now().to_msg()
                wrench = WrenchStamped()
                wrench.header.stamp = stamp
                wrench.wrench.force.z = 10.0  # newtons
                wrench_pub.publish(wrench)
                odom = Odometry()
                odom.header.stamp = stamp
                odom.pose.pose.position.x, odom.pose.pose.position.y = 1.0, 2.0
                odom.pose.pose.position.z = 3.0
                o = odom.pose.pose.orientation
                o.w, o.x, o.y, o.z = (float(v) for v in q_enu_flu)
                odom.twist.twist.linear.x = 0.5  # body FLU: forward = ENU +y here
                odom.twist.twist.angular.y = 0.2
                odom_pub.publish(odom)
                peer.publish([0.1, 0.2, 0.3], 0.0)  # linear.z ignored with use_wrench
                sent += 1
                received += [(time.monotonic(), m) for m in read_messages(autopilot)]
                setpoints = [m for _, m in received if m.get_type() == 'SET_ATTITUDE_TARGET']
                if len(setpoints) >= 100:
                    break
                time.sleep(0.01)
            odometry = [(t, m) for t, m in received if m.get_type() == 'ODOMETRY']
            assert len(setpoints) >= 100, (len(setpoints), sent)
            last = setpoints[-1]
            # px4_1500g: 1.5 kg; linear map with hover 0.5 at m g.
            assert last.thrust == pytest.approx(0.5 * 10.0 / (1.5 * GRAVITY), rel=1e-5)
            assert last.type_mask == 128
            np.testing.assert_allclose(
                [last.body_roll_rate, last.body_pitch_rate, last.body_yaw_rate],
                [0.1, -0.2, -0.3], atol=1e-6)  # FLU -> FRD
            assert len(odometry) >= 20, len(odometry)
            times = np.array([t for t, _ in odometry[2:]])
            rate = (len(times) - 1) / (times[-1] - times[0])
            assert 20.0 < rate < 40.0, rate  # decimated from ~100 Hz to 30 Hz
            m = odometry[-1][1]
            assert m.frame_id == mavlink2.MAV_FRAME_LOCAL_NED
            assert m.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
            assert m.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION
            np.testing.assert_allclose([m.x, m.y, m.z], [2.0, 1.0, -3.0], atol=1e-6)
            np.testing.assert_allclose(m.q, [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # yaw 0° NED
            np.testing.assert_allclose([m.vx, m.vy, m.vz], [0.5, 0.0, 0.0], atol=1e-6)
            np.testing.assert_allclose([m.rollspeed, m.pitchspeed, m.yawspeed],
                                       [0.0, -0.2, 0.0], atol=1e-6)
            print(f'mocap forwarded at {rate:.1f} Hz')
    finally:
        autopilot.close()


def test_bad_parameters_exit_with_a_clear_message(tmp_path, ros_domain_env):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy, \
            ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        busy.bind(('127.0.0.1', 0))
        bad_timeout = group.start(bridge_argv(free_udp_port(), 'setpoint_timeout_s:=-1.0'),
                              name='bad_timeout')
        bad_vehicle = group.start(bridge_argv(free_udp_port(), 'vehicle:=no_such_quad'),
                                  name='bad_vehicle')
        port_taken = group.start(bridge_argv(busy.getsockname()[1]), name='port_taken')
        typo = group.start(bridge_argv(free_udp_port(), 'setpoint_timeout:=1.0'), name='typo')
        for process in (bad_timeout, bad_vehicle, port_taken, typo):
            assert process.wait(timeout=30) == 1, process.log_text()
    assert 'setpoint_timeout_s must be positive, got -1.0' in bad_timeout.log_text()
    assert "no vehicle file 'no_such_quad'" in bad_vehicle.log_text()
    assert 'cannot open' in port_taken.log_text()
    assert "unknown parameter(s) ['setpoint_timeout']" in typo.log_text()


def test_bridge_node_config_loads_the_shipped_file_and_refuses_bad_values():
    from dq_nmpc_ros.mavlink.config import BridgeConfig
    from dq_nmpc_ros.common.paths import config_file
    from dq_nmpc_ros.ros.bridge_node import BridgeNodeConfig

    config = BridgeNodeConfig.from_yaml(config_file('bridge.yaml'), node='px4_bridge')
    assert config.link_config == BridgeConfig.from_yaml(config_file('bridge.yaml'),
                                                        node='px4_bridge')
    assert config.vehicle == 'px4_1500g' and config.poll_rate_hz == 200.0
    for change, text in (({'poll_rate_hz': 0.0}, 'poll_rate_hz must be in [10.0, 1000.0]'),
                         ({'frame_id': 'my world'}, 'frame_id must be a non-empty frame id'),
                         ({'vehicle': ''}, 'vehicle must name a vehicle file'),
                         ({'odometry_rate_hz': 100.0}, 'odometry_rate_hz must be in [30, 50]')):
        with pytest.raises(ValueError, match=re.escape(text)):
            config.replace(**change)
