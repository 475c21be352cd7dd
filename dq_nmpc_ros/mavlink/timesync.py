"""MAVLink TIMESYNC, both roles, as PX4 runs it (pure Python, no pymavlink).

The protocol has one message, TIMESYNC (``tc1``, ``ts1``, both int64 nanoseconds):

- a **request** carries the sender's own clock in ``ts1`` and ``tc1 = 0``;
- every participant answers a request with ``tc1`` = its own clock and ``ts1`` echoed
  (:func:`timesync_answer`);
- the requester turns an answer into one offset sample
  ``offset = (ts1 + now - 2 tc1) / 2`` (local - remote, symmetric delay assumed) and a round
  trip ``now - ts1``.

:class:`TimesyncEstimator` filters those samples the way PX4's ``src/lib/timesync`` does:
samples with a round trip above ``max_rtt_s`` (PX4: 10 ms) are not used; once converged
(``convergence_samples`` used samples, PX4: 500) a sample more than ``max_deviation_s``
(PX4: 100 ms) from the estimate is not used, and more than ``max_high_deviation`` (PX4: 10)
such samples in a row reset the filter (a clock jump on the other side). The filter is a
double exponential smoother of offset and skew whose gains fall from 0.05 to 0.003 over the
convergence window (PX4's older gain-scheduled filter; newer PX4 uses a two-state Kalman
filter with the same gates). :meth:`TimesyncEstimator.sync_stamp` is PX4's ``sync_stamp``:
a remote stamp converted to the local clock when converged, else the local receipt time.

The pymavlink ``common`` dialect here has TIMESYNC without the v2 ``target_system`` /
``target_component`` fields, so answers are broadcast (protocol v1): an answer is taken as
ours only if its ``ts1`` is one of our recent requests (as ArduPilot filters them).
"""

import collections
import dataclasses
import math

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite

#: PX4's filter gains (Timesync.hpp): initial and final alpha (offset) and beta (skew).
ALPHA_INITIAL, ALPHA_FINAL = 0.05, 0.003
BETA_INITIAL, BETA_FINAL = 0.05, 0.003
#: Requests remembered to recognise our own answers.
OUTSTANDING_REQUESTS = 32


@dataclasses.dataclass(frozen=True)
class TimesyncConfig(ConfigBase):
    """TIMESYNC settings (PX4's defaults); times in s, rates in Hz.

    ``rate_hz`` 0 sends no requests (answers are still given).
    """

    #: Rate of our own TIMESYNC requests.
    rate_hz: float = 10.0
    #: Used samples before the estimate counts as converged (PX4 CONVERGENCE_WINDOW).
    convergence_samples: int = 500
    #: Samples with a longer round trip are not used (PX4 MAX_RTT_SAMPLE).
    max_rtt_s: float = 0.01
    #: A converged estimate ignores samples further off than this (PX4 MAX_DEVIATION_SAMPLE).
    max_deviation_s: float = 0.1
    #: More ignored far-off samples in a row than this reset the filter.
    max_high_deviation: int = 10

    def validate(self):
        """Raise ValueError naming a negative rate or a non-positive limit."""
        require_finite('timesync.rate_hz', self.rate_hz, self.max_rtt_s, self.max_deviation_s)
        require(0.0 <= self.rate_hz <= 100.0,
                f'timesync.rate_hz must be in [0, 100] Hz, got {self.rate_hz}')
        require(self.convergence_samples >= 1,
                f'timesync.convergence_samples must be >= 1, got {self.convergence_samples}')
        for name in ('max_rtt_s', 'max_deviation_s'):
            value = getattr(self, name)
            require(value > 0.0, f'timesync.{name} must be positive, got {value}')
        require(self.max_high_deviation >= 1,
                f'timesync.max_high_deviation must be >= 1, got {self.max_high_deviation}')


def timesync_answer(tc1, ts1, now_ns):
    """PX4's answer to a TIMESYNC: ``(tc1, ts1)`` to send, or None if it is not a request.

    A request has ``tc1 == 0``; the answer carries our clock ``now_ns`` (int ns) in ``tc1``
    and the request's ``ts1`` unchanged.
    """
    if int(tc1) != 0:
        return None
    return int(now_ns), int(ts1)


