"""``diagnostic_msgs`` for /diagnostics: build one status or an array, and read values back.

Values are strings in the message (floats written with 6 significant digits); readers get
``{key: value string}``. Message stamps as in :mod:`dq_nmpc_ros.ros.conversions`.
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from dq_nmpc_ros.ros.conversions import seconds_to_stamp

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def _format_value(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def diagnostic_status(name, hardware_id, level, message, values):
    """One ``DiagnosticStatus``: ``level`` one of the ``LEVELS`` keys; ``values`` a dict.

    Values are written as strings (floats with 6 significant digits). ValueError for an
    unknown level.
    """
    if level not in LEVELS:
        raise ValueError(f'diagnostic level must be one of {sorted(LEVELS)}, got {level!r}')
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_format_value(v)) for k, v in values.items()]
    return status


def diagnostic_statuses(stamp_s, statuses):
    """``DiagnosticArray`` stamped ``stamp_s`` (s) holding ``statuses`` (DiagnosticStatus)."""
    msg = DiagnosticArray()
    msg.header.stamp = seconds_to_stamp(stamp_s)
    msg.status = list(statuses)
    return msg


def diagnostic_array(stamp_s, name, hardware_id, level, message, values):
    """One-status ``DiagnosticArray`` (see :func:`diagnostic_status`)."""
    return diagnostic_statuses(stamp_s, [diagnostic_status(name, hardware_id, level, message,
                                                           values)])


def find_status(msg, name_part):
    """The first status of a ``DiagnosticArray`` whose name contains ``name_part``, or None."""
    return next((s for s in msg.status if name_part in s.name), None)


def diagnostic_values(msg, name_part=''):
    """``{key: value string}`` of the statuses of a ``DiagnosticArray`` (for readers).

    All statuses whose name contains ``name_part`` (default: every status), merged in order.
    """
    return {kv.key: kv.value for status in msg.status if name_part in status.name
            for kv in status.values}
