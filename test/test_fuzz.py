"""Property-based fuzzing of the message layer (issue 7): never raise, never command out of bounds.

Hypothesis (the derandomized ``ci`` profile of conftest.py) draws Odometry, PoseStamped,
MultiDOFJointTrajectory and TwistStamped messages, raw MAVLink byte strings and well-formed
MAVLink messages with edge values (NaN, ±inf, huge, tiny, subnormal, empty arrays, foreign
system ids). They go through the real callbacks of a ControllerNode and a BridgeNode built in
this process (their own rclpy context, loopback discovery, a random domain; nothing is spun)
and through the MAVLink link's parser over real loopback UDP. Properties:

- no callback and no ``poll`` raises;
- every command the controller produces is finite and inside the vehicle's thrust, torque
  and rate bounds; every SET_ATTITUDE_TARGET the bridge sends has thrust in [0, 1] and rates
  inside the vehicle's limits (read back from the wire);
- accepted conversions are finite with unit quaternions; refused ones carry a reason.
"""

import collections
import math
import socket
import time

import numpy as np
import pytest
from geometry_msgs.msg import Transform, Twist, TwistStamped
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.link import MavlinkLink
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.vehicles import load_vehicle
from ros_helpers import controller_parameter_overrides, in_process_context

VEHICLE = load_vehicle('paper_quad')
EDGE = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -1e-300, 5e-324, 0.0, -0.0,
        1.7976931348623157e308, 3.4e38, -3.4e38, 1e19]
SETTINGS = settings(max_examples=60, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

#: Corruption counts for messages with many fields (mostly none, so some are accepted).
RARELY = (0,) * 30 + (1, 2)
edge = st.sampled_from(EDGE)
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), edge)


def reasonable(scale):
    return st.floats(-scale, scale, allow_nan=False, allow_infinity=False)


@st.composite
def corrupted(draw, values, counts=(0, 1, 2)):
    """``values`` (a list of floats) with some (``counts``) entries made edge/any floats."""
    values = list(values)
    for _ in range(draw(st.sampled_from(counts))):
        values[draw(st.integers(0, len(values) - 1))] = draw(any_float)
    return values


@st.composite
def state_fields(draw):
    """13 numbers (p, v_body, q xyzw-free scalar-first, ω), mostly plausible, some corrupted."""
    position = [draw(reasonable(3.0)) for _ in range(2)] + [draw(st.floats(0.0, 3.0))]
    v_body = [draw(reasonable(3.0)) for _ in range(3)]
    axis = np.array([draw(reasonable(1.0)) for _ in range(3)]) + [0.0, 0.0, 1e-3]
    angle = draw(st.floats(-math.pi, math.pi))
    q = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis / np.linalg.norm(axis)])
    q = (q * draw(st.sampled_from([1.0, -1.0, 1.03, 0.97, 1.2, 0.5]))).tolist()
    omega = [draw(reasonable(draw(st.sampled_from([0.5, 5.0, 40.0])))) for _ in range(3)]
    return draw(corrupted(position + v_body + q + omega))


def odometry_msg(fields, stamp_s):
    msg = Odometry()
    msg.header.stamp = conv.seconds_to_stamp(stamp_s)
    msg.header.frame_id = 'world'
    msg.child_frame_id = 'base_link'
    pose, twist = msg.pose.pose, msg.twist.twist
    pose.position.x, pose.position.y, pose.position.z = fields[0:3]
    twist.linear.x, twist.linear.y, twist.linear.z = fields[3:6]
    o = pose.orientation
    o.w, o.x, o.y, o.z = fields[6:10]
    twist.angular.x, twist.angular.y, twist.angular.z = fields[10:13]
    return msg


def assert_command_bounded(command):
    u = np.concatenate([[command.thrust_n, command.collective_acceleration_m_s2],
                        command.torque_n_m, command.body_rates_rad_s])
    assert np.all(np.isfinite(u)), command
    assert VEHICLE.thrust_min_n - 1e-9 <= command.thrust_n <= VEHICLE.thrust_max_n + 1e-9
    assert command.collective_acceleration_m_s2 == pytest.approx(
        command.thrust_n / VEHICLE.mass_kg)
    assert np.all(np.abs(command.torque_n_m) <= np.asarray(VEHICLE.torque_max_n_m) + 1e-9)
    assert np.all(np.abs(command.body_rates_rad_s)
                  <= np.asarray(VEHICLE.body_rate_max_rad_s) + 1e-9)


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


