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
- ``start_armed`` (default true): armed from the start and, until the first command
  arrives, holding its true hover thrust with zero body rates (zero torque in wrench mode)
  when ``hold_hover_thrust`` is true (default), so the vehicle waits at
  ``initial_position`` for the controller instead of falling. ``start_armed`` false: it
  starts disarmed, motors stopped (on the floor if ``initial_position`` is on it).
- Arming and the failsafe are :class:`~dq_nmpc_ros.simulation.sim_vehicle.SimVehicle`'s:
  services ``~/arm`` (std_srvs/SetBool: true arms: motors idle, commands applied; an arm
  request during the failsafe ends it; false disarms, refused unless the plant rests on the
  floor: "Disarming denied: not landed") and ``~/kill`` (std_srvs/Trigger: forced disarm
  anywhere, logged at error level: in the air the vehicle falls). Disarmed, commands are
  ignored (counted) and the motors stopped. Armed in the air with no valid command for
  ``command_timeout_s`` after one came: a level descent at ``failsafe_descent_m_s`` on the
  true state, logged once; commands are then ignored until an arm request or a disarm.
  After a landing, on the floor for ``auto_disarm_s`` (0: never): disarmed.
- ``vehicle/armed`` (std_msgs/Bool) and ``vehicle/landed_state`` (std_msgs/String:
  ``on_ground`` while the plant rests on the floor, else ``in_air``; ``undefined`` without a
  ground model), reliable and transient local, on change and at 1 Hz
  (:mod:`~dq_nmpc_ros.ros.vehicle_state`).
- ``/diagnostics``: status ``<node>: plant`` at 1 Hz (armed, on_ground, landed_state,
  failsafe, touchdowns, last_touchdown_speed_m_s, hard_landings, max_penetration_m, the
  command counters); level ERROR in the failsafe, WARN after a hard landing.
- A non-finite command is ignored (counted, logged once). If the plant state becomes
  non-finite the node stops publishing and logs an error.

