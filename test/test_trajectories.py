"""Trajectory sources and ReferenceConfig: analytic derivatives, shapes, presets, validation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.trajectories import (
    Circle, Delayed, FlatOutput, Hover, Lissajous, PhaseRamp, ReferenceConfig, Sampled,
    Setpoint, make_trajectory, paper_trajectory,
)

G = 9.81
H = 1e-5  # central-difference step (s)


def _central(source, t, name):
    before = source.flat_output(t - H)
    after = source.flat_output(t + H)
    return (np.asarray(getattr(after, name)) - np.asarray(getattr(before, name))) / (2 * H)


def check_derivatives(source, times):
    """Each analytic derivative matches the central difference of the one below it."""
    chain = [('position', 'velocity'), ('velocity', 'acceleration'), ('acceleration', 'jerk'),
             ('jerk', 'snap'), ('yaw', 'yaw_rate'), ('yaw_rate', 'yaw_acceleration')]
    for t in times:
        out = source.flat_output(t)
        for lower, upper in chain:
            numeric = _central(source, t, lower)
            analytic = np.asarray(getattr(out, upper))
            scale = 1.0 + np.max(np.abs(analytic))
            np.testing.assert_allclose(numeric, analytic, rtol=0, atol=2e-6 * scale,
                                       err_msg=f'{upper} at t={t} of {type(source).__name__}')


SOURCES = {
    'hover': (Hover((1.0, -2.0, 1.5), 0.3), [0.0, 1.0]),
    'setpoint': (Setpoint((0, 0, 1), 0.2, (2, -1, 2), 1.5, 3.0), [0.3, 1.1, 1.5, 2.7]),
    'circle_ccw_ramp': (Circle(1.5, 3.0, 1.2, (0.5, -0.5), ramp_s=1.5, yaw=0.4),
                        [0.2, 0.75, 1.4, 2.0, 5.3]),
    'circle_cw_tangent': (Circle(2.0, 4.0, clockwise=True, yaw_mode='tangent', ramp_s=1.0),
                          [0.1, 0.6, 3.0]),
    'circle_no_ramp': (Circle(1.0, 2.0, yaw_mode='tangent'), [0.05, 1.0, 4.0]),
    'lissajous_ramp': (Lissajous((3.0, 1.5, 0.5), (1, 2, 1), (0.1, 0.2, 0.3), (0, 0, 1.5), 4.68,
                                 yaw=-0.5, ramp_s=2.0), [0.3, 1.0, 1.9, 2.5, 7.0]),
    'lissajous_fractional': (Lissajous((2.0, 1.0, 0.3), (1.5, 1.0, 0.5), v_max_m_s=3.0),
                             [0.5, 3.3]),
    'aggressive': (paper_trajectory('aggressive'), [0.5, 3.0, 4.5, 6.1]),
    'sampled_cubic': (Sampled(np.linspace(0, 3, 7),
                              np.column_stack([np.sin(np.linspace(0, 3, 7)),
                                               np.linspace(0, 3, 7) ** 2,
                                               np.ones(7)]),
                              np.linspace(0, 1, 7)), [0.2, 1.2, 2.9]),
    'sampled_quintic': (Sampled(np.linspace(0, 3, 9),
                                np.column_stack([np.cos(np.linspace(0, 3, 9)),
                                                 np.linspace(0, 3, 9) ** 3,
                                                 np.zeros(9)]),
                                np.sin(np.linspace(0, 3, 9)), degree=5), [0.2, 1.3, 2.8]),
}


@pytest.mark.parametrize('name', sorted(SOURCES))
def test_analytic_derivatives_match_finite_differences(name):
    source, times = SOURCES[name]
    check_derivatives(source, times)


def test_finite_difference_check_catches_a_wrong_derivative():
    class Wrong(Circle):
        def flat_output(self, t):
            out = super().flat_output(t)
            return FlatOutput(out.position, out.velocity, out.acceleration, 1.01 * out.jerk,
                              out.snap, out.yaw, out.yaw_rate, out.yaw_acceleration)

    with pytest.raises(AssertionError):
        check_derivatives(Wrong(1.0, 2.0), [1.0])


def test_flat_output_validates_fields():
    with pytest.raises(ValueError, match='velocity'):
        FlatOutput(np.zeros(3), np.zeros(2), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match='nan'):
        FlatOutput(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), yaw=math.nan)


def test_hover_is_at_rest_everywhere():
    source = Hover((1.0, 2.0, 3.0), 0.7)
    assert source.duration_s == math.inf
    for t in (-1.0, 0.0, 100.0):
        out = source.flat_output(t)
        np.testing.assert_array_equal(out.position, [1.0, 2.0, 3.0])
        assert out.yaw == 0.7
        assert not np.any(out.derivatives()[1:])


def test_setpoint_starts_and_ends_at_rest_at_the_right_places():
    source = Setpoint((0.0, 1.0, 1.0), 3.0, (2.0, -1.0, 2.5), -3.0, 4.0)
    assert source.duration_s == 4.0
    for t, position in ((-1.0, (0, 1, 1)), (0.0, (0, 1, 1)), (4.0, (2, -1, 2.5)),
                        (9.0, (2, -1, 2.5))):
        out = source.flat_output(t)
        np.testing.assert_allclose(out.position, position, atol=1e-12)
        assert np.allclose(out.derivatives()[1:3], 0.0)
        assert out.yaw_rate == pytest.approx(0.0, abs=1e-12)
    # Yaw turns the short way through ±π: from 3.0 by +0.283 rad to -3.0 (mod 2π).
    end_yaw = source.flat_output(4.0).yaw
    assert end_yaw == pytest.approx(2 * math.pi - 3.0)
    assert math.cos(end_yaw - (-3.0)) == pytest.approx(1.0)
    mid = source.flat_output(2.0)
    np.testing.assert_allclose(mid.position, (1.0, 0.0, 1.75))  # symmetric profile
    assert np.linalg.norm(mid.velocity) == pytest.approx(1.875 * np.linalg.norm((2, -2, 1.5)) / 4)


def test_phase_ramp_is_smooth_at_both_ends():
    ramp = PhaseRamp(3.0, 2.0)
    eps = 1e-9
    np.testing.assert_allclose(ramp.derivatives(eps), np.zeros(5), atol=1e-6)
    np.testing.assert_allclose(ramp.derivatives(2.0 - eps), ramp.derivatives(2.0 + eps),
                               atol=1e-6)
    assert ramp.derivatives(2.0)[0] == pytest.approx(3.0 * 1.0)  # Ω T / 2
    for t in (0.4, 1.0, 1.7):
        numeric = (ramp.derivatives(t + H) - ramp.derivatives(t - H)) / (2 * H)
        np.testing.assert_allclose(numeric[:4], ramp.derivatives(t)[1:], rtol=1e-6, atol=1e-6)


def test_ramped_sources_start_at_rest():
    for source in (Circle(1.5, 3.0, ramp_s=1.0), paper_trajectory('lissajous')):
        out = source.flat_output(0.0)
        assert np.allclose(out.derivatives()[1:], 0.0)
        assert out.yaw_rate == 0.0


@pytest.mark.parametrize('clockwise', [False, True])
def test_circle_speed_radius_and_direction(clockwise):
    source = Circle(1.5, 3.0, 2.0, (1.0, -1.0), clockwise=clockwise, yaw_mode='tangent',
                    ramp_s=1.0)
    np.testing.assert_allclose(source.flat_output(0.0).position, (2.5, -1.0, 2.0))
    for t in np.linspace(1.0, 1.0 + source.period_s, 13):
        out = source.flat_output(t)
        offset = out.position - (1.0, -1.0, 2.0)
        assert np.linalg.norm(offset) == pytest.approx(1.5)
        assert np.linalg.norm(out.velocity) == pytest.approx(3.0)
        assert np.linalg.norm(out.acceleration) == pytest.approx(9.0 / 1.5)
        spin = np.cross(offset, out.velocity)[2]
        assert (spin < 0) == clockwise
        heading = np.array([math.cos(out.yaw), math.sin(out.yaw), 0.0])
        np.testing.assert_allclose(heading, out.velocity / 3.0, atol=1e-12)


def _peak_speed(source, periods=1):
    times = np.linspace(10.0, 10.0 + periods * source.period_s, 5001)
    return max(np.linalg.norm(source.flat_output(t).velocity) for t in times)


@pytest.mark.parametrize('kwargs', [
    dict(amplitudes=(3.0, 1.5, 0.5), frequencies=(1, 2, 1), v_max_m_s=4.68),
    dict(amplitudes=(1.0, 2.0, 0.0), frequencies=(3, 2, 1), phases=(0.3, 0, 0), v_max_m_s=2.0),
    dict(amplitudes=(2.0, 1.0, 0.5), frequencies=(1.5, 1.0, 0.5), v_max_m_s=7.5),
])
def test_lissajous_peak_speed_is_v_max(kwargs):
    source = Lissajous(**kwargs, ramp_s=1.0)
    peak = _peak_speed(source)
    assert kwargs['v_max_m_s'] * 0.995 <= peak <= kwargs['v_max_m_s'] * (1 + 1e-9)


@settings(max_examples=10, derandomize=True, deadline=None)
@given(st.lists(st.floats(0.1, 4.0), min_size=3, max_size=3),
       st.lists(st.integers(1, 4), min_size=3, max_size=3),
       st.lists(st.floats(0.0, 6.28), min_size=3, max_size=3))
def test_lissajous_peak_speed_property(amplitudes, frequencies, phases):
    source = Lissajous(amplitudes, frequencies, phases, v_max_m_s=5.0)
    times = np.linspace(0.0, source.period_s, 2001)
    peak = max(np.linalg.norm(source.flat_output(t).velocity) for t in times)
    assert 5.0 * 0.995 <= peak <= 5.0 * (1 + 1e-9)


def test_sampled_passes_through_samples_and_holds_ends():
    times = np.array([1.0, 1.5, 2.5, 3.0, 4.0])
    positions = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1.5], [0, 1, 2], [0, 0, 1]], float)
    yaws = np.array([0.0, 3.0, -3.0, -2.5, 0.5])  # jumps by 2π-ish are unwrapped
    source = Sampled(times, positions, yaws)
    assert source.duration_s == 4.0
    for t, p, y in zip(times, positions, np.unwrap(yaws), strict=True):
        out = source.flat_output(t)
        np.testing.assert_allclose(out.position, p, atol=1e-12)
        assert out.yaw == pytest.approx(y)
    assert abs(source.flat_output(2.0).yaw - 3.0) < 1.0  # no spin through zero
    first, last = source.flat_output(0.0), source.flat_output(10.0)
    np.testing.assert_array_equal(first.position, positions[0])
    np.testing.assert_array_equal(last.position, positions[-1])
    assert not np.any(first.derivatives()[1:]) and not np.any(last.derivatives()[1:])


def test_paper_presets():
    assert isinstance(paper_trajectory('hover'), Hover)
    circle = paper_trajectory('circle')
    assert np.linalg.norm(circle.flat_output(20.0).velocity) == pytest.approx(4.68)
    lissajous = paper_trajectory('lissajous', v_max=3.0)
    assert _peak_speed(lissajous) == pytest.approx(3.0, rel=0.005)
    aggressive = paper_trajectory('aggressive')
    times = np.linspace(10.0, 10.0 + aggressive.period_s, 4001)
    outs = [aggressive.flat_output(t) for t in times]
    speed = max(np.linalg.norm(o.velocity) for o in outs)
    accel = max(np.linalg.norm(o.acceleration) for o in outs)
    positions = np.array([o.position for o in outs])
    assert speed == pytest.approx(13.66, rel=0.005)
    assert accel / G == pytest.approx(4.2, abs=0.1)
    # Inside the 11 x 4.5 x 3.65 m arena centred at (0, 0), floor at z = 0.
    assert np.all(np.abs(positions[:, 0]) < 5.5) and np.all(np.abs(positions[:, 1]) < 2.25)
    assert np.all((positions[:, 2] > 0.0) & (positions[:, 2] < 3.65))
    with pytest.raises(ValueError, match='spiral'):
        paper_trajectory('spiral')


def test_delayed_holds_the_start():
    source = Delayed(Circle(1.0, 2.0, ramp_s=1.0), 2.5)
    np.testing.assert_array_equal(source.flat_output(1.0).position, (1.0, 0.0, 1.5))
    np.testing.assert_allclose(source.flat_output(3.7).position,
                               Circle(1.0, 2.0, ramp_s=1.0).flat_output(1.2).position, atol=1e-12)


@pytest.mark.parametrize('build, text', [
    (lambda: Circle(-1.0, 2.0), '-1.0'),
    (lambda: Circle(1.0, 2.0, yaw_mode='spin'), 'spin'),
    (lambda: Circle(1.0, 2.0, ramp_s=-0.5), '-0.5'),
    (lambda: Lissajous((1, 1, 1), (1, -2, 1)), '-2.0'),
    (lambda: Lissajous((0, 0, 0)), 'amplitudes'),
    (lambda: Lissajous((1, 1, 1), v_max_m_s=0.0), 'v_max_m_s'),
    (lambda: Setpoint((0, 0, 0), 0, (1, 1, 1), 0, 0.0), 'duration_s'),
    (lambda: Sampled([0.0, 2.0, 1.0], np.zeros((3, 3))), 'increasing'),
    (lambda: Sampled([0.0, 1.0], np.zeros((2, 3)), degree=5), 'degree 5'),
    (lambda: Hover((0, 0, math.inf)), 'inf'),
    (lambda: Hover((0, 0, 1)).flat_output(math.nan), 'nan'),
])
def test_source_validation_names_the_bad_value(build, text):
    with pytest.raises(ValueError, match=text):
        build()


def test_shipped_reference_yaml_loads_and_covers_the_horizon():
    config = ReferenceConfig.from_yaml(config_file('reference.yaml'), node='reference')
    assert config == ReferenceConfig()
    assert config.window_points >= 21 and config.window_span_s >= 1.6
    assert config.publish_rate_hz >= 20
    config.check_covers(20, 1.5)
    with pytest.raises(ValueError, match='window_points = 31'):
        config.check_covers(40, 1.5)
    with pytest.raises(ValueError, match='shorter than'):
        config.check_covers(20, 3.0)
    times = config.window_times(2.0)
    assert len(times) == 31 and times[0] == 2.0 and times[-1] == pytest.approx(3.8)


@pytest.mark.parametrize('kind, expected', [
    ('hover', Hover), ('setpoint', Setpoint), ('circle', Circle), ('lissajous', Lissajous),
    ('aggressive', Lissajous)])
def test_make_trajectory_builds_every_type(kind, expected):
    source = make_trajectory(ReferenceConfig(trajectory=kind))
    assert isinstance(source, expected)
    delayed = make_trajectory(ReferenceConfig(trajectory=kind, start_delay_s=1.0))
    assert isinstance(delayed, Delayed)


def test_make_trajectory_uses_config_values():
    circle = make_trajectory(ReferenceConfig.from_flat(
        {'trajectory': 'circle', 'v_max_m_s': 3.0, 'ramp_s': 0.0, 'circle.radius_m': 1.0}))
    assert np.linalg.norm(circle.flat_output(1.0).velocity) == pytest.approx(3.0)
    assert np.linalg.norm(circle.flat_output(1.0).position[:2]) == pytest.approx(1.0)
    default = make_trajectory(ReferenceConfig(trajectory='circle'))
    assert default.speed_m_s == 4.68
    aggressive = make_trajectory(ReferenceConfig(trajectory='aggressive'))
    assert aggressive.v_max_m_s == 13.66


@pytest.mark.parametrize('changes, text', [
    (dict(trajectory='spiral'), 'spiral'),
    (dict(publish_rate_hz=10.0), '10.0'),
    (dict(window_points=1), 'window_points must be >= 2, got 1'),
    (dict(window_dt_s=-0.1), '-0.1'),
    (dict(ramp_s=-1.0), 'ramp_s'),
    (dict(v_max_m_s=math.nan), 'nan'),
    (dict(circle={'radius_m': 0.0}), r'circle.radius_m must be positive, got 0.0'),
    (dict(circle={'yaw_mode': 'spin'}), 'spin'),
    (dict(lissajous={'frequencies': [1.0, 0.0, 1.0]}), r'\[1.0, 0.0, 1.0\]'),
    (dict(setpoint={'duration_s': -2.0}), '-2.0'),
    (dict(hover={'position_m': [0.0, 1.0]}), r'\[0.0, 1.0\]'),
    (dict(circle={'radius': 1.0}), 'circle.radius'),
    (dict(speed=1.0), 'speed'),
])
def test_reference_config_errors_name_the_bad_value(changes, text):
    with pytest.raises(ValueError, match=text):
        ReferenceConfig.from_dict(changes)
