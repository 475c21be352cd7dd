"""Missions: the YAML format, its validation (errors name the step and the field), the shipped
missions, the flight tool's builder and start hint, and the arena check of a whole mission."""

import numpy as np
import pytest
import yaml

from dq_nmpc_ros.mission.arena import Arena, load_arena
from dq_nmpc_ros.mission.mission import (
    GotoStep, LandStep, Mission, TakeoffStep, TrajectoryStep, flight_mission, load_mission,
    mission_from_dict, missions_dir, start_position_hint,
)
from dq_nmpc_ros.mission.plan import MissionError, check_mission

PAPER = load_arena('paper')
CIRCLE = {'name': 'circle', 'duration_s': 10.0, 'v_max_m_s': 2.0}


def test_shipped_missions_load_and_fit_their_arena():
    names = sorted(p.stem for p in missions_dir().glob('*.yaml'))
    assert names == ['aggressive', 'circle', 'lissajous', 'tour']
    for name in names:
        mission = load_mission(name)
        assert mission.name == name
        assert mission.starts_with_takeoff and isinstance(mission.steps[-1], LandStep)
    circle = load_mission('circle')
    assert circle.steps[1] == TrajectoryStep(**{**CIRCLE, 'duration_s': 20.0, 'ramp_s': 2.0})
    assert circle.steps[0] == TakeoffStep(height_m=1.5)
    for name in ('lissajous', 'aggressive', 'tour'):  # the paper arena, from their hints
        start, yaw = start_position_hint(load_mission(name), PAPER.floor_z_m)
        check_mission(load_mission(name), PAPER, start, yaw)
    start, yaw = start_position_hint(circle)
    with pytest.raises(MissionError, match=r'^mission step 2/3 trajectory circle leaves the '
                                           r'arena \d+\.\d\d s into the step: y = '):
        check_mission(circle, PAPER, start, yaw)
    tour = load_mission('tour')
    assert isinstance(tour.steps[1], GotoStep) and tour.steps[1].yaw_rad == pytest.approx(1.5708)
    assert tour.steps[7].yaw_rad is None


@pytest.mark.parametrize('steps, message', [
    ([{'takeoff': {}}, {'trajectory': {**CIRCLE, 'circle': {'radius_m': -1}}}],
     'mission step 2 (trajectory): circle.radius_m must be positive, got -1.0'),
    ([{'trajectory': {**CIRCLE, 'name': 'square'}}],
     "mission step 1 (trajectory): name must be one of ['hover', 'circle', 'lissajous', "
     "'aggressive'], got 'square'"),
    ([{'trajectory': {**CIRCLE, 'duration_s': 3.0}}],
     'mission step 1 (trajectory): duration_s (3 s) must be at least twice ramp_s (2 s)'),
    ([{'trajectory': {'name': 'hover'}}],
     'mission step 1 (trajectory): duration_s must be positive, got 0.0'),
    ([{'trajectory': {**CIRCLE, 'center_m': [1, 2]}}],
     'mission step 1 (trajectory): center_m needs 3 numbers [x, y, z] (m) or none'),
    ([{'trajectory': {**CIRCLE, 'lissajous': {'frequencies': [1, 0, 1]}}}],
     'mission step 1 (trajectory): lissajous.frequencies must be positive'),
    ([{'trajectory': {**CIRCLE, 'speed': 1.0}}],
     "mission step 1 (trajectory): unknown TrajectoryStep key(s) ['speed']"),
    ([{'takeoff': {'height_m': -1.0}}], 'mission step 1 (takeoff): height_m must be >= 0'),
    ([{'hold': {'duration_s': 1}}, {'takeoff': {}}],
     'mission step 2 (takeoff): takeoff may only be the first step'),
    ([{'takeoff': {}}, {'land': {}}, {'hold': {'duration_s': 1}}],
     'mission step 2 (land): land may only be the last step (3 steps)'),
    ([{'goto': {'position_m': [1, 2]}}],
     'mission step 1 (goto): position_m needs 3 numbers [x, y, z] (m), got [1.0, 2.0]'),
    ([{'goto': {'position_m': [1, 2, float('nan')]}}],
     'mission step 1 (goto): position_m must be finite, got nan'),
    ([{'goto': {'position_m': [1, 2, 'up']}}],
     "mission step 1 (goto): position_m[2] must be a number, got 'up'"),
    ([{'goto': {'position_m': [0, 0, 1], 'yaw_rad': float('inf')}}],
     'mission step 1 (goto): yaw_rad must be finite, got inf'),
    ([{'hold': {'duration_s': -2}}], 'mission step 1 (hold): duration_s must be positive'),
    ([{'land': {'speed_m_s': -0.1}}], 'mission step 1 (land): speed_m_s must be >= 0'),
    ([{'fly': {}}], "mission step 1: unknown kind 'fly'"),
    ([{'hold': {'duration_s': 1}, 'land': {}}], 'mission step 1: must be a mapping with one '
                                                 'key'),
    ([], 'mission "steps" must be a non-empty list'),
])
def test_validation_names_the_step_and_the_field(steps, message):
    with pytest.raises(ValueError) as error:
        mission_from_dict({'steps': steps})
    assert message in str(error.value)


