"""OCP formulations chosen by name (:func:`make_ocp`), and stage-reference helpers.

Both formulations (:mod:`~.dq_ocp`, :mod:`~.baseline_ocp`) implement
:class:`~.ocp_definition.OcpDefinition` and read the same (K, 17) stage references built here;
converting the reference to each formulation's variables happens inside the compiled functions.
"""

import numpy as np

from dq_nmpc_ros.algebra.quaternion import quat_exp, quat_multiply, rotation_between
from dq_nmpc_ros.controllers.baseline_ocp import BaselineOcp
from dq_nmpc_ros.controllers.dq_ocp import DqOcp
from dq_nmpc_ros.mission.arena import Arena


def pack_reference(position, velocity, rotation, body_rates, thrust_n, torque_n_m):
    """Stack stage references into the (K, 17) layout, from arrays with K rows.

    ``position``, ``velocity`` (K, 3) world; ``rotation`` (K, 4) body to world,
    scalar-first; ``body_rates`` (K, 3) body; ``thrust_n`` (K,); ``torque_n_m`` (K, 3).
    """
    return np.hstack([np.atleast_2d(position), np.atleast_2d(velocity), np.atleast_2d(rotation),
                      np.atleast_2d(body_rates), np.reshape(thrust_n, (-1, 1)),
                      np.atleast_2d(torque_n_m)])


def references_from_samples(samples):
    """(K, 17) stage references from a :class:`~dq_nmpc_ros.trajectories.ReferenceSamples`."""
    return pack_reference(samples.position, samples.velocity, samples.rotation,
                          samples.body_rates, samples.thrust_n, samples.torque_n_m)


class ReferenceWindow:
    """A ReferenceSamples window packed once into (M, 17) rows, for the control step.

    :meth:`at` gives the numbers of ``references_from_samples(samples.interpolate(times))``
    (:meth:`ReferenceSamples.blend` interpolates for both; held past the window's ends)
    without building a validated ReferenceSamples: every column in one pass, then the
    slerped attitude put in (the slerp's per-segment part computed once per window).
    """

    def __init__(self, samples):
        self.samples = samples
        self._packed = references_from_samples(samples)

    def at(self, times):
        """(K, 17) stage references at ``times`` (K,) s (finite; held past the ends)."""
        lerp, rotation = self.samples.blend(np.asarray(times, dtype=float))
        refs = lerp(self._packed)
        refs[:, 6:10] = rotation
        return refs


def hover_reference(position, yaw_rotation=(1.0, 0.0, 0.0, 0.0), mass_kg=1.0, gravity=9.81,
                    count=1):
    """(count, 17) references that hold ``position`` at rest with the given rotation."""
    return np.tile(pack_reference(np.asarray(position, dtype=float), np.zeros(3),
                                  np.asarray(yaw_rotation, dtype=float), np.zeros(3),
                                  [mass_kg * gravity], np.zeros(3)), (count, 1))


def interpolated_states(x_ne, reference, duration_s, count):
    """(count, 13) states from ``x_ne`` to ``reference``'s pose along a constant-twist path.

    An initial guess for a full SQP from a large error, better than holding ``x_ne``:
    node k at fraction ``s = k / (count - 1)`` has the position ``p0 + s (p_ref - p0)``
    and the attitude ``r0 ⊗ exp(s φ)`` with ``φ = log(r0* ⊗ r_ref)`` (the short way),
    moving at the constant velocity ``(p_ref - p0) / duration_s`` (world) and body rate
    ``φ / duration_s``. The first node is ``x_ne`` itself and the last has the
    reference's velocity and body rates.

    ``x_ne`` (13,) ``(p, v, r, ω)`` world position m and velocity m/s, body-to-world
    quaternion (scalar first), body rates rad/s; ``reference`` (17,) a stage reference
    (:func:`pack_reference` layout); ``duration_s`` > 0 the time the path takes (s);
    ``count`` >= 2. Raises ValueError otherwise.
    """
    x_ne = np.asarray(x_ne, dtype=float).reshape(-1)
    reference = np.asarray(reference, dtype=float).reshape(-1)
    if x_ne.shape != (13,) or reference.shape != (17,):
        raise ValueError(f'x_ne must have 13 entries and reference 17, got {x_ne.shape}, '
                         f'{reference.shape}')
    if not (duration_s > 0.0 and int(count) >= 2):
        raise ValueError(f'duration_s must be positive and count >= 2, got {duration_s}, '
                         f'{count}')
    p0, r0 = x_ne[0:3], x_ne[6:10]
    p_ref, r_ref = reference[0:3], reference[6:10]
    phi = np.asarray(rotation_between(r0, r_ref), dtype=float)
    states = np.empty((int(count), 13))
    for k, s in enumerate(np.linspace(0.0, 1.0, int(count))):
        states[k, 0:3] = p0 + s * (p_ref - p0)
        states[k, 3:6] = (p_ref - p0) / duration_s
        states[k, 6:10] = quat_multiply(r0, quat_exp(s * phi))
        states[k, 10:13] = phi / duration_s
    states[0] = x_ne
    states[-1, 3:6], states[-1, 10:13] = reference[3:6], reference[10:13]
    return states


def make_ocp(config, vehicle, controller_type=None, arena=None):
    """Return the OCP definition named by ``controller_type`` (default: config's).

    ``arena``: an :class:`~dq_nmpc_ros.mission.arena.Arena` (soft position constraints on
    nodes 1..N) or None (none). ValueError for an unknown type or an arena of another type.
    """
    name = controller_type or config.controller_type
    classes = {'dq': DqOcp, 'baseline': BaselineOcp}
    if name not in classes:
        raise ValueError(f'unknown controller type {name!r}; choose from {sorted(classes)}')
    if arena is not None and not isinstance(arena, Arena):
        raise ValueError(f'arena must be an Arena or None, got {arena!r}')
    return classes[name](config, vehicle, arena)
