"""A box-shaped flight arena (world ENU, m): the walls, the ceiling, the floor and a margin.

The floor (``min[2]``) is where the vehicle takes off and lands, so it is not a wall: the
margin keeps the vehicle ``margin_m`` away from the four walls and the ceiling, and an
airborne mission step also ``margin_m`` above the floor. See docs/flight.md ("Arena").

YAML (``load_arena``)::

    min: [-5.5, -2.25, 0.0]   # m, world ENU: x, y of two walls; z of the floor
    max: [5.5, 2.25, 3.65]    # m: x, y of the other walls; z of the ceiling
    margin_m: 0.5
"""

import dataclasses
import math

import numpy as np

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.common.paths import shipped_file

AXES = 'xyz'


@dataclasses.dataclass(frozen=True)
class Arena(ConfigBase):
    """The arena's box ``min`` (3,) to ``max`` (3,) m, world ENU, and ``margin_m`` (m, >= 0).

    Raises ValueError (naming the field) for a missing, non-finite or inverted bound, or a
    margin that leaves no room between opposite walls or between the floor and the ceiling.
    """

    min: tuple[float, ...]
    max: tuple[float, ...]
    margin_m: float = 0.0

    def validate(self):
        """Raise ValueError for a bad value, naming it."""
        for name in ('min', 'max'):
            values = getattr(self, name)
            require(len(values) == 3, f'arena {name} needs 3 numbers [x, y, z] (m), got '
                                      f'{list(values)}')
            require_finite(f'arena {name}', *values)
        require_finite('arena margin_m', self.margin_m)
        require(self.margin_m >= 0.0, f'arena margin_m must be >= 0, got {self.margin_m}')
        for axis, low, high in zip(AXES, self.min, self.max):
            require(high - low > 2.0 * self.margin_m,
                    f'arena max {axis} ({high}) must exceed min {axis} ({low}) by more than '
                    f'twice margin_m ({self.margin_m})')

    @property
    def floor_z_m(self):
        """Height of the floor (m, world z)."""
        return float(self.min[2])

    def flight_box(self):
        """``(low (3,), high (3,))`` m: where an airborne vehicle may be (the margin inside)."""
        margin = self.margin_m
        return np.asarray(self.min) + margin, np.asarray(self.max) - margin

    def constraint_bounds(self):
        """``(low (3,), high (3,))`` m for the OCPs' position constraints.

        The walls and the ceiling less the margin; no lower bound on z (-inf): the floor is
        where a landing ends, and the prediction's model knows no floor.
        """
        low, high = self.flight_box()
        low[2] = -math.inf
        return low, high

    def wall_distance_m(self, positions):
        """Smallest distance (m) to the walls and the ceiling, positive inside.

        ``positions`` (3,) or (K, 3) m, world ENU -> a float or (K,). The floor does not
        count (the vehicle rests on it).
        """
        p = np.asarray(positions, dtype=float)
        low, high = np.asarray(self.min), np.asarray(self.max)
        distances = np.concatenate([p[..., 0:2] - low[0:2], high - p], axis=-1)
        return distances.min(axis=-1)

    def nearest_inside(self, position):
        """The point of the flight box nearest to ``position`` (3,) m -> (3,) m."""
        low, high = self.flight_box()
        return np.minimum(np.maximum(np.asarray(position, dtype=float), low), high)

    def first_violation(self, positions, airborne=True):
        """The first of ``positions`` (K, 3) m outside the allowed box, or None.

        ``airborne``: the flight box (the margin from the floor too); False: the walls and
        the ceiling less the margin only (takeoff and landing). Returns ``(index, message)``
        with the axis, the value and the bound, e.g. ``'x = 5.30 m > 5.00 m (max 5.5 m -
        margin 0.5 m)'``.
        """
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        low, high = self.flight_box() if airborne else self.constraint_bounds()
        below, above = p < low, p > high
        bad = np.flatnonzero((below | above).any(axis=1))
        if bad.size == 0:
            return None
        index = int(bad[0])
        axis = int(np.flatnonzero(below[index] | above[index])[0])
        name, value = AXES[axis], p[index, axis]
        if above[index, axis]:
            text = (f'{name} = {value:.2f} m > {high[axis]:.2f} m (max {self.max[axis]:g} m - '
                    f'margin {self.margin_m:g} m)')
        else:
            text = (f'{name} = {value:.2f} m < {low[axis]:.2f} m (min {self.min[axis]:g} m + '
                    f'margin {self.margin_m:g} m)')
        return index, text


def load_arena(name_or_path):
    """The :class:`Arena` of a YAML file, or of a shipped one by name (``'paper'``).

    Raises ValueError naming the file and the field, or listing the shipped arenas.
    """
    path = shipped_file(name_or_path, 'arenas', 'arena')
    return Arena.from_yaml(path)
