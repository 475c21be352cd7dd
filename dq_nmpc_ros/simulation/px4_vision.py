"""px4_sim's EKF2 external-vision (EV) path: PX4's checks on ODOMETRY, then a fused estimate.

What PX4 does, and px4_sim with it (PX4 main: ``mavlink_receiver.cpp`` handle_message_odometry,
``ekf2`` EV control and its observation buffer):

- ``frame_id`` must be MAV_FRAME_LOCAL_NED or MAV_FRAME_LOCAL_FRD, else the message is dropped
  (``frame``). px4_sim has no compass, so LOCAL_FRD is taken as aligned with NED;
- ``estimator_type`` VISION, VIO or UNKNOWN (legacy) reaches EKF2; MOCAP goes to a topic EKF2
  does not fuse, anything else is refused (``estimator_type``);
- the velocity is in ``child_frame_id``: BODY_FRD, LOCAL_NED or LOCAL_FRD; another frame drops
  the velocity only (``velocity_frame``, the pose is still used);
- ``quality`` below ``EKF2_EV_QMIN`` (when > 0) is refused (``quality``); non-finite pose or a
  degenerate quaternion too (``invalid``);
- the sample time (the stamp after PX4's timesync conversion) minus ``EKF2_EV_DELAY`` must be
  newer than the newest buffered sample (``out_of_order``); a sample is fused when the fusion
  horizon (now - ``EKF2_EV_DELAY``) reaches it and dropped if the horizon is more than 0.1 s past
  it (EKF2's ring buffer; ``too_old``). A stamp in the future waits in the buffer (and makes
  the samples behind it out of order), as in EKF2;
- innovations beyond ``EKF2_EVP_GATE`` / ``EKF2_EVV_GATE`` standard deviations are not fused
  (``innovation``); rejected for more than 1 s (EKF2's no-aid timeout) the state is reset to
  the measurement (``resets``).

The fusion: px4_sim's IMU is perfect (the plant's true motion), so EKF2's error state reduces
to an offset between the true state and the estimate: position (3), velocity (3) and yaw (1).
Each is a scalar Kalman filter with a random-walk process noise: the estimate is
``truth + offset``, and a fused sample pulls the offset toward ``measurement - truth(t)``, with
``truth(t)`` taken from a short history at the sample's (delay-compensated) time. So the vehicle
flies on what EV reports, with EKF2's gates, and without EV the estimate stays where it was.
Bits of ``EKF2_EV_CTRL``: 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw.
"""

import collections
import dataclasses
import math

import numpy as np

from dq_nmpc_ros.algebra import quat_from_axis_angle, quat_multiply, yaw_of
from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.mavlink import frames

#: MAVLink MAV_FRAME / MAV_ESTIMATOR_TYPE values used here.
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD = 1, 12, 20
ESTIMATOR_UNKNOWN, ESTIMATOR_VISION, ESTIMATOR_VIO, ESTIMATOR_MOCAP = 0, 2, 3, 6
POSE_FRAMES = (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD)
VELOCITY_FRAMES = (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD)
FUSED_ESTIMATORS = (ESTIMATOR_UNKNOWN, ESTIMATOR_VISION, ESTIMATOR_VIO)
#: EKF2's observation buffer drops samples this far behind the fusion horizon (s).
BUFFER_MAX_AGE_S = 0.1
#: Innovations rejected for longer than this reset the state to the measurement (s).
NO_AID_TIMEOUT_S = 1.0
#: Random-walk densities of the offsets (per s): position m², velocity (m/s)², yaw rad².
OFFSET_RANDOM_WALK = (1e-3, 1e-2, 1e-4)
#: Upper-triangular covariance indices of the diagonal (x, y, z, roll, pitch, yaw).
_DIAGONAL = (0, 6, 11, 15, 18, 20)
REJECTIONS = ('frame', 'estimator_type', 'quality', 'invalid', 'out_of_order', 'too_old',
              'innovation', 'velocity_frame')


