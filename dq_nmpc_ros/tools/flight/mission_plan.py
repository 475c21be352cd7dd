"""What a whole flight flies (:class:`MissionPlan`): the mission, the arena, where it starts.

A whole flight (the main job) starts on the floor, disarmed: the flight manager arms the
vehicle, takes off, flies the mission and lands (docs/flight.md). The mission is
``--mission FILE`` or, from ``--trajectory NAME --duration S``, "takeoff, S s of the
trajectory, land" (:func:`~dq_nmpc_ros.mission.mission.flight_mission`), written to the log
folder for the manager. It is checked against ``--arena`` before anything starts, from where
the vehicle will rest: a step outside is a ValueError naming the step (exit 2).
"""

from pathlib import Path

from dq_nmpc_ros.tools.flight.params import (
    P_ARENA_FILE, P_MISSION_FILE, P_VEHICLE, node_parameters, ros_args, user_block,
)

#: The manager's services and odometry with ``--px4`` (px4_bridge's; the sim's otherwise).
PX4_MANAGER_OVERRIDES = {'arm_service': 'px4_bridge/arm', 'kill_service': 'px4_bridge/kill',
                         'offboard_service': 'px4_bridge/offboard', 'odom_topic': 'px4/odom'}
#: Time (s) a whole flight may take beyond its mission's timed steps (takeoff, approach,
#: landing, detection, disarm; each goto counts :data:`GOTO_ALLOWANCE_S` more).
MISSION_ALLOWANCE_S = 60.0
GOTO_ALLOWANCE_S = 20.0


def _file_or_name(text):
    """An existing file as an absolute path (the nodes run elsewhere), else the name as is."""
    path = Path(text)
    return str(path.absolute()) if path.is_file() else str(text)


class MissionPlan:
    """The mission of a whole flight and what the manager needs to fly it.

    ``args``: the flight's options; ``params``: the user's parameter file or None;
    ``log_dir``: where a built mission file is written; ``floor_z_m``: the sim's floor (m);
    ``vehicle``: the vehicle of every process; ``px4``: the manager reaches px4_bridge.
    Attributes: ``mission`` (:class:`~dq_nmpc_ros.mission.mission.Mission`),
    ``mission_file`` (str, absolute), ``arena`` (:class:`~dq_nmpc_ros.mission.arena.Arena` or
    None), ``arena_file`` ('' for none), ``start_position`` ((3,) m, world ENU, on the floor)
    and ``start_yaw`` (rad), ``manager`` (the manager's effective flat parameters), ``config``
    (its FlightManagerNodeConfig). ValueError for a bad mission, arena or parameter, or a
    mission that leaves the arena.
    """

    def __init__(self, args, params, log_dir, floor_z_m, vehicle, px4=False):
        from dq_nmpc_ros.mission.arena import load_arena
        from dq_nmpc_ros.mission.mission import flight_mission, load_mission
        from dq_nmpc_ros.ros.flight_manager_config import FlightManagerNodeConfig

        self.params = params
        self.px4 = bool(px4)
        self.arena_file = _file_or_name(args.arena) if args.arena else ''
        self.arena = load_arena(self.arena_file) if self.arena_file else None
        if args.mission is not None:
            self.mission = load_mission(args.mission)
            self.mission_file = _file_or_name(args.mission)
        else:
            self.mission = flight_mission(args.trajectory, args.duration,
                                          v_max_m_s=args.v_max or 0.0)
            self.mission_file = str(self._write(Path(log_dir) / 'mission.yaml', args))
        self.manager_overrides = {P_MISSION_FILE: self.mission_file, P_VEHICLE: vehicle,
                                  **(PX4_MANAGER_OVERRIDES if self.px4 else {})}
        if self.arena_file:
            self.manager_overrides[P_ARENA_FILE] = self.arena_file
        self.manager = node_parameters('flight_manager', params, self.manager_overrides)
        self.config = FlightManagerNodeConfig.from_flat(self.manager)
        self.start_position, self.start_yaw = self._start(floor_z_m)
        self._check()

    def _write(self, path, args):
        """The built mission as a mission file at ``path`` (the format of docs/flight.md)."""
        import yaml

        step = {'name': args.trajectory, 'duration_s': float(args.duration)}
        if args.v_max is not None:
            step['v_max_m_s'] = float(args.v_max)
        data = {'name': args.trajectory,
                'steps': [{'takeoff': {}}, {'trajectory': step}, {'land': {}}]}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text('# Built by python -m dq_nmpc_ros.tools.flight from --trajectory '
                        '--duration.\n' + yaml.safe_dump(data, sort_keys=False))
        return path.absolute()

    def _start(self, floor_z_m):
        """Where the vehicle rests at the start: the user's sim position, else the hint."""
        from dq_nmpc_ros.mission.mission import start_position_hint

        user = user_block(self.params, 'sim')
        position, yaw = start_position_hint(self.mission, floor_z_m)
        if 'initial_position' in user:
            position = [float(v) for v in user['initial_position']]
            position[2] = float(floor_z_m)
            yaw = float(user.get('initial_yaw_rad', 0.0))
        return [float(v) for v in position], float(yaw)

    def _check(self):
        """MissionError (a ValueError naming the step) if the mission leaves the arena."""
        from dq_nmpc_ros.mission.plan import check_mission

        if self.arena is not None:
            violation = self.arena.first_violation([self.start_position], airborne=False)
            if violation is not None:
                raise ValueError(f'the vehicle would start outside the arena '
                                 f'{self.arena_file}: {violation[1]}')
            check_mission(self.mission, self.arena, self.start_position, self.start_yaw,
                          self.config.core())

    def timeout_s(self):
        """How long (s) the whole flight may take from the mission's start to the disarm."""
        from dq_nmpc_ros.mission.mission import step_kind

        total = MISSION_ALLOWANCE_S
        for step in self.mission.steps:
            total += float(getattr(step, 'duration_s', 0.0) or 0.0)
            if step_kind(step) == 'goto':
                total += GOTO_ALLOWANCE_S
        return total

    def manager_argv(self, node_argv):
        """Command line of the flight manager (``node_argv``: executable -> argv head)."""
        return node_argv('flight_manager', *ros_args('flight_manager', self.params,
                                                      self.manager_overrides))
