"""Quaternion algebra, scalar-first and Hamilton, for numpy and CasADi alike.

Convention (stated once, used everywhere in the core):

- a quaternion is ``(w, x, y, z)``, shape (4,); the product is Hamilton's,
  ``i*j = k``;
- a unit quaternion ``r`` maps body vectors to world vectors:
  ``v_world = r ⊗ v_body ⊗ r*`` (an active rotation, the same as the rotation
  matrix whose columns are the body axes in the world frame);
- a 3-vector ``v`` is the pure quaternion ``(0, v)``.

Every function accepts numpy arrays (returns float64 arrays) or CasADi column
vectors (returns CasADi expressions of the same type); see
:mod:`dq_nmpc_ros.algebra.backend`. ROS's ``(x, y, z, w)`` order is converted
only at the ROS edge (:mod:`dq_nmpc_ros.ros.conversions`).
"""

import math

import numpy as np

from dq_nmpc_ros.algebra.backend import ops_for

# Below this squared sine of the half angle, atan2(s, w) / s uses its series.
_SMALL_SQ = 1e-12


def quat_multiply(a, b):
    """Hamilton product ``a ⊗ b`` of two quaternions, shapes (4,), (4,) -> (4,)."""
    ops = ops_for(a, b)
    a, b = ops.asvec(a), ops.asvec(b)
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ops.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conjugate(q):
    """Conjugate ``q* = (w, -x, -y, -z)``, shape (4,) -> (4,)."""
    ops = ops_for(q)
    q = ops.asvec(q)
    return ops.stack([q[0], -q[1], -q[2], -q[3]])


def quat_norm_squared(q):
    """Squared Euclidean norm ``w² + x² + y² + z²`` of a quaternion (scalar)."""
    ops = ops_for(q)
    q = ops.asvec(q)
    return q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]


def quat_norm(q):
    """Euclidean norm of a quaternion (scalar)."""
    return ops_for(q).sqrt(quat_norm_squared(q))


def quat_normalize(q):
    """``q / |q|`` (4,) -> (4,); the caller keeps ``q`` away from zero."""
    return q / quat_norm(q)


def pure(v):
    """Pure quaternion ``(0, v)`` of a 3-vector, shape (3,) -> (4,)."""
    ops = ops_for(v)
    v = ops.asvec(v)
    return ops.stack([0.0 * v[0], v[0], v[1], v[2]])


def vector_part(q):
    """Imaginary part ``(x, y, z)`` of a quaternion, shape (4,) -> (3,)."""
    ops = ops_for(q)
    q = ops.asvec(q)
    return ops.stack([q[1], q[2], q[3]])


def cross(a, b):
    """Cross product of two 3-vectors, shapes (3,), (3,) -> (3,)."""
    ops = ops_for(a, b)
    a, b = ops.asvec(a), ops.asvec(b)
    return ops.stack([
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ])


def rotate(r, v):
    """Rotate a body vector into the world frame: ``r ⊗ v ⊗ r*`` -> shape (3,)."""
    return vector_part(quat_multiply(quat_multiply(r, pure(v)), quat_conjugate(r)))


def rotate_inverse(r, v):
    """Rotate a world vector into the body frame: ``r* ⊗ v ⊗ r`` -> shape (3,)."""
    return vector_part(quat_multiply(quat_multiply(quat_conjugate(r), pure(v)), r))


def yaw_of(r):
    """Heading (rad, in [-π, π]) of a body -> world rotation (4,), numpy only -> float.

    The angle of the body x axis in the world x-y plane, from world x towards world y.
    """
    x_axis = rotate(np.asarray(r, dtype=float), np.array([1.0, 0.0, 0.0]))
    return float(np.arctan2(x_axis[1], x_axis[0]))


def level_rotation(r):
    """The level rotation (4,) with the heading of ``r`` (4,): yaw kept, roll and pitch zero.

    The heading is :func:`yaw_of`'s (the body x axis in the world x-y plane); the result is
    ``(cos ψ/2, 0, 0, sin ψ/2)`` with the sign that keeps it in ``r``'s hemisphere
    (``r · result >= 0``). numpy or CasADi.
    """
    ops = ops_for(r)
    x_axis = rotate(r, ops.asvec([1.0, 0.0, 0.0]))
    half = 0.5 * ops.atan2(x_axis[1], x_axis[0])
    level = ops.stack([ops.cos(half), 0.0, 0.0, ops.sin(half)])
    same_side = r[0] * level[0] + r[3] * level[3] >= 0.0
    return ops.if_else(same_side, level, -level)


