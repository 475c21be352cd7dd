"""BridgeConfig: the MAVLink link and PX4 bridge settings (config/bridge.yaml, ``px4_bridge``)."""

import dataclasses

from dq_nmpc_ros.common.config_io import ConfigBase, require, require_finite
from dq_nmpc_ros.mavlink.thrust_map import ThrustMapConfig

#: URL schemes :class:`dq_nmpc_ros.mavlink.link.MavlinkLink` accepts.
URL_SCHEMES = ('serial', 'udpin', 'udpout', 'tcp')


@dataclasses.dataclass(frozen=True)
class BridgeConfig(ConfigBase):
    """Settings of the MAVLink link to a PX4 autopilot. Times in s, rates in Hz.

    The default URL listens on loopback port 14540, where PX4 SITL sends its
    offboard-API stream; use ``udpin:0.0.0.0:14540`` to accept a remote autopilot,
    ``serial:/dev/ttyACM0:921600`` for a serial link, ``udpout:host:port`` or
    ``tcp:host:port`` to connect out. Our identity is the companion computer of
    the vehicle's system: same system id (1), component 191 (ONBOARD_COMPUTER).
    """

    #: MAVLink URL: serial:DEVICE:BAUD, udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT.
    url: str = 'udpin:127.0.0.1:14540'
    #: Our own system and component ids.
    source_system: int = 1
    source_component: int = 191
    #: The autopilot's ids; messages from other systems are ignored and counted.
    target_system: int = 1
    target_component: int = 1
    #: Our companion HEARTBEAT rate.
    heartbeat_rate_hz: float = 1.0
    #: No autopilot HEARTBEAT for this long => link lost.
    link_loss_timeout_s: float = 3.0
    #: No controller command for this long => the bridge stops forwarding setpoints.
    setpoint_timeout_s: float = 0.2
    #: Setpoints are streamed at least this long (> 2 Hz) before OFFBOARD is requested.
    pre_offboard_stream_s: float = 1.0
    #: Rate of ODOMETRY (vision) forwarded to PX4's EKF2, in [30, 50] Hz.
    odometry_rate_hz: float = 30.0
    #: Newtons <-> normalized thrust.
    thrust_map: ThrustMapConfig = dataclasses.field(default_factory=ThrustMapConfig)
    #: MAVLink 2 signing key file (32 raw bytes or 64 hex characters); '' = signing off.
    signing_key_file: str = ''
    #: How long a COMMAND_LONG waits for its COMMAND_ACK.
    command_ack_timeout_s: float = 1.0
    #: STATUSTEXT messages kept (oldest dropped first).
    statustext_history: int = 50

    def validate(self):
        """Raise ValueError for a bad URL, id, rate or timeout, naming it."""
        scheme = self.url.split(':', 1)[0]
        require(scheme in URL_SCHEMES and ':' in self.url,
                f'url must start with one of {[s + ":" for s in URL_SCHEMES]}, got {self.url!r}')
        for name in ('source_system', 'target_system'):
            value = getattr(self, name)
            require(1 <= value <= 255, f'{name} must be in [1, 255], got {value}')
        for name in ('source_component', 'target_component'):
            value = getattr(self, name)
            require(0 <= value <= 255, f'{name} must be in [0, 255], got {value}')
        for name in ('heartbeat_rate_hz', 'link_loss_timeout_s', 'setpoint_timeout_s',
                     'pre_offboard_stream_s', 'odometry_rate_hz', 'command_ack_timeout_s'):
            value = getattr(self, name)
            require_finite(name, value)
            require(value > 0.0, f'{name} must be positive, got {value}')
        require(self.pre_offboard_stream_s >= 1.0,
                f'pre_offboard_stream_s must be >= 1 s (PX4 needs a stream first), '
                f'got {self.pre_offboard_stream_s}')
        require(30.0 <= self.odometry_rate_hz <= 50.0,
                f'odometry_rate_hz must be in [30, 50] Hz (EKF2 vision), got '
                f'{self.odometry_rate_hz}')
        require(self.link_loss_timeout_s > 1.0 / self.heartbeat_rate_hz,
                f'link_loss_timeout_s = {self.link_loss_timeout_s} must exceed one heartbeat '
                f'period ({1.0 / self.heartbeat_rate_hz} s)')
        require(self.statustext_history >= 1,
                f'statustext_history must be >= 1, got {self.statustext_history}')
