"""ROS message <-> core conversions: the only place that knows ROS's ``(x, y, z, w)`` order.

Frames (REP 103/105): world ENU, body FLU. The core's Newton-Euler state ``x13`` is
``(p (3) world m, v (3) world m/s, r (4) scalar-first body->world, ω (3) body rad/s)``.

- ``nav_msgs/Odometry``: ``pose`` is the body pose in ``header.frame_id`` (the world);
  ``twist`` is in ``child_frame_id`` (the body), so its linear part is the *body-axis*
  velocity: ``v_world = r ⊗ v_body ⊗ r*`` on the way in, the inverse on the way out.
- ``trajectory_msgs/MultiDOFJointTrajectory`` (``reference/trajectory``): ``joint_names ==
  ['base_link']`` (the body frame), one transform per point (world pose), one velocity
  (linear world m/s, angular body rad/s), one acceleration (linear world m/s², angular body
  rad/s²); ``time_from_start`` relative to ``header.stamp``.
- ``geometry_msgs/TwistStamped`` (``cmd/rates_thrust``): ``twist.angular`` body rates (FLU,
  rad/s), ``twist.linear.z`` mass-normalized collective thrust (m/s²), x = y = 0.
- ``geometry_msgs/WrenchStamped`` (``cmd/wrench``): ``force.z`` thrust (N), ``torque`` (N·m),
  body frame.

Bad input policy (issue 7 items 1, 2 and 5): the ``*_to_*`` readers never raise on message
content. They return the converted value and ``''``, or ``None`` and a reason string:

- any NaN or infinity -> refused;
- a quaternion whose norm is off 1 by more than ``quaternion_tolerance`` -> refused; within
  it -> normalized. The sign of a quaternion is free (``q`` and ``-q`` are one attitude);
  the controller aligns signs with its prediction, so sign flips do not disturb it;
- trajectories: no points, wrong ``joint_names``, not exactly one transform per point, more
  than one velocity or acceleration per point, or ``time_from_start`` not strictly
  increasing -> refused. A single point is accepted (held). A point with *no* velocity or
  *no* acceleration gets zeros (a note saying so is returned instead of ``''``).

The reference's thrust and torque are not in the message: they are recomputed per point
from the acceleration and angular acceleration, ``f = m |a + g e_z|`` and
``τ = J ω̇ + ω × J ω`` (Euler's equation, as in :mod:`dq_nmpc_ros.trajectories.flatness`).
"""

import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PoseStamped, Transform, Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from dq_nmpc_ros.algebra import rotate, rotate_inverse
from dq_nmpc_ros.algebra.validation import QUATERNION_NORM_TOLERANCE
from dq_nmpc_ros.ros.cdr import OdometryArrays, TrajectoryArrays
from dq_nmpc_ros.trajectories.flatness import ReferenceSamples, feedforward_inputs

#: Columns of a ROS pose row (x, y, z, qx, qy, qz, qw) that hold its quaternion scalar-first.
_POSE_ROW_QUATERNION = [6, 3, 4, 5]
#: The single joint of a reference trajectory: the body frame.
JOINT_NAME = 'base_link'
_NS = 1_000_000_000


# --- time ----------------------------------------------------------------------------------
def stamp_to_seconds(stamp):
    """``builtin_interfaces/Time`` (or Duration) -> float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_stamp(seconds, msg=None):
    """Float seconds (>= 0, finite) -> ``builtin_interfaces/Time``; ValueError otherwise.

    ``msg``: a Time to fill in place (no allocation) instead of a new one.
    """
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f'a stamp needs finite seconds >= 0, got {seconds!r}')
    total = int(round(seconds * _NS))
    if msg is None:
        return Time(sec=total // _NS, nanosec=total % _NS)
    msg.sec, msg.nanosec = divmod(total, _NS)
    return msg


def seconds_to_duration(seconds):
    """Float seconds (finite, may be negative) -> ``builtin_interfaces/Duration``."""
    if not math.isfinite(seconds):
        raise ValueError(f'a duration needs finite seconds, got {seconds!r}')
    total = int(round(seconds * _NS))
    return Duration(sec=total // _NS, nanosec=total % _NS)


# --- quaternions and vectors ---------------------------------------------------------------
def quaternion_from_ros(msg):
    """``geometry_msgs/Quaternion`` (x, y, z, w) -> scalar-first array (4,) (not checked)."""
    return np.array([msg.w, msg.x, msg.y, msg.z], dtype=float)


def quaternion_to_ros(q, msg):
    """Write scalar-first ``q`` (4,) into ``msg`` (a geometry_msgs/Quaternion); returns it."""
    msg.w, msg.x, msg.y, msg.z = (float(v) for v in q)
    return msg


def vector_from_ros(msg):
    """``geometry_msgs/Vector3`` or ``Point`` -> array (3,)."""
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def vector_to_ros(v, msg):
    """Write ``v`` (3,) into ``msg`` (Vector3 or Point); returns it."""
    msg.x, msg.y, msg.z = (float(c) for c in v)
    return msg


def checked_quaternion(q, tolerance, name='quaternion'):
    """Return ``(unit q (4,), '')`` or ``(None, reason)`` per the module's policy."""
    if not np.all(np.isfinite(q)):
        return None, f'{name} is not finite: {q.tolist()}'
    with np.errstate(over='ignore'):
        norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tolerance:
        return None, (f'{name} norm {norm:.6g} is off 1 by more than the tolerance '
                      f'{tolerance:g}: {q.tolist()}')
    return q / norm, ''


