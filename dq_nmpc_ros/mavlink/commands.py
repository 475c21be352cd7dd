"""PX4 command protocol: main modes, COMMAND_LONG results and pending commands."""

import dataclasses

from dq_nmpc_ros.mavlink.connection import mavlink2

#: PX4 main modes (``custom_mode`` bits 16-23), from PX4's ``px4_custom_mode.h``.
PX4_MAIN_MODES = {'MANUAL': 1, 'ALTCTL': 2, 'POSCTL': 3, 'AUTO': 4, 'ACRO': 5,
                  'OFFBOARD': 6, 'STABILIZED': 7, 'RATTITUDE': 8}
PX4_MAIN_MODE_OFFBOARD = PX4_MAIN_MODES['OFFBOARD']
PX4_MAIN_MODE_POSCTL = PX4_MAIN_MODES['POSCTL']

#: SET_ATTITUDE_TARGET type_mask: ignore the attitude (bit 7); rates and thrust used.
TYPE_MASK_RATES_THRUST = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces arming/disarming in PX4.
ARM_FORCE_MAGIC = 21196


def px4_custom_mode(main_mode, sub_mode=0):
    """HEARTBEAT ``custom_mode`` of a PX4 main mode (bits 16-23) and sub mode (bits 24-31)."""
    return ((int(main_mode) & 0xFF) << 16) | ((int(sub_mode) & 0xFF) << 24)


def px4_main_mode(custom_mode):
    """PX4 main mode (bits 16-23) of a HEARTBEAT ``custom_mode``."""
    return (int(custom_mode) >> 16) & 0xFF


@dataclasses.dataclass
class CommandResult:
    """Outcome of a COMMAND_LONG: ``accepted``, MAV_RESULT code (None: no ACK), message."""

    command: int
    accepted: bool
    result: int | None
    message: str


@dataclasses.dataclass
class PendingCommand:
    """A COMMAND_LONG waiting for its COMMAND_ACK; ``result`` is set when done."""

    command: int
    sent_s: float
    deadline_s: float
    result: CommandResult | None = None

    @property
    def done(self):
        """True once an ACK arrived or the timeout passed."""
        return self.result is not None
