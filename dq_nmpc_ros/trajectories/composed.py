"""Sources built from other sources: delayed, translated, and chained one after another.

Each keeps the contract of :class:`~dq_nmpc_ros.trajectories.base.TrajectorySource` (world
ENU, SI, exact derivatives of its parts).
"""

import math

import numpy as np

from dq_nmpc_ros.algebra import as_finite_vector
from dq_nmpc_ros.trajectories.base import (
    FlatOutput, TrajectorySource, check_time, non_negative_float,
)


def _check_source(source, name='source'):
    if not isinstance(source, TrajectorySource):
        raise ValueError(f'{name} must be a TrajectorySource, got {source!r}')
    return source


class Delayed(TrajectorySource):
    """``source`` started ``delay_s`` (s) later: ``flat_output(t) = source(t - delay_s)``.

    Sources hold their start at rest before t = 0, so the delayed one holds the
    start for the first ``delay_s`` seconds.
    """

    def __init__(self, source, delay_s):
        self.source = _check_source(source)
        self.delay_s = non_negative_float('delay_s', delay_s)

    @property
    def duration_s(self):
        """The source's duration plus the delay (s)."""
        return self.source.duration_s + self.delay_s

    def flat_output(self, t):
        """The source's flat output at ``t - delay_s``."""
        return self.source.flat_output(check_time(t) - self.delay_s)


class Translated(TrajectorySource):
    """``source`` moved by ``offset_m`` (3,) m, world ENU: only the position changes."""

    def __init__(self, source, offset_m):
        self.source = _check_source(source)
        self.offset_m = as_finite_vector(offset_m, 3, 'offset_m')

    @property
    def duration_s(self):
        """The source's duration (s)."""
        return self.source.duration_s

    def flat_output(self, t):
        """The source's flat output at ``t`` with its position moved by the offset."""
        flat = self.source.flat_output(t)
        return FlatOutput(flat.position + self.offset_m, flat.velocity, flat.acceleration,
                          flat.jerk, flat.snap, flat.yaw, flat.yaw_rate, flat.yaw_acceleration)


class Chain(TrajectorySource):
    """Sources one after another: ``segments`` is a sequence of ``(source, length_s)``.

    Segment k runs on ``[T_k, T_k + length_k)`` (``T_0 = 0``, ``T_k`` the sum of the lengths
    before it) and is evaluated at its own time ``t - T_k``; the last segment continues past
    its length (its ``length_s`` may be math.inf). Before t = 0 the first segment is
    evaluated at t (so it holds its start). Continuity at the joins is the caller's: each
    segment should start where the one before it ends (e.g. a
    :class:`~dq_nmpc_ros.trajectories.transitions.Quintic` between them). ``duration_s`` is
    the last segment's start plus its source's duration. Raises ValueError for no segments,
    a non-source, or a length that is negative, NaN or infinite before the last segment.
    """

    def __init__(self, segments):
        segments = list(segments)
        if not segments:
            raise ValueError('a Chain needs at least one (source, length_s) segment')
        self.sources, self.starts_s = [], []
        start = 0.0
        for index, (source, length_s) in enumerate(segments):
            self.sources.append(_check_source(source, f'segment {index} source'))
            self.starts_s.append(start)
            length = float(length_s)
            last = index == len(segments) - 1
            if math.isnan(length) or length < 0.0 or (math.isinf(length) and not last):
                raise ValueError(f'segment {index} length_s must be finite and >= 0 (the last '
                                 f'may be inf), got {length_s!r}')
            start += length
        self._starts = np.asarray(self.starts_s)

    @property
    def duration_s(self):
        """The last segment's start plus its source's duration (s)."""
        return self.starts_s[-1] + self.sources[-1].duration_s

    def segment_index(self, t):
        """Index of the segment that is active at ``t`` (s)."""
        return max(int(np.searchsorted(self._starts, check_time(t), side='right')) - 1, 0)

    def flat_output(self, t):
        """The active segment's flat output at its own time."""
        index = self.segment_index(t)
        return self.sources[index].flat_output(t - self.starts_s[index])
