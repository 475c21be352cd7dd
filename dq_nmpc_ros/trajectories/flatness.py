"""Differential flatness of the quadrotor: flat outputs -> full state and input reference.

Mellinger & Kumar (ICRA 2011), with the angular acceleration from the snap as
in Faessler et al. (RA-L 2018), for world ENU, body FLU and thrust along body
+z. For a flat output (p, v, a, j, s, ψ, ψ̇, ψ̈) and a vehicle (m, J, g):

- thrust vector ``t = a + g e_z``, thrust ``f = m |t|``, ``z_b = t / |t|``;
- heading ``x_c = (cos ψ, sin ψ, 0)``, ``y_b = z_b × x_c / |z_b × x_c|``,
  ``x_b = y_b × z_b``; rotation ``R = [x_b y_b z_b]`` (body -> world), as a
  scalar-first unit quaternion ``r`` (``quat_from_matrix``);
- body rates ω = (p, q, r): ``h_ω = ż_b = (m/f)(j - (z_b·j) z_b)``,
  ``p = -h_ω·y_b``, ``q = h_ω·x_b``; r from keeping the heading constraint
  ``y_b·x_c = 0`` in time: ``ω·(e_y × R^T x_c) = -ψ̇ e_y·R^T y_c``;
- angular acceleration from the snap: projecting
  ``m s = f̈ z_b + 2 ḟ ż_b + f z̈_b`` (with ``ḟ = m z_b·j``) on x_b and y_b gives
  ``q̇ = (s·x_b - 2 (z_b·j) q)/|t| - r p`` and
  ``ṗ = r q - (s·y_b + 2 (z_b·j) p)/|t|``; ṙ from the second time derivative
  of the heading constraint (see :func:`_flat_to_state`);
- torque ``τ = J ω̇ + ω × J ω`` (Euler's equation).

Degenerate cases (documented choices):

- **free fall** ``|t| < FREE_FALL_EPS_M_S2``: the attitude is undefined; we use
  ``z_b = e_z`` (the hover direction) with the heading from ψ, and set the
  body rates, angular acceleration and torque to zero; thrust is ``m |t|``;
- **z_b parallel to x_c** (pitch ±90° along the heading,
  ``|z_b × x_c| < HEADING_EPS``): the heading is taken from
  ``y_c = (-sin ψ, cos ψ, 0)`` instead: ``x_b = y_c × z_b / |..|``,
  ``y_b = z_b × x_b``, with the constraint ``x_b·y_c = 0`` for r and ṙ. The
  attitude jumps when the construction switches (only this close to ±90°).

Quaternion signs along a sequence of samples are made continuous: each
rotation is flipped if needed so that consecutive ones have a positive dot
product (:func:`continuous_quaternions`).
"""

import dataclasses

import numpy as np

from dq_nmpc_ros.algebra import quat_from_matrix
from dq_nmpc_ros.algebra.quaternion import slerp_blend, slerp_segments

#: Below this |a + g e_z| (m/s²) the vehicle is in free fall (see module docstring).
FREE_FALL_EPS_M_S2 = 1e-3
#: Below this |z_b × x_c| the y_c heading construction is used (see module docstring).
HEADING_EPS = 1e-3

_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])
_EZ = np.array([0.0, 0.0, 1.0])


def _dot(a, b):
    return np.einsum('ki,ki->k', a, b)


