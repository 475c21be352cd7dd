"""MavlinkLink over real loopback UDP, against pymavlink's own parser on the other end."""

import math
import socket
import time

import numpy as np
import pytest

from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.commands import px4_custom_mode, px4_main_mode
from dq_nmpc_ros.mavlink.connection import connection_string, mavlink2, open_connection
from dq_nmpc_ros.mavlink.link import MavlinkLink
from dq_nmpc_ros.mavlink.signing import load_signing_key

KEY = bytes(range(32))


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


class Clock:
    """A settable clock (s) for the link's time-driven logic."""

    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def recv_type(conn, msg_type, timeout=2.0):
    msg = conn.recv_match(type=msg_type, blocking=True, timeout=timeout)
    assert msg is not None, f'no {msg_type} within {timeout} s'
    return msg


def poll_until(link, predicate, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.poll()
        if predicate():
            return True
        time.sleep(0.005)
    return False


def px4_heartbeat(peer, main_mode=3, armed=False):
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    peer.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base,
                            px4_custom_mode(main_mode), mavlink2.MAV_STATE_STANDBY)


@pytest.fixture
def pair():
    """(link listening on a free port, autopilot-side peer connected to it, clock=None)."""
    made = []

    def make(clock=None, peer_sysid=1, time_base_ns=time.time_ns, **changes):
        port = free_udp_port()
        config = BridgeConfig(url=f'udpin:127.0.0.1:{port}', **changes)
        link = MavlinkLink(config, clock=time.monotonic if clock is None else clock,
                           time_base_ns=time_base_ns)
        peer = open_connection(f'udpout:127.0.0.1:{port}', peer_sysid, 1)
        made.extend([link, peer])
        px4_heartbeat(peer)  # tells the link where the autopilot is
        assert poll_until(link, lambda: link.state.heartbeat_count >= 1 or peer_sysid != 1)
        return link, peer

    yield make
    for item in made:
        item.close()


# -- URLs and small helpers ----------------------------------------------------------------

def test_connection_strings():
    assert connection_string('serial:/dev/ttyACM0:921600') == ('/dev/ttyACM0', {'baud': 921600})
    assert connection_string('udpin:0.0.0.0:14540') == ('udpin:0.0.0.0:14540', {})
    assert connection_string('udpout:127.0.0.1:14580') == ('udpout:127.0.0.1:14580', {})
    assert connection_string('tcp:127.0.0.1:5760')[0] == 'tcp:127.0.0.1:5760'
    for bad in ('udp:1.2.3.4:5', 'serial:/dev/ttyS0', 'udpin:host:port', 'udpin', 42):
        with pytest.raises(ValueError):
            connection_string(bad)


def test_px4_custom_mode_bits():
    assert px4_custom_mode(6) == 6 << 16
    assert px4_main_mode(6 << 16 | 3 << 24) == 6


def test_signing_key_files(tmp_path):
    raw = tmp_path / 'raw.key'
    raw.write_bytes(KEY)
    hexed = tmp_path / 'hex.key'
    hexed.write_text(KEY.hex() + '\n')
    assert load_signing_key(raw) == KEY and load_signing_key(hexed) == KEY
    bad = tmp_path / 'bad.key'
    bad.write_text('short')
    with pytest.raises(ValueError, match='32 raw bytes'):
        load_signing_key(bad)
    with pytest.raises(ValueError, match='not found'):
        load_signing_key(tmp_path / 'none.key')


# -- what the link sends -------------------------------------------------------------------

def test_heartbeat_contents_and_rate(pair):
    clock = Clock()
    link, peer = pair(clock=clock)
    sent = link.counters.heartbeats_sent  # the first heartbeat went out at start
    for t, expected in ((100.5, 0), (101.0, 1), (101.5, 1), (102.0, 2), (105.5, 3)):
        clock.t = t
        link.tick()
        assert link.counters.heartbeats_sent - sent == expected, t
    msg = recv_type(peer, 'HEARTBEAT')
    assert msg.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
    assert msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert msg.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame


