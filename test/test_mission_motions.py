"""The flight's references: continuity at every step boundary, takeoff, landing, stops, approaches.

Continuity is checked on the flat outputs (position, velocity, acceleration; yaw modulo a
turn, yaw rate, yaw acceleration) just before and just after each change, with the exact
(analytic) derivatives of the sources.
"""

import math

import numpy as np
import pytest

from dq_nmpc_ros.mission.arena import load_arena
from dq_nmpc_ros.mission.flight_config import FlightConfig
from dq_nmpc_ros.mission.mission import TrajectoryStep, flight_mission, mission_from_dict
from dq_nmpc_ros.mission.motions import (
    MIN_JERK_PEAK_SPEED, goto_motion, landing_motion, path_stop, stop_motion, takeoff_motion,
    trajectory_motion,
)
from dq_nmpc_ros.mission.plan import plan_mission
from dq_nmpc_ros.trajectories.base import FlatOutput
from dq_nmpc_ros.trajectories.composed import Chain, Translated
from dq_nmpc_ros.trajectories.sources import Circle, PhaseRamp, paper_trajectory
from dq_nmpc_ros.trajectories.transitions import Line, Quintic, stop, stop_point

CONFIG = FlightConfig()
EPS = 1e-7
#: Tolerance of a value just before against just after a join (EPS s apart, so derivatives
#: up to about |next derivative| * EPS, plus rounding).
JOIN_ATOL = 1e-5


def state_vector(flat):
    return np.concatenate([flat.position, flat.velocity, flat.acceleration,
                           [flat.yaw_rate, flat.yaw_acceleration]])


def assert_join(before, after, what):
    np.testing.assert_allclose(state_vector(after), state_vector(before), atol=JOIN_ATOL,
                               err_msg=what)
    assert abs(math.remainder(after.yaw - before.yaw, 2 * math.pi)) < JOIN_ATOL, what


def moving(position=(0.0, 0.0, 1.5), velocity=(1.5, -0.5, 0.2), acceleration=(0.3, 2.0, 0.0),
           yaw=3.0, yaw_rate=0.4):
    zero = np.zeros(3)
    return FlatOutput(position, velocity, acceleration, zero, zero, yaw, yaw_rate, 0.1)


def test_quintic_matches_both_ends_and_is_the_minimum_jerk_move_from_rest():
    start, end = moving(), moving((3.0, 1.0, 2.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), -3.0, 0.0)
    q = Quintic(start, end, 2.0)
    assert_join(start, q.flat_output(0.0), 'start')
    assert_join(end, q.flat_output(2.0 - EPS), 'end')
    assert q.flat_output(2.0).yaw == pytest.approx(3.0 + math.remainder(-6.0, 2 * math.pi))
    rest = Quintic(FlatOutput.stationary((0, 0, 0)), FlatOutput.stationary((1, 2, 2)), 3.0)
    speeds = [np.linalg.norm(rest.flat_output(t).velocity) for t in np.linspace(0, 3, 301)]
    assert max(speeds) == pytest.approx(MIN_JERK_PEAK_SPEED * 3.0 / 3.0, rel=1e-6)
    # Derivatives are exact: central differences agree.
    for t in (0.4, 1.3):
        d = (q.flat_output(t + 1e-5).derivatives() - q.flat_output(t - 1e-5).derivatives()) / 2e-5
        np.testing.assert_allclose(d[:4], q.flat_output(t).derivatives()[1:], atol=1e-4)


def test_stop_comes_to_rest_without_reversing_and_within_its_deceleration():
    flat = moving(acceleration=(0.0, 0.0, 0.0))
    source = stop(flat, 2.0, 0.5)
    times = np.linspace(0.0, source.duration_s, 400)
    velocities = np.array([source.flat_output(t).velocity for t in times])
    accelerations = np.array([source.flat_output(t).acceleration for t in times])
    assert np.all(velocities @ flat.velocity >= -1e-9)  # never backwards
    assert np.abs(np.linalg.norm(accelerations, axis=1)).max() <= 2.0 + 1e-9
    end = source.flat_output(source.duration_s)
    np.testing.assert_allclose(end.velocity, 0.0)
    np.testing.assert_allclose(end.position, stop_point(flat, source.duration_s)[0])
    assert_join(flat, source.flat_output(0.0), 'stop start')
    # With an acceleration too, the deceleration peaks at most at a + |a0|.
    source = stop(moving(), 2.0, 0.5)
    peak = max(np.linalg.norm(source.flat_output(t).acceleration)
               for t in np.linspace(0, source.duration_s, 400))
    assert peak <= 2.0 + np.linalg.norm(moving().acceleration) + 1e-9


