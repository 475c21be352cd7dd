"""dq_nmpc_ros.ros.processes: environment, executable lookup, process stop escalation, Fast DDS
profile (late-joiner discovery measured between real rclpy processes on loopback)."""

import os
import platform
import re
import signal
import sys
import textwrap
from pathlib import Path

import pytest

from dq_nmpc_ros.ros.processes import (FASTDDS_PROFILE, PACKAGE_PARENT, NodeProcess,
                                       ProcessGroup, find_executable, ros_environment)


def _script(tmp_path, name, body):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return [sys.executable, str(path)]


# --- ros_environment -------------------------------------------------------------------------

def test_ros_environment_confines_discovery_and_sets_paths():
    base = {'ROS_LOCALHOST_ONLY': '1', 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp',
            'ROS_STATIC_PEERS': '10.0.0.2', 'AMENT_PREFIX_PATH': '/opt/other',
            'PYTHONPATH': '/somewhere', 'LD_LIBRARY_PATH': '/libs',
            '_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1', 'KEEP': 'me'}
    env = ros_environment(domain_id=42, base=base)
    assert env['ROS_DOMAIN_ID'] == '42'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    for removed in ('ROS_LOCALHOST_ONLY', 'RMW_IMPLEMENTATION', 'ROS_STATIC_PEERS'):
        assert removed not in env
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(FASTDDS_PROFILE)
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep) == [sys.prefix, '/opt/other']
    assert env['PYTHONPATH'].split(os.pathsep) == [str(PACKAGE_PARENT), '/somewhere']
    assert env['PYTHONUNBUFFERED'] == '1'
    assert env['LD_LIBRARY_PATH'] == '/libs'
    assert env['_ROS_WHEELS_BOOTSTRAP_COMPLETE'] == '1'
    assert env['KEEP'] == 'me'
    assert 'ROS_DOMAIN_ID' not in base  # a copy


def test_ros_environment_rmw_domain_and_bootstrap_flag():
    env = ros_environment(base={'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
                                'AMENT_PREFIX_PATH': sys.prefix,
                                '_ROS_WHEELS_BOOTSTRAP_COMPLETE': '1'})
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert env['AMENT_PREFIX_PATH'] == sys.prefix  # no duplicate
    assert 1 <= int(env['ROS_DOMAIN_ID']) <= 100
    # Without LD_LIBRARY_PATH the child must bootstrap again.
    assert '_ROS_WHEELS_BOOTSTRAP_COMPLETE' not in env
    for bad in (-1, 233, 1.5, '7', True):
        with pytest.raises(ValueError, match='domain_id'):
            ros_environment(domain_id=bad, base={})


def test_fastdds_profile_validates_against_the_installed_schema():
    etree = pytest.importorskip('lxml.etree')
    xsd = Path(sys.prefix) / 'share' / 'fastRTPS_profiles.xsd'
    if not xsd.is_file():
        pytest.skip(f'no Fast DDS schema at {xsd}')
    schema = etree.XMLSchema(etree.parse(str(xsd)))
    document = etree.parse(str(FASTDDS_PROFILE))
    assert schema.validate(document), schema.error_log
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    participant = document.find('.//f:participant', ns)
    assert participant.get('is_default_profile') == 'true'
    announce = participant.find('.//f:leaseAnnouncement', ns)
    lease = participant.find('.//f:leaseDuration', ns)
    assert (announce.findtext('f:sec', namespaces=ns), announce.findtext('f:nanosec',
            namespaces=ns)) == ('0', '200000000')
    assert lease.findtext('f:sec', namespaces=ns) == '5'


# --- find_executable -------------------------------------------------------------------------

def _fake_prefix(root, package, executable=None, mode=0o755):
    marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    if executable is not None:
        exe = root / 'lib' / package / executable
        exe.parent.mkdir(parents=True)
        exe.write_text('#!/bin/sh\n')
        exe.chmod(mode)
        return exe
    return None


