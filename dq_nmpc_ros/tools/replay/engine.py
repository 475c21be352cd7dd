"""The controller's core run over a :class:`~.schedule.Schedule`, offline and deterministic.

:class:`ReplayController` builds the NMPC of a ControllerNodeConfig as the node does
(:class:`~dq_nmpc_ros.controllers.nmpc.NmpcController`, the node's warm-up solve and reset:
:func:`~dq_nmpc_ros.ros.step_inputs.warm_up`) and runs each step as the node's control step
does: idle steps are the idle stream (thrust at the OCP's lower bound, zero body rates, no
solve; the controller reset, as the node resets it when idling), the others
``NmpcController.step(state, stage references, stamp, predict=False)`` after a reset when the
step's warm start was reset, with the estimate frozen when the step says so (when this
build's ``NmpcController.step`` takes ``estimate_disturbance``; otherwise
:attr:`ReplayController.cannot_freeze` counts the steps).
"""

import dataclasses
import inspect
import math
import time

import numpy as np

from dq_nmpc_ros.controllers.nmpc import NmpcController
from dq_nmpc_ros.ros.step_inputs import stage_references, warm_up

STATUS_IDLE = 'idle'


@dataclasses.dataclass
class Command:
    """One replayed command.

    ``stamp_s``/``stamp_ns`` (its odometry's), ``thrust_n`` (N), ``body_rates_rad_s`` (3,)
    FLU, ``status``, ``solve_ms`` (the NMPC step's own time; nan idle), ``safe``, ``kind``
    (the reference's), ``reference`` (17,) the stage-0 reference (nan idle),
    ``disturbance_force_n`` (3,) world, ``control`` the NMPC's ControlCommand (None idle).
    """

    stamp_s: float
    stamp_ns: int
    thrust_n: float
    body_rates_rad_s: np.ndarray
    status: str
    solve_ms: float
    safe: bool
    kind: str
    reference: np.ndarray
    disturbance_force_n: np.ndarray
    control: object = None


class ReplayController:
    """The NMPC of ``node_config`` (ControllerNodeConfig) for ``vehicle`` (VehicleConfig)."""

    def __init__(self, node_config, vehicle):
        self.config, self.vehicle = node_config, vehicle
        self.controller = NmpcController(node_config.nmpc, vehicle)
        warm_up(self.controller, vehicle)
        self._freezes = 'estimate_disturbance' in inspect.signature(
            self.controller.step).parameters
        self.cannot_freeze = 0

    def run(self, steps):
        """Replay ``steps`` (list of schedule.Step) in order; returns :class:`Command` s."""
        controller, commands = self.controller, []
        idle_thrust = float(controller.lbu[0])
        no_reference = np.full(17, math.nan)
        for step in steps:
            odometry = step.odometry
            if step.kind == 'idle':
                controller.reset()
                commands.append(Command(odometry.stamp_s, odometry.stamp_ns, idle_thrust,
                                        np.zeros(3), STATUS_IDLE, math.nan, False, 'idle',
                                        no_reference, np.zeros(3)))
                continue
            if step.reset:
                controller.reset()
            refs = stage_references(step.kind, step.reference, odometry.stamp_s,
                                    controller.stage_times_s)
            options = {}
            if step.frozen and controller.config.disturbance.enabled:
                if self._freezes:
                    options['estimate_disturbance'] = False
                else:
                    self.cannot_freeze += 1
            command = controller.step(odometry.state, refs, odometry.stamp_s, predict=False,
                                      **options)
            commands.append(Command(
                odometry.stamp_s, odometry.stamp_ns, float(command.thrust_n),
                np.array(command.body_rates_rad_s, dtype=float), command.stats.status,
                float(command.stats.step_ms), bool(command.safe), step.kind,
                np.array(refs[0], dtype=float),
                np.array(command.disturbance_force_n, dtype=float), command))
        return commands


def replay_steps(node_config, vehicle, steps):
    """``(commands, wall_s, cannot_freeze)``: a fresh ReplayController over ``steps``.

    ``wall_s``: the replay's wall time (s), the solver's build and warm-up excluded.
    """
    replay = ReplayController(node_config, vehicle)
    started = time.perf_counter()
    commands = replay.run(steps)
    return commands, time.perf_counter() - started, replay.cannot_freeze
