"""A whole flight (the main job): from the floor, disarmed, through the manager, and back.

:func:`fly_whole` starts the recorder, the vehicle (the sim on its floor with the motors
stopped, or px4_sim and px4_bridge), the controller (idle until the takeoff) and the flight
manager with the mission, calls ``flight_manager/arm`` and ``flight_manager/start_mission``
and waits until the manager reports ``disarmed`` after ``landed``. The summary keeps the
in-air flight's keys, with ``pos_rmse_m`` and the other tracking figures over the mission's
first trajectory step (after ``--skip``), and adds ``phases``, ``takeoff``, ``landing``,
``ground`` and ``arena`` (docs/flight.md, "The main job"). A refused request, a process that
dies, or no landing within the mission's time is a FlightError (exit 1).
"""

import json
import time

from dq_nmpc_ros.mission.phases import FLYING_PHASES
from dq_nmpc_ros.tools.flight.errors import FlightError
from dq_nmpc_ros.tools.flight.metrics import FlightData, status_float
from dq_nmpc_ros.tools.flight.phase_metrics import (
    PhaseData, arena_result, landing_summary, phase_list, takeoff_summary,
)

MANAGER = '/flight_manager'
#: After the disarm, the recording goes on this long (s): the sim's plant status (1 Hz)
#: with the touchdown is then in the bag.
AFTER_DISARM_S = 1.5
#: How long (s) the manager may take to publish its first phase, and to arm.
PHASE_TIMEOUT_S = 20.0


def _call(flight, service, request_type, request):
    """Call ``/flight_manager/<service>``; FlightError naming its refusal."""
    name = f'{MANAGER}/{service}'
    response = flight.monitor.call(request_type, name, request, timeout=PHASE_TIMEOUT_S,
                                   check=flight.check_alive)
    if not response.success:
        raise FlightError(f'{name} refused: {response.message}')
    flight.say(f'{name}: {response.message or "ok"}')


def _wait_phase(flight, predicate, timeout, what):
    """Spin the monitor until ``predicate(phase)``; FlightError after ``timeout`` s."""
    monitor = flight.monitor
    if not monitor.wait_for(lambda: predicate(monitor.phase), timeout, flight.check_alive):
        manager = next(p for p in flight.group.processes if p.name == 'flight_manager')
        raise FlightError(f'no {what} within {timeout:g} s (phase {monitor.phase!r}); '
                          f'manager log {manager.log_path}:\n'
                          + '\n'.join(manager.log_text().splitlines()[-15:]))


def _px4_ground(flight):
    """``(touchdown speed m/s, max penetration m)`` from px4_sim's exit status line."""
    process = next((p for p in flight.group.processes if p.name == 'px4_sim'), None)
    if process is None:
        return float('nan'), float('nan')
    for line in reversed(process.log_text().splitlines()):
        if line.startswith('px4_sim status: '):
            status = json.loads(line[len('px4_sim status: '):])
            speeds = status.get('touchdown_speeds_m_s') or []
            return (float(speeds[-1]) if speeds else float('nan'),
                    float(status.get('max_penetration_m', float('nan'))))
    return float('nan'), float('nan')


def _sim_ground(data):
    """``(touchdown speed m/s, max penetration m)`` from the sim's last plant status."""
    statuses = data.statuses(': plant', key='max_penetration_m')
    if not statuses:
        return float('nan'), float('nan')
    values = statuses[-1][1]
    return (status_float(values, 'last_touchdown_speed_m_s'),
            status_float(values, 'max_penetration_m'))