class TimesyncEstimator:
    """Offset (local - remote clock, ns) from TIMESYNC round trips; see the module docstring.

    ``TimesyncEstimator(config)``. Feed it :meth:`request` (the ``ts1`` to send) and
    :meth:`on_answer`. Counters: ``samples`` (used), ``high_rtt``, ``high_deviation``
    (ignored), ``foreign`` (answers to someone else's request), ``resets``.
    """

    def __init__(self, config=None):
        self.config = config if config is not None else TimesyncConfig()
        self._outstanding = collections.deque(maxlen=OUTSTANDING_REQUESTS)
        self.high_rtt = 0
        self.high_deviation = 0
        self.foreign = 0
        self.resets = 0
        self.last_rtt_ns = None
        self.last_observed_ns = None
        self.reset()

    def reset(self):
        """Forget the estimate (counters other than ``samples`` are kept)."""
        self.samples = 0
        self.offset_ns = 0.0
        self.skew_ns = 0.0
        self._deviation_run = 0

    @property
    def converged(self):
        """True once ``convergence_samples`` samples were used."""
        return self.samples >= self.config.convergence_samples

    @property
    def offset_s(self):
        """The estimate (local - remote) in s; None before the first sample."""
        return None if self.samples == 0 else self.offset_ns * 1e-9

    def request(self, now_ns):
        """Remember and return the ``ts1`` (int ns, our clock) of a new request."""
        ts1 = int(now_ns)
        self._outstanding.append(ts1)
        return ts1

    def on_answer(self, tc1, ts1, now_ns):
        """Use an answer ``(tc1 remote ns, ts1 our request's ns)`` received at ``now_ns``.

        Returns True if the sample updated the estimate. Answers to requests we did not
        send are counted (``foreign``) and ignored.
        """
        tc1, ts1, now_ns = int(tc1), int(ts1), int(now_ns)
        if tc1 <= 0:
            return False
        if ts1 not in self._outstanding:
            self.foreign += 1
            return False
        self._outstanding.remove(ts1)
        rtt_ns = now_ns - ts1
        observed = (ts1 + now_ns - 2 * tc1) / 2.0
        self.last_rtt_ns, self.last_observed_ns = rtt_ns, observed
        if rtt_ns < 0 or rtt_ns >= self.config.max_rtt_s * 1e9:
            self.high_rtt += 1
            return False
        if self.converged and abs(observed - self.offset_ns) > self.config.max_deviation_s * 1e9:
            self.high_deviation += 1
            self._deviation_run += 1
            if self._deviation_run > self.config.max_high_deviation:
                self.resets += 1
                self.reset()
            return False
        self._add_sample(observed)
        self._deviation_run = 0
        return True

    def _add_sample(self, observed):
        if self.samples == 0:
            self.offset_ns, self.skew_ns = observed, 0.0
        else:
            alpha, beta = self._gains()
            previous = self.offset_ns
            self.offset_ns = alpha * observed + (1.0 - alpha) * (self.offset_ns + self.skew_ns)
            self.skew_ns = beta * (self.offset_ns - previous) + (1.0 - beta) * self.skew_ns
        self.samples += 1

    def _gains(self):
        """PX4's sigmoid schedule from the initial to the final gains over the window."""
        if self.converged:
            return ALPHA_FINAL, BETA_FINAL
        progress = self.samples / self.config.convergence_samples
        p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
        return (p * ALPHA_FINAL + (1.0 - p) * ALPHA_INITIAL,
                p * BETA_FINAL + (1.0 - p) * BETA_INITIAL)

    def sync_stamp(self, remote_ns, now_ns):
        """PX4's ``sync_stamp``: a remote stamp (ns) -> local ns; ``now_ns`` if not converged."""
        if not self.converged:
            return int(now_ns)
        return int(round(int(remote_ns) + self.offset_ns))

    def status(self):
        """The estimator's state as a flat dict (for diagnostics and tests)."""
        return {'timesync_converged': self.converged, 'timesync_samples': self.samples,
                'timesync_offset_s': self.offset_s,
                'timesync_rtt_s': None if self.last_rtt_ns is None else self.last_rtt_ns * 1e-9,
                'timesync_high_rtt': self.high_rtt,
                'timesync_high_deviation': self.high_deviation,
                'timesync_foreign': self.foreign, 'timesync_resets': self.resets}
