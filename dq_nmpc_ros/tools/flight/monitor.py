"""The flight's own small rclpy node: vehicle pose, setpoint count, phases, goals, services."""

import time

import numpy as np

from dq_nmpc_ros.tools.flight.errors import FlightError

class Monitor:
    """A small rclpy node in this process: the latest vehicle pose, setpoint count, services.

    Subscriptions keep only the newest message and are processed only while :meth:`spin`
    runs, so the monitor costs nothing during the flight. ``truth_topic``: the odometry
    to follow (``sim/ground_truth`` or ``px4/odom``); ``phases``: also follow the flight
    manager's ``flight/state`` (:attr:`phases`).
    """

    def __init__(self, truth_topic, phases=False):
        import rclpy
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from dq_nmpc_ros.ros.qos import (
            LATEST_SENSOR_QOS, REFERENCE_SUBSCRIPTION_QOS, SENSOR_QOS,
        )

        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('dq_nmpc_flight_monitor', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.truth = None
        self.setpoints = 0
        self._truth_subscription = self.node.create_subscription(
            Odometry, truth_topic, self._on_truth, LATEST_SENSOR_QOS)
        self._setpoint_subscription = self.node.create_subscription(
            TwistStamped, 'cmd/rates_thrust', self._on_setpoint, SENSOR_QOS)
        self.goal_publisher = self.node.create_publisher(PoseStamped, 'reference/pose',
                                                         REFERENCE_SUBSCRIPTION_QOS)
        #: With ``phases``: every ``flight/state`` phase seen, ``[(time.time() s, phase)]``.
        self.phases = []
        if phases:
            from std_msgs.msg import String

            from dq_nmpc_ros.ros.qos import TOPIC_FLIGHT_STATE, reliable_qos

            # Deeper than the publisher's 1: a phase of a few ms (landed) between two spins.
            self.node.create_subscription(String, TOPIC_FLIGHT_STATE, self._on_phase,
                                          reliable_qos(20, transient_local=True))

    def stop_following(self, truth=True):
        """Unsubscribe from the setpoints (and the vehicle's odometry if ``truth``).

        Even unspun, each subscription's DDS thread wakes for every message (200-240 Hz) and
        competes with the control loop for the CPU; after bring-up the flight needs neither
        (a soak keeps the odometry: :meth:`pose`). Idempotent.
        """
        for name in ('_setpoint_subscription',) + (('_truth_subscription',) if truth else ()):
            subscription = getattr(self, name)
            if subscription is not None:
                self.node.destroy_subscription(subscription)
                setattr(self, name, None)

    def _on_truth(self, msg):
        self.truth = msg

    def _on_phase(self, msg):
        if not self.phases or self.phases[-1][1] != msg.data:
            self.phases.append((time.time(), msg.data))

    @property
    def phase(self):
        """The newest ``flight/state`` phase, or None."""
        return self.phases[-1][1] if self.phases else None

    def _on_setpoint(self, msg):
        self.setpoints += 1

    def spin(self, seconds):
        """Process callbacks for ``seconds`` (s)."""
        deadline = time.monotonic() + seconds
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            self.executor.spin_once(timeout_sec=min(remaining, 0.05))

    def wait_for(self, predicate, timeout, check=None):
        """Spin until ``predicate()`` (True) or ``timeout`` s (False); ``check()`` each turn."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            if check is not None:
                check()
            if predicate():
                return True
        return False

    def pose(self):
        """Latest ``(position (3,) m, yaw rad)`` of the followed odometry, or None."""
        from dq_nmpc_ros.algebra import yaw_of
        from dq_nmpc_ros.ros.conversions import odometry_to_state

        if self.truth is None:
            return None
        _, state, _ = odometry_to_state(self.truth)
        if state is None:
            return None
        return state[0:3].copy(), yaw_of(state[6:10])

    def send_goal(self, position, yaw, timeout=5.0):
        """Publish a ``reference/pose`` goal: ``position`` (3,) m world ENU, ``yaw`` (rad).

        Waits (up to ``timeout`` s) for the controller's subscription to match first;
        FlightError if it does not.
        """
        from dq_nmpc_ros.algebra import quat_from_axis_angle
        from dq_nmpc_ros.ros.conversions import pose_to_pose_stamped

        if not self.wait_for(lambda: self.goal_publisher.get_subscription_count() > 0, timeout):
            raise FlightError('no subscriber on reference/pose (the controller) for the goal')
        rotation = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), float(yaw))
        self.goal_publisher.publish(pose_to_pose_stamped(time.time(), position, rotation))
        self.spin(0.05)

    def call(self, srv_type, name, request, timeout=10.0, check=None):
        """Call service ``name`` (``srv_type``) with ``request``; returns the response.

        FlightError if the service does not appear or answer within ``timeout`` s.
        """
        client = self.node.create_client(srv_type, name)
        try:
            if not self.wait_for(client.service_is_ready, timeout, check):
                raise FlightError(f'service {name} is not available after {timeout} s')
            future = client.call_async(request)
            if not self.wait_for(future.done, timeout, check):
                raise FlightError(f'service {name} did not answer within {timeout} s')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self):
        """Destroy the node and shut its context down (idempotent)."""
        if self.node is not None:
            self.executor.shutdown()
            self.node.destroy_node()
            self.context.try_shutdown()
            self.node = None
