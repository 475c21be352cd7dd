"""PX4 command protocol: main modes, COMMAND_LONG results and pending commands."""

import dataclasses

from dq_nmpc_ros.mavlink.connection import mavlink2

#: PX4 main modes (``custom_mode`` bits 16-23), from PX4's ``px4_custom_mode.h``.
PX4_MAIN_MODES = {'MANUAL': 1, 'ALTCTL': 2, 'POSCTL': 3, 'AUTO': 4, 'ACRO': 5,
                  'OFFBOARD': 6, 'STABILIZED': 7, 'RATTITUDE': 8}
PX4_MAIN_MODE_OFFBOARD = PX4_MAIN_MODES['OFFBOARD']
PX4_MAIN_MODE_POSCTL = PX4_MAIN_MODES['POSCTL']
PX4_MAIN_MODE_AUTO = PX4_MAIN_MODES['AUTO']
#: PX4 AUTO sub modes (``custom_mode`` bits 24-31), from ``px4_custom_mode.h`` (7 is unused).
PX4_AUTO_SUB_MODES = {'READY': 1, 'TAKEOFF': 2, 'LOITER': 3, 'MISSION': 4, 'RTL': 5, 'LAND': 6,
                      'FOLLOW_TARGET': 8, 'PRECLAND': 9}
PX4_AUTO_TAKEOFF = PX4_AUTO_SUB_MODES['TAKEOFF']
PX4_AUTO_LOITER = PX4_AUTO_SUB_MODES['LOITER']
PX4_AUTO_LAND = PX4_AUTO_SUB_MODES['LAND']
_MAIN_MODE_NAMES = {number: name for name, number in PX4_MAIN_MODES.items()}
_AUTO_SUB_MODE_NAMES = {number: name for name, number in PX4_AUTO_SUB_MODES.items()}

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


def px4_sub_mode(custom_mode):
    """PX4 sub mode (bits 24-31) of a HEARTBEAT ``custom_mode``."""
    return (int(custom_mode) >> 24) & 0xFF


def px4_mode_name(main_mode, sub_mode=0):
    """``'OFFBOARD'``, ``'AUTO.LOITER'``, ...; unknown numbers as ``'MODE_<n>'`` / ``'AUTO.<n>'``.

    The sub mode is named for AUTO only (PX4's other main modes have none that matter here).
    """
    name = _MAIN_MODE_NAMES.get(int(main_mode), f'MODE_{int(main_mode)}')
    if int(main_mode) == PX4_MAIN_MODE_AUTO and sub_mode:
        name += '.' + _AUTO_SUB_MODE_NAMES.get(int(sub_mode), str(int(sub_mode)))
    return name


@dataclasses.dataclass
class CommandResult:
    """Outcome of a COMMAND_LONG: ``accepted``, MAV_RESULT code (None: no ACK), message."""

    command: int
    accepted: bool
    result: int | None
    message: str


@dataclasses.dataclass
class PendingCommand:
    """A COMMAND_LONG in the command protocol; ``result`` is set when done.

    ``confirmation``: of the latest transmission (0 first, +1 per retransmission);
    ``transmissions``: sent so far in the current attempt; ``rejections``: TEMPORARILY_REJECTED
    answers retried; ``progress``: the last IN_PROGRESS ACK's progress (0-100, 255 unknown),
    None before one; ``deadline_s``: when the current wait ends (retransmission or failure).
    """

    command: int
    sent_s: float
    deadline_s: float
    result: CommandResult | None = None
    params: tuple = ()
    confirmation: int = 0
    transmissions: int = 0
    rejections: int = 0
    progress: int | None = None
    in_progress: bool = False
    retry_pending: bool = False

    @property
    def done(self):
        """True once a final ACK arrived or the protocol gave up."""
        return self.result is not None


def result_name(result):
    """MAV_RESULT number -> its name (``'MAV_RESULT_ACCEPTED'``), or ``'MAV_RESULT <n>'``."""
    entry = mavlink2.enums['MAV_RESULT'].get(result)
    return entry.name if entry is not None else f'MAV_RESULT {result}'


