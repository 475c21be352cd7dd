"""The controller's per-step record on ``controller/step``: what each setpoint was computed from.

One std_msgs/Float64MultiArray per setpoint, published after it (off the control path), so
that a bag holds what a replay needs to solve exactly what the live controller solved
(``python -m dq_nmpc_ros.tools.bag replay``). ``data`` holds :data:`FIELDS` in order; the
layout's single dimension is labelled with them, comma-separated. Pure Python (no rclpy):
the node fills the message with :func:`encode`, readers turn ``data`` back with :func:`decode`.
"""

import dataclasses
import math

from dq_nmpc_ros.controllers.nmpc import STATUS_INVALID_REFERENCE, STATUS_INVALID_STATE
from dq_nmpc_ros.controllers.sqp import (
    STATUS_LINE_SEARCH_FAILED, STATUS_MAX_ITER, STATUS_NONFINITE, STATUS_OK, STATUS_QP_FAILED,
)
from dq_nmpc_ros.mission.phases import PHASES

TOPIC_CONTROLLER_STEP = 'controller/step'
FIELDS = ('odom_stamp_s', 'reference_kind', 'reference_stamp_s', 'phase', 'status', 'solve_ms',
          'latency_ms', 'flags')
#: ``reference_kind`` codes: no solve (the idle stream), a hold at a pose, a reference window
#: (``reference/trajectory``), a goal's move.
REFERENCE_KINDS = ('idle', 'hold', 'trajectory', 'goal')
#: ``status`` codes: the command's status (``idle`` for the idle stream).
STATUSES = ('idle', STATUS_OK, STATUS_MAX_ITER, STATUS_LINE_SEARCH_FAILED, STATUS_QP_FAILED,
            STATUS_NONFINITE, STATUS_INVALID_STATE, STATUS_INVALID_REFERENCE)
#: ``flags`` bits.
FLAG_WARM_START_RESET = 1   # the warm start was reset before this step
FLAG_ESTIMATOR_FROZEN = 2   # the disturbance estimator was not updated at this step
FLAG_SAFE = 4               # the safe (levelling) command
FLAG_MANAGER_LOST = 8       # no flight manager: holding where the vehicle was


@dataclasses.dataclass(frozen=True)
class StepRecord:
    """One step (see the module docstring for the fields' meaning).

    ``odom_stamp_s`` (s) the solved odometry's stamp, which the setpoint carries;
    ``reference_stamp_s`` (s): a window's header stamp (kind ``trajectory``), the stamp of
    the odometry a hold or goal was planned from (``hold``, ``goal``), nan for ``idle``;
    ``phase``: a phase name, or None without a flight manager; ``solve_ms``, ``latency_ms``
    (ms): the NMPC step, odometry receipt to setpoint publish.
    """

    odom_stamp_s: float
    reference_kind: str
    reference_stamp_s: float
    phase: str | None
    status: str
    solve_ms: float
    latency_ms: float
    flags: int = 0


def encode(record):
    """``record`` (StepRecord) -> list of len(FIELDS) floats, the message's ``data``.

    Raises ValueError for an unknown reference kind, phase or status.
    """
    for value, names, what in ((record.reference_kind, REFERENCE_KINDS, 'reference kind'),
                               (record.status, STATUSES, 'status')):
        if value not in names:
            raise ValueError(f'unknown {what} {value!r}; known: {list(names)}')
    if record.phase is not None and record.phase not in PHASES:
        raise ValueError(f'unknown phase {record.phase!r}; known: {list(PHASES)}')
    return [float(record.odom_stamp_s), float(REFERENCE_KINDS.index(record.reference_kind)),
            float(record.reference_stamp_s),
            -1.0 if record.phase is None else float(PHASES.index(record.phase)),
            float(STATUSES.index(record.status)), float(record.solve_ms),
            float(record.latency_ms), float(int(record.flags))]


def decode(data):
    """A message's ``data`` (sequence of len(FIELDS) floats) -> StepRecord; ValueError if bad."""
    values = [float(v) for v in data]
    if len(values) != len(FIELDS):
        raise ValueError(f'a {TOPIC_CONTROLLER_STEP} record has {len(FIELDS)} numbers '
                         f'{list(FIELDS)}, got {len(values)}')

    def code(index, names, what):
        number = values[index]
        if not (math.isfinite(number) and number.is_integer() and 0 <= number < len(names)):
            raise ValueError(f'bad {what} code {number} in a {TOPIC_CONTROLLER_STEP} record')
        return names[int(number)]

    phase = None if values[3] == -1.0 else code(3, PHASES, 'phase')
    return StepRecord(values[0], code(1, REFERENCE_KINDS, 'reference kind'), values[2], phase,
                      code(4, STATUSES, 'status'), values[5], values[6], int(values[7]))