def test_find_executable_finds_it_like_ros2_run(tmp_path, monkeypatch):
    empty = tmp_path / 'empty'
    empty.mkdir()
    without = tmp_path / 'without'
    _fake_prefix(without, 'demo_pkg')  # marker but no executable
    noexec = tmp_path / 'noexec'
    _fake_prefix(noexec, 'demo_pkg', 'talker', mode=0o644)
    good = tmp_path / 'good'
    exe = _fake_prefix(good, 'demo_pkg', 'talker')
    prefixes = [empty, without, noexec, good]
    assert find_executable('demo_pkg', 'talker', prefixes) == exe
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(map(str, prefixes)))
    assert find_executable('demo_pkg', 'talker') == exe

    with pytest.raises(FileNotFoundError, match="no executable 'listener'") as error:
        find_executable('demo_pkg', 'listener', prefixes)
    assert str(good / 'lib' / 'demo_pkg') in str(error.value)
    with pytest.raises(FileNotFoundError, match="package 'other_pkg' not found") as error:
        find_executable('other_pkg', 'talker', prefixes)
    assert str(empty) in str(error.value)
    with pytest.raises(FileNotFoundError, match="no executable 'talker'"):
        find_executable('demo_pkg', 'talker', [noexec])


# --- NodeProcess / ProcessGroup --------------------------------------------------------------

IGNORING = """
import signal, sys, time
for name in sys.argv[1:]:
    signal.signal(getattr(signal, name), signal.SIG_IGN)
print('ready', flush=True)
while True:
    time.sleep(0.05)
"""


def test_a_child_of_a_background_job_still_stops_on_sigint(tmp_path):
    # A shell's background job runs with SIGINT ignored, and children inherit that.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        child = NodeProcess(_script(tmp_path, 'ignore.py', IGNORING),
                            log_path=tmp_path / 'child.log').start()
    finally:
        signal.signal(signal.SIGINT, previous)
    with child:
        assert child.wait_for_line('^ready$', timeout=20) == 'ready'
        assert child.stop(timeout=2.0) == -signal.SIGINT
    assert not child.killed


@pytest.mark.parametrize('ignored, expected', [
    ((), -signal.SIGINT),
    (('SIGINT',), -signal.SIGTERM),
    (('SIGINT', 'SIGTERM'), -signal.SIGKILL),
])
def test_stop_escalates_sigint_sigterm_sigkill(tmp_path, ignored, expected):
    argv = _script(tmp_path, 'ignore.py', IGNORING) + list(ignored)
    with NodeProcess(argv, log_path=tmp_path / 'child.log') as child:
        assert child.wait_for_line('^ready$', timeout=20) == 'ready'
        assert child.running()
        code = child.stop(timeout=0.5 if ignored else 2.0)  # SIGINT: Python's shutdown runs
    assert code == expected
    assert child.killed == (expected == -signal.SIGKILL)
    assert not child.running()
    assert child.stop() == expected  # idempotent
    assert child.path == tmp_path / 'child.log'


NICENESS = """
    import os, threading
    from dq_nmpc_ros.ros.scheduling import get_fifo_priority, get_slice_ns
    def report(name):
        print(name, os.getpriority(os.PRIO_PROCESS, threading.get_native_id()), flush=True)
        print(name, 'slice', get_slice_ns(), flush=True)
        print(name, 'fifo', get_fifo_priority(), flush=True)
        print(name, 'cpus', sorted(os.sched_getaffinity(0)), flush=True)
    thread = threading.Thread(target=report, args=('thread',))
    thread.start()
    thread.join()
    report('main')
"""


