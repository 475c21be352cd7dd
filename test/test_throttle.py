"""LogThrottle: at most one True per period, and bad periods refused."""

import time

import pytest

from dq_nmpc_ros.ros.throttle import LogThrottle


def test_ready_once_per_period():
    throttle = LogThrottle(0.2)
    assert throttle.ready()
    assert not any(throttle.ready() for _ in range(1000))
    time.sleep(0.25)
    assert throttle.ready() and not throttle.ready()


@pytest.mark.parametrize('period', [0.0, -1.0, float('nan')])
def test_bad_period_refused(period):
    with pytest.raises(ValueError, match='period_s'):
        LogThrottle(period)
