"""Shared helpers of the ROS tests: node processes and an in-process probe node.

- :func:`node_argv`: the command line of ``python -m <the node's module>`` with a parameter
  file and ``-p`` overrides; a controller gets :data:`CONTROLLER_TEST_OVERRIDES` first
  (:func:`controller_override_args` for a command line built otherwise,
  :func:`controller_parameter_overrides` for a node built in the test's process).
- :func:`write_params`: a ROS 2 parameter file for one node from a nested dict.
- :class:`MachineCheck`: whether the machine was too slow or busy to judge a real-time figure;
  :func:`stamp_rate_hz`: the rate of a list of stamps.
- :class:`Probe`: an rclpy node in the test process (its own context, the test's domain and
  loopback-only discovery) that records topics, publishes, and sets/gets parameters of other
  nodes with ``AsyncParameterClient``. It spins only inside its own calls (``spin_for``,
  ``wait_for``), in the calling thread, so nothing runs behind the test's back.
"""

import collections
import contextlib
import os
import random
import sys
import time

import yaml

from dq_nmpc_ros.common.paths import config_file
from dq_nmpc_ros.ros.node_config import SimNodeConfig
from dq_nmpc_ros.ros.processes import EXECUTABLE_MODULES

_PROBE_ENV = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE', 'ROS_DOMAIN_ID')


#: The sim's odometry timer (Hz; config/sim.yaml keeps the default) and the share of it a
#: machine that runs its processes when they are ready delivers (233-240 Hz on an idle VM).
SIM_ODOMETRY_HZ = SimNodeConfig().odom_rate_hz
SIM_RATE_FRACTION = 0.8
#: dq_nmpc_ros.experiments.common.speed_probe_ms of a quiet host of this 2-core VM type on
#: 2026-12-16 (18-20 ms; 2026-12-17's hosts read 8-9 ms; up to 105 ms on a busy host), and the
#: reading above which the machine counts as too slow: an absolute limit, because the loops
#: need absolute speed (at 36-40 ms they ran at 60-90 % of their rate and the PX4 chain at
#: 0.6 m RMSE).
REFERENCE_PROBE_MS = 19.0
SLOW_PROBE_MS = 1.5 * REFERENCE_PROBE_MS
#: The controller's in-node solve p99 over its p50 above which the host preempted the VM: the
#: tracking RTI step is the same arithmetic every step (a quiet AMD EPYC VM: 0.43 / 0.60 ms,
#: 1.4x; a CI run of 2026-12-17 21:45 on a slowed host: 0.55 / 4.60 ms, 8.4x, 157 Hz, while
#: its speed probes read below SLOW_PROBE_MS).
SOLVE_SPREAD_LIMIT = 4.0
#: What every controller a test starts gets over the shipped parameter file, unless the test
#: overrides it: no flight manager, so the controller tracks from the first odometry (the
#: tests that start in the air, play bags or inject faults). The flight phases' tests set
#: ``wait_for_flight_manager: true`` themselves.
CONTROLLER_TEST_OVERRIDES = {'wait_for_flight_manager': False}
CONTROLLER_NODES = ('controller', 'controller_lifecycle')


@contextlib.contextmanager
def in_process_context():
    """An rclpy Context of its own for nodes built in this process (loopback, random domain).

    Sets the discovery range, domain and Fast DDS profile in ``os.environ`` while it lasts
    (rmw reads them there) and restores them after.
    """
    import rclpy

    from dq_nmpc_ros.ros.processes import FASTDDS_PROFILE

    saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                            'FASTRTPS_DEFAULT_PROFILES_FILE')}
    domain = random.SystemRandom().randint(1, 100)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
                      FASTRTPS_DEFAULT_PROFILES_FILE=str(FASTDDS_PROFILE))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def stamp_rate_hz(stamps_s):
    """Messages per second (Hz) over stamps ``stamps_s`` (s), or None for fewer than two."""
    stamps = sorted(stamps_s)
    if len(stamps) < 2 or stamps[-1] <= stamps[0]:
        return None
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