@dataclasses.dataclass(frozen=True)
class Ekf2VisionConfig(ConfigBase):
    """EKF2's EV parameters (PX4 names, PX4 defaults); noise as standard deviations."""

    #: EKF2_EV_CTRL bits: 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw.
    ev_ctrl: int = 15
    #: EKF2_EV_DELAY (ms): EV measurement delay behind its stamp.
    ev_delay_ms: float = 0.0
    #: EKF2_EV_QMIN: minimum ODOMETRY quality (0 accepts every quality).
    ev_qmin: int = 0
    #: EKF2_EV_NOISE_MD: 0 = the message's covariance (floored by the noises below), 1 = noises.
    ev_noise_md: int = 0
    #: EKF2_EVP_NOISE (m), EKF2_EVV_NOISE (m/s), EKF2_EVA_NOISE (rad).
    evp_noise: float = 0.1
    evv_noise: float = 0.1
    eva_noise: float = 0.05
    #: EKF2_EVP_GATE / EKF2_EVV_GATE: innovation gates (standard deviations).
    evp_gate: float = 5.0
    evv_gate: float = 3.0

    def validate(self):
        """Raise ValueError naming an out-of-range parameter."""
        require(0 <= self.ev_ctrl <= 15, f'ev.ev_ctrl must be in [0, 15], got {self.ev_ctrl}')
        require_finite('ev.ev_delay_ms', self.ev_delay_ms, self.evp_noise, self.evv_noise,
                       self.eva_noise, self.evp_gate, self.evv_gate)
        require(0.0 <= self.ev_delay_ms <= 300.0,
                f'ev.ev_delay_ms must be in [0, 300] ms (EKF2_EV_DELAY), got {self.ev_delay_ms}')
        require(0 <= self.ev_qmin <= 100, f'ev.ev_qmin must be in [0, 100], got {self.ev_qmin}')
        require(self.ev_noise_md in (0, 1),
                f'ev.ev_noise_md must be 0 or 1, got {self.ev_noise_md}')
        for name in ('evp_noise', 'evv_noise', 'eva_noise', 'evp_gate', 'evv_gate'):
            value = getattr(self, name)
            require(value > 0.0, f'ev.{name} must be positive, got {value}')


@dataclasses.dataclass
class VisionSample:
    """One ODOMETRY as EKF2 sees it: MAVLink NED/FRD fields; ``time_s`` the local sample time."""

    time_s: float
    frame_id: int
    child_frame_id: int
    estimator_type: int
    quality: int
    position_ned: tuple
    q_ned_frd: tuple
    velocity: tuple
    pose_covariance: tuple
    velocity_covariance: tuple


