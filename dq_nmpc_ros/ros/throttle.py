"""A cheap rate limit for log lines on hot paths.

rclpy's ``throttle_duration_sec`` inspects the caller's stack frame (file paths, line
numbers) on every call, printed or not: about 0.3 ms, paid on every control step while a
condition lasts. :class:`LogThrottle` decides with one clock read before anything is built.
"""

import time


class LogThrottle:
    """``ready()`` is True at most once per ``period_s`` seconds (monotonic clock)."""

    def __init__(self, period_s):
        if not period_s > 0.0:
            raise ValueError(f'period_s must be > 0, got {period_s}')
        self.period_s = float(period_s)
        self._last = -float('inf')

    def ready(self):
        """True (and the period restarts) if ``period_s`` has passed since the last True."""
        now = time.monotonic()
        if now - self._last < self.period_s:
            return False
        self._last = now
        return True
