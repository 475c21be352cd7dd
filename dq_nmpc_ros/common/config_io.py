"""One validated configuration type per concern, shared by YAML, ROS parameters and Python.

Each concern (vehicle, controller, sim, bridge, reference) defines a frozen
dataclass deriving from :class:`ConfigBase`. Its fields carry units in their
names or docstrings, and its ``validate()`` raises ``ValueError`` naming the bad
field and value. The same type is built from

- a plain YAML file (``Cls.from_yaml(path)``),
- a ROS 2 parameter file (``Cls.from_yaml(path, node='controller')`` reads
  ``controller: ros__parameters: ...`` or ``/**: ros__parameters: ...``),
- a flat dict of dotted ROS parameter names (``Cls.from_flat(...)``),
- Python keyword arguments (``Cls(...)`` or ``Cls.from_dict(...)``).

Unknown keys are errors, so a typo in a YAML file never passes silently.
"""

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path

import yaml


@functools.cache
def _field_types(cls):
    """The resolved field annotations of a config class (once per class: they never change)."""
    return typing.get_type_hints(cls)


def _is_config(tp):
    return isinstance(tp, type) and issubclass(tp, ConfigBase)


def _coerce(value, tp, name):
    """Convert a YAML/ROS value to the annotated type ``tp`` (tuples from lists)."""
    origin = typing.get_origin(tp)
    if _is_config(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ValueError(f'{name} must be a mapping, got {value!r}')
        return tp.from_dict(value, prefix=f'{name}.')
    if origin is tuple:
        if isinstance(value, str) or not hasattr(value, '__iter__'):
            raise ValueError(f'{name} must be a list, got {value!r}')
        args = typing.get_args(tp)
        item_type = args[0] if args else float
        return tuple(_coerce(v, item_type, f'{name}[{i}]') for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], name)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name} must be a number, got {value!r}')
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ValueError(f'{name} must be an integer, got {value!r}')
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f'{name} must be true or false, got {value!r}')
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f'{name} must be a string, got {value!r}')
        return value
    return value


class ConfigBase:
    """Mixin for frozen dataclass configurations: loading, flattening, validation."""

    def __post_init__(self):
        for field in dataclasses.fields(self):
            tp = _field_types(type(self))[field.name]
            value = getattr(self, field.name)
            object.__setattr__(self, field.name, _coerce(value, tp, field.name))
        self.validate()

    def validate(self):
        """Raise ValueError if a field is out of range; subclasses extend this."""

    @classmethod
    def from_dict(cls, data, prefix=''):
        """Build from a nested mapping; unknown keys raise ValueError."""
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ValueError(f'{cls.__name__} expects a mapping, got {data!r}')
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f'unknown {cls.__name__} key(s) {[prefix + k for k in unknown]}; '
                             f'known keys: {sorted(names)}')
        try:
            return cls(**data)
        except TypeError as error:
            raise ValueError(f'{cls.__name__}: {error}') from error

    @classmethod
    def from_flat(cls, flat):
        """Build from dotted names (``{'weights.position': [...]}``), as ROS parameters are."""
        return cls.from_dict(unflatten(flat))

    @classmethod
    def from_yaml(cls, path, node=None, section=None):
        """Load from a YAML file.

        ``node``: read a ROS 2 parameter file's ``<node>: ros__parameters`` (or
        ``/**``) block. ``section``: then take this key of it (for files that
        hold several concerns). Raises ValueError on a missing file or block.
        """
        data = read_yaml(path)
        if node is not None:
            data = ros_parameters_block(data, node, path)
        if section is not None:
            if section not in data:
                raise ValueError(f'{path}: no section {section!r} (found {sorted(data)})')
            data = data[section]
        try:
            return cls.from_dict(data)
        except ValueError as error:
            raise ValueError(f'{path}: {error}') from error

    def to_dict(self):
        """Nested plain-data dict (lists for tuples), the inverse of ``from_dict``."""
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, ConfigBase):
                value = value.to_dict()
            elif isinstance(value, tuple):
                value = [v.to_dict() if isinstance(v, ConfigBase) else v for v in value]
            out[field.name] = value
        return out

    def to_flat(self):
        """Dotted-name dict, as ROS parameters are declared."""
        return flatten(self.to_dict())

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied (nested via dotted names)."""
        flat = self.to_flat()
        for key, value in changes.items():
            flat[key.replace('__', '.')] = value
        return type(self).from_flat(flat)


def read_yaml(path):
    """Read a YAML mapping from ``path``; raise ValueError if missing or not a mapping."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f'configuration file not found: {path}')
    with path.open() as handle:
        try:
            data = yaml.safe_load(handle)
        except yaml.YAMLError as error:
            raise ValueError(f'{path}: invalid YAML: {error}') from error
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping at the top level, got {type(data).__name__}')
    return data


def ros_parameters_block(data, node, path='<yaml>'):
    """Return the ``ros__parameters`` mapping for ``node`` (or ``/**``), nested."""
    for key in (node, '/' + node, '/**'):
        block = data.get(key)
        if isinstance(block, dict) and 'ros__parameters' in block:
            return unflatten(block['ros__parameters'] or {})
    raise ValueError(f'{path}: no "{node}: ros__parameters:" block (found {sorted(data)})')


def flatten(data, prefix=''):
    """Nested dict -> dotted-name dict."""
    flat = {}
    for key, value in data.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def unflatten(flat):
    """Dotted-name dict (or already nested dict) -> nested dict."""
    nested = {}
    for key, value in flat.items():
        if isinstance(value, dict):
            value = unflatten(value)
        parts = str(key).split('.')
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f'parameter {key!r} conflicts with a value at {part!r}')
        existing = node.get(parts[-1])
        if isinstance(value, dict) and isinstance(existing, dict):
            existing.update(value)
        elif isinstance(existing, dict) or (parts[-1] in node and isinstance(value, dict)):
            raise ValueError(f'parameter {key!r} conflicts with nested parameters under it')
        else:
            node[parts[-1]] = value
    return nested


def require(condition, message):
    """Raise ValueError(message) unless ``condition``; for ``validate()`` bodies."""
    if not condition:
        raise ValueError(message)


def require_finite(name, *values):
    """Raise ValueError unless every value is a finite number."""
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f'{name} must be finite, got {value!r}')


def require_in_ranges(config, ranges):
    """Raise ValueError unless each field is a finite number in its closed range.

    ``ranges``: ``(name, low, high)`` triples of ``config``'s fields; the message names the
    field, the range and the value.
    """
    for name, low, high in ranges:
        value = getattr(config, name)
        require_finite(name, value)
        require(low <= value <= high, f'{name} must be in [{low}, {high}], got {value}')
