"""What one controller step is computed from, as pure functions (no rclpy).

The controller node and the offline bag replay (:mod:`dq_nmpc_ros.tools.replay`) build a
step's inputs the same way:

- :func:`warm_up`: the solve at hover that the node runs once after building the solver
  (then :meth:`~dq_nmpc_ros.controllers.nmpc.NmpcController.reset`), so the first real
  step does not pay for lazy set-up; a replay runs it too, so that its solver starts from
  the node's state;
- :func:`hold_references`: the hold at a state's position and yaw, level and at rest (until
  the first reference window, after the idle stream, with the flight manager lost);
- :func:`stage_references`: the (N+1, 17) stage references of a step from the reference in
  force: a hold's rows as they are, a window or goal sampled at the odometry stamp plus the
  stage times.
"""

import numpy as np

from dq_nmpc_ros.algebra import quat_from_axis_angle, yaw_of
from dq_nmpc_ros.controllers.ocp import hover_reference

#: The warm-up's state: 1 m above the origin, level, at rest (Newton-Euler, 13).
WARM_UP_STATE = np.concatenate([[0.0, 0.0, 1.0], np.zeros(3), [1.0, 0.0, 0.0, 0.0],
                                np.zeros(3)])


def warm_up(controller, vehicle):
    """One solve of ``controller`` (NmpcController) at hover, then its reset.

    ``vehicle``: the VehicleConfig it was built for (mass kg, gravity m/s²).
    """
    refs = hover_reference(WARM_UP_STATE[0:3], mass_kg=vehicle.mass_kg,
                           gravity=vehicle.gravity_m_s2, count=controller.N + 1)
    controller.step(WARM_UP_STATE, refs, 0.0)
    controller.reset()


def hold_references(state, vehicle, count):
    """(count, 17) references holding ``state``'s position and yaw, level and at rest.

    ``state`` (13,): Newton-Euler ``(p, v, r, ω)``, world ENU / body FLU, quaternion
    scalar first; ``vehicle``: VehicleConfig (hover thrust m g).
    """
    state = np.asarray(state, dtype=float)
    yaw = yaw_of(state[6:10])
    return hover_reference(state[0:3], quat_from_axis_angle([0.0, 0.0, 1.0], yaw),
                           vehicle.mass_kg, vehicle.gravity_m_s2, count=count)


def stage_references(kind, reference, stamp_s, stage_times_s):
    """The (N+1, 17) stage references of a step at odometry stamp ``stamp_s`` (s).

    ``kind``: ``'hold'`` (``reference`` is the (N+1, 17) rows, returned as they are) or
    ``'trajectory'`` / ``'goal'`` (``reference`` a ReferenceWindow, sampled at ``stamp_s +
    stage_times_s``); ValueError for another kind.
    """
    if kind == 'hold':
        return reference
    if kind in ('trajectory', 'goal'):
        return reference.at(stamp_s + stage_times_s)
    raise ValueError(f'no stage references for a reference of kind {kind!r}')
