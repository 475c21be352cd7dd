"""dq_nmpc_ros.ros.off_path: jobs run after a setpoint's publish, or at once when idle."""

import pytest

from dq_nmpc_ros.ros.off_path import OffPathQueue


class Clock:
    """A settable monotonic clock (s): the queue's only input besides its calls."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


@pytest.fixture
def queue_and_log():
    clock, log = Clock(), []
    return OffPathQueue(0.02, clock), log, clock


def _job(log, name):
    return lambda: log.append(name)


def test_idle_runs_at_once_and_a_flowing_loop_waits_for_the_next_publish(queue_and_log):
    queue, log, clock = queue_and_log
    queue.defer('reference', _job(log, 'r0'))  # no publish yet: idle
    assert log == ['r0'] and queue.pending == ()
    queue.after_publish()
    queue.defer('reference', _job(log, 'r1'))
    assert log == ['r0'] and queue.pending == ('reference',)
    clock.now += 0.004
    queue.after_publish()
    assert log == ['r0', 'r1']
    clock.now += 0.021  # publishes stopped: idle again
    queue.defer('reference', _job(log, 'r2'))
    assert log == ['r0', 'r1', 'r2']


def test_one_job_per_publish_oldest_first_and_a_newer_job_keeps_its_place(queue_and_log):
    queue, log, clock = queue_and_log
    queue.after_publish()
    queue.defer('reference', _job(log, 'old window'))
    queue.defer('diagnostics', _job(log, 'diagnostics'))
    queue.defer('reference', _job(log, 'new window'))  # replaces; still first
    assert queue.pending == ('reference', 'diagnostics')
    queue.after_publish()
    assert log == ['new window']
    queue.after_publish()
    assert log == ['new window', 'diagnostics']
    queue.after_publish()
    assert log == ['new window', 'diagnostics']


def test_periodic_jobs_are_due_by_the_clock_without_bursts(queue_and_log):
    queue, log, clock = queue_and_log
    queue.after_publish()
    queue.every('path', 0.05, _job(log, 'path'))
    for _ in range(100):  # 0.5 s of 200 Hz setpoints
        queue.after_publish()
        clock.now += 0.005
    assert log.count('path') == 10
    clock.now += 1.0  # a gap: one run, then the period again
    log.clear()
    for _ in range(10):
        queue.after_publish()
        clock.now += 0.005
    assert log == ['path']
    queue.every('path', None, None)
    clock.now += 1.0
    queue.after_publish()
    assert log == ['path']


def test_tick_runs_everything_when_idle_and_only_overdue_jobs_otherwise(queue_and_log):
    queue, log, clock = queue_and_log
    queue.every('diagnostics', 0.5, _job(log, 'diagnostics'))
    queue.tick()  # idle (never published): due jobs run
    assert log == ['diagnostics']
    queue.tick()
    assert log == ['diagnostics']  # not due again yet
    queue.after_publish()
    queue.defer('reference', _job(log, 'reference'))
    clock.now += 0.01
    queue.tick()  # setpoints flow and the job is young: it waits for a publish
    assert log == ['diagnostics']
    queue.after_publish()  # keeps the loop busy; the job was run by this publish
    assert log == ['diagnostics', 'reference']
    queue.defer('reference', _job(log, 'reference 2'))
    clock.now += 0.015
    queue.after_publish()  # runs it
    queue.defer('reference', _job(log, 'reference 3'))
    clock.now += 0.019
    queue.tick()  # not idle (19 ms), job 19 ms old: waits
    assert log[-1] == 'reference 2'
    clock.now += 0.002
    queue.tick()  # idle now: runs it
    assert log[-1] == 'reference 3'


def test_clear_and_bad_arguments(queue_and_log):
    queue, log, clock = queue_and_log
    queue.after_publish()
    queue.defer('reference', _job(log, 'r'))
    queue.every('path', 0.05, _job(log, 'path'))
    queue.clear()
    clock.now += 1.0
    queue.tick()
    assert log == [] and queue.pending == ()
    with pytest.raises(ValueError, match='idle_after_s'):
        OffPathQueue(0.0)
    with pytest.raises(ValueError, match='period_s'):
        queue.every('path', -1.0, _job(log, 'path'))