def test_phase_ramp_end_is_smooth_and_rests():
    ramp = PhaseRamp(2.0, 1.0, end_s=5.0, stop_ramp_s=1.5)
    for t in (1.0, 3.5, 5.0):  # continuous to θ⁽⁴⁾ (θ⁽⁵⁾ ~ 1e3 here: 1e-3 over 2 EPS)
        np.testing.assert_allclose(ramp.derivatives(t - EPS), ramp.derivatives(t + EPS),
                                   atol=1e-3)
        np.testing.assert_allclose(ramp.derivatives(t - EPS)[:4], ramp.derivatives(t + EPS)[:4],
                                   atol=1e-5)
    np.testing.assert_allclose(ramp.derivatives(7.0)[1:], 0.0)
    assert ramp.derivatives(7.0)[0] == pytest.approx(2.0 * (5.0 - 0.5 - 0.75))
    for t in (3.7, 4.4):
        numeric = (ramp.derivatives(t + 1e-6) - ramp.derivatives(t - 1e-6)) / 2e-6
        np.testing.assert_allclose(numeric[:4], ramp.derivatives(t)[1:], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match='end_s must be >= ramp_s \\+ stop_ramp_s = 2.5'):
        PhaseRamp(2.0, 1.0, end_s=2.0, stop_ramp_s=1.5)
    circle = Circle(1.0, 2.0, ramp_s=1.0, end_s=4.0)
    assert circle.duration_s == 4.0
    np.testing.assert_allclose(circle.flat_output(4.5).velocity, 0.0)


def test_chain_and_translated():
    first = Quintic(FlatOutput.stationary((0, 0, 0)), FlatOutput.stationary((1, 0, 0)), 1.0)
    chain = Chain([(first, 1.0), (Translated(Circle(1.0, 1.0), (0, -1, 0)), math.inf)])
    assert chain.segment_index(0.5) == 0 and chain.segment_index(1.0) == 1
    np.testing.assert_allclose(chain.flat_output(1.0).position, [1.0, -1.0, 1.5])
    assert chain.duration_s == math.inf
    with pytest.raises(ValueError, match='segment 0 length_s must be finite'):
        Chain([(first, math.inf), (first, 1.0)])
    with pytest.raises(ValueError, match='at least one'):
        Chain([])


def test_takeoff_climbs_at_most_at_its_speed_and_never_above_the_target():
    motion = takeoff_motion([1.0, 2.0, 0.05], 0.7, 10.0, 1.5, 0.5)
    times = np.linspace(10.0, 10.0 + motion.length_s + 1.0, 2000)
    flats = [motion.flat(t) for t in times]
    z = np.array([f.position[2] for f in flats])
    speed = np.array([np.linalg.norm(f.velocity) for f in flats])
    assert speed.max() <= 0.5 + 1e-9 and speed.max() == pytest.approx(0.5, rel=1e-4)
    assert z.max() <= 1.55 + 1e-12 and np.all(np.diff(z) >= -1e-12)
    assert z[-1] == pytest.approx(1.55) and motion.target[2] == pytest.approx(1.55)
    np.testing.assert_allclose([f.position[:2] for f in flats], [[1.0, 2.0]] * len(flats))
    assert motion.length_s == pytest.approx(1.875 * 1.5 / 0.5)
    np.testing.assert_allclose(flats[0].acceleration, 0.0)  # no thrust step at the start


