"""rosbag2 files without rosbag2_py: record, play and inspect with ``rosbags`` and rclpy.

Command line (``python -m dq_nmpc_ros.tools.bag ...``; exit code 2: bad arguments or bag paths)::

    record OUT_DIR --topics odom reference/trajectory [--duration S] [--storage mcap|sqlite3]
           [--types topic=pkg/msg/Type ...]
    play BAG_DIR [--rate FACTOR] [--remap old:=new ...] [--topics ...] [--start-delay S]
         [--wait-for-subscribers N] [--wait-timeout S] [--clock [HZ]]
    info BAG_DIR
    replay BAG_DIR [--params FILE] [--controller dq|baseline] [--json FILE] [--plot FILE]
           [--expect FILE|recorded] [--tolerance X] [--record-expectation FILE] [--live]

``replay`` runs a flight's odometry and reference through the controller offline (or, with
``--live``, through a controller process) and compares its commands with the recorded ones:
:mod:`dq_nmpc_ros.tools.replay` (its own exit codes: 1 also for a missing topic or a replay
that parts from ``--expect``).

Recording stamps messages with their receive time (wall clock, ns) and keeps each topic's QoS
as rosbag2 does (metadata.yaml ``offered_qos_profiles``; the rules in
:mod:`dq_nmpc_ros.ros.bag_qos`); playback offers the recorded QoS and, with ``--clock``,
publishes ``/clock`` for nodes with ``use_sim_time``. Reading and writing bag files:
:mod:`dq_nmpc_ros.tools.bag_files`.
"""

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

from dq_nmpc_ros.tools.replay import cli as replay_cli
from dq_nmpc_ros.tools.bag_files import (
    STORAGES, BagError, BagWriter, bag_info, format_info, full_topic, message_class, read_raw,
    recorded_qos,
)

#: How often (s) the recorder looks for the publishers of topics it does not record yet.
GRAPH_CHECK_PERIOD_S = 0.1
#: The recorder's loop wakes at least this often (s) to check for a stop and new topics.
WAKE_PERIOD_S = 0.05
#: At most this many queued messages of a topic are taken after each callback.
DRAIN_PER_CALLBACK = 50
#: At most this many queued messages are taken after the stop.
DRAIN_LIMIT = 100_000
#: ``play --clock`` without a value: /clock at this rate (Hz), as ``ros2 bag play --clock``.
DEFAULT_CLOCK_HZ = 40.0


class _StopFlag:
    """SIGINT/SIGTERM set a flag instead of raising (installed only in the main thread)."""

    def __init__(self):
        self.event = threading.Event()
        self.signal = None
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.signal = signum
        self.event.set()

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False


