"""The controller's outputs read straight from their CDR bytes (a bag of minutes holds 10⁵).

rclpy's ``deserialize_message`` builds a message object per sample (0.2-0.5 ms each for a
TwistStamped here); a replay needs only a few numbers of each:

- :func:`stamped_doubles`: a message that is a ``std_msgs/Header`` followed by doubles only
  (geometry_msgs/TwistStamped: linear then angular; WrenchStamped: force then torque) ->
  ``(stamp_ns, values (count,))``;
- :func:`multiarray_data`: a std_msgs/Float64MultiArray's ``data`` (the ``controller/step``
  record).

Only little-endian plain CDR (XCDR1, the encapsulation :data:`~dq_nmpc_ros.ros.cdr.
CDR_LE_HEADER`) is read; anything else (or bytes that end early) returns None and the caller
deserializes with rclpy. Alignment counts from the end of the 4-byte encapsulation header;
strings are a uint32 length (with the NUL) and the bytes.
"""

import struct

import numpy as np

from dq_nmpc_ros.ros.cdr import CDR_LE_HEADER

_START = len(CDR_LE_HEADER)
_UINT32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


def _aligned(offset, size):
    return offset + (-(offset - _START) % size)


def _skip_string(data, offset):
    """Offset after a CDR string at ``offset`` (4-aligned first); IndexError past the end."""
    offset = _aligned(offset, 4)
    (length,) = _UINT32.unpack_from(data, offset)
    end = offset + 4 + length
    if length == 0 or end > len(data):
        raise IndexError('string past the end')
    return end


def stamped_doubles(data, count):
    """``(stamp_ns, values (count,))`` of a Header-then-doubles message, or None (see module)."""
    if bytes(data[:_START]) != CDR_LE_HEADER:
        return None
    try:
        sec, nanosec = _STAMP.unpack_from(data, _START)
        offset = _aligned(_skip_string(data, _START + _STAMP.size), 8)
        if offset + 8 * count > len(data):
            return None
    except (IndexError, struct.error):
        return None
    return sec * 1_000_000_000 + nanosec, np.frombuffer(data, dtype='<f8', count=count,
                                                        offset=offset).copy()


def multiarray_data(data):
    """A std_msgs/Float64MultiArray's ``data`` (numpy float64 array), or None (see module)."""
    if bytes(data[:_START]) != CDR_LE_HEADER:
        return None
    try:
        (dims,) = _UINT32.unpack_from(data, _START)
        offset = _START + 4
        for _ in range(dims):
            offset = _aligned(_skip_string(data, offset), 4) + 8  # size, stride (uint32)
        offset = _aligned(offset, 4) + 4  # data_offset
        (length,) = _UINT32.unpack_from(data, _aligned(offset, 4))
        offset = _aligned(_aligned(offset, 4) + 4, 8)
        if offset + 8 * length > len(data):
            return None
    except (IndexError, struct.error):
        return None
    return np.frombuffer(data, dtype='<f8', count=length, offset=offset).copy()