def test_nice_lowers_the_priority_of_every_thread_of_the_child(tmp_path):
    base = os.getpriority(os.PRIO_PROCESS, 0)
    group = ProcessGroup(log_dir=tmp_path)
    with group:
        niced = group.start(_script(tmp_path, 'nice.py', NICENESS), name='niced', nice=7)
        plain = group.start(_script(tmp_path, 'nice.py', NICENESS), name='plain')
        for child, expected in ((niced, min(19, base + 7)), (plain, base)):
            assert child.wait_for_line(f'^main {expected}$', timeout=20)
            assert f'thread {expected}' in child.log_text()
        if Path('/proc/self/autogroup').exists():  # each child leads its own autogroup
            for nice in (7, 0):
                sleeper = group.start([sys.executable, '-c', 'import time; time.sleep(30)'],
                                      name=f'sleeper{nice}', nice=nice)
                autogroup = Path(f'/proc/{sleeper.pid}/autogroup').read_text()
                sleeper.stop()
                assert autogroup.split()[-1] == str(nice), autogroup
    for bad in (-1, 20, 2.5, True):
        with pytest.raises(ValueError, match='nice must be'):
            NodeProcess([sys.executable, '-c', 'pass'], nice=bad)


def kernel_has_custom_slices():
    """Linux >= 6.12 (EEVDF's sched_attr.sched_runtime for SCHED_OTHER) on x86-64/aarch64."""
    release = re.match(r'(\d+)\.(\d+)', platform.release())
    return platform.system() == 'Linux' and platform.machine() in ('x86_64', 'aarch64') and \
        release is not None and (int(release[1]), int(release[2])) >= (6, 12)


def _thread_reports(tmp_path, word, **setting):
    """Run :data:`NICENESS` as a child started with ``setting`` and as a plain one.

    Returns ``{'set': {'main': text, 'thread': text}, 'plain': {...}}``: what each child's
    main thread and its later thread printed after ``word``.
    """
    group = ProcessGroup(log_dir=tmp_path)
    reports = {}
    with group:
        children = {'set': group.start(_script(tmp_path, 'nice.py', NICENESS), name='set',
                                       **setting),
                    'plain': group.start(_script(tmp_path, 'nice.py', NICENESS), name='plain')}
        for key, child in children.items():
            child.wait_for_line(f'^main {word} ', timeout=20)  # the thread printed before
            reports[key] = {line.split(' ', 2)[0]: line.split(' ', 2)[2]
                            for line in child.log_text().splitlines()
                            if line.startswith((f'main {word} ', f'thread {word} '))}
    return reports


def test_cpus_pin_every_thread_of_the_child(tmp_path):
    available = sorted(os.sched_getaffinity(0))
    reports = _thread_reports(tmp_path, 'cpus', cpus={available[-1]})
    assert reports['set'] == dict.fromkeys(('main', 'thread'), str([available[-1]])), reports
    assert reports['plain'] == dict.fromkeys(('main', 'thread'), str(available)), reports


def test_slice_is_set_for_every_thread_of_the_child(tmp_path):
    reports = _thread_reports(tmp_path, 'slice', slice_ns=200_000)
    if not kernel_has_custom_slices():
        pytest.skip(f'Linux {platform.release()} on {platform.machine()}: no custom slices')
    # Threads started later inherit it; the plain child keeps the kernel's default.
    assert reports['set'] == {'main': '200000', 'thread': '200000'}, reports
    default = reports['plain']['main']
    assert default != '200000' and reports['plain']['thread'] == default, reports
    for bad in (99_999, 100_000_001):
        with pytest.raises(ValueError, match='slice_ns must be'):
            NodeProcess([sys.executable, '-c', 'pass'], slice_ns=bad)


