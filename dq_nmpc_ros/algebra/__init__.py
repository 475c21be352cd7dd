"""Quaternion and dual-quaternion algebra on numpy arrays and CasADi symbols."""

from dq_nmpc_ros.algebra.dual_quaternion import *  # noqa: F401,F403
from dq_nmpc_ros.algebra.quaternion import (  # noqa: F401
    angle_between, cross, level_rotation, pure, quat_conjugate, quat_exp, quat_from_axis_angle,
    quat_from_matrix, quat_log, quat_multiply, quat_norm, quat_slerp, quat_to_matrix, rotate,
    rotate_inverse, rotation_between, vector_part, yaw_of,
)
from dq_nmpc_ros.algebra.validation import (  # noqa: F401
    as_finite_vector, as_unit_dual_quaternion, as_unit_quaternion,
)
