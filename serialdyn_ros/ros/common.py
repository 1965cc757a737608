"""
Share the small ROS-side helpers of the nodes: description loading, layouts, statistics.

Nothing here computes physics; it resolves ``package://`` paths with ament_index_python,
merges the inline ``large_arm``/``small_arm`` sections (YAML or URDF XML) into a
description document, builds preallocated ``Float64MultiArray`` messages and keeps timing
statistics.
"""

from __future__ import annotations

import argparse
import array
import hashlib
import json
from pathlib import Path
import re
import sys
from typing import Any, Callable, Dict, List, Mapping, NoReturn, Optional, Sequence, Tuple

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from serialdyn_ros.core.cache import default_cache_dir  # noqa: F401 (re-exported for the nodes)
from serialdyn_ros.core.description import (
    DescriptionError, read_document, System, system_from_document)
from serialdyn_ros.core.sources import package_share_directory
from serialdyn_ros.core.sources import resolve_path as resolve_system_path
from serialdyn_ros.core.urdf import is_urdf_text, urdf_text_arm, with_chain_ends

PACKAGE = 'serialdyn_ros'
DEFAULT_SYSTEM = 'mobile_manipulator.yaml'
SECTIONS = ('large_arm', 'small_arm')
# The parameters naming the ends of an arm's URDF chain (see load_description).
CHAIN_END_PARAMETERS = ('large_arm_root_link', 'large_arm_tip_link', 'small_arm_root_link',
                        'small_arm_tip_link')
CONFIGS = ('mobile_manipulator', 'macro_micro')


def package_share(package: str = PACKAGE) -> Path:
    """
    Return the share directory of ``package``.

    From :func:`~serialdyn_ros.core.sources.package_share_directory`: for this package
    the ament index's, else the source tree (``<repo>/config`` lives next to the
    ``serialdyn_ros`` Python package).
    """
    return Path(package_share_directory(package, path='system_file'))


def default_system_file() -> str:
    """Return the path of the embedded default description (mobile manipulator)."""
    return str(package_share() / 'config' / DEFAULT_SYSTEM)


def config_path(name: str) -> str:
    """Return the installed path of ``config/<name>.yaml`` (``name`` in :data:`CONFIGS`)."""
    return str(package_share() / 'config' / f'{name}.yaml')


def resolve_path(text: str) -> str:
    """
    Return the file path of ``system_file``; an empty string is the default description.

    Otherwise the one resolver of the package
    (:func:`~serialdyn_ros.core.sources.resolve_path`): an absolute or relative path
    (from the working directory), ``file://`` or ``package://<package>/<path>``.
    """
    text = text.strip()
    if not text:
        return default_system_file()
    return resolve_system_path(text, path='system_file')


def load_description(system_file: str, large_arm: str = '', small_arm: str = '',
                     chain_ends: Optional[Mapping[str, str]] = None
                     ) -> Tuple[Dict[Any, Any], System]:
    """
    Return ``(document, system)`` from a description file and optional inline sections.

    ``large_arm``/``small_arm`` are URDF XML (told apart by content, see
    :func:`~serialdyn_ros.core.urdf.is_urdf_text`), or YAML text (or a path to a YAML file)
    of that section, either the section's mapping itself (``name``, ``joints``, ``tip``) or
    a mapping with the single key ``large_arm``/``small_arm``; when non-empty they replace
    the section of the file.  ``chain_ends`` maps the names of
    :data:`CHAIN_END_PARAMETERS` to link names ('' = not set) for URDF-based sections;
    for URDF XML, unset ones come from the file's section if it is URDF-based, else from
    :func:`~serialdyn_ros.core.urdf.default_chain_ends`.  Raise :class:`DescriptionError`
    (field path or parameter name in the message) on any problem.
    """
    ends = dict(chain_ends or {})
    unknown = sorted(set(ends) - set(CHAIN_END_PARAMETERS))
    if unknown:
        raise ValueError(f'unknown chain end settings: {", ".join(unknown)}')
    path = resolve_path(system_file)
    doc = read_document(path)
    for key, text in zip(SECTIONS, (large_arm, small_arm)):
        fields = (f'{key}_root_link', f'{key}_tip_link')
        root_link, tip_link = (ends.get(field) or '' for field in fields)
        if is_urdf_text(text):
            doc[key] = urdf_text_arm(text, doc.get(key), root_link, tip_link, path=key,
                                     fields=fields)
            continue
        if text and text.strip():
            try:
                section = read_document(text, what=key)
            except DescriptionError as error:
                raise DescriptionError(key, f'(inline parameter) {error}') from None
            if set(section) == {key}:
                section = section[key]
            doc[key] = section
        if root_link or tip_link:
            doc[key] = with_chain_ends(doc.get(key), root_link, tip_link, path=key,
                                       fields=fields)
    return doc, system_from_document(doc, source=path)