# --- in-process nodes -------------------------------------------------------------------------
@pytest.fixture(scope='module')
def nodes():
    """A ControllerNode and a BridgeNode (own context, loopback, random domain) and a fake PX4."""
    from rclpy.parameter import Parameter

    from dq_nmpc_ros.ros.bridge_node import BridgeNode
    from dq_nmpc_ros.ros.controller_node import ControllerNode

    port = free_udp_port()
    controller = bridge = px4 = None
    with in_process_context() as context:
        try:
            controller = ControllerNode(context=context,
                                        parameter_overrides=controller_parameter_overrides())
            bridge = BridgeNode(context=context, parameter_overrides=[
                Parameter('url', value=f'udpin:127.0.0.1:{port}'),
                Parameter('vehicle', value='paper_quad')])
            px4 = open_connection(f'udpout:127.0.0.1:{port}', 1, 1)
            px4.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0,
                                   6 << 16, 3)
            deadline = time.monotonic() + 5.0
            while not bridge.link.state.connected and time.monotonic() < deadline:
                bridge._on_poll()  # learns PX4's address from its heartbeat
                time.sleep(0.01)
            assert bridge.link.state.connected
            yield controller, bridge, px4
        finally:
            for node in (controller, bridge):
                if node is not None:
                    node.destroy_node()
            if px4 is not None:
                px4.close()


def _now(node):
    return node.get_clock().now().nanoseconds * 1e-9


def test_controller_odometry_callback_never_raises_and_commands_stay_bounded(nodes):
    stats = collections.Counter()

    @SETTINGS
    @given(fields=state_fields(),
           stamp=st.sampled_from(['now', 'future', 'zero', 'huge', 'repeat']),
           frame=st.sampled_from(['world', '', 'map']))
    def fuzz_odometry(fields, stamp, frame):
        stats['examples'] += 1
        controller = nodes[0]
        # Each example twice: with the drawn stamp and frame, then fresh and in 'world'.
        for drawn in (True, False):
            now = _now(controller)
            last = controller._last_stamp or now
            stamp_s = {'now': now, 'future': now + 5.0, 'zero': 0.0, 'huge': 4e9,
                       'repeat': last}[stamp] if drawn else now
            msg = odometry_msg(fields, stamp_s)
            msg.header.frame_id = frame if drawn else 'world'
            before = controller.counts['setpoints']
            time.sleep(0.006)  # the 200 Hz rate cap
            controller._on_odometry_bytes(serialize_message(msg))  # the subscription's
            _, state, reason = conv.odometry_to_state(msg)
            if state is None:
                assert reason
                stats['refused'] += 1
            else:
                assert np.all(np.isfinite(state))
                assert np.linalg.norm(state[6:10]) == pytest.approx(1.0, abs=1e-12)
            if controller.counts['setpoints'] > before:
                assert state is not None and msg.header.frame_id in ('world', '')
                assert stamp_s == now
                assert_command_bounded(controller._last_command)
                stats['commands'] += 1

    fuzz_odometry()
    assert stats['commands'] > 10 and stats['refused'] > 10, stats



