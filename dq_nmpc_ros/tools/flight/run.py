"""One flight (:class:`Flight`): start the processes, wait for them, fly, analyse the bag.

Processes are stopped in reverse start order, also on an error; a process that exits during
the flight is a :class:`~dq_nmpc_ros.tools.flight.errors.FlightError` (with its log's tail).
"""

import math
import os
import sys
import time

import numpy as np

from dq_nmpc_ros.ros.processes import ProcessGroup, ros_environment
from dq_nmpc_ros.ros.scheduling import get_fifo_priority, get_slice_ns
from dq_nmpc_ros.simulation.metrics import rmse
from dq_nmpc_ros.tools.flight.errors import FlightError
from dq_nmpc_ros.tools.flight.metrics import (
    CONTROLLER_STATUS, D_RATE, D_STEP_P50, FlightData, disturbance_summary, link_summary,
    median, missed_ticks, step_time_summaries,
)
from dq_nmpc_ros.tools.flight.monitor import Monitor
from dq_nmpc_ros.tools.flight.params import P_START_DELAY
from dq_nmpc_ros.tools.flight.plan import BRIDGE_NODE, NODES
from dq_nmpc_ros.tools.replay.params import PARAMS_FILE_NAME, write_params_file

#: The reference holds its start at least this long (s) before it moves (``start_delay_s``).
#: The controller, already holding that pose, then has the reference before the motion:
#: discovery between a new reference node and the controller took up to 0.54 s here
#: (2026-12-16, Intel Xeon), and a reference that moved off meanwhile showed up as 0.2-0.4 m
#: of tracking error after the ``--skip`` second.
START_HOLD_S = 1.0


def scheduling(process):
    """``', nice N, CPUs a,b, slice X ms, SCHED_FIFO P'`` of a started child (asked and got)."""
    text = f', nice {process.nice}' if process.nice else ''
    if process.cpus is not None:
        text += f', CPUs {",".join(map(str, sorted(process.cpus)))}'
    if process.slice_ns is not None:
        got = get_slice_ns(process.pid)
        text += f', slice {got / 1e6:g} ms' if got == process.slice_ns else \
            (f', slice {process.slice_ns / 1e6:g} ms not supported by this kernel (it uses '
             f'{"?" if got is None else f"{got / 1e6:g}"} ms)')
    if process.fifo_priority is not None:
        got = get_fifo_priority(process.pid)
        text += f', SCHED_FIFO {got}' if got == process.fifo_priority else \
            (f', SCHED_FIFO {process.fifo_priority} refused (needs root or an rtprio limit >= '
             f'{process.fifo_priority}, ulimit -r): normal priority')
    return text


def log_tail(process, lines=20):
    """The last ``lines`` lines of a :class:`NodeProcess`'s log (``str``)."""
    return '\n'.join(process.log_text().splitlines()[-lines:])


