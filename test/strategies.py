"""Hypothesis strategies shared by the property tests (unit quaternions, axes)."""

import numpy as np
from hypothesis import strategies as st

unit_interval = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


def normalized(values):
    """``values`` as a float array scaled to unit norm."""
    array = np.asarray(values, dtype=float)
    return array / np.linalg.norm(array)


#: Unit quaternions (4,): a 4-vector with norm bounded away from 0, normalized.
unit_quaternions = st.tuples(*[unit_interval] * 4).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(normalized)
#: Unit axes (3,).
unit_axes = st.tuples(*[unit_interval] * 3).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(normalized)
