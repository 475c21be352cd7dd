"""Pure MAVLink-side conversions: ENU/FLU <-> NED/FRD frames, the thrust map, BridgeConfig."""

import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply, quat_to_matrix, rotate
from dq_nmpc_ros.mavlink import frames
from dq_nmpc_ros.mavlink.config import BridgeConfig
from dq_nmpc_ros.mavlink.thrust_map import ThrustMap, ThrustMapConfig, fit_polynomial
from dq_nmpc_ros.common.paths import config_file

SEEDED = settings(derandomize=True, max_examples=200, deadline=None)

finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
vectors = st.lists(finite, min_size=3, max_size=3).map(np.array)
quaternions = (st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)
               .map(np.array).filter(lambda q: np.linalg.norm(q) > 0.1)
               .map(lambda q: q / np.linalg.norm(q)))


def euler_zyx(q):
    """(roll, pitch, yaw) rad of a body -> world quaternion, aerospace ZYX order."""
    m = quat_to_matrix(q)
    return (math.atan2(m[2, 1], m[2, 2]), -math.asin(np.clip(m[2, 0], -1, 1)),
            math.atan2(m[1, 0], m[0, 0]))


def same_rotation(a, b, tol=1e-9):
    return min(np.linalg.norm(a - b), np.linalg.norm(a + b)) < tol


# -- hand-worked cases ---------------------------------------------------------------------

def test_world_vectors_hand_worked():
    # East 1, North 2, Up 3 -> North 2, East 1, Down -3.
    np.testing.assert_allclose(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(frames.ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_body_vectors_hand_worked():
    # Forward 1, Left 2, Up 3 -> Forward 1, Right -2, Down -3.
    np.testing.assert_allclose(frames.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    np.testing.assert_allclose(frames.frd_to_flu([1.0, -2.0, -3.0]), [1.0, 2.0, 3.0])


def test_constant_quaternions_are_the_frame_matrices():
    np.testing.assert_allclose(quat_to_matrix(frames.Q_NED_ENU), frames.ENU_TO_NED_MATRIX,
                               atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(frames.Q_FLU_FRD), frames.FLU_TO_FRD_MATRIX,
                               atol=1e-12)


def test_identity_enu_is_yaw_plus_90_in_ned():
    # Body x along east (ENU yaw 0) is NED yaw +90°, level.
    roll, pitch, yaw = euler_zyx(frames.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0]))
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert yaw == pytest.approx(math.pi / 2)


def test_yaw_plus_90_enu_is_yaw_0_ned():
    q_enu = quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)
    q_ned = frames.quat_enu_flu_to_ned_frd(q_enu)
    assert same_rotation(q_ned, np.array([1.0, 0.0, 0.0, 0.0]))


def test_roll_plus_20_flu_is_roll_plus_20_frd():
    # Facing north (ENU yaw +90°) so that the NED yaw is 0 and roll is unambiguous.
    angle = math.radians(20.0)
    q_enu = quat_multiply(quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2),
                          quat_from_axis_angle([1.0, 0.0, 0.0], angle))
    roll, pitch, yaw = euler_zyx(frames.quat_enu_flu_to_ned_frd(q_enu))
    assert roll == pytest.approx(angle)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(0.0, abs=1e-12)
    # And at ENU yaw 0 (NED yaw +90°) the roll is still +20°.
    roll, _, yaw = euler_zyx(frames.quat_enu_flu_to_ned_frd(
        quat_from_axis_angle([1.0, 0.0, 0.0], angle)))
    assert roll == pytest.approx(angle) and yaw == pytest.approx(math.pi / 2)


def test_pitch_nose_up_stays_nose_up():
    # FLU pitch about +y (left) by -10° raises the nose; FRD pitch +10° raises the nose.
    q_enu = quat_multiply(quat_from_axis_angle([0.0, 0.0, 1.0], math.pi / 2),
                          quat_from_axis_angle([0.0, 1.0, 0.0], math.radians(-10.0)))
    _, pitch, _ = euler_zyx(frames.quat_enu_flu_to_ned_frd(q_enu))
    assert pitch == pytest.approx(math.radians(10.0))


def test_bad_input_raises_value_error_naming_it():
    with pytest.raises(ValueError, match='vector_enu'):
        frames.enu_to_ned([1.0, 2.0])
    with pytest.raises(ValueError, match='vector_flu'):
        frames.flu_to_frd([1.0, math.nan, 0.0])
    with pytest.raises(ValueError, match='q_enu_flu'):
        frames.quat_enu_flu_to_ned_frd([1.0, 1.0, 0.0, 0.0])


# -- properties ----------------------------------------------------------------------------

@SEEDED
@given(vectors)
def test_vector_round_trips(v):
    np.testing.assert_allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    np.testing.assert_allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)


@SEEDED
@given(quaternions)
def test_quaternion_round_trip(q):
    back = frames.quat_ned_frd_to_enu_flu(frames.quat_enu_flu_to_ned_frd(q))
    assert same_rotation(back, q, 1e-9)
    assert back[0] >= 0.0


@SEEDED
@given(quaternions, vectors)
def test_rotating_a_body_vector_commutes_with_the_conversions(q, v_body_flu):
    # World vector from ENU/FLU, converted to NED == NED/FRD rotation of the FRD vector.
    via_ros = frames.enu_to_ned(rotate(q, v_body_flu))
    via_px4 = rotate(frames.quat_enu_flu_to_ned_frd(q), frames.flu_to_frd(v_body_flu))
    np.testing.assert_allclose(via_px4, via_ros, atol=1e-9)


# -- thrust map ----------------------------------------------------------------------------