class Flight:
    """One run: the processes, the monitor, the timeline. Use :meth:`fly` or :meth:`soak`."""

    def __init__(self, plan, out=sys.stdout):
        self.plan = plan
        self.args = plan.args
        self.out = out
        self.group = ProcessGroup(env=ros_environment(plan.args.domain_id), log_dir=plan.log_dir)
        self.monitor = None
        self.reference = None
        self.segments = []  # (trajectory, start time s, end time s)
        self._stopped = set()  # processes stopped on purpose (replaced reference nodes)
        self.scheduling = {}  # {process name: what scheduling() said when it came up}

    def say(self, text):
        """A progress line on ``out``."""
        print(f'flight: {text}', file=self.out, flush=True)

    def check_alive(self):
        """Raise FlightError if a started process has exited."""
        for process in self.group.processes:
            if process.returncode is not None and process not in self._stopped:
                raise FlightError(
                    f'{process.name} exited with code {process.returncode} during the flight; '
                    f'log {process.log_path}:\n{log_tail(process)}')

    def start(self, name, argv, ready):
        """Start ``argv`` as ``name`` and wait for its ``ready`` line (FlightError if not)."""
        return self.start_all([(name, argv, ready)])[0]

    def start_all(self, entries):
        """Start ``[(name, argv, ready regex)]`` together, then wait for every ready line.

        Returns the :class:`NodeProcess` list. FlightError (with the log's tail) if one exits
        first or is not ready within ``--ready-timeout`` s.
        """
        self.check_alive()
        processes = [(self.group.start(argv, name=name, nice=self.plan.nice(name),
                                       slice_ns=self.plan.slice_ns(name),
                                       cpus=self.plan.cpus(name),
                                       fifo_priority=self.plan.fifo_priority(name)), ready)
                     for name, argv, ready in entries]
        pending = list(processes)
        deadline = time.monotonic() + self.args.ready_timeout
        while pending:
            for process, ready in list(pending):
                try:
                    process.wait_for_line(ready, timeout=0.0)
                except TimeoutError as error:
                    if time.monotonic() > deadline:
                        raise FlightError(f'{process.name} did not come up within '
                                          f'{self.args.ready_timeout:g} s: {error}') from error
                    continue
                except RuntimeError as error:
                    raise FlightError(f'{process.name} did not come up: {error}') from error
                pending.remove((process, ready))
                granted = scheduling(process)
                self.scheduling[process.name] = granted.removeprefix(', ')
                self.say(f'{process.name} up (pid {process.pid}{granted})')
            if pending:
                time.sleep(0.05)
        return [process for process, _ in processes]

    def sleep(self, seconds):
        """Wait ``seconds`` s, checking every 0.1 s that all processes still run."""
        deadline = time.monotonic() + seconds
        while True:
            self.check_alive()
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            time.sleep(min(remaining, 0.1))

    def bring_up(self):
        """Start recorder, vehicle and controller; arm through the bridge with --px4."""
        env = self.group.env
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                    'FASTRTPS_DEFAULT_PROFILES_FILE'):
            os.environ[key] = env[key]
        for key in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
            os.environ.pop(key, None)
        if os.environ.get('RMW_IMPLEMENTATION') not in (None, 'rmw_fastrtps_cpp'):
            os.environ.pop('RMW_IMPLEMENTATION')
        self.say(f'ROS_DOMAIN_ID {self.group.domain_id}, logs in {self.plan.log_dir}')
        vehicle = self.plan.vehicle_processes()
        manager = [('flight_manager', self.plan.manager_argv(), NODES['flight_manager'])] \
            if self.plan.whole else []
        self.start_all([('recorder', self.plan.recorder_argv(), r'^recording to '), *vehicle,
                        ('controller', self.plan.controller_argv(), NODES['controller']),
                        *manager])
        self.monitor = Monitor(self.plan.truth_topic, phases=self.plan.whole)
        if not self.monitor.wait_for(lambda: self.monitor.setpoints > 0, 20.0,
                                     self.check_alive):
            raise FlightError('the controller publishes no setpoints on cmd/rates_thrust '
                              f'(no odometry from {self.plan.truth_topic}?); log '
                              f'{self.group.processes[-1].log_path}')
        if self.args.px4 and not self.plan.whole:  # the manager asks OFFBOARD and arms
            self.engage_px4()
        self.monitor.stop_following(truth=self.args.soak is None)

    def engage_px4(self):
        """Stream, then OFFBOARD and arm through the bridge's services; FlightError if refused."""
        from std_srvs.srv import SetBool, Trigger

        stream_s = float(self.plan.bridge_params['pre_offboard_stream_s']) + 0.5
        self.say(f'streaming setpoints for {stream_s:.1f} s before OFFBOARD')
        self.monitor.wait_for(lambda: False, stream_s, self.check_alive)
        for service, srv_type, request in (
                ('offboard', Trigger, Trigger.Request()),
                ('arm', SetBool, SetBool.Request(data=True))):
            name = f'/{BRIDGE_NODE}/{service}'
            response = self.monitor.call(srv_type, name, request, check=self.check_alive)
            if not response.success:
                raise FlightError(f'{name} refused: {response.message}')
            self.say(f'{name}: {response.message or "ok"}')

    def start_reference(self, trajectory, extra=None, label=None):
        """Start a reference node for ``trajectory``; stop the previous one once it is up.

        Returns the wall-clock time (s) at which it came up.
        """
        old = self.reference
        process = self.start('reference', self.plan.reference_argv(trajectory, extra),
                             NODES['reference'])
        started = time.time()
        self.reference = process
        if old is not None:
            self._stopped.add(old)
            old.stop()
        self.segments.append((label or trajectory, started, None))
        return started

    def stop_reference(self):
        """Stop the current reference node on purpose (not a failure), if there is one."""
        old, self.reference = self.reference, None
        if old is not None:
            self._stopped.add(old)
            old.stop()

    def end_segment(self):
        """Close the current segment at the present time."""
        if self.segments and self.segments[-1][2] is None:
            label, start, _ = self.segments[-1]
            self.segments[-1] = (label, start, time.time())

    def rss_mb(self):
        """``{process name: RSS MiB}`` of every running child (with its own children)."""
        import psutil

        sizes = {}
        for process in self.group.processes:
            if not process.running() or process in self._stopped:
                continue
            key = 'reference' if process is self.reference else process.name
            try:
                root = psutil.Process(process.pid)
                members = [root, *root.children(recursive=True)]
                sizes[key] = sum(m.memory_info().rss for m in members) / 2 ** 20
            except psutil.Error:
                continue
        return sizes

    def stop(self):
        """Stop the monitor and every process (reverse start order); returns exit codes.

        Then writes ``params.yaml`` (the nodes' effective parameters) into the bag folder,
        for ``bag replay`` (once the recorder has made the folder).
        """
        if self.monitor is not None:
            self.monitor.close()
        codes = self.group.stop_all()
        if self.plan.bag.is_dir() and not (self.plan.bag / PARAMS_FILE_NAME).exists():
            write_params_file(self.plan.bag / PARAMS_FILE_NAME, self.plan.effective_parameters())
        return codes

    def plot(self, path):
        """Draw the flight's bag to ``path`` (:mod:`dq_nmpc_ros.tools.plots`); returns it.

        A plot that cannot be drawn is a warning on stderr (the flight's figures stand);
        returns None then.
        """
        from dq_nmpc_ros.tools.plots import plot_flight_bag

        try:
            plot_flight_bag(self.plan.bag, path)
        except Exception as error:  # noqa: BLE001 - a figure never fails a flight
            print(f'flight: warning: no plot: {type(error).__name__}: {error}',
                  file=sys.stderr, flush=True)
            return None
        self.say(f'plot: {path}')
        return str(path)

    def fly(self):
        """Fly the whole flight, or ``--in-air`` ``--trajectory`` for ``--duration`` s.

        Returns the summary dict.
        """
        if self.plan.whole:
            from dq_nmpc_ros.tools.flight.whole import fly_whole
            return fly_whole(self)
        args = self.args
        self.bring_up()
        hold_s = max(START_HOLD_S, float(self.plan.reference_parameters(args.trajectory).get(
            P_START_DELAY, 0.0)))
        started = self.start_reference(args.trajectory, {P_START_DELAY: hold_s})
        self.say(f'flying {args.trajectory} for {args.duration:g} s (after holding its start '
                 f'for {hold_s:g} s)')
        self.sleep(hold_s + args.duration)
        self.end_segment()
        ended = time.time()
        self.stop()
        self.say(f'analysing {self.plan.bag}')
        data = FlightData(self.plan.bag, self.plan.truth_topic, self.plan.vehicle,
                          self.plan.input_topic)
        origin = data.first_reference_after(started - 2.0) or started
        t_from = origin + hold_s + args.skip  # from the motion's start
        pos_err, ori_err = data.tracking_errors(t_from, ended)
        if not pos_err.size:
            raise FlightError(f'no {self.plan.truth_topic} samples with a reference in the bag '
                              f'{self.plan.bag}')
        return self.tracking_summary(data, t_from, ended, pos_err, ori_err, args.trajectory,
                                     args.duration)

    def tracking_summary(self, data, t_from, t_to, pos_err, ori_err, trajectory, duration_s):
        """The summary's tracking, rate, timing, disturbance and link figures over [t_from, t_to].

        ``data``: the bag's FlightData; ``pos_err``, ``ori_err`` (K,): the scored errors (m,
        rad). Warns on stderr when the control rate is below 95 % of what the loop should hold.
        """
        args = self.args
        controller = data.statuses(CONTROLLER_STATUS, t_from, t_to, key=D_STEP_P50)
        expected = self.expected_rate_hz(data, t_from, t_to)
        ticks, missed, missed_source = missed_ticks(controller, expected)
        summary = {
            'controller': self.plan.controller_type,
            'trajectory': trajectory,
            'duration_s': float(duration_s),
            'pos_rmse_m': rmse(pos_err),
            'ori_rmse_rad': rmse(ori_err),
            'pos_max_m': float(np.max(pos_err)),
            'control_rate_hz': data.control_rate_hz(t_from, t_to),
            'controller_rate_hz': median(controller, D_RATE),
            **step_time_summaries(controller),
            'mode': self.plan.trigger,
            'expected_rate_hz': expected,
            'ticks': ticks,
            'missed_ticks': missed,
            'missed_ticks_source': missed_source,
            'samples': int(pos_err.size),
            'truth_topic': self.plan.truth_topic,
            'vehicle': self.plan.vehicle,
            'bag': str(self.plan.bag),
            'logs': str(self.plan.log_dir),
        }
        if args.rate is not None:
            summary['rate_set_hz'] = float(args.rate)
        if summary['control_rate_hz'] < 0.95 * expected:
            print(f'flight: warning: control rate {summary["control_rate_hz"]:.1f} Hz is below '
                  f'95 % of the {expected:.1f} Hz the loop should hold (a busy CPU?)',
                  file=sys.stderr, flush=True)
        summary['disturbance'] = disturbance_summary(data, t_from, t_to)
        if args.px4:
            summary['link'] = link_summary(data, t_from, t_to)
        return summary

    def expected_rate_hz(self, data, t_from, t_to):
        """The control rate (Hz) the loop should hold in [t_from, t_to].

        The timer rate in timer mode, else min(odometry rate seen in the bag, rate cap).
        """
        if self.plan.trigger == 'timer':
            return self.plan.timer_rate_hz
        odometry = data.input_rate_hz(t_from, t_to)
        return min(odometry, self.plan.rate_cap_hz) if math.isfinite(odometry) else \
            self.plan.rate_cap_hz
