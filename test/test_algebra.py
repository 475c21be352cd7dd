"""Properties of the quaternion / dual-quaternion algebra, numpy vs CasADi, and validation.

Quaternions are scalar-first Hamilton ``(w, x, y, z)``; dual quaternions are ``(P, D)``
with the pose ``q̂ = r + ½ ε p ⊗ r`` (p in metres, world frame). Property tests are
derandomized so every run checks the same examples.
"""

import warnings

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from strategies import normalized, unit_axes, unit_interval, unit_quaternions  # noqa: F401
from dq_nmpc_ros.algebra import backend
from dq_nmpc_ros.algebra import dual_quaternion as dqm
from dq_nmpc_ros.algebra import quaternion as qm
from dq_nmpc_ros.algebra import (
    angle_between, as_finite_vector, as_unit_dual_quaternion, as_unit_quaternion, cross,
    dq_conjugate,
    dq_dual_number_conjugate, dq_error, dq_exp, dq_from_pose, dq_log, dq_multiply, dq_norm,
    dq_rotation, dq_translation, pure, quat_conjugate, quat_exp, quat_from_axis_angle,
    quat_from_matrix, quat_log, quat_multiply, quat_norm, quat_slerp, quat_to_matrix, rotate,
    rotate_inverse, rotation_between, twist_from_velocities, twist_to_velocities, vector_part,
    yaw_of,
)

PROPERTY = settings(derandomize=True, max_examples=100, deadline=None, database=None)
TOL = 1e-12
IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY_DQ = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

# ---------------------------------------------------------------- strategies

#: Rotation angles (rad) in [0, π), tiny ones included (series branches).
angles_below_pi = st.one_of(st.floats(0.0, 1e-5), st.floats(0.0, np.pi - 1e-6))
#: Positions (3,) m in a 10 m box.
positions = st.tuples(*[st.floats(-10.0, 10.0)] * 3).map(np.array)
#: Velocities / rates (3,) in a box of half-width 3.
vectors = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)


@st.composite
def rotation_vectors(draw, angles=angles_below_pi):
    """Rotation vectors φ = θ n (3,) rad with θ drawn from ``angles``."""
    return draw(angles) * draw(unit_axes)


#: Unit dual quaternions (8,) of random poses.
unit_dual_quaternions = st.builds(dq_from_pose, positions, unit_quaternions)


def rotation_angle(a, b):
    """Angle (rad) of the rotation from unit quaternion a to b, the short way."""
    return float(np.linalg.norm(rotation_between(a, b)))


def assert_same_rotation(a, b, atol=1e-10):
    """a and b are equal up to sign (the same rotation)."""
    sign = 1.0 if np.dot(a, b) >= 0 else -1.0
    np.testing.assert_allclose(a, sign * np.asarray(b), atol=atol, rtol=0)


# ---------------------------------------------------------------- quaternions


@PROPERTY
@given(unit_quaternions, unit_quaternions, unit_quaternions)
def test_quat_product_is_associative(a, b, c):
    np.testing.assert_allclose(quat_multiply(quat_multiply(a, b), c),
                               quat_multiply(a, quat_multiply(b, c)), atol=TOL, rtol=0)


@PROPERTY
@given(unit_quaternions, unit_quaternions)
def test_quat_conjugate_of_product_reverses_order(a, b):
    np.testing.assert_allclose(quat_conjugate(quat_multiply(a, b)),
                               quat_multiply(quat_conjugate(b), quat_conjugate(a)),
                               atol=TOL, rtol=0)


@PROPERTY
@given(unit_quaternions, unit_quaternions)
def test_quat_product_preserves_unit_norm(a, b):
    assert abs(float(quat_norm(quat_multiply(a, b))) - 1.0) < TOL
    np.testing.assert_allclose(quat_multiply(a, quat_conjugate(a)), IDENTITY_Q, atol=TOL)