def _unit_rows(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _flat_to_state(acceleration, jerk, snap, yaw, yaw_rate, yaw_acceleration, gravity):
    """Vectorized flatness core, K samples.

    Inputs (K, 3) world m/s², m/s³, m/s⁴ and (K,) rad, rad/s, rad/s²; returns
    ``(rotation_matrices (K, 3, 3), specific_thrust (K,) m/s², body_rates (K, 3)
    rad/s, angular_acceleration (K, 3) rad/s²)``.
    """
    k = acceleration.shape[0]
    thrust_vec = acceleration + gravity * _EZ
    t_norm = np.linalg.norm(thrust_vec, axis=1)
    free = t_norm < FREE_FALL_EPS_M_S2
    safe_norm = np.where(free, 1.0, t_norm)
    z_b = np.where(free[:, None], _EZ, thrust_vec / safe_norm[:, None])

    cos_y, sin_y, zero = np.cos(yaw), np.sin(yaw), np.zeros(k)
    x_c = np.column_stack([cos_y, sin_y, zero])
    y_c = np.column_stack([-sin_y, cos_y, zero])
    z_cross_x = np.cross(z_b, x_c)
    main = np.linalg.norm(z_cross_x, axis=1) >= HEADING_EPS
    # Main construction: y_b ⟂ x_c. Fallback: x_b ⟂ y_c.
    y_main = _unit_rows(np.where(main[:, None], z_cross_x, _EY))
    x_main = np.cross(y_main, z_b)
    x_fall = _unit_rows(np.where(main[:, None], _EX, np.cross(y_c, z_b)))
    y_fall = np.cross(z_b, x_fall)
    x_b = np.where(main[:, None], x_main, x_fall)
    y_b = np.where(main[:, None], y_main, y_fall)
    rotation = np.stack([x_b, y_b, z_b], axis=2)  # columns are the body axes

    # Heading constraint (e · R^T c = 0) data: body axis e, world c and c' = dc/dψ.
    axis = np.where(main[:, None], _EY, _EX)
    c_world = np.where(main[:, None], x_c, y_c)
    cp_world = np.where(main[:, None], y_c, -x_c)
    c_body = np.einsum('kji,kj->ki', rotation, c_world)
    cp_body = np.einsum('kji,kj->ki', rotation, cp_world)
    normal = np.cross(axis, c_body)

    # Body rates.
    zj = _dot(z_b, jerk)
    h_omega = (jerk - zj[:, None] * z_b) / safe_norm[:, None]
    p = -_dot(h_omega, y_b)
    q = _dot(h_omega, x_b)
    r = (-yaw_rate * _dot(axis, cp_body) - p * normal[:, 0] - q * normal[:, 1]) / normal[:, 2]
    omega = np.column_stack([p, q, r])

    # Angular acceleration.
    q_dot = (_dot(snap, x_b) - 2.0 * zj * q) / safe_norm - r * p
    p_dot = r * q - (_dot(snap, y_b) + 2.0 * zj * p) / safe_norm
    omega_x_e = np.cross(omega, axis)
    rhs = -(_dot(np.cross(omega, omega_x_e), c_body)
            + 2.0 * yaw_rate * _dot(omega_x_e, cp_body)
            + yaw_acceleration * _dot(axis, cp_body)
            - yaw_rate ** 2 * _dot(axis, c_body))  # 0 on the constraint, kept for clarity
    r_dot = (rhs - p_dot * normal[:, 0] - q_dot * normal[:, 1]) / normal[:, 2]
    omega_dot = np.column_stack([p_dot, q_dot, r_dot])

    omega[free] = 0.0
    omega_dot[free] = 0.0
    return rotation, t_norm, omega, omega_dot


def continuous_quaternions(quaternions):
    """Flip signs so consecutive unit quaternions have dot products >= 0, (K, 4) -> (K, 4).

    The first row keeps its sign; q and -q are the same rotation, so only the
    representation changes.
    """
    q = np.array(quaternions, dtype=float).reshape(-1, 4)
    for i in range(1, q.shape[0]):
        if np.dot(q[i - 1], q[i]) < 0.0:
            q[i] = -q[i]
    return q


def _vehicle_terms(vehicle):
    return (float(vehicle.mass_kg), np.asarray(vehicle.inertia_matrix, dtype=float),
            float(vehicle.gravity_m_s2))


def _torques(inertia, omega, omega_dot):
    j_omega = omega @ inertia.T
    return omega_dot @ inertia.T + np.cross(omega, j_omega)


def feedforward_inputs(vehicle, acceleration, body_rates, angular_acceleration):
    """Thrust (K,) N and torque (K, 3) N·m that realize the given motion (rows of K).

    ``f = m |a + g e_z|`` (world acceleration (K, 3) m/s²) and ``τ = J ω̇ + ω × J ω``
    (body rates and angular acceleration (K, 3)), as flatness gives them.
    """
    mass, inertia, gravity = _vehicle_terms(vehicle)
    acceleration = np.atleast_2d(np.asarray(acceleration, dtype=float))
    thrust = mass * np.linalg.norm(acceleration + np.array([0.0, 0.0, gravity]), axis=1)
    torque = _torques(inertia, np.atleast_2d(body_rates), np.atleast_2d(angular_acceleration))
    return thrust, torque


@dataclasses.dataclass(frozen=True, eq=False)
class FullReference:
    """Full state and input reference at one instant (world ENU, body FLU, SI).

    ``time_s`` (s); ``position`` (3,) m, ``velocity`` (3,) m/s and
    ``acceleration`` (3,) m/s² in the world frame; ``rotation`` (4,)
    scalar-first unit quaternion body -> world; ``body_rates`` (3,) rad/s and
    ``angular_acceleration`` (3,) rad/s² in the body frame; ``thrust_n``
    collective thrust along body +z (N); ``torque_n_m`` (3,) body torque (N·m).
    """

    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: np.ndarray
    body_rates: np.ndarray
    angular_acceleration: np.ndarray
    thrust_n: float
    torque_n_m: np.ndarray

    def ne_state(self):
        """Newton-Euler state (13,): (p, v, r, ω), as in :mod:`dq_nmpc_ros.vehicles`."""
        return np.concatenate([self.position, self.velocity, self.rotation, self.body_rates])

    def input(self):
        """Input (4,): (f N, τ N·m)."""
        return np.concatenate([[self.thrust_n], self.torque_n_m])


def flat_to_reference(flat, vehicle, time_s=0.0):
    """Full reference of one :class:`FlatOutput` for ``vehicle`` (a VehicleConfig).

    ``time_s`` (s) is copied into the result. See the module docstring for the
    formulas and the degenerate cases.
    """
    samples = _samples_from_flat([flat], np.array([float(time_s)]), vehicle)
    return samples.at(0)


def reference_at(source, t, vehicle):
    """Full reference of ``source`` (a TrajectorySource) at time ``t`` (s)."""
    return flat_to_reference(source.flat_output(t), vehicle, time_s=t)


def _samples_from_flat(flats, times, vehicle):
    mass, inertia, gravity = _vehicle_terms(vehicle)
    stack = {name: np.array([getattr(f, name) for f in flats], dtype=float)
             for name in ('position', 'velocity', 'acceleration', 'jerk', 'snap', 'yaw',
                          'yaw_rate', 'yaw_acceleration')}
    rotation, t_norm, omega, omega_dot = _flat_to_state(
        stack['acceleration'], stack['jerk'], stack['snap'], stack['yaw'], stack['yaw_rate'],
        stack['yaw_acceleration'], gravity)
    quats = np.array([quat_from_matrix(m) for m in rotation])
    return ReferenceSamples(
        time_s=times, position=stack['position'], velocity=stack['velocity'],
        acceleration=stack['acceleration'], rotation=quats, body_rates=omega,
        angular_acceleration=omega_dot, thrust_n=mass * t_norm,
        torque_n_m=_torques(inertia, omega, omega_dot))


def sample_reference(source, times, vehicle):
    """Full references of ``source`` at ``times`` (K,) s as a :class:`ReferenceSamples`.

    Quaternion signs are continuous along the samples (consecutive dot
    products >= 0).
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    return _samples_from_flat(source.flat_outputs(times), times, vehicle)


_SAMPLE_SHAPES = {'position': 3, 'velocity': 3, 'acceleration': 3, 'rotation': 4,
                  'body_rates': 3, 'angular_acceleration': 3, 'torque_n_m': 3}


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceSamples:
    """K full references stacked (same frames and units as :class:`FullReference`).

    ``time_s`` (K,) s strictly increasing; ``position``, ``velocity``,
    ``acceleration`` (K, 3) world; ``rotation`` (K, 4) scalar-first body ->
    world; ``body_rates``, ``angular_acceleration`` (K, 3) body; ``thrust_n``
    (K,) N; ``torque_n_m`` (K, 3) N·m. Construction checks the shapes and
    finiteness (ValueError naming the field), normalizes the quaternions and
    makes their signs continuous (consecutive dot products >= 0).
    """

    time_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: np.ndarray
    body_rates: np.ndarray
    angular_acceleration: np.ndarray
    thrust_n: np.ndarray
    torque_n_m: np.ndarray

    def __post_init__(self):
        times = np.array(self.time_s, dtype=float).reshape(-1)
        count = times.size
        if count < 1 or not np.all(np.isfinite(times)):
            raise ValueError(f'time_s must hold >= 1 finite values, got {times.tolist()}')
        if np.any(np.diff(times) <= 0.0):
            raise ValueError(f'time_s must be strictly increasing, got {times.tolist()}')
        object.__setattr__(self, 'time_s', times)
        for name, width in _SAMPLE_SHAPES.items():
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (count, width) or not np.all(np.isfinite(value)):
                raise ValueError(f'{name} must be finite with shape ({count}, {width}), got '
                                 f'shape {value.shape}')
            object.__setattr__(self, name, value)
        thrust = np.array(self.thrust_n, dtype=float).reshape(-1)
        if thrust.shape != (count,) or not np.all(np.isfinite(thrust)):
            raise ValueError(f'thrust_n must be finite with shape ({count},), got '
                             f'{thrust.tolist()}')
        object.__setattr__(self, 'thrust_n', thrust)
        norms = np.linalg.norm(self.rotation, axis=1)
        if np.any(norms < 1e-9):
            raise ValueError(f'rotation rows must be non-zero quaternions, got norms '
                             f'{norms.tolist()}')
        object.__setattr__(self, 'rotation',
                           continuous_quaternions(self.rotation / norms[:, None]))

    def __len__(self):
        return self.time_s.size

    def at(self, index):
        """The sample ``index`` as a :class:`FullReference` (copies)."""
        return FullReference(
            time_s=float(self.time_s[index]), position=self.position[index].copy(),
            velocity=self.velocity[index].copy(), acceleration=self.acceleration[index].copy(),
            rotation=self.rotation[index].copy(), body_rates=self.body_rates[index].copy(),
            angular_acceleration=self.angular_acceleration[index].copy(),
            thrust_n=float(self.thrust_n[index]), torque_n_m=self.torque_n_m[index].copy())

    def interpolate(self, times):
        """Samples at ``times`` (M,) s: linear for vectors, slerp for the attitude.

        Exact (bit for bit) at the sample times; holds the first sample before
        ``time_s[0]`` and the last after ``time_s[-1]``. The result's
        quaternion signs are continuous. Vectorized (one slerp call for all rows).
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        if not np.all(np.isfinite(times)):
            raise ValueError(f'times must be finite, got {times.tolist()}')
        lerp, rotation = self.blend(times)
        thrust = lerp(self.thrust_n[:, None])[:, 0]
        return ReferenceSamples(
            time_s=_strictly_increasing_or_raise(times), position=lerp(self.position),
            velocity=lerp(self.velocity), acceleration=lerp(self.acceleration),
            rotation=rotation, body_rates=lerp(self.body_rates),
            angular_acceleration=lerp(self.angular_acceleration),
            thrust_n=thrust, torque_n_m=lerp(self.torque_n_m))

    def blend(self, times):
        """The interpolation at finite ``times`` (M,) s, without building a ReferenceSamples.

        Returns ``(lerp, rotation (M, 4))`` where ``lerp(values)`` blends any (K, n)
        per-sample array the same way; used on the controller's hot path. The slerp's
        per-segment part is computed once per window (:func:`slerp_segments`).
        """
        count = self.time_s.size
        if count == 1:
            lower = np.zeros(times.size, dtype=int)
            upper, frac = lower, np.zeros(times.size)
        else:
            t = self.time_s
            # ufuncs, not np.clip: its Python wrappers cost more than the arithmetic here
            clamped = np.minimum(np.maximum(times, t[0]), t[-1])
            lower = np.minimum(np.maximum(t.searchsorted(clamped, side='right') - 1, 0),
                               count - 2)
            upper = lower + 1
            t_lower = t[lower]
            frac = (clamped - t_lower) / (t[upper] - t_lower)
        w0, w1 = (1.0 - frac)[:, None], frac[:, None]

        def lerp(values):
            return w0 * values[lower] + w1 * values[upper]

        start = self.rotation[lower]
        if count == 1:
            return lerp, start
        b_short, theta, inverse_sin, tiny = self._slerp_segments()
        slerped = slerp_blend(start, b_short[lower], theta[lower], inverse_sin[lower],
                              tiny[lower], frac)
        # the samples themselves at fractions 0 and 1: exact at the sample times
        rotation = np.where(w1 >= 1.0, self.rotation[upper], np.where(w1 > 0.0, slerped, start))
        return lerp, rotation

    def _slerp_segments(self):
        """:func:`slerp_segments` of consecutive rotations, computed on first use."""
        segments = self.__dict__.get('_segments')
        if segments is None:
            segments = slerp_segments(self.rotation[:-1], self.rotation[1:])
            object.__setattr__(self, '_segments', segments)  # frozen: a cache, not a field
        return segments


def _strictly_increasing_or_raise(times):
    if times.size < 1 or np.any(np.diff(times) <= 0.0):
        raise ValueError(f'interpolation times must be >= 1 strictly increasing values, got '
                         f'{times.tolist()}')
    return times