def fifo_allowed(priority=10):
    """True if a child of this process may run as SCHED_FIFO at ``priority`` (root, rtprio)."""
    import subprocess
    code = ('from dq_nmpc_ros.ros.scheduling import set_fifo_priority as s; '
            f'print(s({priority}))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=ros_environment(), timeout=60, check=True).stdout
    return out.split()[-1] == 'True'


def test_fifo_priority_is_set_for_every_thread_of_the_child(tmp_path):
    # Where the kernel allows it (here: root), every thread of the child runs SCHED_FIFO at
    # the priority, a thread started after exec too; a plain child keeps the normal policy.
    reports = _thread_reports(tmp_path, 'fifo', fifo_priority=12)
    expected = '12' if fifo_allowed(12) else 'None'  # refused: it runs, normally
    assert reports['set'] == {'main': expected, 'thread': expected}, reports
    assert reports['plain'] == {'main': 'None', 'thread': 'None'}, reports
    for bad in (0, 100, 2.5, True, '10'):
        with pytest.raises(ValueError, match='SCHED_FIFO priority must be'):
            NodeProcess([sys.executable, '-c', 'pass'], fifo_priority=bad)


def test_a_refused_fifo_priority_still_starts_the_child(tmp_path):
    # Without the privilege (no rtprio limit, and no CAP_SYS_NICE for root),
    # set_fifo_priority says False and NodeProcess starts the child anyway, normally.
    import subprocess
    code = textwrap.dedent(f"""
        import sys
        from dq_nmpc_ros.ros.processes import NodeProcess
        from dq_nmpc_ros.ros.scheduling import get_fifo_priority, set_fifo_priority
        print('direct', set_fifo_priority(10), get_fifo_priority(), flush=True)
        child = NodeProcess([sys.executable, '-c',
                             'from dq_nmpc_ros.ros.scheduling import get_fifo_priority as g; '
                             'print("child", g()); import time; time.sleep(1)'],
                            log_path={str(tmp_path / 'child.log')!r}, fifo_priority=10)
        child.start()
        from dq_nmpc_ros.tools.flight.run import scheduling
        print('flight says' + scheduling(child), flush=True)  # the flight's start-up line
        print('exit', child.wait(60), flush=True)
        print(open({str(tmp_path / 'child.log')!r}).read(), flush=True)
    """)

    def unprivileged():
        import ctypes
        import resource
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        if os.geteuid() == 0:  # root keeps CAP_SYS_NICE through exec unless it leaves the set
            pr_capbset_drop, cap_sys_nice = 24, 23
            assert ctypes.CDLL(None).prctl(pr_capbset_drop, cap_sys_nice, 0, 0, 0) == 0
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=ros_environment(), timeout=60, preexec_fn=unprivileged)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.split('\n')
    assert 'direct False None' in lines, done.stdout
    assert 'exit 0' in lines and 'child None' in lines, done.stdout
    assert ('flight says, SCHED_FIFO 10 refused (needs root or an rtprio limit >= 10, ulimit '
            '-r): normal priority') in lines, done.stdout


def test_wait_for_line_timeout_and_early_exit(tmp_path):
    argv = _script(tmp_path, 'say.py', """
        import sys, time
        print('starting', flush=True)
        print('oops on stderr', file=sys.stderr, flush=True)
        time.sleep(float(sys.argv[1]))
        """)
    with NodeProcess(argv + ['30']) as child:
        assert child.wait_for_line('oops', timeout=20) == 'oops on stderr'
        with pytest.raises(TimeoutError, match='never'):
            child.wait_for_line('never', timeout=0.3)
        offset = child.log_size()
        with pytest.raises(TimeoutError):
            child.wait_for_line('starting', timeout=0.3, start=offset)
    with NodeProcess(argv + ['0']) as child:
        with pytest.raises(RuntimeError, match='exited with code 0'):
            child.wait_for_line('ready', timeout=20)


def test_process_group_stops_in_reverse_order_even_on_error(tmp_path):
    order = tmp_path / 'order.txt'
    argv = _script(tmp_path, 'member.py', f"""
        import signal, sys, time
        def bye(*_):
            with open({str(order)!r}, 'a') as f:
                f.write(sys.argv[1] + '\\n')
            sys.exit(0)
        signal.signal(signal.SIGINT, bye)
        print('ready', flush=True)
        while True:
            time.sleep(0.05)
        """)
    with pytest.raises(KeyError):
        with ProcessGroup(domain_id=7, log_dir=tmp_path / 'logs') as group:
            members = [group.start(argv + [name], name='member', ready_pattern='ready',
                                   timeout_ready=20) for name in ('a', 'b', 'c')]
            assert [m.name for m in members] == ['member', 'member-2', 'member-3']
            assert {m.env['ROS_DOMAIN_ID'] for m in members} == {'7'}
            assert group.domain_id == 7
            raise KeyError('boom')
    assert order.read_text().split() == ['c', 'b', 'a']
    assert all(m.returncode == 0 for m in members)
    assert (tmp_path / 'logs' / 'member-3.log').is_file()


