"""Start and stop ROS 2 processes on the loopback interface, without importing ``rclpy``.

Used by the flight orchestrator, the bag tool and the tests.

- :func:`ros_environment` builds the environment every child gets: discovery limited to
  localhost, one ``ROS_DOMAIN_ID``, Fast DDS with the shipped fast-discovery profile
  (:data:`FASTDDS_PROFILE`), the venv as an ament prefix and this checkout on ``PYTHONPATH``.
- :func:`find_executable` finds ``<prefix>/lib/<package>/<executable>`` as ``ros2 run`` does.
- :class:`NodeProcess` runs one child in its own process group with its output in a log file;
  :class:`ProcessGroup` runs several and stops them all, in reverse order.

Children must be started with ``sys.executable`` (the venv's interpreter): the ROS wheels'
``.pth`` hook re-executes it with ``LD_LIBRARY_PATH`` set, and a child that inherits the
bootstrap flag but not ``LD_LIBRARY_PATH`` cannot import rclpy. :func:`ros_environment` keeps
``LD_LIBRARY_PATH`` and drops the flag if the library path is missing, so the child bootstraps
again.
"""

import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dq_nmpc_ros.ros.proc_info import group_pids, owned_shm_segments
from dq_nmpc_ros.ros.scheduling import (
    SLICE_MAX_NS, SLICE_MIN_NS, check_fifo_priority, set_fifo_priority, set_slice,
)

FASTDDS_PROFILE = Path(__file__).resolve().parent / 'fastdds_localhost.xml'
"""Fast DDS XML profile: SPDP announcements every 0.2 s, participant lease 5 s."""

PACKAGE_PARENT = Path(__file__).resolve().parent.parent.parent
"""The folder that holds the ``dq_nmpc_ros`` package (the checkout, or site-packages)."""

SUPPORTED_RMW = 'rmw_fastrtps_cpp'
_BOOTSTRAP_FLAG = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'
DOMAIN_ID_MAX = 232
"""Largest ROS domain ID (Fast DDS port arithmetic); Linux hosts are safe up to 101."""

EXECUTABLE_MODULES = {
    'controller': 'dq_nmpc_ros.ros.controller_node',
    'controller_lifecycle': 'dq_nmpc_ros.ros.controller_lifecycle_node',
    'sim': 'dq_nmpc_ros.ros.sim_node',
    'reference': 'dq_nmpc_ros.ros.reference_node',
    'px4_bridge': 'dq_nmpc_ros.ros.bridge_node',
    'px4_sim': 'dq_nmpc_ros.tools.px4_sim',
    'flight_manager': 'dq_nmpc_ros.ros.flight_manager_node',
    'bag': 'dq_nmpc_ros.tools.bag',
}
"""Executable (setup.py console script; ``bag``: ``python -m`` only) -> module with ``main``."""


def _prepend_path(value, entry):
    """``entry`` first in the os.pathsep-separated ``value``, without duplicates."""
    parts = [p for p in (value or '').split(os.pathsep) if p and p != entry]
    return os.pathsep.join([entry, *parts])


