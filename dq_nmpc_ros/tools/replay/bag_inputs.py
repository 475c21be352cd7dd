"""A flight's bag as the replay reads it: the controller's inputs and what it sent.

:class:`FlightBag` reads the topics (names relative to a namespace, as the nodes use them)
once, in bag order, and converts them the way the controller node does (odometry and
reference windows from their CDR bytes, :mod:`dq_nmpc_ros.ros.cdr`, else through rclpy's
message; :mod:`dq_nmpc_ros.ros.conversions`). Stamps are float seconds computed as the node
computes them (``sec + 1e-9 nanosec``); bag times integer ns (receipt times of the recorder).

Topics: the odometry the controller solved (``odom``, or ``px4/odom`` with PX4: chosen by
which one the recorded setpoints' stamps match), ``reference/trajectory``, ``reference/pose``,
``flight/state``, ``controller/step`` (:mod:`dq_nmpc_ros.ros.step_record`),
``cmd/rates_thrust``, ``cmd/wrench``; for the plots also ``sim/ground_truth``,
``disturbance/estimate`` and ``/diagnostics``. A missing topic that a replay needs raises
:class:`ReplayError` naming it and listing the bag's topics.
"""

import dataclasses
import struct

import numpy as np

from dq_nmpc_ros.ros import conversions as conv
from dq_nmpc_ros.ros.cdr import CDR_LE_HEADER, odometry_from_cdr, trajectory_arrays_from_cdr
from dq_nmpc_ros.controllers.ocp import ReferenceWindow
from dq_nmpc_ros.ros.step_record import TOPIC_CONTROLLER_STEP, decode
from dq_nmpc_ros.tools.bag_files import bag_info, full_topic, message_class, read_raw
from dq_nmpc_ros.tools.replay import STAMP_MATCH_S
from dq_nmpc_ros.tools.replay.cdr_commands import multiarray_data, stamped_doubles

ODOMETRY_TOPICS = ('odom', 'px4/odom')
REFERENCE_TOPIC = 'reference/trajectory'
GOAL_TOPIC = 'reference/pose'
FLIGHT_STATE_TOPIC = 'flight/state'
RATES_TOPIC = 'cmd/rates_thrust'
WRENCH_TOPIC = 'cmd/wrench'
TRUTH_TOPICS = ('sim/ground_truth',)
DISTURBANCE_TOPIC = 'disturbance/estimate'
DIAGNOSTICS_TOPIC = '/diagnostics'
#: A std_msgs/Header's stamp right after the CDR encapsulation header: int32 sec, uint32 ns.
_CDR_STAMP = struct.Struct('<iI')


class ReplayError(Exception):
    """A bag that cannot be replayed (a topic it needs is missing, ...): exit code 1."""


def missing_topic_error(bag, topic, why, topics):
    """ReplayError naming ``topic`` (and ``why`` it is needed) and listing ``topics``.

    ``topics``: bag_info's ``{name: {type, count}}``; a topic without messages counts as
    missing, and the listing shows the counts.
    """
    listing = ', '.join(f'{name} [{entry["type"]}, {entry["count"]} messages]'
                        for name, entry in topics.items()) or 'no topics'
    return ReplayError(f'{bag} has no {topic} ({why}); the bag has: {listing}')


@dataclasses.dataclass
class Odometry:
    """One odometry message.

    ``stamp_s`` (s), ``stamp_ns`` (header, int ns), ``bag_ns``, ``state`` (13,) Newton-Euler
    or None when the node would refuse it (``reason``).
    """

    stamp_s: float
    stamp_ns: int
    bag_ns: int
    state: np.ndarray
    reason: str = ''


@dataclasses.dataclass
class Setpoint:
    """A recorded command.

    ``stamp_s``/``stamp_ns`` (its odometry's stamp), ``bag_ns``, ``thrust_n`` (cmd/wrench
    force.z, else cmd/rates_thrust linear.z times the mass), ``body_rates_rad_s`` (3,) FLU.
    """

    stamp_s: float
    stamp_ns: int
    bag_ns: int
    thrust_n: float
    body_rates_rad_s: np.ndarray


class StampIndex:
    """Nearest-stamp lookup (within :data:`STAMP_MATCH_S`) over items with ``stamp_s``."""

    def __init__(self, items):
        self.items = sorted(items, key=lambda item: item.stamp_s)
        self.stamps = np.array([item.stamp_s for item in self.items], dtype=float)

    def find(self, stamp_s):
        """The item stamped ``stamp_s`` (s), or None."""
        if not self.stamps.size or not np.isfinite(stamp_s):
            return None
        index = int(np.searchsorted(self.stamps, stamp_s))
        best = None
        for k in (index - 1, index):
            if 0 <= k < self.stamps.size and abs(self.stamps[k] - stamp_s) <= STAMP_MATCH_S:
                if best is None or abs(self.stamps[k] - stamp_s) < abs(self.stamps[best]
                                                                         - stamp_s):
                    best = k
        return None if best is None else self.items[best]


