"""px4_bridge with px4_sim on the floor: vehicle/armed, vehicle/landed_state, ~/kill.

Real processes on loopback: px4_sim starts on the floor, the bridge talks to it; the test's
rclpy peer streams ``cmd/rates_thrust``, calls ``px4_bridge/arm``, ``/offboard`` and
``/kill`` and reads the vehicle state topics and the link diagnostics.
"""

import time

import pytest
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger
from test_bridge_node import BRIDGE_READY, RosPeer, bridge_argv, free_udp_port, px4_sim_argv

from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import ProcessGroup

pytestmark = pytest.mark.ros

GRAVITY = 9.81


def _last(records):
    return records[-1][1].data if records else None


@pytest.mark.flaky(reruns=1, reruns_delay=2)  # real processes on 2 shared cores
def test_bridge_reports_the_vehicle_state_passes_refusals_and_kills(tmp_path, ros_domain_env):
    port = free_udp_port()
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        sim = group.start(px4_sim_argv(port, '--vehicle', 'paper_quad', '--initial-position',
                                       '0', '0', '0'), name='px4_sim')
        bridge = group.start(bridge_argv(port, 'vehicle:=paper_quad'), name='px4_bridge',
                             ready_pattern=BRIDGE_READY, timeout_ready=60)
        peer = RosPeer(ros_domain_env)
        try:
            _fly_refuse_and_kill(peer, sim, bridge)
        finally:
            peer.close()
    status = [line for line in sim.log_text().splitlines() if 'px4_sim status: ' in line]
    assert status and '"hard_landings": 1' in status[-1], status


def _fly_refuse_and_kill(peer, sim, bridge):
    armed = peer.record(qos.TOPIC_VEHICLE_ARMED, Bool, qos.VEHICLE_STATE_QOS)
    landed = peer.record(qos.TOPIC_VEHICLE_LANDED_STATE, String, qos.VEHICLE_STATE_QOS)
    kill_client = peer.node.create_client(Trigger, 'px4_bridge/kill')
    peer.wait_for(lambda: _last(armed) is False and _last(landed) == 'on_ground', 30,
                  'disarmed, on_ground')
    peer.wait_for(lambda: peer.diag('landed_state') == 'on_ground', 5, 'diagnostics')
    # Idle stream, OFFBOARD, armed on the floor; then a climb: in_air.
    peer.streaming = ([0.0, 0.0, 0.0], 0.1 * GRAVITY)
    time.sleep(1.3)
    assert peer.offboard().success and peer.arm(True).success
    peer.wait_for(lambda: _last(armed) is True, 5, 'vehicle/armed true')
    assert _last(landed) == 'on_ground'
    peer.streaming = ([0.0, 0.0, 0.0], 1.2 * GRAVITY)
    peer.wait_for(lambda: _last(landed) == 'in_air', 5, 'in_air')
    time.sleep(0.5)
    peer.streaming = ([0.0, 0.0, 0.0], GRAVITY)
    # ~/arm false passes PX4's refusal through, with its STATUSTEXT.
    response = peer.arm(False, timeout=15.0)
    assert not response.success, response
    assert 'TEMPORARILY_REJECTED' in response.message, response.message
    assert 'PX4: Disarming denied: not landed' in response.message, response.message
    assert _last(armed) is True
    # ~/kill: a forced disarm in the air; the vehicle falls (PX4 counts a disarmed vehicle
    # as landed).
    response = peer._call(kill_client, Trigger.Request(), 10.0)
    assert response.success and 'MAV_RESULT_ACCEPTED' in response.message, response
    peer.wait_for(lambda: _last(armed) is False and _last(landed) == 'on_ground', 5,
                  'killed: disarmed')
    peer.streaming = None
    log = bridge.log_text()
    assert '[ERROR]' in log and 'kill requested: forced disarm' in log, log
    time.sleep(2.0)  # the fall ends on the floor
    # Link cut: the kill needs the link and says so; the landed state is unknown.
    assert sim.stop() == 0
    peer.wait_for(lambda: peer.diag('link') == 'down', 8, 'link down')
    response = peer._call(kill_client, Trigger.Request(), 10.0)
    assert not response.success and 'link lost' in response.message, response
    peer.wait_for(lambda: _last(landed) == 'undefined', 5, 'landed state undefined')
    assert bridge.stop() == 0
