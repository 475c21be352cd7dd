"""The soak: cycle the trajectories for ``--soak`` s, with goal-pose transitions between.

Each segment (``min(60, S/3)`` s) gets a new reference node. Between segments the old one is
stopped and the monitor sends the controller a ``reference/pose`` goal at the next
trajectory's start (the controller's own minimum-jerk move), then the next reference node
starts there. Reports every process's RSS at the start and the end, the controller's ticks
and missed ticks, the step time overall and per window, and the tracking RMSE of the
trajectory segments (transitions and the first ``--skip`` s of each segment excluded).
"""

import math
import time

import numpy as np

from dq_nmpc_ros.simulation.metrics import rmse
from dq_nmpc_ros.tools.flight.errors import FlightError
from dq_nmpc_ros.tools.flight.metrics import (
    CONTROLLER_STATUS, D_STEP_P50, STEP_TIMES, FlightData, link_summary, missed_ticks,
    step_percentiles, step_time_summaries,
)
from dq_nmpc_ros.tools.flight.params import reference_start
from dq_nmpc_ros.tools.flight.plan import SOAK_CYCLE, SOAK_MIN_TAIL_S, SOAK_SEGMENT_MAX_S
from dq_nmpc_ros.trajectories.goal import goal_duration_s


def soak(flight):
    """Soak ``flight`` (a :class:`~.run.Flight`) for ``--soak`` s -> the soak summary dict."""
    args = flight.args
    total = float(args.soak)
    segment_s = min(SOAK_SEGMENT_MAX_S, total / len(SOAK_CYCLE))
    flight.bring_up()
    start = time.time()
    deadline = time.monotonic() + total
    rss_start = None
    index = 0
    while time.monotonic() < deadline:
        trajectory = SOAK_CYCLE[index % len(SOAK_CYCLE)]
        if index > 0:
            if deadline - time.monotonic() < SOAK_MIN_TAIL_S:
                # Too little time for a transition and a segment: keep flying this one.
                flight.sleep(max(0.0, deadline - time.monotonic()))
                break
            flight.end_segment()
            transition(flight, trajectory, deadline)
            flight.end_segment()
        flight.start_reference(trajectory)
        if rss_start is None:
            rss_start = flight.rss_mb()
        flight.say(f'soak: {trajectory} for up to {segment_s:.0f} s')
        flight.sleep(max(0.0, min(segment_s, deadline - time.monotonic())))
        index += 1
    flight.end_segment()
    rss_end = flight.rss_mb()
    ended = time.time()
    flight.stop()
    flight.say(f'analysing {flight.plan.bag}')
    data = FlightData(flight.plan.bag, flight.plan.truth_topic, flight.plan.vehicle,
                      flight.plan.input_topic)
    pos_all, ori_all, segments = [], [], []
    for label, t0, t1 in flight.segments:
        entry = {'trajectory': label, 'start_s': t0 - start, 'end_s': (t1 or ended) - start}
        if not label.startswith('transition'):
            pos_err, ori_err = data.tracking_errors(t0 + args.skip, t1 or ended)
            entry['pos_rmse_m'] = rmse(pos_err)
            pos_all.append(pos_err)
            ori_all.append(ori_err)
        segments.append(entry)
    pos_err = np.concatenate(pos_all) if pos_all else np.zeros(0)
    ori_err = np.concatenate(ori_all) if ori_all else np.zeros(0)
    controller = data.statuses(CONTROLLER_STATUS, start, ended, key=D_STEP_P50)
    expected = flight.expected_rate_hz(data, start, ended)
    ticks, missed, missed_source = missed_ticks(controller, expected)
    names = sorted(set(rss_start or {}) | set(rss_end))
    window_s = max(5.0, total / 12.0)
    windows = []
    for k in range(int(math.ceil(total / window_s))):
        w0, w1 = start + k * window_s, start + (k + 1) * window_s
        part = [(t, v) for t, v in controller if w0 <= t < w1]
        windows.append({'start_s': k * window_s, 'end_s': min((k + 1) * window_s, total),
                        **step_percentiles(part, *STEP_TIMES['step_ms'])})
    return {
        'controller': flight.plan.controller_type,
        'duration_s': ended - start,
        'rss_mb': {
            'start': float(sum((rss_start or {}).values())),
            'end': float(sum(rss_end.values())),
            'per_process': {n: {'start': (rss_start or {}).get(n), 'end': rss_end.get(n)}
                            for n in names},
        },
        'ticks': ticks,
        'missed_ticks': missed,
        'missed_ticks_source': missed_source,
        'expected_rate_hz': expected,
        **step_time_summaries(controller),
        'step_ms_windows': windows,
        'pos_rmse_m': rmse(pos_err),
        'ori_rmse_rad': rmse(ori_err),
        'control_rate_hz': data.control_rate_hz(start, ended),
        'segments': segments,
        'truth_topic': flight.plan.truth_topic,
        'bag': str(flight.plan.bag),
        'logs': str(flight.plan.log_dir),
        **({'link': link_summary(data, start, ended)} if args.px4 else {}),
    }


def transition(flight, trajectory, deadline):
    """Fly to ``trajectory``'s start with a ``reference/pose`` goal, then hover there.

    The old reference node is stopped first (the controller keeps following its last
    window, which covers 1.8 s, for the moment that takes); the controller then makes its
    own minimum-jerk move from its current state to the goal. Waits for the move's
    duration (the controller's ``goal_speed_m_s`` and ``goal_min_duration_s``) + 1 s.
    """
    goal, goal_yaw = reference_start(flight.plan.reference_parameters(trajectory))
    flight.stop_reference()
    flight.segments.append((f'transition to {trajectory}', time.time(), None))
    flight.monitor.spin(0.05)
    pose = flight.monitor.pose()
    if pose is None:
        raise FlightError(f'no odometry on {flight.plan.truth_topic} for the soak transition')
    distance = float(np.linalg.norm(goal - pose[0]))
    move_s = goal_duration_s(pose[0], goal, flight.plan.goal_speed_m_s,
                             flight.plan.goal_min_duration_s)
    flight.monitor.send_goal(goal, goal_yaw)
    flight.say(f'soak: goal {np.round(goal, 2).tolist()} ({distance:.2f} m, {move_s:.1f} s)')
    flight.sleep(max(0.0, min(move_s + 1.0, deadline - time.monotonic())))