def short_way_sign(w):
    """Return +1 where the scalar part ``w >= 0`` and -1 elsewhere.

    Multiplying a quaternion by this sign picks, of ``q`` and ``-q`` (the same
    rotation), the one whose angle is at most π. The rule is smooth everywhere
    except on ``w = 0`` (a rotation of exactly π), where both ways are equally
    long and the choice jumps; Gauss-Newton steps never start there in practice.
    """
    ops = ops_for(w)
    return ops.if_else(w >= 0, 1.0, -1.0)


def _atan2_over_sine(sine_sq, w):
    """Return ``atan2(s, w) / s`` with ``s = sqrt(sine_sq)``, smooth at s = 0.

    For tiny ``s`` and ``w > 0`` the series ``(1 - s²/(3w²)) / w`` replaces the
    quotient, so values and derivatives stay finite at the identity (where a
    Gauss-Newton Jacobian is evaluated most often). Both branches are finite
    everywhere, as numpy and CasADi evaluate both.
    """
    ops = ops_for(sine_sq, w)
    s_safe = ops.sqrt(ops.fmax(sine_sq, 1e-300))
    w_series = ops.fmax(w, 0.5)
    series = (1.0 - sine_sq / (3.0 * w_series * w_series)) / w_series
    use_series = (sine_sq < _SMALL_SQ) * (w > 0)
    return ops.if_else(use_series, series, ops.atan2(s_safe, w) / s_safe)


def quat_log(q, short_way=True):
    """Rotation vector ``φ = θ n`` of a unit quaternion, shape (4,) -> (3,), rad.

    ``q = (cos(θ/2), sin(θ/2) n)``, so ``φ = 2 atan2(|v|, w) v / |v|``.
    With ``short_way`` the sign of ``q`` is chosen first so that ``|φ| <= π``
    (see :func:`short_way_sign`); without it ``|φ|`` lies in ``[0, 2π]``.
    The scalar part must not be 0 together with a zero vector part.
    """
    ops = ops_for(q)
    q = ops.asvec(q)
    w = q[0]
    if short_way:
        sign = short_way_sign(w)
        q = ops.stack([sign * q[0], sign * q[1], sign * q[2], sign * q[3]])
        w = q[0]
    sine_sq = q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    factor = 2.0 * _atan2_over_sine(sine_sq, w)
    return ops.stack([factor * q[1], factor * q[2], factor * q[3]])


def rotation_between(a, b):
    """Rotation vector (3,) rad taking attitude ``a`` to ``b``: ``log(a* ⊗ b)``, short way.

    ``a``, ``b`` (4,) unit, body -> world; the result is in ``a``'s body frame, ``|φ| <= π``
    (its norm is the angle between the attitudes). numpy or CasADi.
    """
    return quat_log(quat_multiply(quat_conjugate(a), b))


def angle_between(a, b):
    """The angle (rad, in [0, π]) between attitudes ``a`` and ``b`` (4,) unit: numeric only.

    ``|rotation_between(a, b)|`` from ``cos(θ/2) = |a·b|``, without the quaternion product
    (one dot product, for per-step checks); near 0 it resolves angles to about 1e-8 rad.
    """
    dot = abs(float(np.dot(a, b)))
    return 2.0 * math.acos(min(dot, 1.0))


