"""The stage reference made consistent with the disturbance estimate (offset-free NMPC).

The flatness reference's thrust ``f_d`` and attitude ``r_d`` balance the trajectory's
acceleration without any disturbance. With a force ``F`` acting, the vehicle needs the
thrust vector ``f_d r_d e_z - F`` instead, and the cost, which pulls the attitude and
thrust towards the reference, would otherwise trade a steady position offset against
that tilt and thrust. So the cost's reference takes

- ``f' = |f_d r_d e_z - F| / (1 + c)`` (``c`` the fractional thrust error) and
  ``r' = q_tilt ⊗ r_d``, ``q_tilt`` the smallest
  rotation of ``r_d e_z`` onto the new thrust axis (the yaw of ``r_d`` is kept);
- ``τ' = τ_d - τ_e``, the torque that the disturbance torque leaves to the motors;

with ``F = F_e - R_d (D ⊙ R_d* v_d)``, the disturbance force plus the estimated drag at
the reference's velocity. Positions, velocities and rates are unchanged. A disturbance
of exact zeros leaves the reference bit for bit as it was (``if_else`` selects it).
Symbolic and numeric alike (:func:`~dq_nmpc_ros.algebra.backend.ops_for`).
"""

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.quaternion import cross, quat_multiply, rotate, rotate_inverse
from dq_nmpc_ros.controllers.ocp_definition import split_reference


def offset_free_reference(ref, disturbance):
    """Stage reference (17,) adjusted for ``disturbance`` (10,): see the module docstring."""
    ops = ops_for(ref, disturbance)
    ref, disturbance = ops.asvec(ref), ops.asvec(disturbance)
    position, velocity, rotation, rates, thrust, torque = split_reference(ref)
    force = disturbance[0:3] + rotate(rotation, -disturbance[6:9]
                                      * rotate_inverse(rotation, velocity))
    axis = rotate(rotation, ops.stack([0.0, 0.0, 1.0]))
    needed = thrust * axis - force
    magnitude = ops.sqrt(needed[0] ** 2 + needed[1] ** 2 + needed[2] ** 2)
    thrust_new = magnitude / (1.0 + disturbance[9])
    axis_new = needed / ops.fmax(magnitude, 1e-9)
    cosine = axis[0] * axis_new[0] + axis[1] * axis_new[1] + axis[2] * axis_new[2]
    tilt = ops.concat([ops.stack([1.0 + cosine]), cross(axis, axis_new)])
    tilt = tilt / ops.fmax(ops.sqrt(tilt[0] ** 2 + tilt[1] ** 2 + tilt[2] ** 2 + tilt[3] ** 2),
                           1e-9)
    rotation_new = quat_multiply(tilt, rotation)
    active = (disturbance[0] ** 2 + disturbance[1] ** 2 + disturbance[2] ** 2
              + disturbance[6] ** 2 + disturbance[7] ** 2 + disturbance[8] ** 2
              + disturbance[9] ** 2) > 0.0
    return ops.concat([position, velocity, ops.if_else(active, rotation_new, rotation), rates,
                       ops.stack([ops.if_else(active, thrust_new, thrust)]),
                       torque - disturbance[3:6]])
