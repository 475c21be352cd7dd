"""Quadrotor dynamics in both representations, symbolic and numeric from one code.

States (all SI, world ENU, body FLU):

- **DQ state** (14,): ``(q̂ (8), ω (3), v_b (3))``: the unit dual quaternion
  of the pose (eq. 3) and the dual twist (eq. 4.2): body rates (rad/s) and the
  linear velocity in body axes (m/s).
- **Newton-Euler state** (13,): ``(p (3), v (3), r (4), ω (3))``: world
  position (m), world velocity (m/s), body-to-world rotation, body rates.
- **Input** (4,): ``(f, τ)``: collective thrust along body +z (N) and body
  torque (N·m).

``inertia`` is a (3, 3) array (or CasADi matrix), ``mass`` in kg and
``gravity`` in m/s² (positive; gravity points along world -z).
"""

from dq_nmpc_ros.algebra.backend import ops_for
from dq_nmpc_ros.algebra.dual_quaternion import (
    dq_from_pose, dq_multiply, dq_rotation, dq_translation, twist_from_velocities,
    twist_to_velocities,
)
from dq_nmpc_ros.algebra.quaternion import cross, pure, quat_multiply, rotate, rotate_inverse

DQ_STATE_SIZE = 14
NE_STATE_SIZE = 13
INPUT_SIZE = 4


def angular_acceleration(body_rates, torque, inertia):
    """Euler's equation ``J⁻¹ (τ - ω × J ω)`` (eq. 1.4), (3,), (3,) -> (3,) rad/s²."""
    ops = ops_for(body_rates, torque)
    j_omega = ops.matvec(inertia, body_rates)
    return ops.solve(inertia, torque - cross(body_rates, j_omega))


def dq_dynamics(x, u, mass, inertia, gravity, force_world=None, moment_body=None,
                drag_body=None, thrust_error=None):
    """Dual-quaternion dynamics of eq. 7: ``(½ q̂ ⊠ ω̂, f̂ + û)``, (14,), (4,) -> (14,).

    Primary twist: ``ω̇ = J⁻¹(τ + τ_e - ω × Jω)``. Dual twist (eq. 5-6):
    ``v̇_b = v_b × ω + (f/m) e_z - r* g r + (r* F_e r - D v_b + c f e_z) / m``: the
    optional external force ``force_world`` (3,) N (world) enters the dual part rotated
    into the body frame, with the linear drag ``drag_body`` (3,) N·s/m (body axes,
    diagonal D) and the fractional thrust error ``thrust_error`` c (the motors give
    ``(1 + c) f``);
    the external torque ``moment_body`` (3,) N·m (body) enters the primary part. They are
    added last, so zeros leave every other term's arithmetic unchanged.
    """
    ops = ops_for(x, u)
    x, u = ops.asvec(x), ops.asvec(u)
    q, omega, v_body = x[0:8], x[8:11], x[11:14]
    thrust, torque = u[0], u[1:4]
    twist_dq = ops.concat([pure(omega), pure(v_body)])
    q_dot = 0.5 * dq_multiply(q, twist_dq)
    if moment_body is not None:
        torque = torque + ops.asvec(moment_body)
    omega_dot = angular_acceleration(omega, torque, inertia)
    gravity_body = rotate_inverse(q[0:4], ops.stack([0.0, 0.0, -gravity]))
    v_body_dot = (cross(v_body, omega) + gravity_body
                  + ops.stack([0.0, 0.0, thrust / mass]))
    if force_world is not None:
        load = rotate_inverse(q[0:4], ops.asvec(force_world))
        if drag_body is not None:
            load = load - ops.asvec(drag_body) * v_body
        if thrust_error is not None:
            load = load + ops.stack([0.0, 0.0, thrust_error * thrust])
        v_body_dot = v_body_dot + load / mass
    return ops.concat([q_dot, omega_dot, v_body_dot])


def newton_euler_dynamics(x, u, mass, inertia, gravity, force_world=None, moment_body=None,
                          drag_body=None, thrust_error=None):
    """Classical dynamics of eqs. 1-2, (13,), (4,) -> (13,).

    ``force_world`` (3,) N (world), ``moment_body`` (3,) N·m (body), the linear drag
    ``drag_body`` (3,) N·s/m (body axes: ``-R D R* v``) and the fractional thrust error
    ``thrust_error`` (``c f R e_z``) are optional extra loads: the plant's disturbances
    and drag, the NMPC's disturbance estimate.
    """
    ops = ops_for(x, u)
    x, u = ops.asvec(x), ops.asvec(u)
    v, r, omega = x[3:6], x[6:10], x[10:13]
    thrust, torque = u[0], u[1:4]
    accel = rotate(r, ops.stack([0.0, 0.0, thrust / mass])) + ops.stack([0.0, 0.0, -gravity])
    if drag_body is not None:
        drag_world = rotate(r, -ops.asvec(drag_body) * rotate_inverse(r, v))
        force_world = drag_world if force_world is None else ops.asvec(force_world) + drag_world
    if thrust_error is not None:
        extra = rotate(r, ops.stack([0.0, 0.0, thrust_error * thrust]))
        force_world = extra if force_world is None else ops.asvec(force_world) + extra
    if force_world is not None:
        accel = accel + ops.asvec(force_world) / mass
    if moment_body is not None:
        torque = torque + ops.asvec(moment_body)
    r_dot = 0.5 * quat_multiply(r, pure(omega))
    omega_dot = angular_acceleration(omega, torque, inertia)
    return ops.concat([v, accel, r_dot, omega_dot])


#: Size of a disturbance vector: force (3, world N), torque (3, body N·m), linear drag
#: (3, body N·s/m), fractional thrust error (1).
DISTURBANCE_SIZE = 10


def disturbance_loads(disturbance):
    """Keyword loads of a disturbance (10,); None: none.

    Force (world N), torque (body N·m), linear drag (body N·s/m), fractional thrust error.
    """
    if disturbance is None:
        return {}
    return {'force_world': disturbance[0:3], 'moment_body': disturbance[3:6],
            'drag_body': disturbance[6:9], 'thrust_error': disturbance[9]}


def rk4_step(dynamics, x, u, dt, substeps=1):
    """Classical Runge-Kutta 4 step (eq. 9) of ``dynamics(x, u)`` over ``dt`` seconds.

    ``substeps`` splits ``dt`` into equal RK4 steps; ``u`` is held constant.
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics(x, u)
        k2 = dynamics(x + 0.5 * h * k1, u)
        k3 = dynamics(x + 0.5 * h * k2, u)
        k4 = dynamics(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def ne_to_dq_state(x):
    """Newton-Euler state (13,) -> DQ state (14,)."""
    ops = ops_for(x)
    x = ops.asvec(x)
    p, v, r, omega = x[0:3], x[3:6], x[6:10], x[10:13]
    return ops.concat([dq_from_pose(p, r), twist_from_velocities(r, omega, v)])


def dq_to_ne_state(x):
    """DQ state (14,) -> Newton-Euler state (13,)."""
    ops = ops_for(x)
    x = ops.asvec(x)
    q = x[0:8]
    r = dq_rotation(q)
    omega, v = twist_to_velocities(r, x[8:14])
    return ops.concat([dq_translation(q), v, r, omega])