def test_hamilton_convention():
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_array_equal(quat_multiply(i, j), k)
    np.testing.assert_array_equal(quat_multiply(j, i), -k)
    # +90° about z maps body x to world y (active, body-to-world).
    r = quat_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)
    np.testing.assert_allclose(rotate(r, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=TOL)


@PROPERTY
@given(unit_quaternions, positions)
def test_rotate_inverse_undoes_rotate_and_matches_matrix(r, v):
    np.testing.assert_allclose(rotate_inverse(r, rotate(r, v)), v, atol=1e-11, rtol=0)
    np.testing.assert_allclose(rotate(r, rotate_inverse(r, v)), v, atol=1e-11, rtol=0)
    np.testing.assert_allclose(rotate(r, v), quat_to_matrix(r) @ v, atol=1e-11, rtol=0)
    np.testing.assert_allclose(rotate_inverse(r, v), quat_to_matrix(r).T @ v, atol=1e-11,
                               rtol=0)


@PROPERTY
@given(unit_quaternions)
def test_quat_from_matrix_inverts_quat_to_matrix(r):
    matrix = quat_to_matrix(r)
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=TOL)
    assert abs(np.linalg.det(matrix) - 1.0) < TOL
    q = quat_from_matrix(matrix)
    assert q[0] >= 0.0
    assert_same_rotation(q, r, atol=1e-12)


@pytest.mark.parametrize('axis', [
    [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 1], [1, -2, 3]])
@pytest.mark.parametrize('angle', [0.0, 1e-8, 1.0, np.pi - 1e-9, np.pi])
def test_quat_from_matrix_every_shepperd_branch(axis, angle):
    r = quat_from_axis_angle(normalized(axis), angle)
    assert_same_rotation(quat_from_matrix(quat_to_matrix(r)), r, atol=1e-12)


@PROPERTY
@given(unit_quaternions)
def test_quat_exp_of_log_is_q_up_to_short_way_sign(q):
    assume(abs(q[0]) > 1e-9)
    sign = 1.0 if q[0] >= 0 else -1.0
    phi = quat_log(q)
    assert np.linalg.norm(phi) <= np.pi + 1e-12
    np.testing.assert_allclose(quat_exp(phi), sign * q, atol=1e-12, rtol=0)


@PROPERTY
@given(rotation_vectors())
def test_quat_log_of_exp_is_phi(phi):
    np.testing.assert_allclose(quat_log(quat_exp(phi)), phi, atol=1e-10, rtol=0)
    assert abs(float(quat_norm(quat_exp(phi))) - 1.0) < TOL


@PROPERTY
@given(rotation_vectors(st.floats(np.pi + 1e-6, 2.0 * np.pi - 1e-9)))
def test_quat_log_long_way_round_trip(phi):
    """Without short_way, |φ| in [0, 2π] is kept, so exp(log(q)) = q for w < 0 too.

    The angles reach 2π - 1e-9, where the vector part is tiny and the series branch of
    atan2(s, w) / s is used with w < 0.
    """
    q = quat_exp(phi)
    np.testing.assert_allclose(quat_exp(quat_log(q, short_way=False)), q, atol=1e-9, rtol=0)


def test_quat_log_long_way_near_two_pi():
    """Regression: q = exp((2π - 2e-7) x) = (-1, 1e-7, 0, 0) must log to (2π - 2e-7) x."""
    phi = np.array([2.0 * np.pi - 2e-7, 0.0, 0.0])
    np.testing.assert_allclose(quat_log(quat_exp(phi), short_way=False), phi, atol=1e-9)


def test_quat_log_at_pi_is_pi_and_warning_free():
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        phi = quat_log(np.array([0.0, 1.0, 0.0, 0.0]))
    np.testing.assert_allclose(phi, [np.pi, 0.0, 0.0], atol=TOL)