def test_landing_descends_at_most_at_its_speed_below_the_floor():
    hold = FlatOutput.stationary((0.5, 0.0, 1.5), 0.2)
    motion = landing_motion(hold, 0.0, 0.3, 0.05, CONFIG)
    times = np.linspace(0.0, 20.0, 4001)
    flats = [motion.flat(t) for t in times]
    z = np.array([f.position[2] for f in flats])
    vz = np.array([f.velocity[2] for f in flats])
    assert vz.min() >= -0.3 - 1e-9 and vz.min() == pytest.approx(-0.3)
    assert vz.max() <= 1e-12
    assert z[-1] == pytest.approx(0.05 - CONFIG.land_depth_m)  # rests land_depth_m below
    touchdown = motion.length_s
    assert motion.flat(touchdown).position[2] == pytest.approx(0.05, abs=1e-3)
    assert_join(hold, motion.flat(0.0), 'landing start')
    # From a moving state: stop first (continuous), then the same descent speed.
    entry = moving()
    motion = landing_motion(entry, 0.0, 0.3, 0.0, CONFIG)
    assert_join(entry, motion.flat(0.0), 'landing from a moving state')
    stop_s = motion.source.starts_s[1]
    assert_join(motion.flat(stop_s - EPS), motion.flat(stop_s + EPS), 'stop -> descent')
    later = [motion.flat(t).velocity[2] for t in np.linspace(stop_s, stop_s + 15, 500)]
    assert min(later) >= -0.3 - 1e-9
    endless = landing_motion(hold, 0.0, 0.3, None, CONFIG)
    assert endless.length_s == math.inf and endless.flat(100.0).position[2] < -25.0


def test_a_trajectory_entered_4_m_away_is_approached_without_a_jump():
    step = TrajectoryStep(name='circle', duration_s=10.0, v_max_m_s=2.0)
    path = step.path()
    start = path.flat_output(0.0)
    entry = FlatOutput.stationary(start.position + [-4.0, 0.0, 0.0], 1.0)
    motion = trajectory_motion(entry, 5.0, step, CONFIG)
    assert motion.approach_s == pytest.approx(MIN_JERK_PEAK_SPEED * 4.0 / CONFIG.goto_speed_m_s)
    assert_join(entry, motion.flat(5.0), 'entry')
    joined = 5.0 + motion.approach_s
    assert_join(motion.flat(joined - EPS), motion.flat(joined + EPS), 'approach -> circle')
    # The circle's own time starts when the approach ends.
    for u in (0.0, 1.0, 3.7):
        np.testing.assert_allclose(motion.flat(joined + u).position,
                                   path.flat_output(u).position, atol=1e-12)
    speeds = [np.linalg.norm(motion.flat(t).velocity) for t in np.linspace(5, joined, 300)]
    assert max(speeds) <= CONFIG.goto_speed_m_s + 1e-9
    assert motion.length_s == pytest.approx(motion.approach_s + 10.0)


def test_a_trajectory_entered_at_its_start_starts_its_time_at_the_step_start():
    step = TrajectoryStep(name='lissajous', duration_s=8.0, v_max_m_s=2.0, ramp_s=1.0)
    path = step.path()
    motion = trajectory_motion(path.flat_output(0.0), 3.0, step, CONFIG)
    assert motion.approach_s == 0.0 and not isinstance(motion.source, Chain)
    for u in (0.0, 0.5, 4.0):
        np.testing.assert_allclose(motion.flat(3.0 + u).position, path.flat_output(u).position)
    # A trajectory without ramps starts (and ends) moving: entered from rest, the approach
    # ends at its moving start state.
    fast = TrajectoryStep(name='circle', duration_s=4.0, v_max_m_s=1.0, ramp_s=0.0)
    start = fast.path().flat_output(0.0)
    motion = trajectory_motion(FlatOutput.stationary(start.position, 0.0), 0.0, fast, CONFIG)
    assert motion.approach_s >= CONFIG.transition_min_s
    assert_join(motion.flat(motion.approach_s - EPS), motion.flat(motion.approach_s + EPS),
                'approach -> a moving start')


def test_every_step_kind_joins_continuously():
    mission = mission_from_dict({'steps': [
        {'takeoff': {'height_m': 1.2}},
        {'trajectory': {'name': 'circle', 'duration_s': 8.0, 'v_max_m_s': 1.5, 'ramp_s': 1.0,
                        'circle': {'radius_m': 1.0, 'height_m': 1.0, 'center_m': [3, 0]}}},
        {'hold': {'duration_s': 0.5}},
        {'trajectory': {'name': 'lissajous', 'duration_s': 5.0, 'v_max_m_s': 1.0,
                        'ramp_s': 0.0, 'lissajous': {'amplitudes_m': [1, 0.5, 0.2]}}},
        {'goto': {'position_m': [1.0, 1.0, 2.0], 'yaw_rad': -2.5}},
        {'trajectory': {'name': 'hover', 'duration_s': 1.0, 'hover': {'position_m': [0, 0, 1],
                                                                      'yaw_rad': 3.0}}},
        {'trajectory': {'name': 'aggressive', 'duration_s': 10.0, 'v_max_m_s': 3.0}},
        {'land': {}}]})
    plan = plan_mission(mission, FlatOutput.stationary((0.0, 0.0, 0.0), 0.3), CONFIG)
    assert [p.kind for p in plan] == ['takeoff', 'trajectory', 'hold', 'trajectory', 'goto',
                                      'trajectory', 'trajectory', 'land']
    for before, after in zip(plan, plan[1:]):
        end = before.motion.source.flat_output(before.motion.length_s - EPS)
        assert_join(end, after.motion.source.flat_output(0.0), f'{before.text} -> {after.text}')
        motion = after.motion
        if isinstance(motion.source, Chain):
            for join in motion.source.starts_s[1:]:
                assert_join(motion.source.flat_output(join - EPS),
                            motion.source.flat_output(join + EPS), f'inside {after.text}')
    assert plan[1].motion.approach_s > 0.0  # the circle starts 4 m away (x = 4)
    assert plan[3].motion.approach_s > 0.0  # entered from rest, it starts moving


