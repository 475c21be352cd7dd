"""VehicleConfig loading and validation, and the ConfigBase behaviours it relies on.

Bad files are written to pytest's tmp_path; every rejection must be a ValueError whose
message names the problem (field, value or file).
"""

import dataclasses

import numpy as np
import pytest
import yaml

from dq_nmpc_ros.common.config_io import (
    ConfigBase, flatten, read_yaml, ros_parameters_block, unflatten,
)
from dq_nmpc_ros.common.paths import config_dir
from dq_nmpc_ros.vehicles import VehicleConfig, load_vehicle

PAPER_INERTIA = (0.00305587, 0.00159695, 0.00159687)


def _write(tmp_path, data, name='vehicle.yaml'):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _paper_dict():
    return load_vehicle('paper_quad').to_dict()


# ---------------------------------------------------------------- shipped vehicles


def test_paper_quad_has_the_papers_mass_and_inertia():
    vehicle = load_vehicle('paper_quad')
    assert vehicle.name == 'paper_quad'
    assert vehicle.mass_kg == 1.0
    assert vehicle.inertia_kg_m2 == PAPER_INERTIA
    np.testing.assert_array_equal(vehicle.inertia_matrix, np.diag(PAPER_INERTIA))
    assert (vehicle.thrust_min_n, vehicle.thrust_max_n) == (0.2, 42.0)
    assert vehicle.torque_max_n_m == (0.45, 0.45, 0.45)
    assert vehicle.hover_thrust_n == pytest.approx(9.81)
    # The dataclass defaults are the paper's vehicle as well.
    defaults = VehicleConfig()
    assert defaults.mass_kg == 1.0 and defaults.inertia_kg_m2 == PAPER_INERTIA


def test_px4_1500g_loads():
    vehicle = load_vehicle('px4_1500g')
    assert vehicle.name == 'px4_1500g'
    assert vehicle.mass_kg == 1.5
    assert vehicle.thrust_max_n > vehicle.hover_thrust_n
    assert vehicle.inertia_matrix.shape == (3, 3)


@pytest.mark.parametrize('path', sorted((config_dir() / 'vehicles').glob('*.yaml')),
                         ids=lambda p: p.stem)
def test_every_shipped_vehicle_file_is_complete_and_named_after_itself(path):
    """Every shipped file sets every field explicitly (no silent defaults) and its own name."""
    data = read_yaml(path)
    assert set(data) == {f.name for f in dataclasses.fields(VehicleConfig)}
    vehicle = load_vehicle(path)
    assert vehicle.name == path.stem
    assert load_vehicle(path.stem) == vehicle


def test_load_by_path(tmp_path):
    path = _write(tmp_path, {**_paper_dict(), 'name': 'custom', 'mass_kg': 1.2})
    vehicle = load_vehicle(path)
    assert (vehicle.name, vehicle.mass_kg) == ('custom', 1.2)
    assert load_vehicle(str(path)) == vehicle


def test_missing_vehicle_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ValueError, match='no vehicle file') as info:
        load_vehicle('no_such_quad')
    assert 'paper_quad' in str(info.value) and 'px4_1500g' in str(info.value)
    with pytest.raises(ValueError, match='not found'):
        VehicleConfig.from_yaml(tmp_path / 'missing.yaml')


# ---------------------------------------------------------------- bad files


@pytest.mark.parametrize('changes, fragment', [
    ({'mass_kg': -1.0}, 'mass_kg must be positive'),
    ({'mass_kg': 0.0}, 'mass_kg must be positive'),
    ({'mass_kg': float('nan')}, 'mass_kg must be finite'),
    ({'mass_kg': 'heavy'}, "mass_kg must be a number, got 'heavy'"),
    ({'mass_kg': True}, 'mass_kg must be a number'),
    ({'inertia_kg_m2': [0.003, -0.001, 0.002]}, 'positive definite'),
    ({'inertia_kg_m2': [0.003, 0.0, 0.002]}, 'positive definite'),
    ({'inertia_kg_m2': [1, 2, 0, 2, 1, 0, 0, 0, 1]}, 'positive definite'),  # eigenvalue -1
    ({'inertia_kg_m2': [0.003, 0.001, 0, 0, 0.002, 0, 0, 0, 0.002]}, 'symmetric'),
    ({'inertia_kg_m2': [0.003, 0.002]}, 'inertia_kg_m2 needs 3'),
    ({'inertia_kg_m2': [0.003, 'x', 0.002]}, 'inertia_kg_m2[1] must be a number'),
    ({'inertia_kg_m2': 0.003}, 'inertia_kg_m2 must be a list'),
    ({'inertia_kg_m2': [0.003, float('inf'), 0.002]}, 'inertia_kg_m2 must be finite'),
    ({'thrust_min_n': 30.0, 'thrust_max_n': 20.0}, 'thrust_min_n < thrust_max_n'),
    ({'thrust_min_n': -1.0}, '0 <= thrust_min_n'),
    ({'thrust_max_n': 5.0, 'thrust_min_n': 0.2}, 'cannot hold'),
    ({'torque_max_n_m': [0.45, 0.45]}, 'torque_max_n_m needs 3 numbers'),
    ({'torque_max_n_m': [0.45, 0.0, 0.45]}, 'torque_max_n_m must be positive'),
    ({'body_rate_max_rad_s': [10.0, 10.0, 4.0, 1.0]}, 'body_rate_max_rad_s needs 3'),
    ({'body_rate_max_rad_s': [10.0, -1.0, 4.0]}, 'body_rate_max_rad_s must be positive'),
    ({'drag_coefficients_n_s_m': [0.1, -0.1, 0.0]}, 'drag_coefficients_n_s_m must be >= 0'),
    ({'motor_time_constant_s': -0.01}, 'motor_time_constant_s must be >= 0'),
    ({'gravity_m_s2': -9.81}, 'gravity_m_s2 must be positive'),
    ({'name': 7}, 'name must be a string'),
])
def test_bad_file_is_rejected_naming_the_problem(tmp_path, changes, fragment):
    path = _write(tmp_path, {**_paper_dict(), **changes})
    with pytest.raises(ValueError) as info:
        load_vehicle(path)
    message = str(info.value)
    assert fragment in message, message
    assert str(path) in message  # from_yaml names the file