class MachineCheck:
    """Whether the machine was too slow or too busy to judge a real-time figure.

    Create it before the test starts its processes (it reads the speed probe), and call
    :meth:`starved` after they have stopped (it reads the probe again). Starved when the
    sim, which does little work per tick, delivered less than ``SIM_RATE_FRACTION`` of its
    timer (the machine did not run ready processes), or when a single thread ran
    :func:`~dq_nmpc_ros.experiments.common.speed_probe_ms` slower than ``SLOW_PROBE_MS``
    before or after (a host that shares its cores: every step costs that much longer), or
    when the controller's own solve p99 exceeds ``SOLVE_SPREAD_LIMIT`` times its p50 (the host
    preempted the VM between the probes). A rate measured on such a machine says nothing
    about the controller.
    """

    def __init__(self):
        self.probes_ms = [self._probe()]

    @staticmethod
    def _probe():
        from dq_nmpc_ros.experiments.common import speed_probe_ms
        return speed_probe_ms()

    def starved(self, odometry_stamps_s, nominal_hz=SIM_ODOMETRY_HZ, diagnostics=None):
        """The reason (str), or '' if the machine kept up.

        ``odometry_stamps_s``: the sim's odometry (or ground-truth) stamps (s) over the
        measured window; ``nominal_hz``: the rate it was set to; ``diagnostics``: the
        controller's last diagnostics values (``solve_ms_p50``, ``solve_ms_p99``), or None.
        """
        self.probes_ms.append(self._probe())
        # No odometry at all is a failure for the test to find, not a sign of a slow machine.
        rate = stamp_rate_hz(odometry_stamps_s)
        reasons = []
        if rate is not None and rate < SIM_RATE_FRACTION * nominal_hz:
            reasons.append(f'the sim delivered {rate:.1f} Hz of its {nominal_hz:g} Hz '
                           f'(< {SIM_RATE_FRACTION:.0%})')
        spread = _solve_spread(diagnostics)
        if spread:
            reasons.append(spread)
        slowest = max(self.probes_ms)
        if slowest > SLOW_PROBE_MS:
            reasons.append(f'speed probe {slowest:.0f} ms > {SLOW_PROBE_MS:.1f} ms (a quiet '
                           f'host of this VM type reads 8-20 ms)')
        return 'machine starved: ' + '; '.join(reasons) if reasons else ''


def _solve_spread(diagnostics):
    """Why the controller's solve times say the VM was preempted, or ''."""
    try:
        p50, p99 = float(diagnostics['solve_ms_p50']), float(diagnostics['solve_ms_p99'])
    except (TypeError, KeyError, ValueError):
        return ''
    if p50 > 0.0 and p99 > SOLVE_SPREAD_LIMIT * p50:
        return (f"the controller's solve p99 {p99:.2f} ms is {p99 / p50:.1f} times its p50 "
                f'{p50:.2f} ms (> {SOLVE_SPREAD_LIMIT:g}x: the same step every time, so the '
                f'host preempted the VM)')
    return ''


def _param_text(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_param_text(v) for v in value) + ']'
    return str(value)


def _override_args(overrides):
    return [arg for name, value in overrides.items()
            for arg in ('-p', f'{name}:={_param_text(value)}')]


def controller_override_args():
    """``['-p', 'k:=v', ...]`` of :data:`CONTROLLER_TEST_OVERRIDES` (after ``--ros-args``)."""
    return _override_args(CONTROLLER_TEST_OVERRIDES)


def controller_parameter_overrides():
    """:data:`CONTROLLER_TEST_OVERRIDES` as rclpy Parameters (a node's ``parameter_overrides``)."""
    from rclpy.parameter import Parameter

    return [Parameter(name, value=value) for name, value in CONTROLLER_TEST_OVERRIDES.items()]


def node_argv(node, params_file='default', overrides=None):
    """``[python, -m, <module of node>, --ros-args, --params-file F, -p k:=v ...]``.

    ``params_file``: a path, ``'default'`` (the shipped ``config/<node>.yaml``) or None. A
    controller's overrides are :data:`CONTROLLER_TEST_OVERRIDES` updated with ``overrides``.
    """
    argv = [sys.executable, '-m', EXECUTABLE_MODULES[node], '--ros-args']
    if params_file == 'default':
        params_file = config_file(f'{node}.yaml')
    if params_file is not None:
        argv += ['--params-file', str(params_file)]
    if node in CONTROLLER_NODES:
        overrides = {**CONTROLLER_TEST_OVERRIDES, **(overrides or {})}
    return argv + _override_args(overrides or {})


def write_params(path, node, parameters):
    """Write ``{node: {ros__parameters: parameters}}`` as YAML to ``path``; returns it."""
    with open(path, 'w') as handle:
        yaml.safe_dump({node: {'ros__parameters': parameters}}, handle)
    return path