@st.composite
def trajectories(draw):
    """MultiDOFJointTrajectory with random sizes, names, times and (edge) values."""
    msg = MultiDOFJointTrajectory()
    msg.header.frame_id = draw(st.sampled_from(['world', '', 'odom']))
    msg.joint_names = draw(st.sampled_from([['base_link']] * 6 + [[], ['a', 'b'], ['rotor']]))
    count = draw(st.integers(0, 5))
    t = 0.0
    for _ in range(count):
        point = MultiDOFJointTrajectoryPoint()
        transforms = []
        for _ in range(draw(st.sampled_from([1] * 12 + [0, 2]))):
            transform = Transform()
            p = draw(corrupted([draw(reasonable(50.0)) for _ in range(3)], RARELY))
            transform.translation.x, transform.translation.y, transform.translation.z = p
            q = np.array([1.0, 0.0, 0.0, draw(reasonable(1.2))])
            q = draw(corrupted((q / np.linalg.norm(q)).tolist(), RARELY))
            r = transform.rotation
            r.w, r.x, r.y, r.z = q
            transforms.append(transform)
        point.transforms = transforms
        for name in ('velocities', 'accelerations'):
            twists = []
            for _ in range(draw(st.sampled_from([1] * 12 + [0, 2]))):
                twist = Twist()
                v = draw(corrupted([draw(reasonable(draw(st.sampled_from([1.0, 100.0]))))
                                    for _ in range(6)], RARELY))
                (twist.linear.x, twist.linear.y, twist.linear.z,
                 twist.angular.x, twist.angular.y, twist.angular.z) = v
                twists.append(twist)
            setattr(point, name, twists)
        t += draw(st.sampled_from([0.1] * 12 + [0.0, -0.1, 1e-9, 1e6]))
        point.time_from_start = conv.seconds_to_duration(t)
        msg.points.append(point)
    return msg


def valid_trajectory(frame_id, points=5, yaw_rate=0.0):
    """A window that must be accepted: one transform and twist per point, 0.1 s apart."""
    msg = MultiDOFJointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = ['base_link']
    for k in range(points):
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        transform.translation.x, transform.translation.z = 0.1 * k, 1.0
        half_yaw = 0.5 * yaw_rate * 0.1 * k
        transform.rotation.w, transform.rotation.z = math.cos(half_yaw), math.sin(half_yaw)
        point.transforms = [transform]
        velocity = Twist()
        velocity.linear.x, velocity.angular.z = 1.0, yaw_rate
        point.velocities, point.accelerations = [velocity], [Twist()]
        point.time_from_start = conv.seconds_to_duration(0.1 * k)
        msg.points.append(point)
    return msg


#: A hovering state (p, v_body, q scalar-first, ω) for the explicit examples.
HOVER_FIELDS = [0.0, 0.0, 1.0] + [0.0] * 3 + [1.0, 0.0, 0.0, 0.0] + [0.0] * 3


def test_controller_reference_callback_never_raises_and_commands_stay_bounded(nodes):
    stats = collections.Counter()

    # Explicit examples (always run, whatever the draw): the acceptance path is exercised
    # even when every drawn window happens to be refused.
    @SETTINGS
    @given(msg=trajectories(), fields=state_fields())
    @example(msg=valid_trajectory('world'), fields=HOVER_FIELDS)
    @example(msg=valid_trajectory(''), fields=HOVER_FIELDS)
    @example(msg=valid_trajectory('world', points=2, yaw_rate=0.5), fields=HOVER_FIELDS)
    @example(msg=valid_trajectory('world', points=4, yaw_rate=-1.0), fields=HOVER_FIELDS)
    @example(msg=valid_trajectory('odom'), fields=HOVER_FIELDS)
    def fuzz_reference(msg, fields):
        stats['examples'] += 1
        controller = nodes[0]
        msg.header.stamp = conv.seconds_to_stamp(_now(controller))
        received = controller.counts['references']
        controller._on_trajectory(msg)
        samples, note = conv.trajectory_to_samples(msg, VEHICLE)
        if samples is None:
            assert note
            stats['refused'] += 1
        else:
            stats['accepted'] += 1
            assert np.all(np.diff(samples.time_s) > 0)
            assert np.allclose(np.linalg.norm(samples.rotation, axis=1), 1.0)
            for name in ('position', 'velocity', 'acceleration', 'body_rates', 'thrust_n',
                         'torque_n_m'):
                assert np.all(np.isfinite(getattr(samples, name))), name
        accepted = controller.counts['references'] > received
        assert accepted == (samples is not None and msg.header.frame_id in ('world', ''))
        # The next odometry is solved against it: the command stays bounded.
        before = controller.counts['setpoints']
        time.sleep(0.006)  # the 200 Hz rate cap
        controller._on_odometry(odometry_msg(fields, _now(controller)))
        if controller.counts['setpoints'] > before:
            assert_command_bounded(controller._last_command)
            stats['commands'] += 1




    fuzz_reference()
    assert stats['accepted'] > 3 and stats['refused'] > 10 and stats['commands'] > 10, stats
