"""px4_sim against PX4's rules over real loopback UDP: offboard flow, TIMESYNC, EV, commands.

- An independent client (raw pymavlink, not our MavlinkLink) does PX4's offboard-example flow.
- TIMESYNC both ways; EKF2's EV checks accept/reject ODOMETRY by frame, type, quality, stamp.
- The command protocol (retransmission, IN_PROGRESS, TEMPORARILY_REJECTED) against scripted
  answers, and the commands and the setpoint stream through a lossy, reordering relay.
"""

import math
import time

import numpy as np
import pytest
from test_px4_sim import HOVER, free_udp_port, poll_until, start_linked, stream_for
from udp_relay import LossyRelay

from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODE_OFFBOARD
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.connection import mavlink2
from dq_nmpc_ros.mavlink.link import MavlinkLink
from dq_nmpc_ros.mavlink.timesync import TimesyncConfig

FAST_SYNC = ('--timesync-samples', '20', '--timesync-rate', '50')


def pump(link, predicate, timeout):
    """Poll the link as soon as bytes arrive (a TIMESYNC round trip must stay under 10 ms)."""
    import select

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        select.select([link.fileno()], [], [], 0.002)
        link.poll()
        if predicate():
            return True
    return False


@pytest.fixture
def linked():
    """``make(*px4_sim options, **BridgeConfig changes) -> (link, sim)``; all stopped after."""
    made = []

    def make(*extra, relay=None, **changes):
        port = free_udp_port()
        link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}', **changes))
        target = port
        if relay is not None:
            relay = LossyRelay(port, **relay)
            target = relay.port
        made.append((link, relay, None))
        sim = start_linked(target, link, *extra)
        made[-1] = (link, relay, sim)
        return link, sim, relay

    yield make
    for link, relay, sim in made:
        code = None if sim is None else sim.stop()
        if relay is not None:
            relay.close()
        link.close()
        assert code in (None, 0), f'px4_sim exited with {code}: {sim.stderr}'


# -- PX4's offboard flow by an independent client -------------------------------------------

def test_independent_client_one_setpoint_offboard_arm_and_fly():
    """PX4's offboard example in raw pymavlink: one setpoint, OFFBOARD, arm, fly body rates."""
    import os

    os.environ.setdefault('MAVLINK20', '1')
    from pymavlink import mavutil
    from test_px4_sim import Px4SimProcess

    port = free_udp_port()
    client = mavutil.mavlink_connection(f'udpin:127.0.0.1:{port}', source_system=255,
                                        source_component=190, dialect='common')
    sim = Px4SimProcess(port)
    try:
        heartbeat = client.recv_match(type='HEARTBEAT', blocking=True, timeout=20)
        assert heartbeat is not None and heartbeat.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        boot_ms = 0

        def setpoint(yaw_rate, thrust):
            client.mav.set_attitude_target_send(
                boot_ms, 1, 1, mavutil.mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, yaw_rate, thrust)

        def command(cmd, *params):
            params = list(params) + [0.0] * (7 - len(params))
            client.mav.command_long_send(1, 1, cmd, 0, *params)
            ack = client.recv_match(type='COMMAND_ACK', blocking=True, timeout=3)
            assert ack is not None and ack.command == cmd, ack
            return ack.result

        setpoint(0.0, HOVER)  # exactly one setpoint, then straight to OFFBOARD
        assert command(mavutil.mavlink.MAV_CMD_DO_SET_MODE,
                       mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                       PX4_MAIN_MODE_OFFBOARD) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == \
            mavutil.mavlink.MAV_RESULT_ACCEPTED
        # Fly: a FRD yaw rate and more thrust; the vehicle yaws and climbs.
        odometry = []
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            setpoint(-0.5, 0.6)  # FRD yaw rate -0.5 = FLU +0.5
            msg = client.recv_match(type=['ODOMETRY', 'HEARTBEAT'], blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() == 'ODOMETRY':
                odometry.append(msg)
            elif msg is not None:
                heartbeat = msg
        assert heartbeat.custom_mode >> 16 & 0xFF == PX4_MAIN_MODE_OFFBOARD
        assert heartbeat.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        last = odometry[-1]
        assert last.yawspeed == pytest.approx(-0.5, abs=0.05)
        assert -last.z > 2.05 and last.vz < -0.3, last  # NED: up is -z (started at 2 m)
    finally:
        client.close()
        assert sim.stop() == 0, sim.stderr


def test_offboard_is_refused_once_the_setpoint_is_older_than_com_of_loss_t(linked):
    link, sim, _ = linked('--offboard-loss-timeout', '0.5', command_rejected_retries=0)
    # PX4 drops a setpoint with any non-finite field (q too): no offboard signal.
    link.mav.set_attitude_target_send(0, 1, 1, 128, [math.nan, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                      HOVER)
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_MODE_OFFBOARD))
    assert result.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    _wait_named(link, 'SP_IGNORED', lambda v: v == 1)
    link.send_rates_thrust([0.0, 0.0, 0.0], HOVER)
    poll_until(link, lambda: False, timeout=0.7)  # one setpoint, then > COM_OF_LOSS_T
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_MODE_OFFBOARD))
    assert result.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    link.send_rates_thrust([0.0, 0.0, 0.0], HOVER)
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_MODE_OFFBOARD))
    assert result.accepted, result