def test_set_attitude_target_rates_in_frd(pair):
    link, peer = pair()
    link.send_rates_thrust([0.1, -0.2, 0.3], 0.55)
    msg = recv_type(peer, 'SET_ATTITUDE_TARGET')
    assert msg.type_mask == 128
    assert list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    assert msg.body_roll_rate == pytest.approx(0.1)
    assert msg.body_pitch_rate == pytest.approx(0.2)
    assert msg.body_yaw_rate == pytest.approx(-0.3)
    assert msg.thrust == pytest.approx(0.55)
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert link.counters.setpoints_sent == 1
    for bad in (1.2, -0.1, math.nan):
        with pytest.raises(ValueError, match='thrust_normalized'):
            link.send_rates_thrust([0.0, 0.0, 0.0], bad)
    with pytest.raises(ValueError, match='body_rates_flu'):
        link.send_rates_thrust([0.0, math.inf, 0.0], 0.5)


def test_odometry_out_in_ned_frd(pair):
    link, peer = pair()
    q_enu = quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)  # facing north: NED identity
    link.send_odometry([1.0, 2.0, 3.0], q_enu, [0.5, 1.5, -0.25], [0.1, 0.2, 0.3],
                       time_usec=123456789)
    msg = recv_type(peer, 'ODOMETRY')
    assert msg.time_usec == 123456789
    assert msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED
    assert msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
    assert msg.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION
    np.testing.assert_allclose([msg.x, msg.y, msg.z], [2.0, 1.0, -3.0])
    np.testing.assert_allclose(msg.q, [1.0, 0.0, 0.0, 0.0], atol=1e-7)
    # Velocity north 1.5, east 0.5, up -0.25 = body FRD (1.5, 0.5, 0.25) when facing north.
    np.testing.assert_allclose([msg.vx, msg.vy, msg.vz], [1.5, 0.5, 0.25], atol=1e-6)
    np.testing.assert_allclose([msg.rollspeed, msg.pitchspeed, msg.yawspeed],
                               [0.1, -0.2, -0.3], atol=1e-7)
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    assert link.counters.odometry_sent == 1


def test_odometry_round_trip_through_both_parsers(pair):
    link, peer = pair()
    q = quat_multiply(quat_from_axis_angle([0.0, 0.0, 1.0], 0.7),
                      quat_from_axis_angle([1.0, 1.0, 0.0] / np.sqrt(2.0), 0.3))
    sent = ([0.3, -1.2, 2.5], q, [1.0, -0.4, 0.2], [0.05, -0.3, 0.6])
    link.send_odometry(*sent, time_usec=42)
    msg = recv_type(peer, 'ODOMETRY')
    # Echo the exact fields back as if the autopilot reported them.
    peer.mav.odometry_send(msg.time_usec, msg.frame_id, msg.child_frame_id, msg.x, msg.y,
                           msg.z, msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed,
                           msg.pitchspeed, msg.yawspeed, msg.pose_covariance,
                           msg.velocity_covariance, 0, msg.estimator_type)
    assert poll_until(link, lambda: link.odometry is not None)
    odom = link.odometry
    np.testing.assert_allclose(odom.position_enu, sent[0], atol=1e-6)
    assert min(np.linalg.norm(odom.q_enu_flu - q), np.linalg.norm(odom.q_enu_flu + q)) < 1e-6
    np.testing.assert_allclose(odom.velocity_enu, sent[2], atol=1e-6)
    np.testing.assert_allclose(odom.body_rates_flu, sent[3], atol=1e-6)
    assert odom.time_usec == 42 and odom.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_VISION


# -- what the link parses ------------------------------------------------------------------

def test_autopilot_heartbeat_state_and_link_loss(pair):
    clock = Clock()
    link, peer = pair(clock=clock)
    px4_heartbeat(peer, main_mode=6, armed=True)
    assert poll_until(link, lambda: link.state.offboard)
    state = link.state
    assert state.armed and state.main_mode == 6 and state.custom_mode == 6 << 16
    assert state.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and state.connected
    assert not state.link_lost
    clock.t += 2.9
    link.tick()
    assert state.connected and not state.link_lost
    clock.t += 0.2
    link.tick()
    assert state.link_lost and not state.connected


def test_a_gcs_heartbeat_is_not_the_vehicle(pair):
    link, peer = pair()
    count = link.state.heartbeat_count
    gcs = open_connection(f'udpout:127.0.0.1:{link.config.url.rsplit(":", 1)[1]}', 1, 190)
    try:
        gcs.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert poll_until(link, lambda: link.counters.received >= 2)
        assert link.state.heartbeat_count == count
    finally:
        gcs.close()


