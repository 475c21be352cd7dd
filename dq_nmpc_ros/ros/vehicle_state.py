"""``vehicle/armed`` and ``vehicle/landed_state``: what the vehicle says, for the sim and PX4.

:class:`VehicleStatePublisher` publishes std_msgs/Bool ``vehicle/armed`` and std_msgs/String
``vehicle/landed_state`` (``undefined``, ``on_ground``, ``takeoff``, ``in_air``, ``landing``:
MAV_LANDED_STATE; docs/flight.md) with :data:`~dq_nmpc_ros.ros.qos.VEHICLE_STATE_QOS`
(reliable, transient local, keep last 1), on every change and at 1 Hz. Used by the ``sim``
node and ``px4_bridge``.
"""

from std_msgs.msg import Bool, String

from dq_nmpc_ros.ros import qos

#: Period (s) of the republished state.
STATE_PERIOD_S = 1.0


class VehicleStatePublisher:
    """``VehicleStatePublisher(node)``: the two publishers and a 1 Hz timer on ``node``.

    Call :meth:`update` whenever the state may have changed (cheap: it publishes only a
    change); the timer republishes the latest state, once one was given.
    """

    def __init__(self, node):
        quiet = qos.QUIET_PUBLISHER_EVENTS
        self._armed_pub = node.create_publisher(Bool, qos.TOPIC_VEHICLE_ARMED,
                                                qos.VEHICLE_STATE_QOS, event_callbacks=quiet)
        self._landed_pub = node.create_publisher(String, qos.TOPIC_VEHICLE_LANDED_STATE,
                                                 qos.VEHICLE_STATE_QOS, event_callbacks=quiet)
        self.armed = None
        self.landed_state = None
        node.create_timer(STATE_PERIOD_S, self.publish)

    def update(self, armed, landed_state):
        """Publish ``armed`` (bool) and ``landed_state`` (str) if either changed."""
        armed, landed_state = bool(armed), str(landed_state)
        if (armed, landed_state) != (self.armed, self.landed_state):
            self.armed, self.landed_state = armed, landed_state
            self.publish()

    def publish(self):
        """Publish the latest state (nothing before the first :meth:`update`)."""
        if self.armed is None:
            return
        self._armed_pub.publish(Bool(data=self.armed))
        self._landed_pub.publish(String(data=self.landed_state))
