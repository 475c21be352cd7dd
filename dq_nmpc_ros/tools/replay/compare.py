"""Replayed commands against recorded or expected ones; expectation files.

Commands pair by their odometry's stamp (within :data:`STAMP_MATCH_S`). The
quantities are :data:`QUANTITIES`: thrust (N) and the three body rates (rad/s, FLU).

Expectation file (``--record-expectation`` writes it, ``--expect`` reads it), JSON::

    {"format": "dq_nmpc_ros.replay.expectation/1", "bag": "<folder name>",
     "controller": "dq", "params": {...provenance...},
     "commands": [{"stamp_ns": 1000000000, "thrust_n": 9.81,
                   "body_rates_rad_s": [0.0, 0.0, 0.0], "status": "ok"}, ...]}

``stamp_ns``: the odometry header's stamp (int ns); ``status`` may be null (unknown).
"""

import json
from pathlib import Path

import numpy as np

from dq_nmpc_ros.tools.replay import STAMP_MATCH_S

EXPECTATION_FORMAT = 'dq_nmpc_ros.replay.expectation/1'
QUANTITIES = ('thrust_n', 'rate_x_rad_s', 'rate_y_rad_s', 'rate_z_rad_s')


def values(command):
    """(4,) thrust N and body rates rad/s of a command-like object or expectation dict."""
    if isinstance(command, dict):
        return np.array([command['thrust_n'], *command['body_rates_rad_s']], dtype=float)
    return np.array([command.thrust_n, *command.body_rates_rad_s], dtype=float)


def stamp_of(command):
    """The command's odometry stamp (s)."""
    if isinstance(command, dict):
        return command['stamp_ns'] * 1e-9
    return command.stamp_s


def pair(replayed, reference):
    """``(pairs, unmatched_reference, unmatched_replayed)`` of two command lists.

    ``pairs``: [(i, j)] of the commands with the same stamp, in ``reference`` order; the
    others: the stamps (s) of those without a partner.
    """
    stamps = np.array([stamp_of(c) for c in replayed], dtype=float)
    order = np.argsort(stamps, kind='stable')
    sorted_stamps = stamps[order]
    pairs, used, unmatched = [], set(), []
    for j, command in enumerate(reference):
        stamp = stamp_of(command)
        k = int(np.searchsorted(sorted_stamps, stamp))
        best = None
        for m in (k - 1, k):
            if 0 <= m < len(order) and abs(sorted_stamps[m] - stamp) <= STAMP_MATCH_S * 1.5 \
                    and order[m] not in used:
                if best is None or abs(sorted_stamps[m] - stamp) < abs(sorted_stamps[best]
                                                                       - stamp):
                    best = m
        if best is None:
            unmatched.append(stamp)
        else:
            used.add(order[best])
            pairs.append((int(order[best]), j))
    extra = [stamp_of(replayed[i]) for i in range(len(replayed)) if i not in used]
    return pairs, unmatched, extra


def differences(replayed, reference, tolerance):
    """Statistics of the replayed minus the reference commands over their pairs (a dict).

    Keys: ``commands_compared``, ``thrust_rms_diff_n``, ``thrust_max_diff_n``,
    ``rates_rms_diff_rad_s`` (3,), ``rates_max_diff_per_axis_rad_s`` (3,),
    ``rates_max_diff_rad_s`` (the largest of the three), ``first_divergence_stamp_s`` (the
    first stamp, in the reference's order, where a quantity differs by more than
    ``tolerance`` N or rad/s; None), ``first_divergence`` ({stamp_s, quantity, replayed,
    recorded, difference} or None), ``unmatched_stamps_s`` (reference commands without a
    replayed one), ``extra_stamps_s``; all None-valued statistics when nothing pairs.
    """
    pairs, unmatched, extra = pair(replayed, reference)
    out = {'commands_compared': len(pairs), 'unmatched_stamps_s': unmatched,
           'extra_stamps_s': extra, 'first_divergence_stamp_s': None,
           'first_divergence': None}
    if not pairs:
        out.update(thrust_rms_diff_n=None, thrust_max_diff_n=None, rates_rms_diff_rad_s=None,
                   rates_max_diff_per_axis_rad_s=None, rates_max_diff_rad_s=None)
        return out
    got = np.array([values(replayed[i]) for i, _ in pairs])
    want = np.array([values(reference[j]) for _, j in pairs])
    diff = got - want
    rms, peak = np.sqrt(np.mean(diff ** 2, axis=0)), np.max(np.abs(diff), axis=0)
    out.update(thrust_rms_diff_n=float(rms[0]), thrust_max_diff_n=float(peak[0]),
               rates_rms_diff_rad_s=rms[1:].tolist(),
               rates_max_diff_per_axis_rad_s=peak[1:].tolist(),
               rates_max_diff_rad_s=float(np.max(peak[1:])))
    beyond = np.abs(diff) > tolerance
    rows = np.flatnonzero(beyond.any(axis=1))
    if rows.size:
        row = int(rows[0])
        column = int(np.argmax(np.abs(diff[row]) * beyond[row]))
        stamp = stamp_of(reference[pairs[row][1]])
        out['first_divergence_stamp_s'] = float(stamp)
        out['first_divergence'] = {
            'stamp_s': float(stamp), 'quantity': QUANTITIES[column],
            'replayed': float(got[row, column]), 'recorded': float(want[row, column]),
            'difference': float(diff[row, column])}
    return out


