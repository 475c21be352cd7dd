"""The bridge's mocap forwarding into px4_sim's EKF2 vision path, and TIMESYNC both ways.

Real processes on loopback: px4_sim (PX4's 10 Hz TIMESYNC requests, convergence after 20
samples here) and px4_bridge (its own requests at 10 Hz); the test's rclpy node publishes
``odom`` (mocap, 0.2 m east of px4_sim's true start) at 50 Hz. The bridge forwards it as
ODOMETRY (VISION, LOCAL_NED/BODY_FRD, ROS stamps) at 30 Hz; px4_sim fuses it, so its reported
estimate (``px4/odom``) moves 0.2 m east, and its exit status counts what it took and refused.
"""

import json
import time

import numpy as np
import pytest
from test_bridge_node import BRIDGE_READY, RosPeer, bridge_argv, free_udp_port, px4_sim_argv

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros.processes import ProcessGroup

pytestmark = pytest.mark.ros

START = np.array([1.0, 2.0, 3.0])


def test_bridge_forwards_mocap_that_px4_sim_fuses(tmp_path, ros_domain_env):
    from nav_msgs.msg import Odometry

    port = free_udp_port()
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        sim = group.start(px4_sim_argv(port, '--vehicle', 'paper_quad', '--initial-position',
                                       *map(str, START), '--timesync-samples', '20'),
                          name='px4_sim')
        group.start(bridge_argv(port, 'vehicle:=paper_quad', 'timesync.convergence_samples:=20'),
                    name='px4_bridge', ready_pattern=BRIDGE_READY, timeout_ready=30)
        peer = RosPeer(ros_domain_env)
        try:
            mocap = peer.node.create_publisher(Odometry, 'odom', 10)
            peer.wait_for(lambda: peer.diag('link') == 'up' and peer.odom is not None, 20,
                          'link up and px4/odom')
            np.testing.assert_allclose(peer.position(), START, atol=1e-3)
            state = np.concatenate([START + [0.2, 0.0, 0.0], np.zeros(3),
                                    [1.0, 0.0, 0.0, 0.0], np.zeros(3)])
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                now_s = peer.node.get_clock().now().nanoseconds * 1e-9
                mocap.publish(conv.state_to_odometry(now_s, state))
                time.sleep(0.02)
            # px4_sim's estimate followed the mocap (EKF2 fusion), the truth did not move.
            np.testing.assert_allclose(peer.position(), START + [0.2, 0.0, 0.0], atol=0.03)
            peer.wait_for(lambda: peer.diag('timesync_converged') == 'True', 10,
                          "the bridge's TIMESYNC with px4_sim")
            forwarded = int(peer.diag('odometry_forwarded'))
            # px4/odom stamps now come from the two-way offset (a sanity check: the one-way
            # sync before convergence would also pass it).
            time.sleep(0.3)
            with peer.lock:
                stamp_s = conv.stamp_to_seconds(peer.odom.header.stamp)
            age = peer.node.get_clock().now().nanoseconds * 1e-9 - stamp_s
            assert 0.0 <= age < 0.1, age
        finally:
            peer.close()
        assert sim.stop() == 0
        codes = group.stop_all()
    assert codes['px4_bridge'] == 0, codes
    line = next(line for line in sim.log_text().splitlines()
                if line.startswith('px4_sim status: '))
    status = json.loads(line[len('px4_sim status: '):])
    print(f'bridge forwarded {forwarded} ODOMETRY; px4_sim: {status}')
    assert forwarded >= 60 and status['ev_received'] >= forwarded - 2, (forwarded, status)
    assert status['ev_fused'] >= 0.9 * status['ev_received'], status
    rejected = {k: v for k, v in status.items() if k.startswith('ev_') and k not in (
        'ev_received', 'ev_fused', 'ev_resets') and not k.startswith('ev_offset')}
    assert not any(rejected.values()), rejected
    # px4_sim's own TIMESYNC with the bridge converged (the bridge answers with the ROS clock).
    assert status['timesync_converged'] and status['timesync_samples'] >= 20, status
