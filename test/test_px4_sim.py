"""px4_sim as a real subprocess on a free loopback port, driven by a MavlinkLink."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.commands import PX4_MAIN_MODE_OFFBOARD, PX4_MAIN_MODE_POSCTL
from dq_nmpc_ros.mavlink.connection import mavlink2
from dq_nmpc_ros.mavlink.link import MavlinkLink

ROOT = Path(__file__).resolve().parent.parent
HOVER = 0.5  # config/bridge.yaml's hover_thrust_normalized: m g in the linear map


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def poll_until(link, predicate, timeout=5.0, stream=False, rates=(0.0, 0.0, 0.0),
               thrust=HOVER):
    """Poll the link (streaming setpoints at ~50 Hz if ``stream``) until predicate()."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if stream:
            link.send_rates_thrust(rates, thrust)
        link.poll()
        if predicate():
            return True
        time.sleep(0.02)
    return False


def stream_for(link, seconds, **setpoint):
    poll_until(link, lambda: False, timeout=seconds, stream=True, **setpoint)


@pytest.fixture
def sim():
    """(link, process): px4_sim sending to a link listening on a free loopback port."""
    port = free_udp_port()
    link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}', command_ack_timeout_s=2.0))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen(
        [sys.executable, '-m', 'dq_nmpc_ros.tools.px4_sim', '--url', f'udpout:127.0.0.1:{port}',
         '--duration', '120', '--telemetry-rate', '50', '--initial-position', '0', '0', '2'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ok = poll_until(link, lambda: link.state.heartbeat_count >= 1, timeout=20.0)
        if not ok:
            process.kill()
            out, err = process.communicate(timeout=5)
            pytest.fail(f'no heartbeat from px4_sim; rc={process.returncode}\n{out}\n{err}')
        yield link, process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=5)
        process.communicate()
        link.close()
    assert process.returncode == 0, f'px4_sim exited with {process.returncode}'


def test_heartbeat_mode_and_commands(sim):
    link, process = sim
    state = link.state
    assert state.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert state.vehicle_type == mavlink2.MAV_TYPE_QUADROTOR
    assert state.main_mode == PX4_MAIN_MODE_POSCTL and not state.armed
    # The autopilot itself refuses OFFBOARD without a setpoint stream.
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_MODE_OFFBOARD))
    assert result.result == mavlink2.MAV_RESULT_DENIED and not result.accepted
    assert poll_until(link, lambda: any('Offboard' in s.text for s in link.statustexts))
    # An unknown command is unsupported.
    result = link.send_command(mavlink2.MAV_CMD_NAV_TAKEOFF)
    assert result.result == mavlink2.MAV_RESULT_UNSUPPORTED
    # Arm, see it in the heartbeat, disarm.
    assert link.arm().accepted
    assert poll_until(link, lambda: link.state.armed)
    assert link.disarm().accepted
    assert poll_until(link, lambda: not link.state.armed)
    # Telemetry arrives in ENU (2 m up), with a battery.
    assert poll_until(link, lambda: None not in (link.odometry, link.attitude, link.battery))
    assert link.odometry.position_enu[2] == pytest.approx(2.0, abs=1e-3)
    assert link.battery.voltage_v == pytest.approx(16.2)


def test_offboard_hover_then_setpoint_loss_falls_back_to_position(sim):
    link, process = sim
    assert link.arm().accepted
    assert not link.request_offboard().accepted  # refused locally: no stream yet
    stream_for(link, 1.2)
    result = link.request_offboard()
    assert result.accepted, result
    assert poll_until(link, lambda: link.state.offboard, stream=True)
    stream_for(link, 1.5)
    assert link.state.offboard and link.state.armed
    odom = link.odometry
    assert odom is not None and time.monotonic() - odom.received_s < 0.5
    # Hover thrust and zero rates hold the altitude roughly (2 m start).
    assert abs(odom.position_enu[2] - 2.0) < 0.5, odom.position_enu
    assert abs(odom.velocity_enu[2]) < 0.5, odom.velocity_enu
    # More thrust climbs (ENU z up); a FLU yaw rate comes back as the same FLU yaw rate.
    stream_for(link, 0.6, rates=(0.0, 0.0, 0.3), thrust=0.6)
    odom = link.odometry
    assert odom.velocity_enu[2] > 0.3 and odom.position_enu[2] > 2.05, odom
    assert odom.body_rates_flu[2] == pytest.approx(0.3, abs=0.05), odom.body_rates_flu
    assert link.attitude.body_rates_flu[2] == pytest.approx(0.3, abs=0.05)
    stream_for(link, 0.3)
    # Stop streaming: PX4's COM_OF_LOSS_T (1 s) takes it out of OFFBOARD into Position.
    stopped = time.monotonic()
    assert poll_until(link, lambda: not link.state.offboard, timeout=5.0)
    elapsed = time.monotonic() - stopped
    assert 0.8 < elapsed < 4.0, elapsed
    assert link.state.main_mode == PX4_MAIN_MODE_POSCTL and link.state.armed
    assert poll_until(link, lambda: any('offboard control lost' in s.text.lower()
                                        for s in link.statustexts))
    # The position hold brakes and keeps it near where OFFBOARD ended.
    z_at_loss = link.odometry.position_enu[2]
    poll_until(link, lambda: False, timeout=2.0)
    assert abs(link.odometry.position_enu[2] - z_at_loss) < 1.0, link.odometry
    assert abs(link.odometry.velocity_enu[2]) < 0.3, link.odometry


def test_sigint_exits_cleanly(sim):
    link, process = sim
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=10) == 0


def test_sim_params_vehicle_and_argument_checks(tmp_path):
    from dq_nmpc_ros.tools import px4_sim

    params = tmp_path / 'sim.yaml'
    params.write_text('sim:\n  ros__parameters:\n    plant:\n      mass_factor: 1.1\n')
    args = px4_sim.build_parser().parse_args(
        ['--url', f'udpout:127.0.0.1:{free_udp_port()}', '--sim-params', str(params),
         '--vehicle', 'paper_quad', '--initial-position', '1', '2', '3'])
    sim = px4_sim.make_sim(args)
    try:
        assert sim.plant.config.mass_factor == 1.1
        assert sim.vehicle.name == 'paper_quad'
        assert list(sim.hold_position) == [1.0, 2.0, 3.0]
        assert sim.thrust_map.to_newtons(HOVER) == pytest.approx(sim.vehicle.hover_thrust_n)
    finally:
        sim.close()
    assert px4_sim.main(['--telemetry-rate', '10', '--duration', '0.1']) == 2
    assert px4_sim.main(['--url', 'bogus', '--duration', '0.1']) == 2
    assert px4_sim.main(['--url', f'udpout:127.0.0.1:{free_udp_port()}',
                         '--duration', '0.2']) == 0
