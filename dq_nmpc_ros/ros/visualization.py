"""RViz messages of the controller: the reference path and arrow markers.

- ``reference/path`` (nav_msgs/Path, frame ``world_frame``): the reference the NMPC tracks
  over its horizon (the stage references at the latest odometry stamp plus the stage
  times), next to ``predicted_path`` (the NMPC's prediction).
- ``visualization/markers`` (visualization_msgs/MarkerArray), two ARROW markers given by
  start and end points, both in ``world_frame`` (this package publishes no tf, so markers in
  the body frame would not show without one), starting at the vehicle's position:

  - namespace ``thrust`` (green): the commanded collective thrust, along the body z axis
    of the measured attitude, ``MARKER_M_PER_WEIGHT`` m long per vehicle weight (m g) of
    thrust (hover thrust: 0.5 m);
  - namespace ``disturbance`` (red): the estimated disturbance force (world), on the same
    scale; published only when the controller carries an estimate (deleted otherwise).

Nothing here runs on the control critical path: the controller publishes these from its
own low-rate timer, after the setpoints, and only when someone subscribes.
"""

import numpy as np
from geometry_msgs.msg import Point
from nav_msgs.msg import Path
from visualization_msgs.msg import Marker, MarkerArray

from dq_nmpc_ros.algebra import rotate
from dq_nmpc_ros.ros import conversions as conv

#: Arrow length (m) per vehicle weight (m g, N) of force.
MARKER_M_PER_WEIGHT = 0.5
#: Arrow shaft and head diameters and head length (m).
ARROW_SCALE = (0.03, 0.06, 0.08)
THRUST_COLOR = (0.1, 0.8, 0.2, 1.0)
DISTURBANCE_COLOR = (0.9, 0.1, 0.1, 1.0)


def reference_path(references, times_s, frame_id='world'):
    """Stage references (K, >= 10: position 0:3, rotation 6:10) -> ``nav_msgs/Path``.

    Pose k is stamped ``times_s[k]`` (s); the path's header takes the first time.
    """
    references = np.asarray(references, dtype=float)
    times_s = np.asarray(times_s, dtype=float).reshape(-1)
    msg = Path()
    msg.header.stamp = conv.seconds_to_stamp(times_s[0])
    msg.header.frame_id = frame_id
    msg.poses = [conv.pose_to_pose_stamped(t, row[0:3], row[6:10], frame_id)
                 for t, row in zip(times_s, references)]
    return msg


def _point(vector):
    return Point(x=float(vector[0]), y=float(vector[1]), z=float(vector[2]))


def _marker(namespace, stamp_s, frame_id, action):
    marker = Marker()
    marker.header.stamp = conv.seconds_to_stamp(stamp_s)
    marker.header.frame_id = frame_id
    marker.ns = namespace
    marker.id = 0
    marker.action = action
    return marker


def arrow_marker(namespace, start, vector, stamp_s, frame_id, color):
    """An ARROW ``Marker`` from ``start`` (3,) m along ``vector`` (3,) m, in ``frame_id``."""
    marker = _marker(namespace, stamp_s, frame_id, Marker.ADD)
    marker.type = Marker.ARROW
    marker.pose.orientation.w = 1.0
    start = np.asarray(start, dtype=float)
    marker.points = [_point(start), _point(start + np.asarray(vector, dtype=float))]
    marker.scale.x, marker.scale.y, marker.scale.z = ARROW_SCALE
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = color
    return marker


def command_markers(state, thrust_n, disturbance_force_n, weight_n, stamp_s,
                    frame_id='world'):
    """``MarkerArray`` of the thrust and disturbance arrows (see the module docstring).

    ``state`` (13,): the measured Newton-Euler state the command came from; ``thrust_n``
    (N); ``disturbance_force_n`` (3,) N world or None (no estimate: the arrow is deleted);
    ``weight_n``: m g (N), the scale's reference.
    """
    state = np.asarray(state, dtype=float)
    position, rotation = state[0:3], state[6:10]
    scale = MARKER_M_PER_WEIGHT / weight_n
    thrust = rotate(rotation, np.array([0.0, 0.0, 1.0])) * float(thrust_n) * scale
    markers = [arrow_marker('thrust', position, thrust, stamp_s, frame_id, THRUST_COLOR)]
    if disturbance_force_n is None:
        markers.append(_marker('disturbance', stamp_s, frame_id, Marker.DELETE))
    else:
        markers.append(arrow_marker('disturbance', position,
                                    np.asarray(disturbance_force_n, dtype=float) * scale,
                                    stamp_s, frame_id, DISTURBANCE_COLOR))
    return MarkerArray(markers=markers)
