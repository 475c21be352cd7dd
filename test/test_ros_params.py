"""Node parameters: YAML files load, live retune, refused changes, bad files refuse to start."""

import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from ros_helpers import Probe, node_argv, write_params
from trajectory_msgs.msg import MultiDOFJointTrajectory

from dq_nmpc_ros.common.config_io import flatten, read_yaml, ros_parameters_block
from dq_nmpc_ros.controllers.ocp import pack_reference
from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.disturbance_topic import TOPIC_DISTURBANCE_ESTIMATE
from dq_nmpc_ros.ros.node_config import ControllerNodeConfig, SimNodeConfig
from dq_nmpc_ros.ros.processes import NodeProcess, ProcessGroup
from dq_nmpc_ros.trajectories import ReferenceSamples
from dq_nmpc_ros.vehicles import load_vehicle

pytestmark = pytest.mark.ros

READY_TIMEOUT_S = 60.0


def _shipped(node):
    with open(config_file(f'{node}.yaml')) as handle:
        return yaml.safe_load(handle)[node]['ros__parameters']


@pytest.mark.parametrize('node, config_type', [('controller', ControllerNodeConfig),
                                               ('sim', SimNodeConfig)])
def test_shipped_files_list_every_node_parameter(node, config_type):
    block = ros_parameters_block(read_yaml(config_file(f'{node}.yaml')), node)
    assert set(flatten(block)) == set(config_type().to_flat())
    assert isinstance(config_type.from_yaml(config_file(f'{node}.yaml'), node=node), config_type)


def test_shipped_and_custom_parameter_files_load(ros_domain_env, tmp_path):
    custom = write_params(tmp_path / 'controller.yaml', 'controller', {
        'timer_rate_hz': 150,  # a YAML int for a float parameter
        'nmpc': {'dq': {'pose': [40, 40, 40, 900, 900, 900]}},  # ints in a float list
    })
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        group.start(node_argv('sim'), name='sim', ready_pattern='sim ready')
        group.start(node_argv('reference'), name='reference', ready_pattern='reference ready')
        group.start(node_argv('controller', 'default') + ['--params-file', str(custom)],
                    name='controller', ready_pattern='controller ready',
                    timeout_ready=READY_TIMEOUT_S)
        sim, ref = _shipped('sim'), _shipped('reference')
        assert probe.get_parameters('sim', ['vehicle', 'plant.rate_hz', 'plant.rate_loop.kp']) \
            == [sim['vehicle'], sim['plant']['rate_hz'], sim['plant']['rate_loop']['kp']]
        assert probe.get_parameters('reference', ['window_points', 'lissajous.amplitudes_m']) \
            == [ref['window_points'], ref['lissajous']['amplitudes_m']]
        horizon, pose, rate, weights = probe.get_parameters(
            'controller', ['nmpc.horizon_steps', 'nmpc.dq.pose', 'timer_rate_hz',
                           'nmpc.baseline.position'])
        assert horizon == _shipped('controller')['nmpc']['horizon_steps']
        assert pose == [40.0, 40.0, 40.0, 900.0, 900.0, 900.0]  # the later file wins
        assert rate == 150
        assert weights == _shipped('controller')['nmpc']['baseline']['position']
        controller = group.processes[-1]
        controller.popen.send_signal(signal.SIGTERM)
        assert controller.wait(10) == 0  # clean on SIGTERM too
        codes = group.stop_all()
    assert codes == {'controller': 0, 'reference': 0, 'sim': 0}, codes


def _hover_window(stamp_s, position, vehicle):
    refs = pack_reference(np.array(position, dtype=float), np.zeros(3), [1.0, 0.0, 0.0, 0.0],
                          np.zeros(3), [vehicle.hover_thrust_n], np.zeros(3))
    samples = ReferenceSamples(time_s=[stamp_s], position=refs[:, 0:3], velocity=refs[:, 3:6],
                               acceleration=np.zeros((1, 3)), rotation=refs[:, 6:10],
                               body_rates=refs[:, 10:13], angular_acceleration=np.zeros((1, 3)),
                               thrust_n=refs[:, 13], torque_n_m=refs[:, 14:17])
    return conv.samples_to_trajectory(samples, stamp_s)


class FrozenInput:
    """Publishes one fixed odometry state (fresh stamps) and a hover reference 0.5 m above."""

    def __init__(self, probe, vehicle):
        self.probe = probe
        self.state = np.concatenate([[0.0, 0.0, 1.0], np.zeros(3), [1.0, 0, 0, 0], np.zeros(3)])
        self.odom = probe.publisher(qos.TOPIC_ODOM, Odometry, qos.SENSOR_QOS)
        self.reference = probe.publisher(qos.TOPIC_REFERENCE_TRAJECTORY,
                                         MultiDOFJointTrajectory, qos.REFERENCE_PUBLISHER_QOS)
        self.window = _hover_window(probe.now_s(), [0.0, 0.0, 1.5], vehicle)
        self.count = 0
        self.flip_signs = False

    def __call__(self):
        state = self.state.copy()
        if self.flip_signs and self.count % 2:
            state[6:10] = -state[6:10]  # the same attitude, the other sign
        self.odom.publish(conv.state_to_odometry(self.probe.now_s(), state))
        if self.count % 20 == 0:
            self.reference.publish(self.window)
        self.count += 1


