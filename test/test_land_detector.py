import math

import numpy as np
import pytest

from dq_nmpc_ros.mission.land_detector import LandDetector, LandDetectorConfig

HOVER_N, MIN_N = 9.81, 0.2
DT = 0.02  # 50 Hz, as the flight manager runs it


def run(detector, seconds, t0=0.0, velocity=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0),
        thrust=MIN_N, armed=True, descent=None):
    """Feed a constant input for ``seconds``; returns the (time, LandState) history."""
    history = []
    for k in range(int(round(seconds / DT))):
        t = t0 + (k + 1) * DT
        history.append((t, detector.update(t, velocity, rates, thrust, armed, descent)))
    return history


def first_time(history, stage):
    return next((t for t, state in history if getattr(state, stage)), None)


def test_thresholds_are_pxs_fractions_of_the_thrust_range():
    detector = LandDetector(min_thrust=0.1, hover_thrust=0.5, manual_min_thrust=0.08)
    assert detector.low_thrust() == pytest.approx(0.1 + 0.3 * 0.4)
    assert detector.minimal_thrust(climb_rate_control=True) == pytest.approx(0.1 + 0.1 * 0.4)
    assert detector.minimal_thrust(climb_rate_control=False) == pytest.approx(0.09)


def test_a_vehicle_starts_landed_and_stays_landed_on_the_floor_at_idle():
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    assert detector.state.landed
    assert all(state.landed for _, state in run(detector, 2.0))


def test_takeoff_ends_landed_at_once_and_touchdown_takes_the_trigger_time():
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    climb = run(detector, 0.04, thrust=HOVER_N * 1.1, velocity=(0.0, 0.0, 0.1))
    assert not climb[0][1].landed and not climb[0][1].maybe_landed
    assert not any(s.ground_contact for _, s in run(detector, 3.0, 0.04, thrust=HOVER_N))
    # Descending at 0.3 m/s: moving vertically, so no ground contact even at low thrust.
    assert not any(s.ground_contact for _, s in run(detector, 1.0, 3.04, thrust=MIN_N,
                                                    velocity=(0.0, 0.0, -0.3)))
    touchdown = run(detector, 2.0, 4.04, thrust=MIN_N)
    contact, maybe, landed = (first_time(touchdown, s) - 4.04 for s in
                              ('ground_contact', 'maybe_landed', 'landed'))
    stage = 1.0 / 3.0  # each stage a third of LNDMC_TRIG_TIME, counted on the 50 Hz grid
    assert stage <= contact <= stage + 2 * DT
    assert 2 * stage <= maybe <= 2 * stage + 3 * DT
    assert 3 * stage <= landed <= 3 * stage + 4 * DT


@pytest.mark.parametrize('disturbance', [
    dict(thrust=0.5 * HOVER_N),                 # hovering thrust: not low
    dict(velocity=(1.6, 0.0, 0.0)),            # sliding across the floor
    dict(velocity=(0.0, 0.0, 0.3)),            # moving vertically
    dict(rates=(0.5, 0.0, 0.0)),               # rolling (maybe landed fails)
])
def test_any_failing_condition_prevents_landed(disturbance):
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    run(detector, 0.1, thrust=HOVER_N, velocity=(0.0, 0.0, 0.5))
    inputs = dict(thrust=MIN_N)
    inputs.update(disturbance)
    assert not any(state.landed for _, state in run(detector, 3.0, 0.1, **inputs))


def test_a_condition_that_fails_restarts_the_stage_timer():
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    run(detector, 0.1, thrust=HOVER_N, velocity=(0.0, 0.0, 0.5))
    t = 0.1
    for _ in range(5):  # 0.3 s of contact, then one step of vertical movement, repeatedly
        assert not any(s.ground_contact for _, s in run(detector, 0.3, t))
        run(detector, DT, t + 0.3, velocity=(0.0, 0.0, 0.4))
        t += 0.3 + DT
    assert first_time(run(detector, 0.4, t), 'ground_contact') is not None


def test_with_climb_rate_control_ground_contact_needs_a_commanded_descent():
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    run(detector, 0.1, thrust=HOVER_N, velocity=(0.0, 0.0, 0.5))
    assert not any(s.ground_contact for _, s in run(detector, 2.0, 0.1, descent=False))
    assert first_time(run(detector, 2.0, 2.1, descent=True), 'landed') is not None


def test_the_vertical_threshold_widens_once_maybe_landed():
    config = LandDetectorConfig()
    detector = LandDetector(config, min_thrust=MIN_N, hover_thrust=HOVER_N)
    run(detector, 0.1, thrust=HOVER_N, velocity=(0.0, 0.0, 0.5))
    history = run(detector, 0.8, 0.1)
    assert history[-1][1].maybe_landed and not history[-1][1].landed
    bounce = (0.0, 0.0, 2.0 * config.z_vel_max_m_s)  # inside 2.5x, outside 1x
    assert first_time(run(detector, 0.5, 0.9, velocity=bounce), 'landed') is not None


def test_disarmed_is_landed_at_once_and_unknown_velocity_is_vertical_movement():
    detector = LandDetector(min_thrust=MIN_N, hover_thrust=HOVER_N)
    run(detector, 0.1, thrust=HOVER_N, velocity=(0.0, 0.0, 0.5))
    assert not detector.state.landed
    assert detector.update(0.2, None, np.zeros(3), MIN_N, armed=False).landed
    detector.update(0.3, (0.0, 0.0, 0.5), np.zeros(3), HOVER_N, armed=True)
    assert not any(s.ground_contact for _, s in run(detector, 2.0, 0.3, velocity=None))


@pytest.mark.parametrize('fields, message', [
    (dict(trigger_time_s=0.0), 'trigger_time_s must be positive'),
    (dict(rot_max_rad_s=math.inf), 'rot_max_rad_s must be finite'),
    (dict(low_thrust_fraction=1.5), r'low_thrust_fraction must be in \[0, 1\]'),
])
def test_bad_parameters_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        LandDetectorConfig(**fields)
    with pytest.raises(ValueError, match='must exceed'):
        LandDetector(min_thrust=1.0, hover_thrust=0.5)