def test_unknown_key_is_rejected_naming_it(tmp_path):
    data = _paper_dict()
    data['mas_kg'] = data.pop('mass_kg')
    path = _write(tmp_path, data)
    with pytest.raises(ValueError, match=r"unknown VehicleConfig key\(s\) \['mas_kg'\]"):
        load_vehicle(path)


def test_non_physical_informational_fields_are_rejected():
    """validate() promises to reject every non-physical value; arm and rotor constants too."""
    for field in ('arm_length_m', 'rotor_thrust_constant', 'rotor_torque_constant'):
        for bad in (-1.0, float('nan')):
            with pytest.raises(ValueError, match=field):
                VehicleConfig(**{field: bad})


@pytest.mark.parametrize('text, fragment', [
    ('- 1\n- 2\n', 'mapping at the top level'),
    ('mass_kg: [1, 2\n', 'invalid YAML'),
])
def test_malformed_yaml_is_rejected(tmp_path, text, fragment):
    with pytest.raises(ValueError, match=fragment):
        load_vehicle(_write(tmp_path, text))


def test_empty_file_gives_the_defaults(tmp_path):
    assert load_vehicle(_write(tmp_path, '')) == VehicleConfig()


def test_full_inertia_tensor(tmp_path):
    full = [0.03, 0.001, 0.0, 0.001, 0.03, 0.0, 0.0, 0.0, 0.05]
    vehicle = load_vehicle(_write(tmp_path, {**_paper_dict(), 'inertia_kg_m2': full}))
    np.testing.assert_array_equal(vehicle.inertia_matrix, np.reshape(full, (3, 3)))


# ---------------------------------------------------------------- scaled(), replace()


def test_scaled():
    vehicle = load_vehicle('px4_1500g')
    scaled = vehicle.scaled(mass_factor=1.2, inertia_factor=0.5, drag_factor=2.0)
    assert scaled.mass_kg == pytest.approx(1.8)
    np.testing.assert_allclose(scaled.inertia_kg_m2, np.asarray(vehicle.inertia_kg_m2) * 0.5)
    np.testing.assert_allclose(scaled.drag_coefficients_n_s_m,
                               np.asarray(vehicle.drag_coefficients_n_s_m) * 2.0)
    assert scaled.thrust_max_n == vehicle.thrust_max_n
    assert isinstance(scaled.inertia_kg_m2, tuple)
    assert vehicle.scaled() == vehicle
    assert vehicle.mass_kg == 1.5  # frozen original untouched
    with pytest.raises(ValueError, match='mass_kg must be positive'):
        vehicle.scaled(mass_factor=-1.0)
    with pytest.raises(ValueError, match='cannot hold'):
        vehicle.scaled(mass_factor=10.0)


