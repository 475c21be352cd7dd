"""OCP formulations chosen by name (:func:`make_ocp`), and stage-reference helpers.

Both formulations (:mod:`~.dq_ocp`, :mod:`~.baseline_ocp`) implement
:class:`~.ocp_definition.OcpDefinition` and read the same (K, 17) stage references built here;
converting the reference to each formulation's variables happens inside the compiled functions.
"""

import numpy as np

from dq_nmpc_ros.controllers.baseline_ocp import BaselineOcp
from dq_nmpc_ros.controllers.dq_ocp import DqOcp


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


def window_references(samples, times):
    """(K, 17) stage references of a ReferenceSamples window at ``times`` (K,) s.

    The same numbers as ``references_from_samples(samples.interpolate(times))``
    (:meth:`ReferenceSamples.blend` interpolates for both; held past the window's ends),
    without building a validated ReferenceSamples on every control step.
    """
    lerp, rotation, thrust = samples.blend(np.asarray(times, dtype=float))
    return pack_reference(lerp(samples.position), lerp(samples.velocity), rotation,
                          lerp(samples.body_rates), thrust, lerp(samples.torque_n_m))


def hover_reference(position, yaw_rotation=(1.0, 0.0, 0.0, 0.0), mass_kg=1.0, gravity=9.81,
                    count=1):
    """(count, 17) references that hold ``position`` at rest with the given rotation."""
    return np.tile(pack_reference(np.asarray(position, dtype=float), np.zeros(3),
                                  np.asarray(yaw_rotation, dtype=float), np.zeros(3),
                                  [mass_kg * gravity], np.zeros(3)), (count, 1))


def make_ocp(config, vehicle, controller_type=None):
    """Return the OCP definition named by ``controller_type`` (default: config's)."""
    name = controller_type or config.controller_type
    classes = {'dq': DqOcp, 'baseline': BaselineOcp}
    if name not in classes:
        raise ValueError(f'unknown controller type {name!r}; choose from {sorted(classes)}')
    return classes[name](config, vehicle)
