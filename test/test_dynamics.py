"""The dual-quaternion model (eq. 7) and Newton-Euler (eqs. 1-2) describe the same vehicle.

States: DQ (q̂ (8), ω (3) rad/s, v_b (3) m/s) and Newton-Euler (p (3) m, v (3) m/s world,
r (4), ω (3) rad/s); input (f N, τ (3) N·m). World ENU, body FLU, gravity along -z.
Integration uses compiled CasADi functions of one RK4 step, accumulated with ``mapaccum``
so a 2 s run is one call.
"""

import functools

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from strategies import normalized, unit_axes, unit_interval, unit_quaternions  # noqa: F401
from dq_nmpc_ros.algebra import (
    dq_norm, quat_conjugate, quat_exp, quat_from_axis_angle, quat_log, quat_multiply,
)
from dq_nmpc_ros.vehicles import (
    dq_dynamics, dq_to_ne_state, load_vehicle, ne_to_dq_state, newton_euler_dynamics, rk4_step,
)
from dq_nmpc_ros.vehicles.dynamics import DQ_STATE_SIZE, INPUT_SIZE, NE_STATE_SIZE

PROPERTY = settings(derandomize=True, max_examples=15, deadline=None, database=None)
VEHICLES = ('paper_quad', 'px4_1500g')
DURATION_S = 2.0



@st.composite
def bounded_vectors(draw, max_norm):
    """3-vectors with norm in [0, max_norm]."""
    return draw(st.floats(0.0, max_norm)) * draw(unit_axes)


@st.composite
def ne_states(draw):
    """Newton-Euler states (13,): pose in a 10 m box, |v| <= 3 m/s, |ω| <= 2 rad/s."""
    position = np.array(draw(st.tuples(*[st.floats(-5.0, 5.0)] * 3)))
    return np.concatenate([position, draw(bounded_vectors(3.0)), draw(unit_quaternions),
                           draw(bounded_vectors(2.0))])


@st.composite
def inputs(draw, vehicle):
    """Inputs (4,): thrust in [0.5, 2] m g (N), torques within 10 % of the bound (N·m)."""
    thrust = draw(st.floats(0.5, 2.0)) * vehicle.hover_thrust_n
    fractions = np.array(draw(st.tuples(*[st.floats(-0.1, 0.1)] * 3)))
    return np.concatenate([[thrust], fractions * np.asarray(vehicle.torque_max_n_m)])


def _models(vehicle):
    m, inertia, g = vehicle.mass_kg, vehicle.inertia_matrix, vehicle.gravity_m_s2
    return (lambda x, u: dq_dynamics(x, u, m, inertia, g),
            lambda x, u: newton_euler_dynamics(x, u, m, inertia, g))


@functools.cache
def _vehicle(name):
    return load_vehicle(name)


@functools.cache
def _integrators(name, dt, substeps):
    """Compiled 2 s integrators (DQ, NE): (x0, U (4, N)) -> states (n, N) after each step."""
    dq_model, ne_model = _models(_vehicle(name))
    steps = int(round(DURATION_S / dt))
    x_dq, x_ne, u = ca.SX.sym('x_dq', DQ_STATE_SIZE), ca.SX.sym('x_ne', NE_STATE_SIZE), \
        ca.SX.sym('u', INPUT_SIZE)
    dq_step = ca.Function('dq_step', [x_dq, u], [rk4_step(dq_model, x_dq, u, dt, substeps)])
    ne_step = ca.Function('ne_step', [x_ne, u], [rk4_step(ne_model, x_ne, u, dt, substeps)])
    return dq_step.mapaccum('dq_run', steps), ne_step.mapaccum('ne_run', steps), steps


def _attitude_error(r1, r2):
    """Angle (rad) between two unit quaternions, |quat_log(r1* r2)|."""
    return float(np.linalg.norm(quat_log(quat_multiply(quat_conjugate(r1), r2))))