def test_telemetry_in_enu_flu(pair):
    link, peer = pair()
    # Level, facing east in NED terms (yaw +90°) = ENU/FLU identity.
    q_ned = quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)
    peer.mav.attitude_quaternion_send(1000, *q_ned, 0.1, 0.2, 0.3)
    peer.mav.local_position_ned_send(1001, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)
    peer.mav.sys_status_send(0, 0, 0, 0, 15870, -1, 87, 0, 0, 0, 0, 0, 0)
    peer.mav.statustext_send(mavlink2.MAV_SEVERITY_WARNING, b'Offboard control lost')
    assert poll_until(link, lambda: None not in (link.attitude, link.local_position,
                                                 link.battery) and link.statustexts)
    np.testing.assert_allclose(link.attitude.q_enu_flu, [1.0, 0.0, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(link.attitude.body_rates_flu, [0.1, -0.2, -0.3], atol=1e-7)
    assert link.attitude.time_boot_ms == 1000
    np.testing.assert_allclose(link.local_position.position_enu, [2.0, 1.0, 3.0], atol=1e-7)
    np.testing.assert_allclose(link.local_position.velocity_enu, [0.2, 0.1, 0.3], atol=1e-7)
    assert link.battery.voltage_v == pytest.approx(15.87)
    assert link.battery.remaining_pct == 87.0
    text = link.statustexts[-1]
    assert text.text == 'Offboard control lost'
    assert text.severity == mavlink2.MAV_SEVERITY_WARNING


def test_unknown_battery_and_local_frame_odometry(pair):
    link, peer = pair()
    peer.mav.sys_status_send(0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)
    # Velocity in the local NED frame (child LOCAL_NED): north 1 -> ENU y 1.
    peer.mav.odometry_send(7, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED,
                           0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                           [math.nan] * 21, [math.nan] * 21)
    assert poll_until(link, lambda: link.battery is not None and link.odometry is not None)
    assert link.battery.voltage_v is None and link.battery.remaining_pct is None
    np.testing.assert_allclose(link.odometry.velocity_enu, [0.0, 1.0, 0.0], atol=1e-7)


def test_statustext_history_is_bounded(pair):
    link, peer = pair(statustext_history=3)
    for i in range(6):
        peer.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, f'msg {i}'.encode())
    assert poll_until(link, lambda: link.statustexts and link.statustexts[-1].text == 'msg 5')
    assert [s.text for s in link.statustexts] == ['msg 3', 'msg 4', 'msg 5']


# -- commands ------------------------------------------------------------------------------

def test_offboard_refused_before_streaming(pair):
    clock = Clock()
    link, peer = pair(clock=clock)
    result = link.request_offboard()
    assert not result.accepted and result.result is None and 'refused' in result.message
    # 1 Hz is not a stream; 0.5 s at 20 Hz is too short.
    for i in range(3):
        clock.t += 1.0
        link.send_rates_thrust([0.0, 0.0, 0.0], 0.5)
    assert not link.request_offboard().accepted
    for i in range(10):
        clock.t += 0.05
        link.send_rates_thrust([0.0, 0.0, 0.0], 0.5)
    assert not link.offboard_ready() and not link.request_offboard().accepted
    assert link.counters.commands_sent == 0
    assert peer.recv_match(type='COMMAND_LONG', blocking=True, timeout=0.2) is None
    # After >= 1 s at 20 Hz the request goes out.
    for i in range(12):
        clock.t += 0.05
        link.send_rates_thrust([0.0, 0.0, 0.0], 0.5)
    assert link.offboard_ready() and link.stream.rate_hz(clock.t) == pytest.approx(20.0)
    pending = link.request_offboard(wait=False)
    msg = recv_type(peer, 'COMMAND_LONG')
    assert msg.command == mavlink2.MAV_CMD_DO_SET_MODE
    assert (msg.param1, msg.param2) == (1.0, 6.0)
    peer.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_ACCEPTED)
    assert poll_until(link, lambda: pending.done)
    assert pending.result.accepted and pending.result.result == 0
    # A gap > 0.5 s restarts the stream.
    clock.t += 0.6
    assert not link.offboard_ready()


