"""QoS of recorded topics, as rosbag2 (Jazzy) handles it.

- Stored: metadata.yaml (version 9) holds, per topic, ``offered_qos_profiles``: the profile
  of every publisher seen when the recorder subscribed (from the graph,
  ``get_publishers_info_by_topic``), as a list of mappings with policy names
  (``history: unknown``, ``depth: 0`` (DDS does not announce them), ``reliability:
  reliable``, ``durability: transient_local``, durations as ``{sec, nsec}``, infinite as
  ``{sec: 9223372036, nsec: 854775807}``). :func:`to_bag` / :func:`from_bag` convert between
  rclpy's ``QoSProfile`` and rosbags' ``Qos`` (which writes that format).
- Recording (:func:`request_for_offers`, rosbag2's ``adapt_request_to_offers``): reliable if
  every publisher offers reliable, else best effort; transient local if every publisher
  offers it (so latched messages published before the recorder started are received), else
  volatile. Reliable subscriptions keep all samples (a burst is never dropped by the
  recorder's queue); best-effort ones keep the last :data:`RECORD_DEPTH`.
- Playback (:func:`offer_for_recorded`, rosbag2's ``adapt_offer_to_recorded_offers``): the
  recorded profile when all publishers offered the same reliability, durability, deadline and
  liveliness; otherwise (or with none recorded) reliable, volatile. History: keep last
  :data:`PLAY_DEPTH`, or 1 for transient local (a late joiner gets the latest message, as
  from a latched publisher).
"""

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy,
)

RECORD_DEPTH = 100
PLAY_DEPTH = 100
_NS = 1_000_000_000


#: QoS policies (enums matched by member name) and durations of a profile, both sides.
_POLICIES = ('history', 'reliability', 'durability', 'liveliness')
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')


def _time_to_bag(duration):
    from rosbags.interfaces import QosTime
    ns = int(duration.nanoseconds)
    return QosTime(sec=ns // _NS, nsec=ns % _NS)


def _time_from_bag(value):
    return Duration(nanoseconds=int(value.sec) * _NS + int(value.nsec))


def to_bag(profile):
    """Rclpy ``QoSProfile`` -> rosbags ``Qos`` (policies matched by name)."""
    from rosbags import interfaces
    enums = dict(zip(_POLICIES, (interfaces.QosHistory, interfaces.QosReliability,
                                 interfaces.QosDurability, interfaces.QosLiveliness)))
    fields = {name: enums[name][getattr(profile, name).name] for name in _POLICIES}
    fields.update({name: _time_to_bag(getattr(profile, name)) for name in _DURATIONS})
    return interfaces.Qos(depth=int(profile.depth), avoid_ros_namespace_conventions=bool(
        profile.avoid_ros_namespace_conventions), **fields)


def from_bag(qos):
    """Rosbags ``Qos`` -> rclpy ``QoSProfile`` (history and depth as recorded, depth >= 1)."""
    enums = dict(zip(_POLICIES, (HistoryPolicy, ReliabilityPolicy, DurabilityPolicy,
                                 LivelinessPolicy)))
    fields = {name: enums[name][getattr(qos, name).name] for name in _POLICIES}
    fields.update({name: _time_from_bag(getattr(qos, name)) for name in _DURATIONS})
    return QoSProfile(depth=max(int(qos.depth), 1), avoid_ros_namespace_conventions=bool(
        qos.avoid_ros_namespace_conventions), **fields)


def request_for_offers(offers):
    """The recorder's subscription QoS for publishers offering ``offers`` (QoSProfiles)."""
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                   for o in offers)
    durability = DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE
    if reliable:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=durability)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=durability)


def _compatibility(profile):
    return (profile.reliability, profile.durability, profile.deadline.nanoseconds,
            profile.liveliness, profile.liveliness_lease_duration.nanoseconds)


def offer_for_recorded(recorded):
    """The player's publisher QoS for a topic recorded with ``recorded`` (QoSProfiles)."""
    if not recorded or len({_compatibility(p) for p in recorded}) > 1:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PLAY_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    first = recorded[0]
    latched = first.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latched else PLAY_DEPTH,
                      reliability=first.reliability, durability=first.durability,
                      deadline=first.deadline, lifespan=first.lifespan,
                      liveliness=first.liveliness,
                      liveliness_lease_duration=first.liveliness_lease_duration)