def test_quat_log_short_way_picks_angle_below_pi():
    q = quat_exp(np.array([0.0, 0.0, 1.5 * np.pi]))  # w < 0: same rotation as -π/2
    np.testing.assert_allclose(quat_log(q), [0.0, 0.0, -0.5 * np.pi], atol=TOL)
    np.testing.assert_allclose(quat_log(q, short_way=False), [0.0, 0.0, 1.5 * np.pi], atol=TOL)


@PROPERTY
@given(unit_quaternions, unit_quaternions)
def test_slerp_endpoints_and_midpoint(a, b):
    angle = rotation_angle(a, b)
    assume(angle < np.pi - 1e-6)
    assert_same_rotation(quat_slerp(a, b, 0.0), a, atol=1e-12)
    assert_same_rotation(quat_slerp(a, b, 1.0), b, atol=1e-10)
    mid = quat_slerp(a, b, 0.5)
    assert abs(float(quat_norm(mid)) - 1.0) < TOL
    assert abs(rotation_angle(a, mid) - 0.5 * angle) < 1e-9
    assert abs(rotation_angle(mid, b) - 0.5 * angle) < 1e-9
    quarter = quat_slerp(a, b, 0.25)
    assert abs(rotation_angle(a, quarter) - 0.25 * angle) < 1e-9


def test_slerp_of_a_rotation_with_itself_or_its_negative_stays_put():
    """sin θ = 0: the linear blend (no division by zero); -a is the same rotation."""
    a = quat_from_axis_angle(np.array([0.3, -0.5, 0.8]) / np.sqrt(0.98), 1.1)
    for b in (a, -a, a + 1e-12 * np.array([0.0, 1.0, 0.0, 0.0])):
        for f in (0.0, 0.3, 1.0):
            result = quat_slerp(a, b / np.linalg.norm(b), f)
            assert np.all(np.isfinite(result))
            assert_same_rotation(result, a, atol=1e-11)