def test_arm_disarm_commands_and_denial(pair):
    link, peer = pair()
    pending = link.arm(wait=False)
    msg = recv_type(peer, 'COMMAND_LONG')
    assert msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
    assert (msg.param1, msg.param2) == (1.0, 0.0)
    assert (msg.target_system, msg.target_component) == (1, 1)
    peer.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_DENIED)
    assert poll_until(link, lambda: pending.done)
    assert not pending.result.accepted and pending.result.result == mavlink2.MAV_RESULT_DENIED
    assert 'DENIED' in pending.result.message
    pending = link.disarm(force=True, wait=False)
    msg = recv_type(peer, 'COMMAND_LONG')
    assert (msg.param1, msg.param2) == (0.0, 21196.0)
    peer.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_IN_PROGRESS)
    peer.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_ACCEPTED)
    assert poll_until(link, lambda: pending.done)
    assert pending.result.accepted


def test_command_ack_timeout(pair):
    link, peer = pair(command_ack_timeout_s=0.3)
    start = time.monotonic()
    result = link.arm()
    elapsed = time.monotonic() - start
    assert not result.accepted and result.result is None and 'no COMMAND_ACK' in result.message
    assert 0.25 <= elapsed < 5.0
    assert recv_type(peer, 'COMMAND_LONG').command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


# -- bad input -----------------------------------------------------------------------------

def test_malformed_bytes_are_counted_not_raised(pair):
    link, peer = pair()
    port = int(link.config.url.rsplit(':', 1)[1])
    good = mavlink2.MAVLink_statustext_message(6, b'good').pack(peer.mav)
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF  # break the CRC
    truncated_header = bytes([0xFD, 0x09, 0x00])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for data in (b'\x00\x01garbage\xff', bytes(corrupted), truncated_header,
                     bytes(range(256)), good):
            raw.sendto(data, ('127.0.0.1', port))
    assert poll_until(link, lambda: link.statustexts and link.statustexts[-1].text == 'good')
    assert link.counters.malformed >= 3
    assert link.counters.io_errors == 0


def test_unexpected_system_is_ignored(pair):
    link, peer = pair()
    port = int(link.config.url.rsplit(':', 1)[1])
    stranger = open_connection(f'udpout:127.0.0.1:{port}', 42, 1)
    try:
        px4_heartbeat(stranger, main_mode=6, armed=True)
        stranger.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, b'hello')
        assert poll_until(link, lambda: link.counters.unexpected_system >= 2)
        assert not link.state.armed and not link.state.offboard
        assert not link.statustexts
    finally:
        stranger.close()


# -- signing -------------------------------------------------------------------------------

def _signed_peer(port, key):
    peer = open_connection(f'udpout:127.0.0.1:{port}', 1, 1)
    if key is not None:
        peer.setup_signing(key, sign_outgoing=True)
    return peer


def test_signed_link_works_and_refuses_wrong_key_and_unsigned(tmp_path):
    port = free_udp_port()
    key_file = tmp_path / 'link.key'
    key_file.write_text(KEY.hex())
    link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}',
                                    signing_key_file=str(key_file)))
    peers = [_signed_peer(port, key) for key in (KEY, bytes(32 * [7]), None)]
    good, wrong, unsigned = peers
    try:
        px4_heartbeat(good, main_mode=3)
        assert poll_until(link, lambda: link.state.heartbeat_count == 1)
        # Our outgoing messages are signed and verify with the shared key.
        link.send_heartbeat()
        msg = recv_type(good, 'HEARTBEAT')
        assert msg.get_signed()
        px4_heartbeat(wrong, main_mode=6, armed=True)
        assert poll_until(link, lambda: link.counters.bad_signature >= 1)
        px4_heartbeat(unsigned, main_mode=6, armed=True)
        assert poll_until(link, lambda: link.counters.unsigned_rejected >= 2)
        assert link.state.heartbeat_count == 1 and not link.state.armed
        assert link.counters.malformed == 0
        # The signed autopilot still gets through.
        px4_heartbeat(good, main_mode=6, armed=True)
        assert poll_until(link, lambda: link.state.offboard and link.state.armed)
    finally:
        for peer in peers:
            peer.close()
        link.close()