def _run(name, x_ne0, u, dt, substeps):
    dq_run, ne_run, steps = _integrators(name, dt, substeps)
    held = np.tile(np.asarray(u)[:, None], (1, steps))
    dq_states = np.asarray(dq_run(ne_to_dq_state(x_ne0), held))
    ne_states_ = np.asarray(ne_run(x_ne0, held))
    return dq_states, ne_states_


def _check_agreement(dq_states, ne_states_, position_tol, attitude_tol):
    columns = range(0, dq_states.shape[1], 50)
    for k in [*columns, dq_states.shape[1] - 1]:
        converted = dq_to_ne_state(dq_states[:, k])
        reference = ne_states_[:, k]
        assert np.linalg.norm(converted[0:3] - reference[0:3]) < position_tol, k
        assert _attitude_error(converted[6:10], reference[6:10]) < attitude_tol, k


@pytest.mark.parametrize('name', VEHICLES)
@pytest.mark.parametrize('dt, substeps', [(1e-3, 2), (2e-3, 4)])
def test_dq_and_newton_euler_agree_over_two_seconds(name, dt, substeps):
    """1 ms (or 2 ms) RK4 steps, each split in sub-steps, held inputs: within 1e-6 m / 1e-6 rad.

    The sub-steps matter for paper_quad: 10 % of its torque bound spins it up to ~27 rad/s
    in 2 s, and plain 1 ms RK4 then leaves ~2e-6 m between the two coordinate choices
    (truncation error, which falls as h⁴); see the convergence test below.
    """
    vehicle = _vehicle(name)

    @PROPERTY
    @given(ne_states(), inputs(vehicle))
    def check(x_ne0, u):
        dq_states, ne_states_ = _run(name, x_ne0, u, dt, substeps)
        _check_agreement(dq_states, ne_states_, 1e-6, 1e-6)
        # The DQ state stays a unit dual quaternion: |P| = 1, P·D = 0.
        norms = np.array([dq_norm(dq_states[0:8, k]) for k in range(0, dq_states.shape[1], 10)])
        assert np.max(np.abs(norms[:, 0] - 1.0)) < 1e-9
        assert np.max(np.abs(norms[:, 1])) < 1e-9
        # Body rates are the same formula in both models.
        np.testing.assert_allclose(dq_states[8:11, -1], ne_states_[10:13, -1], atol=1e-9)

    check()


def test_integration_difference_is_truncation_error():
    """Halving the step shrinks the DQ / NE difference ~16-fold (RK4 is 4th order), so it is
    discretization error and not a model mismatch, which would not shrink."""
    vehicle = _vehicle('paper_quad')
    x_ne0 = np.concatenate([[1.0, -2.0, 3.0], [2.0, -1.0, 0.5],
                            normalized([0.9, 0.2, -0.3, 0.1]), [1.5, -1.0, 0.8]])
    u = np.array([1.3 * vehicle.hover_thrust_n, 0.04, -0.03, 0.02])

    def difference(substeps):
        dq_states, ne_states_ = _run('paper_quad', x_ne0, u, 2e-3, substeps)
        return np.linalg.norm(dq_to_ne_state(dq_states[:, -1])[0:3] - ne_states_[0:3, -1])

    coarse, fine = difference(1), difference(2)
    assert fine < 1e-5
    assert 8.0 < coarse / fine < 40.0, (coarse, fine)


@pytest.mark.parametrize('name', VEHICLES)
def test_models_have_the_same_instantaneous_derivative(name):
    """d/dt ne_to_dq_state(x) along Newton-Euler = DQ dynamics at ne_to_dq_state(x) (chain rule).

    Exact to rounding, independent of any integrator.
    """
    vehicle = _vehicle(name)
    dq_model, ne_model = _models(vehicle)
    x = ca.SX.sym('x', NE_STATE_SIZE)
    u = ca.SX.sym('u', INPUT_SIZE)
    chain = ca.Function('chain', [x, u], [ca.jtimes(ne_to_dq_state(x), x, ne_model(x, u))])
    direct = ca.Function('direct', [x, u], [dq_model(ne_to_dq_state(x), u)])

    @PROPERTY
    @given(ne_states(), inputs(vehicle))
    def check(x_ne, u_value):
        np.testing.assert_allclose(np.asarray(chain(x_ne, u_value)).reshape(-1),
                                   np.asarray(direct(x_ne, u_value)).reshape(-1),
                                   atol=1e-10, rtol=1e-10)

    check()


