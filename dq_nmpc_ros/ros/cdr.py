"""The controller's two inputs read straight from their CDR bytes, without building messages.

The controller subscribes to them raw (rclpy hands over the serialized bytes):

- a reference window (:func:`trajectory_arrays_from_cdr`): rclpy's deserialization makes
  about 400 Python objects from a 31-point ``trajectory_msgs/MultiDOFJointTrajectory``:
  0.6 ms; reading the numbers from the bytes takes about 0.05 ms;
- odometry (:func:`odometry_from_cdr`), on the control path: 37 µs to deserialize a
  ``nav_msgs/Odometry`` (two 36-double covariances among its objects), 4 µs to read it.

Only little-endian plain CDR (XCDR1) is read here, and for the window exactly one transform,
velocity and acceleration per point (what the reference node publishes). Anything else
returns ``None``, and the caller deserializes the message with rclpy and reads it the general
way (:mod:`dq_nmpc_ros.ros.conversions`).

Layout (alignment counted from the end of the 4-byte encapsulation header; a sequence or
string starts with a uint32 count, strings include their NUL; fixed arrays have no count):
``header {stamp {int32 sec, uint32 nanosec}, string frame_id}``, then

- MultiDOFJointTrajectory: ``string[] joint_names``, ``points[] {Transform[] transforms
  {Vector3, Quaternion (x, y, z, w)}, Twist[] velocities, Twist[] accelerations, Duration
  time_from_start {int32 sec, uint32 nanosec}}``;
- Odometry: ``string child_frame_id``, ``pose {Pose {Point, Quaternion (x, y, z, w)},
  double[36] covariance}``, ``twist {Twist {Vector3 linear, Vector3 angular}, double[36]
  covariance}``.

Doubles are 8-aligned, the rest 4-aligned.
"""

import collections
import struct

import numpy as np

#: CDR_LE: plain CDR, little endian (the encapsulation identifier and its two option bytes).
CDR_LE_HEADER = b'\x00\x01\x00\x00'
_HEADER_BYTES = len(CDR_LE_HEADER)
_UINT32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')

TrajectoryArrays = collections.namedtuple('TrajectoryArrays', (
    'stamp_s', 'frame_id', 'joint_names', 'time_from_start_s', 'transforms', 'velocities',
    'accelerations'))
TrajectoryArrays.__doc__ = """The numbers of a MultiDOFJointTrajectory with one transform,
velocity and acceleration per point (n points). ``stamp_s`` (s), ``frame_id`` (str),
``joint_names`` (list of str), ``time_from_start_s`` (n,) s; ``transforms`` (n, 7):
translation (x, y, z) m and rotation (x, y, z, w) in ROS's order; ``velocities`` and
``accelerations`` (n, 6): linear (x, y, z) then angular (x, y, z), as the message's Twists."""


OdometryArrays = collections.namedtuple('OdometryArrays', (
    'stamp_s', 'frame_id', 'child_frame_id', 'pose', 'twist'))
OdometryArrays.__doc__ = """The numbers of a nav_msgs/Odometry. ``stamp_s`` (s), ``frame_id``
and ``child_frame_id`` (str); ``pose`` (7,): position (x, y, z) m and orientation (x, y, z,
w) in ROS's order; ``twist`` (6,): linear (x, y, z) m/s then angular (x, y, z) rad/s, in
``child_frame_id`` (REP 105). Covariances are not read."""
_COVARIANCE_SIZE = 36