def test_unsigned_peer_cannot_read_a_signed_link():
    port = free_udp_port()
    link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}'))
    link.setup_signing(KEY)
    peer = _signed_peer(port, bytes(32 * [9]))
    peer.mav.signing.allow_unsigned_callback = None
    try:
        px4_heartbeat(peer)
        assert poll_until(link, lambda: link.counters.bad_signature >= 1)
        link.send_heartbeat()
        assert peer.recv_match(type='HEARTBEAT', blocking=True, timeout=0.3) is None
        assert peer.mav.signing.badsig_count >= 1
    finally:
        peer.close()
        link.close()
    with pytest.raises(ValueError, match='32 bytes'):
        MavlinkLink.setup_signing(link, b'short')


# -- other transports ----------------------------------------------------------------------

def free_tcp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


@pytest.mark.parametrize('transport', ['udpout', 'tcp'])
def test_udpout_and_tcp_transports(transport):
    from pymavlink import mavutil

    port = free_udp_port() if transport == 'udpout' else free_tcp_port()
    listen = 'udpin' if transport == 'udpout' else 'tcpin'
    peer = mavutil.mavlink_connection(f'{listen}:127.0.0.1:{port}', source_system=1,
                                      source_component=1, dialect='common')
    link = None
    try:
        link = MavlinkLink(BridgeConfig(url=f'{transport}:127.0.0.1:{port}'))
        link.send_rates_thrust([0.0, 0.0, 0.1], 0.4)
        msg = recv_type(peer, 'SET_ATTITUDE_TARGET')
        assert msg.body_yaw_rate == pytest.approx(-0.1) and msg.thrust == pytest.approx(0.4)
        px4_heartbeat(peer, main_mode=6, armed=True)
        assert poll_until(link, lambda: link.state.offboard and link.state.armed)
    finally:
        if link is not None:
            link.close()
        peer.close()