def quat_exp(phi):
    """Unit quaternion of a rotation vector ``φ = θ n`` (rad), shape (3,) -> (4,).

    ``exp(φ) = (cos(θ/2), sin(θ/2) n)``; the inverse of :func:`quat_log` for
    ``θ < π``.
    """
    ops = ops_for(phi)
    phi = ops.asvec(phi)
    half_sq = 0.25 * (phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    half_safe = ops.sqrt(ops.fmax(half_sq, _SMALL_SQ))
    # sin(h)/h, with its series where h is tiny.
    sinc = ops.if_else(half_sq < _SMALL_SQ, 1.0 - half_sq / 6.0,
                       ops.sin(half_safe) / half_safe)
    cos_half = ops.if_else(half_sq < _SMALL_SQ, 1.0 - 0.5 * half_sq, ops.cos(half_safe))
    k = 0.5 * sinc
    return ops.stack([cos_half, k * phi[0], k * phi[1], k * phi[2]])


def quat_from_axis_angle(axis, angle):
    """Unit quaternion rotating by ``angle`` (rad) about unit ``axis``, (3,) -> (4,).

    Numeric only.
    """
    axis = np.asarray(axis, dtype=float).reshape(3)
    half = 0.5 * float(angle)
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def quat_to_matrix(r):
    """Rotation matrix (3, 3) of a unit quaternion; columns are the body axes.

    Numeric only: ``quat_to_matrix(r) @ v == rotate(r, v)``.
    """
    w, x, y, z = np.asarray(r, dtype=float).reshape(4)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_from_matrix(matrix):
    """Unit quaternion (4,) with ``w >= 0`` of a rotation matrix (3, 3).

    Numeric only; Shepperd's method, stable for every rotation.
    """
    m = np.asarray(matrix, dtype=float).reshape(3, 3)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    candidates = np.array([trace, m[0, 0], m[1, 1], m[2, 2]])
    best = int(np.argmax(candidates))
    if best == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
             (m[1, 0] - m[0, 1]) / s]
    elif best == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s,
             (m[0, 2] + m[2, 0]) / s]
    elif best == 2:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s,
             (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s,
             (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def slerp_segments(a, b):
    """The fraction-free part of slerp from unit rows ``a`` to ``b`` (K, 4); numeric only.

    Returns ``(b_short (K, 4), theta (K,) rad, inverse_sin (K,), tiny (K,) bool)``: ``b``
    with the sign of the short way, the angle ``θ`` (``cos θ = |a·b|``), ``1 / sin θ``, and
    where ``sin θ < 1e-9`` (there :func:`slerp_blend` blends linearly; ``inverse_sin`` 1).
    A window's segments are computed once, then blended at any fraction.
    """
    dot = np.sum(a * b, axis=1)
    b_short = np.where((dot < 0.0)[:, None], -b, b)
    theta = np.arccos(np.minimum(np.abs(dot), 1.0))
    sin_theta = np.sin(theta)
    tiny = sin_theta < 1e-9
    return b_short, theta, 1.0 / np.where(tiny, 1.0, sin_theta), tiny


def slerp_blend(a, b_short, theta, inverse_sin, tiny, fraction):
    """Rows ``(sin((1-f)θ) a + sin(fθ) b) / sin θ``, normalized (K, 4); numeric only.

    ``a`` (K, 4), the rest as :func:`slerp_segments` returns them, ``fraction`` (K,) in
    [0, 1]; where ``tiny``, the normalized linear blend ``(1-f) a + f b``.
    """
    rest = 1.0 - fraction
    wa = np.where(tiny, rest, np.sin(rest * theta) * inverse_sin)
    wb = np.where(tiny, fraction, np.sin(fraction * theta) * inverse_sin)
    result = wa[:, None] * a + wb[:, None] * b_short
    return result / np.sqrt(np.add.reduce(result * result, axis=1))[:, None]


def quat_slerp(a, b, fraction):
    """Spherical interpolation from unit ``a`` to unit ``b``, the short way; numeric only.

    Shapes (4,), (4,), scalar -> (4,), or rows (K, 4), (K, 4), (K,) -> (K, 4) (vectorized:
    a reference window is interpolated in one call). ``fraction`` in [0, 1]: 0 gives ``a``,
    1 gives ``b`` (or ``-b``, the same rotation). Uses ``(sin((1-f)θ) a + sin(fθ) b) / sin θ``
    with ``cos θ = |a·b|``, and the normalized linear blend where θ is tiny
    (:func:`slerp_segments`, :func:`slerp_blend`).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    single = a.ndim == 1
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    f = np.broadcast_to(np.asarray(fraction, dtype=float).reshape(-1), (a.shape[0],))
    result = slerp_blend(a, *slerp_segments(a, b), f)
    return result[0] if single else result
