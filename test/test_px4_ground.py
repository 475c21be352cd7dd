"""px4_sim on the floor over real MAVLink (loopback UDP): landed states, PX4's disarm rules.

- OFFBOARD from the floor: EXTENDED_SYS_STATE ON_GROUND -> IN_AIR -> ON_GROUND, a disarm
  refused in the air, the landing detected and the auto-disarm COM_DISARM_LAND after it.
- COM_DISARM_PRFLT: armed on the floor and never taken off -> disarmed.
- A ground station (raw pymavlink, not our link) takes off with MAV_CMD_NAV_TAKEOFF and
  lands with MAV_CMD_NAV_LAND: AUTO.TAKEOFF -> AUTO.LOITER -> AUTO.LAND -> disarmed.
"""

import math
import time

import pytest
from test_px4_sim import Px4SimProcess, free_udp_port, poll_until, start_linked, stream_for

from dq_nmpc_ros.mavlink.commands import (
    PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_TAKEOFF, PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD, px4_main_mode, px4_sub_mode,
)
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.connection import mavlink2, open_connection, read_messages
from dq_nmpc_ros.mavlink.link import MavlinkLink

ON_FLOOR = ('--initial-position', '0', '0', '0')
ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR


@pytest.fixture
def floor_sim(tmp_path):
    """``start(*px4_sim options) -> link``: px4_sim on the floor; ``.process`` the last one."""
    started = []

    def start(*extra):
        port = free_udp_port()
        link = MavlinkLink(BridgeConfig(url=f'udpin:127.0.0.1:{port}',
                                        command_ack_timeout_s=1.0))
        started.append([link, None])
        started[-1][1] = start_linked(port, link, *ON_FLOOR, *extra)
        start.process = started[-1][1]
        return link

    yield start
    for link, process in started:
        code = None if process is None else process.stop()
        link.close()
        assert code == 0, f'px4_sim exited with {code}: {process.stderr}'


def _texts(link):
    return [status.text for status in link.statustexts]