def ros_environment(domain_id=None, base=None):
    """Environment (a new ``dict``) for ROS 2 children confined to this host.

    ``base``: the mapping to copy (default ``os.environ``). ``domain_id``: an ``int`` in
    [0, 232], or ``None`` for a random one in [1, 100]. The result has
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_DOMAIN_ID``,
    ``FASTRTPS_DEFAULT_PROFILES_FILE`` (the shipped profile), ``sys.prefix`` first in
    ``AMENT_PREFIX_PATH``, the package's parent folder first in ``PYTHONPATH`` and
    ``PYTHONUNBUFFERED=1``; ``ROS_LOCALHOST_ONLY`` and ``ROS_STATIC_PEERS`` are removed, and
    ``RMW_IMPLEMENTATION`` unless it is ``rmw_fastrtps_cpp`` (the only RMW installed).
    ``LD_LIBRARY_PATH`` is kept. Raises ValueError for a bad ``domain_id``.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        domain_id = random.randint(1, 100)
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not (
            0 <= domain_id <= DOMAIN_ID_MAX):
        raise ValueError(f'domain_id must be an integer in [0, {DOMAIN_ID_MAX}], '
                         f'got {domain_id!r}')
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.pop('ROS_STATIC_PEERS', None)
    if env.get('RMW_IMPLEMENTATION') != SUPPORTED_RMW:
        env.pop('RMW_IMPLEMENTATION', None)
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(FASTDDS_PROFILE)
    env['AMENT_PREFIX_PATH'] = _prepend_path(env.get('AMENT_PREFIX_PATH'), sys.prefix)
    env['PYTHONPATH'] = _prepend_path(env.get('PYTHONPATH'), str(PACKAGE_PARENT))
    env['PYTHONUNBUFFERED'] = '1'
    if not env.get('LD_LIBRARY_PATH'):
        env.pop(_BOOTSTRAP_FLAG, None)
    return env


def find_executable(package, executable, prefixes=None):
    """Path of ``executable`` of ROS ``package``, found the way ``ros2 run`` finds it.

    For each prefix (``prefixes``, a sequence of folders, default ``AMENT_PREFIX_PATH``) that
    has the marker ``share/ament_index/resource_index/packages/<package>``, return
    ``<prefix>/lib/<package>/<executable>`` (a ``Path``) if it is an executable file.
    Raises FileNotFoundError naming the package, the executable and the prefixes searched.
    """
    if prefixes is None:
        prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes = [Path(p) for p in prefixes]
    with_package = []
    for prefix in prefixes:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if not marker.is_file():
            continue
        with_package.append(prefix)
        candidate = prefix / 'lib' / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    searched = [str(p) for p in prefixes]
    if not with_package:
        raise FileNotFoundError(f'package {package!r} not found in the ament prefixes '
                                f'{searched}')
    raise FileNotFoundError(
        f'no executable {executable!r} of package {package!r}: searched '
        f'{[str(p / "lib" / package) for p in with_package]} (prefixes {searched})')


def _default_name(argv):
    """A file-name-safe process name: the module of ``python -m mod``, else the program."""
    if len(argv) >= 3 and argv[1] == '-m':
        name = argv[2]
    elif len(argv) >= 2 and Path(argv[0]).name.startswith('python'):
        name = Path(argv[1]).name
    else:
        name = Path(argv[0]).name
    return re.sub(r'[^A-Za-z0-9_.-]', '_', name) or 'process'


def _default_stop_signals():
    """In the child before exec: SIGINT and SIGTERM back to their default actions.

    A shell's background job (``cmd &``, nohup) starts with SIGINT ignored, and its children
    inherit that: Python then installs no KeyboardInterrupt handler and rclpy's nodes never
    see the SIGINT that :meth:`NodeProcess.stop` sends first.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _child_setup(nice, slice_ns, cpus, fifo_priority):
    """``preexec_fn``: default stop signals, niceness, scheduler slice, CPUs, SCHED_FIFO.

    :func:`_default_stop_signals`, ``os.nice(nice)`` (and the autogroup's) if ``nice`` > 0,
    the slice ``slice_ns`` (:mod:`dq_nmpc_ros.ros.scheduling`) unless None,
    ``os.sched_setaffinity(cpus)`` unless None, ``SCHED_FIFO`` at ``fifo_priority`` unless
    None. Before exec the child has one thread, so every thread it starts inherits them (Linux
    keeps them per thread). Only SCHED_FIFO needs privilege: refused, the child runs with its
    normal policy (the caller reads it back with ``scheduling.get_fifo_priority``); a kernel
    without custom slices keeps its own.
    """
    def setup():
        _default_stop_signals()
        if nice > 0:
            os.nice(nice)
            # The child leads a new session, so (CONFIG_SCHED_AUTOGROUP) its own autogroup:
            # between autogroups the CPU goes by the group's niceness, not the tasks'.
            try:
                with open('/proc/self/autogroup', 'w') as autogroup:
                    autogroup.write(str(nice))
            except OSError:
                pass  # no autogroups: the task's niceness is all there is
        if slice_ns is not None:
            set_slice(slice_ns)
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        if fifo_priority is not None:
            set_fifo_priority(fifo_priority)
    return setup