def test_files_name_themselves_in_errors(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump({'steps': [{'takeoff': {}}, {'hold': {'duration_s': 0}}]}))
    with pytest.raises(ValueError, match=r'bad\.yaml: mission step 2 \(hold\): duration_s'):
        load_mission(path)
    with pytest.raises(ValueError, match=r"no mission file 'nowhere'; shipped missions: "
                                         r"\['aggressive', 'circle', 'lissajous', 'tour'\]"):
        load_mission('nowhere')
    path.write_text(yaml.safe_dump({'steps': [{'land': {}}], 'extra': 1}))
    with pytest.raises(ValueError, match=r"unknown mission key\(s\) \['extra'\]"):
        load_mission(path)
    path.write_text(yaml.safe_dump({'steps': [{'land': None}]}))
    assert load_mission(path) == Mission('bad', [LandStep()])


def test_flight_mission_builder_and_start_hint():
    mission = flight_mission('circle', 20.0, 2.0)
    assert [type(s) for s in mission.steps] == [TakeoffStep, TrajectoryStep, LandStep]
    assert mission.steps[1] == TrajectoryStep(**{**CIRCLE, 'duration_s': 20.0})
    assert mission.step_text(1) == '2/3 trajectory circle'
    position, yaw = start_position_hint(mission)
    np.testing.assert_allclose(position, [2.0, 0.0, 0.0])  # below the circle's start
    assert yaw == 0.0
    for name in ('hover', 'lissajous', 'aggressive'):
        position, _ = start_position_hint(flight_mission(name, 10.0), floor_z_m=0.1)
        np.testing.assert_allclose(position, [0.0, 0.0, 0.1])
    moved = mission_from_dict({'steps': [{'takeoff': {}}, {'trajectory': {
        **CIRCLE, 'center_m': [1.0, -1.0, 2.0]}}]})
    position, _ = start_position_hint(moved)
    np.testing.assert_allclose(position, [3.0, -1.0, 0.0])
    np.testing.assert_allclose(moved.steps[1].path().flat_output(0.0).position, [3, -1, 2])
    goto_first = mission_from_dict({'steps': [{'goto': {'position_m': [1, 1, 1]}}]})
    np.testing.assert_allclose(start_position_hint(goto_first)[0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='mission step 2 \\(trajectory\\): name must be'):
        flight_mission('zigzag', 10.0)


def test_check_names_the_step_the_time_and_the_bound():
    arena = Arena((-3.0, -3.0, 0.0), (3.0, 3.0, 3.0), 0.5)
    mission = mission_from_dict({'steps': [
        {'takeoff': {'height_m': 1.0}}, {'goto': {'position_m': [2.0, 0.0, 1.0]}},
        {'hold': {'duration_s': 1.0}}, {'goto': {'position_m': [2.0, 0.0, 2.8]}},
        {'land': {}}]})
    with pytest.raises(MissionError) as error:
        check_mission(mission, arena, [0.0, 0.0, 0.0])
    text = str(error.value)
    assert text.startswith('mission step 4/5 goto leaves the arena ')
    assert text.endswith(' s into the step: z = 2.53 m > 2.50 m (max 3 m - margin 0.5 m)'), text
    # The floor: takeoff and land may go below the margin, the other steps may not.
    low = mission_from_dict({'steps': [{'takeoff': {'height_m': 0.3}},
                                       {'hold': {'duration_s': 1.0}}, {'land': {}}]})
    with pytest.raises(MissionError, match=r'mission step 2/3 hold leaves the arena 0\.00 s '
                                           r'into the step: z = 0\.30 m < 0\.50 m'):
        check_mission(low, arena, [0.0, 0.0, 0.0])
    check_mission(mission_from_dict({'steps': [{'takeoff': {'height_m': 0.3}}, {'land': {}}]}),
                  arena, [0.0, 0.0, 0.0])
    # From the air (a hold): the takeoff step is skipped.
    plan = check_mission(mission_from_dict({'steps': [{'takeoff': {}}, {'land': {}}]}), arena,
                         [0.0, 0.0, 1.0], in_air=True, rest_z_m=0.0)
    assert [p.text for p in plan] == ['2/2 land']
