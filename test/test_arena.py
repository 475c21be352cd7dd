import math
import re

import numpy as np
import pytest

from dq_nmpc_ros.mission.arena import Arena, load_arena


def test_the_shipped_paper_arena_is_the_papers_net():
    arena = load_arena('paper')
    size = np.asarray(arena.max) - np.asarray(arena.min)
    assert size.tolist() == pytest.approx([11.0, 4.5, 3.65])
    assert arena.floor_z_m == 0.0 and arena.margin_m == 0.5


def test_the_margin_applies_to_walls_and_ceiling_not_to_the_floor_in_the_ocp_bounds():
    arena = Arena(min=(-1.0, -2.0, 0.0), max=(1.0, 2.0, 3.0), margin_m=0.25)
    low, high = arena.flight_box()
    assert low.tolist() == [-0.75, -1.75, 0.25] and high.tolist() == [0.75, 1.75, 2.75]
    low, high = arena.constraint_bounds()
    assert low[:2].tolist() == [-0.75, -1.75] and low[2] == -math.inf
    assert high.tolist() == [0.75, 1.75, 2.75]


def test_wall_distance_ignores_the_floor_and_is_negative_outside():
    arena = Arena(min=(-1.0, -2.0, 0.0), max=(1.0, 2.0, 3.0))
    assert arena.wall_distance_m([0.0, 0.0, 0.0]) == pytest.approx(1.0)
    assert arena.wall_distance_m([0.0, 0.0, 2.9]) == pytest.approx(0.1)
    distances = arena.wall_distance_m([[1.5, 0.0, 1.0], [0.0, -1.9, 1.0]])
    assert distances.tolist() == pytest.approx([-0.5, 0.1])


def test_first_violation_names_the_axis_value_and_bound():
    arena = Arena(min=(-5.5, -2.25, 0.0), max=(5.5, 2.25, 3.65), margin_m=0.5)
    inside = np.array([[0.0, 0.0, 1.0], [4.9, 1.7, 3.1]])
    assert arena.first_violation(inside) is None
    index, text = arena.first_violation(np.vstack([inside, [[5.3, 0.0, 1.0]]]))
    assert index == 2 and text == 'x = 5.30 m > 5.00 m (max 5.5 m - margin 0.5 m)'
    # Near the floor: refused for an airborne step, allowed for takeoff and landing.
    assert arena.first_violation([[0.0, 0.0, 0.1]])[1].startswith('z = 0.10 m < 0.50 m')
    assert arena.first_violation([[0.0, 0.0, 0.1]], airborne=False) is None


def test_nearest_inside_clips_into_the_flight_box():
    arena = Arena(min=(-1.0, -1.0, 0.0), max=(1.0, 1.0, 2.0), margin_m=0.2)
    assert arena.nearest_inside([3.0, -0.5, 5.0]).tolist() == pytest.approx([0.8, -0.5, 1.8])
    rng = np.random.default_rng(0)
    for point in rng.uniform(-5.0, 5.0, (200, 3)):
        assert arena.first_violation([arena.nearest_inside(point)]) is None


@pytest.mark.parametrize('fields, message', [
    (dict(min=(0.0, 0.0), max=(1.0, 1.0, 1.0)), 'arena min needs 3 numbers'),
    (dict(min=(0.0, 0.0, 0.0), max=(1.0, math.nan, 1.0)), 'arena max must be finite'),
    (dict(min=(0.0, 0.0, 0.0), max=(1.0, 1.0, 1.0), margin_m=-0.1), 'margin_m must be >= 0'),
    (dict(min=(0.0, 0.0, 0.0), max=(1.0, -1.0, 1.0)), 'max y (-1.0) must exceed min y'),
    (dict(min=(0.0, 0.0, 0.0), max=(1.0, 1.0, 1.0), margin_m=0.5), 'more than twice margin_m'),
])
def test_bad_arenas_are_refused_naming_the_field(fields, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        Arena(**fields)


def test_a_missing_field_or_file_is_a_clear_error(tmp_path):
    path = tmp_path / 'arena.yaml'
    path.write_text('min: [0, 0, 0]\nmargin_m: 0.1\n')
    with pytest.raises(ValueError, match='max'):
        load_arena(path)
    with pytest.raises(ValueError, match=r"no arena file 'nowhere'; shipped arenas: \['paper'\]"):
        load_arena('nowhere')
    path.write_text('min: [0, 0, 0]\nmax: [1, 1, 1]\nwalls: 4\n')
    with pytest.raises(ValueError, match="unknown Arena key"):
        load_arena(path)