def test_controller_goal_callback_never_raises(nodes):
    stats = collections.Counter()

    @SETTINGS
    @given(fields=st.lists(any_float | reasonable(20.0), min_size=7, max_size=7),
       frame=st.sampled_from(['world', 'map']))
    def fuzz_goal(fields, frame):
        stats['examples'] += 1
        from geometry_msgs.msg import PoseStamped

        controller = nodes[0]
        msg = PoseStamped()
        msg.header.stamp = conv.seconds_to_stamp(_now(controller))
        msg.header.frame_id = frame
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z, o.w, o.x, o.y, o.z = fields
        controller._on_goal(msg)




    fuzz_goal()
    assert stats['examples'] >= 30, stats
def test_bridge_setpoint_callback_never_raises_and_sends_bounded_setpoints(nodes):
    stats = collections.Counter()

    @SETTINGS
    @given(rates=st.lists(any_float | reasonable(30.0), min_size=3, max_size=3),
       accel=any_float | st.floats(-50.0, 200.0), fresh=st.booleans())
    def fuzz_setpoint(rates, accel, fresh):
        stats['examples'] += 1
        bridge, px4 = nodes[1], nodes[2]
        msg = TwistStamped()
        if fresh:
            msg.header.stamp = bridge.get_clock().now().to_msg()
        msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = rates
        msg.twist.linear.z = accel
        forwarded = bridge.counts['setpoints_forwarded']
        bridge._on_rates_thrust(msg)
        finite = all(math.isfinite(v) for v in (*rates, accel))
        assert (bridge.counts['setpoints_forwarded'] > forwarded) == finite
        deadline = time.monotonic() + (1.0 if finite else 0.0)
        sent = []
        while True:
            sent += [m for m in read_messages(px4) if m.get_type() == 'SET_ATTITUDE_TARGET']
            if sent or time.monotonic() >= deadline:
                break
            time.sleep(0.002)
        assert len(sent) == (1 if finite else 0)
        stats['sent' if finite else 'refused'] += 1
        limits = np.asarray(VEHICLE.body_rate_max_rad_s) + 1e-6
        for m in sent:
            assert 0.0 <= m.thrust <= 1.0 and m.type_mask == 128
            frd = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate])
            assert np.all(np.isfinite(frd)) and np.all(np.abs(frd) <= limits), frd

    fuzz_setpoint()
    assert stats['sent'] > 10 and stats['refused'] > 3, stats



# --- MAVLink bytes and messages into the link (and the bridge) --------------------------------
def _encoders(mav, values, ints, text):
    """A few telemetry/command messages with fuzzed values (encoding may refuse some)."""
    f = list(values)
    return [
        lambda: mav.heartbeat_encode(ints[0] % 256, ints[1] % 256, ints[2] % 256,
                                     ints[3] % 2**32, ints[4] % 256),
        lambda: mav.attitude_quaternion_encode(ints[0] % 2**32, *f[0:7]),
        lambda: mav.odometry_encode(ints[0] % 2**64, ints[1] % 256, ints[2] % 256, *f[0:3],
                                    f[3:7], *f[7:13], [f[0]] * 21, [f[1]] * 21),
        lambda: mav.local_position_ned_encode(ints[0] % 2**32, *f[0:6]),
        lambda: mav.sys_status_encode(*(i % 2**32 for i in ints[0:3]), ints[0] % 65536,
                                      ints[1] % 65536, ints[2] % 65536 - 32768,
                                      ints[3] % 256 - 128, *(i % 65536 for i in ints[0:6])),
        lambda: mav.statustext_encode(ints[0] % 256, text),
        lambda: mav.command_ack_encode(ints[0] % 65536, ints[1] % 256),
    ]