def _wrap(angle):
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class VisionFusion:
    """The EV checks and the offset filter of the module docstring.

    ``VisionFusion(config)``. Per step: :meth:`record_truth` (local time s, true state (13,)
    ENU/FLU), :meth:`update` (fuse what is due); per ODOMETRY: :meth:`submit`. :meth:`estimate`
    turns a true state into the estimate. ``counts``: ``received``, ``fused`` and each of
    :data:`REJECTIONS`; ``resets``.
    """

    def __init__(self, config=None):
        self.config = config if config is not None else Ekf2VisionConfig()
        self.delay_s = self.config.ev_delay_ms * 1e-3
        self.counts = dict.fromkeys(('received', 'fused', 'resets') + REJECTIONS, 0)
        self.offset = np.zeros(7)  # position ENU (3), velocity ENU (3), yaw (1)
        self.variance = np.array([0.01] * 3 + [0.01] * 3 + [0.01])
        self._history = collections.deque()
        self._buffer = collections.deque()
        self._newest_s = -math.inf
        self._last_fused_s = np.full(7, -math.inf)
        self._last_time_s = None
        self.last_fused_time_s = None

    # -- inputs ------------------------------------------------------------------------------

    def record_truth(self, time_s, state):
        """Remember the true state (13,) at local time ``time_s`` (s) for delayed samples."""
        if self._last_time_s is not None:
            dt = max(time_s - self._last_time_s, 0.0)
            walk = np.repeat(OFFSET_RANDOM_WALK, (3, 3, 1))
            self.variance = self.variance + walk * dt
        self._last_time_s = time_s
        self._history.append((time_s, np.array(state, dtype=float)))
        horizon = time_s - self.delay_s - 2.0 * BUFFER_MAX_AGE_S
        while len(self._history) > 2 and self._history[1][0] < horizon:
            self._history.popleft()

    def submit(self, sample):
        """Check one :class:`VisionSample`; buffer it. Returns the rejection reason or None."""
        self.counts['received'] += 1
        reason = self._check(sample)
        if reason is not None:
            self.counts[reason] += 1
            return reason
        t_eff = sample.time_s - self.delay_s
        if t_eff <= self._newest_s:
            self.counts['out_of_order'] += 1
            return 'out_of_order'
        self._newest_s = t_eff
        self._buffer.append((t_eff, sample))
        return None

    def _check(self, sample):
        c = self.config
        if sample.frame_id not in POSE_FRAMES:
            return 'frame'
        if sample.estimator_type not in FUSED_ESTIMATORS:
            return 'estimator_type'
        if c.ev_qmin > 0 and sample.quality < c.ev_qmin:
            return 'quality'
        values = list(sample.position_ned) + list(sample.q_ned_frd)
        if not all(math.isfinite(v) for v in values) or \
                float(np.linalg.norm(sample.q_ned_frd)) < 0.5:
            return 'invalid'
        return None

    # -- fusion ------------------------------------------------------------------------------

    def update(self, now_s):
        """Fuse the buffered samples the horizon (``now_s`` - EV delay) has reached."""
        horizon = now_s - self.delay_s
        while self._buffer and self._buffer[0][0] <= horizon:
            t_eff, sample = self._buffer.popleft()
            if horizon - t_eff > BUFFER_MAX_AGE_S:
                self.counts['too_old'] += 1
                continue
            truth = self._truth_at(t_eff)
            if truth is not None:
                self._fuse(sample, truth, t_eff)

    def _truth_at(self, time_s):
        """The recorded true state nearest ``time_s`` (None if nothing is recorded)."""
        if not self._history:
            return None
        return min(self._history, key=lambda item: abs(item[0] - time_s))[1]

    def _fuse(self, sample, truth, t_eff):
        c = self.config
        q = np.asarray(sample.q_ned_frd, dtype=float)
        q = q / np.linalg.norm(q)
        velocity_frame_ok = sample.child_frame_id in VELOCITY_FRAMES
        velocity = sample.velocity if velocity_frame_ok else (0.0, 0.0, 0.0)
        position, q_enu, velocity_enu, _ = frames.odometry_to_enu_flu(
            sample.position_ned, q, velocity, (0.0, 0.0, 0.0),
            velocity_in_body=sample.child_frame_id == MAV_FRAME_BODY_FRD)
        measured = np.concatenate([position, velocity_enu, [yaw_of(q_enu)]])
        true = np.concatenate([truth[0:3], truth[3:6], [yaw_of(truth[6:10])]])
        noise = self._noise(sample)
        gates = np.array([c.evp_gate] * 3 + [c.evv_gate] * 3 + [c.evp_gate])
        used = np.array([c.ev_ctrl & 1] * 2 + [c.ev_ctrl & 2] + [c.ev_ctrl & 4] * 3
                        + [c.ev_ctrl & 8], dtype=bool)
        vel_finite = all(math.isfinite(v) for v in velocity)
        if not velocity_frame_ok or not vel_finite:
            if c.ev_ctrl & 4:
                self.counts['velocity_frame' if not velocity_frame_ok else 'invalid'] += 1
            used[3:6] = False
        fused_any = rejected_any = False
        for i in np.flatnonzero(used):
            innovation = measured[i] - (true[i] + self.offset[i])
            if i == 6:
                innovation = _wrap(innovation)
            s = self.variance[i] + noise[i] ** 2
            if innovation * innovation > gates[i] ** 2 * s:
                rejected_any = True
                if t_eff - self._last_fused_s[i] > NO_AID_TIMEOUT_S:
                    self.offset[i] += innovation  # reset to the measurement
                    self.variance[i] = noise[i] ** 2
                    self._last_fused_s[i] = t_eff
                    self.counts['resets'] += 1
                continue
            gain = self.variance[i] / s
            self.offset[i] += gain * innovation
            self.variance[i] *= 1.0 - gain
            self._last_fused_s[i] = t_eff
            fused_any = True
        if rejected_any:
            self.counts['innovation'] += 1
        if fused_any:
            self.counts['fused'] += 1
            self.last_fused_time_s = t_eff

    def _noise(self, sample):
        """Standard deviations (7,): position, velocity, yaw; EKF2_EV_NOISE_MD rules."""
        c = self.config
        floor = np.array([c.evp_noise] * 3 + [c.evv_noise] * 3 + [c.eva_noise])
        if c.ev_noise_md == 1:
            return floor
        pose = [sample.pose_covariance[k] for k in _DIAGONAL]
        vel = [sample.velocity_covariance[k] for k in _DIAGONAL[:3]]
        variances = np.array(pose[:3] + vel + [pose[5]], dtype=float)
        stds = np.sqrt(np.where(np.isfinite(variances) & (variances > 0.0), variances, 0.0))
        return np.maximum(stds, floor)

    # -- output ------------------------------------------------------------------------------

    def estimate(self, state):
        """The estimate (13,) ENU/FLU of a true state: truth + offsets (rates are true)."""
        state = np.array(state, dtype=float)
        state[0:3] += self.offset[0:3]
        state[3:6] += self.offset[3:6]
        yaw = quat_from_axis_angle([0.0, 0.0, 1.0], self.offset[6])
        state[6:10] = quat_multiply(yaw, state[6:10])
        return state

    def status(self):
        """Counters and offsets as a flat dict: ``ev_<name>`` ints, ``ev_offset_*`` floats."""
        values = {f'ev_{name}': count for name, count in self.counts.items()}
        values.update({'ev_offset_x_m': float(self.offset[0]),
                       'ev_offset_y_m': float(self.offset[1]),
                       'ev_offset_z_m': float(self.offset[2]),
                       'ev_offset_yaw_rad': float(self.offset[6])})
        return values
