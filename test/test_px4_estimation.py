"""The pure parts of PX4's behaviour: the TIMESYNC filter and EKF2's EV checks and fusion."""

import math

import numpy as np
import pytest

from dq_nmpc_ros.mavlink.timesync import TimesyncConfig, TimesyncEstimator, timesync_answer
from dq_nmpc_ros.simulation.px4_vision import Ekf2VisionConfig, VisionFusion, VisionSample

MS = 1_000_000  # ns
UNKNOWN = (math.nan,) + (0.0,) * 20


def _round_trip(estimator, now_ns, offset_ns, rtt_ns):
    """A request at ``now_ns``, answered by a remote clock ``local - offset`` mid-way."""
    ts1 = estimator.request(now_ns)
    tc1 = now_ns + rtt_ns // 2 - offset_ns
    return estimator.on_answer(tc1, ts1, now_ns + rtt_ns)


def test_timesync_answer_and_filter():
    assert timesync_answer(0, 123, 456) == (456, 123)
    assert timesync_answer(7, 123, 456) is None  # an answer, not a request
    estimator = TimesyncEstimator(TimesyncConfig(convergence_samples=20))
    offset = -3_000_000_000_000  # local - remote: the remote clock is 3000 s ahead
    for k in range(30):
        assert _round_trip(estimator, k * 100 * MS, offset, 2 * MS)
    assert estimator.converged and estimator.offset_ns == pytest.approx(offset, abs=1e3)
    assert estimator.sync_stamp(5 * MS, now_ns=0) == 5 * MS + offset
    # Slow round trips are not used; answers to requests we never sent are counted.
    assert not _round_trip(estimator, 4000 * MS, offset, 15 * MS)
    assert estimator.high_rtt == 1
    assert not estimator.on_answer(10, 999, 5000 * MS) and estimator.foreign == 1
    # A clock jump on the other side: ignored at first, then (> 10 in a row) a reset.
    for k in range(11):
        assert not _round_trip(estimator, (5000 + k) * MS, offset + 10**9, 2 * MS)
    assert estimator.resets == 1 and not estimator.converged
    assert estimator.sync_stamp(5 * MS, now_ns=77) == 77  # PX4: receipt time until converged


def _sample(time_s, position_ned=(0.0, 0.0, -2.0), **fields):
    values = dict(frame_id=1, child_frame_id=12, estimator_type=2, quality=0,
                  q_ned_frd=(math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)),
                  velocity=(0.0, 0.0, 0.0))
    values.update(fields)
    return VisionSample(time_s, values['frame_id'], values['child_frame_id'],
                        values['estimator_type'], values['quality'], position_ned,
                        values['q_ned_frd'], values['velocity'], UNKNOWN, UNKNOWN)


def _run(fusion, samples_at, truth, start_s, duration_s, dt=0.01):
    """Record ``truth`` every ``dt`` s from ``start_s``; submit ``samples_at(t)`` (None: none)."""
    reasons = []
    for k in range(int(round(duration_s / dt))):
        t = start_s + k * dt
        fusion.record_truth(t, truth)
        sample = samples_at(t)
        if sample is not None:
            reasons.append(fusion.submit(sample))
        fusion.update(t)
    return reasons


def test_ev_fusion_gates_and_reset():
    truth = np.array([0.0, 0.0, 2.0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)  # ENU yaw 0
    fusion = VisionFusion(Ekf2VisionConfig())
    # Consistent EV (2 m up, facing east = ENU yaw 0): fused, no offset.
    reasons = _run(fusion, lambda t: _sample(t) if round(t * 100) % 3 == 0 else None, truth,
                   0.0, 1.0)
    assert set(reasons) == {None} and fusion.counts['fused'] == len(reasons)
    assert np.allclose(fusion.estimate(truth), truth, atol=1e-6)
    # EV jumps 1 m north (10 σ): rejected by the gate for 1 s, then reset to it.
    _run(fusion, lambda t: _sample(t, position_ned=(1.0, 0.0, -2.0)), truth, 1.0, 1.3)
    assert fusion.counts['innovation'] > 90 and fusion.counts['resets'] >= 1
    jump = fusion.estimate(truth)[1]  # north = ENU y
    assert jump == pytest.approx(1.0, abs=0.05)
    # A velocity in an unsupported frame is dropped (counted), the pose is still used.
    fusion.submit(_sample(10.0, child_frame_id=8))
    fusion.record_truth(10.0, truth)
    fusion.update(10.0)
    assert fusion.counts['velocity_frame'] == 1


def test_ev_delay_compensation_uses_the_state_at_the_sample_time():
    fusion = VisionFusion(Ekf2VisionConfig(ev_delay_ms=50.0))
    state = np.array([0.0, 0.0, 2.0, 1.0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=float)  # 1 m/s east
    for k in range(200):
        t = k * 0.01
        moving = state.copy()
        moving[0] = t  # x = t
        fusion.record_truth(t, moving)
        if k % 3 == 0 and t >= 0.05:
            # The camera saw the vehicle 50 ms before the stamp (EKF2_EV_DELAY): x = t - 0.05.
            fusion.submit(_sample(t, position_ned=(0.0, t - 0.05, -2.0),
                                  velocity=(0.0, 1.0, 0.0), child_frame_id=1))
        fusion.update(t)
    assert fusion.counts['innovation'] == 0
    assert abs(fusion.offset[0]) < 0.01, fusion.offset  # no lag turned into an offset