def _finite(name, values):
    values = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(values)):
        return f'{name} is not finite: {values.tolist()}'
    return ''


# --- odometry --------------------------------------------------------------------------------
def odometry_to_state(msg, quaternion_tolerance=QUATERNION_NORM_TOLERANCE):
    """``nav_msgs/Odometry`` -> ``(time_s, x13, '')`` or ``(time_s, None, reason)``.

    ``msg``: the message, or its numbers as :class:`~dq_nmpc_ros.ros.cdr.OdometryArrays`
    (read from its CDR bytes). ``time_s``: ``header.stamp`` in seconds. ``x13``:
    ``(p, v_world, r, ω)``; the message's body-frame linear twist is rotated into the world
    frame with the (normalized) attitude.
    """
    if isinstance(msg, OdometryArrays):
        time_s, pose, twist = msg.stamp_s, msg.pose, msg.twist
        raw = (*pose[0:3], *twist)
        orientation = pose[_POSE_ROW_QUATERNION]
    else:
        time_s = stamp_to_seconds(msg.header.stamp)
        pose, twist = msg.pose.pose, msg.twist.twist
        p, linear, angular = pose.position, twist.linear, twist.angular
        raw = (p.x, p.y, p.z, linear.x, linear.y, linear.z, angular.x, angular.y, angular.z)
        orientation = quaternion_from_ros(pose.orientation)
    position, v_body, omega = np.array(raw[0:3]), np.array(raw[3:6]), np.array(raw[6:9])
    if not all(map(math.isfinite, raw)):  # one cheap test; the reason names the field
        for name, values in (('position', position), ('linear velocity', v_body),
                             ('angular velocity', omega)):
            reason = _finite(f'odometry {name}', values)
            if reason:
                return time_s, None, reason
    rotation, reason = checked_quaternion(orientation, quaternion_tolerance,
                                          'odometry orientation')
    if rotation is None:
        return time_s, None, reason
    with np.errstate(over='ignore', invalid='ignore'):
        state = np.concatenate([position, rotate(rotation, v_body), rotation, omega])
    if not np.all(np.isfinite(state)):
        return time_s, None, f'odometry velocity overflows in the world frame: {v_body.tolist()}'
    return time_s, state, ''


def state_to_odometry(time_s, state, frame_id='world', child_frame_id='base_link'):
    """Newton-Euler state (13,) at ``time_s`` (s) -> ``nav_msgs/Odometry`` (REP 105 twist)."""
    state = np.asarray(state, dtype=float).reshape(13)
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(time_s)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    vector_to_ros(state[0:3], msg.pose.pose.position)
    quaternion_to_ros(state[6:10], msg.pose.pose.orientation)
    vector_to_ros(rotate_inverse(state[6:10], state[3:6]), msg.twist.twist.linear)
    vector_to_ros(state[10:13], msg.twist.twist.angular)
    return msg


def pose_stamped_to_pose(msg, quaternion_tolerance=QUATERNION_NORM_TOLERANCE):
    """``geometry_msgs/PoseStamped`` -> ``(time_s, position (3,), rotation (4,), '')``.

    Refused: ``(time_s, None, None, reason)``.
    """
    time_s = stamp_to_seconds(msg.header.stamp)
    position = vector_from_ros(msg.pose.position)
    reason = _finite('pose position', position)
    if reason:
        return time_s, None, None, reason
    rotation, reason = checked_quaternion(quaternion_from_ros(msg.pose.orientation),
                                          quaternion_tolerance, 'pose orientation')
    if rotation is None:
        return time_s, None, None, reason
    return time_s, position, rotation, ''


def pose_to_pose_stamped(time_s, position, rotation, frame_id='world', msg=None):
    """Position (3,) m and scalar-first rotation (4,) -> ``geometry_msgs/PoseStamped``.

    ``msg``: a PoseStamped to fill in place instead of a new one.
    """
    msg = PoseStamped() if msg is None else msg
    seconds_to_stamp(time_s, msg.header.stamp)
    msg.header.frame_id = frame_id
    vector_to_ros(position, msg.pose.position)
    quaternion_to_ros(rotation, msg.pose.orientation)
    return msg


