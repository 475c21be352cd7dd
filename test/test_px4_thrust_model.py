"""px4_sim's own motors (PX4's THR_MDL_FAC curve) and a wrong bridge thrust map end to end.

The unit part checks the curve. The end-to-end part flies px4_sim + px4_bridge + controller
(real processes, loopback) in a hover: with the bridge's thrust map right (hover 0.5, as
px4_sim's thrust-to-weight 2 makes it) the altitude holds; with it 10 % off (hover 0.55) the
controller, which trusts the map, sits at a steady altitude error with its disturbance
estimator off; with the estimator on (the default) the error is removed.
"""

import time

import numpy as np
import pytest

from dq_nmpc_ros.simulation.px4_thrust import (
    Px4Thrust, Px4ThrustConfig, inverse_thrust_curve, thrust_curve,
)

VEHICLE = 'paper_quad'
START = [0.0, 0.0, 1.0]


def test_thrust_curve_and_its_inverse():
    for factor in (0.0, 0.3, 0.7, 1.0):
        for u in np.linspace(0.0, 1.0, 11):
            assert inverse_thrust_curve(thrust_curve(u, factor), factor) == pytest.approx(u)
    assert thrust_curve(0.5, 0.3) == pytest.approx(0.3 * 0.25 + 0.7 * 0.5)
    calibrated = Px4Thrust(Px4ThrustConfig(), 1.0, 9.81)  # THR_MDL_FAC = motor curve
    for n in (0.0, 0.25, 0.5, 1.0):
        assert calibrated.to_newtons(n) == pytest.approx(n * 2.0 * 9.81)
    assert calibrated.to_newtons(1.7) == pytest.approx(2.0 * 9.81)  # clamped to [0, 1]
    # PX4 set to a linear curve on motors with factor 0.5: hover needs more than n = 0.5.
    mis_set = Px4Thrust(Px4ThrustConfig(thr_mdl_fac=0.0, motor_curve_factor=0.5), 1.0, 9.81)
    assert mis_set.to_newtons(0.5) == pytest.approx(2.0 * 9.81 * (0.5 * 0.25 + 0.25))
    with pytest.raises(ValueError, match='finite'):
        calibrated.to_newtons(float('nan'))
    for bad, text in (({'thr_mdl_fac': 1.2}, 'thrust.thr_mdl_fac must be in'),
                      ({'max_thrust_to_weight': 0.9}, 'max_thrust_to_weight must exceed 1')):
        with pytest.raises(ValueError, match=text):
            Px4ThrustConfig(**bad)


def _hover_altitude_error(tmp_path, env, hover_thrust_normalized, estimator, hover_s=6.0):
    """Hover through the PX4 chain; return (mean z - start z over the last 3 s, samples)."""
    from nav_msgs.msg import Odometry
    from ros_helpers import node_argv
    from test_bridge_node import BRIDGE_READY, RosPeer, bridge_argv, free_udp_port, px4_sim_argv
    from test_ros_nodes import READY_TIMEOUT_S

    from dq_nmpc_ros.ros import qos
    from dq_nmpc_ros.ros.processes import ProcessGroup

    port = free_udp_port()
    with ProcessGroup(env=env, log_dir=tmp_path) as group:
        group.start(px4_sim_argv(port, '--vehicle', VEHICLE, '--telemetry-rate', '100',
                                 '--initial-position', *map(str, START)), name='px4_sim')
        group.start(bridge_argv(port, f'vehicle:={VEHICLE}',
                                f'thrust_map.hover_thrust_normalized:={hover_thrust_normalized}'),
                    name='px4_bridge', ready_pattern=BRIDGE_READY, timeout_ready=30)
        group.start(node_argv('controller', overrides={
            'vehicle': VEHICLE, 'nmpc.disturbance.enabled': estimator})
                    + ['-r', 'odom:=px4/odom'], name='controller',
                    ready_pattern='controller ready', timeout_ready=READY_TIMEOUT_S)
        peer = RosPeer(env)
        try:
            odometry = peer.record('px4/odom', Odometry, qos.SENSOR_QOS)
            peer.wait_for(lambda: peer.diag('forwarding') == 'True', 30, 'setpoints forwarded')
            time.sleep(1.3)  # the bridge's own pre-OFFBOARD stream policy
            assert peer.offboard().success and peer.arm(True).success
            peer.wait_for(lambda: peer.diag('mode') == 'OFFBOARD' and
                          peer.diag('armed') == 'True', 5, 'OFFBOARD and armed')
            armed_at = time.monotonic()
            time.sleep(hover_s)
            assert peer.diag('mode') == 'OFFBOARD'
        finally:
            peer.close()
        group.stop_all()
    settled = [m.pose.pose.position.z for t, m in odometry if t > armed_at + hover_s - 3.0]
    assert len(settled) > 30, len(settled)
    return float(np.mean(settled)) - START[2], len(settled)


@pytest.mark.ros
@pytest.mark.flaky(reruns=1, reruns_delay=2)  # real-time chain on 2 shared cores
def test_a_thrust_map_off_by_ten_percent_shows_as_an_altitude_error(tmp_path, ros_domain_env):
    right, _ = _hover_altitude_error(tmp_path / 'right', ros_domain_env, 0.5, False)
    wrong, samples = _hover_altitude_error(tmp_path / 'wrong', ros_domain_env, 0.55, False)
    print(f'steady altitude error: map right {right * 100:.2f} cm, map 10 % high '
          f'{wrong * 100:.2f} cm ({samples} samples)')
    assert abs(right) < 0.01, right
    # 10 % more thrust than the controller believes: it settles above the setpoint.
    assert wrong > 0.02 and wrong > 4.0 * abs(right), (wrong, right)


@pytest.mark.ros
@pytest.mark.flaky(reruns=1, reruns_delay=2)  # real-time chain on 2 shared cores
def test_the_disturbance_estimator_removes_it(tmp_path, ros_domain_env):
    # The same 10 % wrong map (a 6 cm offset with the estimator off, above): the estimator
    # learns the thrust error, and the steady altitude error is gone.
    wrong, samples = _hover_altitude_error(tmp_path / 'wrong', ros_domain_env, 0.55, True,
                                           hover_s=8.0)
    print(f'steady altitude error with the estimator: map 10 % high {wrong * 100:.2f} cm '
          f'({samples} samples)')
    assert abs(wrong) < 0.01, wrong