def _stamp_ns(stamp):
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _seconds(stamp_ns):
    """A stamp's float seconds as the node computes them (``sec + 1e-9 nanosec``)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return float(sec) + 1e-9 * float(nanosec)


class FlightBag:
    """The topics of one bag (see the module docstring); :meth:`load` converts them.

    ``path``: the bag folder (BagError if it is not a bag); ``namespace``: the vehicle's
    namespace (``''`` or e.g. ``'/quad1'``); ``odom_topic``: the controller's odometry topic
    (None: ``odom`` or ``px4/odom``, see :meth:`choose_odometry`). Attributes after
    :meth:`load`: ``odometry`` (list of :class:`Odometry`, bag order), ``odometry_index``
    (:class:`StampIndex`), ``windows`` ``[(bag_ns, stamp_s, ReferenceWindow or None,
    note)]``, ``goals`` ``[(bag_ns, position (3,), rotation (4,))]``, ``phases``
    ``[(bag_ns, text)]``, ``steps`` ``[(bag_ns, StepRecord)]``, ``setpoints`` (list of
    :class:`Setpoint`), ``truth`` ``(stamps (K,), states (K, 13))``, ``disturbance``
    ``(stamps (K,), force (K, 3) N body, torque (K, 3) N·m)``, ``diagnostics`` ``[(bag_ns,
    name, {key: value})]``, ``invalid_steps`` (count of undecodable records).
    """

    def __init__(self, path, namespace='', odom_topic=None):
        self.path = path
        self.info = bag_info(path)
        self.topics = self.info['topics']
        self.namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
        self._odom_topic = odom_topic

    def name(self, relative):
        """Full name of a node-relative topic in this bag's namespace (absolute as is)."""
        if relative.startswith('/'):
            return relative
        return full_topic(f'{self.namespace}/{relative}')

    def has(self, relative):
        """Whether the bag holds the topic (relative name) with at least one message."""
        return self.topics.get(self.name(relative), {}).get('count', 0) > 0

    def require(self, relative, why):
        """ReplayError naming the topic unless the bag has messages on it."""
        if not self.has(relative):
            raise missing_topic_error(self.path, self.name(relative), why, self.topics)

    # --- reading ----------------------------------------------------------------------------
    def load(self, node_config, vehicle, need_odometry=True):
        """Read and convert the topics as the node does; returns self.

        ``node_config`` (ControllerNodeConfig): frames and quaternion tolerance; ``vehicle``
        (VehicleConfig): the references' thrust and torque, the commands' mass.
        ``need_odometry``: ReplayError without the odometry (False: a recording of commands
        only; then ``odometry`` is empty).
        """
        self.config, self.vehicle = node_config, vehicle
        candidates = [self._odom_topic] if self._odom_topic else \
            [t for t in ODOMETRY_TOPICS if self.has(t)]
        if need_odometry:
            if not candidates:
                raise missing_topic_error(
                    self.path, self.name(self._odom_topic or ODOMETRY_TOPICS[0]),
                    'the odometry the controller solved', self.topics)
            for topic in candidates:
                self.require(topic, 'the odometry the controller solved')
        candidates = [t for t in candidates if self.has(t)]
        names = {self.name(t): t for t in (
            *candidates, REFERENCE_TOPIC, GOAL_TOPIC, FLIGHT_STATE_TOPIC, TOPIC_CONTROLLER_STEP,
            RATES_TOPIC, WRENCH_TOPIC, *TRUTH_TOPICS, DISTURBANCE_TOPIC, DIAGNOSTICS_TOPIC)}
        odometry = {t: [] for t in candidates}
        self.windows, self.goals, self.phases, self.steps = [], [], [], []
        self.diagnostics, self.invalid_steps = [], 0
        rates, wrenches, truth, disturbance = [], {}, [], []
        classes = {}

        def message(typename, data):
            from rclpy.serialization import deserialize_message
            if typename not in classes:
                classes[typename] = message_class(typename)
            return deserialize_message(data, classes[typename])

        for topic, typename, bag_ns, data in read_raw(self.path, sorted(names)):
            relative = names[topic]
            if relative in odometry:
                odometry[relative].append(self._odometry(typename, bag_ns, data, message))
            elif relative == REFERENCE_TOPIC:
                self.windows.append(self._window(typename, bag_ns, data, message))
            elif relative == TOPIC_CONTROLLER_STEP:
                fields = multiarray_data(data)
                try:
                    self.steps.append((bag_ns, decode(
                        message(typename, data).data if fields is None else fields)))
                except ValueError:
                    self.invalid_steps += 1
            elif relative == RATES_TOPIC:
                rates.append((bag_ns, *self._command(typename, data, message, 'twist')))
            elif relative == WRENCH_TOPIC:
                stamp_ns, wrench = self._command(typename, data, message, 'wrench')
                wrenches[stamp_ns] = float(wrench[2])
            elif relative == FLIGHT_STATE_TOPIC:
                self.phases.append((bag_ns, message(typename, data).data))
            elif relative == GOAL_TOPIC:
                _, position, rotation, _ = conv.pose_stamped_to_pose(
                    message(typename, data), node_config.quaternion_tolerance)
                if position is not None:
                    self.goals.append((bag_ns, position, rotation))
            elif relative in TRUTH_TOPICS:
                stamp_s, state, _ = conv.odometry_to_state(
                    odometry_from_cdr(data) or message(typename, data))
                if state is not None:
                    truth.append((stamp_s, state))
            elif relative == DISTURBANCE_TOPIC:
                msg = message(typename, data)
                disturbance.append((conv.stamp_to_seconds(msg.header.stamp),
                                    conv.vector_from_ros(msg.wrench.force),
                                    conv.vector_from_ros(msg.wrench.torque)))
            else:
                for status in message(typename, data).status:
                    self.diagnostics.append((bag_ns, status.name,
                                             {kv.key: kv.value for kv in status.values}))
        self.setpoints = [Setpoint(_seconds(stamp_ns), stamp_ns, bag_ns,
                                   wrenches.get(stamp_ns, command[5] * vehicle.mass_kg),
                                   command[0:3])
                          for bag_ns, stamp_ns, command in rates]
        self.odometry_topic = self.name(self.choose_odometry(odometry)) if odometry else None
        self.odometry = odometry[names[self.odometry_topic]] if odometry else []
        self.odometry_index = StampIndex(self.odometry)
        self.truth = (np.array([t for t, _ in truth]), np.array([s for _, s in truth])
                      .reshape(-1, 13))
        self.disturbance = (np.array([d[0] for d in disturbance]),
                            np.array([d[1] for d in disturbance]).reshape(-1, 3),
                            np.array([d[2] for d in disturbance]).reshape(-1, 3))
        return self

    def choose_odometry(self, odometry):
        """The odometry topic (relative) whose stamps the step records or setpoints match."""
        if len(odometry) == 1:
            return next(iter(odometry))
        stamps = [r.odom_stamp_s for _, r in self.steps] or [s.stamp_s for s in self.setpoints]

        def matches(topic):
            index = StampIndex(odometry[topic])
            return sum(index.find(s) is not None for s in stamps)
        return max(odometry, key=matches)  # ties: the first, 'odom'

    @staticmethod
    def _command(typename, data, message, field):
        """``(stamp_ns, (6,))`` of a TwistStamped or WrenchStamped.

        Twist: angular then linear; wrench: force then torque. From the CDR bytes, else
        through rclpy's message.
        """
        read = stamped_doubles(data, 6)
        if read is not None:
            stamp_ns, values = read
            return stamp_ns, (np.concatenate([values[3:6], values[0:3]]) if field == 'twist'
                              else values)
        msg = message(typename, data)
        if field == 'twist':
            values = [*conv.vector_from_ros(msg.twist.angular),
                      *conv.vector_from_ros(msg.twist.linear)]
        else:
            values = [*conv.vector_from_ros(msg.wrench.force),
                      *conv.vector_from_ros(msg.wrench.torque)]
        return _stamp_ns(msg.header.stamp), np.array(values, dtype=float)

    def _odometry(self, typename, bag_ns, data, message):
        cfg = self.config
        msg = odometry_from_cdr(data)
        if msg is None:
            msg = message(typename, data)
            frames = (msg.header.frame_id, msg.child_frame_id)
            stamp_ns = _stamp_ns(msg.header.stamp)
        else:
            frames = (msg.frame_id, msg.child_frame_id)
            sec, nanosec = _CDR_STAMP.unpack_from(data, len(CDR_LE_HEADER))
            stamp_ns = sec * 1_000_000_000 + nanosec
        stamp_s, state, reason = conv.odometry_to_state(msg, cfg.quaternion_tolerance)
        for frame, expected in zip(frames, (cfg.world_frame, cfg.body_frame)):
            if frame and frame != expected:
                state, reason = None, f'frame {frame!r} is not {expected!r}'
        return Odometry(stamp_s, stamp_ns, bag_ns, state, reason)

    def _window(self, typename, bag_ns, data, message):
        msg = trajectory_arrays_from_cdr(data)
        if msg is None:
            msg = message(typename, data)
            stamp_s, frame_id = conv.stamp_to_seconds(msg.header.stamp), msg.header.frame_id
        else:
            stamp_s, frame_id = msg.stamp_s, msg.frame_id
        if frame_id and frame_id != self.config.world_frame:
            return bag_ns, stamp_s, None, f'frame {frame_id!r} is not {self.config.world_frame!r}'
        samples, note = conv.trajectory_to_samples(msg, self.vehicle,
                                                   self.config.quaternion_tolerance,
                                                   joint_name=self.config.body_frame)
        return bag_ns, stamp_s, None if samples is None else ReferenceWindow(samples), note

    # --- derived ----------------------------------------------------------------------------
    def odometry_rate_hz(self):
        """The odometry's rate (Hz): 1 / the median interval of its stamps (nan if < 2)."""
        stamps = np.sort([o.stamp_s for o in self.odometry])
        intervals = np.diff(stamps)
        intervals = intervals[intervals > 0]
        return float(1.0 / np.median(intervals)) if intervals.size else float('nan')

    def start_s(self):
        """The bag's start (s, bag time): the origin of the plots' time axes."""
        return self.info['start_ns'] * 1e-9 if self.info['start_ns'] is not None else 0.0
