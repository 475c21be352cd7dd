"""Full Newton-Euler state from a motion-capture pose stream (no velocities measured).

Velocity (world ENU, m/s) and body rates (body FLU, rad/s) come from finite differences,
smoothed by a first-order low-pass of cutoff ``cutoff_hz``:
``v_k = v_{k-1} + α ((p_k - p_{k-1}) / dt - v_{k-1})``, ``α = 1 - exp(-2π f_c dt)``, and the
same for ``ω = log(r_{k-1}* ⊗ r_k) / dt``; both are zero at the first pose.
"""

import math

import numpy as np

from dq_nmpc_ros.algebra import as_finite_vector, as_unit_quaternion, rotation_between


class MocapStateEstimator:
    """Filter of one pose stream; :meth:`update` per pose, in increasing stamp order.

    ``cutoff_hz`` (> 0) may be changed between updates (live retuning).
    """

    def __init__(self, cutoff_hz):
        self.cutoff_hz = cutoff_hz
        self.reset()

    def reset(self):
        """Forget the stream: the next pose starts at zero velocity and rates."""
        self._last = None  # (stamp_s, position, rotation, velocity, rates)

    def update(self, stamp_s, position, rotation):
        """Pose at ``stamp_s`` (s) -> Newton-Euler state (13,) ``(p, v_world, r, ω_body)``.

        ``position`` (3,) m world ENU; ``rotation`` (4,) unit, scalar-first, body -> world (its
        sign is aligned with the previous pose's). Raises ValueError for a non-finite input, a
        non-unit rotation or a stamp not after the previous one (nothing is updated then).
        """
        position = as_finite_vector(position, 3, 'position')
        rotation = as_unit_quaternion(rotation, 'rotation')
        velocity, rates = np.zeros(3), np.zeros(3)
        if self._last is not None:
            t0, p0, r0, v0, w0 = self._last
            dt = float(stamp_s) - t0
            if not dt > 0.0:
                raise ValueError(f'stamp_s must increase, got {stamp_s!r} after {t0!r}')
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            if np.dot(r0, rotation) < 0.0:
                rotation = -rotation
            raw_v = (position - p0) / dt
            raw_w = rotation_between(r0, rotation) / dt
            velocity = v0 + alpha * (raw_v - v0)
            rates = w0 + alpha * (raw_w - w0)
        self._last = (float(stamp_s), position, rotation, velocity, rates)
        return np.concatenate([position, velocity, rotation, rates])