class NodeProcess:
    """One child process (a ROS node or any program) in its own process group.

    ``argv``: the command, a list (e.g. ``[sys.executable, '-m', 'dq_nmpc_ros.ros.sim_node',
    '--ros-args', '--params-file', f]``). ``env``: its environment (default
    ``ros_environment(domain_id)``). stdout and stderr go to the log file ``log_path``
    (default: a new file in the temporary folder, kept after the process ends). ``nice``: added
    to its niceness (0 to 19; a lower CPU priority, e.g. for a recorder next to a control
    loop); ``slice_ns``: its scheduler slice (:func:`~dq_nmpc_ros.ros.scheduling.set_slice`;
    None: the kernel's default); ``cpus``: the CPUs it may run on (a set of ints; None: all);
    ``fifo_priority``: run it as ``SCHED_FIFO`` at this priority (1-99; None: the normal
    policy; refused without privilege, and then the child runs anyway).
    Nothing runs until :meth:`start` (or ``with``, which starts and finally stops it).

    :meth:`stop` sends SIGINT, then SIGTERM, then SIGKILL to the whole process group. When it
    has to use SIGKILL, it removes the Fast DDS shared-memory segments (``/dev/shm/fastrtps_*``
    and their ``_el`` lock files) that the killed processes owned, which Fast DDS would leave
    behind, and the lock files of its listening ports (as a clean exit does); files of other
    processes are not touched.
    """

    def __init__(self, argv, env=None, log_path=None, name=None, cwd=None, domain_id=None,
                 nice=0, slice_ns=None, cpus=None, fifo_priority=None):
        if isinstance(argv, (str, bytes)) or not argv:
            raise ValueError(f'argv must be a non-empty list of strings, got {argv!r}')
        if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
            raise ValueError(f'nice must be an integer in [0, 19], got {nice!r}')
        if slice_ns is not None and not SLICE_MIN_NS <= slice_ns <= SLICE_MAX_NS:
            raise ValueError(f'slice_ns must be in [{SLICE_MIN_NS}, {SLICE_MAX_NS}] ns, '
                             f'got {slice_ns!r}')
        if fifo_priority is not None:
            check_fifo_priority(fifo_priority)
        self.nice, self.slice_ns, self.fifo_priority = nice, slice_ns, fifo_priority
        self.cpus = None if cpus is None else frozenset(int(c) for c in cpus)
        self.argv = [str(a) for a in argv]
        self.name = name or _default_name(self.argv)
        self.env = ros_environment(domain_id) if env is None else dict(env)
        self.cwd = cwd
        if log_path is None:
            handle, log_path = tempfile.mkstemp(prefix=f'{self.name}-', suffix='.log')
            os.close(handle)
        self.log_path = Path(log_path)
        self.popen = None
        self.killed = False
        self.removed_shm = []

    @property
    def path(self):
        """The log file (alias of ``log_path``)."""
        return self.log_path

    @property
    def pid(self):
        """PID of the child (also its process group ID), or None before :meth:`start`."""
        return None if self.popen is None else self.popen.pid

    @property
    def returncode(self):
        """Exit code (negative: killed by that signal), None while running or not started."""
        return None if self.popen is None else self.popen.poll()

    def running(self):
        """True if started and not yet exited."""
        return self.popen is not None and self.popen.poll() is None

    def start(self):
        """Start the child; returns ``self``. Raises RuntimeError if already started."""
        if self.popen is not None:
            raise RuntimeError(f'{self.name}: already started (pid {self.popen.pid})')
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open('ab') as log:
            self.popen = subprocess.Popen(
                self.argv, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                preexec_fn=_child_setup(self.nice, self.slice_ns, self.cpus,
                                           self.fifo_priority))
        return self

    def log_text(self):
        """The log file's text so far (``str``, undecodable bytes replaced)."""
        try:
            return self.log_path.read_bytes().decode(errors='replace')
        except FileNotFoundError:
            return ''

    def log_size(self):
        """Current size of the log in bytes, a ``start`` offset for :meth:`wait_for_line`."""
        try:
            return self.log_path.stat().st_size
        except FileNotFoundError:
            return 0

    def _tail(self, lines=20):
        return '\n'.join(self.log_text().splitlines()[-lines:])

    def wait_for_line(self, pattern, timeout=10.0, start=0):
        """Wait until a log line (from byte offset ``start``) matches regex ``pattern``.

        ``pattern``: a ``str`` or compiled regex, searched in each line (``re.search``).
        ``timeout``: seconds. Returns the first matching line (``str``, no newline).
        Raises TimeoutError (with the log's tail) when the time is up, and RuntimeError when
        the process exits without printing such a line.
        """
        regex = re.compile(pattern) if isinstance(pattern, str) else pattern
        if self.popen is None:
            raise RuntimeError(f'{self.name}: not started')
        deadline = time.monotonic() + timeout
        while True:
            exited = self.popen.poll() is not None
            try:
                with self.log_path.open('rb') as log:
                    log.seek(start)
                    text = log.read().decode(errors='replace')
            except FileNotFoundError:
                text = ''
            for line in text.splitlines():
                if regex.search(line):
                    return line
            if exited:
                raise RuntimeError(
                    f'{self.name} exited with code {self.popen.returncode} before printing a '
                    f'line matching {regex.pattern!r}; log {self.log_path}:\n{self._tail()}')
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f'{self.name}: no line matching {regex.pattern!r} within {timeout} s; '
                    f'log {self.log_path}:\n{self._tail()}')
            time.sleep(0.05)

    def wait(self, timeout=None):
        """Wait for the child to exit; returns its exit code (subprocess.TimeoutExpired)."""
        return self.popen.wait(timeout)

    def _signal_group(self, sig):
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout=5.0):
        """Stop the child and its process group; return the child's exit code.

        SIGINT, up to ``timeout`` seconds; then SIGTERM, up to ``timeout`` s; then SIGKILL.
        Group members still alive after the child exited get SIGKILL too. Returns None if it
        was never started; calling it again returns the same code.
        """
        if self.popen is None:
            return None
        pgid = self.popen.pid
        if self.popen.poll() is None:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._signal_group(sig)
                try:
                    self.popen.wait(timeout)
                    break
                except subprocess.TimeoutExpired:
                    continue
            else:
                self._kill_group(pgid)
                self.popen.wait()
        stragglers = group_pids(pgid)
        if stragglers:
            self._kill_group(pgid)
        return self.popen.returncode

    def _kill_group(self, pgid):
        """SIGKILL the group, then remove the shared-memory segments its members owned."""
        owned = set()
        for pid in {pgid, *group_pids(pgid)}:
            owned |= owned_shm_segments(pid)
        self._signal_group(signal.SIGKILL)
        self.killed = True
        deadline = time.monotonic() + 2.0
        while group_pids(pgid) and time.monotonic() < deadline:
            time.sleep(0.02)
        for path in sorted(owned):
            try:
                path.unlink()
                self.removed_shm.append(path)
            except FileNotFoundError:
                pass

    def __enter__(self):
        if self.popen is None:
            self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def __repr__(self):
        return f'NodeProcess({self.name!r}, pid={self.pid}, log={str(self.log_path)!r})'