def fly_vertical(link, climb_m_s, until, timeout):
    """Stream a vertical-speed hold (thrust 0.5 + 0.15 (climb - v_z)) until ``until()``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        velocity = 0.0 if link.odometry is None else link.odometry.velocity_enu[2]
        link.send_rates_thrust((0.0, 0.0, 0.0), min(max(0.5 + 0.15 * (climb_m_s - velocity),
                                                        0.0), 1.0))
        link.poll()
        if until():
            return True
        time.sleep(0.02)
    return False


def test_offboard_from_the_floor_landed_states_refused_disarm_and_auto_disarm(floor_sim):
    link = floor_sim()
    assert poll_until(link, lambda: link.state.landed_state == ON_GROUND, timeout=5.0)
    # Idle thrust streamed, OFFBOARD, armed: still on the floor, landed.
    stream_for(link, 1.2, thrust=0.05)
    assert link.request_offboard().accepted
    assert link.arm().accepted
    stream_for(link, 1.5, thrust=0.05)
    assert link.state.armed and link.state.landed_state == ON_GROUND
    assert abs(link.odometry.position_enu[2]) < 1e-6
    # A climb (thrust above the weight): off the floor, the land detector says in the air.
    assert fly_vertical(link, 0.5, lambda: link.state.landed_state == IN_AIR, 5.0)
    assert fly_vertical(link, 0.5, lambda: link.odometry.position_enu[2] > 0.5, 5.0)
    assert 'Takeoff detected' in _texts(link)
    # A disarm in the air is refused as PX4's commander refuses it (setpoints keep coming:
    # the link's retries run in its own polls).
    pending = link.disarm(wait=False)
    assert poll_until(link, lambda: pending.done, stream=True, thrust=0.5, timeout=10.0)
    assert pending.result.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    assert 'Disarming denied: not landed' in _texts(link) and link.state.armed
    # Down: a gentle descent, then idle on the floor -> landed -> disarmed 2 s later.
    assert fly_vertical(link, -0.3, lambda: link.odometry.position_enu[2] < 0.001, 10.0)
    landed = []
    assert poll_until(link, lambda: link.state.landed_state == ON_GROUND and not landed.append(
        time.monotonic()), stream=True, thrust=0.05, timeout=5.0)
    assert link.state.armed
    assert poll_until(link, lambda: not link.state.armed, stream=True, thrust=0.05,
                      timeout=6.0)
    assert time.monotonic() - landed[0] == pytest.approx(2.0, abs=0.6)  # COM_DISARM_LAND
    texts = _texts(link)
    assert 'Landing detected' in texts and 'Disarmed by landing' in texts
    process = floor_sim.process
    assert process.stop() == 0
    status = process.status()
    assert status['touchdowns'] == 1 and status['hard_landings'] == 0, status
    assert status['touchdown_speeds_m_s'][0] == pytest.approx(0.3, abs=0.15)
    assert status['max_penetration_m'] <= 1e-3 and status['on_ground'] is True
    assert status['landed_state'] == 'on_ground' and status['disarms'] == {'landing': 1}


def test_com_disarm_prflt_disarms_a_vehicle_that_does_not_take_off(floor_sim, tmp_path):
    params = tmp_path / 'px4_sim.yaml'
    params.write_text('com_disarm_prflt: 2.0\n')
    link = floor_sim('--params', str(params))
    armed = time.monotonic()
    assert link.arm().accepted  # POSCTL on the floor: PX4 idles, waiting for a takeoff
    assert poll_until(link, lambda: link.state.armed, timeout=3.0)
    assert poll_until(link, lambda: not link.state.armed, timeout=8.0)
    assert time.monotonic() - armed == pytest.approx(2.0, abs=0.8)
    assert 'Disarmed by auto preflight disarming' in _texts(link)
    assert link.state.landed_state == ON_GROUND


def test_a_vehicle_released_in_the_air_is_not_auto_disarmed_in_flight(floor_sim, tmp_path):
    # Held in the air, armed: as PX4 after an in-air restart, the takeoff counts as detected,
    # so COM_DISARM_PRFLT does not ask for a disarm in the air (it used to, at every loop).
    params = tmp_path / 'px4_sim.yaml'
    params.write_text('com_disarm_prflt: 1.0\n')
    link = floor_sim('--params', str(params), '--initial-position', '0.0', '0.0', '1.5')
    assert link.arm().accepted  # POSCTL: it holds where it was released
    assert poll_until(link, lambda: link.state.armed, timeout=3.0)
    poll_until(link, lambda: False, timeout=2.5)
    assert link.state.armed and link.state.landed_state == IN_AIR
    assert not any('Disarming denied' in text for text in _texts(link)), _texts(link)


def _gcs_wait(gcs, state, predicate, timeout, what):
    """Read the ground station's messages into ``state`` until ``predicate(state)``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for msg in read_messages(gcs):
            kind = msg.get_type()
            if kind == 'HEARTBEAT' and msg.get_srcSystem() == 1:
                state['mode'] = (px4_main_mode(msg.custom_mode), px4_sub_mode(msg.custom_mode))
                state['armed'] = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == 'EXTENDED_SYS_STATE':
                state['landed'] = msg.landed_state
                state.setdefault('landed_seen', []).append(msg.landed_state)
            elif kind == 'LOCAL_POSITION_NED':
                state['up'] = -msg.z
            elif kind == 'COMMAND_ACK':
                state.setdefault('acks', []).append((msg.command, msg.result))
            elif kind == 'STATUSTEXT':
                state.setdefault('texts', []).append(msg.text)
        if predicate(state):
            return
        time.sleep(0.01)
    raise AssertionError(f'timed out after {timeout} s waiting for {what}: {state}')


