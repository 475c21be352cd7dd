"""Input validation for numeric core inputs; each check raises ValueError naming the value."""

import numpy as np

DEFAULT_UNIT_TOLERANCE = 1e-6

QUATERNION_NORM_TOLERANCE = 0.05
"""How far ``|q|`` of a measured or commanded attitude may be from 1 (then normalized).

One value for the ROS conversions, the nodes' ``quaternion_tolerance`` default and the NMPC's
own state/reference check, so nothing the nodes accept is refused by the controller. Why 0.05:
honest encoders (float32 messages, drivers normalizing in single precision) are off by ~1e-7,
so 5 % leaves a wide margin for them while an input off by more is a corrupted or
unnormalized message, not rounding.
"""


def as_finite_vector(value, size, name):
    """Return ``value`` as a float64 array of shape (size,), or raise ValueError.

    Raises if the shape is wrong or any element is NaN or infinite; the message
    names ``name`` and shows the offending value.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name} must be numeric, got {value!r}') from error
    if array.shape != (size,):
        raise ValueError(f'{name} must have shape ({size},), got shape {array.shape}: {value!r}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


def as_unit_quaternion(value, name='quaternion', tolerance=DEFAULT_UNIT_TOLERANCE):
    """Return a scalar-first unit quaternion (4,), normalized if within ``tolerance``.

    Raises ValueError if it is not finite, has the wrong shape, or its norm
    differs from 1 by more than ``tolerance``.
    """
    q = as_finite_vector(value, 4, name)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tolerance:
        raise ValueError(f'{name} must be a unit quaternion (|q| within {tolerance} of 1), '
                         f'got |q| = {norm:.6g} for {q.tolist()}')
    return q / norm


def as_unit_dual_quaternion(value, name='dual quaternion', tolerance=DEFAULT_UNIT_TOLERANCE):
    """Return a unit dual quaternion (8,), or raise ValueError.

    Unit means ``|P| = 1`` and ``P·D = 0``, each within ``tolerance``. The
    primary part is normalized and the dual part projected to be orthogonal.
    """
    q = as_finite_vector(value, 8, name)
    p, d = q[:4], q[4:]
    p_norm = float(np.linalg.norm(p))
    if abs(p_norm - 1.0) > tolerance:
        raise ValueError(f'{name} must have a unit primary part, got |P| = {p_norm:.6g} '
                         f'for {q.tolist()}')
    p = p / p_norm
    dot = float(np.dot(p, d))
    if abs(dot) > tolerance:
        raise ValueError(f'{name} must have P·D = 0, got {dot:.6g} for {q.tolist()}')
    return np.concatenate([p, d - dot * p])


def finite_vector_or_none(value, size):
    """``value`` flattened to a finite float64 array of shape (size,), or None; never raises."""
    try:
        return as_finite_vector(np.asarray(value, dtype=float).reshape(-1), size, 'value')
    except (TypeError, ValueError):
        return None