@pytest.mark.parametrize('name', VEHICLES)
def test_numpy_and_casadi_dynamics_agree(name):
    """The same dynamics code on numpy arrays and on SX / MX symbols, to 1e-12."""
    vehicle = _vehicle(name)
    dq_model, ne_model = _models(vehicle)
    rng = np.random.default_rng(7)
    for symbol_type in (ca.SX, ca.MX):
        for model, size, convert in ((dq_model, DQ_STATE_SIZE, ne_to_dq_state),
                                     (ne_model, NE_STATE_SIZE, lambda s: s)):
            x, u = symbol_type.sym('x', size), symbol_type.sym('u', INPUT_SIZE)
            compiled = ca.Function('f', [x, u], [model(x, u), rk4_step(model, x, u, 0.01)])
            for _ in range(5):
                r = normalized(rng.normal(size=4))
                x_value = convert(np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-3, 3, 3),
                                                  r, rng.uniform(-2, 2, 3)]))
                u_value = np.array([rng.uniform(5, 20), *rng.uniform(-0.05, 0.05, 3)])
                derivative, step = compiled(x_value, u_value)
                np.testing.assert_allclose(np.asarray(derivative).reshape(-1),
                                           model(x_value, u_value), rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(np.asarray(step).reshape(-1),
                                           rk4_step(model, x_value, u_value, 0.01),
                                           rtol=1e-12, atol=1e-12)


@settings(derandomize=True, max_examples=100, deadline=None, database=None)
@given(ne_states())
def test_state_conversion_round_trip(x_ne):
    x_dq = ne_to_dq_state(x_ne)
    assert x_dq.shape == (DQ_STATE_SIZE,)
    np.testing.assert_allclose(dq_norm(x_dq[0:8]), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(dq_to_ne_state(x_dq), x_ne, atol=1e-12, rtol=0)
    np.testing.assert_allclose(ne_to_dq_state(dq_to_ne_state(x_dq)), x_dq, atol=1e-12, rtol=0)
    # The body-axis velocity is R(r)ᵀ v; the rates are shared.
    np.testing.assert_array_equal(x_dq[8:11], x_ne[10:13])


@pytest.mark.parametrize('name', VEHICLES)
@pytest.mark.parametrize('yaw', [0.0, 1.0, -2.5])
def test_hover_is_an_equilibrium(name, yaw):
    """Level attitude (any yaw), zero rates and velocity, thrust m g: nothing moves."""
    vehicle = _vehicle(name)
    dq_model, ne_model = _models(vehicle)
    x_ne = np.concatenate([[1.0, -2.0, 3.0], np.zeros(3),
                           quat_from_axis_angle([0.0, 0.0, 1.0], yaw), np.zeros(3)])
    u = np.array([vehicle.hover_thrust_n, 0.0, 0.0, 0.0])
    x_dq = ne_to_dq_state(x_ne)
    np.testing.assert_allclose(ne_model(x_ne, u), np.zeros(NE_STATE_SIZE), atol=1e-14)
    np.testing.assert_allclose(dq_model(x_dq, u), np.zeros(DQ_STATE_SIZE), atol=1e-14)
    dq_run, ne_run, steps = _integrators(name, 2e-3, 1)
    held = np.tile(u[:, None], (1, steps))
    np.testing.assert_allclose(np.asarray(ne_run(x_ne, held))[:, -1], x_ne, atol=1e-12)
    np.testing.assert_allclose(np.asarray(dq_run(x_dq, held))[:, -1], x_dq, atol=1e-12)


@pytest.mark.parametrize('name', VEHICLES)
def test_free_fall_and_thrust_along_body_z(name):
    """Zero input: p(t) = p0 + v0 t - ½ g t² ez (RK4 is exact for this quadratic).

    Pitched +90° about body y, the thrust pushes along world +x (body z maps to world x)."""
    vehicle = _vehicle(name)
    g = vehicle.gravity_m_s2
    x_ne = np.concatenate([[0.5, 0.0, 10.0], [1.0, -0.5, 2.0], [1.0, 0.0, 0.0, 0.0],
                           np.zeros(3)])
    dq_states, ne_states_ = _run(name, x_ne, np.zeros(4), 2e-3, 1)
    expected = x_ne[0:3] + x_ne[3:6] * DURATION_S - 0.5 * g * DURATION_S ** 2 * np.eye(3)[2]
    np.testing.assert_allclose(ne_states_[0:3, -1], expected, atol=1e-9)
    np.testing.assert_allclose(dq_to_ne_state(dq_states[:, -1])[0:3], expected, atol=1e-9)

    dq_model, ne_model = _models(vehicle)
    pitched = np.concatenate([np.zeros(6), quat_from_axis_angle([0.0, 1.0, 0.0], np.pi / 2),
                              np.zeros(3)])
    u = np.array([2.0 * vehicle.hover_thrust_n, 0.0, 0.0, 0.0])
    accel = ne_model(pitched, u)[3:6]
    np.testing.assert_allclose(accel, [2.0 * g, 0.0, -g], atol=1e-12)
    x_dq = ne_to_dq_state(pitched)
    # In body axes: thrust 2 g along +z; gravity r* (0, 0, -g) r = (g, 0, 0) for this pitch.
    np.testing.assert_allclose(dq_model(x_dq, u)[11:14], [g, 0.0, 2.0 * g], atol=1e-12)


@pytest.mark.parametrize('name', VEHICLES)
@pytest.mark.parametrize('axis', [0, 1, 2])
def test_spin_about_a_principal_axis(name, axis):
    """Zero torque, ω along a principal axis: ω constant, attitude exp(ω t)."""
    vehicle = _vehicle(name)
    omega = np.zeros(3)
    omega[axis] = 1.5
    r0 = normalized([0.8, -0.1, 0.3, 0.5])
    x_ne = np.concatenate([np.zeros(3), np.zeros(3), r0, omega])
    dq_states, ne_states_ = _run(name, x_ne, np.array([vehicle.hover_thrust_n, 0, 0, 0]),
                                 1e-3, 1)
    expected = quat_multiply(r0, quat_exp(omega * DURATION_S))
    for r in (ne_states_[6:10, -1], dq_to_ne_state(dq_states[:, -1])[6:10]):
        assert _attitude_error(r, expected) < 1e-9
    np.testing.assert_allclose(ne_states_[10:13, -1], omega, atol=1e-12)


def test_rk4_substeps_equal_repeated_steps():
    vehicle = _vehicle('px4_1500g')
    _, ne_model = _models(vehicle)
    x = np.concatenate([[0.0, 1.0, 2.0], [0.3, 0.2, -0.1], normalized([1, 0.2, 0.1, -0.3]),
                        [0.5, -0.4, 0.3]])
    u = np.array([16.0, 0.1, -0.05, 0.02])
    once = rk4_step(ne_model, x, u, 0.01, substeps=2)
    twice = rk4_step(ne_model, rk4_step(ne_model, x, u, 0.005), u, 0.005)
    np.testing.assert_allclose(once, twice, atol=1e-15)
    # One RK4 step of ẋ = x is the 4th-order Taylor polynomial of e^h.
    h = 0.1
    assert rk4_step(lambda s, _: s, np.array([1.0]), None, h)[0] == pytest.approx(
        1 + h + h ** 2 / 2 + h ** 3 / 6 + h ** 4 / 24, abs=1e-15)
