"""End to end over MAVLink: controller -> bridge -> UDP -> px4_sim -> telemetry -> controller.

Processes (all real, loopback only, the test's random ROS domain):

- ``px4_sim`` (plain process, vehicle ``paper_quad``) sends to the bridge's loopback UDP port;
- ``px4_bridge`` (vehicle ``paper_quad``) forwards ``cmd/rates_thrust`` as SET_ATTITUDE_TARGET
  and publishes px4_sim's ODOMETRY as ``px4/odom``;
- ``controller`` (vehicle ``paper_quad``) with its ``odom`` remapped to ``px4/odom``;
- ``reference`` flying a 1 m circle at 1.5 m/s, 1 m up, started once the vehicle is armed
  in OFFBOARD.

The test process streams nothing itself: it calls ``px4_bridge/offboard`` and
``px4_bridge/arm``, records ``px4/odom`` and the reference windows, and checks the position
RMSE of ``px4/odom`` against the reference (after the first second of the circle) < 5 cm
(not judged, and the test skipped at the end, on a starved machine: ``ros_helpers.MachineCheck``).
Then the controller is killed (SIGKILL) mid-flight: the bridge stops forwarding within its
0.2 s timeout and px4_sim's COM_OF_LOSS_T (1 s) takes it out of OFFBOARD (its heartbeat
reports POSCTL), which the bridge reports.
"""

import time

import pytest
from nav_msgs.msg import Odometry
from ros_helpers import MachineCheck, node_argv, stamp_rate_hz
from test_bridge_node import BRIDGE_READY, RosPeer, bridge_argv, free_udp_port, px4_sim_argv
from test_ros_nodes import CIRCLE, CIRCLE_START, READY_TIMEOUT_S, tracking_rmse
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import ProcessGroup
from dq_nmpc_ros.vehicles import load_vehicle

pytestmark = pytest.mark.ros

VEHICLE = 'paper_quad'
FLIGHT_S = 12.0  # 1 s transition + >= 10 s compared (+ margin)


#: px4_sim's telemetry rate (Hz): the controller's odometry.
TELEMETRY_HZ = 100


@pytest.mark.flaky(reruns=2, reruns_delay=2)  # real-time loop on 2 shared cores
def test_circle_through_the_px4_bridge_and_controller_loss(tmp_path, ros_domain_env):
    vehicle = load_vehicle(VEHICLE)
    machine = MachineCheck()
    port = free_udp_port()
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        group.start(px4_sim_argv(port, '--vehicle', VEHICLE, '--telemetry-rate',
                                 str(TELEMETRY_HZ),
                                 '--initial-position', *map(str, CIRCLE_START)),
                    name='px4_sim')
        bridge = group.start(bridge_argv(port, f'vehicle:={VEHICLE}'), name='px4_bridge',
                             ready_pattern=BRIDGE_READY, timeout_ready=30)
        controller = group.start(
            node_argv('controller', overrides={'vehicle': VEHICLE}) + ['-r', 'odom:=px4/odom'],
            name='controller', ready_pattern='controller ready', timeout_ready=READY_TIMEOUT_S)
        peer = RosPeer(ros_domain_env)
        try:
            odometry = peer.record('px4/odom', Odometry, qos.SENSOR_QOS)
            references = peer.record(qos.TOPIC_REFERENCE_TRAJECTORY, MultiDOFJointTrajectory,
                                     qos.REFERENCE_SUBSCRIPTION_QOS)
            # The controller holds px4_sim's (frozen, disarmed) pose and its setpoints stream
            # through the bridge; > 1 s of stream lets OFFBOARD through.
            peer.wait_for(lambda: peer.diag('link') == 'up', 20, 'the MAVLink link')
            peer.wait_for(lambda: peer.diag('forwarding') == 'True', 20,
                          'the controller\'s setpoints through the bridge')
            time.sleep(1.3)
            response = peer.offboard()
            assert response.success, response.message
            response = peer.arm(True)
            assert response.success, response.message
            peer.wait_for(lambda: peer.diag('mode') == 'OFFBOARD' and
                          peer.diag('armed') == 'True', 5, 'OFFBOARD and armed')
            time.sleep(1.0)  # hover at the circle's start

            group.start(node_argv('reference', overrides=CIRCLE), name='reference',
                        ready_pattern='reference ready')
            peer.wait_for(lambda: references, 10, 'the first reference window')
            start_s = conv.stamp_to_seconds(references[0][1].header.stamp)
            forwarded_0, t0 = int(peer.diag('setpoints_forwarded')), time.monotonic()
            time.sleep(FLIGHT_S)
            forwarded_1, t1 = int(peer.diag('setpoints_forwarded')), time.monotonic()
            setpoint_rate = (forwarded_1 - forwarded_0) / (t1 - t0)  # mean over the flight
            clamps = int(peer.diag('thrust_clamps'))
            assert peer.diag('mode') == 'OFFBOARD' and peer.diag('forwarding') == 'True'
            flown = [(t, m) for t, m in odometry
                     if conv.stamp_to_seconds(m.header.stamp) >= start_s + 1.0]
            flown_stamps = [conv.stamp_to_seconds(m.header.stamp) for _, m in flown]
            duration = flown_stamps[-1] - flown_stamps[0]
            assert duration >= 10.0, duration
            rmse, worst = tracking_rmse(odometry, references, vehicle, start_s + 1.0)
            print(f'px4 end to end: position RMSE {rmse * 100:.2f} cm (max {worst * 100:.2f} '
                  f'cm) over {duration:.1f} s, mean setpoint rate {setpoint_rate:.1f} Hz, '
                  f'thrust clamps {clamps}, odometry {stamp_rate_hz(flown_stamps):.1f} Hz')
            # Sanity bound only (the machine is shared): PX4 itself needs > 2 Hz.
            assert setpoint_rate > 10.0, setpoint_rate

            # The controller dies mid-flight: the bridge stops forwarding (never invents a
            # setpoint), px4_sim falls back after COM_OF_LOSS_T and the bridge reports it.
            killed = time.monotonic()
            controller.stop(timeout=0.0)  # SIGINT, SIGTERM and SIGKILL back to back
            peer.wait_for(lambda: peer.diag('forwarding') == 'False', 2, 'forwarding stopped')
            stopped = time.monotonic() - killed
            peer.wait_for(lambda: peer.diag('mode') == 'POSCTL', 5, 'px4_sim leaving OFFBOARD')
            fallback = time.monotonic() - killed
            print(f'controller killed: forwarding stopped after {stopped:.2f} s, px4_sim left '
                  f'OFFBOARD after {fallback:.2f} s')
            assert 0.8 < fallback < 3.0, fallback
            assert peer.diag('offboard_exits') == '1' and peer.diag('armed') == 'True'
            assert 'autopilot left OFFBOARD on its own' in bridge.log_text()
            forwarded = int(peer.diag('setpoints_forwarded'))
            time.sleep(0.5)
            assert int(peer.diag('setpoints_forwarded')) == forwarded
        finally:
            peer.close()
        codes = group.stop_all()
    assert codes['px4_bridge'] == 0 and codes['px4_sim'] == 0 and codes['reference'] == 0, codes
    starved = machine.starved(flown_stamps, nominal_hz=TELEMETRY_HZ)
    if starved:  # the PX4 chain and the controller loss were checked; tracking cannot be
        pytest.skip(f'position RMSE {rmse:.4f} m not judged: {starved}')
    assert rmse < 0.05, f'position RMSE {rmse:.4f} m'
