"""The sim node: the offline simulator's plant, run in real time, as a stand-in vehicle.

- A timer at ``odom_rate_hz`` (default 240 Hz) advances the plant by the wall time elapsed
  since the previous tick (``time.monotonic``), in whole plant steps; the remainder carries
  over. After a stall (paused process, busy CPU) at most ``max_catch_up_s`` is simulated in
  one tick and the rest is dropped, so the simulation slows down instead of jumping.
- Each tick publishes ``odom`` (the plant's measurement: noise and latency per ``plant``)
  and ``sim/ground_truth`` (the true state), nav_msgs/Odometry with the pose in
  ``world_frame`` and the twist in ``body_frame`` (REP 105), stamped with the node clock's
  now (as a mocap driver that stamps on receipt does).
- Input, by ``plant.input_mode``: ``cmd/rates_thrust`` (body rates through the plant's rate
  loop; thrust = ``twist.linear.z`` x the vehicle file's mass, the controller's model mass)
  or ``cmd/wrench`` (thrust and torque applied directly, through the motor lag).
- Until the first command arrives the plant holds its true hover thrust with zero body rates
  (zero torque in wrench mode) when ``hold_hover_thrust`` is true (default), so the vehicle
  waits at ``initial_position`` for the controller instead of falling.
- A non-finite command is ignored (counted, logged once). If the plant state becomes
  non-finite the node stops publishing and logs an error.

Logs ``sim ready`` when it starts ticking.
"""

import sys
import time

import numpy as np
from geometry_msgs.msg import TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.node_config import SIM_RANGES, SIM_READ_ONLY, SimNodeConfig
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.simulation.plant import Plant
from dq_nmpc_ros.vehicles import load_vehicle


class SimNode(Node):
    """See the module docstring. Raises ValueError (ParameterError) for bad parameters."""

    def __init__(self, node_name='sim', **kwargs):
        super().__init__(node_name, **kwargs)
        self.params = ConfigParameters(self, SimNodeConfig, SIM_READ_ONLY, SIM_RANGES,
                                       apply=self._apply_config)
        self.config = cfg = self.params.config
        try:
            self.vehicle = load_vehicle(cfg.vehicle)
        except ValueError as error:
            raise ParameterError(f'vehicle: {error}') from error
        self.plant = Plant(self.vehicle, cfg.plant)
        rotation = quat_from_axis_angle([0.0, 0.0, 1.0], cfg.initial_yaw_rad)
        self.plant.reset(np.concatenate([cfg.initial_position, np.zeros(3), rotation,
                                         np.zeros(3)]))
        if cfg.hold_hover_thrust:
            hover = self.plant.vehicle.hover_thrust_n
            if cfg.plant.input_mode == 'wrench':
                self.plant.command_wrench(hover, np.zeros(3))
            else:
                self.plant.command_rates_thrust(np.zeros(3), hover)
        self.commands = 0
        self.refused_commands = 0
        self._logged_refusal = False
        self._failed = False
        self.pub_odom = self.create_publisher(Odometry, qos.TOPIC_ODOM, qos.SENSOR_QOS,
                                              event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        self.pub_truth = self.create_publisher(Odometry, qos.TOPIC_GROUND_TRUTH, qos.SENSOR_QOS,
                                               event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        if cfg.plant.input_mode == 'wrench':
            self.create_subscription(WrenchStamped, qos.TOPIC_CMD_WRENCH, self._on_wrench,
                                     qos.LATEST_SENSOR_QOS)
        else:
            self.create_subscription(TwistStamped, qos.TOPIC_CMD_RATES_THRUST,
                                     self._on_rates_thrust, qos.LATEST_SENSOR_QOS)
        self._pending_s = 0.0
        self._last_tick = time.monotonic()
        self.create_timer(1.0 / cfg.odom_rate_hz, self._on_tick)
        self.get_logger().info(
            f'sim ready: {self.vehicle.name} at {list(cfg.initial_position)}, input '
            f'{cfg.plant.input_mode}, odom at {cfg.odom_rate_hz:g} Hz, plant at '
            f'{cfg.plant.rate_hz:g} Hz')

    def _apply_config(self, config):
        """Rebuild the plant with the new PlantConfig, keeping its state and command."""
        if config.plant != self.config.plant:
            old = self.plant
            plant = Plant(self.vehicle, config.plant)
            plant.reset(old.state, old.time_s)
            plant.command_wrench_n = old.command_wrench_n.copy()
            plant.rate_setpoint = None if old.rate_setpoint is None else \
                old.rate_setpoint.copy()
            plant.applied = old.applied.copy()
            self.plant = plant
        self.config = config

    def _refuse(self, reason):
        self.refused_commands += 1
        if not self._logged_refusal:
            self._logged_refusal = True
            self.get_logger().warning(f'ignored command: {reason} (further ones only counted)')

    def _on_rates_thrust(self, msg):
        rates, thrust, reason = conv.twist_to_rates_thrust(msg, self.vehicle.mass_kg)
        if rates is None:
            self._refuse(reason)
            return
        self.plant.command_rates_thrust(rates, thrust)
        self.commands += 1

    def _on_wrench(self, msg):
        thrust, torque, reason = conv.wrench_to_thrust_torque(msg)
        if thrust is None:
            self._refuse(reason)
            return
        self.plant.command_wrench(thrust, torque)
        self.commands += 1

    def _on_tick(self):
        now = time.monotonic()
        elapsed = min(now - self._last_tick, self.config.max_catch_up_s)
        self._last_tick = now
        if self._failed:
            return
        plant = self.plant
        self._pending_s += elapsed
        steps = int(self._pending_s / plant.dt + 1e-9)
        if steps:
            try:
                plant.advance(steps * plant.dt)
            except FloatingPointError as error:
                self._failed = True
                self.get_logger().error(f'plant diverged, publishing stopped: {error}')
                return
            self._pending_s -= steps * plant.dt
        stamp_s = self.get_clock().now().nanoseconds * 1e-9
        cfg = self.config
        _, measured = plant.measured_state()
        self.pub_odom.publish(conv.state_to_odometry(stamp_s, measured, cfg.world_frame,
                                                     cfg.body_frame))
        self.pub_truth.publish(conv.state_to_odometry(stamp_s, plant.state, cfg.world_frame,
                                                      cfg.body_frame))


def main(args=None):
    """Executable ``sim``: spin until SIGINT/SIGTERM; exit code 0 (1: bad parameters)."""
    return run_node(SimNode, args, 'sim')


if __name__ == '__main__':
    sys.exit(main())