@pytest.fixture(scope='module')
def link_pair():
    port = free_udp_port()
    from dq_nmpc_ros.mavlink.config import BridgeConfig

    link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}'))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peers = {sysid: open_connection(f'udpout:127.0.0.1:{port}', sysid, 1) for sysid in (1, 7)}
    try:
        yield link, raw, port, peers
    finally:
        link.close()
        raw.close()
        for peer in peers.values():
            peer.close()


def _poll_until_quiet(link, expect):
    """Poll until ``expect()`` or 0.5 s."""
    deadline = time.monotonic() + 0.5
    while True:
        link.poll()
        if expect() or time.monotonic() > deadline:
            return


def test_random_bytes_never_raise_and_are_counted(link_pair):
    stats = collections.Counter()

    @SETTINGS
    @given(data=st.binary(min_size=0, max_size=600),
       prefix=st.sampled_from([b'', b'\xfd', b'\xfe', b'\xfd\x09\x00\x00', b'\xfd\xff']))
    def fuzz_bytes(data, prefix):
        stats['examples'] += 1
        link, raw, port, _ = link_pair
        before = link.counters.malformed + link.counters.received + link.counters.unexpected_system
        datagram = prefix + data
        if not datagram:
            return
        raw.sendto(datagram, ('127.0.0.1', port))
        _poll_until_quiet(link, lambda: link.counters.malformed + link.counters.received
                          + link.counters.unexpected_system > before)
        after = link.counters.malformed + link.counters.received + link.counters.unexpected_system
        assert after > before  # nothing disappears silently




    fuzz_bytes()
    assert stats['examples'] >= 30, stats
def test_random_mavlink_messages_never_raise(nodes, link_pair):
    stats = collections.Counter()

    @SETTINGS
    @given(values=st.lists(any_float | reasonable(10.0), min_size=13, max_size=13),
       ints=st.lists(st.integers(0, 2**64 - 1), min_size=6, max_size=6),
       text=st.binary(max_size=50), which=st.integers(0, 6), sysid=st.sampled_from([1, 7]))
    def fuzz_messages(values, ints, text, which, sysid):
        stats['examples'] += 1
        link, _, port, peers = link_pair
        peer = peers[sysid]
        try:
            message = _encoders(peer.mav, values, ints, text)[which]()
            buffer = message.pack(peer.mav)
        except Exception:  # noqa: BLE001 - pymavlink refuses to encode some values: not a case
            return
        counters = link.counters
        counted = (counters.received, counters.unexpected_system, counters.malformed)
        peer.port.sendto(buffer, ('127.0.0.1', port))
        _poll_until_quiet(link, lambda: (link.counters.received, link.counters.unexpected_system,
                                         link.counters.malformed) != counted)
        if sysid != 1:
            assert link.counters.unexpected_system > counted[1]
            stats['foreign'] += 1
        elif link.counters.received > counted[0]:
            stats['handled'] += 1
        for value in (link.attitude, link.odometry):
            if value is not None and getattr(value, 'q_enu_flu', None) is not None:
                assert np.linalg.norm(value.q_enu_flu) == pytest.approx(1.0)
        # The same bytes through the bridge node's poll: never raises; non-finite telemetry is
        # refused, never published.
        bridge = nodes[1]
        rejected = bridge.counts['telemetry_rejected']
        bridge.link.odometry = None
        peer_px4 = nodes[2]
        peer_px4.port.sendto(buffer, ('127.0.0.1', bridge.link.connection.port.getsockname()[1]))
        link_counts = vars(bridge.link.counters).copy()
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            bridge._on_poll()
            if vars(bridge.link.counters) != link_counts:
                break
            time.sleep(0.002)
        odometry = bridge.link.odometry
        if odometry is not None and sysid == 1 and which == 2:
            state = np.concatenate([odometry.position_enu, odometry.velocity_enu,
                                    odometry.q_enu_flu, odometry.body_rates_flu])
            assert (bridge.counts['telemetry_rejected'] > rejected) == \
                (not np.all(np.isfinite(state)))


    fuzz_messages()
    assert stats['handled'] > 10 and stats['foreign'] > 3, stats