class ProcessGroup:
    """Several :class:`NodeProcess` sharing one environment (one ``ROS_DOMAIN_ID``).

    ``env``: the environment (default ``ros_environment(domain_id)``); ``log_dir``: folder for
    the logs (``<name>.log``; default: a new temporary folder). :meth:`start` adds and starts
    a process; :meth:`stop_all` (and leaving ``with``, also on error) stops all of them in
    reverse start order.
    """

    def __init__(self, env=None, domain_id=None, log_dir=None):
        self.env = ros_environment(domain_id) if env is None else dict(env)
        self.log_dir = Path(tempfile.mkdtemp(prefix='dq_nmpc_ros-') if log_dir is None
                            else log_dir)
        self.processes = []

    @property
    def domain_id(self):
        """The group's ROS_DOMAIN_ID (``int``)."""
        return int(self.env['ROS_DOMAIN_ID'])

    def start(self, argv, name=None, env_overrides=None, timeout_ready=None,
              ready_pattern=None, nice=0, slice_ns=None, cpus=None, fifo_priority=None):
        """Start ``argv`` as a new member and return its :class:`NodeProcess`.

        ``name``: its log name (unique; default from argv). ``env_overrides``: extra variables.
        With ``ready_pattern``, wait (``timeout_ready`` s, default 10) for that log line.
        ``nice``, ``slice_ns``, ``cpus``, ``fifo_priority``: see :class:`NodeProcess`.
        """
        argv = [str(a) for a in argv]
        base = name or _default_name(argv)
        names = {p.name for p in self.processes}
        unique, suffix = base, 1
        while unique in names:
            suffix += 1
            unique = f'{base}-{suffix}'
        process = NodeProcess(argv, env={**self.env, **(env_overrides or {})}, name=unique,
                              log_path=self.log_dir / f'{unique}.log', nice=nice,
                              slice_ns=slice_ns, cpus=cpus, fifo_priority=fifo_priority)
        self.processes.append(process)
        process.start()
        if ready_pattern is not None:
            process.wait_for_line(ready_pattern, 10.0 if timeout_ready is None
                                  else timeout_ready)
        return process

    def stop_all(self, timeout=5.0):
        """Stop every member, last started first; returns ``{name: exit code}``."""
        codes = {}
        errors = []
        for process in reversed(self.processes):
            try:
                codes[process.name] = process.stop(timeout)
            except Exception as error:  # keep stopping the others
                errors.append(error)
        if errors:
            raise errors[0]
        return codes

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()
        return False
