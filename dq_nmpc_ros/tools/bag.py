"""rosbag2 files without rosbag2_py: record, play and inspect with ``rosbags`` and rclpy.

Command line (``python -m dq_nmpc_ros.tools.bag ...``; exit code 2: bad arguments or bag paths)::

    record OUT_DIR --topics odom reference/trajectory [--duration S] [--storage mcap|sqlite3]
           [--types topic=pkg/msg/Type ...]
    play BAG_DIR [--rate FACTOR] [--remap old:=new ...] [--topics ...] [--start-delay S]
         [--wait-for-subscribers N] [--wait-timeout S]
    info BAG_DIR

Recording stamps messages with their receive time (wall clock, ns). Reading and writing bag
files: :mod:`dq_nmpc_ros.tools.bag_files`.
"""

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

from dq_nmpc_ros.tools.bag_files import (
    STORAGES, BagError, BagWriter, bag_info, format_info, full_topic, message_class, read_raw,
)

RECORD_DEPTH = 100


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

    Raw-bytes subscriptions (best effort, keep last 100: they match reliable and best-effort
    publishers) are created when a topic's type is known: from ``types`` (``{topic:
    'pkg/msg/Type'}``) or from the graph once discovered. Each message is written with its
    receive time (``time.time_ns()``). Stops after ``duration`` seconds (None: no limit), on
    SIGINT/SIGTERM, or when ``stop_event`` is set; the bag is always closed. Returns
    ``{topic: count}``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    wanted = [full_topic(t) for t in topics]
    if not wanted:
        raise ValueError('record needs at least one topic')
    if duration is not None and not duration > 0:
        raise ValueError(f'duration must be > 0 s, got {duration!r}')
    known_types = dict(types or {})
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                     reliability=ReliabilityPolicy.BEST_EFFORT)
    writer = BagWriter(out_dir, storage)
    for topic, typename in known_types.items():
        if topic in wanted:
            writer.add_topic(topic, typename)
    context = _ros_context()
    node = executor = None
    subscriptions = {}
    try:
        node = rclpy.create_node('dq_nmpc_bag_record', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def subscribe(topic, typename):
            writer.add_topic(topic, typename)

            def callback(data, topic=topic, typename=typename):
                writer.write(topic, typename, time.time_ns(), data)
            subscriptions[topic] = node.create_subscription(
                message_class(typename), topic, callback, qos, raw=True)
            print(f'recording {topic} [{typename}]', file=out, flush=True)

        for topic in wanted:
            if topic in known_types:
                subscribe(topic, known_types[topic])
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
                        if topic not in subscriptions and graph.get(topic):
                            subscribe(topic, graph[topic][0])
                    next_graph_check = now + 0.1
                executor.spin_once(timeout_sec=0.05)
            # Take what is already queued before closing.
            for _ in range(RECORD_DEPTH * max(1, len(subscriptions))):
                before = sum(writer.counts.values())
                executor.spin_once(timeout_sec=0.0)
                if sum(writer.counts.values()) == before:
                    break
    finally:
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
        print(f'never seen (type unknown): {missing}', file=out, flush=True)
    return {topic: writer.counts.get(topic, 0) for topic in wanted}


def _parse_remaps(items):
    remaps = {}
    for item in items or ():
        old, sep, new = item.partition(':=')
        if not sep or not old or not new:
            raise ValueError(f'--remap entries are old:=new, got {item!r}')
        remaps[full_topic(old)] = full_topic(new)
    return remaps


def play(bag_dir, rate=1.0, remaps=None, topics=None, start_delay=0.0,
         wait_for_subscribers=0, wait_timeout=10.0, out=sys.stdout, stop_event=None):
    """Publish a bag's raw messages with their recorded relative timing divided by ``rate``.

    ``remaps``: ``{old: new}`` topic names; ``topics``: bag topics to play (default all).
    Publishers are reliable, keep last 100. Waits ``start_delay`` s, and until the
    publishers together have ``wait_for_subscribers`` matched subscriptions (RuntimeError
    after ``wait_timeout`` s). Stops early on SIGINT/SIGTERM or ``stop_event``. Returns
    ``{topic: published count}`` (output topic names).
    """
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not rate > 0:
        raise ValueError(f'rate must be > 0, got {rate!r}')
    if not start_delay >= 0:
        raise ValueError(f'start_delay must be >= 0 s, got {start_delay!r}')
    if wait_for_subscribers < 0:
        raise ValueError(f'wait_for_subscribers must be >= 0, got {wait_for_subscribers!r}')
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
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE)
    context = _ros_context()
    node = None
    counts = {remaps.get(t, t): 0 for t in selected}
    try:
        node = rclpy.create_node('dq_nmpc_bag_play', context=context)
        publishers = {t: node.create_publisher(classes[t], remaps.get(t, t), qos)
                      for t in selected}
        with _StopFlag() as flag:
            stop = stop_event or flag.event

            def stopped():
                return stop.is_set() or flag.event.is_set()

            deadline = time.monotonic() + start_delay
            while not stopped() and time.monotonic() < deadline:
                time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))
            deadline = time.monotonic() + wait_timeout
            while not stopped() and wait_for_subscribers > 0:
                matched = sum(p.get_subscription_count() for p in publishers.values())
                if matched >= wait_for_subscribers:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f'only {matched} of {wait_for_subscribers} subscribers '
                                   f'matched within {wait_timeout} s')
                time.sleep(0.02)
            print(f'playing {bag_dir} at rate {rate}', file=out, flush=True)
            start_wall = None
            for topic, _typename, stamp, data in read_raw(bag_dir, list(selected)):
                if stopped():
                    break
                if start_wall is None:
                    start_wall, start_stamp = time.monotonic(), stamp
                target = start_wall + (stamp - start_stamp) / 1e9 / rate
                while not stopped():
                    remaining = target - time.monotonic()
                    if remaining <= 0:
                        break
                    time.sleep(min(remaining, 0.05))
                if stopped():
                    break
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
    inf = sub.add_parser('info', help='topics, types, counts and duration of a bag')
    inf.add_argument('bag_dir', type=Path)
    return parser


def main(argv=None):
    """Entry point; returns the exit code (0 ok, 1 runtime failure, 2 bad arguments/bag)."""
    parser = _parser()
    args = parser.parse_args(argv)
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
                 wait_timeout=args.wait_timeout)
    except (BagError, ValueError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    except RuntimeError as error:
        print(f'error: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
