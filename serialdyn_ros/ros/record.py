r"""
Record ROS 2 messages to an MCAP file that Foxglove and PlotJuggler open.

The file follows the ``ros2`` MCAP profile as ``ros2 bag record -s mcap`` writes it: one
schema per message type, named ``pkg/msg/Type``, with schema encoding ``ros2msg`` and the
complete message definition as data; one channel per topic with message encoding ``cdr``;
the messages are the CDR bytes that rclpy received or serialized, written as they are (no
second serializer).

The complete definition (:func:`message_definition`) is the type's own ``.msg`` text
followed by every type it depends on, recursively, each once, depth first and in sorted
order within a definition, each preceded by a line of 80 ``=`` and a line
``MSG: pkg/Type`` (rosbag2's ``ros2msg`` encoding):

.. code-block:: text

    std_msgs/Header header
    string[] name
    ...
    ================================================================================
    MSG: std_msgs/Header
    builtin_interfaces/Time stamp
    string frame_id
    ================================================================================
    MSG: builtin_interfaces/Time
    int32 sec
    uint32 nanosec

The ``.msg`` files are read from the packages' share directories (``share/<pkg>/msg/``,
found with the ament index, where the ros-jazzy-* wheels install them).  Nothing here
depends on the serialdyn core.

Writing needs the ``mcap`` library, which ``pip install 'serialdyn_ros[record]'`` installs
(with mcap-ros2-support, whose independent CDR decoder reads the files back); without it
:func:`require_mcap` raises :class:`RecordingUnavailable` with that hint.
"""

from __future__ import annotations

import os
from pathlib import Path
import re
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Set, Tuple, Union

MCAP_PIN = 'mcap-ros2-support==0.6.0'
MISSING_MCAP = ("recording to MCAP needs mcap-ros2-support: pip install 'serialdyn_ros[record]' "
                f'(or pip install {MCAP_PIN})')
SEPARATOR = '=' * 80
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
PROFILE = 'ros2'
#: Field types of the .msg format that are not messages.
PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))
_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE = re.compile(rf'^({_NAME})(?:/(?:msg/)?({_NAME}))?$')

PathLike = Union[str, os.PathLike]
#: ``reader(package, type) -> text`` of ``share/<package>/msg/<type>.msg``.
MsgReader = Callable[[str, str], str]


class RecordingUnavailable(RuntimeError):
    """Report that the MCAP library is not installed."""


class DefinitionError(ValueError):
    """Report a message type whose definition cannot be found or read."""


def require_mcap():
    """
    Return the ``mcap.writer`` module, imported now.

    Raises :class:`RecordingUnavailable` (with the install hint) if it is missing.
    """
    try:
        from mcap import writer
    except ImportError:
        raise RecordingUnavailable(MISSING_MCAP) from None
    return writer


def split_type(name: str, package: Optional[str] = None) -> Tuple[str, str]:
    """
    Return ``(package, Type)`` of ``pkg/Type``, ``pkg/msg/Type`` or, in ``package``, ``Type``.

    Raises :class:`DefinitionError` for anything else.
    """
    match = _TYPE.match(name)
    if not match:
        raise DefinitionError(f'{name!r} is not a message type (pkg/msg/Type)')
    if match.group(2) is None:
        if package is None:
            raise DefinitionError(f'{name!r} has no package (pkg/msg/Type)')
        return package, match.group(1)
    return match.group(1), match.group(2)


def msg_dependencies(text: str, package: str) -> List[str]:
    """
    Return the message types the fields of a ``.msg`` text use, as ``pkg/Type``, sorted.

    A field line is ``TYPE NAME [DEFAULT]`` or a constant ``TYPE NAME=VALUE``; ``TYPE`` may
    carry an array suffix (``[]``, ``[3]``, ``[<=3]``) or a string bound (``string<=8``).
    Types without a package are in ``package``; primitive types are left out.
    """
    found: Set[str] = set()
    for line in text.splitlines():
        words = line.split('#', 1)[0].split()
        if len(words) < 2:
            continue
        field_type = re.sub(r'\[[^\]]*\]$', '', words[0])
        field_type = field_type.split('<=', 1)[0]
        if field_type in PRIMITIVES:
            continue
        pkg, name = split_type(field_type, package)
        found.add(f'{pkg}/{name}')
    return sorted(found)


def share_reader(package: str, name: str) -> str:
    """Return the text of ``share/<package>/msg/<name>.msg`` found with the ament index."""
    from ament_index_python.packages import (
        get_package_share_directory, PackageNotFoundError)
    try:
        share = Path(get_package_share_directory(package))
    except PackageNotFoundError:
        raise DefinitionError(f'no definition of {package}/msg/{name}: package {package!r} '
                              'is not in the ament index (AMENT_PREFIX_PATH)') from None
    path = share / 'msg' / f'{name}.msg'
    try:
        return path.read_text(encoding='utf-8')
    except OSError as error:
        raise DefinitionError(f'no definition of {package}/msg/{name}: cannot read {path} '
                              f'({error.strerror or error})') from None