NODE = """
import signal, sys, time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('shm_' + sys.argv[1])
pub = node.create_publisher(String, 'shm_chatter', 10)
if sys.argv[1] == 'stubborn':
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
print('ready', flush=True)
try:
    while True:
        pub.publish(String(data='x'))
        time.sleep(0.05)
except KeyboardInterrupt:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def _owned_lock_files(pid):
    out = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('/dev/shm/fastrtps_') and target.endswith('_el'):
            out.add(Path(target))
    return out


@pytest.mark.ros
def test_sigkill_removes_only_the_killed_processes_shm_segments(tmp_path, ros_domain_env):
    argv = _script(tmp_path, 'node.py', NODE)
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path) as group:
        polite = group.start(argv + ['polite'], name='polite', ready_pattern='ready',
                             timeout_ready=30)
        stubborn = group.start(argv + ['stubborn'], name='stubborn', ready_pattern='ready',
                               timeout_ready=30)
        polite_files = _owned_lock_files(polite.pid)
        stubborn_files = _owned_lock_files(stubborn.pid)
        if not stubborn_files:
            pytest.skip('Fast DDS did not use shared memory here')
        segment = next(p for p in stubborn_files if not p.name.startswith('fastrtps_port'))
        assert stubborn.stop(timeout=0.5) == -signal.SIGKILL
        assert stubborn.killed
        removed = set(stubborn.removed_shm)
        assert stubborn_files | {segment.with_name(segment.name[:-3])} <= removed
        assert not any(p.exists() for p in removed)
        assert all(p.exists() for p in polite_files)
        assert polite.running()
    assert polite.returncode == -signal.SIGINT or polite.returncode == 0


SUBSCRIBER = """
import time
t_start = time.monotonic()
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('late_joiner')
t0 = time.monotonic()
got = []
node.create_subscription(String, 'late_chatter', lambda m: got.append(time.monotonic()), 10)
while not got and time.monotonic() - t0 < 10.0:
    rclpy.spin_once(node, timeout_sec=0.01)
print('first_message_after', got[0] - t0 if got else 'never', flush=True)
node.destroy_node()
rclpy.shutdown()
"""

TALKER = """
import time
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('talker')
pub = node.create_publisher(String, 'late_chatter', 10)
print('ready', flush=True)
try:
    while True:
        pub.publish(String(data='hello'))
        time.sleep(0.02)
except KeyboardInterrupt:
    node.destroy_node()
    rclpy.try_shutdown()
"""


@pytest.mark.ros
def test_late_joining_subscriber_gets_messages_quickly(tmp_path, ros_domain_env):
    """With the shipped profile a late subscriber hears a running publisher in < 1.5 s.

    Measured here: 0.0-0.3 s with the profile, 2.2-2.4 s without it (from the second
    late joiner on).
    """
    talker = _script(tmp_path, 'talker.py', TALKER)
    subscriber = _script(tmp_path, 'sub.py', SUBSCRIBER)
    assert ros_domain_env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(FASTDDS_PROFILE)
    with ProcessGroup(env=ros_domain_env, log_dir=tmp_path / 'logs') as group:
        group.start(talker, name='talker', ready_pattern='ready', timeout_ready=30)
        delays = []
        for _ in range(3):
            with NodeProcess(subscriber, env=group.env) as late:
                line = late.wait_for_line('first_message_after', timeout=30)
                late.wait(timeout=10)
            delays.append(line.split()[1])
    assert 'never' not in delays, delays
    assert max(float(d) for d in delays) < 1.5, delays
