"""px4_sim as a real subprocess on a free loopback port, driven by a MavlinkLink.

``Px4SimProcess`` (also used by test_px4_protocols.py) starts it with extra options and stops it.
"""

import json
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


class Px4SimProcess:
    """px4_sim as a subprocess sending to ``udpout:127.0.0.1:port``; :meth:`stop` ends it."""

    def __init__(self, port, *extra):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'dq_nmpc_ros.tools.px4_sim', '--url',
             f'udpout:127.0.0.1:{port}', '--duration', '120', '--telemetry-rate', '50',
             '--initial-position', '0', '0', '2', *extra],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stdout = self.stderr = ''

    def stop(self):
        """SIGTERM (then SIGKILL); returns the exit code. Output in stdout / stderr."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        self.stdout, self.stderr = self.process.communicate()
        return self.process.returncode

    def status(self):
        """The status dict px4_sim printed at exit (after :meth:`stop`)."""
        line = next(line for line in self.stdout.splitlines()
                    if line.startswith('px4_sim status: '))
        return json.loads(line[len('px4_sim status: '):])


def start_linked(port_for_sim, link, *extra):
    """Start px4_sim sending to ``port_for_sim``; wait for its heartbeat on ``link``."""
    sim = Px4SimProcess(port_for_sim, *extra)
    if not poll_until(link, lambda: link.state.heartbeat_count >= 1, timeout=20.0):
        sim.stop()
        pytest.fail(f'no heartbeat from px4_sim; rc={sim.process.returncode}\n'
                    f'{sim.stdout}\n{sim.stderr}')
    return sim


@pytest.fixture
def sim():
    """(link, process): px4_sim sending to a link listening on a free loopback port."""
    port = free_udp_port()
    link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}', command_ack_timeout_s=1.0))
    process = None
    try:
        process = start_linked(port, link)
        yield link, process.process
    finally:
        code = None if process is None else process.stop()
        link.close()
    assert code == 0, f'px4_sim exited with {code}'


def test_heartbeat_mode_and_commands(sim):
    link, process = sim
    state = link.state
    assert state.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert state.vehicle_type == mavlink2.MAV_TYPE_QUADROTOR
    assert state.main_mode == PX4_MAIN_MODE_POSCTL and not state.armed
    # The autopilot itself refuses OFFBOARD without an offboard setpoint within COM_OF_LOSS_T,
    # as PX4's commander does (TEMPORARILY_REJECTED; the link retries twice, then reports it).
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_MODE_OFFBOARD))
    assert result.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and not result.accepted
    assert 'after 2 retries' in result.message
    assert poll_until(link, lambda: any('Offboard' in s.text for s in link.statustexts))
    # A command px4_sim does not know is unsupported.
    result = link.send_command(mavlink2.MAV_CMD_DO_CHANGE_SPEED)
    assert result.result == mavlink2.MAV_RESULT_UNSUPPORTED
    # Arm, see it in the heartbeat; in the air (held at 2 m until armed, then flying) a disarm
    # is refused as PX4's commander does, a forced one accepted.
    assert link.arm().accepted
    assert poll_until(link, lambda: link.state.armed)
    result = link.disarm()
    assert result.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, result
    assert poll_until(link, lambda: any(s.text == 'Disarming denied: not landed'
                                        for s in link.statustexts))
    assert link.state.armed
    assert link.disarm(force=True).accepted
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
        # px4_sim's own motors (thrust-to-weight 2, calibrated THR_MDL_FAC): 0.5 holds m g.
        assert sim.thrust.to_newtons(HOVER) == pytest.approx(sim.vehicle.hover_thrust_n)
    finally:
        sim.close()
    assert px4_sim.main(['--telemetry-rate', '10', '--duration', '0.1']) == 2
    assert px4_sim.main(['--url', 'bogus', '--duration', '0.1']) == 2
    assert px4_sim.main(['--command-script', '400=BOGUS', '--duration', '0.1']) == 2
    bad = tmp_path / 'px4_sim.yaml'
    bad.write_text('com_of_loss_t: -1.0\n')
    assert px4_sim.main(['--params', str(bad), '--duration', '0.1']) == 2
    from dq_nmpc_ros.tools.px4_sim_config import parse_command_script
    assert parse_command_script('400=in_progress, DROP;176=TEMPORARILY_REJECTED') == {
        400: ['IN_PROGRESS', 'DROP'], 176: ['TEMPORARILY_REJECTED']}
    for text in ('400', 'x=DROP', '400=NOPE', '400='):
        with pytest.raises(ValueError, match='command_script'):
            parse_command_script(text)
    assert px4_sim.main(['--url', f'udpout:127.0.0.1:{free_udp_port()}',
                         '--duration', '0.2']) == 0