def test_vector_helpers():
    np.testing.assert_array_equal(pure([1.0, 2.0, 3.0]), [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(vector_part([4.0, 1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(cross([1.0, 2.0, 3.0], [-4.0, 5.0, 0.5]),
                               np.cross([1.0, 2.0, 3.0], [-4.0, 5.0, 0.5]), atol=TOL)
    assert float(quat_norm([1.0, 2.0, 2.0, 4.0])) == 5.0


@PROPERTY
@given(unit_quaternions, rotation_vectors())
def test_rotation_between_is_the_body_frame_rotation_vector(a, phi):
    # b = a ⊗ exp(φ): rotating a by φ about its own (body) axes gives b, and nothing else.
    b = quat_multiply(a, quat_exp(phi))
    np.testing.assert_allclose(rotation_between(a, b), phi, atol=1e-9)
    np.testing.assert_allclose(rotation_between(a, -b), phi, atol=1e-9)  # sign-blind
    x, y = ca.SX.sym('x', 4), ca.SX.sym('y', 4)
    symbolic = ca.Function('f', [x, y], [rotation_between(x, y)])
    np.testing.assert_allclose(np.asarray(symbolic(a, b)).ravel(), phi, atol=1e-9)


@PROPERTY
@given(unit_quaternions, rotation_vectors())
def test_angle_between_is_the_norm_of_rotation_between(a, phi):
    b = quat_multiply(a, quat_exp(phi))
    angle = float(np.linalg.norm(rotation_between(a, b)))
    assert 0.0 <= angle_between(a, b) <= np.pi
    # acos loses digits near 0 (cos(θ/2) = 1 - θ²/8): about 1e-8 rad there, 1e-12 elsewhere
    assert angle_between(a, b) == pytest.approx(angle, abs=1e-7)
    assert angle_between(a, -b) == angle_between(a, b)  # sign-blind, as the short way


def test_angle_between_at_the_ends():
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    assert angle_between(identity, identity) == 0.0
    assert angle_between(identity, [0.0, 1.0, 0.0, 0.0]) == pytest.approx(np.pi, abs=1e-12)
    assert angle_between(identity, quat_from_axis_angle([0.0, 1.0, 0.0], 2.0)) == \
        pytest.approx(2.0, abs=1e-12)


@pytest.mark.parametrize('yaw', [0.0, 1.0, -2.5, np.pi])
def test_yaw_of_is_the_heading_and_ignores_roll_and_pitch(yaw):
    level = quat_from_axis_angle([0.0, 0.0, 1.0], yaw)
    tilted = quat_multiply(level, quat_from_axis_angle([0.0, 1.0, 0.0], 0.5))
    assert abs(np.angle(np.exp(1j * (yaw_of(level) - yaw)))) < 1e-12
    assert abs(np.angle(np.exp(1j * (yaw_of(tilted) - yaw)))) < 1e-12


# ---------------------------------------------------------------- dual quaternions


@PROPERTY
@given(unit_dual_quaternions, unit_dual_quaternions, unit_dual_quaternions)
def test_dq_product_is_associative(a, b, c):
    np.testing.assert_allclose(dq_multiply(dq_multiply(a, b), c),
                               dq_multiply(a, dq_multiply(b, c)), atol=1e-11, rtol=0)


@PROPERTY
@given(unit_dual_quaternions, unit_dual_quaternions)
def test_dq_conjugate_of_product_reverses_order(a, b):
    np.testing.assert_allclose(dq_conjugate(dq_multiply(a, b)),
                               dq_multiply(dq_conjugate(b), dq_conjugate(a)),
                               atol=1e-11, rtol=0)


@PROPERTY
@given(unit_dual_quaternions, unit_dual_quaternions)
def test_dual_number_conjugate_is_multiplicative_and_involutive(a, b):
    """(a ⊠ b)‾ = ā ⊠ b̄ (ε -> -ε keeps the order), and conjugating twice gives a back."""
    np.testing.assert_allclose(dq_dual_number_conjugate(dq_multiply(a, b)),
                               dq_multiply(dq_dual_number_conjugate(a),
                                           dq_dual_number_conjugate(b)), atol=1e-11, rtol=0)
    np.testing.assert_array_equal(dq_dual_number_conjugate(dq_dual_number_conjugate(a)), a)
    np.testing.assert_array_equal(dq_dual_number_conjugate(a)[4:], -a[4:])


@PROPERTY
@given(unit_dual_quaternions, unit_dual_quaternions)
def test_dq_product_preserves_unit_norm(a, b):
    np.testing.assert_allclose(dq_norm(a), [1.0, 0.0], atol=1e-12, rtol=0)
    np.testing.assert_allclose(dq_norm(dq_multiply(a, b)), [1.0, 0.0], atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_multiply(a, dq_conjugate(a)), IDENTITY_DQ, atol=1e-11)


def test_dq_norm_of_non_unit():
    q = np.array([2.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0])  # sqrt(4 + 12 ε) = 2 + 3 ε
    np.testing.assert_allclose(dq_norm(q), [2.0, 3.0], atol=TOL)


@PROPERTY
@given(positions, unit_quaternions)
def test_dq_exp_of_log_is_q_up_to_sign(p, r):
    assume(abs(r[0]) > 1e-9)
    q = dq_from_pose(p, r)
    sign = 1.0 if r[0] >= 0 else -1.0
    np.testing.assert_allclose(dq_exp(dq_log(q)), sign * q, atol=1e-11, rtol=0)


@PROPERTY
@given(rotation_vectors(), positions)
def test_dq_log_of_exp_is_xi(phi, p):
    xi = np.concatenate([0.5 * phi, 0.5 * p])
    np.testing.assert_allclose(dq_log(dq_exp(xi)), xi, atol=1e-10, rtol=0)
    np.testing.assert_allclose(dq_norm(dq_exp(xi)), [1.0, 0.0], atol=1e-12, rtol=0)


@PROPERTY
@given(unit_dual_quaternions)
def test_dq_error_is_identity_exactly_for_equal_poses_q_and_minus_q(q):
    np.testing.assert_allclose(dq_error(q, q), IDENTITY_DQ, atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_error(q, -q), -IDENTITY_DQ, atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_log(dq_error(q, q)), np.zeros(6), atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_log(dq_error(q, -q)), np.zeros(6), atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_log(dq_error(-q, q)), np.zeros(6), atol=1e-11, rtol=0)


@PROPERTY
@given(positions, unit_quaternions, positions, unit_quaternions)
def test_dq_error_log_measures_pose_difference(p_d, r_d, p, r):
    """For unequal poses dq_log(error) != 0: |½ φ| = ½ angle, |½ t| = ½ |p - p_d|."""
    angle = rotation_angle(r_d, r)
    assume(angle < np.pi - 1e-6)
    distance = float(np.linalg.norm(p - p_d))
    assume(angle > 1e-6 or distance > 1e-6)
    log_error = dq_log(dq_error(dq_from_pose(p_d, r_d), dq_from_pose(p, r)))
    assert np.linalg.norm(log_error) > 0.0
    assert abs(np.linalg.norm(log_error[:3]) - 0.5 * angle) < 1e-9
    assert abs(np.linalg.norm(log_error[3:]) - 0.5 * distance) < 1e-10


@PROPERTY
@given(positions, unit_quaternions, positions, unit_quaternions)
def test_dq_error_translation_is_position_error_in_desired_body_frame(p_d, r_d, p, r):
    error = dq_error(dq_from_pose(p_d, r_d), dq_from_pose(p, r))
    expected = vector_part(quat_multiply(quat_multiply(quat_conjugate(r_d), pure(p - p_d)), r_d))
    np.testing.assert_allclose(dq_translation(error), expected, atol=1e-11, rtol=0)
    np.testing.assert_allclose(dq_translation(error), rotate_inverse(r_d, p - p_d), atol=1e-11)
    np.testing.assert_allclose(dq_rotation(error), quat_multiply(quat_conjugate(r_d), r),
                               atol=TOL)


@PROPERTY
@given(positions, unit_quaternions)
def test_pose_round_trip(p, r):
    q = dq_from_pose(p, r)
    np.testing.assert_allclose(dq_translation(q), p, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(dq_rotation(q), r)
    np.testing.assert_allclose(dq_translation(-q), p, atol=1e-12, rtol=0)


@PROPERTY
@given(unit_quaternions, vectors, vectors)
def test_twist_round_trip(r, omega, v):
    twist = twist_from_velocities(r, omega, v)
    assert twist.shape == (6,)
    np.testing.assert_array_equal(twist[:3], omega)
    np.testing.assert_allclose(twist[3:], quat_to_matrix(r).T @ v, atol=1e-12, rtol=0)
    omega_back, v_back = twist_to_velocities(r, twist)
    np.testing.assert_array_equal(omega_back, omega)
    np.testing.assert_allclose(v_back, v, atol=1e-12, rtol=0)


# ---------------------------------------------------------------- numpy vs CasADi

_RNG = np.random.default_rng(20240607)


def _sample_quaternions():
    near = [quat_exp(angle * normalized(_RNG.normal(size=3))) for angle in (1e-8, 1e-7, 2e-6)]
    random = [normalized(_RNG.normal(size=4)) for _ in range(4)]
    return [IDENTITY_Q, -IDENTITY_Q, *near, -near[0], *random,
            quat_exp(np.array([0.0, 0.0, np.pi - 1e-3]))]


_SAMPLES = {
    'quat': _sample_quaternions(),
    'vec3': [np.zeros(3), np.full(3, 1e-9), *[_RNG.uniform(-5, 5, size=3) for _ in range(4)]],
    'vec6': [np.zeros(6), np.full(6, 5e-9),
             *[np.concatenate([_RNG.uniform(-1.2, 1.2, 3), _RNG.uniform(-5, 5, 3)])
               for _ in range(4)]],
    'scalar': [np.array(v) for v in (1.0, -0.5, 0.0, 1e-9)],
}
_SAMPLES['dq'] = [dq_from_pose(p, r) for p, r in zip(
    _SAMPLES['vec3'] * 3, _SAMPLES['quat'], strict=False)]
_SIZES = {'quat': 4, 'vec3': 3, 'vec6': 6, 'scalar': 1, 'dq': 8}

#: (name, function, argument kinds) for every public algebra function that is not numeric-only.
_PUBLIC_FUNCTIONS = [
    ('quat_multiply', qm.quat_multiply, ('quat', 'quat')),
    ('quat_conjugate', qm.quat_conjugate, ('quat',)),
    ('quat_norm_squared', qm.quat_norm_squared, ('quat',)),
    ('quat_norm', qm.quat_norm, ('quat',)),
    ('quat_normalize', qm.quat_normalize, ('quat',)),
    ('pure', qm.pure, ('vec3',)),
    ('vector_part', qm.vector_part, ('quat',)),
    ('cross', qm.cross, ('vec3', 'vec3')),
    ('rotate', qm.rotate, ('quat', 'vec3')),
    ('rotate_inverse', qm.rotate_inverse, ('quat', 'vec3')),
    ('short_way_sign', qm.short_way_sign, ('scalar',)),
    ('quat_log', qm.quat_log, ('quat',)),
    ('quat_log_long_way', lambda q: qm.quat_log(q, short_way=False), ('quat',)),
    ('quat_exp', qm.quat_exp, ('vec3',)),
    ('rotation_between', qm.rotation_between, ('quat', 'quat')),
    ('level_rotation', qm.level_rotation, ('quat',)),
    ('primary', dqm.primary, ('dq',)),
    ('dual', dqm.dual, ('dq',)),
    ('dq_from_parts', dqm.dq_from_parts, ('quat', 'quat')),
    ('dq_multiply', dqm.dq_multiply, ('dq', 'dq')),
    ('dq_conjugate', dqm.dq_conjugate, ('dq',)),
    ('dq_dual_number_conjugate', dqm.dq_dual_number_conjugate, ('dq',)),
    ('dq_norm', dqm.dq_norm, ('dq',)),
    ('dq_normalize', dqm.dq_normalize, ('dq',)),
    ('dq_from_pose', dqm.dq_from_pose, ('vec3', 'quat')),
    ('dq_translation', dqm.dq_translation, ('dq',)),
    ('dq_rotation', dqm.dq_rotation, ('dq',)),
    ('dq_log', dqm.dq_log, ('dq',)),
    ('dq_log_long_way', lambda q: dqm.dq_log(q, short_way=False), ('dq',)),
    ('dq_exp', dqm.dq_exp, ('vec6',)),
    ('dq_error', dqm.dq_error, ('dq', 'dq')),
    ('twist_from_velocities', dqm.twist_from_velocities, ('quat', 'vec3', 'vec3')),
    ('twist_to_velocities', dqm.twist_to_velocities, ('quat', 'vec6')),
]


def test_public_function_list_is_complete():
    """Every exported symbolic-capable algebra function appears in the comparison below."""
    numeric_only = {'angle_between', 'quat_from_axis_angle', 'quat_to_matrix', 'quat_from_matrix',
                    'quat_slerp', 'slerp_segments', 'slerp_blend', 'yaw_of'}
    exported = set(dqm.__all__) | {
        name for name in dir(qm) if not name.startswith('_') and callable(getattr(qm, name))
        and getattr(getattr(qm, name), '__module__', '') == qm.__name__}
    assert exported - numeric_only <= {name for name, _, _ in _PUBLIC_FUNCTIONS}


def _as_tuple(result):
    return result if isinstance(result, tuple) else (result,)


def _argument_sets(kinds):
    """Deterministic argument tuples: each sample of each kind, cycled across the arguments."""
    count = max(len(_SAMPLES[kind]) for kind in kinds)
    return [tuple(_SAMPLES[kind][(i + 3 * k) % len(_SAMPLES[kind])]
                  for k, kind in enumerate(kinds)) for i in range(count)]


@pytest.mark.parametrize('symbol_type', [ca.SX, ca.MX], ids=['SX', 'MX'])
@pytest.mark.parametrize('name, function, kinds', _PUBLIC_FUNCTIONS,
                         ids=[entry[0] for entry in _PUBLIC_FUNCTIONS])
def test_numpy_and_casadi_agree(symbol_type, name, function, kinds):
    symbols = [symbol_type.sym(f'a{i}', _SIZES[kind]) for i, kind in enumerate(kinds)]
    outputs = _as_tuple(function(*symbols))
    for output in outputs:
        assert isinstance(output, symbol_type), f'{name} left the {symbol_type.__name__} backend'
    compiled = ca.Function(name, symbols, list(outputs))
    for args in _argument_sets(kinds):
        expected = _as_tuple(function(*args))
        got = _as_tuple(compiled(*[ca.DM(np.atleast_1d(a)) for a in args]))
        assert len(got) == len(expected)
        for g, e in zip(got, expected, strict=True):
            assert isinstance(e, (np.ndarray, np.floating))
            np.testing.assert_allclose(np.asarray(g, dtype=float).reshape(-1),
                                       np.asarray(e, dtype=float).reshape(-1),
                                       rtol=1e-12, atol=1e-12, err_msg=f'{name}{args}')


def test_backend_dispatch():
    assert backend.ops_for(np.zeros(3)) is backend.NUMPY
    assert backend.ops_for([0.0, 1.0]) is backend.NUMPY
    for value in (ca.SX.sym('x'), ca.MX.sym('x'), ca.DM(1.0)):
        assert backend.ops_for(np.zeros(3), value) is backend.CASADI
    dm = quat_multiply(ca.DM(IDENTITY_Q), IDENTITY_Q)
    assert isinstance(dm, ca.DM)
    np.testing.assert_array_equal(np.asarray(dm).reshape(-1), IDENTITY_Q)


def _dq_log_jacobian(q_value, symbol_type):
    q = symbol_type.sym('q', 8)
    jacobian = ca.Function('log_jacobian', [q], [ca.jacobian(dq_log(q), q)])
    return np.asarray(jacobian(ca.DM(q_value)), dtype=float)


#: d(½φ)/d(vector part of P) = I and d(½t)/d(vector part of D) = I at the identity.
_EXPECTED_LOG_JACOBIAN = np.zeros((6, 8))
_EXPECTED_LOG_JACOBIAN[0:3, 1:4] = np.eye(3)
_EXPECTED_LOG_JACOBIAN[3:6, 5:8] = np.eye(3)


@pytest.mark.parametrize('symbol_type', [ca.SX, ca.MX], ids=['SX', 'MX'])
def test_dq_log_jacobian_at_identity(symbol_type):
    jacobian = _dq_log_jacobian(IDENTITY_DQ, symbol_type)
    assert np.all(np.isfinite(jacobian))
    np.testing.assert_allclose(jacobian, _EXPECTED_LOG_JACOBIAN, atol=1e-15)
    # -identity is the same pose; the short way flips the sign of both parts' slopes.
    np.testing.assert_allclose(_dq_log_jacobian(-IDENTITY_DQ, symbol_type),
                               -_EXPECTED_LOG_JACOBIAN, atol=1e-15)


@pytest.mark.parametrize('symbol_type', [ca.SX, ca.MX], ids=['SX', 'MX'])
@pytest.mark.parametrize('angle', [1e-8, 1e-6, 1e-3])
def test_dq_log_jacobian_near_identity_matches_finite_differences(symbol_type, angle):
    q0 = dq_from_pose([1e-8, -2e-8, 3e-8], quat_exp(angle * normalized([1.0, -2.0, 0.5])))
    jacobian = _dq_log_jacobian(q0, symbol_type)
    assert np.all(np.isfinite(jacobian))
    step = 1e-6
    numeric = np.column_stack([(dq_log(q0 + step * e) - dq_log(q0 - step * e)) / (2 * step)
                               for e in np.eye(8)])
    np.testing.assert_allclose(jacobian, numeric, atol=1e-7)
    np.testing.assert_allclose(jacobian, _EXPECTED_LOG_JACOBIAN, atol=3 * angle + 1e-7)


# ---------------------------------------------------------------- validation


def test_as_finite_vector_accepts_and_converts():
    out = as_finite_vector([1, 2, 3], 3, 'velocity')
    assert out.dtype == np.float64 and out.shape == (3,)
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])


@pytest.mark.parametrize('value, fragment', [
    ([1.0, 2.0], 'shape (3,)'),
    ([[1.0, 2.0, 3.0]], 'shape (3,)'),
    (5.0, 'shape (3,)'),
    ([1.0, float('nan'), 3.0], 'finite'),
    ([1.0, float('inf'), 3.0], 'finite'),
    ([1.0, -float('inf'), 3.0], 'finite'),
    (['a', 'b', 'c'], 'numeric'),
    ([1.0, [2.0], 3.0], 'numeric'),
])
def test_as_finite_vector_rejects_naming_the_value(value, fragment):
    with pytest.raises(ValueError, match='velocity') as info:
        as_finite_vector(value, 3, 'velocity')
    assert fragment in str(info.value)


@pytest.mark.parametrize('value, fragment', [
    ([1.0, 0.0, 0.0], 'shape (4,)'),
    ([1.0, 0.0, 0.0, float('nan')], 'finite'),
    ([float('inf'), 0.0, 0.0, 0.0], 'finite'),
    ([1.1, 0.0, 0.0, 0.0], '1.1'),
    ([0.0, 0.0, 0.0, 0.0], 'unit'),
    ([1.0 + 2e-6, 0.0, 0.0, 0.0], 'unit'),
])
def test_as_unit_quaternion_rejects(value, fragment):
    with pytest.raises(ValueError, match='attitude') as info:
        as_unit_quaternion(value, name='attitude')
    assert fragment in str(info.value)


def test_as_unit_quaternion_normalizes_within_tolerance():
    q = as_unit_quaternion([1.0 + 5e-7, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(q, IDENTITY_Q)
    q = as_unit_quaternion(np.array([0.5, 0.5, 0.5, 0.5]) * (1 - 4e-7))
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15
    with pytest.raises(ValueError):
        as_unit_quaternion([1.0 + 5e-7, 0.0, 0.0, 0.0], tolerance=1e-8)


@pytest.mark.parametrize('value, fragment', [
    ([1.0, 0.0, 0.0, 0.0], 'shape (8,)'),
    ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, float('nan'), 0.0], 'finite'),
    ([1.0, 0.0, 0.0, 0.0, 0.0, float('inf'), 0.0, 0.0], 'finite'),
    ([2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 'unit primary'),
    ([1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0], 'P·D'),
])
def test_as_unit_dual_quaternion_rejects(value, fragment):
    with pytest.raises(ValueError, match='pose') as info:
        as_unit_dual_quaternion(value, name='pose')
    assert fragment in str(info.value)


@PROPERTY
@given(unit_dual_quaternions)
def test_as_unit_dual_quaternion_normalizes_and_projects_within_tolerance(q):
    perturbed = q.copy()
    perturbed[:4] *= 1.0 + 5e-7
    perturbed[4:] += 4e-7 * q[:4]  # P·D = 4e-7 (1 + 5e-7)
    out = as_unit_dual_quaternion(perturbed)
    np.testing.assert_allclose(dq_norm(out), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(out, q, atol=2e-6)
    np.testing.assert_allclose(as_unit_dual_quaternion(q), q, atol=1e-14)