def _thrusts(cmds, after):
    return [m.twist.linear.z for t, m in cmds if t > after]


def _converged_thrust(probe, cmds, feed, what):
    """Spin (feeding the frozen input) until 15 successive thrust commands agree to 1e-6."""
    def settled():
        recent = [m.twist.linear.z for _, m in cmds[-15:]]
        return len(recent) == 15 and max(recent) - min(recent) < 1e-6
    probe.wait_for(settled, 15.0, what, every=feed, period=0.02)
    return cmds[-1][1].twist.linear.z


def test_live_retune_and_refused_changes(ros_domain_env, tmp_path):
    import time

    vehicle = load_vehicle('paper_quad')
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group, \
            Probe(ros_domain_env) as probe:
        cmds = probe.record(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        estimates = probe.record(TOPIC_DISTURBANCE_ESTIMATE, WrenchStamped, qos.SENSOR_QOS)
        # The input is frozen while the command climbs: a disturbance estimator would (rightly)
        # see a missing acceleration and wind up, so it starts off and is switched on below.
        controller = group.start(node_argv('controller',
                                           overrides={'nmpc.disturbance.enabled': False}),
                                 name='controller',
                                 ready_pattern='controller ready',
                                 timeout_ready=READY_TIMEOUT_S)
        feed = FrozenInput(probe, vehicle)
        probe.wait_for(lambda: len(cmds) > 5, 30.0, 'setpoints', every=feed, period=0.02)
        # Fed while waiting: the subscription is volatile, so a window published before it
        # matched is gone, and without odometry the controller would time out meanwhile.
        probe.wait_for(lambda: 'tracking reference/trajectory' in controller.log_text(), 15.0,
                       'the controller taking the reference', every=feed, period=0.02)
        before = _converged_thrust(probe, cmds, feed, 'a steady command (shipped weights)')
        hover = vehicle.gravity_m_s2
        assert before > hover + 0.3, f'the 0.5 m climb should ask for thrust: {before} m/s²'

        # Thrust weight x100: the thrust is pulled toward the reference's hover thrust.
        pose, weights = probe.get_parameters('controller', ['nmpc.dq.pose', 'nmpc.dq.input'])
        retuned = [100.0 * weights[0], *weights[1:]]
        results = probe.set_parameters('controller', {'nmpc.dq.input': retuned})
        assert results[0].successful, results[0].reason
        changed_at = time.perf_counter()
        probe.wait_for(lambda: _thrusts(cmds, changed_at), 5.0, 'a command after the retune',
                       every=feed, period=0.02)
        first = _thrusts(cmds, changed_at)[0]
        assert abs(first - before) > 1e-3, 'the next command did not change'
        after = _converged_thrust(probe, cmds, feed, 'a steady command (retuned)')
        assert hover < after < hover + 0.5 * (before - hover), (before, after)
        print(f'thrust command {before:.4f} -> {after:.4f} m/s² (first after the change '
              f'{first:.4f})')

        refused = {
            'rate_cap_hz': (5000.0, 'out of range'),
            'nmpc.horizon_steps': (10, 'read-only'),
            'nmpc.controller_type': ('baseline', 'read-only'),
            'nmpc.dq.pose': ([-1.0, 40.0, 40.0, 800.0, 800.0, 800.0], 'positive definite'),
            'nmpc.dq.twist': ([1.0, 1.0], 'needs 6 numbers'),
            'nmpc.sqp_tol': ('tight', 'must be a number'),
            'odom_timeout_s': (-1.0, 'out of range'),
            'nmpc.disturbance.force_time_constant_s': (0.0, 'force_time_constant_s must be in'),
            'nmpc.disturbance.force_limit_weight_fraction': (2.0, 'must be in (0, 1]'),
            'nmpc.disturbance.rate_bias_max_rad_s': (-1.0, 'rate_bias_max_rad_s must be in'),
            'nmpc.disturbance.input_mode': ('torque', 'input_mode must be one of'),
        }
        for name, (value, reason) in refused.items():
            result = probe.set_parameters('controller', {name: value})[0]
            assert not result.successful, name
            assert reason in result.reason, (name, result.reason)
        assert probe.get_parameters('controller', ['rate_cap_hz', 'nmpc.horizon_steps',
                                                   'nmpc.dq.pose', 'nmpc.dq.input']) == [
            200.0, 20, pose, retuned]
        still = _converged_thrust(probe, cmds, feed, 'a steady command (after refusals)')
        assert still == pytest.approx(after, abs=1e-5), 'a refused change changed the command'

        # Quaternion sign flips between messages leave the command alone.
        rates = conv.vector_from_ros(cmds[-1][1].twist.angular)
        feed.flip_signs = True
        flipped_at = time.perf_counter()
        probe.spin_for(1.0, every=feed, period=0.02)
        flipped = [m.twist for t, m in cmds if t > flipped_at]
        assert len(flipped) > 20
        for twist in flipped:
            assert twist.linear.z == pytest.approx(still, abs=1e-5)
            assert conv.vector_from_ros(twist.angular) == pytest.approx(rates, abs=1e-5)
        # The estimate is published in the body frame: zero while off; switched on live it
        # sees the frozen state's missing acceleration; switched off live it resets to zero.
        assert estimates, 'no disturbance/estimate messages'
        assert estimates[-1][1].header.frame_id == 'base_link'
        assert not np.any(conv.vector_from_ros(estimates[-1][1].wrench.force))
        for enabled in (True, False):
            result = probe.set_parameters('controller', {'nmpc.disturbance.enabled': enabled})
            assert result[0].successful, result[0].reason
            switched_at = time.perf_counter()
            probe.spin_for(1.0, every=feed, period=0.02)
            late = [m for t, m in estimates if t > switched_at + 0.5]
            assert late, 'no disturbance/estimate after the switch'
            force = conv.vector_from_ros(late[-1].wrench.force)
            assert np.all(np.isfinite(force))
            assert bool(np.any(force != 0.0)) == enabled, (enabled, force)
        codes = group.stop_all()
    assert codes == {'controller': 0}, codes


def _bad_vehicle(tmp_path, **changes):
    with open(config_file('vehicles/paper_quad.yaml')) as handle:
        data = yaml.safe_load(handle)
    data.update(changes)
    path = tmp_path / 'bad_vehicle.yaml'
    with open(path, 'w') as handle:
        yaml.safe_dump(data, handle)
    return str(path)


@pytest.mark.parametrize('node, parameters, message', [
    ('controller', {'nmpc': {'dq': {'pose': [40.0, 40.0, 40.0, 0.0, 800.0, 800.0]}}},
     'positive definite'),
    ('controller', {'vehicle': 'negative_mass'}, 'mass_kg must be positive'),
    ('controller', {'vehicle': 'inverted_thrust'}, 'thrust_min_n < thrust_max_n'),
    ('controller', {'nmpc': {'horizon_stepz': 10}}, 'unknown parameter'),
    ('controller', {'trigger': 'sometimes'}, 'trigger must be one of'),
    ('controller', {'nmpc': {'disturbance': {'reset_gap_s': -1.0}}}, 'reset_gap_s must be in'),
    ('controller', {'nmpc': {'disturbance': {'rate_bias_time_constant_s': 0.0}}},
     'rate_bias_time_constant_s must be in'),
    ('sim', {'plant': {'mass_factor': -1.0}}, 'mass_factor must be positive'),
    ('reference', {'publish_rate_hz': 5.0}, 'publish_rate_hz'),
])
def test_bad_parameter_file_refuses_to_start(ros_domain_env, tmp_path, node, parameters,
                                             message):
    if parameters.get('vehicle') == 'negative_mass':
        parameters = {'vehicle': _bad_vehicle(tmp_path, mass_kg=-1.0)}
    elif parameters.get('vehicle') == 'inverted_thrust':
        parameters = {'vehicle': _bad_vehicle(tmp_path, thrust_min_n=50.0, thrust_max_n=42.0)}
    bad = write_params(tmp_path / 'bad.yaml', node, parameters)
    process = NodeProcess(node_argv(node, 'default') + ['--params-file', str(bad)],
                          env=ros_domain_env, log_path=tmp_path / f'{node}.log')
    with process:
        code = process.wait(30)
    log = process.log_text()
    assert code == 1, log
    assert f'{node}: refusing to start' in log and message in log, log


def test_start_up_objects_are_frozen_out_of_the_full_collection():
    # In a child: freezing is for the rest of a process's life.
    code = ('import gc, casadi, numpy, rclpy\n'
            'from dq_nmpc_ros.ros.params import freeze_start_up_objects\n'
            'before = len(gc.get_objects())\n'
            'frozen = freeze_start_up_objects()\n'
            'print(before, frozen, len(gc.get_objects()))\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=60, check=True)
    before, frozen, walked = map(int, result.stdout.split())
    assert frozen > 10_000 and frozen >= 0.9 * before
    assert walked < 100  # what a full collection still walks
