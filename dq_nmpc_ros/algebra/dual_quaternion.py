"""Dual-quaternion algebra (paper, section II), for numpy and CasADi alike.

Layout: a dual quaternion ``q̂ = P + ε D`` is 8 numbers ``(P, D)``, each part a
scalar-first Hamilton quaternion (:mod:`dq_nmpc_ros.algebra.quaternion`).
A unit dual quaternion holds a pose as in eq. 3, ``q̂ = r + ½ ε p ⊗ r``, with
``r`` the body-to-world rotation and ``p`` the world position of the body (m).
A dual twist (eq. 4.2) is 6 numbers ``(ω, v_b)``: body rates (rad/s) and the
linear velocity in body axes (m/s), the pure dual quaternion ``ω + ε v_b``.

Two conjugates exist, named by what they conjugate:

- :func:`dq_conjugate`, the quaternion-style ("full") conjugate of the paper,
  ``q̂* = P* + ε D*``; for a unit dual quaternion it is the inverse;
- :func:`dq_dual_number_conjugate`, ``P - ε D``.
"""

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.quaternion import (
    pure, quat_conjugate, quat_exp, quat_log, quat_multiply, quat_norm_squared, rotate,
    rotate_inverse, short_way_sign, vector_part,
)


def primary(q):
    """Primary part ``P(q̂)``, shape (8,) -> (4,)."""
    ops = ops_for(q)
    q = ops.asvec(q)
    return q[0:4]


def dual(q):
    """Dual part ``D(q̂)``, shape (8,) -> (4,)."""
    ops = ops_for(q)
    q = ops.asvec(q)
    return q[4:8]


def dq_from_parts(p_part, d_part):
    """Dual quaternion ``P + ε D`` from its two parts, (4,), (4,) -> (8,)."""
    return ops_for(p_part, d_part).concat([p_part, d_part])


def dq_multiply(a, b):
    """Dual-quaternion product ``a ⊠ b`` = ``Pa Pb + ε (Pa Db + Da Pb)``, (8,) -> (8,)."""
    pa, da, pb, db = primary(a), dual(a), primary(b), dual(b)
    return dq_from_parts(quat_multiply(pa, pb),
                         quat_multiply(pa, db) + quat_multiply(da, pb))


def dq_conjugate(q):
    """Quaternion-style conjugate ``P* + ε D*`` (the inverse of a unit one), (8,)."""
    return dq_from_parts(quat_conjugate(primary(q)), quat_conjugate(dual(q)))


def dq_dual_number_conjugate(q):
    """Dual-number conjugate ``P - ε D``, (8,) -> (8,)."""
    return dq_from_parts(primary(q), -dual(q))


def dq_norm(q):
    """Norm ``sqrt(q̂ ⊠ q̂*)`` as the dual number ``(|P|, P·D / |P|)``, (8,) -> (2,).

    A unit dual quaternion has norm ``(1, 0)``: a unit primary part orthogonal
    to the dual part.
    """
    ops = ops_for(q)
    p, d = primary(q), dual(q)
    p_norm = ops.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2] + p[3] * p[3])
    p_dot_d = p[0] * d[0] + p[1] * d[1] + p[2] * d[2] + p[3] * d[3]
    return ops.stack([p_norm, p_dot_d / p_norm])


def dq_normalize(q):
    """Nearest unit dual quaternion of ``q̂ = P + ε D`` near the manifold, (8,) -> (8,).

    ``P / |P|`` and ``D / |P|`` with its component along ``P`` removed, so that
    ``P* ⊗ D`` is pure (``P·D = 0``) and the result has norm ``(1, 0)``; it keeps
    the translation ``2 D P*`` (its vector part) and the rotation of ``P``. The
    caller keeps ``|P|`` away from zero (no check, for the symbolic path).
    """
    p, d = primary(q), dual(q)
    scale_sq = quat_norm_squared(p)
    scale = ops_for(q).sqrt(scale_sq)
    along = (p[0] * d[0] + p[1] * d[1] + p[2] * d[2] + p[3] * d[3]) / scale_sq
    return dq_from_parts(p / scale, (d - along * p) / scale)


def dq_from_pose(position, rotation):
    """Unit dual quaternion of a pose (eq. 3), position (3,) m, rotation (4,) -> (8,)."""
    return dq_from_parts(rotation, 0.5 * quat_multiply(pure(position), rotation))


def dq_translation(q):
    """World position ``p = 2 D(q̂) ⊗ P(q̂)*`` of a unit dual quaternion, (8,) -> (3,) m."""
    return 2.0 * vector_part(quat_multiply(dual(q), quat_conjugate(primary(q))))


def dq_rotation(q):
    """Rotation (the primary part) of a unit dual quaternion, (8,) -> (4,)."""
    return primary(q)


def dq_log(q, short_way=True):
    """Logarithm ``Ln(q̂) = ½ (φ + ε t)`` (paper, section III), (8,) -> (6,).

    Returns ``(½ φ, ½ t)``: half the rotation vector (rad) and half the
    translation (m) of the unit dual quaternion. ``short_way`` picks, of q̂ and
    -q̂ (the same pose), the one with ``|φ| <= π``; ``t`` is the same for both.
    The pick is smooth except at ``|φ| = π`` (see ``short_way_sign``).
    """
    ops = ops_for(q)
    phi = quat_log(primary(q), short_way=short_way)
    t = dq_translation(q)
    return ops.concat([0.5 * phi, 0.5 * t])


def dq_exp(xi):
    """Inverse of :func:`dq_log`: ``(½ φ, ½ t)`` (6,) -> unit dual quaternion (8,)."""
    ops = ops_for(xi)
    xi = ops.asvec(xi)
    rotation = quat_exp(2.0 * xi[0:3])
    return dq_from_pose(2.0 * xi[3:6], rotation)


def dq_error(q_desired, q):
    """Left-invariant pose error ``q̂_d* ⊠ q̂`` (eq. 10), (8,), (8,) -> (8,).

    Its translation is ``r_d* (p - p_d) r_d``, the position error in the desired
    body frame; it is the identity ``(1, 0, 0, 0, 0, 0, 0, 0)`` (or its negative)
    exactly when the poses are equal.
    """
    return dq_multiply(dq_conjugate(q_desired), q)


def twist_from_velocities(rotation, body_rates, world_velocity):
    """Dual twist ``ω + ε (r* ⊗ v ⊗ r)`` (eq. 4.2) as ``(ω, v_b)``, -> (6,).

    ``body_rates`` (3,) rad/s in the body frame, ``world_velocity`` (3,) m/s in
    the world frame, ``rotation`` (4,) body to world.
    """
    ops = ops_for(rotation, body_rates, world_velocity)
    return ops.concat([body_rates, rotate_inverse(rotation, world_velocity)])


def twist_to_velocities(rotation, twist):
    """Inverse of :func:`twist_from_velocities`: -> (body rates (3,), world velocity (3,))."""
    ops = ops_for(rotation, twist)
    twist = ops.asvec(twist)
    return twist[0:3], rotate(rotation, twist[3:6])


__all__ = [
    'dq_conjugate', 'dq_dual_number_conjugate', 'dq_error', 'dq_exp', 'dq_from_parts',
    'dq_from_pose', 'dq_log', 'dq_multiply', 'dq_norm', 'dq_normalize', 'dq_rotation',
    'dq_translation',
    'dual', 'primary', 'short_way_sign', 'twist_from_velocities', 'twist_to_velocities',
]