def test_a_ground_station_takes_off_and_lands_with_nav_takeoff_and_nav_land():
    port = free_udp_port()
    gcs = open_connection(f'udpin:127.0.0.1:{port}', 255, 190)  # a GCS, not our link
    sim = Px4SimProcess(port, *ON_FLOOR)
    try:
        state = {}
        _gcs_wait(gcs, state, lambda s: s.get('landed') == ON_GROUND, 30.0, 'px4_sim')
        # NAV_TAKEOFF without an altitude (NaN): MIS_TAKEOFF_ALT (2.5 m) above the vehicle.
        gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan,
                                  math.nan, math.nan, math.nan)
        gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                  0, 0, 0)
        _gcs_wait(gcs, state, lambda s: len(s.get('acks', [])) >= 2, 5.0, 'two ACKs')
        assert state['acks'][:2] == [(mavlink2.MAV_CMD_NAV_TAKEOFF, 0),
                                     (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)]
        assert state['mode'] == (PX4_MAIN_MODE_AUTO, PX4_AUTO_TAKEOFF)
        _gcs_wait(gcs, state, lambda s: s.get('landed') == mavlink2.MAV_LANDED_STATE_TAKEOFF,
                  5.0, 'landed state TAKEOFF')
        # Within NAV_MC_ALT_RAD (0.8 m) of 2.5 m: done, AUTO.LOITER, in the air.
        _gcs_wait(gcs, state, lambda s: s.get('mode') == (PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER),
                  15.0, 'AUTO.LOITER after the takeoff')
        assert state['up'] >= 2.5 - 0.8 - 0.1
        _gcs_wait(gcs, state, lambda s: s.get('landed') == IN_AIR and abs(s['up'] - 2.5) < 0.1,
                  10.0, 'loitering at 2.5 m')
        assert any('Using default takeoff altitude: 2.5 m' in t for t in state['texts'])
        # NAV_LAND: AUTO.LAND, LANDING at MPC_LAND_SPEED, landed, disarmed (COM_DISARM_LAND).
        gcs.mav.command_long_send(1, 1, mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, math.nan,
                                  math.nan, math.nan, math.nan)
        _gcs_wait(gcs, state, lambda s: s.get('landed') == mavlink2.MAV_LANDED_STATE_LANDING,
                  5.0, 'landed state LANDING')
        assert state['mode'] == (PX4_MAIN_MODE_AUTO, PX4_AUTO_LAND)
        descent_from = (time.monotonic(), state['up'])
        _gcs_wait(gcs, state, lambda s: s['up'] < 1.0, 10.0, 'the descent')
        speed = (descent_from[1] - state['up']) / (time.monotonic() - descent_from[0])
        assert speed == pytest.approx(0.7, abs=0.2)  # MPC_LAND_SPEED
        _gcs_wait(gcs, state, lambda s: s.get('landed') == ON_GROUND, 15.0, 'ON_GROUND')
        _gcs_wait(gcs, state, lambda s: s.get('armed') is False, 6.0, 'the auto-disarm')
        assert any('Landing at current position' in t for t in state['texts'])
        assert any('Disarmed by landing' in t for t in state['texts'])
        seen = [s for i, s in enumerate(state['landed_seen'])
                if i == 0 or s != state['landed_seen'][i - 1]]
        assert seen == [ON_GROUND, mavlink2.MAV_LANDED_STATE_TAKEOFF, IN_AIR,
                        mavlink2.MAV_LANDED_STATE_LANDING, ON_GROUND], seen
        assert sim.stop() == 0
        status = sim.status()
        assert status['touchdowns'] == 1 and status['hard_landings'] == 0
        assert status['touchdown_speeds_m_s'][0] == pytest.approx(0.7, abs=0.15)
    finally:
        sim.stop()
        gcs.close()


def test_offboard_loss_on_the_floor_and_in_flight_modes_keep_px4s_mode_names(floor_sim):
    link = floor_sim()
    stream_for(link, 1.2, thrust=0.05)
    assert link.request_offboard().accepted and link.arm().accepted
    assert poll_until(link, lambda: link.state.main_mode == PX4_MAIN_MODE_OFFBOARD)
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE,
                               (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_AUTO,
                                PX4_AUTO_LOITER))
    assert result.accepted
    assert poll_until(link, lambda: link.state.mode_name == 'AUTO.LOITER')
    # AUTO.MISSION is not flown by px4_sim: unsupported.
    result = link.send_command(mavlink2.MAV_CMD_DO_SET_MODE,
                               (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_AUTO, 4))
    assert result.result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert link.disarm().accepted  # on the floor: a plain disarm is accepted


def test_the_shipped_parameters_are_px4s_defaults():
    from dq_nmpc_ros.common.paths import config_file
    from dq_nmpc_ros.tools.px4_sim_config import Px4SimConfig

    config = Px4SimConfig.from_yaml(config_file('px4_sim.yaml'))
    assert config == Px4SimConfig()
    # PX4 main's defaults (commander_params.yaml, navigator, mc_pos_control params).
    assert (config.com_disarm_land, config.com_disarm_prflt, config.com_spoolup_time) == \
        (2.0, 10.0, 1.0)
    assert (config.mis_takeoff_alt, config.nav_mc_alt_rad) == (2.5, 0.8)
    assert (config.mpc_tko_speed, config.mpc_land_speed, config.mpc_z_p) == (1.5, 0.7, 1.0)
    assert (config.mpc_thr_min, config.mpc_thr_hover, config.mpc_manthr_min) == \
        (0.12, 0.5, 0.08)
    assert config.extended_sys_state_rate_hz == 5.0
    with pytest.raises(ValueError, match='mpc_thr_min < mpc_thr_hover'):
        config.replace(mpc_thr_hover=0.1)
