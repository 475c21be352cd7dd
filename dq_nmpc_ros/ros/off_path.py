"""Work that must not delay a setpoint, run right after one is published.

The controller's trigger, odometry at 240 Hz or the control timer, comes every few
milliseconds. The single-threaded executor runs one callback at a time, so odometry that
arrives while another callback runs waits for it. Timers cost time even when their callbacks
do nothing: each ready entity takes the executor one round (about 0.25 ms of rclpy's Python
here), and timers are served before subscriptions. Before this module the controller's four
timers fired together every 100 ms. Odometry that came then waited 1-1.5 ms, and that was
the largest part of the odometry-to-setpoint p99.

Right after a setpoint is published is when the next trigger is furthest away. So the
controller runs its other work there, one job per setpoint:
- reading a new reference window (:mod:`dq_nmpc_ros.ros.cdr`, about 0.2 ms);
- the diagnostics, about 1.0 ms;
- the predicted path, about 0.35 ms;
- the RViz topics.
These are medians measured in the README's main job on the Intel Xeon of docs/results.md.
Periodic jobs are due by a monotonic clock, not by timers. While setpoints flow they run at
most once per setpoint.

With no setpoint for ``idle_after_s`` (no odometry yet, an odometry timeout, an inactive
lifecycle node) the loop counts as idle. A deferred job then runs at once. Periodic jobs run
from :meth:`OffPathQueue.tick`, which the controller's watchdog timer calls at 20 Hz, so no
job is starved.
"""

import time


class OffPathQueue:
    """Jobs keyed by name; :meth:`after_publish` runs one, oldest first.

    ``idle_after_s`` (s, > 0): with no publish for this long the control loop counts as idle.
    ``clock``: a monotonic clock in seconds. Deferring a key that is already pending
    replaces its job and keeps its place: the newest reference window replaces the older one.
    Exceptions from a job propagate to the caller.
    """

    def __init__(self, idle_after_s, clock=time.monotonic):
        if not idle_after_s > 0.0:
            raise ValueError(f'idle_after_s must be > 0, got {idle_after_s!r}')
        self.idle_after_s = float(idle_after_s)
        self._clock = clock
        self._jobs = {}                # key -> (job, monotonic time it was first deferred)
        self._periodic = {}            # key -> [period_s, job, next due time]
        self._last_publish_s = None

    @property
    def pending(self):
        """The keys waiting for a publish, oldest first (tuple of str)."""
        return tuple(self._jobs)

    def idle(self):
        """True when no publish happened in the last ``idle_after_s`` (or none ever)."""
        last = self._last_publish_s
        return last is None or self._clock() - last > self.idle_after_s

    def every(self, key, period_s, job):
        """Run ``job()`` off the path every ``period_s`` (s, > 0); replaces ``key``'s job.

        The first run is due at once. ``period_s`` None removes the job.
        """
        if period_s is None:
            self._periodic.pop(key, None)
            self._jobs.pop(key, None)
            return
        if not period_s > 0.0:
            raise ValueError(f'period_s must be > 0, got {period_s!r}')
        due = self._periodic[key][2] if key in self._periodic else self._clock()
        self._periodic[key] = [float(period_s), job, due]

    def clear(self):
        """Drop every pending and periodic job."""
        self._jobs.clear()
        self._periodic.clear()

    def defer(self, key, job):
        """Run ``job()`` after the next publish, or now when the control loop is idle."""
        if self.idle():
            self._jobs.pop(key, None)
            job()
            return
        self._queue(key, job, self._clock())

    def after_publish(self):
        """Call right after a setpoint's publish: runs the oldest pending job, if any."""
        now = self._last_publish_s = self._clock()
        self._queue_due(now)
        if self._jobs:
            key = next(iter(self._jobs))
            job, _ = self._jobs.pop(key)
            job()

    def tick(self):
        """Call periodically: idle, runs every pending or due job; else only overdue ones."""
        now = self._clock()
        if self.idle():
            self._queue_due(now)
            overdue = list(self._jobs)
        else:
            overdue = [k for k, (_, since) in self._jobs.items()
                       if now - since > self.idle_after_s]
        for key in overdue:
            job, _ = self._jobs.pop(key)
            job()

    def _queue(self, key, job, now):
        queued = self._jobs.get(key)
        self._jobs[key] = (job, now if queued is None else queued[1])

    def _queue_due(self, now):
        for key, entry in self._periodic.items():
            period_s, job, due = entry
            if now >= due:
                self._queue(key, job, now)
                # One period after the last due time; after a gap, one period from now.
                entry[2] = due + period_s if due + period_s > now else now + period_s