def test_linear_map_passes_through_the_hover_point():
    tmap = ThrustMap(ThrustMapConfig(hover_thrust_normalized=0.4), mass_kg=1.5,
                     gravity_m_s2=9.81)
    assert tmap.to_normalized(1.5 * 9.81) == pytest.approx(0.4)
    assert tmap.to_normalized(0.5 * 1.5 * 9.81) == pytest.approx(0.2)
    assert tmap.to_newtons(0.4) == pytest.approx(1.5 * 9.81)
    assert tmap.clamp_count == 0


def test_linear_map_clamps_and_counts():
    tmap = ThrustMap(ThrustMapConfig(hover_thrust_normalized=0.5, min_normalized=0.1,
                                     max_normalized=0.9), mass_kg=1.0, gravity_m_s2=10.0)
    assert tmap.to_normalized(100.0) == 0.9
    assert tmap.to_normalized(0.0) == 0.1
    assert tmap.to_normalized(-5.0) == 0.1
    assert (tmap.clamp_low_count, tmap.clamp_high_count, tmap.clamp_count) == (2, 1, 3)
    assert tmap.range_n == pytest.approx((2.0, 18.0))
    with pytest.raises(ValueError, match='thrust_n'):
        tmap.to_normalized(math.nan)


@SEEDED
@given(st.floats(0.0, 1.0))
def test_linear_map_inverse(n):
    tmap = ThrustMap(ThrustMapConfig(hover_thrust_normalized=0.45), mass_kg=1.2)
    assert tmap.to_normalized(tmap.to_newtons(n)) == pytest.approx(n, abs=1e-12)


def _write_table(tmp_path, rows):
    path = tmp_path / 'stand.yaml'
    path.write_text(yaml.safe_dump({'table': rows}))
    return path


def test_polynomial_map_from_a_thrust_stand_file(tmp_path):
    # A quadratic stand: f = 30 n² + 6 n (N).
    rows = [[float(n), float(30.0 * n * n + 6.0 * n)] for n in np.linspace(0.0, 1.0, 11)]
    config = ThrustMapConfig(model='polynomial', table_file=str(_write_table(tmp_path, rows)))
    tmap = ThrustMap(config, mass_kg=1.0)
    assert tmap.to_newtons(0.5) == pytest.approx(30 * 0.25 + 3.0)
    assert tmap.to_normalized(30 * 0.25 + 3.0) == pytest.approx(0.5, abs=1e-9)
    for n in np.linspace(0.0, 1.0, 7):
        assert tmap.to_normalized(tmap.to_newtons(n)) == pytest.approx(n, abs=1e-9)
    assert tmap.to_normalized(1000.0) == 1.0 and tmap.clamp_high_count == 1


def test_polynomial_map_refuses_a_non_monotonic_table(tmp_path):
    rows = [[0.0, 0.0], [0.25, 8.0], [0.5, 10.0], [0.75, 8.0], [1.0, 0.0]]
    config = ThrustMapConfig(model='polynomial', table_file=str(_write_table(tmp_path, rows)))
    with pytest.raises(ValueError, match='not increasing'):
        ThrustMap(config)
    with pytest.raises(ValueError, match='degree 3'):
        fit_polynomial([0.0, 0.5, 1.0], [0.0, 1.0, 2.0], 3)


def test_polynomial_map_refuses_bad_tables(tmp_path):
    config = ThrustMapConfig(model='polynomial',
                             table_file=str(_write_table(tmp_path, [[0.0, 1.0], [2.0, 3.0],
                                                                    [0.5, 1.0]])))
    with pytest.raises(ValueError, match='in \\[0, 1\\]'):
        ThrustMap(config)
    with pytest.raises(ValueError, match='not found'):
        ThrustMap(config.replace(table_file=str(tmp_path / 'missing.yaml')))


def test_thrust_map_config_validation():
    with pytest.raises(ValueError, match='model'):
        ThrustMapConfig(model='cubic')
    with pytest.raises(ValueError, match='hover_thrust_normalized'):
        ThrustMapConfig(hover_thrust_normalized=1.5)
    with pytest.raises(ValueError, match='table_file'):
        ThrustMapConfig(model='polynomial')
    with pytest.raises(ValueError, match='min_normalized'):
        ThrustMapConfig(min_normalized=0.8, max_normalized=0.2)


# -- BridgeConfig --------------------------------------------------------------------------

def test_shipped_bridge_yaml_loads_as_the_defaults():
    config = BridgeConfig.from_yaml(config_file('bridge.yaml'), node='px4_bridge')
    assert config == BridgeConfig()
    assert config.url == 'udpin:127.0.0.1:14540'
    assert (config.source_system, config.source_component) == (1, 191)
    assert config.thrust_map.model == 'linear'


def test_bridge_config_from_flat_ros_parameters():
    config = BridgeConfig.from_flat({'url': 'serial:/dev/ttyACM0:921600',
                                     'thrust_map.hover_thrust_normalized': 0.42})
    assert config.thrust_map.hover_thrust_normalized == 0.42
    assert BridgeConfig.from_flat(config.to_flat()) == config


@pytest.mark.parametrize('changes, name', [
    ({'url': 'udp:1.2.3.4:5'}, 'url'),
    ({'odometry_rate_hz': 100.0}, 'odometry_rate_hz'),
    ({'pre_offboard_stream_s': 0.5}, 'pre_offboard_stream_s'),
    ({'target_system': 0}, 'target_system'),
    ({'command_ack_timeout_s': -1.0}, 'command_ack_timeout_s'),
    ({'heartbeat_rate_hz': 0.1}, 'link_loss_timeout_s'),
])
def test_bridge_config_rejects_bad_values(changes, name):
    with pytest.raises(ValueError, match=name):
        BridgeConfig(**changes)