def document_hash(doc: Any) -> str:
    """Return the SHA-256 of the canonical JSON form of a description document."""
    text = json.dumps(doc, sort_keys=True, default=str, separators=(',', ':'))
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def _locate(blob: bytes, marker: bytes) -> Optional[int]:
    """Return the only offset of ``marker`` in ``blob``, or None."""
    first = blob.find(marker)
    if first < 0 or blob.find(marker, first + 1) >= 0:
        return None
    return first


class SerializedTemplate:
    """
    Publish a message type with fixed content except some float64 arrays and a stamp.

    The message is serialized once by rclpy (``serialize_message``) with marker values; the
    offsets of the marker bytes locate the float64 payloads (and the header stamp), so an
    update writes numbers into a preallocated buffer and publishes bytes: no message
    conversion per publish.  :attr:`ok` is False when the markers are not found uniquely
    (another serialization), and the caller then publishes the message object instead.
    """

    def __init__(self, msg: Any, fields: Sequence[str], stamp: bool = False) -> None:
        """Serialize ``msg`` with markers in the float64 ``fields`` (and the stamp)."""
        from rclpy.serialization import serialize_message
        self.msg = msg
        self.views: Dict[str, np.ndarray] = {}
        self._stamp_offset: Optional[int] = None
        self.ok = False
        markers = {}
        for k, name in enumerate(fields):
            size = len(getattr(msg, name))
            marker = 1.0 + 1e-3 * k + np.arange(size) * 1e-6 + 0.123456789e-9
            markers[name] = marker
            setattr(msg, name, array.array('d', marker.tobytes()))
        if stamp:
            msg.header.stamp.sec = 0x2345_6789
            msg.header.stamp.nanosec = 0x1A2B_3C4D
        blob = serialize_message(msg)
        self._buffer = bytearray(blob)
        offsets = {}
        for name, marker in markers.items():
            offset = _locate(blob, marker.tobytes()) if marker.size else len(blob)
            if offset is None:
                return
            offsets[name] = offset
        if stamp:
            sec = np.array([0x2345_6789], dtype='<i4').tobytes()
            nanosec = np.array([0x1A2B_3C4D], dtype='<u4').tobytes()
            offset = _locate(blob, sec + nanosec)
            if offset is None:
                return
            self._stamp_offset = offset
            self._stamp_view = np.frombuffer(self._buffer, dtype='<u4', count=2, offset=offset)
        for name, marker in markers.items():
            self.views[name] = np.frombuffer(self._buffer, dtype='<f8', count=marker.size,
                                             offset=offsets[name])
            setattr(msg, name, array.array('d', bytes(8 * marker.size)))
        if stamp:
            msg.header.stamp.sec = 0
            msg.header.stamp.nanosec = 0
        self.ok = True

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Write the header stamp."""
        self._stamp_view[0] = sec & 0xFFFF_FFFF
        self._stamp_view[1] = nanosec

    def payload(self) -> bytes:
        """Return the serialized message with the current numbers."""
        return bytes(self._buffer)


class ArrayMessage:
    """
    Hold a preallocated ``Float64MultiArray`` (layout built once) and its serialized form.

    :meth:`fill` writes the numbers into the serialized buffer and returns the bytes to
    publish (or, if the serialization could not be templated, the filled message object).
    Matrices use ``dim = [rows, cols]``, vectors one dimension labelled ``label``.
    """

    def __init__(self, shape: Sequence[int], label: str = 'coordinates') -> None:
        """Allocate the message for a vector (one size) or a matrix (rows, cols)."""
        msg = Float64MultiArray()
        if len(shape) == 1:
            msg.layout.dim = [MultiArrayDimension(label=label, size=int(shape[0]),
                                                  stride=int(shape[0]))]
        else:
            rows, cols = (int(s) for s in shape)
            msg.layout.dim = [MultiArrayDimension(label='rows', size=rows, stride=rows * cols),
                              MultiArrayDimension(label='cols', size=cols, stride=cols)]
        msg.layout.data_offset = 0
        count = int(np.prod(shape))
        msg.data = array.array('d', bytes(8 * count))
        self.shape = tuple(int(s) for s in shape)
        self.template = SerializedTemplate(msg, ['data'])
        self.msg = msg
        self._view = (self.template.views['data'] if self.template.ok
                      else np.frombuffer(msg.data, dtype=float))

    def fill(self, values: np.ndarray) -> Any:
        """Copy ``values`` (row-major) in and return what to publish (bytes or message)."""
        np.copyto(self._view, np.reshape(values, -1))
        return self.template.payload() if self.template.ok else self.msg


class TimingStats:
    """Keep the last ``capacity`` durations (seconds) for percentiles, and a total count."""

    def __init__(self, capacity: int = 1 << 16) -> None:
        """Allocate the ring buffer."""
        self._values = np.zeros(capacity)
        self.count = 0
        self._mark = 0

    def add(self, seconds: float) -> None:
        """Record one duration."""
        self._values[self.count % self._values.size] = seconds
        self.count += 1

    def _window(self, start: int) -> np.ndarray:
        size = self._values.size
        start = max(start, self.count - size)
        if start >= self.count:
            return self._values[:0]
        idx = np.arange(start, self.count) % size
        return self._values[idx]

    def summary(self, since_mark: bool = False) -> Dict[str, Optional[float]]:
        """Return ``{count, p50_ms, p99_ms, max_ms}`` of all kept (or since the last mark)."""
        values = self._window(self._mark if since_mark else 0)
        if not values.size:
            return {'count': 0, 'p50_ms': None, 'p99_ms': None, 'max_ms': None}
        p50, p99 = np.percentile(values, [50.0, 99.0])
        return {'count': int(values.size), 'p50_ms': float(p50 * 1e3),
                'p99_ms': float(p99 * 1e3), 'max_ms': float(values.max() * 1e3)}

    def mark(self) -> None:
        """Start a new window for ``summary(since_mark=True)``."""
        self._mark = self.count


def time_to_seconds(stamp) -> float:
    """Return a ``builtin_interfaces/Time`` as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