def status_comparison(replayed, records):
    """Statuses: counts of the replayed and recorded (StepRecords) ones, and mismatches."""
    counts = {}
    for command in replayed:
        counts[command.status] = counts.get(command.status, 0) + 1
    out = {'replayed': counts, 'recorded': None, 'mismatches': None,
           'first_mismatch_stamp_s': None}
    if not records:
        return out
    recorded = {}
    for record in records:
        recorded[record.status] = recorded.get(record.status, 0) + 1
    pairs, _, _ = pair(replayed, [{'stamp_ns': round(r.odom_stamp_s * 1e9), 'status': r.status}
                                  for r in records])
    mismatched = [j for i, j in pairs if replayed[i].status != records[j].status]
    out.update(recorded=recorded, mismatches=len(mismatched),
               first_mismatch_stamp_s=float(records[mismatched[0]].odom_stamp_s)
               if mismatched else None)
    return out


def expectation_document(commands, bag, controller_type, provenance):
    """The expectation JSON document (a dict) of replayed ``commands``.

    ``provenance``: the replay's ``params`` (its files are kept by name only).
    """
    params = dict(provenance, files=[Path(f).name for f in provenance.get('files', ())])
    return {'format': EXPECTATION_FORMAT, 'bag': Path(bag).name, 'controller': controller_type,
            'params': params,
            'units': {'thrust_n': 'N (cmd/wrench force.z)',
                      'body_rates_rad_s': 'rad/s, body FLU (cmd/rates_thrust twist.angular)'},
            'commands': [{'stamp_ns': int(c.stamp_ns), 'thrust_n': float(c.thrust_n),
                          'body_rates_rad_s': [float(v) for v in c.body_rates_rad_s],
                          'status': c.status} for c in commands]}


def write_expectation(path, document):
    """Write an expectation document as JSON; returns ``path``."""
    Path(path).write_text(json.dumps(document, indent=1) + '\n')
    return Path(path)


def read_expectation(path):
    """The ``commands`` of an expectation file; ValueError naming what is wrong."""
    try:
        document = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f'cannot read the expectation {path}: {error}') from error
    if not isinstance(document, dict) or document.get('format') != EXPECTATION_FORMAT:
        raise ValueError(f'{path} is not a replay expectation (format '
                         f'{EXPECTATION_FORMAT!r})')
    commands = document.get('commands')
    if not isinstance(commands, list) or not all(
            isinstance(c, dict) and {'stamp_ns', 'thrust_n', 'body_rates_rad_s'} <= set(c)
            for c in commands):
        raise ValueError(f'{path}: "commands" must be a list of {{stamp_ns, thrust_n, '
                         f'body_rates_rad_s}}')
    return commands


def check_expectation(replayed, expected, tolerance):
    """``(passed, message, stats)`` of replayed commands against ``expected`` ones.

    Fails on the first expected command (in order) that has no replayed one or differs by
    more than ``tolerance`` (N, rad/s) in a quantity; the message names its stamp and the
    quantity. Replayed commands without an expected one fail too (named by stamp).
    """
    stats = differences(replayed, expected, tolerance)
    failure = stats['first_divergence']
    missing = stats['unmatched_stamps_s']
    first_missing = min(missing) if missing else None
    if first_missing is not None and (failure is None or first_missing < failure['stamp_s']):
        return False, (f'no replayed command for the expected one at {first_missing:.9f} s '
                       f'({len(missing)} missing)'), stats
    if failure is not None:
        return False, (f'parts from the expectation at {failure["stamp_s"]:.9f} s: '
                       f'{failure["quantity"]} replayed {failure["replayed"]:.9g}, expected '
                       f'{failure["recorded"]:.9g} (difference {failure["difference"]:.3g} > '
                       f'tolerance {tolerance:g})'), stats
    if stats['extra_stamps_s']:
        extra = stats['extra_stamps_s']
        return False, (f'{len(extra)} replayed commands have no expected one (first at '
                       f'{min(extra):.9f} s)'), stats
    return True, f'{stats["commands_compared"]} commands within {tolerance:g}', stats
