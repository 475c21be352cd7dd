"""The one place where ROS frames (world ENU, body FLU) meet PX4 frames (world NED, body FRD).

Conventions (see CONTRIBUTING.md): quaternions are scalar-first ``(w, x, y, z)``,
Hamilton product, and map body vectors to world vectors. MAVLink's ``q``
fields are also ``(w, x, y, z)`` and body-to-world (NED/FRD), so they need no
reordering, only the frame change done here.

- World: ``x_ned = y_enu``, ``y_ned = x_enu``, ``z_ned = -z_enu``. The matrix
  ``M = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]`` is its own inverse; it is the
  rotation by π about the horizontal axis ``(1, 1, 0)/√2``.
- Body: ``FRD = (x, -y, -z)`` of FLU, the rotation by π about x, also its own
  inverse.
- Orientation: ``R_ned_frd = M_ned_enu · R_enu_flu · M_flu_frd``, i.e.
  ``q_ned_frd = q_ned_enu ⊗ q_enu_flu ⊗ q_flu_frd``.

All functions take and return float64 numpy arrays; vectors are (3,) in any
unit (m, m/s, rad/s, N), quaternions (4,) and unit. Results quaternions are
returned with ``w >= 0`` (``q`` and ``-q`` are the same rotation).
"""

import numpy as np

from dq_nmpc_ros.algebra import (
    as_finite_vector, as_unit_quaternion, quat_conjugate, quat_from_matrix, quat_multiply, rotate,
    rotate_inverse,
)

#: World ENU -> NED as a matrix (its own inverse).
ENU_TO_NED_MATRIX = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Body FLU -> FRD as a matrix (its own inverse).
FLU_TO_FRD_MATRIX = np.diag([1.0, -1.0, -1.0])
#: Rotation taking ENU coordinates to NED ones, as a quaternion (4,).
Q_NED_ENU = quat_from_matrix(ENU_TO_NED_MATRIX)
#: Rotation taking FRD coordinates to FLU ones, as a quaternion (4,).
Q_FLU_FRD = quat_from_matrix(FLU_TO_FRD_MATRIX)


def _canonical(q):
    return q if q[0] >= 0.0 else -q


def enu_to_ned(vector_enu):
    """World vector ENU (3,) -> NED (3,): ``(y, x, -z)``; any unit."""
    v = as_finite_vector(vector_enu, 3, 'vector_enu')
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(vector_ned):
    """World vector NED (3,) -> ENU (3,): ``(y, x, -z)`` (the same swap); any unit."""
    v = as_finite_vector(vector_ned, 3, 'vector_ned')
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(vector_flu):
    """Body vector FLU (3,) -> FRD (3,): ``(x, -y, -z)``; any unit (also body rates)."""
    v = as_finite_vector(vector_flu, 3, 'vector_flu')
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu(vector_frd):
    """Body vector FRD (3,) -> FLU (3,): ``(x, -y, -z)``; any unit (also body rates)."""
    v = as_finite_vector(vector_frd, 3, 'vector_frd')
    return np.array([v[0], -v[1], -v[2]])


def quat_enu_flu_to_ned_frd(q_enu_flu):
    """Orientation body FLU -> world ENU (4,) to body FRD -> world NED (4,), ``w >= 0``.

    Raises ValueError unless ``q_enu_flu`` is a unit quaternion (within 1e-6).
    """
    q = as_unit_quaternion(q_enu_flu, 'q_enu_flu')
    return _canonical(quat_multiply(quat_multiply(Q_NED_ENU, q), Q_FLU_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd):
    """Orientation body FRD -> world NED (4,) to body FLU -> world ENU (4,), ``w >= 0``.

    Raises ValueError unless ``q_ned_frd`` is a unit quaternion (within 1e-6).
    """
    q = as_unit_quaternion(q_ned_frd, 'q_ned_frd')
    return _canonical(quat_multiply(quat_multiply(quat_conjugate(Q_NED_ENU), q),
                                    quat_conjugate(Q_FLU_FRD)))


def odometry_to_ned_frd(position_enu, q_enu_flu, velocity_world_enu, body_rates_flu):
    """ROS odometry -> MAVLink ODOMETRY fields (frame LOCAL_NED, child BODY_FRD).

    Inputs: position (3,) m world ENU, orientation (4,) body FLU -> world ENU,
    velocity (3,) m/s world ENU, body rates (3,) rad/s FLU. Returns
    ``(position_ned (3,), q_ned_frd (4,), velocity_body_frd (3,), rates_frd (3,))``:
    the velocity is expressed in the child frame (body FRD), as MAVLink's
    ODOMETRY defines the twist.
    """
    q_ned_frd = quat_enu_flu_to_ned_frd(q_enu_flu)
    velocity_body_frd = rotate_inverse(q_ned_frd, enu_to_ned(velocity_world_enu))
    return (enu_to_ned(position_enu), q_ned_frd, velocity_body_frd,
            flu_to_frd(body_rates_flu))


def odometry_to_enu_flu(position_ned, q_ned_frd, velocity, body_rates_frd,
                        velocity_in_body=True):
    """MAVLink ODOMETRY fields -> ROS odometry; the inverse of :func:`odometry_to_ned_frd`.

    ``velocity`` (3,) m/s is in body FRD if ``velocity_in_body`` (child frame
    BODY_FRD) else in world NED. Returns ``(position_enu (3,), q_enu_flu (4,),
    velocity_world_enu (3,), body_rates_flu (3,))``.
    """
    q = as_unit_quaternion(q_ned_frd, 'q_ned_frd')
    v = as_finite_vector(velocity, 3, 'velocity')
    velocity_ned = rotate(q, v) if velocity_in_body else v
    return (ned_to_enu(position_ned), quat_ned_frd_to_enu_flu(q), ned_to_enu(velocity_ned),
            frd_to_flu(body_rates_frd))
