"""The trajectory interface: flat outputs of a quadrotor as functions of time.

A :class:`TrajectorySource` maps a time ``t`` (s) to a :class:`FlatOutput`: the
world-frame (ENU) position and its first four time derivatives, plus the yaw
angle and its first two derivatives. Differential flatness
(:mod:`dq_nmpc_ros.trajectories.flatness`) turns a flat output into the full
state and input reference of the vehicle.
"""

import abc
import dataclasses
import math

import numpy as np

from dq_nmpc_ros.algebra import as_finite_vector

_VECTOR_FIELDS = ('position', 'velocity', 'acceleration', 'jerk', 'snap')
_SCALAR_FIELDS = ('yaw', 'yaw_rate', 'yaw_acceleration')


@dataclasses.dataclass(frozen=True, eq=False)
class FlatOutput:
    """Flat output of a quadrotor at one instant, world ENU, SI units.

    ``position`` (3,) m, ``velocity`` (3,) m/s, ``acceleration`` (3,) m/s²,
    ``jerk`` (3,) m/s³ and ``snap`` (3,) m/s⁴ are world-frame vectors; ``yaw``
    (rad, about world +z from world +x, not wrapped: sources keep it continuous
    in time), ``yaw_rate`` (rad/s) and ``yaw_acceleration`` (rad/s²) are
    scalars. Construction converts the vectors to float64 arrays of shape (3,)
    and raises ValueError naming a field that has the wrong shape or is not
    finite.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    yaw: float = 0.0
    yaw_rate: float = 0.0
    yaw_acceleration: float = 0.0

    def __post_init__(self):
        for name in _VECTOR_FIELDS:
            object.__setattr__(self, name, as_finite_vector(getattr(self, name), 3, name))
        for name in _SCALAR_FIELDS:
            object.__setattr__(self, name, finite_float(name, getattr(self, name)))

    @classmethod
    def stationary(cls, position, yaw=0.0):
        """Flat output at rest at ``position`` (3,) m with heading ``yaw`` (rad)."""
        zero = np.zeros(3)
        return cls(position, zero, zero, zero, zero, yaw, 0.0, 0.0)

    def derivatives(self):
        """Position and its derivatives stacked as a (5, 3) array: p, v, a, j, s."""
        return np.stack([getattr(self, name) for name in _VECTOR_FIELDS])


class TrajectorySource(abc.ABC):
    """A reference trajectory: ``flat_output(t)`` for a time ``t`` (s).

    ``t = 0`` is the trajectory's start. Sources are defined for every real
    ``t``: before the start they hold the start at rest (unless stated
    otherwise), and finite sources hold their final flat output, at rest, for
    ``t >= duration_s``. Derivatives are exact (analytic), not finite
    differences, except for :class:`~dq_nmpc_ros.trajectories.sources.Sampled`
    whose derivatives are those of its spline.
    """

    @abc.abstractmethod
    def flat_output(self, t: float) -> FlatOutput:
        """Flat output at time ``t`` (s)."""

    @property
    @abc.abstractmethod
    def duration_s(self) -> float:
        """Time (s) after which the source holds its final state; math.inf if endless."""

    def flat_outputs(self, times):
        """List of flat outputs at the times ``times`` (K,) s."""
        return [self.flat_output(float(t)) for t in np.asarray(times, dtype=float).reshape(-1)]


def finite_float(name, value):
    """Return ``value`` as a float, or raise ValueError naming ``name`` if not finite."""
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} must be a number, got {value!r}') from error
    if not math.isfinite(number):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return number


def positive_float(name, value):
    """``value`` as a float, or ValueError naming ``name`` unless it is finite and > 0."""
    value = finite_float(name, value)
    if not value > 0.0:
        raise ValueError(f'{name} must be a positive finite number, got {value!r}')
    return value


def non_negative_float(name, value):
    """``value`` as a float, or ValueError naming ``name`` unless it is finite and >= 0."""
    value = finite_float(name, value)
    if not value >= 0.0:
        raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
    return value


def check_time(t):
    """Return the time ``t`` (s) as a float, or raise ValueError if it is not finite."""
    return finite_float('time t', t)
