"""Tracking metrics of a flight, as the paper's Table 3 defines them.

- position RMSE (m): ``sqrt(mean |p_d - p|²)``;
- orientation RMSE (rad): ``sqrt(mean θ²)`` with ``θ = |ln(r_d* ⊗ r)|`` the
  rotation angle (short way) between reference and vehicle;
- rate of change of the inputs: the sum over control steps of
  ``|Δf|`` (N) and of ``|Δω_cmd|`` (rad/s), the total variation of the thrust and
  body-rate commands over the run (the paper's ``‖Δu_f‖, ‖Δu_ω‖``; we read its
  numbers as sums, and say so wherever they are printed).
"""

import numpy as np

from dq_nmpc_ros.algebra.quaternion import rotation_between


def orientation_errors(reference_rotations, rotations):
    """Rotation angles (K,) rad between reference and actual attitudes, (K, 4) each."""
    return np.array([np.linalg.norm(rotation_between(rd, r))
                     for rd, r in zip(reference_rotations, rotations)])


def position_errors(reference_positions, positions):
    """Euclidean position errors (K,) m."""
    return np.linalg.norm(np.asarray(positions) - np.asarray(reference_positions), axis=1)


def rmse(values):
    """Root mean square of ``values`` (nan for an empty array)."""
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values ** 2))) if values.size else float('nan')


def total_variation(commands):
    """Sum of the norms of step-to-step changes of a command sequence (K, n) or (K,)."""
    commands = np.asarray(commands, dtype=float)
    if commands.ndim == 1:
        commands = commands[:, None]
    if len(commands) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(commands, axis=0), axis=1)))


def percentiles(values, qs=(50, 90, 99)):
    """Dict ``{'p50': ..., 'p90': ..., 'p99': ..., 'max': ...}`` of ``values`` (ms)."""
    values = np.asarray(values, dtype=float)
    if not values.size:
        return {f'p{q}': float('nan') for q in qs} | {'max': float('nan')}
    out = {f'p{q}': float(np.percentile(values, q)) for q in qs}
    out['max'] = float(np.max(values))
    return out