EXECUTORS = ('events', 'single_threaded')
SPIN_TIMEOUT = 0.25      # s: the longest a shutdown waits for the spin loop to notice


def events_executor_available() -> bool:
    """Return whether this rclpy has the (experimental) EventsExecutor."""
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except ImportError:
        return False
    return True


def make_executor(kind: str = 'events', context: Any = None) -> Any:
    """
    Return a new executor: ``events`` (rclpy's EventsExecutor) or ``single_threaded``.

    ``events`` falls back to the single-threaded executor when this rclpy has no
    EventsExecutor.
    """
    if kind == 'events' and events_executor_available():
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def spin(node: Any, kind: str = 'single_threaded') -> None:
    """
    Spin ``node`` until its context shuts down, with the executor ``kind``.

    ``events`` is rclpy's experimental EventsExecutor (its event queue is C++: far less
    time per callback than the default executor's Python wait-set loop); its blocking
    ``spin()`` does not return on shutdown in this rclpy.  ``single_threaded`` is rclpy's
    default executor.  Both are driven by a ``spin_once`` loop with a short timeout that
    checks the context and :func:`stop_requested`, so a SIGINT/SIGTERM ends the loop
    within that timeout, between callbacks.
    """
    executor = make_executor(kind, node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not stop_requested():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    finally:
        executor.shutdown()


ROS_ARGUMENTS_HELP = """\
ROS arguments (after --ros-args; see the ROS 2 docs "Passing ROS arguments to nodes"):
  -p NAME:=VALUE          set a parameter (YAML value), e.g. -p kp:=[100.0]
  --params-file FILE      read parameters from a YAML file (/**: ros__parameters: ...)
  -r FROM:=TO             remap a topic or service, or rename the node (-r __node:=NAME)
  --log-level LEVEL       debug, info, warn, error or fatal
Parameters: `ros2 param list` / `ros2 param describe <node> <name>` on the running node,
and the README's node section."""


class OneLineArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one stderr line and exit code 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``<prog>: error: <message>`` and exit 2 (no usage dump)."""
        print(f'{self.prog}: error: {message} (see {self.prog} --help)', file=sys.stderr)
        raise SystemExit(2)


def usage_text(name: str, summary: str, details: str = '') -> str:
    """Return the ``--help`` text of a node executable."""
    parts = [f'usage: {name} [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] '
             '[-r FROM:=TO] ...]', '', summary.strip()]
    if details:
        parts += ['', details.strip()]
    parts += ['', ROS_ARGUMENTS_HELP]
    return '\n'.join(parts)


def _one_line(error: Exception) -> str:
    """Return an rcl error message without its C source locations."""
    text = re.sub(r',? at /[^,]*?:\d+', '', str(error))
    return ' '.join(text.split())


def check_arguments(name: str, argv: Sequence[str], usage: str) -> Optional[int]:
    """
    Check a node's command line; return the exit code when it must not start, else None.

    ``--help``/``-h`` (outside ``--ros-args``) prints ``usage`` and gives 0; malformed ROS
    arguments (a missing ``--params-file``, a bad ``-p`` rule) and unknown arguments print
    one ``<name>: error: ...`` line on stderr and give 2.  rcl parses the arguments here
    without a context, so nothing else is printed.
    """
    from rclpy.utilities import remove_ros_args
    try:
        rest = remove_ros_args(list(argv))
    except RuntimeError as error:           # rclpy's RCLInvalidROSArgsError
        text = _one_line(error)
        if type(error).__name__ == 'UnknownROSArgsError':
            text = f'unknown ROS arguments after --ros-args: {text}'
        print(f'{name}: error: {text} (see {name} --help)', file=sys.stderr)
        return 2
    extra = list(rest[1:])
    if '-h' in extra or '--help' in extra:
        print(usage)
        return 0
    if extra:
        print(f'{name}: error: unrecognized arguments: {" ".join(extra)} (ROS arguments '
              f'go after --ros-args; see {name} --help)', file=sys.stderr)
        return 2
    return None


def run_node(factory: Callable[[], Any], name: str,
             args: Optional[Sequence[str]] = None, usage: str = '') -> int:
    """
    Run the node made by ``factory`` until SIGINT/SIGTERM; return the exit code.

    0 after a signal (also one during start-up) or ``--help``, 2 for bad arguments (one
    line, see :func:`check_arguments`), 1 when the node cannot start (the reason is
    logged), the code of a ``SystemExit`` raised by a callback.  ``args`` is the whole
    command line (default ``sys.argv``).

    rclpy's own signal handlers are not installed (they shut the context down at once,
    in the middle of a callback, which then fails to publish: "publisher's context is
    invalid").  SIGINT/SIGTERM only record the request (:func:`stop_requested`); the spin
    loop ends between callbacks, the node is destroyed (its timers and threads stopped)
    and only then is the context shut down.  A start-up that polls
    :func:`stop_requested` (the model build does) ends at once, with exit code 0.  A
    second signal raises ``KeyboardInterrupt`` in the main thread.
    """
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException

    argv = list(sys.argv if args is None else args)
    code = check_arguments(name, argv, usage or usage_text(name, f'Run the {name} node.'))
    if code is not None:
        return code

    def request_stop(signum, frame) -> None:
        _STOP_REQUESTS.append(signum)
        if len(_STOP_REQUESTS) > 1:
            raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    try:
        rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except Exception as error:  # noqa: B902 - rclpy raises RCLError: one line, exit 1
        print(f'{name}: error: cannot initialise ROS: {_one_line(error)}', file=sys.stderr)
        return 1
    node = None
    code = 0
    try:
        try:
            node = factory()
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as error:  # noqa: B902 - report any startup failure, exit 1
            if stop_requested() or not rclpy.ok():
                return 0
            rclpy.logging.get_logger(name).fatal(f'cannot start: {error}')
            return 1
        if not stop_requested():
            spin(node, getattr(node, 'executor_kind', 'single_threaded'))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    except Exception:  # noqa: B902 - a signal during the executor's wait-set set-up
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


_STOP_REQUESTS: List[int] = []


def stop_requested() -> bool:
    """Return whether SIGINT or SIGTERM arrived since :func:`run_node` started."""
    return bool(_STOP_REQUESTS)