# --- reference trajectories ------------------------------------------------------------------
def samples_to_trajectory(samples, stamp_s, frame_id='world', joint_name=JOINT_NAME):
    """:class:`ReferenceSamples` -> ``MultiDOFJointTrajectory`` stamped ``stamp_s`` (s).

    ``time_from_start`` of point k is ``samples.time_s[k] - stamp_s``. Thrust and torque are
    not carried (the reader recomputes them from the accelerations).
    """
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = seconds_to_stamp(stamp_s)
    msg.header.frame_id = frame_id
    msg.joint_names = [joint_name]
    points = []
    for k in range(len(samples)):
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        vector_to_ros(samples.position[k], transform.translation)
        quaternion_to_ros(samples.rotation[k], transform.rotation)
        velocity = Twist()
        vector_to_ros(samples.velocity[k], velocity.linear)
        vector_to_ros(samples.body_rates[k], velocity.angular)
        acceleration = Twist()
        vector_to_ros(samples.acceleration[k], acceleration.linear)
        vector_to_ros(samples.angular_acceleration[k], acceleration.angular)
        point.transforms = [transform]
        point.velocities = [velocity]
        point.accelerations = [acceleration]
        point.time_from_start = seconds_to_duration(float(samples.time_s[k]) - stamp_s)
        points.append(point)
    msg.points = points
    return msg


def trajectory_to_samples(msg, vehicle, quaternion_tolerance=QUATERNION_NORM_TOLERANCE,
                          joint_name=JOINT_NAME):
    """``MultiDOFJointTrajectory`` -> ``(ReferenceSamples, note)`` or ``(None, reason)``.

    ``msg``: the message, or its numbers as :class:`~dq_nmpc_ros.ros.cdr.
    TrajectoryArrays` (read from its CDR bytes). Sample times are absolute: ``header.stamp +
    time_from_start`` (s). ``vehicle`` (a VehicleConfig) gives m, g and J for the recomputed
    thrust and torque. ``note`` is ``''`` or says what was filled in (missing
    velocities/accelerations -> zeros). See the module docstring for what is refused.
    """
    try:
        names = list(msg.joint_names)
        if names != [joint_name]:
            return None, f'reference joint_names must be [{joint_name!r}], got {names}'
        if isinstance(msg, TrajectoryArrays):
            arrays, note = msg, ''
        else:
            arrays, note = _message_arrays(msg)
            if arrays is None:
                return None, note
        return _arrays_to_samples(arrays, note, vehicle, quaternion_tolerance)
    except (ValueError, TypeError, OverflowError) as error:  # malformed beyond the checks
        return None, f'reference refused: {error}'


def _twist_or_zero(items, what, index, notes):
    if len(items) == 0:
        notes.add(f'missing {what} filled with zeros')
        return (0.0,) * 6, ''
    if len(items) != 1:
        return None, f'point {index} has {len(items)} {what} (need 1)'
    twist = items[0]
    return (twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y,
            twist.angular.z), ''


def _message_arrays(msg):
    """The message's numbers as TrajectoryArrays, and a note; or ``(None, reason)``."""
    count = len(msg.points)
    transforms = np.empty((count, 7))
    velocities = np.empty((count, 6))
    accelerations = np.empty((count, 6))
    time_from_start = np.empty(count)
    notes = set()
    for k, point in enumerate(msg.points):
        if len(point.transforms) != 1:
            return None, f'reference point {k} has {len(point.transforms)} transforms (need 1)'
        time_from_start[k] = stamp_to_seconds(point.time_from_start)
        t, r = point.transforms[0].translation, point.transforms[0].rotation
        transforms[k] = (t.x, t.y, t.z, r.x, r.y, r.z, r.w)
        for rows, items, what in ((velocities, point.velocities, 'velocities'),
                                  (accelerations, point.accelerations, 'accelerations')):
            values, reason = _twist_or_zero(items, what, k, notes)
            if reason:
                return None, 'reference ' + reason
            rows[k] = values
    arrays = TrajectoryArrays(
        stamp_s=stamp_to_seconds(msg.header.stamp), frame_id=msg.header.frame_id,
        joint_names=list(msg.joint_names), time_from_start_s=time_from_start,
        transforms=transforms, velocities=velocities, accelerations=accelerations)
    return arrays, '; '.join(sorted(notes))