class _Reader:
    """Reads CDR fields from ``data`` at ``offset``; raises IndexError / struct.error past it."""

    def __init__(self, data):
        self.data = data
        self.offset = _HEADER_BYTES

    def align(self, size):
        self.offset += -(self.offset - _HEADER_BYTES) % size

    def uint32(self):
        self.align(4)
        (value,) = _UINT32.unpack_from(self.data, self.offset)
        self.offset += 4
        return value

    def stamp_s(self):
        self.align(4)
        sec, nanosec = _STAMP.unpack_from(self.data, self.offset)
        self.offset += 8
        return sec + 1e-9 * nanosec

    def string(self):
        length = self.uint32()
        end = self.offset + length
        if length == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise IndexError('string past the end or without its NUL')
        text = bytes(self.data[self.offset:end - 1]).decode('utf-8')
        self.offset = end
        return text

    def doubles_offset(self, count):
        """Skip ``count`` doubles (8-aligned); returns where they start."""
        self.align(8)
        start = self.offset
        self.offset += 8 * count
        if self.offset > len(self.data):
            raise IndexError('doubles past the end')
        return start


_READ_ERRORS = (IndexError, struct.error, UnicodeDecodeError)


def _after_header(data):
    """``(reader past the std_msgs/Header, stamp_s, frame_id)``, or None (not plain CDR_LE)."""
    if len(data) < _HEADER_BYTES or bytes(data[:_HEADER_BYTES]) != CDR_LE_HEADER:
        return None
    reader = _Reader(data)
    try:
        return reader, reader.stamp_s(), reader.string()
    except _READ_ERRORS:
        return None


def _doubles(data, start, count):
    return np.frombuffer(data, dtype='<f8', offset=start, count=count)


def odometry_from_cdr(data):
    """CDR ``bytes`` of a nav_msgs/Odometry -> :class:`OdometryArrays`, or ``None``.

    ``None``: not little-endian plain CDR, or bytes that end early or hold a bad string. The
    numbers are returned as they are (the caller checks them, as for a message).
    """
    start = _after_header(data)
    if start is None:
        return None
    reader, stamp_s, frame_id = start
    try:
        child_frame_id = reader.string()
        pose = reader.doubles_offset(7)
        reader.doubles_offset(_COVARIANCE_SIZE)
        twist = reader.doubles_offset(6)
        reader.doubles_offset(_COVARIANCE_SIZE)
    except _READ_ERRORS:
        return None
    return OdometryArrays(stamp_s, frame_id, child_frame_id, _doubles(data, pose, 7),
                          _doubles(data, twist, 6))


def trajectory_arrays_from_cdr(data):
    """CDR ``bytes`` of a MultiDOFJointTrajectory -> :class:`TrajectoryArrays`, or ``None``.

    ``None``: not little-endian plain CDR, a point without exactly one transform, velocity
    and acceleration, or bytes that end early or hold a bad string. The numbers are returned
    as they are: whether they are finite or the quaternions unit is for the caller to check.
    """
    start = _after_header(data)
    if start is None:
        return None
    reader, stamp_s, frame_id = start
    try:
        joint_names = [reader.string() for _ in range(reader.uint32())]
        count = reader.uint32()
        if count > len(data):  # a corrupt count: each point takes far more than a byte
            return None
        starts = np.empty((count, 3), dtype=np.int64)
        time_from_start = np.empty(count)
        for k in range(count):
            for field, size in enumerate((7, 6, 6)):
                if reader.uint32() != 1:
                    return None
                starts[k, field] = reader.doubles_offset(size)
            time_from_start[k] = reader.stamp_s()
    except _READ_ERRORS:
        return None
    # Every double sits 8-aligned from the payload's start: one view of the payload as
    # doubles indexes them all.
    payload = np.frombuffer(data, dtype='<f8', offset=_HEADER_BYTES,
                            count=(len(data) - _HEADER_BYTES) // 8)
    index = (starts - _HEADER_BYTES) // 8
    return TrajectoryArrays(
        stamp_s=stamp_s, frame_id=frame_id, joint_names=joint_names,
        time_from_start_s=time_from_start,
        transforms=payload[index[:, :1] + np.arange(7)],
        velocities=payload[index[:, 1:2] + np.arange(6)],
        accelerations=payload[index[:, 2:] + np.arange(6)])