class Probe:
    """An in-process rclpy node for a test; see the module docstring. Use with ``with``."""

    def __init__(self, env, name='test_probe'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._saved_env = {key: os.environ.get(key) for key in _PROBE_ENV}
        for key in _PROBE_ENV:
            os.environ[key] = env[key]
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages = collections.defaultdict(list)
        self._clients = {}

    # --- topics -------------------------------------------------------------------------
    def record(self, topic, msg_type, qos):
        """Record ``topic`` into ``self.messages[topic]`` as ``(perf_counter, msg)``."""
        records = self.messages[topic]

        def callback(msg):
            records.append((time.perf_counter(), msg))

        self.node.create_subscription(msg_type, topic, callback, qos)
        return records

    def record_diagnostics(self, node):
        """Record the /diagnostics arrays of ``node`` only (statuses named ``/<node>: ...``).

        The sim and the bridge publish on /diagnostics too; readers of one node's values
        must not see another's.
        """
        from diagnostic_msgs.msg import DiagnosticArray

        from dq_nmpc_ros.ros import qos

        records = self.messages[f'/diagnostics of {node}']
        prefix = f'/{node}: '

        def callback(msg):
            if msg.status and msg.status[0].name.startswith(prefix):
                records.append((time.perf_counter(), msg))

        self.node.create_subscription(DiagnosticArray, qos.TOPIC_DIAGNOSTICS, callback,
                                      qos.DEFAULT_QOS)
        return records

    def publisher(self, topic, msg_type, qos):
        """A publisher on ``topic``."""
        return self.node.create_publisher(msg_type, topic, qos)

    def now_s(self):
        """The probe node's clock (s)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def spin_for(self, seconds, every=None, period=None):
        """Spin ``seconds``; call ``every()`` each ``period`` s if given."""
        deadline = time.monotonic() + seconds
        next_call = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= deadline:
                return
            if every is not None and now >= next_call:
                every()
                next_call += period
                if next_call < now:
                    next_call = now + period
            wait = deadline - now
            if every is not None:
                wait = min(wait, max(next_call - time.monotonic(), 0.0))
            self.executor.spin_once(timeout_sec=min(wait, 0.01))

    def wait_for(self, predicate, timeout, what='condition', every=None, period=None):
        """Spin until ``predicate()`` is true; AssertionError naming ``what`` after timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout} s waiting for {what}')
            self.spin_for(0.02, every, period)

    def spin_until_exit(self, process, timeout):
        """Spin while ``process`` (a NodeProcess) runs; AssertionError unless it exits 0."""
        deadline = time.monotonic() + timeout
        while process.running():
            assert time.monotonic() < deadline, f'{process.name} did not finish in {timeout} s'
            self.spin_for(0.1)
        assert process.returncode == 0, process.log_text()

    def first_answer(self, call, what, attempt_s=3.0, timeout=60.0):
        """The result of an idempotent service ``call()`` (returns a future), retried.

        A service can look ready while its replies to this client are not yet matched (DDS
        discovery of the reply path lags the request path), and such a reply is lost: the
        future never completes. The first contact with a service therefore repeats the call
        every ``attempt_s`` until one is answered. AssertionError after ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        while True:
            future = call()
            end = min(time.monotonic() + attempt_s, deadline)
            while not future.done() and time.monotonic() < end:
                self.spin_for(0.02)
            if future.done():
                return future.result()
            future.cancel()
            if time.monotonic() >= deadline:
                raise AssertionError(f'no answer within {timeout} s from {what}')

    # --- parameters ---------------------------------------------------------------------
    def _client(self, node_name):
        from rclpy.parameter_client import AsyncParameterClient

        if node_name not in self._clients:
            client = AsyncParameterClient(self.node, node_name)
            self.wait_for(lambda: client.services_are_ready(), 10.0,
                          f'parameter services of {node_name}')
            self.first_answer(lambda: client.list_parameters([], 1),
                              f'the parameter services of {node_name}')
            self._clients[node_name] = client
        return self._clients[node_name]

    def _result(self, future, what):
        self.wait_for(future.done, 10.0, what)
        return future.result()

    def set_parameters(self, node_name, values):
        """Set ``{name: value}`` on ``node_name``; list of SetParametersResult (per name)."""
        from rclpy.parameter import Parameter

        client = self._client(node_name)
        params = [Parameter(name, value=value) for name, value in values.items()]
        return self._result(client.set_parameters(params), f'set {list(values)}').results

    def get_parameters(self, node_name, names):
        """Values (Python) of ``names`` on ``node_name``."""
        from rclpy.parameter import parameter_value_to_python

        client = self._client(node_name)
        response = self._result(client.get_parameters(list(names)), f'get {list(names)}')
        return [parameter_value_to_python(v) for v in response.values]

    def close(self):
        """Destroy the node and shut the probe's context down; restore the environment."""
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
