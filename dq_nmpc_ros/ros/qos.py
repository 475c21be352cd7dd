"""QoS profiles of the package's topics (one place, so every node agrees).

- :data:`SENSOR_QOS` (``odom``, ``mocap/pose``, ``sim/ground_truth``, ``cmd/*``): best effort,
  keep last 5, volatile, like ``rclpy.qos.qos_profile_sensor_data``. A late or lost
  sample is better than a queued, stale one.
- :data:`LATEST_SENSOR_QOS`: the same with depth 1, for the controller's ``odom`` and the sim's
  ``cmd/*`` subscriptions: after a long callback only the newest sample is processed.
- :data:`REFERENCE_PUBLISHER_QOS` (``reference/trajectory``): reliable, keep last 1, transient
  local, so a late-joining subscriber that asks for transient local (RViz, a recorder) gets the
  latest window at once.
- :data:`REFERENCE_SUBSCRIPTION_QOS` (``reference/trajectory``, ``reference/pose``): reliable,
  keep last 1, volatile. Volatile subscriptions match volatile and transient-local publishers
  alike (a ``ros2 topic pub`` goal with default QoS included); the reference window is
  republished at >= 20 Hz, so a late joiner waits at most one period.
- :data:`FLIGHT_STATE_QOS` (``flight/state``): reliable, keep last 1, transient local, so a
  controller that starts late gets the current phase at once (docs/flight.md). The same
  profile carries ``flight/step``.
- :data:`VEHICLE_STATE_QOS` (``vehicle/armed``, ``vehicle/landed_state``): reliable, keep last
  1, transient local: a late joiner gets the current state at once (published on change
  and at 1 Hz).
- :data:`STEP_RECORD_QOS` (``controller/step``): reliable, keep last 100, volatile: a
  recorder keeps every per-step record through a short stall.
- :data:`DEFAULT_QOS` (``predicted_path``, ``reference/path``, ``visualization/markers``,
  ``/diagnostics``): reliable, keep last 10.
- :data:`QUIET_PUBLISHER_EVENTS`: the ``event_callbacks`` of the control-path nodes'
  publishers (controller, sim, bridge); :data:`QUIET_SUBSCRIPTION_EVENTS`: the bag
  recorder's subscriptions.
"""

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy



def sensor_qos(depth):
    """Best-effort, volatile, keep-last ``depth`` (``LATEST_SENSOR_QOS`` for depth 1)."""
    return QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                      depth=int(depth), durability=DurabilityPolicy.VOLATILE)


SENSOR_QOS = sensor_qos(5)
LATEST_SENSOR_QOS = sensor_qos(1)


def reliable_qos(depth, transient_local=False):
    """Reliable, keep-last ``depth``; transient local or volatile."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=int(depth), durability=DurabilityPolicy.TRANSIENT_LOCAL
                      if transient_local else DurabilityPolicy.VOLATILE)


REFERENCE_PUBLISHER_QOS = reliable_qos(1, transient_local=True)
REFERENCE_SUBSCRIPTION_QOS = reliable_qos(1)
FLIGHT_STATE_QOS = reliable_qos(1, transient_local=True)
VEHICLE_STATE_QOS = reliable_qos(1, transient_local=True)
STEP_RECORD_QOS = reliable_qos(100)
DEFAULT_QOS = reliable_qos(10)

#: No rclpy default QoS-event handlers (incompatible QoS, incompatible type) on a publisher.
#: Each handler is a waitable that the executor walks in Python on every wake-up: the
#: controller had 22, two per publisher and subscription; a wake-up to its callback took 137
#: µs p50, 266 µs p99, and 83 / 163 µs without its publishers' 14 (2-vCPU Intel Xeon). The
#: subscriptions keep theirs, so an incompatible pair is still logged, at the subscriber:
#: our nodes' inputs, and RViz or ``ros2 topic echo`` (rclcpp and rclpy log it by default).
QUIET_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
#: The same for the bag recorder's subscriptions: it requests the QoS its publishers offer
#: (never incompatible), and at 2 kHz of messages its wait set's walk is its cost.
QUIET_SUBSCRIPTION_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)

#: Topic names (relative, so a namespace separates vehicles; /diagnostics is absolute).
TOPIC_ODOM = 'odom'
TOPIC_MOCAP_POSE = 'mocap/pose'
TOPIC_GROUND_TRUTH = 'sim/ground_truth'
TOPIC_REFERENCE_TRAJECTORY = 'reference/trajectory'
TOPIC_REFERENCE_POSE = 'reference/pose'
TOPIC_CMD_RATES_THRUST = 'cmd/rates_thrust'
TOPIC_CMD_WRENCH = 'cmd/wrench'
TOPIC_PREDICTED_PATH = 'predicted_path'
TOPIC_REFERENCE_PATH = 'reference/path'
TOPIC_MARKERS = 'visualization/markers'
TOPIC_FLIGHT_STATE = 'flight/state'
TOPIC_FLIGHT_GOAL = 'flight/goal'
TOPIC_FLIGHT_STEP = 'flight/step'
TOPIC_VEHICLE_ARMED = 'vehicle/armed'
TOPIC_VEHICLE_LANDED_STATE = 'vehicle/landed_state'
#: Absolute: diagnostic_aggregator and rqt_robot_monitor read /diagnostics; the statuses'
#: hardware_id (the namespace) and names keep vehicles apart.
TOPIC_DIAGNOSTICS = '/diagnostics'