def _arrays_to_samples(arrays, note, vehicle, tolerance):
    count = len(arrays.time_from_start_s)
    if count == 0:
        return None, 'reference has no points'
    times = arrays.stamp_s + arrays.time_from_start_s
    rotation = arrays.transforms[:, _POSE_ROW_QUATERNION]
    with np.errstate(over='ignore', invalid='ignore'):
        norms = np.linalg.norm(rotation, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= tolerance))  # NaN norms are bad too
    if bad.size:
        k = int(bad[0])
        return None, checked_quaternion(rotation[k], tolerance,
                                        f'reference point {k} rotation')[1]
    rotation = rotation / norms[:, None]
    position = arrays.transforms[:, :3]
    velocity, rates = arrays.velocities[:, :3], arrays.velocities[:, 3:]
    acceleration = arrays.accelerations[:, :3]
    angular_acceleration = arrays.accelerations[:, 3:]
    for name, values in (('position', position), ('velocity', velocity),
                         ('angular velocity', rates), ('acceleration', acceleration),
                         ('angular acceleration', angular_acceleration)):
        reason = _finite(f'reference {name}', values)
        if reason:
            return None, reason
    if np.any(np.diff(times) <= 0.0):
        return None, f'reference time_from_start must be strictly increasing, got ' \
                     f'{arrays.time_from_start_s.tolist()}'
    with np.errstate(over='ignore', invalid='ignore'):
        thrust, torque = feedforward_inputs(vehicle, acceleration, rates, angular_acceleration)
    reason = _finite('reference thrust/torque (from the accelerations)',
                     np.column_stack([thrust, torque]))
    if reason:
        return None, reason
    samples = ReferenceSamples(
        time_s=times, position=position.copy(), velocity=velocity.copy(),
        acceleration=acceleration.copy(), rotation=rotation, body_rates=rates.copy(),
        angular_acceleration=angular_acceleration.copy(), thrust_n=thrust, torque_n_m=torque)
    return samples, note


# --- commands --------------------------------------------------------------------------------
def command_to_twist(command, stamp_s, frame_id='base_link', msg=None):
    """ControlCommand -> ``TwistStamped``: angular = body rates, linear.z = f/m (m/s²).

    ``msg``: a TwistStamped to fill in place (the control loop reuses one) instead of a new one.
    """
    msg = TwistStamped() if msg is None else msg
    seconds_to_stamp(stamp_s, msg.header.stamp)
    msg.header.frame_id = frame_id
    vector_to_ros(command.body_rates_rad_s, msg.twist.angular)
    msg.twist.linear.x = 0.0
    msg.twist.linear.y = 0.0
    msg.twist.linear.z = float(command.collective_acceleration_m_s2)
    return msg


def command_to_wrench(command, stamp_s, frame_id='base_link', msg=None):
    """ControlCommand -> ``WrenchStamped``: force.z = thrust (N), torque (N·m), body frame.

    ``msg``: a WrenchStamped to fill in place instead of a new one.
    """
    msg = WrenchStamped() if msg is None else msg
    seconds_to_stamp(stamp_s, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.wrench.force.z = float(command.thrust_n)
    vector_to_ros(command.torque_n_m, msg.wrench.torque)
    return msg


def twist_to_rates_thrust(msg, mass_kg):
    """``cmd/rates_thrust`` -> ``(body_rates (3,) rad/s, thrust_n, '')`` or ``(None, None, why)``.

    ``thrust_n = linear.z * mass_kg``.
    """
    rates = vector_from_ros(msg.twist.angular)
    accel = float(msg.twist.linear.z)
    reason = _finite('rates_thrust command', np.append(rates, accel))
    if reason:
        return None, None, reason
    return rates, accel * float(mass_kg), ''


def wrench_to_thrust_torque(msg):
    """``cmd/wrench`` -> ``(thrust_n, torque (3,) N·m, '')`` or ``(None, None, reason)``."""
    thrust = float(msg.wrench.force.z)
    torque = vector_from_ros(msg.wrench.torque)
    reason = _finite('wrench command', np.append(torque, thrust))
    if reason:
        return None, None, reason
    return thrust, torque, ''


def predicted_path(states, stamp_s, step_s, frame_id='world', msg=None):
    """Predicted states (K, 13) -> ``nav_msgs/Path``, pose k stamped ``stamp_s + k step_s``.

    ``msg``: a Path to fill in place (its poses are reused when it has K of them).
    """
    states = np.asarray(states, dtype=float)
    msg = Path() if msg is None else msg
    seconds_to_stamp(stamp_s, msg.header.stamp)
    msg.header.frame_id = frame_id
    reuse = list(msg.poses) if len(msg.poses) == len(states) else [None] * len(states)
    msg.poses = [pose_to_pose_stamped(stamp_s + k * step_s, x[0:3], x[6:10], frame_id, pose)
                 for k, (x, pose) in enumerate(zip(states, reuse))]
    return msg