Logs ``sim ready`` when it starts ticking.
"""

import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_srvs.srv import SetBool, Trigger

from dq_nmpc_ros.algebra import quat_from_axis_angle
from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros import diagnostic_messages as diag_msgs
from dq_nmpc_ros.ros import qos
from dq_nmpc_ros.ros.queued import take_queued
from dq_nmpc_ros.ros.node_config import SIM_RANGES, SIM_READ_ONLY, SimNodeConfig
from dq_nmpc_ros.ros.params import ConfigParameters, ParameterError, run_node
from dq_nmpc_ros.ros.vehicle_state import VehicleStatePublisher
from dq_nmpc_ros.simulation.plant import Plant
from dq_nmpc_ros.simulation.sim_vehicle import SimVehicle
from dq_nmpc_ros.vehicles import load_vehicle

#: Rate of the ``plant`` diagnostics (Hz).
DIAGNOSTICS_RATE_HZ = 1.0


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
        self.plant.set_motors(cfg.start_armed)
        rotation = quat_from_axis_angle([0.0, 0.0, 1.0], cfg.initial_yaw_rad)
        self.plant.reset(np.concatenate([cfg.initial_position, np.zeros(3), rotation,
                                         np.zeros(3)]))
        if cfg.start_armed and cfg.hold_hover_thrust:
            hover = self.plant.vehicle.hover_thrust_n
            if cfg.plant.input_mode == 'wrench':
                self.plant.command_wrench(hover, np.zeros(3))
            else:
                self.plant.command_rates_thrust(np.zeros(3), hover)
        self.sim = SimVehicle(self.plant, cfg.start_armed, cfg.command_timeout_s,
                              cfg.failsafe_descent_m_s, cfg.auto_disarm_s)
        self.refused_commands = 0
        self._logged_refusal = False
        self._failed = False
        self._last_command_wall_s = -math.inf  # monotonic s of the last valid command
        self.pub_odom = self.create_publisher(Odometry, qos.TOPIC_ODOM, qos.SENSOR_QOS,
                                              event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        self.pub_truth = self.create_publisher(Odometry, qos.TOPIC_GROUND_TRUTH, qos.SENSOR_QOS,
                                               event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        if cfg.plant.input_mode == 'wrench':
            self._command_subscription = self.create_subscription(
                WrenchStamped, qos.TOPIC_CMD_WRENCH, self._on_wrench, qos.LATEST_SENSOR_QOS)
        else:
            self._command_subscription = self.create_subscription(
                TwistStamped, qos.TOPIC_CMD_RATES_THRUST, self._on_rates_thrust,
                qos.LATEST_SENSOR_QOS)
        self.vehicle_state = VehicleStatePublisher(self)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, qos.TOPIC_DIAGNOSTICS,
                                                     qos.DEFAULT_QOS,
                                                     event_callbacks=qos.QUIET_PUBLISHER_EVENTS)
        self.create_service(SetBool, '~/arm', self._on_arm)
        self.create_service(Trigger, '~/kill', self._on_kill)
        self.create_timer(1.0 / DIAGNOSTICS_RATE_HZ, self._publish_diagnostics)
        self._update_vehicle_state()
        self._pending_s = 0.0
        self._last_tick = time.monotonic()
        self.create_timer(1.0 / cfg.odom_rate_hz, self._on_tick)
        self.get_logger().info(
            f'sim ready: {self.vehicle.name} at {list(cfg.initial_position)}, '
            f'{"armed" if cfg.start_armed else "disarmed"}, {self.sim.landed_state}, input '
            f'{cfg.plant.input_mode}, odom at {cfg.odom_rate_hz:g} Hz, plant at '
            f'{cfg.plant.rate_hz:g} Hz')

    def _apply_config(self, config):
        """Take new settings: the failsafe's, and a plant rebuilt if its config changed.

        The rebuilt plant continues the old one (state, commands, motors, contact records).
        """
        if config.plant != self.config.plant:
            plant = Plant(self.vehicle, config.plant)
            plant.continue_from(self.plant)
            self.plant = self.sim.plant = plant
        sim = self.sim
        sim.command_timeout_s = config.command_timeout_s
        sim.failsafe_descent_m_s = config.failsafe_descent_m_s
        sim.auto_disarm_s = config.auto_disarm_s
        self.config = config

    def _log(self, events):
        # rclpy ties a severity to each logging call site: one call per severity.
        for level, text in events:
            if level == 'error':
                self.get_logger().error(text)
            elif level == 'warn':
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)

    def _update_vehicle_state(self):
        self.vehicle_state.update(self.sim.armed, self.sim.landed_state)

    def _on_arm(self, request, response):
        if request.data:
            response.success, response.message, events = self.sim.arm()
        else:
            response.success, response.message, events = self.sim.disarm()
        self._log(events)
        self._update_vehicle_state()
        return response

    def _on_kill(self, request, response):
        response.message, events = self.sim.kill()
        response.success = True
        self._log(events)
        self._update_vehicle_state()
        return response

    def _publish_diagnostics(self):
        values = self.sim.status()
        values['refused_commands'] = self.refused_commands
        values['plant_time_s'] = float(self.plant.time_s)
        if self._failed:
            level, message = 'error', 'plant diverged: publishing stopped'
        elif values['failsafe']:
            level, message = 'error', 'failsafe: level descent (no command)'
        elif values['hard_landings']:
            level = 'warn'
            message = f'{"armed" if values["armed"] else "disarmed"}, ' \
                      f'{values["landed_state"]}; {values["hard_landings"]} hard landing(s)'
        else:
            level = 'ok'
            message = f'{"armed" if values["armed"] else "disarmed"}, {values["landed_state"]}'
        self.pub_diagnostics.publish(diag_msgs.diagnostic_array(
            self.get_clock().now().nanoseconds * 1e-9,
            f'{self.get_fully_qualified_name()}: plant', self.get_namespace() or '/', level,
            message, values))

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
        self._commanded(self.plant.command_rates_thrust, rates, thrust)

    def _commanded(self, apply, *values):
        """A valid command for the plant: applied (if armed), its arrival time kept."""
        self._last_command_wall_s = time.monotonic()
        self.sim.command(lambda: apply(*values))

    def _on_wrench(self, msg):
        thrust, torque, reason = conv.wrench_to_thrust_torque(msg)
        if thrust is None:
            self._refuse(reason)
            return
        self._commanded(self.plant.command_wrench, thrust, torque)

    def _on_tick(self):
        # A command that arrived before this tick applies before the plant advances (the
        # executor runs a ready timer first); the failsafe also needs a silence on the wall
        # clock, so a sim catching up after a stall of its host sees none.
        queued = take_queued(self._command_subscription)
        if queued is not None:
            self._command_subscription.callback(queued)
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
                events = self.sim.advance(steps * plant.dt,
                                          silent_s=now - self._last_command_wall_s)
            except FloatingPointError as error:
                self._failed = True
                self.get_logger().error(f'plant diverged, publishing stopped: {error}')
                return
            self._log(events)
            self._update_vehicle_state()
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
