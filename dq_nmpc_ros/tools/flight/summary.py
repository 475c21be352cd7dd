"""A flight's summary dict -> text table and JSON-safe values."""

import math

from dq_nmpc_ros.tools.flight.plan import CONTROL_PROCESSES


def nan_to_none(value):
    """``value`` (nested dicts/lists) with non-finite floats as None, for JSON."""
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [nan_to_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    if isinstance(value, float):
        return f'{value:.{digits}g}'
    return str(value)


def format_summary(summary):
    """The summary dict as an aligned text table (``str``)."""
    rows = []
    if 'rss_mb' in summary:
        rows += [('soak duration (s)', _fmt(summary['duration_s'])),
                 ('controller', summary['controller']),
                 ('position RMSE (m)', _fmt(summary['pos_rmse_m'])),
                 ('orientation RMSE (rad)', _fmt(summary['ori_rmse_rad'])),
                 ('ticks / missed', f'{summary["ticks"]} / {summary["missed_ticks"]}'),
                 ('step_ms p50 / p99', f'{_fmt(summary["step_ms"]["p50"])} / '
                                       f'{_fmt(summary["step_ms"]["p99"])}'),
                 ('RSS total start / end (MiB)', f'{_fmt(summary["rss_mb"]["start"])} / '
                                                 f'{_fmt(summary["rss_mb"]["end"])}')]
        for name, entry in summary['rss_mb']['per_process'].items():
            rows.append((f'  RSS {name} (MiB)', f'{_fmt(entry["start"])} / {_fmt(entry["end"])}'))
        for window in summary['step_ms_windows']:
            rows.append((f'  step_ms {window["start_s"]:.0f}-{window["end_s"]:.0f} s',
                         f'{_fmt(window["p50"])} / {_fmt(window["p99"])}'))
    else:
        rows += [('controller', summary['controller']),
                 ('trajectory', summary['trajectory']),
                 ('duration (s)', _fmt(summary['duration_s'])),
                 ('position RMSE (m)', _fmt(summary['pos_rmse_m'])),
                 ('orientation RMSE (rad)', _fmt(summary['ori_rmse_rad'])),
                 ('control rate (Hz)', _fmt(summary['control_rate_hz'])),
                 ('latency p50 / p99 (ms)', f'{_fmt(summary["latency_ms"]["p50"])} / '
                                            f'{_fmt(summary["latency_ms"]["p99"])}'),
                 ('step_ms p50 / p99 (ms)', f'{_fmt(summary["step_ms"]["p50"])} / '
                                            f'{_fmt(summary["step_ms"]["p99"])}')]
        if 'stamp_latency_ms' in summary:  # odometry stamp to setpoint publish
            stamp = summary['stamp_latency_ms']
            rows.insert(-1, ('stamp latency p50 / p99 (ms)',
                             f'{_fmt(stamp["p50"])} / {_fmt(stamp["p99"])}'))
    for phase in summary.get('phases') or []:
        rows.append((f'  phase {phase["name"]}', f'{phase["start_s"]:.2f} - '
                                                f'{phase["end_s"]:.2f} s'))
    takeoff = summary.get('takeoff')
    if takeoff:
        rows += [('thrust before takeoff max / bound (N)',
                  f'{_fmt(takeoff["max_thrust_before_takeoff_n"])} / '
                  f'{_fmt(takeoff["thrust_lower_bound_n"])}'),
                 ('takeoff climb speed max / set (m/s)',
                  f'{_fmt(takeoff["climb_speed_max_m_s"])} / '
                  f'{_fmt(takeoff["takeoff_speed_m_s"])}'),
                 ('takeoff overshoot (m)', _fmt(takeoff['overshoot_m']))]
    if summary.get('landing'):
        landing = summary['landing']
        rows += [('touchdown speed (m/s)', _fmt(landing['touchdown_speed_m_s'])),
                 ('landed / disarmed', f'{landing["landed"]} / {landing["disarmed"]}')]
    if summary.get('ground'):
        rows.append(('floor penetration max (m)', _fmt(summary['ground']['max_penetration_m'])))
    if summary.get('arena'):
        arena = summary['arena']
        rows.append(('arena inside / min margin (m) / prediction past bounds (m)',
                     f'{arena["inside"]} / {_fmt(arena["min_margin_m"])} / '
                     f'{_fmt(arena["prediction_max_violation_m"])}'))
    if 'link' in summary:
        link = summary['link']
        rows += [('link setpoint rate (Hz)', _fmt(link['setpoint_rate_hz'])),
                 ('link thrust clamps', _fmt(link['thrust_clamps'])),
                 ('link offboard / armed', f'{link["offboard"]} / {link["armed"]}')]
    if summary.get('disturbance'):
        d = summary['disturbance']
        rows += [('disturbance force (N, world)', ', '.join(_fmt(v, 3) for v in d['force_n'])),
                 ('disturbance torque (N m, body)',
                  ', '.join(_fmt(v, 3) for v in d['torque_n_m']))]
    if 'cpu_model' in summary:
        rows.append(('machine', summary['cpu_model']))
    if 'speed_probe_ms' in summary:
        rows.append(('machine speed probe (ms)', _fmt(summary['speed_probe_ms'])))
    for name, text in summary.get('scheduling', {}).items():
        if name in CONTROL_PROCESSES:
            rows.append((f'{name} scheduling', text or 'normal'))
    rows.append(('bag', summary['bag']))
    if summary.get('plot'):
        rows.append(('plot', summary['plot']))
    width = max(len(label) for label, _ in rows)
    return '\n'.join(f'{label:<{width}}  {value}' for label, value in rows)