class CommandSender:
    """The MAVLink command protocol for COMMAND_LONG, one command of each id in flight.

    ``CommandSender(config, send)``: ``config`` a BridgeConfig (``command_*`` fields),
    ``send(command, confirmation, params)`` transmits one COMMAND_LONG. Rules (MAVLink's
    command protocol):

    - no ACK within ``command_ack_timeout_s``: retransmit with ``confirmation`` + 1, up to
      ``command_retransmissions`` times, then fail (``result`` None);
    - MAV_RESULT_IN_PROGRESS: stop retransmitting, record ``progress``, wait up to
      ``command_in_progress_timeout_s`` after each such ACK for the final one;
    - MAV_RESULT_TEMPORARILY_REJECTED: send the command afresh (confirmation 0) after
      ``command_retry_delay_s``, up to ``command_rejected_retries`` times, then report the
      rejection;
    - any other result is final. A new command with the same id supersedes a pending one.
    """

    def __init__(self, config, send):
        self.config = config
        self._send = send
        self.pending = {}

    def start(self, command, params, now, timeout_s=None):
        """Send ``command`` with its 7 ``params`` -> a new :class:`PendingCommand`."""
        old = self.pending.pop(command, None)
        if old is not None:
            old.result = CommandResult(command, False, None, 'superseded by a new command')
        pending = PendingCommand(command, now, now, params=tuple(params))
        pending.ack_timeout_s = self.config.command_ack_timeout_s if timeout_s is None \
            else float(timeout_s)
        self.pending[command] = pending
        self._transmit(pending, now, confirmation=0)
        return pending

    def _transmit(self, pending, now, confirmation):
        pending.confirmation = confirmation
        pending.transmissions = 1 if confirmation == 0 else pending.transmissions + 1
        pending.deadline_s = now + pending.ack_timeout_s
        self._send(pending.command, confirmation, pending.params)

    def _finish(self, pending, accepted, result, message):
        pending.result = CommandResult(pending.command, accepted, result, message)
        self.pending.pop(pending.command, None)
        return pending.result

    def on_ack(self, command, result, progress, now):
        """A COMMAND_ACK -> the final :class:`CommandResult`, or None (not final / not ours)."""
        pending = self.pending.get(command)
        if pending is None or pending.retry_pending:
            return None
        if result == mavlink2.MAV_RESULT_IN_PROGRESS:
            pending.in_progress = True
            pending.progress = int(progress)
            pending.deadline_s = now + self.config.command_in_progress_timeout_s
            return None
        if result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and \
                pending.rejections < self.config.command_rejected_retries:
            pending.rejections += 1
            pending.in_progress = False
            pending.retry_pending = True
            pending.deadline_s = now + self.config.command_retry_delay_s
            return None
        text = result_name(result)
        if pending.rejections:
            text += f' (after {pending.rejections} retries)'
        if pending.progress is not None:
            text += f' (after IN_PROGRESS, progress {pending.progress})'
        return self._finish(pending, result == mavlink2.MAV_RESULT_ACCEPTED, result, text)

    def tick(self, now):
        """Retransmit, retry or give up on every pending command whose wait has ended."""
        for pending in list(self.pending.values()):
            if now < pending.deadline_s:
                continue
            if pending.retry_pending:
                pending.retry_pending = False
                self._transmit(pending, now, confirmation=0)
            elif pending.in_progress:
                self._finish(pending, False, None,
                             f'command {pending.command} IN_PROGRESS (progress '
                             f'{pending.progress}) but no final COMMAND_ACK within '
                             f'{self.config.command_in_progress_timeout_s:.3g} s')
            elif pending.transmissions <= self.config.command_retransmissions:
                self._transmit(pending, now, pending.confirmation + 1)
            else:
                self._finish(pending, False, None,
                             f'no COMMAND_ACK for command {pending.command} after '
                             f'{pending.transmissions} transmissions in '
                             f'{now - pending.sent_s:.3g} s')