# -- TIMESYNC and vision odometry -----------------------------------------------------------

def _ev(link, position_enu, stamp_ns, **fields):
    """One ODOMETRY to EKF2, level and facing east (ENU identity), stamped ``stamp_ns``."""
    position_ned = [position_enu[1], position_enu[0], -position_enu[2]]
    q_ned = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # yaw +90° = ENU east
    values = dict(frame_id=mavlink2.MAV_FRAME_LOCAL_NED,
                  child_frame_id=mavlink2.MAV_FRAME_BODY_FRD,
                  estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_VISION, quality=100)
    values.update(fields)
    unknown = [math.nan] + [0.0] * 20
    link.mav.odometry_send(int(stamp_ns // 1000), values['frame_id'], values['child_frame_id'],
                           *position_ned, q_ned, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, unknown, unknown,
                           0, values['estimator_type'], values['quality'])


def _wait_named(link, name, predicate, timeout=5.0):
    ok = poll_until(link, lambda: name in link.named_values and
                    predicate(link.named_values[name]), timeout=timeout)
    assert ok, (name, link.named_values)


def test_timesync_offsets_and_ev_stamps(linked, tmp_path):
    params = tmp_path / 'px4_sim.yaml'
    params.write_text('ev:\n  ev_qmin: 50\n')
    link, sim, _ = linked(*FAST_SYNC, '--params', str(params),
                          timesync=TimesyncConfig(rate_hz=50.0, convergence_samples=20))
    assert pump(link, lambda: link.timesync.converged and link.odometry is not None,
                timeout=15.0), link.timesync.status()
    # Our estimate: epoch clock - px4_sim's boot clock, which its ODOMETRY stamps show.
    last = link.odometry
    assert pump(link, lambda: link.odometry is not last, timeout=1.0)
    seen = time.time_ns() * 1e-9 - link.odometry.time_usec * 1e-6  # + the delivery latency
    assert link.timesync.offset_s == pytest.approx(seen, abs=0.05), link.timesync.status()
    assert link.counters.timesync_answered > 0  # px4_sim's own requests
    # px4_sim's own estimate converged too (px4 - companion = minus ours).
    assert pump(link, lambda: link.named_values.get('TS_CONV') == 1, timeout=15.0), \
        link.named_values
    now = time.time_ns
    # Stamps in our clock: fused. After a pause, one 0.5 s old (newer than the last one, but
    # past EKF2's 0.1 s buffer horizon): too old. Older than the newest: out of order.
    for _ in range(10):
        _ev(link, [0.0, 0.0, 2.0], now())
        poll_until(link, lambda: False, timeout=0.03)
    poll_until(link, lambda: False, timeout=0.7)
    _ev(link, [0.0, 0.0, 2.0], now() - 500_000_000)
    _ev(link, [0.0, 0.0, 2.0], now() + 200_000_000)  # waits in the buffer (future) ...
    _ev(link, [0.0, 0.0, 2.0], now())  # ... so this one is behind it: out of order
    # PX4's rules on frame, estimator type and quality (EKF2_EV_QMIN 50 here).
    _ev(link, [0.0, 0.0, 2.0], now(), frame_id=mavlink2.MAV_FRAME_LOCAL_ENU)
    _ev(link, [0.0, 0.0, 2.0], now(), estimator_type=mavlink2.MAV_ESTIMATOR_TYPE_MOCAP)
    _ev(link, [0.0, 0.0, 2.0], now(), quality=10)
    _wait_named(link, 'EV_R_QUAL', lambda v: v == 1)
    values = link.named_values
    assert values['EV_R_OLD'] == 1 and values['EV_R_ORDER'] == 1, values
    assert values['EV_R_FRAME'] == 1 and values['EV_R_TYPE'] == 1, values
    assert values['EV_FUSED'] >= 9, values
    assert sim.stop() == 0
    status = sim.status()
    assert status['ev_received'] == 16 and status['ev_too_old'] == 1, status
    # px4_sim's offset (px4 - companion) is minus ours (float64 here: NAMED_VALUE_FLOAT is
    # float32, too coarse for an epoch offset).
    assert status['timesync_offset_s'] == pytest.approx(-link.timesync.offset_s, abs=0.05)


def test_before_timesync_converges_the_receipt_time_is_used(linked):
    """PX4's sync_stamp: unsynchronized, a stamp's value does not matter (receipt time)."""
    link, sim, _ = linked()  # px4_sim at PX4's 500-sample convergence: not converged here
    for k in range(5):
        _ev(link, [0.0, 0.0, 2.0], 1_000_000_000 + k)  # nonsense stamps, 1 ns apart
        poll_until(link, lambda: False, timeout=0.05)
    _wait_named(link, 'EV_FUSED', lambda v: v == 5)
    assert link.named_values['TS_CONV'] == 0 and link.named_values['EV_R_OLD'] == 0


def test_vision_odometry_becomes_the_estimate(linked):
    """EV 0.3 m east of the truth: px4_sim's reported estimate follows it (EKF2 fusion)."""
    link, sim, _ = linked()
    assert poll_until(link, lambda: link.odometry is not None)
    start = link.odometry.position_enu.copy()
    for _ in range(40):  # 30 Hz for 1.3 s, as the bridge sends it (LOCAL_NED, BODY_FRD, VISION)
        link.send_odometry(start + [0.3, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3,
                           time_usec=time.time_ns() // 1000)
        poll_until(link, lambda: False, timeout=0.033)
    poll_until(link, lambda: False, timeout=0.2)
    np.testing.assert_allclose(link.odometry.position_enu, start + [0.3, 0.0, 0.0], atol=0.03)
    _wait_named(link, 'EV_OFF_X', lambda v: v == pytest.approx(0.3, abs=0.03))


# -- the command protocol -------------------------------------------------------------------

def test_retransmission_in_progress_and_temporarily_rejected(linked):
    link, sim, _ = linked('--command-script',
                          '400=DROP,DROP,IN_PROGRESS;176=TEMPORARILY_REJECTED,ACCEPTED',
                          command_ack_timeout_s=0.3)
    # Arm: two transmissions unanswered, the third (confirmation 2) gets IN_PROGRESS, then
    # the final ACCEPTED 0.3 s later.
    pending = link.arm(wait=False)
    assert poll_until(link, lambda: pending.progress is not None, timeout=5.0)
    assert pending.progress == 50 and pending.in_progress and pending.confirmation == 2
    assert poll_until(link, lambda: pending.done, timeout=5.0)
    assert pending.result.accepted and link.state.armed is not None
    _wait_named(link, 'CMD_CONF', lambda v: v == 2)
    assert link.named_values['CMD_NOACK'] == 2
    # OFFBOARD: TEMPORARILY_REJECTED once, sent afresh after the retry delay, accepted.
    stream_for(link, 1.1)
    result = link.request_offboard()
    assert result.accepted and 'after 1 retries' in result.message, result
    assert poll_until(link, lambda: link.state.offboard, stream=True)


def test_commands_give_up_after_the_retransmissions(linked):
    link, sim, _ = linked('--command-script', '400=DROP,DROP,DROP',
                          command_ack_timeout_s=0.2, command_retransmissions=2)
    start = time.monotonic()
    result = link.arm()
    assert not result.accepted and result.result is None
    assert 'after 3 transmissions' in result.message, result
    assert 0.55 < time.monotonic() - start < 3.0
    _wait_named(link, 'CMD_RX', lambda v: v == 3)
    assert link.arm().accepted  # the script is used up: answered normally


def test_commands_and_setpoints_survive_loss_and_reordering(linked):
    """20 % of the datagrams dropped and 10 % reordered, both ways (seeded relay)."""
    link, sim, relay = linked(relay=dict(drop=0.2, reorder=0.1, seed=7),
                              command_ack_timeout_s=0.3, command_retransmissions=6)
    assert link.arm().accepted
    stream_for(link, 1.2)
    result = link.request_offboard()
    assert result.accepted, result
    assert poll_until(link, lambda: link.state.offboard and link.state.armed, stream=True)
    stream_for(link, 2.5)  # 50 Hz with 20 % loss is still far inside COM_OF_LOSS_T
    assert link.state.offboard, 'left OFFBOARD under packet loss'
    assert abs(link.odometry.position_enu[2] - 2.0) < 0.5, link.odometry
    assert relay.dropped > 20 and relay.reordered > 10, (relay.dropped, relay.reordered)
    assert link.disarm(force=True).accepted  # in the air: only a forced disarm