def test_replace_validates_and_keeps_the_rest():
    vehicle = load_vehicle('paper_quad')
    heavier = vehicle.replace(mass_kg=2.0)
    assert heavier.mass_kg == 2.0
    assert dataclasses.replace(heavier, mass_kg=1.0) == vehicle
    with pytest.raises(ValueError, match='mass_kg must be positive, got -2.0'):
        vehicle.replace(mass_kg=-2.0)
    with pytest.raises(ValueError, match="unknown VehicleConfig key.*'mass'"):
        vehicle.replace(mass=2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        vehicle.mass_kg = 3.0


# ---------------------------------------------------------------- ConfigBase behaviours


@dataclasses.dataclass(frozen=True)
class _Weights(ConfigBase):
    position: tuple[float, ...] = (1.0, 1.0, 1.0)
    rate: float = 1.0

    def validate(self):
        if self.rate < 0:
            raise ValueError(f'rate must be >= 0, got {self.rate}')


@dataclasses.dataclass(frozen=True)
class _Nested(ConfigBase):
    horizon_steps: int = 20
    enabled: bool = True
    weights: _Weights = _Weights()
    label: str | None = None


def test_flat_round_trip():
    for config in (load_vehicle('px4_1500g'), _Nested(weights=_Weights(rate=2.0))):
        flat = config.to_flat()
        assert all('.' not in key or isinstance(config, _Nested) for key in flat)
        assert type(config).from_flat(flat) == config
        assert type(config).from_dict(config.to_dict()) == config
    flat = _Nested().to_flat()
    assert flat == {'horizon_steps': 20, 'enabled': True, 'weights.position': [1.0, 1.0, 1.0],
                    'weights.rate': 1.0, 'label': None}


def test_nested_replace_and_coercion():
    config = _Nested()
    changed = config.replace(weights__rate=3.0, horizon_steps=10.0)
    assert changed.weights.rate == 3.0 and changed.horizon_steps == 10
    assert isinstance(changed.horizon_steps, int)
    assert config.replace(**{'weights.position': [1, 2, 3]}).weights.position == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match='rate must be >= 0'):
        config.replace(weights__rate=-1.0)
    with pytest.raises(ValueError, match=r"\['weights.rates'\]"):
        _Nested.from_flat({'weights.rates': 1.0})
    with pytest.raises(ValueError, match='horizon_steps must be an integer'):
        _Nested(horizon_steps=2.5)
    with pytest.raises(ValueError, match='enabled must be true or false'):
        _Nested(enabled='yes')
    with pytest.raises(ValueError, match='weights must be a mapping'):
        _Nested(weights=[1.0])


def test_ros_parameter_file_blocks(tmp_path):
    """``node=`` reads ``<node>: ros__parameters`` (also ``/<node>`` and ``/**``), dotted too."""
    vehicle = load_vehicle('px4_1500g')
    for key in ('vehicle', '/vehicle', '/**'):
        path = _write(tmp_path, {key: {'ros__parameters': vehicle.to_dict()},
                                 'other_node': {'ros__parameters': {'mass_kg': 99.0}}},
                      name=f'params_{len(key)}.yaml')
        assert VehicleConfig.from_yaml(path, node='vehicle') == vehicle
    nested = _Nested(horizon_steps=5, weights=_Weights(rate=4.0))
    path = _write(tmp_path, {'controller': {'ros__parameters': nested.to_flat()}},
                  name='dotted.yaml')
    assert _Nested.from_yaml(path, node='controller') == nested
    path = _write(tmp_path, {'controller': {'ros__parameters': {'nmpc': nested.to_dict()}}},
                  name='section.yaml')
    assert _Nested.from_yaml(path, node='controller', section='nmpc') == nested
    with pytest.raises(ValueError, match="no section 'mpc'"):
        _Nested.from_yaml(path, node='controller', section='mpc')
    with pytest.raises(ValueError, match='no "vehicle: ros__parameters:" block'):
        VehicleConfig.from_yaml(path, node='vehicle')
    bad = _write(tmp_path, {'vehicle': {'ros__parameters': {'mass_kg': -1.0}}}, name='bad.yaml')
    with pytest.raises(ValueError, match='mass_kg must be positive'):
        VehicleConfig.from_yaml(bad, node='vehicle')


def test_flatten_unflatten():
    nested = {'a': {'b': 1, 'c': {'d': [1, 2]}}, 'e': 'x'}
    flat = flatten(nested)
    assert flat == {'a.b': 1, 'a.c.d': [1, 2], 'e': 'x'}
    assert unflatten(flat) == nested
    assert unflatten({'a': {'b': 1}, 'a.c.d': [1, 2], 'e': 'x'}) == nested
    assert ros_parameters_block({'n': {'ros__parameters': None}}, 'n') == {}


@pytest.mark.parametrize('flat', [{'a': 2, 'a.b': 1}, {'a.b': 1, 'a': 2}],
                         ids=['scalar_first', 'dotted_first'])
def test_unflatten_conflict_is_an_error_in_either_order(flat):
    with pytest.raises(ValueError, match='conflicts'):
        unflatten(flat)


@dataclasses.dataclass(frozen=True)
class _Optional(ConfigBase):
    timeout_s: float | None = None


def test_optional_fields_written_with_pep604_unions_are_coerced():
    """``float | None`` (the style ruff asks for) is checked like ``Optional[float]``."""
    assert _Optional().timeout_s is None
    assert _Optional(timeout_s=None).timeout_s is None
    value = _Optional(timeout_s=2).timeout_s
    assert value == 2.0 and isinstance(value, float)
    with pytest.raises(ValueError, match="timeout_s must be a number, got 'soon'"):
        _Optional(timeout_s='soon')
