"""Collective thrust in newtons <-> PX4's normalized thrust in [0, 1].

PX4 does not map newtons to normalized thrust in rate mode, so the bridge does
(and the PX4-like simulator maps back). Two models:

- ``linear``: a line through the origin and the hover point, ``T_norm(m g) =
  hover_thrust_normalized``, i.e. ``T_norm = hover_thrust_normalized · f / (m g)``
  (right for a PX4 with a calibrated ``THR_MDL_FAC``, where T_norm ≈ T / T_max);
- ``polynomial``: ``f = p(T_norm)``, a polynomial of ``polynomial_degree``
  fitted with ``numpy.polyfit`` to a thrust-stand table (a YAML file with
  ``table: [[normalized, newtons], ...]``), required to be strictly increasing
  on ``[min_normalized, max_normalized]``; newtons -> normalized inverts it by
  bracketed root finding.

Forward results are clamped to ``[min_normalized, max_normalized]``; clamps are
counted (``ThrustMap.clamp_low_count`` / ``clamp_high_count``) for the caller
to log.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from dq_nmpc_ros.common.config_io import ConfigBase, read_yaml, require, require_finite
from dq_nmpc_ros.common.paths import config_dir

MODELS = ('linear', 'polynomial')
# Samples used to check that a fitted polynomial increases over the range.
_MONOTONIC_SAMPLES = 1001


@dataclasses.dataclass(frozen=True)
class ThrustMapConfig(ConfigBase):
    """Settings of the newtons <-> normalized thrust map (see the module docstring)."""

    #: ``linear`` (through the hover point) or ``polynomial`` (thrust-stand fit).
    model: str = 'linear'
    #: Normalized thrust that holds the vehicle's weight m·g (linear model), in (0, 1].
    hover_thrust_normalized: float = 0.5
    #: Thrust-stand YAML file (polynomial model): ``table: [[normalized, newtons], ...]``.
    #: Relative paths are tried against the working directory, then the config folder.
    table_file: str = ''
    #: Degree of the fitted polynomial newtons = p(normalized).
    polynomial_degree: int = 2
    #: Clamp bounds of the normalized output, 0 <= min < max <= 1.
    min_normalized: float = 0.0
    max_normalized: float = 1.0

    def validate(self):
        """Raise ValueError for an unknown model or out-of-range number, naming it."""
        require(self.model in MODELS, f'thrust_map.model must be one of {MODELS}, '
                f'got {self.model!r}')
        require_finite('thrust_map.hover_thrust_normalized', self.hover_thrust_normalized)
        require(0.0 < self.hover_thrust_normalized <= 1.0,
                f'thrust_map.hover_thrust_normalized must be in (0, 1], got '
                f'{self.hover_thrust_normalized}')
        require_finite('thrust_map.min_normalized', self.min_normalized, self.max_normalized)
        require(0.0 <= self.min_normalized < self.max_normalized <= 1.0,
                f'need 0 <= thrust_map.min_normalized < max_normalized <= 1, got '
                f'[{self.min_normalized}, {self.max_normalized}]')
        require(1 <= self.polynomial_degree <= 5,
                f'thrust_map.polynomial_degree must be in [1, 5], got {self.polynomial_degree}')
        require(self.model != 'polynomial' or self.table_file,
                'thrust_map.table_file is required by the polynomial model, got \'\'')


def resolve_table_path(name):
    """Path of a thrust-stand file: as given if it exists, else under the config folder."""
    path = Path(name)
    if path.is_file() or path.is_absolute():
        return path
    candidate = config_dir() / name
    return candidate if candidate.is_file() else path


def load_thrust_table(path):
    """Read ``table: [[normalized, newtons], ...]`` from YAML -> (n (k,), f (k,)) arrays.

    Raises ValueError for a missing file, a malformed table, values outside
    [0, 1] (normalized) or negative thrust, or fewer than 3 rows.
    """
    data = read_yaml(path)
    table = data.get('table')
    try:
        array = np.asarray(table, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{path}: table must be a list of [normalized, newtons], '
                         f'got {table!r}') from error
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 3:
        raise ValueError(f'{path}: table needs at least 3 rows of [normalized, newtons], '
                         f'got {table!r}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{path}: table must be finite, got {array.tolist()}')
    normalized, newtons = array[:, 0], array[:, 1]
    if np.any(normalized < 0.0) or np.any(normalized > 1.0):
        raise ValueError(f'{path}: normalized thrust must be in [0, 1], got {normalized.tolist()}')
    if np.any(newtons < 0.0):
        raise ValueError(f'{path}: thrust must be >= 0 N, got {newtons.tolist()}')
    return normalized, newtons


class ThrustMap:
    """Newtons <-> normalized thrust for one vehicle.

    ``ThrustMap(config, mass_kg, gravity_m_s2)``; the hover thrust m·g (N) sets
    the linear model's slope. ``table`` optionally gives the polynomial model's
    (normalized (k,), newtons (k,)) directly instead of ``config.table_file``.
    """

    def __init__(self, config=None, mass_kg=1.0, gravity_m_s2=9.81, table=None):
        self.config = config if config is not None else ThrustMapConfig()
        require_finite('mass_kg', mass_kg, gravity_m_s2)
        if mass_kg <= 0.0 or gravity_m_s2 <= 0.0:
            raise ValueError(f'mass_kg and gravity_m_s2 must be positive, got '
                             f'{mass_kg}, {gravity_m_s2}')
        self.hover_thrust_n = float(mass_kg) * float(gravity_m_s2)
        self.clamp_low_count = 0
        self.clamp_high_count = 0
        self.coefficients = None
        if self.config.model == 'polynomial':
            if table is None:
                table = load_thrust_table(resolve_table_path(self.config.table_file))
            self.coefficients = fit_polynomial(table[0], table[1],
                                               self.config.polynomial_degree,
                                               self.config.min_normalized,
                                               self.config.max_normalized)

    @property
    def clamp_count(self):
        """Total number of clamped forward conversions."""
        return self.clamp_low_count + self.clamp_high_count

    def to_newtons(self, normalized):
        """Normalized thrust (scalar, clamped to [min, max] first) -> thrust (N)."""
        n = float(normalized)
        if not math.isfinite(n):
            raise ValueError(f'normalized thrust must be finite, got {normalized!r}')
        n = min(max(n, self.config.min_normalized), self.config.max_normalized)
        if self.coefficients is None:
            return n * self.hover_thrust_n / self.config.hover_thrust_normalized
        return float(np.polyval(self.coefficients, n))

    def to_normalized(self, thrust_n):
        """Thrust (N, scalar) -> normalized thrust in [min, max]; clamps are counted."""
        f = float(thrust_n)
        if not math.isfinite(f):
            raise ValueError(f'thrust_n must be finite, got {thrust_n!r}')
        low, high = self.config.min_normalized, self.config.max_normalized
        if f < self.to_newtons(low):
            self.clamp_low_count += 1
            return low
        if f > self.to_newtons(high):
            self.clamp_high_count += 1
            return high
        if self.coefficients is None:
            return f * self.config.hover_thrust_normalized / self.hover_thrust_n
        return float(brentq(lambda n: np.polyval(self.coefficients, n) - f, low, high,
                            xtol=1e-12))

    @property
    def range_n(self):
        """Thrust (N) at min and at max normalized thrust, (low, high)."""
        return self.to_newtons(self.config.min_normalized), \
            self.to_newtons(self.config.max_normalized)


def fit_polynomial(normalized, newtons, degree, low=0.0, high=1.0):
    """Fit ``newtons = p(normalized)`` (numpy.polyfit), highest power first.

    Raises ValueError unless ``p`` is strictly increasing on [low, high]
    (checked on a dense grid), since the map must be invertible.
    """
    normalized = np.asarray(normalized, dtype=float)
    newtons = np.asarray(newtons, dtype=float)
    if normalized.size <= degree:
        raise ValueError(f'polynomial of degree {degree} needs more than {degree} table rows, '
                         f'got {normalized.size}')
    coefficients = np.polyfit(normalized, newtons, degree)
    grid = np.linspace(low, high, _MONOTONIC_SAMPLES)
    steps = np.diff(np.polyval(coefficients, grid))
    if np.any(steps <= 0.0):
        bad = float(grid[int(np.argmax(steps <= 0.0))])
        raise ValueError(f'thrust-stand fit is not increasing on [{low}, {high}] '
                         f'(near normalized {bad:.3f}); coefficients {coefficients.tolist()}')
    return coefficients