def fly_whole(flight):
    """Fly the plan's mission from the floor and back; returns the summary dict."""
    from std_srvs.srv import SetBool, Trigger

    plan = flight.plan
    mission = plan.mission
    flight.bring_up()
    _wait_phase(flight, lambda phase: phase == 'disarmed', PHASE_TIMEOUT_S,
                'flight/state disarmed from the manager')
    flight.say(f'on the floor at ({", ".join(f"{v:.2f}" for v in plan.start_position)}) m, '
               f'disarmed; mission {mission.mission.name} ({mission.mission_file})')
    _call(flight, 'arm', SetBool, SetBool.Request(data=True))
    _wait_phase(flight, lambda phase: phase == 'armed', PHASE_TIMEOUT_S, 'armed phase')
    requested = time.time()
    _call(flight, 'start_mission', Trigger, Trigger.Request())
    timeout = mission.timeout_s()
    flight.say(f'flying mission {mission.mission.name} (at most {timeout:g} s to the disarm)')
    flew = len(flight.monitor.phases)  # phases seen before the mission started
    _wait_phase(flight, lambda phase: phase == 'disarmed' and any(
        p in FLYING_PHASES for _, p in flight.monitor.phases[flew:]), timeout,
        'landing and disarm')
    flight.say('disarmed')
    flight.sleep(AFTER_DISARM_S)
    ended = time.time()
    flight.stop()
    flight.say(f'analysing {plan.bag}')
    return analyse(flight, requested, ended)


def analyse(flight, started, ended):
    """The summary of a whole flight recorded in the plan's bag.

    ``started``: when the mission was asked for (s, wall clock); ``ended``: the end (s).
    """
    from dq_nmpc_ros.mission.mission import step_kind
    from dq_nmpc_ros.vehicles import load_vehicle

    plan, args = flight.plan, flight.args
    mission = plan.mission
    vehicle = load_vehicle(plan.vehicle)
    data = FlightData(plan.bag, plan.truth_topic, plan.vehicle, plan.input_topic)
    bounds = None if mission.arena is None else mission.arena.constraint_bounds()
    phases = PhaseData(plan.bag, vehicle.mass_kg, bounds)
    if not any(name == 'landed' for _, name in phases.phases):
        raise FlightError(f'the flight ended disarmed without a landing; phases '
                          f'{[name for _, name in phases.phases]} (bag {plan.bag})')
    trajectory = phases.first_span(phases.steps, lambda text: ' trajectory ' in text, ended)
    if trajectory is None:
        raise FlightError(f'no trajectory step on flight/step in the bag {plan.bag}')
    t_from, t_to = trajectory[0] + args.skip, trajectory[1]
    pos_err, ori_err = data.tracking_errors(t_from, t_to)
    if not pos_err.size:
        raise FlightError(f'no {plan.truth_topic} samples with a reference in the trajectory '
                          f'step in the bag {plan.bag}')
    step = next(s for s in mission.mission.steps if step_kind(s) == 'trajectory')
    times, states = data.truth
    flown = (times >= started) & (times <= ended)
    touchdown_speed, penetration = _px4_ground(flight) if args.px4 else _sim_ground(data)
    origin = phases.phases[0][0] if phases.phases else started
    summary = flight.tracking_summary(data, t_from, t_to, pos_err, ori_err, step.name,
                                      step.duration_s)
    summary.update({
        'mission': mission.mission.name,
        'mission_file': mission.mission_file,
        'trajectory_window_s': [t_from - origin, t_to - origin],
        'phases': phase_list(phases, origin, ended),
        'takeoff': takeoff_summary(
            phases, data, started, vehicle.thrust_min_n, plan.start_position[2],
            _takeoff_height(mission), mission.config.takeoff_speed_m_s, ended),
        'landing': landing_summary(phases, touchdown_speed),
        'ground': {'max_penetration_m': penetration},
        'arena': arena_result(mission.arena, mission.arena_file, states[flown, 0:3],
                              phases.prediction_max_violation_m),
    })
    return summary


def _takeoff_height(mission):
    """The takeoff's climb (m): the mission's takeoff step, or the manager's default."""
    first = mission.mission.steps[0]
    height = float(getattr(first, 'height_m', 0.0) or 0.0) if \
        mission.mission.starts_with_takeoff else 0.0
    return height if height > 0.0 else float(mission.config.takeoff_height_m)