def _ros_context():
    """A fresh rclpy context initialised without rclpy's own signal handlers."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    return context


def _parse_types(items):
    types = {}
    for item in items or ():
        topic, sep, typename = item.partition('=')
        if not sep or not topic or typename.count('/') != 2:
            raise ValueError(f'--types entries are topic=pkg/msg/Type, got {item!r}')
        types[full_topic(topic)] = typename
    return types


def record(out_dir, topics, duration=None, storage='mcap', types=None, out=sys.stdout,
           stop_event=None):
    """Record ``topics`` from the live ROS graph into a new bag ``out_dir``.

    A topic is subscribed (raw bytes) once a publisher of it is discovered, with the QoS
    that rosbag2 requests for the publishers' offers (:func:`~dq_nmpc_ros.ros.bag_qos.
    request_for_offers`: reliable and keep-all if every publisher is reliable, transient
    local if every publisher is, so latched messages published before the recorder started
    are recorded); the offers go to metadata.yaml (``offered_qos_profiles``). The type comes
    from ``types`` (``{topic: 'pkg/msg/Type'}``) or from the graph. Publishers that appear
    later are matched if compatible; their QoS is not added. Each message is written with
    its receive time (``time.time_ns()``). Stops after ``duration`` seconds (None: no
    limit), on SIGINT/SIGTERM, or when ``stop_event`` is set; the bag is always closed
    (topics of ``types`` never published are registered without QoS). Returns
    ``{topic: count}``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from dq_nmpc_ros.ros.bag_qos import request_for_offers
    from dq_nmpc_ros.ros.qos import QUIET_SUBSCRIPTION_EVENTS
    from dq_nmpc_ros.ros.queued import take_queued

    wanted = [full_topic(t) for t in topics]
    if not wanted:
        raise ValueError('record needs at least one topic')
    if duration is not None and not duration > 0:
        raise ValueError(f'duration must be > 0 s, got {duration!r}')
    known_types = dict(types or {})
    writer = BagWriter(out_dir, storage)
    context = _ros_context()
    node = executor = None
    subscriptions = {}
    try:
        node = rclpy.create_node('dq_nmpc_bag_record', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def subscribe(topic, typename, offers):
            writer.add_topic(topic, typename, offered_qos=offers)
            request = request_for_offers(offers)

            def callback(data, topic=topic, typename=typename):
                writer.write(topic, typename, time.time_ns(), data)
                # The rest of the topic's queue in the same wake-up: each executor wait costs
                # more than a message, and a wait takes one message per subscription.
                for _ in range(DRAIN_PER_CALLBACK):
                    queued = take_queued(subscriptions.get(topic))
                    if queued is None:
                        return
                    writer.write(topic, typename, time.time_ns(), queued)
            subscriptions[topic] = node.create_subscription(
                message_class(typename), topic, callback, request, raw=True,
                event_callbacks=QUIET_SUBSCRIPTION_EVENTS)
            print(f'recording {topic} [{typename}] ({request.reliability.name.lower()}, '
                  f'{request.durability.name.lower()})', file=out, flush=True)

        # Wakes the loop below (stop, duration, graph); a spin_once timeout would build a
        # timer on every wait instead, the recorder's largest cost at 2 kHz of messages.
        node.create_timer(WAKE_PERIOD_S, lambda: None)
        print(f'recording to {out_dir}', file=out, flush=True)
        start = time.monotonic()
        next_graph_check = start
        with _StopFlag() as flag:
            stop = stop_event or flag.event
            while not (stop.is_set() or flag.event.is_set()):
                now = time.monotonic()
                if duration is not None and now - start >= duration:
                    break
                if len(subscriptions) < len(wanted) and now >= next_graph_check:
                    graph = dict(node.get_topic_names_and_types())
                    for topic in wanted:
                        if topic in subscriptions:
                            continue
                        offers = [i.qos_profile for i in node.get_publishers_info_by_topic(topic)]
                        typename = known_types.get(topic) or (graph.get(topic) or [None])[0]
                        if offers and typename:
                            subscribe(topic, typename, offers)
                    next_graph_check = now + GRAPH_CHECK_PERIOD_S
                executor.spin_once()
            # Take what is already queued before closing (bounded: a topic may keep sending).
            for _ in range(DRAIN_LIMIT):
                before = sum(writer.counts.values())
                executor.spin_once(timeout_sec=0.0)
                if sum(writer.counts.values()) == before:
                    break
    finally:
        for topic, typename in known_types.items():
            if topic in wanted and not writer.has_topic(topic):
                writer.add_topic(topic, typename)
        writer.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
    missing = [t for t in wanted if t not in subscriptions]
    for topic in wanted:
        print(f'  {topic}: {writer.counts.get(topic, 0)} messages', file=out, flush=True)
    if missing:
        print(f'never seen (no publisher discovered): {missing}', file=out, flush=True)
    return {topic: writer.counts.get(topic, 0) for topic in wanted}


def _parse_remaps(items):
    remaps = {}
    for item in items or ():
        old, sep, new = item.partition(':=')
        if not sep or not old or not new:
            raise ValueError(f'--remap entries are old:=new, got {item!r}')
        remaps[full_topic(old)] = full_topic(new)
    return remaps


class _Clock:
    """``/clock`` of a playback: the bag time that corresponds to now (see :func:`play`)."""

    def __init__(self, node, rate_hz, rate):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self._msg = Clock()
        # rclpy's and rclcpp's time sources subscribe best effort, keep last 1.
        self._pub = node.create_publisher(Clock, '/clock', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.period_s = 1.0 / rate_hz
        self.rate = rate
        self.anchor = None            # (monotonic, bag ns) once playing
        self.start_ns = None
        self._next = 0.0

    def bag_ns(self):
        if self.anchor is None:
            return self.start_ns
        wall, stamp = self.anchor
        return stamp + int((time.monotonic() - wall) * self.rate * 1e9)

    def publish(self, force=False):
        """Publish the current bag time (at most every period unless ``force``)."""
        now = time.monotonic()
        if self.start_ns is None or (not force and now < self._next):
            return
        self._next = now + self.period_s
        ns = self.bag_ns()
        self._msg.clock.sec, self._msg.clock.nanosec = divmod(ns, 1_000_000_000)
        self._pub.publish(self._msg)


def play(bag_dir, rate=1.0, remaps=None, topics=None, start_delay=0.0,
         wait_for_subscribers=0, wait_timeout=10.0, out=sys.stdout, stop_event=None,
         clock_hz=None):
    """Publish a bag's raw messages with their recorded relative timing divided by ``rate``.

    ``remaps``: ``{old: new}`` topic names; ``topics``: bag topics to play (default all).
    Each topic is published with the QoS its publishers offered when recorded
    (:func:`~dq_nmpc_ros.ros.bag_qos.offer_for_recorded`; reliable, volatile, keep last 100
    when the bag has none). ``clock_hz``: also publish ``/clock`` (rosgraph_msgs/Clock) at
    this rate and before each message: the bag time of the moment (the first message's time
    while waiting, then advancing at ``rate``), so nodes with ``use_sim_time`` follow the
    bag. Waits ``start_delay`` s, and until the publishers together have
    ``wait_for_subscribers`` matched subscriptions (RuntimeError after ``wait_timeout`` s).
    Stops early on SIGINT/SIGTERM or ``stop_event``. Returns ``{topic: published count}``
    (output topic names).
    """
    import rclpy
    from rclpy.duration import Duration

    from dq_nmpc_ros.ros.bag_qos import offer_for_recorded

    if not rate > 0:
        raise ValueError(f'rate must be > 0, got {rate!r}')
    if not start_delay >= 0:
        raise ValueError(f'start_delay must be >= 0 s, got {start_delay!r}')
    if wait_for_subscribers < 0:
        raise ValueError(f'wait_for_subscribers must be >= 0, got {wait_for_subscribers!r}')
    if clock_hz is not None and not 0 < clock_hz <= 1000:
        raise ValueError(f'clock rate must be in (0, 1000] Hz, got {clock_hz!r}')
    remaps = dict(remaps or {})
    info = bag_info(bag_dir)
    selected = info['topics']
    if topics is not None:
        names = [full_topic(t) for t in topics]
        unknown = [t for t in names if t not in selected]
        if unknown:
            raise BagError(f'topics {unknown} are not in {bag_dir} (has {list(selected)})')
        selected = {t: selected[t] for t in names}
    classes = {t: message_class(entry['type']) for t, entry in selected.items()}
    offered = recorded_qos(bag_dir)
    context = _ros_context()
    node = None
    counts = {remaps.get(t, t): 0 for t in selected}
    try:
        node = rclpy.create_node('dq_nmpc_bag_play', context=context)
        publishers = {t: node.create_publisher(classes[t], remaps.get(t, t),
                                               offer_for_recorded(offered.get(t, [])))
                      for t in selected}
        clock = _Clock(node, clock_hz, rate) if clock_hz is not None else None
        if clock is not None:
            clock.start_ns = info['start_ns']
        with _StopFlag() as flag:
            stop = stop_event or flag.event

            def stopped():
                return stop.is_set() or flag.event.is_set()

            def sleep(seconds):
                if clock is not None:
                    clock.publish()
                    seconds = min(seconds, clock.period_s)
                time.sleep(max(0.0, seconds))

            deadline = time.monotonic() + start_delay
            while not stopped() and time.monotonic() < deadline:
                sleep(min(0.05, deadline - time.monotonic()))
            deadline = time.monotonic() + wait_timeout
            while not stopped() and wait_for_subscribers > 0:
                matched = sum(p.get_subscription_count() for p in publishers.values())
                if matched >= wait_for_subscribers:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f'only {matched} of {wait_for_subscribers} subscribers '
                                       f'matched within {wait_timeout} s')
                sleep(0.02)
            print(f'playing {bag_dir} at rate {rate}'
                  f'{f" with /clock at {clock_hz:g} Hz" if clock else ""}', file=out,
                  flush=True)
            start_wall = None
            for topic, _typename, stamp, data in read_raw(bag_dir, list(selected)):
                if stopped():
                    break
                if start_wall is None:
                    start_wall, start_stamp = time.monotonic(), stamp
                    if clock is not None:
                        clock.anchor = (start_wall, stamp)
                target = start_wall + (stamp - start_stamp) / 1e9 / rate
                while not stopped():
                    remaining = target - time.monotonic()
                    if remaining <= 0:
                        break
                    sleep(min(remaining, 0.05))
                if stopped():
                    break
                if clock is not None:
                    clock.publish(force=True)
                publishers[topic].publish(data)
                counts[remaps.get(topic, topic)] += 1
            for publisher in publishers.values():
                publisher.wait_for_all_acked(Duration(seconds=2.0))
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
    for topic, count in counts.items():
        print(f'  {topic}: {count} messages', file=out, flush=True)
    return counts


def _parser():
    parser = argparse.ArgumentParser(prog='python -m dq_nmpc_ros.tools.bag', description=__doc__
                                     .split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    rec = sub.add_parser('record', help='record live topics into a new bag')
    rec.add_argument('out_dir', type=Path)
    rec.add_argument('--topics', nargs='+', required=True)
    rec.add_argument('--duration', type=float, default=None, help='seconds (default: no limit)')
    rec.add_argument('--storage', choices=STORAGES, default='mcap')
    rec.add_argument('--types', nargs='+', default=[], metavar='TOPIC=PKG/msg/TYPE')
    ply = sub.add_parser('play', help='publish a bag')
    ply.add_argument('bag_dir', type=Path)
    ply.add_argument('--rate', type=float, default=1.0)
    ply.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW')
    ply.add_argument('--topics', nargs='+', default=None)
    ply.add_argument('--start-delay', type=float, default=0.0, help='seconds before playing')
    ply.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N')
    ply.add_argument('--wait-timeout', type=float, default=10.0, help='seconds')
    ply.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None,
                     metavar='HZ', help=f'publish /clock (default {DEFAULT_CLOCK_HZ:g} Hz)')
    inf = sub.add_parser('info', help='topics, types, counts and duration of a bag')
    inf.add_argument('bag_dir', type=Path)
    replay_cli.add_parser(sub)
    return parser


def main(argv=None):
    """Entry point; returns the exit code (0 ok, 1 runtime failure, 2 bad arguments/bag)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == 'replay':
        return replay_cli.run(args)
    try:
        if args.command == 'info':
            print(format_info(bag_info(args.bag_dir)))
        elif args.command == 'record':
            if args.out_dir.exists():
                raise BagError(f'{args.out_dir} exists already, not overwriting')
            record(args.out_dir, args.topics, duration=args.duration, storage=args.storage,
                   types=_parse_types(args.types))
        else:
            play(args.bag_dir, rate=args.rate, remaps=_parse_remaps(args.remap),
                 topics=args.topics, start_delay=args.start_delay,
                 wait_for_subscribers=args.wait_for_subscribers,
                 wait_timeout=args.wait_timeout, clock_hz=args.clock)
    except (BagError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    except RuntimeError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
