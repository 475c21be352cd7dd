"""rosbag2 files with ``rosbags`` (no rosbag2_py): write, read and summarize bags.

:func:`write_bag` / :func:`read_bag` take and give rclpy message objects (serialized with
``rclpy.serialization``), :func:`read_raw` raw CDR bytes, :func:`bag_info` a summary. Topic
names are stored in full (leading ``/``); timestamps are integer nanoseconds. Bags are rosbag2
version 9, MCAP by default, readable by ``ros2 bag`` and ``rosbags``. Errors: :class:`BagError`.
"""

import importlib
from pathlib import Path

STORAGES = ('mcap', 'sqlite3')


class BagError(Exception):
    """A bag that cannot be read or written (bad path, unknown type); the CLI exits 2."""


def full_topic(name):
    """Topic name with a leading ``/`` (``'odom'`` -> ``'/odom'``)."""
    if not isinstance(name, str) or not name.strip('/'):
        raise ValueError(f'bad topic name {name!r}')
    return name if name.startswith('/') else '/' + name


def message_class(typename):
    """The rclpy message class for ``'pkg/msg/Type'`` (also ``'pkg/Type'``).

    Raises BagError naming the type if its package cannot be imported.
    """
    parts = typename.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f'bad message type name {typename!r} (expected pkg/msg/Type)')
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    if get_message is not None:
        try:
            return get_message('/'.join(parts))
        except (AttributeError, ModuleNotFoundError, ValueError) as error:
            raise BagError(f'unknown message type {typename!r}: {error}') from error
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as error:
        raise BagError(f'unknown message type {typename!r}: {error}') from error


def type_name(message):
    """``'pkg/msg/Type'`` of an rclpy message object (from its module path)."""
    cls = type(message)
    package, kind = cls.__module__.split('.')[:2]
    return f'{package}/{kind}/{cls.__name__}'


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _storage_plugin(storage):
    from rosbags.rosbag2 import StoragePlugin
    if storage not in STORAGES:
        raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
    return StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3


class BagWriter:
    """An open rosbag2 writer taking raw CDR bytes; topics are added on first use.

    ``path``: the bag folder, which must not exist. ``storage``: ``'mcap'`` or ``'sqlite3'``.
    Use as a context manager, or call :meth:`close` (which writes metadata.yaml).
    """

    def __init__(self, path, storage='mcap'):
        from rosbags.rosbag2 import Writer, WriterError
        self.path = Path(path)
        self._typestore = _typestore()
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=_storage_plugin(storage))
            self._writer.open()
        except WriterError as error:
            raise BagError(f'cannot create bag {self.path}: {error}') from error
        self._connections = {}
        self.counts = {}

    def add_topic(self, topic, typename):
        """Register ``topic`` (full name) with ``typename``; raises BagError on a type clash."""
        topic = full_topic(topic)
        known = self._connections.get(topic)
        if known is not None:
            if known.msgtype != typename:
                raise BagError(f'topic {topic} has type {known.msgtype}, not {typename}')
            return known
        if typename not in self._typestore.fielddefs:
            raise BagError(f'message type {typename!r} of {topic} is not in the Jazzy typestore')
        connection = self._writer.add_connection(topic, typename, typestore=self._typestore)
        self._connections[topic] = connection
        self.counts[topic] = 0
        return connection

    def write(self, topic, typename, timestamp_ns, data):
        """Append raw CDR ``data`` (bytes) on ``topic`` at ``timestamp_ns`` (int, ns)."""
        connection = self.add_topic(topic, typename)
        self._writer.write(connection, int(timestamp_ns), bytes(data))
        self.counts[connection.topic] += 1

    def close(self):
        """Flush and close the bag (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def write_bag(path, messages, storage='mcap'):
    """Write rclpy messages to a new bag; returns ``{topic: count}``.

    ``messages``: iterable of ``(topic, typename, timestamp_ns, message)``; ``typename`` may
    be None (taken from the message class); ``timestamp_ns`` an int in ns. Messages are
    serialized with ``rclpy.serialization.serialize_message``.
    """
    from rclpy.serialization import serialize_message
    with BagWriter(path, storage) as writer:
        for topic, typename, timestamp_ns, message in messages:
            writer.write(topic, typename or type_name(message), timestamp_ns,
                         serialize_message(message))
        return dict(writer.counts)


def _open_reader(path):
    from rosbags.rosbag2 import Reader, ReaderError
    path = Path(path)
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'not a rosbag2 folder (no metadata.yaml): {path}')
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError) as error:
        raise BagError(f'cannot open bag {path}: {error}') from error
    return reader


def read_raw(path, topics=None):
    """Yield ``(topic, typename, timestamp_ns, raw_bytes)`` in time order.

    ``topics``: optional names (with or without ``/``) to keep. Raises BagError for a path
    that is not a bag.
    """
    reader = _open_reader(path)
    try:
        wanted = None if topics is None else {full_topic(t) for t in topics}
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        for connection, timestamp, data in reader.messages(connections=connections):
            yield connection.topic, connection.msgtype, timestamp, bytes(data)
    finally:
        reader.close()


def read_bag(path, topics=None):
    """Yield ``(topic, typename, timestamp_ns, message)`` with rclpy message objects.

    Deserialized with ``rclpy.serialization.deserialize_message``; see :func:`read_raw`.
    """
    from rclpy.serialization import deserialize_message
    classes = {}
    for topic, typename, timestamp, data in read_raw(path, topics):
        if typename not in classes:
            classes[typename] = message_class(typename)
        yield topic, typename, timestamp, deserialize_message(data, classes[typename])


def bag_info(path):
    """Summary of the bag at ``path`` (a dict); raises BagError if it is not a bag.

    Keys: ``path``, ``storage`` (``'mcap'``/``'sqlite3'``), ``duration_s``, ``start_ns``,
    ``end_ns``, ``message_count`` and ``topics`` (``{topic: {'type': ..., 'count': ...}}``).
    """
    reader = _open_reader(path)
    try:
        topics = {topic: {'type': info.msgtype, 'count': info.msgcount}
                  for topic, info in sorted(reader.topics.items())}
        count = reader.message_count
        storage = 'mcap' if any(Path(path).glob('*.mcap')) else 'sqlite3'
        return {'path': str(path), 'storage': storage,
                'duration_s': reader.duration / 1e9 if count else 0.0,
                'start_ns': reader.start_time if count else None,
                'end_ns': reader.end_time if count else None,
                'message_count': count, 'topics': topics}
    finally:
        reader.close()


def format_info(info):
    """Human-readable text of :func:`bag_info`'s result."""
    lines = [f'bag:      {info["path"]} ({info["storage"]})',
             f'duration: {info["duration_s"]:.3f} s',
             f'messages: {info["message_count"]}',
             'topics:']
    width = max([len(t) for t in info['topics']] + [5])
    for topic, entry in info['topics'].items():
        lines.append(f'  {topic:<{width}}  {entry["count"]:>7}  {entry["type"]}')
    return '\n'.join(lines)