def test_degenerate_quaternions_are_counted_not_raised(pair):
    link, peer = pair()
    peer.mav.attitude_quaternion_send(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    peer.mav.attitude_quaternion_send(6, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    peer.mav.odometry_send(7, 1, 12, 0.0, 0.0, 0.0, [0.0] * 4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                           [math.nan] * 21, [math.nan] * 21)
    assert poll_until(link, lambda: link.counters.malformed >= 3)
    assert link.attitude is None and link.odometry is None


def test_non_finite_telemetry_is_refused_but_nan_covariance_is_fine(pair):
    link, peer = pair()
    identity = [1.0, 0.0, 0.0, 0.0]
    peer.mav.odometry_send(7, 1, 12, math.nan, 0.0, 0.0, identity, 0.0, 0.0, 0.0, 0.0, 0.0,
                           0.0, [math.nan] * 21, [math.nan] * 21)
    peer.mav.local_position_ned_send(8, 0.0, math.inf, 0.0, 0.0, 0.0, 0.0)
    peer.mav.attitude_quaternion_send(9, 1.0, 0.0, 0.0, 0.0, math.nan, 0.0, 0.0)
    assert poll_until(link, lambda: link.counters.malformed >= 3)
    assert link.odometry is None and link.local_position is None and link.attitude is None
    # NaN covariances mean "unknown" in MAVLink: that odometry is accepted.
    peer.mav.odometry_send(10, 1, 12, 1.0, 2.0, 3.0, identity, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                           [math.nan] * 21, [math.nan] * 21)
    assert poll_until(link, lambda: link.odometry is not None)
    assert link.counters.malformed == 3


def test_serial_link_over_a_pseudo_terminal():
    # A real serial device node (a pty): the autopilot side speaks raw MAVLink bytes on the
    # master end, the link opens the slave as `serial:<dev>:<baud>` through pyserial.
    import os
    import select
    import tty

    from pymavlink.dialects.v20 import common as dialect

    master, slave = os.openpty()
    tty.setraw(slave)
    link = MavlinkLink(BridgeConfig(url=f'serial:{os.ttyname(slave)}:921600'))
    try:
        encoder = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        frame = encoder.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                         base, px4_custom_mode(6), mavlink2.MAV_STATE_ACTIVE)
        os.write(master, frame.pack(encoder))
        assert poll_until(link, lambda: link.state.heartbeat_count >= 1)
        assert link.state.armed and link.state.offboard
        link.send_rates_thrust([0.1, 0.2, 0.3], 0.5)
        parser = dialect.MAVLink(None)
        received = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not any(
                m.get_type() == 'SET_ATTITUDE_TARGET' for m in received):
            if select.select([master], [], [], 0.1)[0]:  # never block the test on a read
                received += parser.parse_buffer(os.read(master, 4096)) or []
        target = next(m for m in received if m.get_type() == 'SET_ATTITUDE_TARGET')
        assert target.type_mask == 128
        np.testing.assert_allclose([target.body_roll_rate, target.body_pitch_rate,
                                    target.body_yaw_rate], [0.1, -0.2, -0.3], atol=1e-6)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


# -- TIMESYNC and the command protocol against a raw peer --------------------------------------

def test_timesync_requests_are_answered_with_the_time_base(pair):
    link, peer = pair(time_base_ns=lambda: 123_456_789_000)
    peer.mav.timesync_send(0, 42)  # a request: tc1 = 0
    deadline = time.monotonic() + 2.0
    answer, requests = None, []
    while (answer is None or not requests) and time.monotonic() < deadline:
        link.poll()
        msg = peer.recv_match(type='TIMESYNC', blocking=True, timeout=0.05)
        if msg is not None and msg.tc1 != 0:
            answer = msg
        elif msg is not None:
            requests.append(msg)
    assert answer is not None and (answer.tc1, answer.ts1) == (123_456_789_000, 42)
    assert link.counters.timesync_answered == 1
    # The link's own requests (10 Hz) carry the time base in ts1 and tc1 = 0.
    assert requests and requests[0].ts1 == 123_456_789_000


def _confirmations(link, peer, pending, answer_confirmation=None):
    """Poll until ``pending`` is done; the peer ACKs the copy with ``answer_confirmation``."""
    confirmations = []
    deadline = time.monotonic() + 3.0
    while not pending.done and time.monotonic() < deadline:
        link.poll()
        msg = peer.recv_match(type='COMMAND_LONG', blocking=True, timeout=0.01)
        if msg is not None:
            confirmations.append(msg.confirmation)
            if msg.confirmation == answer_confirmation:
                peer.mav.command_ack_send(msg.command, mavlink2.MAV_RESULT_ACCEPTED)
    return confirmations


def test_commands_are_retransmitted_with_an_incrementing_confirmation(pair):
    link, peer = pair(command_ack_timeout_s=0.1, command_retransmissions=2)
    pending = link.arm(wait=False)
    confirmations = _confirmations(link, peer, pending, answer_confirmation=1)
    assert pending.done and pending.result.accepted, pending
    assert confirmations[:2] == [0, 1]
    # Unanswered: confirmations 0, 1, 2, then it gives up.
    pending = link.disarm(wait=False)
    assert _confirmations(link, peer, pending) == [0, 1, 2]
    assert not pending.result.accepted and 'after 3 transmissions' in pending.result.message
    assert (link.counters.commands_sent, link.counters.commands_retransmitted) == (2, 3)


def test_extended_sys_state_landed_state_and_auto_sub_mode(pair):
    from dq_nmpc_ros.mavlink.commands import px4_custom_mode as custom_mode
    from dq_nmpc_ros.mavlink.telemetry import landed_state_name

    link, peer = pair()
    assert link.state.landed_state is None and landed_state_name(None) == 'undefined'
    peer.mav.extended_sys_state_send(mavlink2.MAV_VTOL_STATE_UNDEFINED,
                                     mavlink2.MAV_LANDED_STATE_LANDING)
    assert poll_until(link, lambda: link.state.landed_state == mavlink2.MAV_LANDED_STATE_LANDING)
    assert landed_state_name(link.state.landed_state) == 'landing'
    malformed = link.counters.malformed
    peer.mav.extended_sys_state_send(mavlink2.MAV_VTOL_STATE_UNDEFINED, 9)  # no such state
    assert poll_until(link, lambda: link.counters.malformed == malformed + 1)
    assert link.state.landed_state == mavlink2.MAV_LANDED_STATE_LANDING
    # AUTO.LOITER: main mode 4, sub mode 3 in bits 24-31.
    peer.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode(4, 3),
                            mavlink2.MAV_STATE_ACTIVE)
    assert poll_until(link, lambda: link.state.mode_name == 'AUTO.LOITER')
    assert (link.state.main_mode, link.state.sub_mode) == (4, 3)