def message_definition(type_name: str, reader: MsgReader = share_reader) -> str:
    """
    Return the complete ``ros2msg`` definition of ``type_name`` (``pkg/msg/Type``).

    See the module docstring for the layout.  ``reader`` returns a type's ``.msg`` text
    (default: from the installed share directories).
    """
    root = split_type(type_name)
    texts: Dict[Tuple[str, str], str] = {}

    def text_of(key: Tuple[str, str]) -> str:
        if key not in texts:
            texts[key] = reader(*key)
        return texts[key]

    seen = {root}

    def expand(key: Tuple[str, str], depth: int) -> str:
        if depth > 50:
            raise DefinitionError(f'{type_name}: dependencies nested too deep')
        result = text_of(key)
        for dependency in msg_dependencies(result, key[0]):
            dep_key = split_type(dependency)
            if dep_key in seen:
                continue
            seen.add(dep_key)
            result += f'\n{SEPARATOR}\nMSG: {dependency}\n' + expand(dep_key, depth + 1)
        return result

    return expand(root, 0)


def type_name_of(msg_type: type) -> str:
    """Return ``pkg/msg/Type`` of a generated rclpy message class."""
    package = msg_type.__module__.split('.', 1)[0]
    return f'{package}/msg/{msg_type.__name__}'


class McapRecorder:
    """
    Write messages of several topics, as CDR bytes, to one MCAP file.

    Call :meth:`channel` once per topic (it registers the type's schema the first time),
    then :meth:`write` for every message and :meth:`close` at the end (the file's index and
    summary are written then).  Not thread-safe: use it from one thread.
    """

    def __init__(self, path: PathLike, library: str = 'serialdyn_ros',
                 reader: MsgReader = share_reader) -> None:
        """Open ``path`` for writing (replacing it); raise RecordingUnavailable or OSError."""
        mcap_writer = require_mcap()
        self.path = Path(path)
        self._reader = reader
        self._stream = open(self.path, 'wb')
        try:
            self._writer = mcap_writer.Writer(self._stream)
            self._writer.start(profile=PROFILE, library=library)
        except BaseException:
            self._stream.close()
            raise
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._sequence: Dict[int, int] = {}
        self.counts: Dict[str, int] = {}
        self._closed = False

    def schema(self, type_name: str) -> int:
        """Return the schema id of ``type_name`` (``pkg/msg/Type``), registering it once."""
        if type_name not in self._schemas:
            definition = message_definition(type_name, self._reader)
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING, data=definition.encode('utf-8'))
        return self._schemas[type_name]

    def channel(self, topic: str, type_name: str) -> int:
        """Return the channel id of ``topic`` carrying ``type_name``, registering it once."""
        if topic not in self._channels:
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING,
                schema_id=self.schema(type_name))
            self._channels[topic] = channel_id
            self._sequence[channel_id] = 0
            self.counts[topic] = 0
        return self._channels[topic]

    def write(self, topic: str, data: bytes, log_time: int,
              publish_time: Optional[int] = None) -> None:
        """Write the CDR bytes of one message of ``topic`` (times in ns since the epoch)."""
        channel_id = self._channels[topic]
        self._writer.add_message(
            channel_id=channel_id, log_time=int(log_time),
            publish_time=int(log_time if publish_time is None else publish_time),
            data=bytes(data), sequence=self._sequence[channel_id])
        self._sequence[channel_id] += 1
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the file (index and summary) and close it; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()


class TopicRecorder:
    """
    Record topics, as the CDR bytes received (raw subscriptions), to an MCAP file.

    The subscriptions live in a node of their own whose executor is spun in a thread, so
    the recording does not delay the caller's executor.  ``topics`` are ``(topic,
    message class, QoS profile)``; every channel and schema is registered at construction,
    so a missing definition fails at start.  The log time of a message is the wall-clock
    time it was received (ns since the epoch), as ``ros2 bag record`` writes it.
    """

    def __init__(self, path: PathLike, topics: Sequence[Tuple[str, type, Any]],
                 node_name: str = 'recorder', library: str = 'serialdyn_ros') -> None:
        """Open ``path`` and subscribe (rclpy must be initialised)."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.recorder = McapRecorder(path, library=library)
        try:
            self.node = rclpy.create_node(node_name, start_parameter_services=False,
                                          enable_rosout=False)
        except BaseException:
            self.recorder.close()
            raise
        self.topics: List[str] = []
        try:
            for topic, msg_type, qos in topics:
                resolved = self.node.resolve_topic_name(topic)
                self.recorder.channel(resolved, type_name_of(msg_type))
                self.node.create_subscription(msg_type, resolved, self._writer_of(resolved),
                                              qos, raw=True)
                self.topics.append(resolved)
        except BaseException:
            self.node.destroy_node()
            self.recorder.close()
            raise
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name='mcap-recorder', daemon=True)
        self._thread.start()

    def _writer_of(self, topic: str) -> Callable[[bytes], None]:
        write = self.recorder.write

        def callback(data: bytes) -> None:
            write(topic, data, time.time_ns())
        return callback

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass
        except Exception:  # noqa: B902 - Ctrl-C shut the context down under the executor
            if self.node.context.ok():
                raise

    @property
    def counts(self) -> Dict[str, int]:
        """Return the number of messages written per topic so far."""
        return dict(self.recorder.counts)

    def close(self, timeout: float = 5.0) -> None:
        """Stop the subscriptions, then finish and close the file."""
        self._executor.shutdown(timeout_sec=timeout)
        self._thread.join(timeout)
        try:
            self.node.destroy_node()
        finally:
            self.recorder.close()