def test_path_stop_stays_on_the_path_and_joins_smoothly():
    step = TrajectoryStep(name='circle', duration_s=20.0, v_max_m_s=2.0, ramp_s=2.0)
    motion = trajectory_motion(step.path().flat_output(0.0), 0.0, step, CONFIG)
    assert path_stop(motion, 1.0) is None  # still in its start ramp: stop_motion instead
    assert path_stop(motion, 19.0) is None  # already slowing down
    stopped = path_stop(motion, 7.3)
    for k in range(5):
        before = motion.source.flat_output(7.3).derivatives()[k]
        np.testing.assert_allclose(stopped.source.flat_output(7.3).derivatives()[k], before,
                                   atol=1e-9)
    times = np.linspace(7.3, 12.0, 500)
    radii = [np.hypot(*stopped.flat(t).position[:2]) for t in times]
    np.testing.assert_allclose(radii, 2.0, atol=1e-12)
    assert stopped.length_s == pytest.approx(9.3)
    np.testing.assert_allclose(stopped.flat(9.3).velocity, 0.0, atol=1e-12)
    # A hold in the aggressive flight stops along its path: inside the paper arena.
    arena = load_arena('paper')
    aggressive = flight_mission('aggressive', 20.0).steps[1]
    motion = trajectory_motion(aggressive.path().flat_output(0.0), 0.0, aggressive, CONFIG)
    for t in (5.0, 8.1, 12.9):
        stopped = path_stop(motion, t)
        positions = [stopped.flat(s).position for s in np.arange(t, t + 6.0, 0.01)]
        assert arena.first_violation(positions) is None
    full = paper_trajectory('aggressive', ramp_s=4.0)
    assert max(np.linalg.norm(full.flat_output(t).velocity) for t in np.arange(5, 13, 0.1)) > 13


def test_stop_and_goto_motions():
    at_rest = FlatOutput.stationary((1.0, 1.0, 1.0), 0.5)
    held = stop_motion(at_rest, 2.0, CONFIG)
    assert held.length_s == 0.0
    np.testing.assert_allclose(held.flat(10.0).position, at_rest.position)
    entry = moving()
    stopping = stop_motion(entry, 0.0, CONFIG)
    assert_join(entry, stopping.flat(0.0), 'stop')
    np.testing.assert_allclose(stopping.flat(stopping.length_s).velocity, 0.0)
    goto = goto_motion(entry, 0.0, (2.0, 2.0, 2.0), 1.0, 1.0, CONFIG)
    assert_join(entry, goto.flat(0.0), 'goto from a moving state')
    end = goto.flat(goto.length_s)
    np.testing.assert_allclose(end.position, (2.0, 2.0, 2.0))
    assert math.remainder(end.yaw - 1.0, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    turn = goto_motion(at_rest, 0.0, at_rest.position, 0.5 + 1.5, 1.0, CONFIG)
    rates = [abs(turn.flat(t).yaw_rate) for t in np.linspace(0, turn.length_s, 300)]
    assert max(rates) <= CONFIG.yaw_rate_rad_s + 1e-9
    line = Line((0, 0, 1), (0, 0, -2), 0.5, 1.0, 2.0)
    np.testing.assert_allclose(line.flat_output(line.duration_s).position, (0, 0, -1))
    with pytest.raises(ValueError, match='length_m must be >= speed_m_s \\* ramp_s'):
        Line((0, 0, 1), (0, 0, -1), 0.5, 1.0, 0.1)
