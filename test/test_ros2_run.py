"""The ``ros2 run`` layout: the controller from a colcon install tree, with a params file.

A colcon build of this checkout (the session's ``colcon_install`` fixture) installs the
executables in ``install/dq_nmpc_ros/lib/dq_nmpc_ros/`` and the config in
``install/dq_nmpc_ros/share/dq_nmpc_ros/config/``. The test finds ``controller`` as ``ros2 run``
does (the ament prefix holding the package marker, then ``lib/<pkg>/<exe>``), runs it with
``--ros-args --params-file <share>/config/controller.yaml`` in the install environment (the
checkout off ``PYTHONPATH``), waits for ``controller ready``, sends odometry and checks that
setpoints come back stamped with that odometry, then stops it (exit code 0).
"""

import os

import numpy as np
import pytest
from colcon_helpers import PACKAGE, install_env
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from ros_helpers import Probe, controller_override_args

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.processes import NodeProcess, find_executable

pytestmark = pytest.mark.ros
READY_TIMEOUT_S = 60.0


def test_controller_runs_from_the_install_tree(colcon_install, ros_domain_env, tmp_path):
    env = install_env(colcon_install, base=ros_domain_env)
    prefixes = env['AMENT_PREFIX_PATH'].split(os.pathsep)
    executable = find_executable(PACKAGE, 'controller', prefixes=prefixes)
    assert executable == colcon_install / 'lib' / PACKAGE / 'controller'
    params = colcon_install / 'share' / PACKAGE / 'config' / 'controller.yaml'
    assert params.is_file()

    controller = NodeProcess([str(executable), '--ros-args', '--params-file', str(params),
                              *controller_override_args()],
                             env=env, log_path=tmp_path / 'controller.log', name='controller')
    with controller, Probe(ros_domain_env) as probe:
        controller.wait_for_line('controller ready', READY_TIMEOUT_S)
        setpoints = probe.record(qos.TOPIC_CMD_RATES_THRUST, TwistStamped, qos.SENSOR_QOS)
        odom = probe.publisher(qos.TOPIC_ODOM, Odometry, qos.SENSOR_QOS)
        probe.wait_for(lambda: odom.get_subscription_count() >= 1, 10.0,
                       'the controller on odom')
        state = np.array([0.2, -0.1, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0])
        sent = []

        def publish():
            stamp = probe.now_s()
            sent.append(round(stamp * 1e9))
            odom.publish(conv.state_to_odometry(stamp, state))

        try:
            probe.wait_for(lambda: len(setpoints) >= 20, 30.0, '20 setpoints', every=publish,
                           period=0.01)
        except AssertionError as error:
            raise AssertionError(f'{error}: {len(setpoints)} seen after {len(sent)} odometry '
                                 f'messages; controller log:\n{controller.log_text()[-3000:]}'
                                 ) from None
        stamps = {m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                  for _, m in setpoints}
        assert stamps <= set(sent), 'setpoints must carry the stamp of their odometry'
        last = setpoints[-1][1]
        assert last.header.frame_id == 'base_link'
        # Holding the first pose at rest: about hover thrust (m/s^2), small rates.
        assert 5.0 < last.twist.linear.z < 15.0, last.twist.linear.z
        assert np.all(np.abs([last.twist.angular.x, last.twist.angular.y,
                              last.twist.angular.z]) < 5.0)
        assert controller.stop() == 0, controller.log_text()
